"""MaterialX export and import of presets (issue #16; mapping table in ``docs/interchange.md``).

One document per preset (MaterialX Specification 1.39, "Document", "Custom Nodes",
"Units"; https://materialx.org/Specification.html) holding:

* **The lookdev look, losslessly**: the custom nodedef ``ND_lookdev_food_surface`` whose
  inputs are the preset keys (``scatter.distance`` -> input ``scatter_distance``), lengths
  tagged ``unittype="distance"`` with the preset's ``unit``; one ``lookdev_food_surface``
  node that sets exactly the keys of the sections the preset has (an absent section is
  switched off, so its inputs are left to the nodedef's "off" defaults, as the preset spec
  says). ``format``, ``name``, ``description``, ``units`` and ``[provenance]`` are document
  attributes ``lookdev_*`` (provenance one attribute per key, the value as TOML).
* **An OpenPBR Surface approximation** (OpenPBR Surface specification v1.1,
  https://academysoftwarefoundation.github.io/OpenPBR/; MaterialX node ``open_pbr_surface``)
  behind the material ``M_<name>``, for renderers that do not know the lookdev nodedef.

The document passes MaterialX's own ``Document.validate()`` before it is written.
"""
from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import tomli_w

from lookdev.io.atomic import atomic_write_text
from lookdev.io.errors import LookdevError, warn
from lookdev.io.units import UNITS
from lookdev.io.preset import (DEFORM_KEYS, FORMAT, LOBE_SECTIONS, PARAMS, SPECS, TEXT_KEYS, Preset, copy_textures,
                               preset_from_dict)

from . import require

NODE = "lookdev_food_surface"
NODEDEF = "ND_lookdev_food_surface"
OPENPBR_NODEDEF = "ND_open_pbr_surface_surfaceshader"
#: preset ``units`` -> MaterialX distance unit names (stdlib ``UD_stdlib_distance``)
MX_UNITS = {"mm": "millimeter", "cm": "centimeter", "m": "meter"}
LD_UNITS = {v: k for k, v in MX_UNITS.items()}
ATTR = "lookdev_"                       # prefix of every document attribute we own
PROV = "lookdev_provenance."            # + provenance key
_XML_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]*\Z")
# input name <-> preset key; one flat namespace because MaterialX input names cannot hold '.'
INPUTS = {p.key.replace(".", "_"): p.key for p in PARAMS}
TEXT_INPUTS = {f"{sec}_{k}": (sec, k) for sec, keys in TEXT_KEYS.items() for k in keys}
assert len(INPUTS) == len(PARAMS) and not set(INPUTS) & set(TEXT_INPUTS)


def _mx():
    return require("MaterialX")


_LIB = None


def stdlib():
    """The MaterialX standard data libraries (stdlib, pbrlib, bxdf incl. OpenPBR), loaded once."""
    global _LIB
    if _LIB is None:
        mx = _mx()
        lib = mx.createDocument()
        mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
        _LIB = lib
    return _LIB


def valid_name(name: str) -> str:
    """A MaterialX element name for a preset name (``grape-green`` -> ``grape_green``)."""
    return _mx().createValidName(name)


# ---------------------------------------------------------------------------- values

def _fmt(v) -> str:
    # repr is the shortest string that reads back to the same float: lossless and readable
    if isinstance(v, tuple):
        return ", ".join(repr(float(x)) for x in v)
    return repr(float(v))


def _fmt_approx(v) -> str:
    # the OpenPBR values are an approximation: 6 significant digits read better than 17
    if isinstance(v, tuple):
        return ", ".join(repr(float(f"{x:.6g}")) for x in v)
    return repr(float(f"{float(v):.6g}"))


def _parse_value(text: str, size: int, file, key):
    try:
        xs = [float(x) for x in text.split(",")]
    except ValueError:
        xs = []
    if len(xs) != size or not all(math.isfinite(x) for x in xs):
        raise LookdevError(f"expected {size} finite number(s), got {text!r}", file=file, key=key)
    return xs[0] if size == 1 else tuple(xs)


def _toml_value(v) -> str:
    """A provenance value as TOML text: the inline value, or a whole ``[v]`` table."""
    text = tomli_w.dumps({"v": v})
    return text[4:].rstrip("\n") if text.startswith("v = ") else text


def _from_toml_value(text: str, file, key):
    try:
        try:
            return tomllib.loads("v = " + text)["v"]   # an inline value (string, number, array...)
        except tomllib.TOMLDecodeError:
            return tomllib.loads(text)["v"]            # a whole ``[v]`` table
    except (tomllib.TOMLDecodeError, KeyError) as e:
        raise LookdevError(f"not a TOML value ({e})", file=file, key=key) from None


def _mx_type(size: int) -> str:
    return "color3" if size == 3 else "float"


# ---------------------------------------------------------------------------- OpenPBR mapping

@dataclass(frozen=True)
class Lobe:
    """One scatter lobe in the preset's units: mean blur ``distance`` and its albedo ``color``
    (``amount * pre_tint * post_tint``, what ``shading.py`` multiplies irradiance by)."""

    distance: float
    color: tuple
    amount: float


def scatter_lobes(preset: Preset) -> Iterator[Lobe]:
    """The preset's scatter lobes, in ``LOBE_SECTIONS`` order: ``[scatter]`` and the optional
    ``[scatter2]``, ``[scatter3]`` (issue #13; d'Eon & Luebke 2007's sum of Gaussians), each
    present with amount > 0; :func:`openpbr_inputs` combines them with :func:`combine_lobes`."""
    for sec in LOBE_SECTIONS:
        if sec in preset.sections and preset.get(f"{sec}.amount") > 0:
            a = preset.get(f"{sec}.amount")
            col = tuple(a * p * q for p, q in zip(preset.get(f"{sec}.pre_tint"), preset.get(f"{sec}.post_tint")))
            yield Lobe(preset.get(f"{sec}.distance"), col, a)


def _lum(c) -> float:
    # Rec.709 luminance weights (the presets are linear Rec.709)
    return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]


def _clip(x, lo=0.0, hi=1.0):
    if isinstance(x, tuple):
        return tuple(min(max(v, lo), hi) for v in x)
    return min(max(x, lo), hi)


def openpbr_inputs(preset: Preset, units: str | None = None) -> dict[str, tuple[str, object, str | None]]:
    """OpenPBR Surface inputs approximating ``preset``: ``name -> (type, value, distance unit)``.

    Lengths are expressed in ``units`` (default: the preset's) and tagged with that unit.
    The table in ``docs/interchange.md`` is this function, row by row.
    """
    units = units or preset.units
    f = UNITS[preset.units] / UNITS[units]        # one preset unit in ``units``
    diffuse = preset.get("diffuse.color")
    out: dict[str, tuple[str, object, str | None]] = {
        "base_weight": ("float", 1.0, None),
        "base_color": ("color3", tuple(diffuse), None),
        "base_metalness": ("float", 0.0, None),
    }
    out.update(combine_lobes(list(scatter_lobes(preset)), diffuse, units, f))
    if "reflection" in preset.sections and preset.get("reflection.strength") > 0:
        out["specular_weight"] = ("float", _clip(preset.get("reflection.strength")), None)
        out["specular_roughness"] = ("float", preset.get("reflection.softness"), None)
        out["specular_ior"] = ("float", preset.get("reflection.ior"), None)
    elif "specular" in preset.sections and preset.get("specular.strength") > 0:
        # no card reflection: the small sharp lobe is the nearest dielectric specular
        out["specular_weight"] = ("float", _clip(preset.get("specular.strength")), None)
        out["specular_roughness"] = ("float", preset.get("specular.roughness"), None)
        out["specular_ior"] = ("float", 1.5, None)
    else:
        out["specular_weight"] = ("float", 0.0, None)
    if "coat" in preset.sections and preset.get("coat.strength") > 0:
        out["coat_weight"] = ("float", _clip(preset.get("coat.strength")), None)
        out["coat_roughness"] = ("float", preset.get("coat.softness"), None)
        out["coat_ior"] = ("float", preset.get("coat.ior"), None)
    return out


def combine_lobes(lobes: list[Lobe], diffuse: tuple, units: str, f: float = 1.0) -> dict:
    """OpenPBR subsurface inputs for a list of lobes (lengths times ``f``, tagged ``units``).

    OpenPBR has one subsurface lobe: colours add, the radius is the longest lobe and
    ``subsurface_radius_scale`` keeps each channel's mean distance, weighted by the lobes'
    colour in that channel, relative to it (one lobe: 1, 1, 1; pure R, G, B lobes, the
    Incredibles per-channel model: each channel its own lobe's distance). lookdev takes a smooth max of diffuse and scatter where
    OpenPBR mixes by weight, so the weight is 1 when scatter is the brighter lobe
    (Rec.709 luminance), else the luminance ratio.
    """
    if not lobes:
        return {"subsurface_weight": ("float", 0.0, None)}
    col = _clip(tuple(sum(lb.color[i] for lb in lobes) for i in range(3)))
    radius = max(lb.distance for lb in lobes)
    # a channel no lobe colours keeps 1 (nothing scatters there, any radius reads the same)
    w = [sum(lb.color[i] for lb in lobes) for i in range(3)]
    scale = tuple(sum(lb.color[i] * lb.distance for lb in lobes) / (w[i] * radius) if radius > 0 and w[i] > 0 else 1.0
                  for i in range(3))
    d, s = _lum(diffuse), _lum(col)
    weight = 1.0 if s >= d else s / d
    return {"subsurface_weight": ("float", weight, None), "subsurface_color": ("color3", col, None),
            "subsurface_radius": ("float", radius * f, MX_UNITS[units]),
            "subsurface_radius_scale": ("color3", scale, None)}


#: what the OpenPBR approximation cannot carry, and what is done instead (docs/interchange.md)
NOT_CARRIED = {
    "scatter.blend": "smooth max of diffuse and scatter -> OpenPBR's linear mix by subsurface_weight",
    "gummi": "thickness transmission of the Gummi light -> dropped (no OpenPBR lobe transmits without refraction)",
    "cards": "card reflections -> specular lobe reflects the renderer's own lights and environment",
    "specular": "second sharp lobe -> dropped when [reflection] is on (one dielectric specular lobe)",
    "diffuse.softening": "diffuse blur -> dropped (subsurface carries the soft look)",
    "texture/browning/surface/jitter/primvars": "procedural and per-vertex modulation -> untextured mean",
}


# ---------------------------------------------------------------------------- export

def export_document(preset: Preset, units: str | None = None):
    """The MaterialX document for ``preset`` (validated). ``units``: length unit of the
    OpenPBR approximation (default: the preset's); the lookdev node keeps the preset's."""
    mx = _mx()
    units = units or preset.units
    if units not in MX_UNITS:
        raise LookdevError(f"unknown units {units!r} ({' | '.join(MX_UNITS)})", key="units")
    doc = mx.createDocument()
    doc.importLibrary(stdlib())
    doc.setColorSpace("lin_rec709")  # presets are scene-linear Rec.709 (preset spec)
    doc.setAttribute(ATTR + "format", FORMAT)
    doc.setAttribute(ATTR + "name", preset.name)
    doc.setAttribute(ATTR + "description", preset.description)
    doc.setAttribute(ATTR + "units", preset.units)
    extra = {}
    for k, v in preset.provenance.items():
        if v is None:
            continue  # TOML has no null; save_preset drops it too
        if _XML_NAME.match(str(k)):
            doc.setAttribute(PROV + str(k), _toml_value(v))
        else:
            extra[str(k)] = v
    if extra:  # keys that cannot be XML attribute names travel together as one TOML table
        doc.setAttribute(ATTR + "provenance_toml", tomli_w.dumps(extra))

    unit = MX_UNITS[preset.units]
    nd = doc.addNodeDef(NODEDEF, "surfaceshader", NODE)
    nd.setNodeGroup("pbr")
    nd.setDocString("lookdev food surface (Ratatouille stylised shading, lookdev-material/1); "
                    "inputs are preset keys with '.' -> '_', defaults are the switched-off values")
    for name, key in INPUTS.items():
        p = SPECS[key]
        i = nd.addInput(name, _mx_type(p.size))
        i.setValueString(_fmt(p.off))
        i.setAttribute("uifolder", p.section)
        _tag_length(i, p.length, unit)
    for name, (sec, k) in TEXT_INPUTS.items():
        nd.addInput(name, "filename" if (sec, k) == ("crumb", "deform") else "string").setValueString("")

    node = doc.addNode(NODE, "LD_" + valid_name(preset.name), "surfaceshader")
    node.setDocString(preset.description)
    for name, key in INPUTS.items():
        p = SPECS[key]
        if p.section in preset.sections and (key not in DEFORM_KEYS or "crumb.deform" in preset.texts):
            i = node.addInput(name, _mx_type(p.size))
            i.setValueString(_fmt(preset.values[key]))
            _tag_length(i, p.length, unit)
    for name, (sec, k) in TEXT_INPUTS.items():
        if sec == "primvars" and k in preset.primvars:
            node.addInput(name, "string").setValueString(preset.primvars[k])
        elif f"{sec}.{k}" in preset.texts:   # [crumb] deform (a path relative to the preset), deform_axes
            node.addInput(name, "filename" if k == "deform" else "string").setValueString(preset.texts[f"{sec}.{k}"])

    sr = doc.addNode("open_pbr_surface", "SR_" + valid_name(preset.name), "surfaceshader")
    for name, (typ, val, u) in openpbr_inputs(preset, units).items():
        i = sr.addInput(name, typ)
        i.setValueString(_fmt_approx(val))
        if u:
            i.setUnitType("distance")
            i.setUnit(u)
    doc.addMaterialNode("M_" + valid_name(preset.name), sr)

    ok, msg = doc.validate()
    if not ok:  # our bug, not the user's: never write a document MaterialX rejects
        raise LookdevError(f"MaterialX validate() rejected the export: {msg.strip()}", file=preset.file)
    return doc


def _tag_length(inp, dim: int, unit: str) -> None:
    if dim == 1:
        inp.setUnitType("distance")
        inp.setUnit(unit)
    elif dim == -1:
        # MaterialX has no inverse-distance unit type; say it in a doc string and our attribute
        inp.setAttribute(ATTR + "unit", "1/" + unit)
        inp.setDocString(f"per {unit}")


def to_xml(doc) -> str:
    """The document as XML without the imported data libraries."""
    mx = _mx()
    opts = mx.XmlWriteOptions()
    opts.elementPredicate = lambda e: not e.hasSourceUri()  # library elements carry their file
    text = mx.writeToXmlString(doc, opts)
    # pugixml leaves '<', '>' and tabs raw inside attribute values; strict XML parsers reject
    # '<' and fold tabs, so escape them (a raw '"' never occurs inside, pugixml writes &quot;)
    esc = {"<": "&lt;", ">": "&gt;", "\t": "&#9;", "\r": "&#13;"}
    return re.sub(r'="([^"]*)"', lambda m: '="' + re.sub(r"[<>\t\r]", lambda c: esc[c.group()], m.group(1)) + '"',
                  text)


def write_mtlx(preset: Preset, path: str | Path, units: str | None = None) -> Path:
    """Write ``preset`` as a MaterialX document, atomically; never over the preset's own file."""
    path = Path(path)
    if preset.file is not None and path.exists() and path.resolve() == Path(preset.file).resolve():
        raise LookdevError("refusing to overwrite an input preset; choose another output", file=path)
    text = to_xml(export_document(preset, units))
    copy_textures(preset, path.parent)   # the document names the [crumb] texture relative to itself
    return atomic_write_text(path, text)


def report_export(preset: Preset, output: str | Path, subdir: str = "materials") -> str | None:
    """Write ``output/subdir/NAME.mtlx`` for a report page and return its relative href, or
    None when MaterialX is not installed (the page then simply has no link)."""
    try:
        _mx()
    except LookdevError:
        return None
    import hashlib

    text = to_xml(export_document(preset))
    rel = f"{subdir}/{preset.name}.mtlx"
    dst = Path(output) / rel
    if dst.is_file() and dst.read_text("utf-8") != text:
        # another preset of the same name (a different file) is already on the page
        rel = f"{subdir}/{preset.name}-{hashlib.sha256(text.encode()).hexdigest()[:8]}.mtlx"
        dst = Path(output) / rel
    atomic_write_text(dst, text)
    return rel


# ---------------------------------------------------------------------------- import

def read_document(path: str | Path):
    """Read a ``.mtlx`` file with the standard libraries imported (for nodedef defaults)."""
    mx = _mx()
    path = Path(path)
    if not path.is_file():
        raise LookdevError("no such MaterialX file", file=path)
    doc = mx.createDocument()
    try:
        mx.readFromXmlFile(doc, str(path))
    except Exception as e:  # MaterialX raises its own parse exceptions
        raise LookdevError(f"not a readable MaterialX document ({str(e).strip()})", file=path) from None
    doc.importLibrary(stdlib())
    return doc


def import_mtlx(path: str | Path) -> list[Preset]:
    """Presets in a MaterialX file: every ``lookdev_food_surface`` node exactly; failing
    those, every ``open_pbr_surface`` node as the nearest preset (with a warning)."""
    path = Path(path)
    doc = read_document(path)
    nodes = [n for n in doc.getNodes() if n.getCategory() == NODE]
    if nodes:
        return [_from_lookdev_node(doc, n, path, len(nodes) == 1) for n in nodes]
    pbr = [n for n in doc.getNodes() if n.getCategory() == "open_pbr_surface"]
    if not pbr:
        raise LookdevError(f"no {NODE} or open_pbr_surface node to import", file=path)
    return [_from_openpbr(n, path) for n in pbr]


def _attr(doc, node, name: str) -> str | None:
    # a node's own attribute wins, so several looks can share a document written elsewhere
    for el in (node, doc):
        if el.hasAttribute(name):
            return el.getAttribute(name)
    return None


def _from_lookdev_node(doc, node, path: Path, only: bool) -> Preset:
    data: dict = {"format": _attr(doc, node, ATTR + "format") or FORMAT,
                  "name": _attr(doc, node, ATTR + "name") if only or node.hasAttribute(ATTR + "name")
                  else node.getName().removeprefix("LD_").replace("_", "-").lower()}
    desc = _attr(doc, node, ATTR + "description")
    if desc:
        data["description"] = desc
    units = _attr(doc, node, ATTR + "units") or "mm"
    data["units"] = units
    for inp in node.getInputs():
        name = inp.getName()
        if name in TEXT_INPUTS:
            sec, k = TEXT_INPUTS[name]
            data.setdefault(sec, {})[k] = inp.getValueString()
            continue
        if name not in INPUTS:
            raise LookdevError(f"unknown input of {NODE}", file=path, key=f"{node.getName()}.{name}")
        p = SPECS[INPUTS[name]]
        v = _parse_value(inp.getValueString(), p.size, path, f"{node.getName()}.{name}")
        if p.length and inp.getUnit() or inp.hasAttribute(ATTR + "unit"):
            v = _to_units(v, p.length, inp, units, path, f"{node.getName()}.{name}")
        data.setdefault(p.section, {})[p.name] = list(v) if p.size == 3 else v
    prov = {}
    el = node if any(a.startswith(PROV) for a in node.getAttributeNames()) else doc
    for a in el.getAttributeNames():
        if a.startswith(PROV):
            prov[a[len(PROV):]] = _from_toml_value(el.getAttribute(a), path, a)
    extra = _attr(doc, node, ATTR + "provenance_toml")
    if extra:
        try:
            prov.update(tomllib.loads(extra))
        except tomllib.TOMLDecodeError as e:
            raise LookdevError(f"not a TOML table ({e})", file=path, key=ATTR + "provenance_toml") from None
    if prov:
        data["provenance"] = prov
    return preset_from_dict(data, path)


def _to_units(v, dim: int, inp, units: str, path, key):
    """Express a value tagged with a MaterialX unit in the preset's ``units``."""
    tag = inp.getUnit() if dim == 1 else inp.getAttribute(ATTR + "unit").removeprefix("1/")
    if tag not in LD_UNITS:
        raise LookdevError(f"unsupported unit {tag!r} ({' | '.join(LD_UNITS)})", file=path, key=key)
    s = (UNITS[LD_UNITS[tag]] / UNITS[units]) ** dim
    return tuple(x * s for x in v) if isinstance(v, tuple) else v * s


def _from_openpbr(node, path: Path) -> Preset:
    """The nearest preset to an OpenPBR Surface (the mapping of :func:`openpbr_inputs` inverted)."""
    nd = node.getNodeDef()
    key = node.getName()

    def get(name, size=1):
        inp = node.getInput(name)
        src = inp if inp is not None and inp.hasValueString() else nd.getActiveInput(name) if nd else None
        if src is None:
            raise LookdevError("input has no value and no nodedef default", file=path, key=f"{key}.{name}")
        return _parse_value(src.getValueString(), size, path, f"{key}.{name}")

    notes = []
    base = tuple(get("base_weight") * c for c in get("base_color", 3))
    data: dict = {"format": FORMAT, "name": _preset_name(key), "units": "mm",
                  "description": f"Imported from the OpenPBR Surface {key!r} of {path.name} (approximate)",
                  "diffuse": {"color": list(_clip(base))}}
    notes.append("diffuse.color = base_color * base_weight")
    if get("subsurface_weight") > 0:
        inp = node.getInput("subsurface_radius")
        radius = get("subsurface_radius") * max(get("subsurface_radius_scale", 3))
        tag = inp.getUnit() if inp is not None else ""
        if tag in LD_UNITS:
            radius *= UNITS[LD_UNITS[tag]] / UNITS["mm"]
        else:
            notes.append("subsurface_radius has no distance unit: read as millimetres")
        data["scatter"] = {"distance": radius, "pre_tint": list(_clip(get("subsurface_color", 3), hi=16.0)),
                           "post_tint": [1.0, 1.0, 1.0], "amount": get("subsurface_weight")}
        notes.append("subsurface -> one scatter lobe (distance = radius * max(radius_scale), "
                     "pre_tint = subsurface_color, post_tint = 1, blend default)")
    if get("specular_weight") > 0:
        data["reflection"] = {"strength": get("specular_weight"), "softness": get("specular_roughness"),
                              "ior": _clip(get("specular_ior"), 1.0, 3.0)}
        notes.append("specular -> [reflection] (softness = specular_roughness)")
    if get("coat_weight") > 0:
        data["coat"] = {"strength": get("coat_weight"), "softness": get("coat_roughness"),
                        "ior": _clip(get("coat_ior"), 1.0, 3.0)}
        notes.append("coat -> [coat] (softness = coat_roughness)")
    dropped = [n for n in ("base_metalness", "transmission_weight", "fuzz_weight", "emission_luminance",
                           "thin_film_weight", "specular_anisotropy", "coat_darkening")
               if (node.getInput(n) is not None and get(n) > 0)]
    if dropped:
        notes.append("not carried: " + ", ".join(dropped))
    data["provenance"] = {"source": f"{path.name} open_pbr_surface {key}", "approximated": notes}
    warn("imported an OpenPBR Surface as the nearest lookdev preset; approximated: " + "; ".join(notes),
         file=path, key=key)
    return preset_from_dict(data, path)


def _preset_name(element_name: str) -> str:
    n = re.sub(r"^SR_", "", element_name).lower().replace("_", "-")
    n = re.sub(r"[^a-z0-9.-]", "-", n).strip("-.")
    return n or "imported"
