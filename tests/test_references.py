"""The committed reference packets (references/) parse per photo-packet.md and carry their truth.

No path tracing here: the packets are rendered once by ``python -m references.build`` and
committed. The last test renders a 24x16 toy scene through lookdev.mitsuba_bridge to pin
down image orientation (a fraction of a second).
"""
from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
import trimesh

REF = Path(__file__).resolve().parent.parent / "references"
PACKETS = sorted(p for p in REF.iterdir() if p.is_dir() and not p.name.startswith(".")
                 and (p / "packet.toml").exists())
NAME_RE = re.compile(r"^[a-z0-9._-]+$")
LIGHT_KEYS = {"rect": {"position", "look_at", "up", "size"}, "sphere": {"position", "size"},
              "point": {"position"}, "distant": {"direction"}, "dome": set()}

# Independent transcription of pbrt-v4 src/pbrt/media.cpp (sigma_prime_s, sigma_a in mm^-1).
PBRT = {
    "Apple": ((2.29, 2.39, 1.97), (0.0030, 0.0034, 0.046)),
    "Chicken1": ((0.15, 0.21, 0.38), (0.015, 0.077, 0.19)),
    "Chicken2": ((0.19, 0.25, 0.32), (0.018, 0.088, 0.20)),
    "Cream": ((7.38, 5.47, 3.15), (0.0002, 0.0028, 0.0163)),
    "Ketchup": ((0.18, 0.07, 0.03), (0.061, 0.97, 1.45)),
    "Potato": ((0.68, 0.70, 0.55), (0.0024, 0.0090, 0.12)),
    "Skimmilk": ((0.70, 1.22, 1.90), (0.0014, 0.0025, 0.0142)),
    "Wholemilk": ((2.55, 3.21, 3.77), (0.0011, 0.0024, 0.014)),
    "Regular Chocolate Milk": ((1.4585, 2.1289, 2.9527), (0.010063, 0.043125, 0.14375)),
    "Lowfat Chocolate Milk": ((0.64925, 0.83916, 1.1057), (0.0115, 0.0368, 0.1564)),
    "Regular Soy Milk": ((0.59223, 0.73866, 1.4693), (0.0019167, 0.0095833, 0.065167)),
}


def load(p: Path):
    with open(p / "packet.toml", "rb") as f:
        pk = tomllib.load(f)
    truth = json.loads((p / "truth.json").read_text())
    return pk, truth


def read_image(path: Path) -> np.ndarray:
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, f"cannot open {path}: {oiio.geterror()}"
    spec = inp.spec()
    px = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    inp.close()
    return np.asarray(px).reshape(spec.height, spec.width, spec.nchannels), spec


def inside(p: Path, rel: str) -> Path:
    f = (p / rel).resolve()
    assert f.is_relative_to(p.resolve()), f"{rel} escapes the packet"
    assert f.exists(), f"{p.name}: missing {rel}"
    return f


def test_packets_exist():
    assert PACKETS, "no reference packets committed"


@pytest.mark.parametrize("pdir", PACKETS, ids=lambda p: p.name)
def test_packet_parses_per_spec(pdir: Path):
    pk, truth = load(pdir)
    assert pk["format"] == "lookdev-packet/1"
    assert NAME_RE.match(pk["name"]) and pk["name"] == pdir.name
    assert pk["units"] == "mm"
    names = [o["name"] for o in pk["objects"]]
    assert len(set(names)) == len(names)
    for o in pk["objects"]:
        inside(pdir, o["mesh"])
        assert isinstance(o["material"], str) and o["material"]
        if "transform" in o:
            assert np.asarray(o["transform"], float).shape == (4, 4)
    pnames = [ph["name"] for ph in pk["photos"]]
    assert len(set(pnames)) == len(pnames)
    roles = [ph["role"] for ph in pk["photos"]]
    assert roles.count("fit") >= 2 and roles.count("holdout") >= 1
    for ph in pk["photos"]:
        assert ph["colorspace"] == "lin_rec709"
        img, spec = read_image(inside(pdir, ph["file"]))
        assert spec.format.basetype in (oiio.HALF, oiio.FLOAT)
        assert img.shape == (160, 160, 3)
        assert np.isfinite(img).all() and img.min() >= 0.0
        mask, mspec = read_image(inside(pdir, ph["mask"]))
        assert (mspec.width, mspec.height) == (spec.width, spec.height)
        m = mask[..., 0] > 0
        assert m.sum() > 200, "food barely visible"
        mean = float((img[m] @ np.array([0.2126, 0.7152, 0.0722])).mean())
        assert 0.05 < mean < 1.0, f"{ph['name']}: masked mean {mean} badly exposed"
        cam = ph["camera"]
        assert len(cam["position"]) == 3 and len(cam["look_at"]) == 3 and len(cam["up"]) == 3
        assert 0 < cam["fov_y_deg"] < 180
        assert ph["lights"]
        for light in ph["lights"]:
            assert LIGHT_KEYS[light["kind"]] <= set(light), light
            assert len(light["color"]) == 3 and light["intensity"] > 0
            if light["kind"] in ("rect", "sphere"):
                assert all(s > 0 for s in light["size"])


@pytest.mark.parametrize("pdir", PACKETS, ids=lambda p: p.name)
def test_truth_and_noise(pdir: Path):
    pk, truth = load(pdir)
    assert truth["packet"] == pk["name"]
    slots = {o["material"] for o in pk["objects"]}
    assert slots <= set(truth["slots"])
    for slot, t in truth["slots"].items():
        if t["kind"] == "translucent":
            sp, sa = PBRT[t["recipe"]]
            assert np.allclose(t["sigma_s_prime_mm"], sp) and np.allclose(t["sigma_a_mm"], sa)
            assert "pbrt-v4" in t["source"] and "media.cpp" in t["source"]
            assert t["ior"] == pytest.approx(1.3)
            assert 0 < t["roughness"] < 1
    for ph in pk["photos"]:
        tp = truth["photos"][ph["name"]]
        nf = tp["noise_delta_e2000"]
        assert 0 <= nf < 0.5, f"{ph['name']}: noise {nf}"
        assert f"{ph['name']}={nf:.2f}" in pk["description"]
        assert tp["role"] == ph["role"]


@pytest.mark.parametrize("pdir", PACKETS, ids=lambda p: p.name)
def test_food_meshes_closed(pdir: Path):
    pk, truth = load(pdir)
    for o in pk["objects"]:
        if truth["slots"][o["material"]]["kind"] == "board":
            continue
        m = trimesh.load(inside(pdir, o["mesh"]), force="mesh", process=False)
        assert m.is_watertight and m.volume > 0, o["name"]
        ext = m.extents
        assert 3.0 < ext.max() < 80.0, f"{o['name']}: {ext} mm is not food sized"


def _is_backlit(ph) -> bool:
    cam = np.asarray(ph["camera"]["position"], float)
    at = np.asarray(ph["camera"]["look_at"], float)
    view = at - cam
    for light in ph["lights"]:
        if light["kind"] == "distant":
            # direction = the light's travel (spec): backlit when it comes toward the camera
            if np.dot(np.asarray(light["direction"], float), view) < -0.3 * np.linalg.norm(light["direction"]) * \
                    np.linalg.norm(view):
                return True
        elif light["kind"] != "dome":
            to_l, to_c = np.asarray(light["position"], float) - at, cam - at
            if np.dot(to_l, to_c) < -0.3 * np.linalg.norm(to_l) * np.linalg.norm(to_c):   # > 107 deg apart
                return True
    return False


def _lighting(ph):
    return json.dumps(ph["lights"], sort_keys=True)


def test_collection_requirements():
    translucent, opaque, backlit_holdouts = [], [], 0
    two_slot = False
    for pdir in PACKETS:
        pk, truth = load(pdir)
        kinds = {t["kind"] for t in truth["slots"].values()}
        if "translucent" in kinds:
            translucent.append(pdir.name)
            if sum(t["kind"] == "translucent" for t in truth["slots"].values()) >= 2:
                two_slot = True
        elif "opaque" in kinds:
            opaque.append(pdir.name)
        fits = [_lighting(ph) for ph in pk["photos"] if ph["role"] == "fit"]
        assert len(fits) >= 2 and any(ph["role"] == "holdout" for ph in pk["photos"]), pdir.name
        for ph in pk["photos"]:
            assert truth["photos"][ph["name"]]["backlit"] == _is_backlit(ph), f"{pdir.name}/{ph['name']}"
            if ph["role"] == "holdout":
                assert _lighting(ph) not in fits, f"{pdir.name}/{ph['name']}: holdout lit like a fit photo"
                if _is_backlit(ph) and "translucent" in kinds:
                    backlit_holdouts += 1
        if "translucent" in kinds:
            # front-lit photos alone leave translucency unconstrained (measured: holdout CIEDE2000
            # 8.5 on potato-sphere), so every translucent packet shoots one backlit fit photo
            assert any(_is_backlit(ph) for ph in pk["photos"] if ph["role"] == "fit"), pdir.name
    assert len(translucent) >= 6, translucent
    assert any("opaque" in n for n in opaque), opaque
    assert backlit_holdouts >= 1   # a translucent packet predicts a backlit photo it never saw
    assert two_slot, "no packet with two translucent materials"


def test_light_kinds_covered():
    kinds = set()
    for pdir in PACKETS:
        pk, _ = load(pdir)
        kinds |= {light["kind"] for ph in pk["photos"] for light in ph["lights"]}
    assert kinds == set(LIGHT_KEYS)


def test_folder_size():
    total = sum(f.stat().st_size for f in REF.rglob("*") if f.is_file() and ".quick" not in f.parts)
    assert total < 30 * 1024 * 1024, f"references/ is {total / 2**20:.1f} MB"


def test_bridge_orientation(tmp_path: Path):
    """An object at +x, +y lands right and top in a Mitsuba render (row 0 = top, no mirror)."""
    import tomli_w
    from lookdev.extras import mitsuba_bridge as mb

    (tmp_path / "geometry").mkdir()
    trimesh.creation.icosphere(2, radius=6.0).apply_translation([15, 10, 0]).export(tmp_path / "geometry/s.ply")
    pk = {"format": "lookdev-packet/1", "name": "ori", "units": "mm",
          "objects": [{"name": "s", "mesh": "geometry/s.ply", "material": "a"}],
          "photos": [{"name": "v", "file": "v.exr", "colorspace": "lin_rec709", "role": "fit",
                      "width": 48, "height": 32,
                      "camera": {"position": [0.0, 0.0, 100.0], "look_at": [0.0, 0.0, 0.0],
                                 "up": [0.0, 1.0, 0.0], "fov_y_deg": 40.0},
                      "lights": [{"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 1.0}]}]}
    (tmp_path / "packet.toml").write_text(tomli_w.dumps(pk))
    d = mb.photo_to_mitsuba_dict(tmp_path, "v", spp=4)
    img = mb.render_mitsuba(d, spp=4, seed=0)
    assert img.shape == (32, 48, 3) and img.dtype == np.float32
    ys, xs = np.nonzero(img.mean(-1) < 0.9)   # dome background reads 1.0, the grey ball ~0.5
    # pinhole projection of the centre: x = 15/(100 tan 20deg) * 16 px right, y = 10/... px up
    f = 16.0 / np.tan(np.radians(20.0))
    assert abs(xs.mean() + 0.5 - (24 + f * 15 / 100)) < 1.0
    assert abs(ys.mean() + 0.5 - (16 - f * 10 / 100)) < 1.0
    # a white Lambertian card facing a distant light of irradiance E reads E/pi
    pk["photos"][0]["lights"] = [{"kind": "distant", "direction": [0.0, 0.0, -1.0],
                                  "color": [1.0, 1.0, 1.0], "intensity": 2.0}]
    (tmp_path / "packet.toml").write_text(tomli_w.dumps(pk))
    d = mb.photo_to_mitsuba_dict(tmp_path, "v", spp=4,
                                 bsdfs={"a": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [1.0] * 3}}})
    img = mb.render_mitsuba(d, spp=4, seed=1)
    cx, cy = int(24 + f * 0.15), int(16 - f * 0.10)
    # the ball's normal at its image centre is tilted ~10 deg from the light: cos ~ 0.98
    assert img[cy, cx, 0] == pytest.approx(2.0 / np.pi, rel=0.05)


def test_bridge_light_units(tmp_path: Path):
    """White Lambertian card at z=0 facing +z: each light kind gives its analytic radiance."""
    import tomli_w
    from lookdev.extras import mitsuba_bridge as mb

    (tmp_path / "geometry").mkdir()
    card = trimesh.Trimesh([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]], [[0, 1, 2], [0, 2, 3]])
    card.export(tmp_path / "geometry/card.ply")
    white = {"card": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [1.0] * 3}}}
    d, r, inten = 100.0, 10.0, 2.0
    cases = {  # light -> expected radiance of the card at its centre (E/pi)
        "point": ({"kind": "point", "position": [0.0, 0.0, d]}, inten / d**2 / np.pi),
        "sphere": ({"kind": "sphere", "position": [0.0, 0.0, d], "size": [r]}, inten * (r / d) ** 2),
        "distant": ({"kind": "distant", "direction": [0.0, 0.0, -1.0]}, inten / np.pi),
        "dome": ({"kind": "dome"}, inten),
        # small rect facing the card: E ~ L * A / d^2 (A = 20x20)
        "rect": ({"kind": "rect", "position": [0.0, 0.0, d], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
                  "size": [20.0, 20.0]}, inten * 400.0 / d**2 / np.pi),
        "rect-away": ({"kind": "rect", "position": [0.0, 0.0, d], "look_at": [0.0, 0.0, 2 * d],
                       "up": [0.0, 1.0, 0.0], "size": [20.0, 20.0]}, 0.0),
    }
    photos = []
    for name, (light, _) in cases.items():
        light = dict(light, color=[1.0, 1.0, 1.0], intensity=inten)
        photos.append({"name": name, "file": f"{name}.exr", "colorspace": "lin_rec709", "role": "fit",
                       "width": 8, "height": 8,
                       "camera": {"position": [150.0, 0.0, 300.0], "look_at": [0.0, 0.0, 0.0],
                                  "up": [0.0, 1.0, 0.0], "fov_y_deg": 2.0},
                       "lights": [light]})
    pk = {"format": "lookdev-packet/1", "name": "units", "units": "mm",
          "objects": [{"name": "card", "mesh": "geometry/card.ply", "material": "card"}], "photos": photos}
    (tmp_path / "packet.toml").write_text(tomli_w.dumps(pk))
    for name, (_, want) in cases.items():
        img = mb.render_mitsuba(mb.photo_to_mitsuba_dict(tmp_path, name, bsdfs=white, spp=64), spp=64, seed=3)
        got = float(img[3:5, 3:5].mean())
        assert got == pytest.approx(want, rel=0.03, abs=1e-6), name


@pytest.mark.parametrize("pdir", PACKETS, ids=lambda p: p.name)
def test_committed_photos_match_their_recipe(pdir: Path):
    """Every committed photo was rendered from the camera and lights its recipe in
    references/build.py states (what `references.build --reuse` relies on to keep it), and the
    recipe's role is the packet's."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("refbuild", REF / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    recipe = {r["name"]: r for r in build.RECIPES}[pdir.name]
    pk, truth = load(pdir)
    assert [p["name"] for p in recipe["photos"]] == [p["name"] for p in pk["photos"]]
    for p in recipe["photos"]:
        kept = build._reusable(pk, truth, pdir, p, 160)
        assert kept is not None, f"{pdir.name}/{p['name']}: packet differs from its recipe"
        assert kept[1]["role"] == p["role"] == truth["photos"][p["name"]]["role"]


def _diffusion_lengths(t) -> np.ndarray:
    """1/sigma_tr per channel (mm), sigma_tr = sqrt(3 sigma_a (sigma_a + sigma_s')) (Jensen et al. 2001)."""
    sp, sa = np.asarray(t["sigma_s_prime_mm"], float), np.asarray(t["sigma_a_mm"], float)
    return 1.0 / np.sqrt(3.0 * sa * (sa + sp))


def test_media_cover_the_range():
    """Issue 13: two milk-like packets (a diffusion length at least 0.7 of the food's largest
    extent), a medium whose red and blue diffusion lengths differ 5x or more, a food on a board."""
    milk_like, uneven, on_board = set(), set(), set()
    for pdir in PACKETS:
        pk, truth = load(pdir)
        kinds = {t["kind"] for t in truth["slots"].values()}
        for slot, t in truth["slots"].items():
            if t["kind"] != "translucent":
                continue
            ell = _diffusion_lengths(t)
            size = max(trimesh.load(inside(pdir, o["mesh"]), force="mesh", process=False).extents.max()
                       for o in pk["objects"] if o["material"] == slot)
            if ell.max() >= 0.7 * size:
                milk_like.add(pdir.name)
            if ell[0] >= 5.0 * ell[2]:
                uneven.add(pdir.name)
            if "board" in kinds:
                on_board.add(pdir.name)
    assert len(milk_like) >= 2, milk_like
    assert uneven and on_board, (uneven, on_board)


def test_build_media_match_pbrt(monkeypatch):
    """references/build.py's media are the independent transcription above (no typo renders)."""
    monkeypatch.syspath_prepend(str(REF.parent))
    from references import build

    for name, (sp, sa, _paper) in build.MEDIA.items():
        assert np.allclose(sp, PBRT[name][0]) and np.allclose(sa, PBRT[name][1]), name


def test_build_geometry_reproduces_committed_meshes(monkeypatch):
    """The recipe geometry (marching cubes at the 0.7 mm voxel) still
    makes the committed triangles: a build.py change did not move an existing packet's mesh."""
    monkeypatch.syspath_prepend(str(REF.parent))
    from references import build

    for r in build.RECIPES:
        if not (REF / r["name"] / "packet.toml").exists():
            continue
        for o in r["objects"]:
            m = build.make_geometry(o["geo"])
            ref = trimesh.load(REF / r["name"] / "geometry" / f"{o['name']}.ply", force="mesh", process=False)
            assert m.vertices.shape == ref.vertices.shape and m.faces.shape == ref.faces.shape, o["name"]
            assert np.allclose(m.vertices, ref.vertices, atol=1e-5), o["name"]
