"""USD export of presets: one ``UsdShade.Material`` per preset in a ``.usda`` (issue #16).

Each material ``/Materials/<name>`` carries two surfaces, the UsdShade convention for a
MaterialX look with a portable fallback (UsdShade "Material" outputs and render contexts,
https://openusd.org/release/api/usd_shade_page_front.html; UsdPreviewSurface
specification 2.5, https://openusd.org/release/spec_usdpreviewsurface.html):

* ``outputs:mtlx:surface`` <- ``OpenPBR`` shader, ``info:id = ND_open_pbr_surface_surfaceshader``
  with the same inputs as the MaterialX export (:func:`..mtlx.openpbr_inputs`); lengths
  are in the stage's units (``metersPerUnit``), as UsdMtlx reads MaterialX values.
* ``outputs:surface`` <- ``PreviewSurface``, a ``UsdPreviewSurface`` fallback.

The lossless look is the ``.mtlx`` (the USD file is for renderers); the material's
``customData["lookdev"]`` names the preset and, when given, the ``.mtlx`` beside it.
"""
from __future__ import annotations

from pathlib import Path

from lookdev.io.atomic import atomic_write_text
from lookdev.io.errors import LookdevError
from lookdev.io.units import UNITS
from lookdev.io.preset import Preset

from . import require
from .mtlx import MX_UNITS, OPENPBR_NODEDEF, openpbr_inputs

ROOT = "/Materials"


def _pxr():
    require("pxr")
    from pxr import Sdf, Tf, Usd, UsdGeom, UsdShade

    return Sdf, Tf, Usd, UsdGeom, UsdShade


def preview_inputs(preset: Preset, units: str | None = None) -> dict[str, float | tuple]:
    """``UsdPreviewSurface`` inputs: the OpenPBR approximation flattened to what it can hold.

    UsdPreviewSurface has no subsurface lobe, so diffuse is OpenPBR's base/subsurface mix
    by ``subsurface_weight``; no specular lobe is ``ior = 1`` (zero Fresnel reflectance),
    since the metallic workflow always reflects otherwise.
    """
    o = {k: v for k, (_, v, _) in openpbr_inputs(preset, units).items()}
    w = o.get("subsurface_weight", 0.0)
    base = o["base_color"]
    sub = o.get("subsurface_color", base)
    spec = o.get("specular_weight", 0.0) > 0
    return {
        "diffuseColor": tuple((1 - w) * b + w * s for b, s in zip(base, sub)),
        "roughness": float(o["specular_roughness"]) if spec else 1.0,
        "ior": float(o["specular_ior"]) if spec else 1.0,
        "metallic": 0.0,
        "opacity": 1.0,
        "clearcoat": float(o.get("coat_weight", 0.0)),
        "clearcoatRoughness": float(o.get("coat_roughness", 0.01)),
    }


def build_stage(presets: list[Preset], units: str | None = None, mtlx: dict[str, str] | None = None):
    """An in-memory stage with one Material per preset. ``units``: stage length unit
    (default: the first preset's); ``mtlx``: preset name -> relative ``.mtlx`` path."""
    Sdf, Tf, Usd, UsdGeom, UsdShade = _pxr()
    if not presets:
        raise LookdevError("no presets to export", key="presets")
    units = units or presets[0].units
    if units not in MX_UNITS:
        raise LookdevError(f"unknown units {units!r} ({' | '.join(MX_UNITS)})", key="units")
    stage = Usd.Stage.CreateInMemory()
    # stage metadata usdchecker asks for; meters per unit is what makes radii mean something
    UsdGeom.SetStageMetersPerUnit(stage, UNITS[units] / UNITS["m"])
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = UsdGeom.Scope.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    seen = {}
    for p in presets:
        prim_name = Tf.MakeValidIdentifier(p.name)
        if prim_name in seen:
            raise LookdevError(f"presets {seen[prim_name]!r} and {p.name!r} map to the same USD prim {prim_name!r}",
                               file=p.file, key="name")
        seen[prim_name] = p.name
        mat = UsdShade.Material.Define(stage, f"{ROOT}/{prim_name}")
        if p.description:
            mat.GetPrim().SetDocumentation(p.description)
        info = {"name": p.name, "format": "lookdev-material/1"}
        if mtlx and p.name in mtlx:
            info["mtlx"] = mtlx[p.name]
        mat.GetPrim().SetCustomDataByKey("lookdev", info)

        pbr = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("OpenPBR"))
        pbr.CreateIdAttr(OPENPBR_NODEDEF)
        for name, (typ, val, _unit) in openpbr_inputs(p, units).items():
            vt = Sdf.ValueTypeNames.Color3f if typ == "color3" else Sdf.ValueTypeNames.Float
            pbr.CreateInput(name, vt).Set(tuple(float(x) for x in val) if typ == "color3" else float(val))
        mat.CreateSurfaceOutput("mtlx").ConnectToSource(pbr.CreateOutput("out", Sdf.ValueTypeNames.Token))

        prev = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("PreviewSurface"))
        prev.CreateIdAttr("UsdPreviewSurface")
        for name, val in preview_inputs(p, units).items():
            vt = Sdf.ValueTypeNames.Color3f if isinstance(val, tuple) else Sdf.ValueTypeNames.Float
            prev.CreateInput(name, vt).Set(tuple(float(x) for x in val) if isinstance(val, tuple) else float(val))
        mat.CreateSurfaceOutput().ConnectToSource(prev.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    return stage


def write_usd(presets: list[Preset], path: str | Path, units: str | None = None,
              mtlx: dict[str, str] | None = None) -> Path:
    """Write the presets' materials to ``path`` (``.usda``), atomically; inputs are never touched."""
    path = Path(path)
    if path.suffix != ".usda":
        raise LookdevError("USD export writes .usda text files", file=path)
    for p in presets:
        if p.file is not None and path.exists() and path.resolve() == Path(p.file).resolve():
            raise LookdevError("refusing to overwrite an input preset; choose another output", file=path)
    stage = build_stage(presets, units, mtlx)  # keep the stage alive while its layer is read
    text = stage.GetRootLayer().ExportToString()
    return atomic_write_text(path, text)


def check_usd(path: str | Path) -> list[str]:
    """Open ``path`` with ``Usd.Stage.Open`` and run every registered UsdValidation validator
    (what ``usdchecker`` runs in OpenUSD 25.x+; usd-core ships no ``usdchecker`` script).

    Returns the error strings. A ``MissingShaderIdInRegistry`` error for the OpenPBR id is
    dropped only when the Sdr registry cannot know it (usd-core is built without UsdMtlx,
    which is where ``ND_*`` ids come from); a full OpenUSD build checks it.
    """
    _pxr()
    from pxr import Sdr, Usd, UsdValidation

    stage = Usd.Stage.Open(str(path))
    if stage is None:
        return [f"{path}: Usd.Stage.Open failed"]
    reg = UsdValidation.ValidationRegistry()
    ctx = UsdValidation.ValidationContext(reg.GetOrLoadAllValidators())
    no_mtlx = Sdr.Registry().GetShaderNodeByIdentifier(OPENPBR_NODEDEF) is None
    out = []
    for e in ctx.Validate(stage):
        if e.GetType() not in (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn):
            continue
        msg = e.GetErrorAsString()
        if no_mtlx and e.GetName() == "MissingShaderIdInRegistry" and f"'{OPENPBR_NODEDEF}'" in msg:
            continue
        out.append(msg)
    return out
