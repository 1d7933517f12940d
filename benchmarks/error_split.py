"""Split a fitted look's error on a reference packet into its reflection layer and its volume.

    python benchmarks/error_split.py references/chicken-slab --preset materials/lobes/chicken-two-lobe.toml
           [--bind ketchup=FILE] [--erode 4] [--spp 64] [--quality draft] [--png-dir /tmp/error-split]

For the packets of ``references/build.py`` (the recipe named as the packet's folder). The
references are the sum of two path-traced passes (references/README.md, ``references/build.py``):
a volume pass (index-matched boundary) and a GGX reflection pass (``roughplastic``, black base,
``path`` max_depth 2). This script renders that reflection pass again for each photo of the
packet (Mitsuba 3, ``--spp`` samples, cheap: surface only), and splits lookdev's render of the
fitted presets into the same two layers (``model.shade_terms``): volume = ``coated`` (base, Gummi,
depth tint; the coat's base share), reflection = ``cards + specular``. Inside the photo mask eroded
by ``--erode`` px (the silhouette band is another helper's) it prints, per photo, mean CIEDE2000 of

- ``total``     photo against lookdev (volume + reflection): what ``benchmarks/fit.py`` reports
- ``volume``    photo against lookdev's volume + Mitsuba's reflection pass (the error left if
                lookdev's reflection were exact): the volume's share
- ``refl``      photo against (photo - Mitsuba reflection) + lookdev's reflection (the error left
                if lookdev's volume were exact): the reflection layer's share

the reflection layers' mean linear luminance (Mitsuba, lookdev), and, per region (by the
shaded point's direct irradiance: ``lit`` above half the photo's 90th percentile, ``shadow``
below a tenth of it, ``mid`` between; and by the face the normal points along), the pixels and
mean ΔE00, ΔL*, Δa*, Δb* (lookdev's volume + Mitsuba reflection minus the photo). PNG ΔE maps
(total, volume, refl) go to ``--png-dir``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def erode(mask: np.ndarray, px: int) -> np.ndarray:
    """(H, W) bool mask eroded by ``px`` pixels (4-neighbour steps; the image border counts as outside)."""
    m = np.asarray(mask, bool).copy()
    for _ in range(px):
        p = np.pad(m, 1, constant_values=False)
        m = m & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
    return m


def reflection_pass(packet_dir: Path, photo: str, spp: int, seed: int = 3) -> np.ndarray:
    """(H, W, 3) float32 linear Rec.709: the reference's GGX reflection pass of ``photo`` rendered
    again (``references.build.passes_for``'s "reflection" pass, same scene dict), ``spp`` samples."""
    from references import build as rb
    from lookdev.extras import mitsuba_bridge as mb

    recipes = {r["name"]: r for r in rb.RECIPES}
    if packet_dir.name not in recipes:   # the reflection pass is rebuilt from the packet's recipe
        raise SystemExit(f"{packet_dir}: not a packet of references/build.py (recipes: {', '.join(recipes)})")
    recipe = recipes[packet_dir.name]
    (refl,) = [p for p in rb.passes_for(recipe) if p[0] == "reflection"]
    _, bs, inter, integ, _ = refl
    d = mb.photo_to_mitsuba_dict(packet_dir, photo, bsdfs=bs, interiors=inter, integrator=integ, spp=spp)
    img = mb.render_mitsuba(d, spp, seed=seed)
    return np.where(np.isfinite(img), img, 0.0).astype(np.float32)


def lookdev_layers(pk, ph, presets, quality: str):
    """lookdev's (volume, reflection) images (H, W, 3) float32 premultiplied, the per-pixel direct
    irradiance luminance (H, W) and mean normal (H, W, 3) of the shaded points, and the coverage."""
    import jax.numpy as jnp

    from lookdev import shading
    from lookdev.geometry.scene import build_scene
    from lookdev.shading import model

    st = shading.build_static(pk, build_scene(pk), ph, presets, quality)
    params = shading.preset_params(presets, st, pk.units)
    t = model.shade_terms(params, st)
    vol = np.asarray(model.resolve(t["coated"], st))
    refl = np.asarray(model.resolve(t["cards"] + t["specular"], st))
    lum = jnp.asarray(st.e_diffuse) @ jnp.asarray([0.2126, 0.7152, 0.0722], jnp.float32)
    e = np.asarray(model.resolve(jnp.repeat(lum[:, None], 3, 1), st))[..., 0]
    n = np.asarray(model.resolve(st.nrm, st))
    return vol, refl, e, n, np.asarray(shading.coverage(st))


FACES = {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1), "+z": (2, 1), "-z": (2, -1)}


def split_photo(pk, ph, presets, spp: int, erode_px: int, quality: str, png_dir: Path | None) -> dict:
    from lookdev.io.packet import load_photo_and_mask
    from lookdev.tools.metrics import delta_e2000, linear_to_lab

    photo, mask = load_photo_and_mask(pk, ph)
    inner = erode(mask, erode_px)
    vol, refl_l, e, nrm, cov = lookdev_layers(pk, ph, presets, quality)
    refl_m = reflection_pass(Path(pk.root), ph.name, spp)
    de_total = delta_e2000(photo, vol + refl_l)
    de_vol = delta_e2000(photo, vol + refl_m)
    de_refl = delta_e2000(photo, photo - refl_m + refl_l)
    lab_p, lab_v = linear_to_lab(photo), linear_to_lab(vol + refl_m)
    y = lambda im: im @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731
    p90 = np.percentile(e[inner], 90) if inner.any() else 0.0
    regions = {"lit": e > 0.5 * p90, "mid": (e <= 0.5 * p90) & (e >= 0.1 * p90), "shadow": e < 0.1 * p90}
    ax = np.argmax(np.abs(nrm), -1)
    for f, (a, s) in FACES.items():
        regions[f] = (ax == a) & (np.sign(nrm[..., a]) == s)
    reg = {}
    for name, r in regions.items():
        r = r & inner
        if r.sum() < 10:
            continue
        d = (lab_v - lab_p)[r].mean(0)
        reg[name] = {"px": int(r.sum()), "dE": float(de_vol[r].mean()), "dL": float(d[0]), "da": float(d[1]),
                     "db": float(d[2]), "dE_total": float(de_total[r].mean())}
    row = {"photo": ph.name, "role": ph.role, "pixels": int(inner.sum()),
           "total": float(de_total[inner].mean()), "volume": float(de_vol[inner].mean()),
           "refl": float(de_refl[inner].mean()), "total_full_mask": float(de_total[mask].mean()),
           "refl_lum_mitsuba": float(y(refl_m)[inner].mean()), "refl_lum_lookdev": float(y(refl_l)[inner].mean()),
           "photo_lum": float(y(photo)[inner].mean()), "vol_lum_lookdev": float(y(vol)[inner].mean()),
           "refl_lum_max_mitsuba": float(y(refl_m)[inner].max()), "refl_lum_max_lookdev": float(y(refl_l)[inner].max()),
           "regions": reg}
    if png_dir is not None:
        png_dir.mkdir(parents=True, exist_ok=True)
        _save_maps(png_dir / f"{Path(pk.root).name}-{ph.name}.png", [de_total, de_vol, de_refl], inner,
                   [photo, vol + refl_l, refl_m * 4, refl_l * 4])
    return row


def _save_maps(path: Path, maps, mask, images) -> None:
    """One PNG: the photo, lookdev, the two reflection layers (x4), then the three ΔE maps (0-10)."""
    from lookdev.io.images import srgb_encode
    from lookdev.tools.metrics import heat_map_rgb

    tiles = [np.clip(srgb_encode(im), 0, 1) for im in images]
    tiles += [heat_map_rgb(np.where(mask, m, np.nan)) for m in maps]
    row = np.concatenate([np.pad(t[..., :3], ((2, 2), (2, 2), (0, 0))) for t in tiles], 1)
    from PIL import Image

    from lookdev.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        Image.fromarray((np.clip(row, 0, 1) * 255).astype(np.uint8)).save(tmp, format="PNG")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packet")
    ap.add_argument("--preset", required=True, help="preset for every food slot")
    ap.add_argument("--bind", action="append", default=[], help="SLOT=FILE (overrides --preset for that slot)")
    ap.add_argument("--erode", type=int, default=4)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--quality", default="draft")
    ap.add_argument("--png-dir", default=None)
    ap.add_argument("--photos", default=None, help="comma list (default: all)")
    a = ap.parse_args()
    from lookdev.io.packet import load_packet
    from lookdev.io.preset import load_preset
    from references import board_binds

    from lookdev.io.errors import LookdevError

    try:
        pk = load_packet(a.packet)
    except LookdevError as e:
        print(f"error_split: {e}", file=sys.stderr)
        return 2
    binds = dict(board_binds(a.packet))
    binds.update(dict(b.split("=", 1) for b in a.bind))
    presets = {s: load_preset(binds.get(s, a.preset)) for s in pk.slots}
    names = a.photos.split(",") if a.photos else [p.name for p in pk.photos]
    for ph in pk.photos:
        if ph.name not in names:
            continue
        r = split_photo(pk, ph, presets, a.spp, a.erode, a.quality, Path(a.png_dir) if a.png_dir else None)
        print(f"{r['photo']:<10} {r['role']:<8} px {r['pixels']:>5}  total {r['total']:.2f} (full mask "
              f"{r['total_full_mask']:.2f})  volume {r['volume']:.2f}  refl {r['refl']:.2f}  | Y photo "
              f"{r['photo_lum']:.4f} vol {r['vol_lum_lookdev']:.4f}  refl mitsuba {r['refl_lum_mitsuba']:.4f} "
              f"(max {r['refl_lum_max_mitsuba']:.3f}) lookdev {r['refl_lum_lookdev']:.4f} (max {r['refl_lum_max_lookdev']:.3f})")
        for n, g in r["regions"].items():
            print(f"    {n:<7} px {g['px']:>5}  dE(vol) {g['dE']:.2f} (total {g['dE_total']:.2f})  "
                  f"dL {g['dL']:+.2f} da {g['da']:+.2f} db {g['db']:+.2f}")
        print("JSON " + json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
