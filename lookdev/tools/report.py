"""``lookdev report``: render every photo of a batch of packets and compare with the photos.

Flow (see docs/report.md for the report.json schema):

1. :func:`discover_packets` expands the command's paths into packet folders.
2. The client *plans* each packet (:func:`plan_packet`): loads packet.toml, resolves one
   preset per slot, hashes the packet's and presets' bytes into a cache key. A packet that
   fails here becomes an error row; the batch goes on.
3. Packets whose key has a complete entry in ``REPORTDIR/.cache/KEY.json`` are not rendered.
   The others run :func:`evaluate_packet` — in this process, in a spawn process pool
   (``--workers N``; JAX is not fork-safe) or as Dask tasks (``--scheduler``). It renders
   and compares one photo at a time (two side by side, in threads, when packets run in this
   process) and returns metrics plus PNG *bytes*, so workers never
   write into REPORTDIR: the client writes every file (atomically), then frees the bytes.
4. Pass/fail is applied on the client (thresholds are not part of the cache key), then
   report.json and index.html are written.

Exit status: 0 every photo passed, 1 a threshold failed or a packet errored, 2 the command
could not run (presets folder missing, no packets, bad --bind, unreachable scheduler).
"""
from __future__ import annotations

import hashlib
import io
import json
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..io.atomic import atomic_write_bytes, atomic_write_text
from ..io.errors import LookdevError, LookdevWarning
from ..io.preset import binds_for, parse_binds
from .metrics import HEAT_MAX, METRICS_VERSION, colour_bar_svg, compare, heat_map_rgb

REPORT_FORMAT = "lookdev-report/1"
IMAGE_KINDS = ("reference", "render", "delta_e")
TURNTABLE_FRAMES = 8


def lookdev_version() -> str:
    """The package version (from its metadata, like ``lookdev --version``)."""
    from .. import __version__

    return __version__


# --------------------------------------------------------------------------- inputs


def discover_packets(paths: list[Path]) -> list[Path]:
    """Packet folders from paths that are packet folders, packet.toml files or folders of packets."""
    out: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_file() and p.name == "packet.toml":
            p = p.parent
        if not p.exists():
            raise LookdevError("packet path does not exist", file=p)
        if (p / "packet.toml").is_file():
            out.append(p)
            continue
        if not p.is_dir():
            raise LookdevError("not a packet folder (no packet.toml) nor a folder of packets", file=p)
        kids = sorted(c for c in p.iterdir() if c.is_dir() and not c.name.startswith(".") and (c / "packet.toml").is_file())
        if not kids:
            raise LookdevError("no packet.toml in this folder or its sub-folders", file=p)
        out.extend(kids)
    seen, uniq = set(), []
    for p in out:  # the same packet named twice is reported once
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            uniq.append(p)
    return uniq


# --------------------------------------------------------------------------- cache key


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def packet_files(packet) -> list[Path]:
    """Every file a packet references (packet.toml first), without duplicates."""
    files = [packet.file]
    files += [o.mesh for o in packet.objects]
    for ph in packet.photos:
        files.append(ph.file)
        if ph.mask is not None:
            files.append(ph.mask)
        files += [c.image for c in ph.cards if c.image is not None]
    return list(dict.fromkeys(Path(f) for f in files))


def packet_digest(packet) -> str:
    """Hash of packet.toml and the bytes of every file it references (paths relative to the packet)."""
    h = hashlib.sha256()
    root = Path(packet.root)
    for f in packet_files(packet):
        try:
            rel = str(Path(f).resolve().relative_to(root))
        except ValueError:
            rel = str(f)
        h.update(rel.encode() + b"\0" + _sha(Path(f).read_bytes()).encode() + b"\n")
    return h.hexdigest()


def preset_digest(preset) -> str:
    if preset.file is not None and Path(preset.file).is_file():
        return _sha(Path(preset.file).read_bytes())
    from ..io.preset import dumps

    return _sha(dumps(preset).encode())


def cache_key(packet, presets: dict, settings: dict) -> str:
    doc = {"packet": packet_digest(packet), "presets": {s: preset_digest(p) for s, p in sorted(presets.items())},
           "settings": settings}
    return _sha(json.dumps(doc, sort_keys=True).encode())[:32]


# --------------------------------------------------------------------------- per packet


@dataclass
class Job:
    """What a worker needs to evaluate one packet (plain, picklable)."""

    packet_dir: str
    presets_dir: str | None
    bind: dict[str, str]
    quality: str
    scale: float
    key: str = ""


@dataclass
class Plan:
    path: Path
    name: str
    job: Job | None = None
    key: str = ""
    error: str | None = None
    presets: dict = field(default_factory=dict)  # slot -> Preset (client side only)


def render_settings(quality: str, scale: float) -> dict:
    return {"lookdev": lookdev_version(), "quality": quality, "scale": float(scale),
            "metrics_version": METRICS_VERSION, "heat_max": HEAT_MAX}


def _packet_name_guess(path: Path) -> str:
    try:
        import tomllib

        n = tomllib.loads((path / "packet.toml").read_text("utf-8")).get("name")
        if isinstance(n, str) and n:
            return n
    except Exception:
        pass
    return path.name


def plan_packet(path: Path, presets_dir: Path | None, binds: dict, quality: str, scale: float) -> Plan:
    """Load a packet and its presets on the client and compute its cache key; errors become ``Plan.error``."""
    from ..io.packet import load_packet
    from .rendering import load_presets_for

    try:
        with warnings.catch_warnings():  # evaluate_packet records the packet's warnings for the report
            warnings.simplefilter("ignore", LookdevWarning)
            pk = load_packet(path)
        bind = binds_for(binds, pk.name)
        presets = load_presets_for(pk, presets_dir, bind)
        key = cache_key(pk, presets, render_settings(quality, scale))
    except LookdevError as e:
        return Plan(path=path, name=_packet_name_guess(path), error=str(e))
    except Exception as e:  # a bug or an unreadable file must not stop the batch
        return Plan(path=path, name=_packet_name_guess(path), error=f"{type(e).__name__}: {e}")
    job = Job(packet_dir=str(path), presets_dir=str(presets_dir) if presets_dir else None,
              bind={k: str(v) for k, v in bind.items()}, quality=quality, scale=float(scale), key=key)
    return Plan(path=path, name=pk.name, job=job, key=key, presets=presets)


def png_bytes(rgb: np.ndarray, encoded: bool = False) -> bytes:
    """8-bit PNG of a linear (H, W, 3) image (sRGB-encoded here) or of display values already in [0, 1]."""
    from PIL import Image

    from ..io.images import srgb_encode

    img = np.asarray(rgb, np.float32) if encoded else srgb_encode(rgb)
    img8 = np.ascontiguousarray((np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8))
    buf = io.BytesIO()
    Image.fromarray(img8, "RGB").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def _resize_to(photo: np.ndarray, mask: np.ndarray, shape: tuple[int, int]):
    """Bring the photo and mask to the render's (H, W) when --resolution scaled it."""
    if photo.shape[:2] == tuple(shape):
        return photo, mask
    from ..io.images import resize_area

    return resize_area(photo, shape), resize_area(mask.astype(np.float32), shape) >= 0.5


def _preset_info(presets: dict) -> dict:
    return {s: {"name": p.name, "description": p.description, "file": str(p.file) if p.file else None}
            for s, p in sorted(presets.items())}


PHOTO_THREADS = 2   # photos rendered side by side when packets run in this process (numpy and XLA release the GIL)


def evaluate_packet(job: Job, render_fn: Callable | None = None,
                    on_photo: Callable[[str], None] | None = None, threads: int = 1) -> dict:
    """Render and compare every photo of one packet. Never raises: failures become ``status: error``.

    Returns a plain dict (picklable, for process pools and Dask): packet fields, per-photo
    metrics, and per photo ``png`` = {kind: PNG bytes} for kinds in :data:`IMAGE_KINDS`, in the
    packet's photo order. ``threads`` photos are rendered at a time (the packet's scene is built
    once, before), and their images released photo by photo, so memory is bounded by
    ``threads`` photos.
    """
    t0 = time.perf_counter()
    out: dict[str, Any] = {"name": Path(job.packet_dir).name, "path": job.packet_dir, "status": "ok", "error": None,
                           "description": "", "objects": [], "presets": {}, "photos": [], "key": job.key}
    caught = warnings.catch_warnings(record=True)
    log = caught.__enter__()
    warnings.simplefilter("always", LookdevWarning)
    try:
        return _evaluate(job, render_fn, on_photo, out, t0, threads)
    finally:
        caught.__exit__(None, None, None)
        out["warnings"] = list(dict.fromkeys(str(w.message) for w in log if issubclass(w.category, LookdevWarning)))


def _evaluate(job: Job, render_fn, on_photo, out: dict, t0: float, threads: int = 1) -> dict:
    try:
        from ..io.packet import load_packet, load_photo_and_mask
        from .rendering import RenderCache, load_presets_for
        from .rendering import render as default_render

        render_fn = render_fn or default_render
        # the real renderer reuses the packet's scene across its photos; an injected one gets the plain API
        extra = {"cache": RenderCache()} if render_fn is default_render else {}
        pk = load_packet(job.packet_dir)
        out.update(name=pk.name, description=pk.description,
                   objects=[{"name": o.name, "slot": o.slot, "mesh": _rel(o.mesh, pk.root)} for o in pk.objects])
        presets = load_presets_for(pk, Path(job.presets_dir) if job.presets_dir else None,
                                   {k: Path(v) for k, v in job.bind.items()})
        out["presets"] = _preset_info(presets)
        if extra and threads > 1 and len(pk.photos) > 1:
            extra["cache"].scene(pk)   # built once, before the threads share it
    except Exception as e:
        out.update(status="error", error=_err_text(e), seconds=time.perf_counter() - t0)
        return out

    def one(ph) -> dict:
        row: dict[str, Any] = {"name": ph.name, "role": ph.role, "file": _rel(ph.file, pk.root), "status": "ok",
                               "error": None}
        t1 = time.perf_counter()
        try:
            res = render_fn(pk, ph.name, presets, quality=job.quality, scale=job.scale, **extra)
            # what the camera saw: the premultiplied render over the photo's background (its dome), so a
            # partly covered mask pixel compares like with like; a render_fn without picture() gives image
            img = np.asarray(res.picture() if hasattr(res, "picture") else res.image, np.float32)
            photo, mask = _resize_to(*load_photo_and_mask(pk, ph), img.shape[:2])
            cmp = compare(photo, img, mask)
            row.update(cmp.scalars())
            row["height"], row["width"] = int(img.shape[0]), int(img.shape[1])
            row["png"] = {"reference": png_bytes(photo), "render": png_bytes(img),
                          "delta_e": png_bytes(heat_map_rgb(cmp.delta_e_map), encoded=True)}
            del res, img, photo, mask, cmp
        except Exception as e:
            row.update(status="error", error=_err_text(e))
        row["seconds"] = time.perf_counter() - t1
        if extra:  # keep the scene, drop the static buffers: memory stays at ``threads`` photos
            extra["cache"].statics.clear()
        return row

    def rows():
        if threads < 2 or len(pk.photos) < 2 or not extra:   # an injected render_fn runs one photo at a time
            yield from map(one, pk.photos)
            return
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(threads, len(pk.photos))) as ex:
            yield from ex.map(one, pk.photos)   # in photo order

    for ph, row in zip(pk.photos, rows()):
        if row["status"] == "error":
            out["status"], out["error"] = "error", out["error"] or f"photo {ph.name}: {row['error']}"
        out["photos"].append(row)
        if on_photo is not None:
            on_photo(ph.name)
    out["seconds"] = time.perf_counter() - t0
    return out


def _rel(p, root) -> str:
    try:
        return str(Path(p).resolve().relative_to(Path(root)))
    except ValueError:
        return str(p)


def _err_text(e: BaseException) -> str:
    if isinstance(e, LookdevError):
        return str(e)
    tb = traceback.extract_tb(e.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
    return f"internal error: {type(e).__name__}: {e}{where}"


# --------------------------------------------------------------------------- writing results


def _image_dir(name: str, key: str) -> str:
    return f"images/{name}-{key[:12]}"


def store_result(outdir: Path, result: dict) -> dict:
    """Write a worker's PNG bytes under REPORTDIR/images/, replace them by relative paths, cache the entry."""
    result = dict(result)
    key = result.get("key", "")
    rel_dir = _image_dir(result["name"], key or "nokey")
    photos = []
    for row in result.get("photos", []):
        row = dict(row)
        pngs = row.pop("png", None)
        if pngs:
            row["images"] = {}
            for kind in IMAGE_KINDS:
                rel = f"{rel_dir}/{row['name']}.{kind}.png"
                atomic_write_bytes(outdir / rel, pngs[kind])
                row["images"][kind] = rel
        photos.append(row)
    result["photos"] = photos
    if key and result["status"] == "ok":  # errors are not cached: the cause may be transient
        atomic_write_text(outdir / ".cache" / f"{key}.json", json.dumps(result, indent=1, sort_keys=True))
    return result


def cached_result(outdir: Path, key: str) -> dict | None:
    """The cached entry for ``key`` if it exists, is readable and all its images are still there."""
    f = outdir / ".cache" / f"{key}.json"
    if not f.is_file():
        return None
    try:
        res = json.loads(f.read_text("utf-8"))
    except (OSError, ValueError):
        return None
    if res.get("key") != key or res.get("status") != "ok":
        return None
    for row in res.get("photos", []):
        for rel in (row.get("images") or {}).values():
            if not (outdir / rel).is_file():
                return None
    return res


def apply_thresholds(result: dict, max_delta_e: float, max_holdout_delta_e: float) -> dict:
    """Set each photo's ``threshold`` and ``pass`` (mean ΔE2000 <= threshold for its role)."""
    for row in result.get("photos", []):
        thr = max_holdout_delta_e if row.get("role") == "holdout" else max_delta_e
        row["threshold"] = thr
        row["pass"] = bool(row.get("status") == "ok" and row.get("delta_e2000_mean") is not None
                           and row["delta_e2000_mean"] <= thr)
    result["pass"] = bool(result["status"] == "ok" and all(r["pass"] for r in result.get("photos", [])))
    return result


def _error_result(plan: Plan, error: str) -> dict:
    return {"name": plan.name, "path": str(plan.path), "status": "error", "error": error, "description": "",
            "objects": [], "presets": _preset_info(plan.presets), "photos": [], "key": plan.key, "cached": False,
            "warnings": []}


# --------------------------------------------------------------------------- presets: fit history, turntables


def _fit_json_for(preset) -> Path | None:
    prov = preset.provenance or {}
    base = Path(preset.file).parent if preset.file else Path(".")
    cand = prov.get("fit_json")
    if isinstance(cand, str) and cand:
        p = Path(cand)
        p = p if p.is_absolute() else base / p
        if p.is_file():
            return p
    if preset.file and (base / "fit.json").is_file():
        return base / "fit.json"
    return None


def _fit_history(outdir: Path, fj: Path, rel_dir: str, notes: list) -> dict:
    """What `lookdev fit` left in its OUTDIR: fit.json scalars, loss.png, per photo reference/before/after PNGs."""
    fit: dict[str, Any] = {"fit_json": str(fj), "summary": {}, "loss": None, "photos": []}
    data: dict = {}
    try:
        data = json.loads(fj.read_text("utf-8"))
        if not isinstance(data, dict):
            data = {}
    except (OSError, ValueError) as e:
        notes.append(f"fit.json unreadable: {e}")
    fit["summary"] = {k: v for k, v in data.items() if isinstance(v, (str, int, float, bool))}
    if isinstance(data.get("loss"), dict):
        fit["summary"].update({f"loss_{k}": v for k, v in data["loss"].items() if isinstance(v, (int, float))})

    def copy(f: Path) -> str | None:
        if not f.is_file():
            return None
        rel = f"{rel_dir}/{f.name}"
        atomic_write_bytes(outdir / rel, f.read_bytes())
        return rel

    fit["loss"] = copy(fj.parent / "loss.png")
    rows = [r for r in data.get("photos", []) if isinstance(r, dict) and isinstance(r.get("name"), str)]
    if not rows:  # no per-photo table: fall back to the PNG names fit writes (PHOTO.before.png)
        rows = [{"name": f.name[: -len(".before.png")]} for f in sorted(fj.parent.glob("*.before.png"))]
    for r in rows:
        name = r["name"]
        if "/" in name or name.startswith("."):
            continue
        fit["photos"].append({
            "name": name, "role": r.get("role"),
            "delta_e2000_mean_before": r.get("delta_e2000_mean_before"),
            "delta_e2000_mean_after": r.get("delta_e2000_mean_after"),
            "images": {k: rel for k in ("reference", "before", "after")
                       if (rel := copy(fj.parent / f"{name}.{k}.png")) is not None}})
    return fit


def preset_section(outdir: Path, preset, turntable: bool, frames: int = TURNTABLE_FRAMES) -> dict:
    """Per-preset entry: identity, fit history (copied loss/before/after PNGs), turntable strip or a note."""
    digest = preset_digest(preset)
    rel_dir = f"presets/{preset.name}-{digest[:12]}"
    info: dict[str, Any] = {"name": preset.name, "description": preset.description,
                            "file": str(preset.file) if preset.file else None, "sha256": digest,
                            "fit": None, "turntable": None, "notes": []}
    from ..interchange.mtlx import report_export

    # the preset as a MaterialX document for the shot's renderer (None without the extra)
    info["export"] = report_export(preset, outdir)
    fj = _fit_json_for(preset)
    if fj is not None:
        # one copy per fit OUTDIR, however many of its slot presets the batch uses
        info["fit"] = _fit_history(outdir, fj, f"fits/{_sha(fj.read_bytes())[:12]}", info["notes"])
    if turntable:
        try:
            from . import gallery

            strip_fn = getattr(gallery, "turntable_strip")
        except (ImportError, AttributeError):
            strip_fn = None
        if strip_fn is None:
            info["notes"].append("turntable skipped: this lookdev has no gallery.turntable_strip")
        else:
            try:
                strip = strip_fn(preset, frames)
                rel = f"{rel_dir}/turntable.png"
                if isinstance(strip, (bytes, bytearray)):
                    data = bytes(strip)
                elif isinstance(strip, (str, Path)):
                    data = Path(strip).read_bytes()
                else:
                    data = png_bytes(np.asarray(strip, np.float32)[..., :3])
                atomic_write_bytes(outdir / rel, data)
                info["turntable"] = rel
            except Exception as e:
                info["notes"].append(f"turntable failed: {_err_text(e)}")
    return info


# --------------------------------------------------------------------------- the batch


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=Console(stderr=True), disable=not enabled, transient=False)


def run_report(packets: list[Path], presets_dir: Path | None, output: Path, *, bind: list[str] | None = None,
               workers: int = 1, max_delta_e: float = 2.0, max_holdout_delta_e: float = 3.0,
               turntable: bool = False, scheduler: str | None = None, scale: float = 1.0,
               quality: str = "final", render_fn: Callable | None = None, progress: bool = True) -> dict:
    """Run a validation batch and write REPORTDIR/report.json and index.html. Returns the report dict.

    ``report["summary"]["exit_status"]`` is 0 (all passed) or 1 (a failure or an errored packet).
    Raises LookdevError (exit status 2) when the batch cannot run at all.
    ``render_fn`` replaces :func:`lookdev.tools.rendering.render` (same signature); with ``workers > 1`` or
    ``scheduler`` it must be picklable (a module-level function).
    """
    from .report_html import write_index

    t0 = time.perf_counter()
    if presets_dir is not None and not Path(presets_dir).is_dir():
        raise LookdevError("presets folder does not exist", file=presets_dir, key="--presets")
    if not scale > 0:
        raise LookdevError(f"--resolution must be > 0, got {scale}", key="--resolution")
    if workers < 1:
        raise LookdevError(f"--workers must be >= 1, got {workers}", key="--workers")
    binds = parse_binds(bind, per_packet=True)
    paths = discover_packets(packets)
    output = Path(output)
    try:
        output.mkdir(parents=True, exist_ok=True)
        (output / ".cache").mkdir(exist_ok=True)
    except OSError as e:
        raise LookdevError(f"cannot create the report folder: {e.strerror}", file=output) from None
    atomic_write_bytes(output / "colorbar.svg", colour_bar_svg())

    results: list[dict | None] = [None] * len(paths)
    plans = [plan_packet(p, presets_dir, binds, quality, scale) for p in paths]
    todo: list[int] = []
    for i, pl in enumerate(plans):
        if pl.error is not None:
            results[i] = _error_result(pl, pl.error)
            continue
        hit = cached_result(output, pl.key)
        if hit is not None:
            hit.update(path=str(pl.path), cached=True, presets=_preset_info(pl.presets))
            results[i] = hit
        else:
            todo.append(i)

    def finish(i: int, res: dict) -> None:
        res = store_result(output, res)
        res["cached"] = False
        res["presets"] = res.get("presets") or _preset_info(plans[i].presets)
        results[i] = res

    with _progress(progress) as prog:
        ptask = prog.add_task("packets", total=len(paths), completed=len(paths) - len(todo))
        if scheduler:
            _run_dask(scheduler, plans, todo, render_fn, finish, lambda: prog.advance(ptask))
        elif workers > 1 and len(todo) > 1:
            _run_pool(workers, plans, todo, render_fn, finish, lambda: prog.advance(ptask))
        else:
            for i in todo:
                n = len(_photo_names(plans[i]))
                ftask = prog.add_task(f"  {plans[i].name}", total=n or None)
                res = evaluate_packet(plans[i].job, render_fn, on_photo=lambda _n, t=ftask: prog.advance(t),
                                      threads=PHOTO_THREADS)
                finish(i, res)
                prog.remove_task(ftask)
                prog.advance(ptask)
                del res  # the PNG bytes are on disk now; refcounting frees them (gc.collect costs ~0.1 s)

    preset_entries = _preset_entries(output, plans, turntable)
    for r in results:
        apply_thresholds(r, max_delta_e, max_holdout_delta_e)
    photos = [ph for r in results for ph in r["photos"]]
    n_err_pk = sum(r["status"] == "error" for r in results)
    summary = {
        "packets": len(results), "packets_errored": n_err_pk, "photos": len(photos),
        "photos_passed": sum(ph["pass"] for ph in photos),
        "photos_failed": sum((not ph["pass"]) and ph["status"] == "ok" for ph in photos),
        "photos_errored": sum(ph["status"] == "error" for ph in photos),
        "rendered": len(todo), "cached": sum(bool(r.get("cached")) for r in results),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    summary["pass"] = bool(n_err_pk == 0 and all(ph["pass"] for ph in photos) and photos)
    summary["exit_status"] = 0 if summary["pass"] else 1
    report = {
        "format": REPORT_FORMAT,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "settings": {**render_settings(quality, scale), "max_delta_e": max_delta_e,
                     "max_holdout_delta_e": max_holdout_delta_e, "presets_dir": str(presets_dir) if presets_dir else None,
                     "pass_rule": "delta_e2000_mean <= threshold of the photo's role (fit: max_delta_e, holdout: max_holdout_delta_e)",
                     "metrics": METRIC_NOTES, "colorbar": "colorbar.svg"},
        "summary": summary,
        "packets": results,
        "presets": preset_entries,
    }
    atomic_write_text(output / "report.json", json.dumps(report, indent=1, sort_keys=False, default=str))
    write_index(report, output)
    return report


METRIC_NOTES = {
    "compare": "photo (packet exposure applied) and render compared as linear Rec.709, no normalisation; the "
               "render is composited over the photo's background: image + (1 - coverage) * dome radiance",
    "lab": "linear Rec.709 -> XYZ -> CIE Lab, D65; RGB (1,1,1) is the white (L*=100); negatives clamped to 0",
    "delta_e": "CIEDE2000 (Sharma, Wu & Dalal 2005; kL = kC = kH = 1) per pixel, statistics over the mask",
    "ssim": "skimage structural_similarity on sRGB-encoded [0,1] images, 7x7 window, mean of the map over "
            "the mask minus a half-window border",
    "heat_map": f"magma colour map, 0 to {HEAT_MAX:g} ΔE2000, grey outside the mask",
}


def _photo_names(plan: Plan) -> list[str]:
    try:
        from ..io.packet import load_packet

        return [p.name for p in load_packet(plan.path).photos]
    except Exception:
        return []


def _preset_entries(output: Path, plans: list[Plan], turntable: bool) -> list[dict]:
    seen: dict[str, Any] = {}
    for pl in plans:
        for p in pl.presets.values():
            seen.setdefault(preset_digest(p) + (str(p.file) if p.file else p.name), p)
    return [preset_section(output, p, turntable) for p in seen.values()]


def _run_pool(workers, plans, todo, render_fn, finish, tick) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")  # JAX (and XLA's threads) do not survive fork
    with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as ex:
        futs = {ex.submit(evaluate_packet, plans[i].job, render_fn): i for i in todo}
        for f in as_completed(futs):
            i = futs.pop(f)
            try:
                res = f.result()
            except Exception as e:  # a worker died (out of memory, crash)
                res = _error_result(plans[i], f"worker failed: {_err_text(e)}")
            finish(i, res)
            del res, f
            tick()


def _run_dask(address, plans, todo, render_fn, finish, tick) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise LookdevError("--scheduler needs dask distributed: pip install 'lookdev[distributed]'",
                           key="--scheduler") from None
    try:
        client = Client(address, timeout="20s", set_as_default=False)
    except Exception as e:
        raise LookdevError(f"cannot connect to the Dask scheduler: {e}", key="--scheduler") from None
    try:
        futs = {}
        for i in todo:
            f = client.submit(evaluate_packet, plans[i].job, render_fn, pure=False,
                              key=f"lookdev-report-{plans[i].name}-{plans[i].key[:12]}-{i}")
            futs[f.key] = (i, f)
        with client.as_current():  # as_completed finds its event loop through the current client
            done = as_completed([f for _, f in futs.values()])
        for f in done:
            i, _ = futs.pop(f.key)
            try:
                res = f.result()
            except Exception as e:
                res = _error_result(plans[i], f"Dask task failed: {_err_text(e)}")
            finish(i, res)
            f.release()
            del res
            tick()
    finally:
        client.close()


__all__ = ["run_report", "evaluate_packet", "discover_packets", "cache_key",
           "packet_digest", "preset_digest", "Job", "Plan", "apply_thresholds"]

