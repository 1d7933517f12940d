"""MaterialX / USD interchange (issue #16, docs/interchange.md).

The truth is the libraries themselves: MaterialX reads our files back and ``validate()``s
them, MaterialX's own unit converter checks lengths, ``Usd.Stage.Open`` and the
UsdValidation validators (what usdchecker runs) check the stages. Nothing is mocked.
"""
from __future__ import annotations

import datetime
import xml.etree.ElementTree as ET
import re
import tomllib
from pathlib import Path

import pytest

mx = pytest.importorskip("MaterialX")
pxr = pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom, UsdShade  # noqa: E402

from lookdev.interchange import mtlx, usd  # noqa: E402
from lookdev.cli import main as lookdev_main  # noqa: E402
from lookdev.interchange.files import export_beside  # noqa: E402
from lookdev.io.preset import dumps, load_preset, preset_from_dict, to_dict, with_values  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PRESETS = sorted((ROOT / "materials").rglob("*.toml"))
DOC = ROOT / "docs" / "interchange.md"


def _toml(p) -> dict:
    """The preset as the TOML a file would hold (what 'TOML equal' compares)."""
    return tomllib.loads(dumps(p))


def _fresh(path: Path):
    """Read a written .mtlx with MaterialX alone, standard libraries imported."""
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(path))
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    doc.importLibrary(lib)
    return doc


def test_library_is_complete():
    assert len(list((ROOT / "materials").glob("*.toml"))) == 17 and (ROOT / "materials" / "reference-slots").is_dir()


@pytest.mark.parametrize("src", PRESETS, ids=lambda p: p.relative_to(ROOT / "materials").as_posix())
def test_every_preset_round_trips_and_validates(src, tmp_path):
    """export -> .mtlx -> import gives the identical preset (TOML equal, to the file itself
    too), and MaterialX's validate() accepts the document as read back from disk."""
    p = load_preset(src)
    out = mtlx.write_mtlx(p, tmp_path / f"{p.name}.mtlx")
    doc = _fresh(out)
    ok, msg = doc.validate()
    assert ok, msg
    # the lookdev node resolves to our nodedef, the material to the stdlib's OpenPBR
    (ld,) = [n for n in doc.getNodes() if n.getCategory() == "lookdev_food_surface"]
    assert ld.getNodeDef().getName() == "ND_lookdev_food_surface"
    (m,) = doc.getMaterialNodes()
    sr = mx.getShaderNodes(m)[0]
    assert sr.getCategory() == "open_pbr_surface" and sr.getNodeDef().getName() == "ND_open_pbr_surface_surfaceshader"
    (back,) = mtlx.import_mtlx(out)
    assert _toml(back) == _toml(p)
    if src.parent.name == "materials":  # the library files spell out every key (reference slots do not)
        assert _toml(back) == tomllib.loads(src.read_text())
    assert back.sections == p.sections and back.provenance == p.provenance


def test_round_trip_keeps_odd_provenance_units_and_primvars(tmp_path):
    """Provenance values of every TOML type, a key that is no XML name, cm units, primvars."""
    data = tomllib.loads((ROOT / "materials" / "tomato.toml").read_text())
    data["units"] = "cm"
    data["primvars"] = {"scatter": "thickness", "softening_mask": "flecks"}
    data["provenance"] = {"source": 'a "quoted"\nmulti-line <note> & more', "n": 3, "flag": True,
                          "errors": [1.5, 2.25], "date": datetime.datetime(2026, 12, 16, 3, 40, tzinfo=datetime.UTC),
                          "fit": {"solver": "lm", "steps": [3, 4]}, "odd key\n": "x"}
    data["provenance"]["tabbed"] = "a\tb\r"
    p = preset_from_dict(data)
    out = mtlx.write_mtlx(p, tmp_path / "t.mtlx")
    assert _fresh(out).validate()[0]
    ET.parse(out)  # well-formed for a strict XML parser too, not only MaterialX's pugixml
    (back,) = mtlx.import_mtlx(out)
    assert _toml(back) == _toml(p)
    assert back.units == "cm" and back.primvars == data["primvars"]


def _openpbr(path: Path) -> dict:
    doc = _fresh(path)
    (sr,) = [n for n in doc.getNodes() if n.getCategory() == "open_pbr_surface"]
    return {i.getName(): i for i in sr.getInputs()}, doc


def _floats(inp):
    return [float(x) for x in inp.getValueString().split(",")]


def test_openpbr_values_follow_the_documented_table(tmp_path):
    """A few mapped values against docs/interchange.md: base colour = diffuse.color, subsurface
    radius in the document's unit (checked with MaterialX's own unit converter), subsurface
    colour = amount * pre_tint * post_tint, reflection -> specular roughness/IOR, coat -> coat."""
    p = with_values(load_preset(ROOT / "materials" / "grape-green.toml"),
                    {"coat.strength": 0.4, "coat.softness": 0.2, "coat.ior": 1.5})
    out = mtlx.write_mtlx(p, tmp_path / "g.mtlx", units="cm")
    ins, doc = _openpbr(out)
    assert _floats(ins["base_color"]) == pytest.approx(p.get("diffuse.color"), rel=1e-6)
    r = ins["subsurface_radius"]
    assert r.getUnitType() == "distance" and r.getUnit() == "centimeter"
    conv = mx.LinearUnitConverter.create(doc.getUnitTypeDef("distance"))
    mm = conv.convert(_floats(r)[0], r.getUnit(), "millimeter")
    assert mm == pytest.approx(p.get("scatter.distance"), rel=1e-6)  # 4 mm written as 0.4 cm
    assert _floats(r)[0] == pytest.approx(0.4, rel=1e-6)
    tint = [p.get("scatter.amount") * a * b for a, b in zip(p.get("scatter.pre_tint"), p.get("scatter.post_tint"))]
    assert _floats(ins["subsurface_color"]) == pytest.approx(tint, rel=1e-6)
    assert _floats(ins["subsurface_radius_scale"]) == [1.0, 1.0, 1.0]
    assert _floats(ins["specular_roughness"])[0] == pytest.approx(p.get("reflection.softness"))
    assert _floats(ins["specular_ior"])[0] == pytest.approx(p.get("reflection.ior"))
    assert _floats(ins["coat_weight"])[0] == pytest.approx(0.4)
    assert _floats(ins["coat_ior"])[0] == pytest.approx(1.5)
    # the lossless node keeps the preset's own unit whatever the export unit
    ld = [n for n in doc.getNodes() if n.getCategory() == "lookdev_food_surface"][0]
    assert ld.getInput("scatter_distance").getUnit() == "millimeter"
    # every OpenPBR input any library preset gets is a row of the documented table
    rows = set(re.findall(r"^\| `([a-z_]+)` \|", DOC.read_text(), re.M))
    used = set()
    for src in PRESETS:
        used |= set(mtlx.openpbr_inputs(load_preset(src)))
    assert used and used <= rows, used - rows


def test_scatter_lobes_combine():
    """Library presets have one lobe; combine_lobes adds colours, takes the longest radius and
    keeps each channel's colour-weighted mean distance in subsurface_radius_scale."""
    p = load_preset(ROOT / "materials" / "grape-green.toml")
    assert len(list(mtlx.scatter_lobes(p))) == 1
    assert list(mtlx.scatter_lobes(preset_from_dict({"format": "lookdev-material/1", "name": "x",
                                                     "diffuse": {"color": [0.5, 0.5, 0.5]}}))) == []
    lobes = [mtlx.Lobe(2.0, (0.2, 0.2, 0.2), 1.0), mtlx.Lobe(6.0, (0.3, 0.1, 0.0), 1.0)]
    c = mtlx.combine_lobes(lobes, (0.1, 0.1, 0.1), "mm")
    assert c["subsurface_radius"][1] == 6.0
    # per channel: (0.2 * 2 + c * 6) / ((0.2 + c) * 6)
    assert c["subsurface_radius_scale"][1] == pytest.approx((2.2 / 3.0, 1.0 / 1.8, 0.4 / 1.2))
    assert c["subsurface_color"][1] == pytest.approx((0.5, 0.3, 0.2))
    # pure R, G, B lobes (the Incredibles model): each channel its own lobe's distance
    rgb = [mtlx.Lobe(8.0, (0.5, 0, 0), 1.0), mtlx.Lobe(4.0, (0, 0.5, 0), 1.0), mtlx.Lobe(2.0, (0, 0, 0.5), 1.0)]
    assert mtlx.combine_lobes(rgb, (0.1,) * 3, "mm")["subsurface_radius_scale"][1] == pytest.approx((1.0, 0.5, 0.25))


TWO_LOBES = {"format": "lookdev-material/1", "name": "two-lobes", "units": "cm", "description": "two lobes",
             "diffuse": {"color": [0.5, 0.4, 0.3]},
             "scatter": {"distance": 0.1, "pre_tint": [1.0, 0.9, 0.8], "post_tint": [1.0, 1.0, 1.0], "amount": 0.5,
                         "blend": 0.2},
             "scatter2": {"distance": 1.2, "pre_tint": [1.0, 0.3, 0.1], "post_tint": [0.9, 0.8, 0.7], "amount": 0.25}}


def test_two_lobe_preset_round_trips_and_combines(tmp_path):
    """[scatter2] travels losslessly through the lookdev node (lengths in the preset's unit), and
    the OpenPBR approximation combines both lobes (radius = the longer lobe, colours summed)."""
    p = preset_from_dict(TWO_LOBES)
    out = mtlx.write_mtlx(p, tmp_path / "two.mtlx", units="mm")
    doc = _fresh(out)
    ok, msg = doc.validate()
    assert ok, msg
    ld = [n for n in doc.getNodes() if n.getCategory() == "lookdev_food_surface"][0]
    assert ld.getInput("scatter2_distance").getUnit() == "centimeter" and ld.getInput("scatter3_distance") is None
    (back,) = mtlx.import_mtlx(out)
    assert _toml(back) == _toml(p) and back.sections == p.sections and "scatter3" not in back.sections
    assert len(list(mtlx.scatter_lobes(p))) == 2
    ins, _ = _openpbr(out)
    assert _floats(ins["subsurface_radius"])[0] == pytest.approx(12.0, rel=1e-6)   # 1.2 cm in mm
    col = [0.5 * a + 0.25 * b * c for a, b, c in zip((1.0, 0.9, 0.8), (1.0, 0.3, 0.1), (0.9, 0.8, 0.7))]
    assert _floats(ins["subsurface_color"]) == pytest.approx(col, rel=1e-5)


def test_usd_every_preset_opens_and_passes_the_checker(tmp_path):
    """One .usda with a Material per library preset: Usd.Stage.Open, UsdShade wiring, and no
    error from any UsdValidation validator (the usdchecker rules)."""
    presets = [load_preset(f) for f in PRESETS]
    out = usd.write_usd(presets, tmp_path / "food.usda", units="m")
    stage = Usd.Stage.Open(str(out))
    assert stage is not None and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    mats = [UsdShade.Material(p) for p in stage.Traverse() if p.IsA(UsdShade.Material)]
    assert sorted(m.GetPrim().GetCustomDataByKey("lookdev")["name"] for m in mats) == sorted(p.name for p in presets)
    grape = UsdShade.Material(stage.GetPrimAtPath("/Materials/grape_green"))
    pbr = grape.ComputeSurfaceSource("mtlx")[0]
    prev = grape.ComputeSurfaceSource()[0]
    assert pbr.GetIdAttr().Get() == "ND_open_pbr_surface_surfaceshader"
    assert prev.GetIdAttr().Get() == "UsdPreviewSurface"
    gp = load_preset(ROOT / "materials" / "grape-green.toml")
    assert tuple(pbr.GetInput("base_color").Get()) == pytest.approx(gp.get("diffuse.color"), rel=1e-6)
    assert pbr.GetInput("subsurface_radius").Get() == pytest.approx(gp.get("scatter.distance") / 1000, rel=1e-6)
    assert usd.check_usd(out) == []
    for p in presets[:3]:  # per-preset files through the CLI
        assert lookdev_main(["export", str(p.file), "--to", "usd", "-o", str(tmp_path / "per")]) == 0
        assert usd.check_usd(tmp_path / "per" / f"{p.name}.usda") == []


def test_usd_checker_is_not_vacuous(tmp_path):
    """The same validators reject a stage without metersPerUnit and a shader with an unknown id."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    UsdGeom.Scope.Define(stage, "/Materials")
    s = UsdShade.Shader.Define(stage, "/Materials/S")
    s.CreateIdAttr("NoSuchShader")
    s.CreateInput("x", Sdf.ValueTypeNames.Float).Set(1.0)
    stage.GetRootLayer().Save()
    errs = usd.check_usd(tmp_path / "bad.usda")
    assert any("metersPerUnit" in e for e in errs) and any("NoSuchShader" in e for e in errs)


OPENPBR_ONLY = """<?xml version="1.0"?>
<materialx version="1.39">
  <open_pbr_surface name="SR_peach_skin" type="surfaceshader">
    <input name="base_weight" type="float" value="0.8" />
    <input name="base_color" type="color3" value="0.9, 0.5, 0.3" />
    <input name="subsurface_weight" type="float" value="0.6" />
    <input name="subsurface_color" type="color3" value="0.9, 0.4, 0.2" />
    <input name="subsurface_radius" type="float" value="0.5" unittype="distance" unit="centimeter" />
    <input name="subsurface_radius_scale" type="color3" value="1.0, 0.5, 0.25" />
    <input name="specular_roughness" type="float" value="0.4" />
    <input name="fuzz_weight" type="float" value="0.7" />
  </open_pbr_surface>
  <surfacematerial name="M_peach" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="SR_peach_skin" />
  </surfacematerial>
</materialx>
"""


def test_openpbr_only_document_imports_as_nearest_preset(tmp_path):
    f = tmp_path / "peach.mtlx"
    f.write_text(OPENPBR_ONLY)
    assert _fresh(f).validate()[0]  # a valid third-party document
    with pytest.warns(UserWarning, match=r"approximated: diffuse\.color = base_color \* base_weight.*"
                                         r"one scatter lobe.*not carried: fuzz_weight"):
        (p,) = mtlx.import_mtlx(f)
    assert p.name == "peach-skin"
    assert p.get("diffuse.color") == pytest.approx((0.72, 0.4, 0.24))
    assert p.get("scatter.distance") == pytest.approx(5.0)  # 0.5 cm * max scale 1.0, in mm
    assert p.get("scatter.pre_tint") == pytest.approx((0.9, 0.4, 0.2)) and p.get("scatter.amount") == 0.6
    # specular_weight/ior were not authored: the stdlib OpenPBR defaults (1.0, 1.5) apply
    assert p.get("reflection.strength") == 1.0 and p.get("reflection.ior") == pytest.approx(1.5)
    assert p.get("reflection.softness") == pytest.approx(0.4)
    assert "coat" not in p.sections and "gummi" not in p.sections
    assert any("fuzz_weight" in n for n in p.provenance["approximated"])


def test_cli_export_import_folder_round_trip(tmp_path, capsys):
    srcs = [str(f) for f in PRESETS[:4]]
    before = {f: Path(f).read_bytes() for f in srcs}
    assert lookdev_main(["export", *srcs, "--to", "mtlx", "-o", str(tmp_path / "mtlx")]) == 0
    files = sorted((tmp_path / "mtlx").glob("*.mtlx"))
    assert len(files) == 4
    assert lookdev_main(["import", *map(str, files), "-o", str(tmp_path / "back")]) == 0
    for f in srcs:
        name = load_preset(f).name
        assert tomllib.loads((tmp_path / "back" / f"{name}.toml").read_text()) == tomllib.loads(Path(f).read_text())
        assert Path(f).read_bytes() == before[f]  # inputs untouched
    assert not list(tmp_path.rglob("*.tmp*"))  # atomic writes leave no temporaries
    assert capsys.readouterr().out.count("wrote ") == 8


def test_export_beside_a_fitted_preset(tmp_path):
    """What ``fit --export mtlx`` calls: NAME.mtlx next to NAME.toml, importing back equal."""
    from lookdev.interchange.files import export_link

    toml = tmp_path / "potato.toml"
    toml.write_text((ROOT / "materials" / "potato-raw.toml").read_text())
    out = export_beside(toml)
    assert out == tmp_path / "potato.mtlx" and export_link(toml) == out
    assert _toml(mtlx.import_mtlx(out)[0]) == _toml(load_preset(toml))
    u = export_beside(toml, to="usd")
    assert u == tmp_path / "potato.usda" and usd.check_usd(u) == []


def test_report_export_links_one_document_per_preset(tmp_path):
    """What a report page links: materials/NAME.mtlx under the report folder; a second preset
    with the same name but other values gets its own file instead of overwriting the first."""
    a = load_preset(ROOT / "materials" / "carrot.toml")
    b = with_values(a, {"diffuse.color": (0.1, 0.2, 0.3)})
    ra, rb = mtlx.report_export(a, tmp_path), mtlx.report_export(b, tmp_path)
    assert ra == "materials/carrot.mtlx" and rb != ra and rb.startswith("materials/carrot-")
    assert mtlx.report_export(a, tmp_path) == ra  # idempotent
    assert _toml(mtlx.import_mtlx(tmp_path / ra)[0]) == _toml(a)
    assert _toml(mtlx.import_mtlx(tmp_path / rb)[0]) == _toml(b)


def _one_line_error(capsys, *must):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("lookdev: error: "), err
    for m in must:
        assert m in err, err
    return err


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('format = "lookdev-material/1"\nname = "bad"\n[diffuse]\ncolor = [2.0, 0.1, 0.1]\n')
    assert lookdev_main(["export", str(bad), "--to", "mtlx", "-o", str(tmp_path / "o.mtlx")]) == 2
    _one_line_error(capsys, str(bad), "diffuse.color")
    assert not (tmp_path / "o.mtlx").exists()

    good = ROOT / "materials" / "carrot.toml"
    assert lookdev_main(["export", str(good), str(ROOT / "materials" / "lemon.toml"), "--to", "mtlx",
                        "-o", str(tmp_path / "two.mtlx")]) == 2
    _one_line_error(capsys, "two.mtlx", "one preset per .mtlx")
    # an existing file given as the output folder is refused, not clobbered
    keep = tmp_path / "keep.toml"
    keep.write_text("precious")
    assert lookdev_main(["export", str(good), "--to", "mtlx", "-o", str(keep)]) == 2
    _one_line_error(capsys, "keep.toml")
    assert keep.read_text() == "precious"

    broken = tmp_path / "broken.mtlx"
    broken.write_text("<materialx version='1.39'><nodedef")
    assert lookdev_main(["import", str(broken), "-o", str(tmp_path / "x")]) == 2
    _one_line_error(capsys, "broken.mtlx")

    # a hand-edited lossless document with an out-of-range value names file and key
    doc = (tmp_path / "c.mtlx")
    mtlx.write_mtlx(load_preset(good), doc)
    doc.write_text(doc.read_text().replace('name="scatter_amount" type="float" value="', 'name="scatter_amount" type="float" value="-'))
    assert lookdev_main(["import", str(doc), "-o", str(tmp_path / "y")]) == 2
    _one_line_error(capsys, "c.mtlx", "scatter.amount")
    assert not (tmp_path / "y").exists() or not list((tmp_path / "y").iterdir())


def _lit_stage(path: Path):
    """A cm stage: a quad-faced cube bound to 'potato', a camera, the four UsdLux kinds."""
    from pxr import Gf, UsdLux

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cube = UsdGeom.Mesh.Define(stage, "/World/Potato")
    pts = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    cube.CreatePointsAttr(pts)
    cube.CreateFaceVertexCountsAttr([4] * 6)
    cube.CreateFaceVertexIndicesAttr([i for q in quads for i in q])
    cube.AddTranslateOp().Set(Gf.Vec3d(0, 2, 0))
    mat = UsdShade.Material.Define(stage, "/World/Looks/potato")
    UsdShade.MaterialBindingAPI.Apply(cube.GetPrim()).Bind(mat)
    cam = UsdGeom.Camera.Define(stage, "/World/KeyCam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 50))
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateVerticalApertureAttr(24.0)
    rect = UsdLux.RectLight.Define(stage, "/World/Softbox")
    rect.AddTranslateOp().Set(Gf.Vec3d(0, 30, 0))
    rect.AddRotateXOp().Set(-90.0)  # local -Z turned to world -Y: facing down
    rect.CreateWidthAttr(20.0)
    rect.CreateHeightAttr(10.0)
    rect.CreateIntensityAttr(4.0)
    rect.CreateExposureAttr(1.0)
    sph = UsdLux.SphereLight.Define(stage, "/World/Bulb")
    sph.AddTranslateOp().Set(Gf.Vec3d(20, 0, 0))
    sph.CreateRadiusAttr(2.0)
    sph.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    dist = UsdLux.DistantLight.Define(stage, "/World/Sun")
    dist.AddRotateYOp().Set(90.0)  # local -Z turned to world -X
    dist.CreateIntensityAttr(3.0)
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(0.1)
    stage.GetRootLayer().Save()


def test_packet_skeleton_from_usd_loads_as_a_packet(tmp_path, capsys):
    """Item 4: the skeleton plus a supplied photo loads with lookdev's own packet loader, and
    geometry, camera and lights are what the stage says (hand-computed, not via pxr)."""
    import numpy as np
    import trimesh

    from lookdev.io.images import write_exr
    from lookdev.io.packet import load_packet

    _lit_stage(tmp_path / "shot.usda")
    src = (tmp_path / "shot.usda").read_bytes()
    assert lookdev_main(["packet", "from-usd", str(tmp_path / "shot.usda"), "-o", str(tmp_path / "pk")]) == 0
    assert (tmp_path / "shot.usda").read_bytes() == src
    write_exr(tmp_path / "pk" / "photos" / "keycam.exr", np.zeros((8, 12, 3), np.float32))  # "you supply the photos"
    pk = load_packet(tmp_path / "pk")
    assert pk.units == "cm" and pk.slots == ("potato",)
    (obj,) = pk.objects
    m = trimesh.load(obj.mesh, process=False)
    assert len(m.faces) == 12 and m.is_watertight and m.volume == pytest.approx(8.0)  # outward winding
    assert obj.transform[:3, 3] == pytest.approx([0, 2, 0])
    (ph,) = pk.photos
    assert ph.camera.position == pytest.approx((0, 0, 50)) and ph.camera.up == pytest.approx((0, 1, 0))
    assert ph.camera.look_at[2] < 50
    assert ph.camera.fov_y_deg == pytest.approx(2 * np.degrees(np.arctan(24.0 / 2 / 50.0)))
    by = {L.kind: L for L in ph.lights}
    assert sorted(by) == ["distant", "dome", "rect", "sphere"]
    r = by["rect"]
    assert r.size == pytest.approx((20, 10)) and r.intensity == pytest.approx(8.0)  # 4 * 2**1
    assert np.subtract(r.look_at, r.position) / np.linalg.norm(np.subtract(r.look_at, r.position)) == pytest.approx([0, -1, 0])
    assert by["sphere"].size == pytest.approx((2.0,)) and by["sphere"].color == pytest.approx((1, 0.5, 0.25))
    assert by["distant"].direction == pytest.approx((-1, 0, 0), abs=1e-9) and by["distant"].intensity == 3.0
    assert by["dome"].intensity == pytest.approx(0.1)
    assert not list((tmp_path / "pk").rglob("*.tmp*"))
    # a stage without a camera is one line naming the file, exit 2
    from pxr import Usd as _Usd
    bare = _Usd.Stage.CreateNew(str(tmp_path / "bare.usda"))
    tri = UsdGeom.Mesh.Define(bare, "/M")
    tri.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    tri.CreateFaceVertexCountsAttr([3])
    tri.CreateFaceVertexIndicesAttr([0, 1, 2])
    bare.GetRootLayer().Save()
    capsys.readouterr()
    assert lookdev_main(["packet", "from-usd", str(tmp_path / "bare.usda"), "-o", str(tmp_path / "pk2")]) == 2
    _one_line_error(capsys, "bare.usda", "no camera")
    assert not (tmp_path / "pk2" / "packet.toml").exists()


def test_without_the_extra_it_is_one_line_naming_the_extra(tmp_path):
    """With materialx / usd-core absent (blocked in a child interpreter), importing the package
    still works, export exits 2 with one line naming the extra, report_export gives no link."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['MaterialX'] = None; sys.modules['pxr'] = None\n"
        "from lookdev.interchange import mtlx, usd\n"
        "from lookdev.cli import main\n"
        "from lookdev.io.preset import load_preset\n"
        f"assert mtlx.report_export(load_preset({str(ROOT / 'materials' / 'carrot.toml')!r}), {str(tmp_path)!r}) is None\n"
        f"sys.exit(main(['export', {str(ROOT / 'materials' / 'carrot.toml')!r}, '--to', sys.argv[1], "
        f"'-o', {str(tmp_path / 'o')!r}]))\n")
    for to in ("mtlx", "usd"):
        r = subprocess.run([sys.executable, "-c", code, to], capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 2, r.stderr
        assert r.stderr.count("\n") == 1 and "pip install .[interchange]" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_mtlx_export_carries_the_crumb_deformation_texture(tmp_path):
    """The [crumb] ``deform`` path is relative to the preset; an export into another folder
    copies the texture beside the document, so importing it from there finds the same file."""
    import numpy as np

    from lookdev.interchange.files import export_presets, import_documents
    from lookdev.io.images import read_image, write_exr

    src = tmp_path / "src"
    (src / "textures").mkdir(parents=True)
    st = np.dstack([np.tile(np.linspace(0, 1, 8, dtype=np.float32), (8, 1))] * 3)
    write_exr(src / "textures" / "warp.exr", st)
    text = (ROOT / "materials" / "bread-crumb.toml").read_text().replace(
        "[crumb]\n", '[crumb]\ndeform = "textures/warp.exr"\ndeform_amount = 0.8\n', 1)
    (src / "crumb.toml").write_text(text)
    q = load_preset(src / "crumb.toml")
    [doc] = export_presets([src / "crumb.toml"], "mtlx", tmp_path / "shots" / "crumb.mtlx")
    assert (doc.parent / "textures" / "warp.exr").read_bytes() == (src / "textures" / "warp.exr").read_bytes()
    [back] = import_documents([doc], tmp_path / "imported")
    r = load_preset(back)                  # validates that the texture is beside it
    assert r.texts == q.texts and _toml(r) == _toml(q)
    assert np.array_equal(read_image(r.deform_path()), read_image(q.deform_path()))
