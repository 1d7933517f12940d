"""Files in and out: export presets to MaterialX / USD, import MaterialX back (issue #16).

``export_presets`` writes to ``output``:

* ``to="mtlx"``: ``OUT.mtlx`` for one preset; otherwise ``OUT`` is a folder of ``NAME.mtlx``
  (one document per preset, so provenance can be document attributes).
* ``to="usd"``: ``OUT.usda`` holds one Material per preset; otherwise ``OUT`` is a folder of
  ``NAME.usda``.

``import_documents(FILE.mtlx..., DIR)`` writes ``DIR/NAME.toml`` per imported preset;
``export_beside`` is what ``lookdev fit --export`` calls for each fitted preset. The command
line (``lookdev export``, ``lookdev import``, ``lookdev packet from-usd``) is in ``lookdev.cli``.
"""
from __future__ import annotations

from pathlib import Path

from lookdev.io.errors import LookdevError
from lookdev.io.preset import load_preset, save_preset


def export_presets(preset_files, to: str, output: str | Path, units: str | None = None) -> list[Path]:
    """Export the presets at ``preset_files`` to ``to`` (mtlx | usd) at ``output``; the files written."""
    from .mtlx import write_mtlx
    from .usd import write_usd

    presets = [load_preset(f) for f in preset_files]
    names: dict[str, Path] = {}
    for p in presets:
        if p.name in names:
            raise LookdevError(f"preset name {p.name!r} is also in {names[p.name]}; names must be unique",
                               file=p.file, key="name")
        names[p.name] = p.file
    out = Path(output)
    written = []
    if out.suffix not in (".mtlx", ".usda") and out.exists() and not out.is_dir():
        raise LookdevError("output is an existing file, not a folder (name it OUT.mtlx or OUT.usda)", file=out)
    if to == "mtlx":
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
    return written


def import_documents(files, output: str | Path) -> list[Path]:
    """Import every ``.mtlx`` in ``files`` to ``output/NAME.toml`` (inputs are never overwritten)."""
    from .mtlx import import_mtlx

    out = Path(output)
    seen: dict[str, Path] = {}
    written = []
    for f in files:
        for p in import_mtlx(f):
            if p.name in seen:
                raise LookdevError(f"preset {p.name!r} was already imported from {seen[p.name]}", file=f, key="name")
            seen[p.name] = f
            written.append(save_preset(p, out / f"{p.name}.toml", overwrite_inputs=tuple(files)))
    return written


def export_link(preset_toml: str | Path, to: str = "mtlx") -> Path | None:
    """The export written beside a preset (``NAME.mtlx``), if there is one: what a report links."""
    p = Path(preset_toml).with_suffix(".mtlx" if to == "mtlx" else ".usda")
    return p if p.is_file() else None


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
