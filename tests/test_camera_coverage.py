"""shading.camera_coverage: the fit's "fully covered at the images' supersampling" mask, from ss x ss
rasters at the photo's own size with the image plane shifted to each supersample (the raster
program the residual's static compiled already), equal to the coverage of a static built at ss
(one raster at ss times the size).

Why it matters (issue #14): the raster at twice the size compiled a program of its own on the
empty-cache fit's critical path (~1.5 s on 2 cores).
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from lookdev import shading
from lookdev.extras import synth
from lookdev.geometry.scene import build_scene
from lookdev.io.packet import load_packet
from lookdev.shading.static import _camera_raster

KEY = [{"kind": "distant", "direction": [0.0, 0.0, -1.0], "color": [1.0, 1.0, 1.0], "intensity": 1.0}]


@pytest.fixture(scope="module")
def packet(tmp_path_factory):
    """A ball and a box seen from off axis (slanted silhouettes, one object in front of the
    other) at a non-square size."""
    folder = tmp_path_factory.mktemp("cov")
    ball = trimesh.creation.icosphere(subdivisions=2, radius=8.0)
    box = trimesh.creation.box(extents=(10.0, 6.0, 4.0))
    box.apply_translation((9.0, -3.0, -6.0))
    cam = {"position": [14.0, 9.0, 55.0], "look_at": [2.0, 0.0, 0.0], "up": [0.1, 1.0, 0.0], "fov_y_deg": 35.0}
    synth.write_packet(folder, "cov", [synth.SynthObject("ball", ball, "food"), synth.SynthObject("box", box, "food")],
                       [synth.SynthPhoto("p", cam, KEY, size=(36, 52))])
    pk = load_packet(folder)
    return pk, build_scene(pk)


@pytest.mark.parametrize("ss", [1, 2, 3])
def test_camera_coverage_is_the_coverage_at_ss_times_the_size(packet, ss):
    pk, scene = packet
    ph = pk.photo("p")
    ours = shading.camera_coverage(scene, ph, 1.0, ss)
    ref = _camera_raster(scene, ph.camera, ph.height, ph.width, ss)["coverage"]
    assert ours.shape == ref.shape == (36, 52) and ours.dtype == np.float32
    partial = (ref > 0) & (ref < 1)
    assert partial.sum() > 20 if ss > 1 else partial.sum() == 0   # a real antialiased edge to agree on
    np.testing.assert_array_equal(ours, ref)


def test_a_shifted_image_plane_samples_off_the_pixel_centre(packet):
    """Shifted by (0.25, 0.25) px, the raster at (H, W) samples where the raster at (2H, 2W) has
    the lower-right sample of each 2 x 2 block (at j + 0.75, i + 0.75 in pixels)."""
    pk, scene = packet
    ph = pk.photo("p")
    centre = _camera_raster(scene, ph.camera, ph.height, ph.width, 1)["coverage"]
    q = _camera_raster(scene, ph.camera, ph.height, ph.width, 1, (0.25, 0.25))["coverage"]
    two = _camera_raster(scene, ph.camera, 2 * ph.height, 2 * ph.width, 1)["tri"].reshape(2 * ph.height, 2 * ph.width)
    assert not np.array_equal(q, centre)
    np.testing.assert_array_equal(q, (two[1::2, 1::2] >= 0).astype(np.float32))
