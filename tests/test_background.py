"""What the camera sees behind the food: RGBA EXRs, the dome background, like-for-like edges.

* ``lookdev render`` writes R, G, B, A (OpenImageIO's alpha channel), A = coverage, colour
  premultiplied; ``--background transparent`` gives RGB = 0 where A = 0, the default the dome.
* Against Mitsuba 3 (a physically based renderer; its ``constant`` emitter is the packet's dome,
  visible to the camera): a Lambertian ball and block on a small open board under a dome and a
  distant light. lookdev's coverage is the antialiased fraction of ANY geometry (Mitsuba's
  white-albedo AOV), Mitsuba's empty pixels are the dome radiance lookdev writes, and over a
  mask that includes the partly covered edge pixels the composited render is within a bound
  the old black-background render misses (mean CIEDE2000).
* ``lookdev report`` compares the composited render (the same packet, Mitsuba's image as photo).
"""
import json

import numpy as np
import pytest
import trimesh

from lookdev.cli import main as cli_main
from lookdev.extras.synth import SynthObject, SynthPhoto, sphere_packet, write_packet
from lookdev.io.errors import LookdevError
from lookdev.io.images import read_image
from lookdev.io.packet import load_packet
from lookdev.io.preset import preset_from_dict, save_preset
from lookdev.tools.metrics import delta_e2000
from lookdev.tools.rendering import RenderCache, render

H = W = 48
SPP = 4096   # Mitsuba's dome noise: at 1024 spp it alone is ~0.3 ΔE inside the food (4096: 2 s)
DOME = {"kind": "dome", "color": [0.85, 0.9, 1.0], "intensity": 0.5}
KEY = {"kind": "distant", "direction": [-0.4, -0.8, -0.45], "color": [1.0, 0.95, 0.9], "intensity": 2.0}
ALBEDO = {"food": [0.7, 0.5, 0.3], "block": [0.3, 0.55, 0.35], "board": [0.5, 0.5, 0.5]}


def _lambert(slot):
    return preset_from_dict({"format": "lookdev-material/1", "name": slot, "diffuse": {"color": ALBEDO[slot]}})


def _exr(path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    px = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, "float"), np.float32)
    inp.close()
    return spec, px.reshape(spec.height, spec.width, spec.nchannels)


# --------------------------------------------------------------------------- RGBA EXR round trip

@pytest.fixture(scope="module")
def small(tmp_path_factory):
    root = tmp_path_factory.mktemp("rgba")
    pk = sphere_packet(root / "pk", size=(32, 32),   # a distant light and a blue dome
                       lights=[KEY, {"kind": "dome", "color": [0.2, 0.4, 0.8], "intensity": 0.5}])
    save_preset(_lambert("food"), root / "food.toml")
    out = {}
    for bg in ("dome", "transparent"):
        rc = cli_main(["render", str(pk), "--photo", "photo-0", "--bind", f"food={root / 'food.toml'}",
                       "-o", str(root / f"{bg}.exr"), "--png", str(root / f"{bg}.png"), "--quality", "draft",
                       "--background", bg])
        assert rc == 0
        out[bg] = _exr(root / f"{bg}.exr")
    res = render(pk, "photo-0", {"food": _lambert("food")}, quality="draft")
    return root, pk, res, out


def test_exr_is_rgba_premultiplied_with_coverage_alpha(small):
    root, pk, res, out = small
    a = res.coverage
    assert (a == 0).sum() > 100 and (a == 1).sum() > 100 and ((a > 0) & (a < 1)).sum() > 20
    for bg, (spec, px) in out.items():
        assert tuple(spec.channelnames) == ("R", "G", "B", "A") and spec.alpha_channel == 3, bg
        assert spec.getattribute("lookdev:background") == bg
        assert json.loads(spec.getattribute("lookdev:settings"))["background"] == bg
        np.testing.assert_array_equal(px[..., 3], a)
        # fully covered pixels hold the shaded colour whatever the background
        np.testing.assert_array_equal(px[a == 1][:, :3], res.image[a == 1])
    sky = np.float32([0.2, 0.4, 0.8]) * np.float32(0.5)
    _, tr = out["transparent"]
    assert np.all(tr[a == 0][:, :3] == 0)                       # premultiplied: A = 0 -> RGB = 0
    np.testing.assert_array_equal(tr[..., :3], res.image)
    _, dome = out["dome"]
    np.testing.assert_allclose(dome[a == 0][:, :3], np.broadcast_to(sky, ((a == 0).sum(), 3)), rtol=1e-6)
    edge = (a > 0) & (a < 1)
    np.testing.assert_allclose(dome[edge][:, :3], res.image[edge] + (1 - a[edge])[:, None] * sky, rtol=1e-6, atol=1e-7)
    assert json.loads(out["dome"][0].getattribute("lookdev:background_rgb")) == pytest.approx(sky.tolist())
    # the PNG preview is the EXR's colour (the composite a person looks at), 8-bit sRGB
    from lookdev.io.images import srgb_encode

    png = read_image(root / "dome.png")[..., :3]
    np.testing.assert_allclose(png, srgb_encode(dome[..., :3]), atol=0.6 / 255)


def test_no_dome_renders_bit_identically(tmp_path):
    """Without a dome the composite adds nothing: render and EXR colour equal the premultiplied image."""
    pk = sphere_packet(tmp_path / "pk", size=(24, 24), lights=[KEY])
    save_preset(_lambert("food"), tmp_path / "food.toml")
    res = render(pk, "photo-0", {"food": _lambert("food")}, quality="draft")
    assert not np.any(res.background)
    assert np.array_equal(res.picture(), res.image)
    with pytest.raises(LookdevError, match="--background|dome, transparent"):
        res.picture("dom")          # a typo is an error, not a silently transparent picture
    assert cli_main(["render", str(pk), "--photo", "photo-0", "--bind", f"food={tmp_path / 'food.toml'}",
                     "-o", str(tmp_path / "a.exr"), "--quality", "draft"]) == 0
    assert np.array_equal(_exr(tmp_path / "a.exr")[1][..., :3], res.image)


def test_bad_background_is_refused(small, capsys):
    root, pk, _, _ = small
    with pytest.raises(SystemExit) as e:
        cli_main(["render", str(pk), "--photo", "photo-0", "--bind", f"food={root / 'food.toml'}",
                  "-o", str(root / "x.exr"), "--background", "sky"])
    assert e.value.code == 2 and not (root / "x.exr").exists()


# --------------------------------------------------------------------------- against Mitsuba 3

CAM = {"position": [0.0, 30.0, 72.0], "look_at": [0.0, -2.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 36.0}


def _objects():
    ball = trimesh.creation.icosphere(4, radius=9.0)
    ball.apply_translation([-6.0, 0.0, 0.0])
    block = trimesh.creation.box(extents=[10.0, 12.0, 10.0])
    block.apply_translation([10.0, -3.0, -2.0])
    block.unmerge_vertices()   # flat faces: per-face normals in both renderers, not averaged corners
    board = trimesh.Trimesh(vertices=[[-22, -9, -18], [22, -9, -18], [22, -9, 16], [-22, -9, 16]],
                            faces=[[0, 2, 1], [0, 3, 2]], process=False)   # open: a board, not food
    return [SynthObject("ball", ball, "food"), SynthObject("block", block, "block"),
            SynthObject("board", board, "board")]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mitsuba-dome")
    write_packet(folder, "mitsuba-dome", _objects(), [SynthPhoto("dome", CAM, [DOME, KEY], size=(H, W))])

    from lookdev.extras.mitsuba_bridge import photo_to_mitsuba_dict, render_mitsuba

    def two(a):
        return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": a}}}

    d = photo_to_mitsuba_dict(folder, "dome", bsdfs={s: two(a) for s, a in ALBEDO.items()},
                              integrator={"type": "path", "max_depth": 2}, spp=SPP)
    ref = render_mitsuba(d, spp=SPP, seed=1)
    # Mitsuba's coverage of any geometry: white albedo AOV, no lights (box filter = pixel area)
    d = photo_to_mitsuba_dict(folder, "dome", bsdfs={s: two([1.0, 1.0, 1.0]) for s in ALBEDO},
                              integrator={"type": "aov", "aovs": "alb:albedo"}, spp=256, with_lights=False)
    from lookdev.extras.mitsuba_bridge import render_mitsuba_channels

    cov = render_mitsuba_channels(d, 256, seed=2)[..., 0]
    ours = render(load_packet(folder), "dome", {s: _lambert(s) for s in ALBEDO}, quality="final", cache=RenderCache())
    return folder, ref, np.clip(cov, 0, 1), ours


def test_coverage_is_any_geometry_like_mitsuba(scene):
    _, _, cov, ours = scene
    edge = (cov > 0.02) & (cov < 0.98)
    assert edge.sum() > 60
    # the open board is a third of the picture: left out of the coverage, err.mean() would be ~0.3
    assert (ours.coverage == 1).sum() > 0.3 * H * W
    err = np.abs(ours.coverage - cov)
    assert float(err.mean()) < 0.01 and float(err[edge].mean()) < 0.12, (err.mean(), err[edge].mean())


def test_background_is_mitsubas_dome(scene):
    _, ref, cov, ours = scene
    sky = np.float32(DOME["color"]) * np.float32(DOME["intensity"])
    np.testing.assert_array_equal(ours.background, sky)
    from scipy.ndimage import binary_dilation

    # pixels with no geometry in their 3x3 neighbourhood (the AOV's samples can miss a sliver)
    empty = ~binary_dilation((cov > 0) | (ours.coverage > 0), np.ones((3, 3), bool))
    assert empty.sum() > 200
    np.testing.assert_allclose(ref[empty], np.broadcast_to(sky, (empty.sum(), 3)), rtol=1e-4)
    np.testing.assert_array_equal(ours.picture()[empty], np.broadcast_to(sky, (empty.sum(), 3)))


def test_composited_edges_match_mitsuba(scene, tmp_path):
    _, ref, cov, ours = scene
    mask = cov > 0.02                     # every pixel some geometry touches, edges included
    old = float(delta_e2000(ref, ours.image)[mask].mean())
    new = float(delta_e2000(ref, ours.picture())[mask].mean())
    print(f"mean dE2000 over the mask ({mask.sum()} px): black background {old:.3f}, composited {new:.3f}")
    assert new < 0.6 < old, (new, old)

    # lookdev report compares the composited render: Mitsuba's image as the photo, that mask
    pk = write_packet(tmp_path / "pk", "mitsuba-dome", _objects(),
                      [SynthPhoto("dome", CAM, [DOME, KEY], image=ref, mask=mask, size=(H, W))])
    presets = tmp_path / "presets"
    presets.mkdir()
    for s in ALBEDO:
        save_preset(_lambert(s), presets / f"{s}.toml")
    assert cli_main(["report", str(pk), "--presets", str(presets), "-o", str(tmp_path / "rep"),
                     "--max-delta-e", "0.6"]) == 0
    row = json.loads((tmp_path / "rep" / "report.json").read_text())["packets"][0]["photos"][0]
    assert row["delta_e2000_mean"] == pytest.approx(new, abs=0.02)
