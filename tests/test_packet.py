"""Packet loader: the spec's example loads; bad input names the file and key."""
import math
from pathlib import Path

import numpy as np
import pytest

from lookdev.io.errors import LookdevError, LookdevWarning
from lookdev.io.images import write_exr, write_png
from lookdev.io.packet import load_mask, load_packet, load_photo
from lookdev.extras.synth import sphere_packet

SPEC_EXAMPLE = '''
format = "lookdev-packet/1"
name = "potato-sphere"
description = "Peeled potato, key light from top left"
units = "mm"

[[objects]]
name = "potato"
mesh = "geometry/potato.ply"
material = "potato"
transform = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]

[[photos]]
name = "key-left"
file = "photos/key-left.exr"
colorspace = "lin_rec709"
mask = "photos/key-left.mask.png"
role = "fit"
exposure = 0.0

[photos.camera]
position = [0.0, 0.0, 120.0]
look_at = [0.0, 0.0, 0.0]
up = [0.0, 1.0, 0.0]
fov_y_deg = 25.0

[[photos.lights]]
kind = "rect"
position = [60.0, 70.0, 60.0]
look_at = [0.0, 0.0, 0.0]
up = [0.0, 1.0, 0.0]
size = [30.0, 30.0]
color = [1.0, 1.0, 1.0]
intensity = 40.0

[[photos.lights]]
kind = "dome"
color = [1.0, 1.0, 1.0]
intensity = 0.05
'''


@pytest.fixture
def spec_packet(tmp_path):
    import trimesh

    (tmp_path / "geometry").mkdir()
    (tmp_path / "photos").mkdir()
    trimesh.creation.icosphere(2, radius=20).export(tmp_path / "geometry/potato.ply")
    img = np.full((24, 32, 3), 0.25, np.float32)
    write_exr(tmp_path / "photos/key-left.exr", img, half=True)
    m = np.zeros((24, 32, 3), np.float32)
    m[5:15, 8:20] = 1
    write_png(tmp_path / "photos/key-left.mask.png", m, encoded=True)
    (tmp_path / "packet.toml").write_text(SPEC_EXAMPLE)
    return tmp_path


def test_spec_example_loads_unchanged(spec_packet):
    pk = load_packet(spec_packet)
    assert pk.name == "potato-sphere" and pk.units == "mm"
    assert pk.slots == ("potato",)
    ph = pk.photos[0]
    assert (ph.height, ph.width) == (24, 32)
    assert [L.kind for L in ph.lights] == ["rect", "dome"]
    assert ph.lights[0].size == (30.0, 30.0)
    img = load_photo(pk, ph)
    assert img.shape == (24, 32, 3) and img.dtype == np.float32
    assert np.allclose(img, 0.25, atol=1e-3)
    mask = load_mask(pk, ph)
    assert mask.sum() == 10 * 12 and mask[5, 8] and not mask[0, 0]


def _edit(folder: Path, old: str, new: str):
    p = folder / "packet.toml"
    s = p.read_text()
    assert old in s
    p.write_text(s.replace(old, new, 1))


@pytest.mark.parametrize("old,new,key", [
    ('format = "lookdev-packet/1"', 'format = "lookdev-packet/9"', "format"),
    ('intensity = 40.0', 'intensity = -40.0', "photos[0].lights[0].intensity"),
    ('intensity = 40.0', 'intensity = nan', "photos[0].lights[0].intensity"),
    ('intensity = 40.0', 'intensity = inf', "photos[0].lights[0].intensity"),
    ('intensity = 40.0', 'intensity = "bright"', "photos[0].lights[0].intensity"),
    ('size = [30.0, 30.0]', 'size = [0.0, 30.0]', "photos[0].lights[0].size[0]"),
    ('kind = "rect"', 'kind = "spot"', "photos[0].lights[0].kind"),
    ('colorspace = "lin_rec709"', 'colorspace = "rec2020"', "photos[0].colorspace"),
    ('role = "fit"', 'role = "train"', "photos[0].role"),
    ('mesh = "geometry/potato.ply"', 'mesh = "../outside.ply"', "objects[0].mesh"),
    ('mesh = "geometry/potato.ply"', 'mesh = "/etc/passwd"', "objects[0].mesh"),
    ('mesh = "geometry/potato.ply"', 'mesh = "geometry/missing.ply"', "objects[0].mesh"),
    ('fov_y_deg = 25.0', 'fov_y_deg = 0.0', "photos[0].camera.fov_y_deg"),
    ('fov_y_deg = 25.0', '', "photos[0].camera.fov_y_deg"),
    ('name = "potato-sphere"', 'name = "Potato Sphere"', "name"),
])
def test_bad_values_name_file_and_key(spec_packet, old, new, key):
    _edit(spec_packet, old, new)
    with pytest.raises(LookdevError) as e:
        load_packet(spec_packet)
    assert e.value.key == key, str(e.value)
    assert "packet.toml" in str(e.value)


def test_malformed_toml(spec_packet):
    (spec_packet / "packet.toml").write_text("format = \n[[objects]")
    with pytest.raises(LookdevError, match="malformed TOML"):
        load_packet(spec_packet)


def test_symlink_out_of_packet_refused(spec_packet, tmp_path_factory):
    outside = tmp_path_factory.mktemp("outside") / "x.ply"
    outside.write_bytes((spec_packet / "geometry/potato.ply").read_bytes())
    (spec_packet / "geometry/link.ply").symlink_to(outside)
    _edit(spec_packet, 'mesh = "geometry/potato.ply"', 'mesh = "geometry/link.ply"')
    with pytest.raises(LookdevError, match="leaves the packet folder"):
        load_packet(spec_packet)


def test_mask_wrong_size(spec_packet):
    write_png(spec_packet / "photos/key-left.mask.png", np.ones((10, 10, 3), np.float32), encoded=True)
    with pytest.raises(LookdevError) as e:
        load_packet(spec_packet)
    assert e.value.key == "photos[0].mask"


def test_unknown_keys_warn_and_are_kept(spec_packet):
    _edit(spec_packet, 'units = "mm"', 'units = "mm"\nshutter = 0.5')
    with pytest.warns(LookdevWarning, match="shutter"):
        pk = load_packet(spec_packet)
    assert pk.extras == {"shutter": 0.5}


@pytest.mark.parametrize("bits", ["uint8", "uint16", "half", "float"])
def test_photo_bit_depths(tmp_path, bits):
    import OpenImageIO as oiio

    folder = sphere_packet(tmp_path / "p", size=(8, 8))
    ext = "png" if bits in ("uint8", "uint16") else "exr"
    path = folder / f"photos/photo-0.{ext}"
    spec = oiio.ImageSpec(8, 8, 4, bits)  # RGBA: alpha must be dropped
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    px = np.zeros((8, 8, 4), np.float32)
    px[..., :3] = 0.5
    px[..., 3] = 1.0
    out.write_image(px if bits in ("half", "float") else (px * (255 if bits == "uint8" else 65535)).astype(bits))
    out.close()
    t = (folder / "packet.toml").read_text().replace("photos/photo-0.exr", f"photos/photo-0.{ext}")
    if ext == "png":
        t = t.replace('colorspace = "lin_rec709"', 'colorspace = "srgb"')
    (folder / "packet.toml").write_text(t)
    pk = load_packet(folder)
    img = load_photo(pk, pk.photos[0])
    want = 0.5 if ext == "exr" else ((0.5 + 0.055) / 1.055) ** 2.4
    assert img.shape == (8, 8, 3)
    assert np.allclose(img, want, atol=4e-3)


def test_exposure_applied(tmp_path):
    folder = sphere_packet(tmp_path / "p", size=(4, 4))
    write_exr(folder / "photos/photo-0.exr", np.full((4, 4, 3), 0.1, np.float32))
    t = (folder / "packet.toml").read_text().replace('role = "fit"', 'role = "fit"\nexposure = 1.0')
    (folder / "packet.toml").write_text(t)
    pk = load_packet(folder)
    assert np.allclose(load_photo(pk, pk.photos[0]), 0.2)


def test_truncated_and_empty_images(spec_packet):
    p = spec_packet / "photos/key-left.exr"
    data = p.read_bytes()
    p.write_bytes(b"")
    with pytest.raises(LookdevError, match="empty"):
        load_packet(spec_packet)
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(LookdevError) as e:
        pk = load_packet(spec_packet)
        load_photo(pk, pk.photos[0])
    assert "key-left.exr" in str(e.value)


def test_acescg_converted_to_rec709(tmp_path):
    import colour

    folder = sphere_packet(tmp_path / "p", size=(2, 2))
    ap1 = np.array([0.2, 0.5, 0.1], np.float32)
    write_exr(folder / "photos/photo-0.exr", np.tile(ap1, (2, 2, 1)))
    t = (folder / "packet.toml").read_text().replace('colorspace = "lin_rec709"', 'colorspace = "acescg"')
    (folder / "packet.toml").write_text(t)
    pk = load_packet(folder)
    want = colour.RGB_to_RGB(ap1, colour.RGB_COLOURSPACES["ACEScg"], colour.RGB_COLOURSPACES["ITU-R BT.709"],
                             chromatic_adaptation_transform="CAT02")
    got = load_photo(pk, pk.photos[0])[0, 0]
    assert np.allclose(got, want, atol=1e-3)
    assert not np.allclose(got, ap1, atol=1e-2)
