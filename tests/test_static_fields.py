"""The static build's per-point fields: only what the presets use is computed, and the shortcuts
give the same bits as the general path (issue 14: build only what the presets use)."""
import os
from pathlib import Path
from types import SimpleNamespace as NS

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np
import trimesh

from lookdev.geometry import scene as sc
from lookdev.io.preset import default_preset, load_preset
from lookdev.shading import static as st
from lookdev.shading import textures as tx

ROOT = Path(__file__).resolve().parent.parent


def _scene_and_points(tmp_path, n=4000):
    """A two-object scene (a ball and a box, the box moved) and G-buffer-like points on its faces:
    face, obj, bary (two weights, float32 as the rasterizer gives them) and world positions."""
    ball, box = trimesh.creation.icosphere(subdivisions=2, radius=1.0), trimesh.creation.box(extents=(1, 1, 1))
    ball.export(tmp_path / "ball.ply")
    box.export(tmp_path / "box.ply")
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.0]
    objs = [NS(name="ball", mesh="ball.ply", material="a", transform=None),
            NS(name="box", mesh="box.ply", material="b", transform=T)]
    scene = sc.build_scene(NS(objects=objs, units="mm", root=tmp_path))
    V, F, obj = sc.merged(scene)
    rng = np.random.default_rng(1)
    face = rng.integers(0, len(F), n)
    b = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    b = np.where(b.sum(1, keepdims=True) > 1, 1 - b, b).astype(np.float32)
    pos = (V[F[face, 0]] * (1 - b[:, :1] - b[:, 1:]) + V[F[face, 1]] * b[:, :1] + V[F[face, 2]] * b[:, 1:]).astype(np.float32)
    g = {"face": face, "obj": obj[face].astype(np.int32), "bary": b, "pos": pos, "pix": np.arange(n)}
    return scene, objs, g


def test_unbound_vertex_attr_is_the_interpolated_constant_bit_for_bit(tmp_path):
    scene, _, g = _scene_and_points(tmp_path)
    for default in (1.0, 0.0, 0.37):
        const = [np.full(len(o.vertices), default, np.float32) for o in scene.objects]
        general = st._interp_vertex_attr(scene, g, const, default)
        short = st._interp_vertex_attr(scene, g, [None] * len(scene.objects), default)
        assert short.dtype == np.float32 and short.shape == (len(g["face"]),)
        np.testing.assert_array_equal(short, general)
    # one object bound: the general path, its values interpolated (not the default)
    ramp = np.linspace(0, 2, len(scene.objects[0].vertices)).astype(np.float32)
    mixed = st._interp_vertex_attr(scene, g, [ramp, None], 1.0)
    on_ball = g["obj"] == 0
    assert mixed[on_ball].std() > 0.1
    np.testing.assert_allclose(mixed[~on_ball], 1.0, atol=1e-6)


def test_texture_fields_only_where_a_preset_has_a_pattern(tmp_path):
    scene, objs, g = _scene_and_points(tmp_path)
    plain = default_preset().converted("mm")
    berry = load_preset(ROOT / "materials" / "strawberry.toml").converted("mm")   # cellular colour > 0
    pobjs = [NS(transform=np.eye(4)), NS(transform=np.asarray(objs[1].transform))]
    out = st.texture_fields(scene, g, pobjs, {"a": berry, "b": plain})
    on_ball = g["obj"] == 0
    assert out["tex_cell"][on_ball].std() > 0.05      # the strawberry's cells, on its own object
    assert not out["tex_cell"][~on_ball].any()       # the plain box: no pattern
    for k in ("tex_noise", "tex_brown"):
        assert not out[k].any()
    np.testing.assert_allclose(out["pv_scatter"], 1.0, atol=1e-6)
    assert not out["fleck"].any()
    # the pattern is in object space: the moved box with the strawberry preset shows the cells its
    # own points (world minus the move) give, the same call food_fields makes
    out2 = st.texture_fields(scene, g, pobjs, {"a": plain, "b": berry})
    cell, _, _ = tx.food_fields(g["pos"][~on_ball] - np.float32([3.0, 0.0, 0.0]), berry.values)
    np.testing.assert_allclose(out2["tex_cell"][~on_ball], cell, atol=1e-5)
    assert not out2["tex_cell"][on_ball].any()
