"""``lookdev export`` and ``lookdev import`` (issue #16), ready to wire into ``lookdev/cli.py``.

``add_export_arguments(parser)`` / ``export_cli(args)`` and ``add_import_arguments(parser)`` /
``import_cli(args)`` plug into the main parser; ``export_main(argv)`` / ``import_main(argv)``
run them standalone. Exit status: 0 written, 2 unusable input (one line naming file and key).

Output rules (``-o OUT``):

* ``--to mtlx``: ``OUT.mtlx`` for one preset; otherwise ``OUT`` is a folder of ``NAME.mtlx``
  (one document per preset, so provenance can be document attributes).
* ``--to usd``: ``OUT.usda`` holds one Material per preset; otherwise ``OUT`` is a folder of
  ``NAME.usda``.
* ``import FILE.mtlx... -o DIR`` writes ``DIR/NAME.toml`` per imported preset.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from lookdev.io.errors import LookdevError, LookdevWarning
from lookdev.io.preset import load_preset, save_preset

UNIT_CHOICES = ("mm", "cm", "m")


def add_export_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("presets", nargs="+", type=Path, help="preset TOML files")
    p.add_argument("--to", choices=("mtlx", "usd"), required=True, help="MaterialX document or USD (.usda) stage")
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="OUT.mtlx (one preset) / OUT.usda (all presets), or a folder (one file per preset)")
    p.add_argument("--units", choices=UNIT_CHOICES,
                   help="length unit of the OpenPBR approximation and of the USD stage (default: the preset's)")
    return p


def add_import_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("files", nargs="+", type=Path, help=".mtlx documents")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder for NAME.toml")
    return p


def add_packet_from_usd_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("stage", type=Path, help="USD stage (.usd, .usda, .usdc) with meshes, cameras and UsdLux lights")
    p.add_argument("-o", "--output", type=Path, required=True, help="packet folder to write (packet.toml, geometry/)")
    p.add_argument("--name", help="packet name (default: from the stage file name)")
    p.add_argument("--time", type=float, help="time code to sample (default: the default time)")
    return p


def packet_from_usd_cli(a) -> int:
    """A packet skeleton from a USD stage; the photos (photos/CAMERA.exr) are the TD's to supply."""
    from .usd_packet import packet_from_usd

    w = packet_from_usd(a.stage, a.output, name=a.name, time=a.time)
    print(f"wrote {w} (supply the photos it names)")
    return 0


def export_cli(a) -> int:
    """Export ``a.presets`` (paths) to ``a.to`` at ``a.output``; prints one ``wrote`` line per file."""
    from .mtlx import write_mtlx
    from .usd import write_usd

    presets = [load_preset(f) for f in a.presets]
    names: dict[str, Path] = {}
    for p in presets:
        if p.name in names:
            raise LookdevError(f"preset name {p.name!r} is also in {names[p.name]}; names must be unique",
                               file=p.file, key="name")
        names[p.name] = p.file
    out = Path(a.output)
    units = getattr(a, "units", None)
    written = []
    if out.suffix not in (".mtlx", ".usda") and out.exists() and not out.is_dir():
        raise LookdevError("output is an existing file, not a folder (name it OUT.mtlx or OUT.usda)", file=out)
    if a.to == "mtlx":
        if out.suffix == ".usda":
            raise LookdevError("--to mtlx writes .mtlx; name the output OUT.mtlx or a folder", file=out)
        if out.suffix == ".mtlx":
            if len(presets) > 1:
                raise LookdevError("one preset per .mtlx document; give a folder for several presets", file=out)
            written.append(write_mtlx(presets[0], out, units))
        else:
            written += [write_mtlx(p, out / f"{p.name}.mtlx", units) for p in presets]
    else:
        if out.suffix == ".mtlx":
            raise LookdevError("--to usd writes .usda; name the output OUT.usda or a folder", file=out)
        if out.suffix == ".usda":
            written.append(write_usd(presets, out, units))
        else:
            written += [write_usd([p], out / f"{p.name}.usda", units) for p in presets]
    for w in written:
        print(f"wrote {w}")
    return 0


def import_cli(a) -> int:
    """Import every ``.mtlx`` in ``a.files`` to ``a.output/NAME.toml`` (inputs are never overwritten)."""
    from .mtlx import import_mtlx

    out = Path(a.output)
    seen: dict[str, Path] = {}
    for f in a.files:
        for p in import_mtlx(f):
            if p.name in seen:
                raise LookdevError(f"preset {p.name!r} was already imported from {seen[p.name]}", file=f, key="name")
            seen[p.name] = f
            w = save_preset(p, out / f"{p.name}.toml", overwrite_inputs=tuple(a.files))
            print(f"wrote {w}")
    return 0


def _run(build, fn, prog: str, argv) -> int:
    ap = build(argparse.ArgumentParser(prog=prog))

    def _show(message, category, filename, lineno, file=None, line=None):
        tag = "warning" if issubclass(category, LookdevWarning) else category.__name__
        print(f"lookdev: {tag}: {message}", file=sys.stderr)

    try:
        a = ap.parse_args(argv)
    except SystemExit as e:  # argparse exits 2 on a usage error; return it instead
        return int(e.code or 0)
    old = warnings.showwarning
    warnings.showwarning = _show
    try:
        return fn(a)
    except LookdevError as e:
        print(f"lookdev: error: {e}", file=sys.stderr)
        return 2
    finally:
        warnings.showwarning = old


def export_main(argv: list[str] | None = None) -> int:
    """``lookdev export PRESET... --to mtlx|usd -o OUT [--units mm|cm|m]``."""
    return _run(add_export_arguments, export_cli, "lookdev export", argv)


def import_main(argv: list[str] | None = None) -> int:
    """``lookdev import FILE.mtlx... -o DIR``."""
    return _run(add_import_arguments, import_cli, "lookdev import", argv)


def packet_from_usd_main(argv: list[str] | None = None) -> int:
    """``lookdev packet from-usd STAGE -o DIR [--name NAME] [--time T]``."""
    return _run(add_packet_from_usd_arguments, packet_from_usd_cli, "lookdev packet from-usd", argv)


def export_link(preset_toml: str | Path, to: str = "mtlx") -> Path | None:
    """The export written beside a preset (``NAME.mtlx``), if there is one: what a report links."""
    p = Path(preset_toml).with_suffix(".mtlx" if to == "mtlx" else ".usda")
    return p if p.is_file() else None


if __name__ == "__main__":
    sys.exit(export_main())


def export_beside(toml_path: str | Path, to: str = "mtlx", units: str | None = None) -> Path:
    """``NAME.mtlx`` (or ``NAME.usda``) next to a written ``NAME.toml``: what
    ``lookdev fit --export mtlx|usd`` calls for each fitted preset."""
    toml_path = Path(toml_path)
    preset = load_preset(toml_path)
    if to == "usd":
        from .usd import write_usd

        return write_usd([preset], toml_path.with_suffix(".usda"), units)
    if to != "mtlx":
        raise LookdevError(f"unknown export format {to!r} (mtlx | usd)", key="--export")
    from .mtlx import write_mtlx

    return write_mtlx(preset, toml_path.with_suffix(".mtlx"), units)
