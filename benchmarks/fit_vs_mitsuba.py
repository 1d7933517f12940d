"""The comparison a user would make (issue 13): ``lookdev fit`` against Mitsuba 3's own inverse
rendering, at equal wall time, on a reference packet (references/<name>).

    python benchmarks/fit_vs_mitsuba.py references/chicken-slab [--seconds S] [--out DIR]

1. **lookdev**: ``lookdev fit PACKET --preset materials/generic.toml`` with the default settings
   (a board slot bound to materials/reference-slots/board.toml, as benchmarks/fit.py does), run
   as the command a user runs, timed wall clock (import, static build and compile included;
   the user's JAX compile cache as it is, ``--cold-cache`` turns it off). Its errors are
   fit.json's ``delta_e2000_mean_after`` per photo (the rule of benchmarks/fit.py).
2. **Mitsuba 3** (``llvm_ad_rgb``, ``prbvolpath``), the same wall time (``--seconds`` overrides):
   the packet's scene as references/build.py builds it (imported, not copied: the volume pass's
   index-matched ``null`` boundary, the diffuse board) with one ``homogeneous`` isotropic medium
   per food slot. Unknowns per slot: albedo and extinction, RGB, log-parametrised
   (``albedo = 1 - exp(u)``, ``sigma_t = exp(v)`` mm^-1), from a generic start (albedo 0.95,
   sigma_t 1 /mm, grey); Adam (lr ``--lr``) on an L1 loss over the photo's mask (rendered
   pixels clamped at 1.5x the photo's brightest masked pixel: rare huge samples), every fit
   photo each iteration, 8 spp, a new seed each iteration. **The reflection layer** is known,
   as in the references: the same GGX wet-reflection pass references/build.py renders (its
   roughness and ior 1.3 from the recipe, ``path`` max_depth 2) is rendered once per fit photo
   (64 spp, inside the timed budget) and subtracted from the photo; the fit sees only the
   volume light. The timer starts before the first scene load (JIT compile included); no
   iteration starts that would end past the budget.
3. Both fitted results are evaluated on every photo, the HOLDOUT photos the point: lookdev's by
   its own fit.json; Mitsuba's fitted medium rendered with the references' estimator
   (``volpathmis`` volume pass + reflection pass, ``--eval-spp`` volume spp, OIDN-denoised
   with the references' guides), compared by lookdev.tools.metrics.compare inside the photo
   mask (mean CIEDE2000). Evaluation time is counted for neither method.

Prints a table: method, wall s, iterations or steps, fit-photo and holdout mean CIEDE2000 (and
the worst photo), and the fitted media against the truth. Writes ``summary.json`` and the
Mitsuba renders (EXR) into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from references import build as B  # noqa: E402  (the references' scene construction)

START_ALBEDO = 0.95
START_SIGMA_T = 1.0   # mm^-1
REFL_SPP = 64
INVERSE = {"type": "prbvolpath", "max_depth": 256, "rr_depth": 64}


def _recipe(pdir: Path) -> dict:
    by_name = {r["name"]: r for r in B.RECIPES}
    if pdir.name not in by_name:
        raise SystemExit(f"{pdir}: not a references/build.py packet (known: {', '.join(by_name)})")
    r = by_name[pdir.name]
    if r.get("opaque"):
        raise SystemExit(f"{pdir.name}: opaque packet, no medium to fit")
    return r


def run_lookdev(pdir: Path, out: Path, cold: bool) -> dict:
    """``lookdev fit`` from generic.toml, default settings; wall seconds and fit.json's rows."""
    from references import board_binds

    cmd = [str(Path(sys.executable).parent / "lookdev"), "fit", str(pdir),
           "--preset", str(ROOT / "materials" / "generic.toml"), "-o", str(out)]
    if not Path(cmd[0]).exists():
        cmd[:1] = [sys.executable, "-m", "lookdev.cli"]
    for s, preset in board_binds(pdir).items():
        cmd += ["--bind", f"{s}={preset}"]
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    if cold:
        env["LOOKDEV_COMPILE_CACHE"] = "off"
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        raise SystemExit(f"lookdev fit failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return lookdev_rows(out / "fit.json", wall, " ".join(cmd))


def lookdev_rows(fit_json: Path, wall: float, cmd: str) -> dict:
    rep = json.loads(Path(fit_json).read_text())
    photos = {r["name"]: (r["role"], r["delta_e2000_mean_after"]) for r in rep["photos"]}
    return {"method": "lookdev fit (generic.toml)", "wall_s": wall, "iterations": rep["steps"],
            "photos": photos, "status": rep.get("status"), "cmd": cmd}


def _medium(albedo, sigma_t) -> dict:
    # values start inside [0, 1] (what an rgb texture accepts at load); updates set any value
    return {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": list(map(float, sigma_t))},
            "albedo": {"type": "rgb", "value": list(map(float, albedo))}, "scale": 1.0,
            "sample_emitters": True, "phase": {"type": "isotropic"}}


def _load_target(pdir: Path, photo: str):
    """(photo (H, W, 3) float32 lin_rec709, mask (H, W) bool) as lookdev loads them."""
    from lookdev.io.packet import load_packet, load_photo_and_mask
    pk = load_packet(pdir)
    return load_photo_and_mask(pk, pk.photo(photo))


def fit_mitsuba(pdir: Path, recipe: dict, seconds: float, lr: float, spp: int, log=print) -> dict:
    """Adam on each food slot's medium (albedo, sigma_t), until ``seconds`` of wall time are spent."""
    t0 = time.perf_counter()
    mb = B.mb
    mb.ensure_variant()
    import drjit as dr
    import mitsuba as mi

    passes = B.passes_for(recipe)
    (_, vol_bs, _, _, _), (_, refl_bs, _, refl_integ, _) = passes[0], passes[1]
    food = B.food_slots(recipe)
    fits = [p["name"] for p in recipe["photos"] if p["role"] == "fit"]
    opt = mi.ad.Adam(lr=lr)
    for s in food:
        opt[f"{s}.u"] = mi.Color3f(math.log(1.0 - START_ALBEDO))
        opt[f"{s}.v"] = mi.Color3f(math.log(START_SIGMA_T))
    scenes = []
    for k, ph in enumerate(fits):
        target, mask = _load_target(pdir, ph)
        # the known reflection layer (the references' own pass), subtracted from the photo
        d = mb.photo_to_mitsuba_dict(pdir, ph, bsdfs=refl_bs, integrator=refl_integ, spp=REFL_SPP)
        refl = mb.render_mitsuba(d, REFL_SPP, seed=90 + k)
        vol_target = np.where(mask[..., None], target - refl, 0.0).astype(np.float32)
        inter = {s: _medium([START_ALBEDO] * 3, [START_SIGMA_T] * 3) for s in food}
        d = mb.photo_to_mitsuba_dict(pdir, ph, bsdfs=vol_bs, interiors=inter, integrator=INVERSE, spp=spp)
        sc = mi.load_dict(d)
        params = mi.traverse(sc)
        keys = {s: [k_[:-len(".albedo.value.value")] for k_ in params.keys()
                    if k_.endswith(".albedo.value.value") and any(k_.startswith(f"obj_{i}_")
                                                                     for i in _objects_of(recipe, s))]
                for s in food}
        params.keep([f"{m}.{q}.value.value" for s in food for m in keys[s] for q in ("albedo", "sigma_t")])
        m3 = np.repeat(mask[..., None], 3, -1).astype(np.float32)
        hi = 1.5 * float(vol_target[mask].max())
        scenes.append((ph, sc, params, keys, mi.TensorXf(vol_target), mi.TensorXf(m3), float(mask.sum()), hi))
    log(f"  mitsuba: {len(scenes)} fit photos loaded, reflection layers rendered ({time.perf_counter() - t0:.1f} s)",
        flush=True)
    it, last, losses = 0, 0.0, []
    while True:
        el = time.perf_counter() - t0
        if el + last > seconds:
            break
        t_it = time.perf_counter()
        total = 0.0
        for j, (ph, sc, params, keys, tgt, m3, n, hi) in enumerate(scenes):
            for s in food:
                # clipped in the mapping (albedo in [0, 0.999..], sigma_t in [1e-3, 50] /mm), not
                # by resetting the latent, so Adam's moments stay as they are
                alb = 1.0 - dr.exp(dr.clip(opt[f"{s}.u"], math.log(1e-5), 0.0))
                st = dr.exp(dr.clip(opt[f"{s}.v"], math.log(1e-3), math.log(50.0)))
                for m in keys[s]:
                    params[f"{m}.albedo.value.value"] = alb
                    params[f"{m}.sigma_t.value.value"] = st
            params.update()
            img = mi.render(sc, params, spp=spp, seed=it * len(scenes) + j)
            # L1 on pixels clamped to 1.5x the photo's brightest masked pixel: chromatic media
            # make volpath-style estimators throw rare huge samples (references/README.md); an
            # unclamped L2 turned them into gradient spikes that drove Adam away (loss 0.08 ->
            # 3.2 on chicken-slab). Measured there at 392 s: L1 holdout 5.70, clamped L2 7.21.
            img = dr.minimum(img, hi)
            loss = dr.sum(dr.abs(img - tgt) * m3, axis=None) / (3.0 * n)
            dr.backward(loss)
            total += float(np.asarray(loss).reshape(-1)[0])
        opt.step()
        losses.append(total)
        last = time.perf_counter() - t_it
        it += 1
        if it % 10 == 0:
            now = "; ".join(f"{s} albedo {_fmt(1 - np.exp(_np(opt[f'{s}.u'])))} sigma_t {_fmt(np.exp(_np(opt[f'{s}.v'])))}"
                            for s in food)
            log(f"  mitsuba: iteration {it}, loss {total:.4g}, {time.perf_counter() - t0:.0f} s; {now}", flush=True)
    media = {}
    for s in food:
        u = np.clip(np.array(opt[f"{s}.u"]).reshape(-1)[:3], math.log(1e-5), 0.0)
        v = np.clip(np.array(opt[f"{s}.v"]).reshape(-1)[:3], math.log(1e-3), math.log(50.0))
        alb, st = 1.0 - np.exp(u), np.exp(v)
        media[s] = {"albedo": alb.tolist(), "sigma_t_mm": st.tolist(),
                    "sigma_s_prime_mm": (alb * st).tolist(), "sigma_a_mm": ((1 - alb) * st).tolist()}
    return {"method": "Mitsuba 3 prbvolpath + Adam", "wall_s": time.perf_counter() - t0, "iterations": it,
            "media": media, "loss_first": losses[0] if losses else None, "loss_last": losses[-1] if losses else None}


def _np(x):
    return np.array(x).reshape(-1)[:3]


def _fmt(v):
    return ", ".join(f"{x:.3g}" for x in v)


def _objects_of(recipe, slot):
    return [i for i, o in enumerate(recipe["objects"]) if o["slot"] == slot]


def evaluate_mitsuba(pdir: Path, recipe: dict, media: dict, eval_spp: int, out: Path) -> dict:
    """Render every photo with the fitted media by the references' estimator; mean CIEDE2000 in the mask."""
    from lookdev.tools.metrics import compare

    fitted = dict(recipe, slots={s: (dict(v, coeffs=(media[s]["sigma_s_prime_mm"], media[s]["sigma_a_mm"]))
                                     if s in media else v) for s, v in recipe["slots"].items()})
    for s in media:
        fitted["slots"][s].pop("medium", None)
    q = B.Quality()
    scale = eval_spp / q.med_spp
    rows = {}
    for k, p in enumerate(recipe["photos"]):
        target, mask = _load_target(pdir, p["name"])
        _, albedo, normal = B.aux_images(pdir, p["name"], fitted, q.aux_spp)
        img = B.denoise(B.render_passes(pdir, p["name"], fitted, q, seed=500 + k, scale_spp=scale), albedo, normal)
        B.write_exr(out / f"mitsuba-{p['name']}.exr", img)
        rows[p["name"]] = (p["role"], compare(target, img, mask).delta_e2000_mean)
    return rows


def _summary(photos: dict, role: str):
    v = [e for r, e in photos.values() if r == role and e is not None]
    return (sum(v) / len(v), max(v)) if v else (float("nan"), float("nan"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packet", type=Path, help="a reference packet folder (references/<name>)")
    ap.add_argument("--seconds", type=float, default=None,
                    help="Mitsuba's wall-time budget (default: the time lookdev fit took)")
    ap.add_argument("--skip-lookdev", action="store_true", help="only Mitsuba (needs --seconds)")
    ap.add_argument("--lookdev-out", type=Path, default=None,
                    help="reuse the fit.json of an earlier `lookdev fit` run of this command (needs --seconds: "
                         "the wall time it printed)")
    ap.add_argument("--cold-cache", action="store_true", help="lookdev fit without its JAX compile cache")
    ap.add_argument("--lr", type=float, default=0.1, help="Adam learning rate (log space)")
    ap.add_argument("--spp", type=int, default=8, help="Mitsuba spp per photo and iteration")
    ap.add_argument("--eval-spp", type=int, default=512, help="volume spp of the evaluation renders")
    ap.add_argument("--eval-truth", action="store_true",
                    help="also render the TRUE media by the same evaluation (the floor of its noise and bias)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/lookdev-fit-vs-mitsuba"))
    a = ap.parse_args(argv)
    pdir = a.packet.resolve()
    recipe = _recipe(pdir)
    out = a.out / pdir.name
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    truth = json.loads((pdir / "truth.json").read_text())
    rows = []
    if a.lookdev_out is not None:
        if a.seconds is None:
            ap.error("--lookdev-out needs --seconds")
        ld = lookdev_rows(a.lookdev_out / "fit.json", a.seconds, "(reused) " + str(a.lookdev_out))
        rows.append(ld)
    elif not a.skip_lookdev:
        print(f"lookdev fit {pdir.name} ...", flush=True)
        ld = run_lookdev(pdir, out / "lookdev", a.cold_cache)
        print(f"  lookdev: {ld['wall_s']:.1f} s, {ld['iterations']} steps, {ld['status']}", flush=True)
        rows.append(ld)
    elif a.seconds is None:
        ap.error("--skip-lookdev needs --seconds")
    budget = a.seconds if a.seconds is not None else rows[0]["wall_s"]
    print(f"mitsuba fit {pdir.name}, budget {budget:.1f} s ...", flush=True)
    ms = fit_mitsuba(pdir, recipe, budget, a.lr, a.spp)
    print(f"  mitsuba: {ms['wall_s']:.1f} s, {ms['iterations']} iterations; evaluating ...", flush=True)
    ms["photos"] = evaluate_mitsuba(pdir, recipe, ms["media"], a.eval_spp, out)
    rows.append(ms)
    if a.eval_truth:
        tm = {s: {"sigma_s_prime_mm": t["sigma_s_prime_mm"], "sigma_a_mm": t["sigma_a_mm"]}
              for s, t in truth["slots"].items() if t["kind"] == "translucent"}
        (out / "truth").mkdir()
        rows.append({"method": "(true medium, same evaluation)", "wall_s": 0.0, "iterations": 0,
                     "photos": evaluate_mitsuba(pdir, recipe, tm, a.eval_spp, out / "truth")})

    hdr = f"{'method':<30} {'wall s':>7} {'iters':>6} {'fit dE (worst)':>15} {'holdout dE (worst)':>19}"
    print(f"\n{pdir.name} (mean CIEDE2000 inside the photo mask)\n{hdr}\n{'-' * len(hdr)}")
    for r in rows:
        (fm, fw), (hm, hw) = _summary(r["photos"], "fit"), _summary(r["photos"], "holdout")
        print(f"{r['method']:<30} {r['wall_s']:>7.1f} {r['iterations']:>6} {fm:>7.2f} ({fw:.2f}) {hm:>10.2f} ({hw:.2f})")
    print("\nfitted media (mm^-1) against the truth:")
    for s, m in ms["media"].items():
        t = truth["slots"][s]
        f3 = lambda v: ", ".join(f"{x:.3g}" for x in v)  # noqa: E731
        print(f"  {s}: sigma_s' {f3(m['sigma_s_prime_mm'])} (truth {f3(t['sigma_s_prime_mm'])}); "
              f"sigma_a {f3(m['sigma_a_mm'])} (truth {f3(t['sigma_a_mm'])})")
    (out / "summary.json").write_text(json.dumps({"packet": pdir.name, "budget_s": budget, "rows": rows,
                                                  "eval_spp": a.eval_spp, "spp": a.spp, "lr": a.lr,
                                                  "inverse_integrator": INVERSE}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
