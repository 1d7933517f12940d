"""Material presets (``../shared/spec/material-preset.md``, format ``lookdev-material/1``).

A preset is read into a flat, dotted parameter map (as Mitsuba's ``traverse`` lists a
scene's parameters): ``"scatter.distance" -> 6.0``. :data:`PARAMS` lists every parameter with its
size, valid range, default, length dimension (for unit conversion) and whether it is a
core key of the spec. The renderer consumes :func:`to_params` (a dict of float32 arrays,
a JAX pytree); the fitter changes values in that dict and writes them back with
:func:`with_values`.

Sections this project adds to the core (all optional; see README "Preset extensions"):

* ``[coat]`` strength, softness, ior — the thin transparent oily coat on cooked food.
* ``[texture]`` cellular_scale, cellular_color, cellular_scatter, noise_scale, noise_color,
  noise_scatter — object-space Voronoi F1 and fBm modulating diffuse colour and scatter amount.
* ``[browning]`` amount, color, scale — texture-driven browning (cooked variants).
* ``[surface]`` dimple, dimple_scale — dimpled, pitted normal perturbation (rotten variants).
* ``[jitter]`` hue, value — per-object colour offset seeded by the object name.
* ``[scatter2]``, ``[scatter3]`` distance, pre_tint, post_tint, amount — extra uniform-tint
  scatter lobes (issue #13, extension 1), each blurred by the same IIR on the same grid and
  summed with ``[scatter]`` before the smooth max (``scatter.blend`` stays the one blend): the
  sum of Gaussians of d'Eon & Luebke 2007 ("Advanced Techniques for Realistic Real-Time Skin
  Rendering", GPU Gems 3 ch. 14). Same units, ranges and defaults as ``[scatter]``'s keys; an
  absent section is off (amount 0) and is not even computed (``shading.static.used_lobes``).
* ``[crumb]`` amount, color, density, depth, layer_scale, layer_weight, layer_threshold, wall,
  crust, crust_depth, compress, shadow, plane_point, plane_normal, and the optional deformation
  texture deform = "PATH" (relative to the preset, inside its folder), deform_axes = "xy",
  deform_amount, deform_scale (``Preset.texts``, ``crumb.deform_offsets``) — bread's airy crumb (issue
  #18; course notes ch. 2 section 4.4): a Voronoi hypertexture marched under the torn face
  (``shading.crumb``). Absent = off, not computed (``shading.static.used_terms``).
* ``[primvars]`` scatter = "NAME", softening_mask = "NAME", torn_face = "NAME" — per-vertex PLY
  properties that weight the scatter amount, mask flecks out of diffuse softening, and mark the
  crumb's torn face (in [0, 1]).
* ``[bounce]`` amount — how much of the bounce light from the packet's open meshes (a board
  lit by the photo's lights) this material receives (issue #13, extension 3;
  ``lookdev.shading.bounce``). Absent: 0, and the bounce light is not even built.
* ``[depth_tint]`` amount, distance, color — view-depth tint and edge transmission (issue #13,
  extension 2; ``lookdev.shading.depth``): the food thinned and tinted where the view ray's path
  inside it is short, the dome behind seen through (``T = color ** (t / distance)``). Absent: off,
  not computed (``shading.static.used_terms``).
* ``[provenance]`` free-form table (source, parent, direction, t, packet, fitted errors, date).

A missing core section switches its component off (amount/strength 0), as the spec says.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_write_text
from .errors import LookdevError
from .units import UNITS
from .validate import NAME_RE, Table, read_toml

FORMAT = "lookdev-material/1"
INF = float("inf")


@dataclass(frozen=True)
class ParamSpec:
    key: str            # "section.name"
    size: int           # 1 or 3
    lo: float
    hi: float
    default: float | tuple  # used when the section is present but the key is not
    off: float | tuple      # value when the whole section is absent (component switched off)
    length: int = 0     # length dimension: 1 a length, -1 per length (falloff), 0 none
    core: bool = True
    fit: bool = True    # can a photo inform it (--params may name it; the default set is unknowns.DEFAULT_KEYS)
    lo_open: bool = False

    @property
    def section(self) -> str:
        return self.key.split(".")[0]

    @property
    def name(self) -> str:
        return self.key.split(".")[1]


_W = (1.0, 1.0, 1.0)
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("diffuse.color", 3, 0.0, 1.0, (0.5, 0.5, 0.5), (0.0, 0.0, 0.0)),
    ParamSpec("diffuse.softening", 1, 0.0, 1.0, 0.0, 0.0),
    ParamSpec("diffuse.softening_distance", 1, 0.0, INF, 0.4, 0.4, length=1),
    ParamSpec("scatter.distance", 1, 0.0, INF, 1.0, 1.0, length=1),
    ParamSpec("scatter.pre_tint", 3, 0.0, 16.0, _W, _W),
    ParamSpec("scatter.post_tint", 3, 0.0, 16.0, _W, _W),
    ParamSpec("scatter.amount", 1, 0.0, 100.0, 1.0, 0.0),
    ParamSpec("scatter.blend", 1, 0.0, 1.0, 0.1, 0.1),
    ParamSpec("gummi.falloff", 3, 0.0, INF, _W, _W, length=-1),
    ParamSpec("gummi.amount", 1, 0.0, 100.0, 1.0, 0.0),
    ParamSpec("reflection.strength", 1, 0.0, 100.0, 1.0, 0.0),
    ParamSpec("reflection.softness", 1, 0.0, 1.0, 0.15, 0.15),
    ParamSpec("reflection.ior", 1, 1.0, 3.0, 1.33, 1.33),
    ParamSpec("specular.strength", 1, 0.0, 100.0, 0.05, 0.0),
    ParamSpec("specular.roughness", 1, 0.0, 1.0, 0.05, 0.05, lo_open=True),
    # project extensions
    ParamSpec("coat.strength", 1, 0.0, 100.0, 0.5, 0.0, core=False, fit=False),
    ParamSpec("coat.softness", 1, 0.0, 1.0, 0.3, 0.3, core=False, fit=False),
    ParamSpec("coat.ior", 1, 1.0, 3.0, 1.45, 1.45, core=False, fit=False),
    ParamSpec("texture.cellular_scale", 1, 0.0, INF, 5.0, 5.0, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("texture.cellular_color", 1, 0.0, 1.0, 0.0, 0.0, core=False, fit=False),
    ParamSpec("texture.cellular_scatter", 1, 0.0, 1.0, 0.0, 0.0, core=False, fit=False),
    ParamSpec("texture.noise_scale", 1, 0.0, INF, 5.0, 5.0, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("texture.noise_color", 1, 0.0, 1.0, 0.0, 0.0, core=False, fit=False),
    ParamSpec("texture.noise_scatter", 1, 0.0, 1.0, 0.0, 0.0, core=False, fit=False),
    ParamSpec("browning.amount", 1, 0.0, 1.0, 0.0, 0.0, core=False, fit=False),
    ParamSpec("browning.color", 3, 0.0, 1.0, (0.30, 0.13, 0.04), (0.30, 0.13, 0.04), core=False, fit=False),
    ParamSpec("browning.scale", 1, 0.0, INF, 4.0, 4.0, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("surface.dimple", 1, 0.0, 1.0, 0.0, 0.0, core=False, fit=False),
    ParamSpec("surface.dimple_scale", 1, 0.0, INF, 1.0, 1.0, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("jitter.hue", 1, 0.0, 0.5, 0.0, 0.0, core=False, fit=False),
    ParamSpec("jitter.value", 1, 0.0, 1.0, 0.0, 0.0, core=False, fit=False),
    # extra scatter lobes: fittable (``--params scatter2``), never in the default fitted set
    *(ParamSpec(f"{sec}.{name}", size, lo, hi, default, off, length=length, core=False)
      for sec in ("scatter2", "scatter3")
      for name, size, lo, hi, default, off, length in (
          ("distance", 1, 0.0, INF, 1.0, 1.0, 1), ("pre_tint", 3, 0.0, 16.0, _W, _W, 0),
          ("post_tint", 3, 0.0, 16.0, _W, _W, 0), ("amount", 1, 0.0, 100.0, 1.0, 0.0, 0))),
    # bread's airy crumb (issue #18, course notes ch. 2 section 4.4; shading/crumb.py): absent = off
    ParamSpec("crumb.amount", 1, 0.0, 1.0, 1.0, 0.0, core=False, fit=False),
    ParamSpec("crumb.color", 3, 0.0, 1.0, (0.80, 0.68, 0.48), (0.80, 0.68, 0.48), core=False, fit=False),
    ParamSpec("crumb.density", 1, 0.0, INF, 4.0, 4.0, length=-1, core=False, fit=False),
    ParamSpec("crumb.depth", 1, 0.0, INF, 6.0, 6.0, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("crumb.layer_scale", 3, 0.0, INF, (5.0, 2.5, 1.2), (5.0, 2.5, 1.2), length=1, core=False, fit=False,
              lo_open=True),
    ParamSpec("crumb.layer_weight", 3, 0.0, 1.0, (1.0, 0.9, 0.7), (1.0, 0.9, 0.7), core=False, fit=False),
    ParamSpec("crumb.layer_threshold", 3, 0.0, 2.0, (0.35, 0.3, 0.3), (0.35, 0.3, 0.3), core=False, fit=False),
    ParamSpec("crumb.wall", 1, 0.0, 1.0, 0.08, 0.08, core=False, fit=False, lo_open=True),
    ParamSpec("crumb.crust", 1, 0.0, INF, 1.5, 1.5, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("crumb.crust_depth", 1, 0.0, INF, 10.0, 10.0, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("crumb.compress", 1, 0.0, 0.95, 0.6, 0.6, core=False, fit=False),
    ParamSpec("crumb.shadow", 1, 0.0, INF, 3.0, 3.0, length=1, core=False, fit=False, lo_open=True),
    # the optional deformation texture (course notes 4.4; crumb.deform_offsets): only with crumb.deform = PATH
    ParamSpec("crumb.deform_amount", 1, 0.0, 1.0, 1.0, 0.0, core=False, fit=False),
    ParamSpec("crumb.deform_scale", 1, 0.0, INF, 100.0, 100.0, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("crumb.plane_point", 3, -INF, INF, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), length=1, core=False, fit=False),
    ParamSpec("crumb.plane_normal", 3, -1.0, 1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), core=False, fit=False),
    # bounce light received from open meshes (shading.bounce): fittable (``--params bounce``), not by default
    ParamSpec("bounce.amount", 1, 0.0, 10.0, 1.0, 0.0, core=False),
    # view-depth tint and edge transmission (issue #13 ext. 2; shading/depth.py): absent = off, not
    # computed; fittable (``--params depth_tint``); a default fit adds it (fitting.unknowns.depth_start). color: transmittance at distance.
    # Only -ln(color) / distance reaches a pixel (T = color ** (t / distance)), so the pair is one
    # quantity per channel: the fit keeps distance (the reference length, fit=False) and fits color.
    ParamSpec("depth_tint.amount", 1, 0.0, 1.0, 0.5, 0.0, core=False),
    ParamSpec("depth_tint.distance", 1, 0.0, INF, 2.0, 2.0, length=1, core=False, fit=False, lo_open=True),
    ParamSpec("depth_tint.color", 3, 0.0, 1.0, (0.6, 0.4, 0.3), (0.6, 0.4, 0.3), core=False),
    # rough (GGX) card reflection (issue #13; cards.rough_card_reflection): 0 / absent = the seed's
    # mirror cards, not computed; > 0 the GGX alpha of the wet layer. Set, not fitted (README "Fit quality")
    ParamSpec("reflection.roughness", 1, 0.0, 1.0, 0.0, 0.0, core=False, fit=False),
)
#: numeric keys that only mean something with a deformation texture (written only with ``crumb.deform``)
DEFORM_KEYS = ("crumb.deform_amount", "crumb.deform_scale")
#: the scatter lobes' sections in lobe order; lobe 1 is the seed's ``[scatter]`` (it owns ``blend``)
LOBE_SECTIONS = ("scatter", "scatter2", "scatter3")
SPECS = {p.key: p for p in PARAMS}
SECTIONS = tuple(dict.fromkeys(p.section for p in PARAMS))
TEXT_KEYS = {"primvars": ("scatter", "softening_mask", "torn_face"), "crumb": ("deform", "deform_axes")}
#: string keys inside a numeric section, "section.name" (kept in Preset.texts)
SECTION_TEXT_KEYS = ("crumb.deform", "crumb.deform_axes")
AXES = "xyz"
FREE_SECTIONS = ("provenance",)
TOP_KEYS = ("format", "name", "description", "units")


@dataclass(frozen=True)
class Preset:
    """One material. ``values`` maps every key of :data:`PARAMS` to a float or 3-tuple, in ``units``."""

    name: str
    description: str
    units: str
    values: dict[str, Any]
    sections: frozenset[str]          # sections present in the file (others are switched off)
    primvars: dict[str, str] = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    file: Path | None = None
    texts: dict[str, str] = field(default_factory=dict)   # "crumb.deform" -> path as written, "crumb.deform_axes"

    def deform_path(self) -> Path | None:
        """The [crumb] deformation texture, resolved against the preset's folder (the current
        folder for a preset without a file), or None when the preset has none."""
        rel = self.texts.get("crumb.deform")
        if not rel:
            return None
        return (self.file.parent if self.file is not None else Path(".")) / rel

    def get(self, key: str):
        return self.values[key]

    def converted(self, units: str) -> "Preset":
        """The same preset with every length expressed in ``units`` (mm | cm | m)."""
        if units == self.units:
            return self
        f = UNITS[self.units] / UNITS[units]  # one preset unit in target units
        vals = {}
        for k, v in self.values.items():
            p = SPECS[k].length
            s = f ** p
            vals[k] = tuple(x * s for x in v) if isinstance(v, tuple) else v * s
        return dataclasses.replace(self, values=vals, units=units)


def _parse(data: dict, file: Path | None) -> Preset:
    fpath = file if file is not None else Path("<preset>")
    t = Table(data, fpath)
    fmt = t.str("format")
    if fmt != FORMAT:
        raise t.err("format", f"unsupported preset format {fmt!r}; this lookdev reads {FORMAT!r}")
    name = t.str("name", pattern=NAME_RE)
    desc = t.str("description", "")
    units = t.str("units", "mm", choices=tuple(UNITS))
    present = set()
    values: dict[str, Any] = {}
    texts: dict[str, str] = {}
    for sec in SECTIONS:
        st = t.table(sec, None)
        specs = [p for p in PARAMS if p.section == sec]
        if st is None:
            for p in specs:
                values[p.key] = p.off
            continue
        present.add(sec)
        texts.update(_section_texts(st, sec, fpath if file is not None else None))
        for p in specs:
            if p.size == 3:
                values[p.key] = st.vec(p.name, 3, p.default, lo=p.lo, hi=p.hi if p.hi != INF else None, lo_open=p.lo_open)
            else:
                values[p.key] = st.float(p.name, p.default, lo=p.lo, hi=p.hi if p.hi != INF else None, lo_open=p.lo_open)
        unknown = set(st.data) - {p.name for p in specs} - {k.split(".")[1] for k in SECTION_TEXT_KEYS if k.startswith(sec + ".")}
        if unknown:
            k = sorted(unknown)[0]
            close = [p.name for p in specs if _similar(p.name, k)]
            hint = f" (did you mean {close[0]!r}?)" if close else f"; known keys: {', '.join(p.name for p in specs)}"
            raise st.err(k, f"unknown key{hint}")
    primvars: dict[str, str] = {}
    pv = t.table("primvars", None)
    if pv is not None:
        for k in pv.data:
            if k not in TEXT_KEYS["primvars"]:
                raise pv.err(k, f"unknown key; known keys: {', '.join(TEXT_KEYS['primvars'])}")
            primvars[k] = pv.str(k)
    prov = t.raw("provenance", {})
    if not isinstance(prov, dict):
        raise t.err("provenance", "must be a table")
    unknown = set(data) - set(TOP_KEYS) - set(SECTIONS) - set(TEXT_KEYS) - set(FREE_SECTIONS)
    if unknown:
        k = sorted(unknown)[0]
        close = [s for s in (*SECTIONS, *TOP_KEYS) if _similar(s, k)]
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise t.err(k, f"unknown section or key{hint}")
    return Preset(name=name, description=desc, units=units, values=values, sections=frozenset(present),
                  primvars=primvars, provenance=dict(prov), file=file, texts=texts)


def _section_texts(st: Table, sec: str, file: Path | None) -> dict[str, str]:
    """The string keys of one numeric section (SECTION_TEXT_KEYS), validated. ``crumb.deform``: a
    relative path that stays inside the preset's folder and names an existing file (checked only
    when the preset has a file); ``crumb.deform_axes``: two distinct letters of x, y, z. The
    DEFORM_KEYS numbers without ``deform`` are an error (they would do nothing)."""
    out: dict[str, str] = {}
    if sec != "crumb":
        return out
    if "deform" in st.data:
        rel = st.str("deform")
        if not rel or Path(rel).is_absolute() or "\\" in rel:
            raise st.err("deform", f"must be a path relative to the preset's folder, got {rel!r}")
        if file is not None:
            root = file.parent.resolve()
            full = (file.parent / rel).resolve()
            if not full.is_relative_to(root):
                raise st.err("deform", f"path {rel!r} leaves the preset's folder")
            if not full.is_file():
                raise st.err("deform", f"texture {rel!r} not found next to the preset")
        out["crumb.deform"] = rel
    axes = st.str("deform_axes", "xy")
    if len(axes) != 2 or axes[0] == axes[1] or any(a not in AXES for a in axes):
        raise st.err("deform_axes", f"must be two different axes of x, y, z (e.g. \"xy\"), got {axes!r}")
    if "deform" not in st.data:
        for k in ("deform_axes", *(k.split(".")[1] for k in DEFORM_KEYS)):
            if k in st.data:
                raise st.err(k, "needs a deformation texture: deform = \"PATH\" (relative to the preset)")
        return out
    out["crumb.deform_axes"] = axes
    return out


def _similar(a: str, b: str) -> bool:
    import difflib

    return difflib.SequenceMatcher(None, a, b).ratio() >= 0.75


def load_preset(path: str | Path) -> Preset:
    """Load and validate a preset TOML file. Raises LookdevError naming the file, key and range."""
    path = Path(path)
    return _parse(read_toml(path, "preset"), path)


def preset_from_dict(data: dict, file: str | Path | None = None) -> Preset:
    return _parse(data, Path(file) if file else None)


def to_dict(preset: Preset) -> dict:
    """The preset as a TOML-ready dict (only sections that are present are written)."""
    out: dict[str, Any] = {"format": FORMAT, "name": preset.name}
    if preset.description:
        out["description"] = preset.description
    out["units"] = preset.units
    for sec in SECTIONS:
        if sec not in preset.sections:
            continue
        d = {}
        for p in PARAMS:
            if p.section == sec:
                if p.key in DEFORM_KEYS and "crumb.deform" not in preset.texts:
                    continue   # off without a texture; an older preset's dict stays as it was
                v = preset.values[p.key]
                if p.key == "reflection.roughness" and v == 0:
                    continue   # off: a preset without rough cards is written as before
                d[p.name] = [_round(x) for x in v] if isinstance(v, tuple) else _round(v)
        for k in SECTION_TEXT_KEYS:
            if k.startswith(sec + ".") and k in preset.texts:
                d[k.split(".")[1]] = preset.texts[k]
        out[sec] = d
    if preset.primvars:
        out["primvars"] = dict(preset.primvars)
    if preset.provenance:
        out["provenance"] = _plain(preset.provenance)
    return out


def _round(x: float) -> float:
    return float(f"{float(x):.6g}")


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    return v


def dumps(preset: Preset) -> str:
    import re

    import tomli_w

    text = tomli_w.dumps(to_dict(preset))
    # tomli_w writes one number per line; a TD reads colours on one line
    return re.sub(r"\[\n((?:\s+[-+0-9.eE]+,\n)+)\]",
                  lambda m: "[" + ", ".join(x.strip().rstrip(",") for x in m.group(1).splitlines()) + "]", text)


def copy_textures(preset: Preset, folder: str | Path) -> list[Path]:
    """Copy the files a preset names by relative path (the [crumb] ``deform`` texture) into
    ``folder`` at the same relative path, so a preset or document written there still finds
    them; the files copied (none when already there). What ``save_preset`` and the MaterialX
    export call: the texture travels with the look."""
    src = preset.deform_path()
    if src is None:
        return []
    from .atomic import atomic_write_bytes

    dst = Path(folder) / preset.texts["crumb.deform"]
    if dst.exists() and dst.resolve() == src.resolve():
        return []
    if not src.is_file():
        raise LookdevError("deformation texture not found", file=src, key="crumb.deform")
    dst.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(dst, src.read_bytes())
    return [dst]


def save_preset(preset: Preset, path: str | Path, overwrite_inputs: tuple[Path, ...] = ()) -> Path:
    """Write atomically. Refuses to overwrite any path in ``overwrite_inputs`` (input presets are sacred)."""
    path = Path(path)
    for p in overwrite_inputs:
        if p is not None and path.exists() and path.resolve() == Path(p).resolve():
            raise LookdevError("refusing to overwrite an input preset; choose another output folder", file=path)
    text = dumps(preset)
    copy_textures(preset, path.parent)
    _parse(__import__("tomllib").loads(text), path)  # never write what we could not read back
    return atomic_write_text(path, text)


def with_values(preset: Preset, values: dict[str, Any], **changes) -> Preset:
    """A copy with some parameter values replaced; sections they belong to become present."""
    vals = dict(preset.values)
    secs = set(preset.sections)
    for k, v in values.items():
        spec = SPECS[k]
        if spec.size == 3:
            v = tuple(float(x) for x in np.asarray(v).reshape(3))
        else:
            v = float(np.asarray(v).reshape(()))
        lo, hi = spec.lo, spec.hi
        if spec.size == 3:
            v = tuple(min(max(x, lo), hi) for x in v)
        else:
            v = min(max(v, lo), hi)
        vals[k] = v
        secs.add(spec.section)
    return dataclasses.replace(preset, values=vals, sections=frozenset(secs), **changes)


def to_params(preset: Preset, units: str | None = None) -> dict[str, np.ndarray]:
    """Flat dotted map of float32 arrays (shape () or (3,)), lengths in ``units`` — a JAX pytree."""
    p = preset.converted(units) if units else preset
    return {k: np.asarray(v, dtype=np.float32) for k, v in p.values.items()}


def default_preset(name: str = "generic") -> Preset:
    """A generic translucent starting point (every core section on)."""
    data = {
        "format": FORMAT, "name": name, "units": "mm",
        "description": "Generic translucent food: mid albedo, medium scatter, soft Gummi, wet card reflection",
        "diffuse": {"color": [0.5, 0.4, 0.3], "softening": 0.3, "softening_distance": 0.5},
        "scatter": {"distance": 3.0, "pre_tint": [1.0, 0.8, 0.6], "post_tint": [1.0, 0.9, 0.8], "amount": 1.0, "blend": 0.9},
        "gummi": {"falloff": [0.3, 0.5, 0.8], "amount": 0.5},
        "reflection": {"strength": 1.0, "softness": 0.2, "ior": 1.33},
        "specular": {"strength": 0.05, "roughness": 0.1},
    }
    return preset_from_dict(data)


def parse_binds(values: list[str] | None, per_packet: bool = False) -> dict[str, dict[str, Path]]:
    """The one ``--bind`` parser: ``SLOT=FILE`` -> {"*": {slot: file}} (every packet), and, with
    ``per_packet`` (``lookdev report``), also ``PACKET:SLOT=FILE`` -> {packet: {slot: file}}; there
    a bound file must exist. Use ``binds_for(result, packet_name)`` for one packet's slots."""
    out: dict[str, dict[str, Path]] = {}
    form = "PACKET:SLOT=FILE" if per_packet else "SLOT=FILE"
    for v in values or []:
        if "=" not in v:
            raise LookdevError(f"--bind expects {form}, got {v!r}", key="--bind")
        lhs, f = v.split("=", 1)
        pk, slot = lhs.split(":", 1) if per_packet and ":" in lhs else ("*", lhs)
        pk, slot = pk.strip() or "*", slot.strip()
        path = Path(f)
        if per_packet:
            if not slot:
                raise LookdevError(f"--bind has no slot name in {v!r}", key="--bind")
            if not path.is_file():
                raise LookdevError("bound preset file does not exist", file=path, key="--bind")
        out.setdefault(pk, {})[slot] = path
    return out


def binds_for(binds: dict[str, dict[str, Path]], packet_name: str = "*") -> dict[str, Path]:
    """slot -> file for one packet from ``parse_binds``: the every-packet binds, then its own."""
    b = dict(binds.get("*", {}))
    b.update(binds.get(packet_name, {}))
    return b


def check_bound_slots(bind: dict, packet) -> None:
    """A ``--bind`` slot the packet does not have is an error naming the packet's slots."""
    for s in bind:
        if s not in packet.slots:
            raise LookdevError(f"--bind names slot {s!r}, which the packet does not have (slots: {', '.join(packet.slots)})",
                               file=packet.file, key="objects.material")
