"""The ``lookdev`` command. Every subcommand has ``--help``.

Exit status: 0 success (a fit that wrote its presets, at its step limit too), 1 a threshold
the user asked for was missed (report; fit with --max-delta-e / --max-holdout-delta-e),
2 unusable input (one line on stderr naming the file and key; never a traceback).
"""
from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

from .io.errors import LookdevError, LookdevWarning


def _binds(values: list[str] | None) -> dict[str, Path]:
    """``--bind SLOT=FILE`` of render and fit (io.preset.parse_binds, the one parser)."""
    from .io.preset import binds_for, parse_binds

    return binds_for(parse_binds(values))


class _Parser(argparse.ArgumentParser):
    """Usage errors are one line too: ``lookdev: error: argument --size: must be an integer >= 1, got '0'``."""

    def error(self, message):
        self.exit(2, f"lookdev: error: {message} (see '{self.prog} --help')\n")


def _number(kind, lo, lo_open=False):
    """argparse type: a finite int/float >= lo (> lo when lo_open)."""
    import math

    def conv(s: str):
        try:
            v = kind(s)
        except ValueError:
            v = None
        if v is None or not math.isfinite(v) or v < lo or (lo_open and v <= lo):
            what = "an integer" if kind is int else "a finite number"
            raise argparse.ArgumentTypeError(f"must be {what} {'>' if lo_open else '>='} {lo:g}, got {s!r}")
        return v
    conv.__name__ = kind.__name__
    return conv


_POSITIVE = _number(float, 0.0, lo_open=True)
_NONNEG = _number(float, 0.0)
_COUNT = _number(int, 1)
_COUNT0 = _number(int, 0)


def _numpy_small_pages() -> None:
    """Stop numpy asking for transparent huge pages (madvise) on its large arrays, unless the
    user set ``NUMPY_MADVISE_HUGEPAGE`` (numpy's own switch, which then wins).

    Why: a render allocates and frees hundreds of MB of million-row temporaries; on this
    project's VMs every fresh 2 MB huge page costs far more than the 4 kB pages it replaces
    (a cold 1.3M-triangle render spent 5.4-9 s of its CPU in the kernel, 1.6-2.0 s without;
    README Benchmarks, issue #14 third pass). Values are unchanged: only the page size differs."""
    if "NUMPY_MADVISE_HUGEPAGE" in os.environ:
        return
    try:
        from numpy._core.multiarray import _set_madvise_hugepage
    except ImportError:   # numpy < 2
        try:
            from numpy.core.multiarray import _set_madvise_hugepage
        except ImportError:
            return
    _set_madvise_hugepage(False)


def cmd_render(a) -> int:
    _numpy_small_pages()
    from .tools.rendering import render_to_files

    res = render_to_files(a.packet, a.photo, presets_dir=a.presets, bind=_binds(a.bind), exr=a.output,
                          png=a.png, quality=a.quality, scale=a.resolution, background=a.background)
    print(f"wrote {res['exr']}" + (f" and {res['png']}" if res.get("png") else ""))
    return 0


def cmd_packet_check(a) -> int:
    from .tools.checks import packet_check

    ok = True
    for p in a.packets:
        ok &= packet_check(p)
    return 0 if ok else 2


def cmd_presets_check(a) -> int:
    from .tools.checks import presets_check

    files = a.files or sorted(Path("materials").glob("*.toml"))
    return 0 if presets_check(files) else 2


_AUTO = {"auto": None, "on": True, "off": False}   # --coarse / --bounce / --depth-tint -> fit()'s None | bool


def cmd_fit(a) -> int:
    """``lookdev fit``: exit 0 when fitted presets were written (also at the step limit), 1 when a
    threshold asked for (--max-delta-e, --max-holdout-delta-e) is missed (presets still written)."""
    from .fitting import fit

    res = fit(a.packet, a.preset, bind=_binds(a.bind), params=a.params, solver=a.solver, max_steps=a.max_steps,
              resolution=a.resolution, out=a.output, quality=a.quality,
              coarse=_AUTO[a.coarse],
              max_delta_e=a.max_delta_e, max_holdout_delta_e=a.max_holdout_delta_e, lobes=a.lobes,
              bounce=_AUTO[a.bounce],
              depth_tint=_AUTO[a.depth_tint], depth_reach=a.depth_reach, residual=a.residual,
              **({} if a.stop_rtol is None else {"stop_rtol": a.stop_rtol}),
              **({} if a.residual_ss is None else {"residual_ss": None if a.residual_ss == "quality" else int(a.residual_ss)}))
    if a.export:
        from .interchange.files import export_beside

        for slot in res.presets:
            print(f"wrote {export_beside(Path(a.output) / f'{slot}.toml', to=a.export)}")
    return res.exit_status


def cmd_report(a) -> int:
    """``lookdev report``: the batch's exit status (0 pass, 1 a threshold failed, 2 unusable input)."""
    from rich.console import Console

    from .tools.report import run_report

    rep = run_report(list(a.packets), a.presets, a.output, bind=a.bind, workers=a.workers,
                     max_delta_e=a.max_delta_e, max_holdout_delta_e=a.max_holdout_delta_e,
                     turntable=a.turntable, scheduler=a.scheduler, scale=a.resolution, quality=a.quality)
    s = rep["summary"]
    con = Console(highlight=False)
    con.print(f"{s['photos_passed']}/{s['photos']} photos passed, {s['photos_failed']} failed, "
              f"{s['photos_errored'] + s['packets_errored']} errors ({s['rendered']} packets rendered, "
              f"{s['cached']} from cache) -> {Path(a.output) / 'index.html'}", markup=False)
    for r in rep["packets"]:
        if r["status"] == "error":
            con.print(f"error: {r['name']}: {r['error']}", markup=False)
    return int(s["exit_status"])


def cmd_variants(a) -> int:
    from .tools.variants import write_variants

    res = write_variants(a.presets, a.to, a.output, steps=a.steps, together=a.together, turntable=a.turntable,
                         rules=a.rules, size=a.size, quality=a.quality)
    print(f"wrote {len(res['presets'])} presets to {a.output}" + (f", {res['strip']}" if res.get("strip") else "")
          + (f", {len(res['turntable'])} turntable frames" if res.get("turntable") else ""))
    return 0


def cmd_gallery(a) -> int:
    from .tools.gallery import gallery

    files = list(a.presets) or sorted(Path("materials").glob("*.toml"))
    out = gallery(files, a.output, size=a.size, quality=a.quality)
    print(f"wrote {out} ({len(files)} presets)")
    return 0


def cmd_export(a) -> int:
    from .interchange.files import export_presets

    for w in export_presets(a.presets, a.to, a.output, a.units):
        print(f"wrote {w}")
    return 0


def cmd_import(a) -> int:
    from .interchange.files import import_documents

    for w in import_documents(a.files, a.output):
        print(f"wrote {w}")
    return 0


def cmd_packet_from_usd(a) -> int:
    """A packet skeleton from a USD stage; the photos (photos/CAMERA.exr) are the TD's to supply."""
    from .interchange.usd_packet import packet_from_usd

    w = packet_from_usd(a.stage, a.output, name=a.name, time=a.time)
    print(f"wrote {w} (supply the photos it names)")
    return 0


def cmd_packet_calibrate(a) -> int:
    """``lookdev packet calibrate``: the [calibration] table and the chart swatch (issue #17)."""
    from .tools.calibrate import calibrate

    corners = None
    if a.corners:
        try:
            v = [float(x) for x in a.corners.replace(";", ",").split(",")]
        except ValueError:
            v = []
        if len(v) != 8:
            raise LookdevError("--corners takes 8 numbers: x1,y1,x2,y2,x3,y3,x4,y4 (pixels)", key="--corners")
        corners = [v[i:i + 2] for i in range(0, 8, 2)]
    r = calibrate(a.packet, a.chart, method=a.method, corners=corners)
    c = r["calibration"]
    print(f"chart in {c.chart_photo}: patch ΔE00 mean {c.delta_e2000_before[0]:.2f} -> {c.delta_e2000_after[0]:.2f} "
          f"(max {c.delta_e2000_before[1]:.2f} -> {c.delta_e2000_after[1]:.2f}), {c.method}, exposure x{c.exposure_scale:.4g}"
          + (" (exposure uncertain: no [[photos.chart]] position)" if c.exposure_uncertain else ""))
    print(f"wrote [calibration] to {Path(a.packet) / 'packet.toml'} and {r['swatch']}")
    return 0


def cmd_references_build(a) -> int:
    import runpy

    root = Path(__file__).resolve().parent.parent / "references" / "build.py"
    if not root.exists():
        raise LookdevError("references/build.py not found (run from a source checkout)", file=root)
    sys.argv = [str(root)] + a.rest
    runpy.run_path(str(root), run_name="__main__")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="lookdev", description="Differentiable look development for food.")
    from . import __version__

    ap.add_argument("--version", action="version", version=f"lookdev {__version__}")
    ap.add_argument("--compile-cache", metavar="DIR|off",
                    help="JAX's persistent compile cache (default $LOOKDEV_COMPILE_CACHE, else ~/.cache/lookdev/jax)")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    r = sub.add_parser("render", help="render one photo of a packet with bound presets",
                       description="Render one photo of a packet to a scene-linear RGBA EXR (premultiplied; and an sRGB PNG).")
    r.add_argument("packet", type=Path, help="packet folder (holds packet.toml)")
    r.add_argument("--photo", required=True, help="photo name in the packet")
    r.add_argument("--presets", type=Path, help="folder with SLOT.toml for each material slot")
    r.add_argument("--bind", action="append", metavar="SLOT=FILE", help="bind one slot to a preset file (repeatable)")
    r.add_argument("-o", "--output", type=Path, required=True, help="output EXR path")
    r.add_argument("--png", type=Path, help="also write an sRGB preview PNG")
    r.add_argument("--quality", choices=("draft", "final"), default="final")
    r.add_argument("--resolution", type=_POSITIVE, default=1.0, help="scale of the photo resolution (default 1)")
    r.add_argument("--background", choices=("dome", "transparent"), default="dome",
                   help="behind the food: the photo's dome radiance (default; black without a dome) or transparent "
                        "(zero colour); the EXR's A is the coverage either way")
    r.set_defaults(fn=cmd_render)

    for group, arg, nargs, fn, what, desc in (
            ("packet", "packets", "+", cmd_packet_check, "validate packets and print what they hold",
             "Validate packets and print their objects, slots, photos, roles and lights."),
            ("presets", "files", "*", cmd_presets_check, "validate presets and print a table of them",
             "Validate material presets and print a table (default: materials/*.toml).")):
        tools = sub.add_parser(group, help=f"{group} tools").add_subparsers(dest=f"{group}_command", metavar="ACTION")
        tools.required = True
        chk = tools.add_parser("check", help=what, description=desc)
        chk.add_argument(arg, nargs=nargs, type=Path)
        chk.set_defaults(fn=fn)
        if group == "packet":
            fu = tools.add_parser("from-usd", help="a packet skeleton from a USD stage (pip install .[interchange])",
                                  description="Meshes, cameras and UsdLux lights of a USD stage become a packet "
                                              "skeleton; the photos it names are yours to supply.")
            fu.add_argument("stage", type=Path, help="USD stage (.usd, .usda, .usdc)")
            fu.add_argument("-o", "--output", type=Path, required=True, help="packet folder to write")
            fu.add_argument("--name", help="packet name (default: from the stage file name)")
            fu.add_argument("--time", type=float, help="time code to sample (default: the default time)")
            fu.set_defaults(fn=cmd_packet_from_usd)
            ca = tools.add_parser("calibrate", help="colour-calibrate a packet from a ColorChecker (pip install .[photos])",
                                  description="Find the ColorChecker Classic in one photo, fit a colour correction and "
                                              "the exposure, write [calibration] into packet.toml and a swatch PNG. "
                                              "Photos are never modified; the calibration is applied on load.")
            ca.add_argument("packet", type=Path, help="packet folder")
            ca.add_argument("--chart", required=True, metavar="PHOTO", help="name of the photo showing the chart")
            ca.add_argument("--method", choices=("finlayson2015", "cheung2004", "vandermonde"), default="finlayson2015",
                            help="colour-correction method (colour-science): root-polynomial Finlayson 2015 "
                                 "(default), Cheung 2004, Vandermonde")
            ca.add_argument("--corners", metavar="X1,Y1,...,X4,Y4",
                            help="the patch grid's four corner pixels instead of detection (any order round it)")
            ca.set_defaults(fn=cmd_packet_calibrate)

    f = sub.add_parser("fit", help="fit presets to a photo packet",
                       description="Fit material presets to the fit photos of a packet with optimistix.")
    f.add_argument("packet", type=Path)
    f.add_argument("--preset", type=Path, required=True, help="starting preset for every slot")
    f.add_argument("--bind", action="append", metavar="SLOT=FILE", help="starting preset for one slot")
    f.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    f.add_argument("--params", help="comma-separated parameter keys to fit (default: all the photos inform)")
    f.add_argument("--solver", choices=("lm", "gauss-newton", "bfgs"), default="lm")
    f.add_argument("--max-steps", type=_COUNT, default=40, help="solver steps per level (default 40)")
    f.add_argument("--quality", choices=("draft", "final"), default="draft",
                   help="static data quality of the fit (shadow samples, supersampling); default draft")
    f.add_argument("--resolution", type=_POSITIVE, default=1.0, help="scale of the photo resolution for the final level")
    f.add_argument("--coarse", choices=("auto", "on", "off"), default="auto",
                   help="a 0.5x level first: auto = only for photos of 320 px or more (default)")
    f.add_argument("--stop-rtol", type=_NONNEG,
                   help="stop a level when the best loss of the last 5 steps improved by less than this share "
                        "of itself, at a step that improved it (default 1e-3; 0 runs --max-steps every time)")
    f.add_argument("--max-delta-e", type=_NONNEG,
                   help="exit 1 when a fit photo's mean CIEDE2000 inside its mask ends above this (as report's; "
                        "default: not checked)")
    f.add_argument("--max-holdout-delta-e", type=_NONNEG,
                   help="exit 1 when a holdout photo's mean CIEDE2000 ends above this (default: not checked)")
    f.add_argument("--export", choices=("mtlx", "usd"),
                   help="also write each fitted preset as SLOT.mtlx / SLOT.usda (pip install .[interchange])")
    f.add_argument("--lobes", type=int, choices=(1, 2, 3),
                   help="scatter lobes to fit (default 2 with the default keys, 1 with --params; 1 = the seed's "
                        "one-lobe fit); a lobe the start preset lacks starts from the documented rule")
    f.add_argument("--bounce", choices=("auto", "on", "off"), default="auto",
                   help="fit bounce.amount (light from the packet's board): auto = by the default rule")
    f.add_argument("--depth-tint", choices=("auto", "on", "off"), default="auto",
                   help="fit the view-depth tint (thin edges see through): auto = on with the default keys, "
                        "its reach a tenth of the food's size (README Fit quality); off = the fit without it")
    f.add_argument("--depth-reach", choices=("bounded", "free", "auto"), default="bounded",
                   help="the fitted depth tint's reach: bounded = at most a tenth of the food's size (default); "
                        "free = any, its amount held at 1, for media that are see-through over much of their size "
                        "(chicken, milks); auto = fit both, keep free only if no fit photo gets worse (a second "
                        "fit; README Fit quality)")
    f.add_argument("--residual", choices=("srgb", "lab"), default="srgb",
                   help="the residual's colour space: srgb = sRGB-encoded radiance (default); lab = CIE L*a*b* with "
                        "CIEDE2000's chroma weight: closer fit photos, but some holdouts worse (README Fit quality)")
    f.add_argument("--residual-ss", choices=("1", "2", "3", "quality"), default=None,
                   help="supersamples per axis of the fit photos' residual: 1 (default: each residual pixel shaded "
                        "once, a quarter of draft's work per step) or as --quality has them; the before / after "
                        "images and their errors always use --quality's (README Fit quality)")
    f.set_defaults(fn=cmd_fit)

    ex = sub.add_parser("export", help="presets to MaterialX (.mtlx) or USD (.usda)",
                        description="Export presets: a MaterialX document (the lossless lookdev node plus an "
                                    "OpenPBR Surface) or a USD stage (docs/interchange.md).")
    ex.add_argument("presets", nargs="+", type=Path, help="preset TOML files")
    ex.add_argument("--to", choices=("mtlx", "usd"), required=True)
    ex.add_argument("-o", "--output", type=Path, required=True,
                    help="OUT.mtlx (one preset) / OUT.usda (all presets), or a folder (one file per preset)")
    ex.add_argument("--units", choices=("mm", "cm", "m"),
                    help="length unit of the OpenPBR approximation and of the USD stage (default: the preset's)")
    ex.set_defaults(fn=cmd_export)

    im = sub.add_parser("import", help="MaterialX documents back to presets",
                        description="Read lookdev nodes (exactly) or OpenPBR Surfaces (approximately) into presets.")
    im.add_argument("files", nargs="+", type=Path, help=".mtlx documents")
    im.add_argument("-o", "--output", type=Path, required=True, help="output folder for NAME.toml")
    im.set_defaults(fn=cmd_import)

    v = sub.add_parser("variants", help="raw -> cooked -> rotten shader variants",
                       description="Derive cooked or rotten variants of presets (continuous amount t in [0, 1]).")
    v.add_argument("presets", nargs="+", type=Path)
    v.add_argument("--to", choices=("cooked", "rotten"), required=True)
    v.add_argument("--steps", type=_COUNT, default=3)
    v.add_argument("--together", action="store_true", help="presets cooked together share a coat and converge in palette")
    v.add_argument("--turntable", type=_COUNT0, default=0, metavar="FRAMES", help="also render turntable frames")
    v.add_argument("--rules", type=Path, help="TOML with [cooked]/[rotten] rule strengths (docs/variants.md)")
    v.add_argument("--size", type=_COUNT, default=128, help="tile size in pixels of strip.png (default 128)")
    v.add_argument("--quality", choices=("preview", "draft", "final"), default="draft", help="render quality of the strip")
    v.add_argument("-o", "--output", type=Path, required=True)
    v.set_defaults(fn=cmd_variants)

    rp = sub.add_parser("report", help="batch validation report over packets",
                        description="Render every packet photo with a preset library and compare to the references.")
    rp.add_argument("packets", nargs="+", type=Path, help="packet folders, or folders of packets")
    rp.add_argument("--presets", type=Path, required=True)
    rp.add_argument("--bind", action="append", metavar="PACKET:SLOT=FILE")
    rp.add_argument("-o", "--output", type=Path, required=True)
    rp.add_argument("--workers", type=_COUNT, default=1)
    rp.add_argument("--max-delta-e", type=_NONNEG, default=2.0)
    rp.add_argument("--max-holdout-delta-e", type=_NONNEG, default=3.0)
    rp.add_argument("--turntable", action="store_true")
    rp.add_argument("--scheduler", help="address of an existing Dask distributed scheduler")
    rp.add_argument("--resolution", type=_POSITIVE, default=1.0)
    rp.add_argument("--quality", choices=("draft", "final"), default="final")
    rp.set_defaults(fn=cmd_report)

    g = sub.add_parser("gallery", help="contact sheet of presets on the food-photography rig",
                       description="Render presets on a default rig (softbox key, fill, back light, card) into a sheet.")
    g.add_argument("presets", nargs="*", type=Path)
    g.add_argument("-o", "--output", type=Path, required=True)
    g.add_argument("--size", type=_COUNT, default=160)
    g.add_argument("--quality", choices=("preview", "draft", "final"), default="draft")
    g.set_defaults(fn=cmd_gallery)

    rf = sub.add_parser("references", help="reference packet tools").add_subparsers(dest="ref_command", metavar="ACTION")
    rf.required = True
    rb = rf.add_parser("build", help="re-render the reference packets with Mitsuba 3 (pip install .[references])")
    rb.add_argument("rest", nargs=argparse.REMAINDER)
    rb.set_defaults(fn=cmd_references_build)
    return ap


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    ap = build_parser()
    a = ap.parse_args(argv)

    def _show(message, category, filename, lineno, file=None, line=None):
        tag = "warning" if issubclass(category, LookdevWarning) else category.__name__
        print(f"lookdev: {tag}: {message}", file=sys.stderr)

    warnings.showwarning = _show
    try:
        from .compile_cache import enable

        enable(a.compile_cache)
        return int(a.fn(a) or 0)
    except LookdevError as e:
        print(f"lookdev: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lookdev: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print("lookdev: error: out of memory (try a smaller --resolution)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
