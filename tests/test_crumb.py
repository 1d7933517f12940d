"""Bread's airy crumb (issue #18 part 1, course notes ch. 2 section 4.4): shading/crumb.py.

Analytic cases of the march (no density: the surface itself; uniform density rho over depth D:
transmittance exp(-rho D)), check_grads of the term in its continuous parameters, bubbles
measured smaller near the crust than in the interior, and the renderer: a torn roll whose
[crumb] term is crumb.crumb_radiance, whose density 0 renders bit-identically to no [crumb].
"""
import dataclasses
from pathlib import Path

import equinox as eqx

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy import ndimage

from lookdev import shading
from lookdev.io.packet import load_packet
from lookdev.io.preset import load_preset
from lookdev.shading import crumb, scatter
from lookdev.tools.gallery import roll_cut_plane, rig_packet, scaled_preset, shape_mesh
from lookdev.tools.rendering import RenderCache

ROOT = Path(__file__).resolve().parent.parent
TINY = shading.RenderSettings(ss=1, grid=20, surface_samples=1500, gummi_res=64, gummi_layers=4,
                              lights=shading.Quality.draft())
K = crumb.STEPS


def _synthetic(pc=4, seed=0, s_deep=50.0):
    """CrumbData of ``pc`` points inside a loaf (all inside, ``s_deep`` below the crust)."""
    r = np.random.default_rng(seed)
    x = r.uniform(-8, 8, (pc, K, 3)).astype(np.float32)
    n = r.normal(size=(pc, K, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return crumb.CrumbData(pix=jnp.arange(pc, dtype=jnp.int32), weight=jnp.ones(pc), x=jnp.asarray(x),
                           n=jnp.asarray(n, jnp.float32), s=jnp.full((pc, K), s_deep, jnp.float32),
                           inside=jnp.ones((pc, K)), dt=jnp.full((pc,), 0.5, jnp.float32))


def _params(pc, **over):
    v = dict(amount=1.0, color=(0.8, 0.7, 0.5), rho0=3.0, layer_scale=(5.0, 2.5, 1.2), layer_weight=(1.0, 0.9, 0.7),
             layer_threshold=(0.4, 0.35, 0.3), wall=0.08, crust=1.5, crust_depth=10.0, compress=0.6, shadow=3.0)
    v.update(over)
    return {k: jnp.broadcast_to(jnp.asarray(a, jnp.float32), (pc,) + np.shape(a)) for k, a in v.items()}


@jax.jit
def _radiance(p, cr, base, albedo, e):
    return crumb.crumb_radiance(base, albedo, p["amount"], p["color"], p["rho0"], p["layer_scale"], p["layer_weight"],
                                p["layer_threshold"], p["wall"], p["crust"], p["crust_depth"], p["compress"],
                                p["shadow"], cr, e)


def test_march_without_density_is_what_lies_behind_and_uniform_density_is_beer_lambert():
    r = np.random.default_rng(1)
    L = jnp.asarray(r.uniform(0, 1, (5, K, 3)), jnp.float32)
    behind = jnp.asarray(r.uniform(0, 1, (5, 3)), jnp.float32)
    dt = jnp.full((5,), 0.25, jnp.float32)
    c, t = crumb.march(jnp.zeros((5, K)), dt, L, behind)
    np.testing.assert_array_equal(np.asarray(c), np.asarray(behind))
    np.testing.assert_array_equal(np.asarray(t), 1.0)
    rho, D = 1.7, 0.25 * K
    const = jnp.broadcast_to(L[:, :1], L.shape)            # one colour along the ray
    c, t = crumb.march(jnp.full((5, K), rho), dt, const, behind)
    np.testing.assert_allclose(np.asarray(t), np.exp(-rho * D), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(c), (1 - np.exp(-rho * D)) * np.asarray(L[:, 0]) + np.exp(-rho * D) * behind,
                               rtol=1e-5)


def test_crumb_radiance_analytic_cases():
    cr = _synthetic(pc=4)
    r = np.random.default_rng(2)
    base = jnp.asarray(r.uniform(0.1, 1, (6, 3)), jnp.float32)
    albedo = jnp.asarray(r.uniform(0.1, 1, (6, 3)), jnp.float32)
    e = jnp.asarray(r.uniform(0.5, 2, (4, K, 3)), jnp.float32)
    # density 0: the un-marched surface, exactly, everywhere
    out = _radiance(_params(4, rho0=0.0), cr, base, albedo, e)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(base))
    # no bubbles (weights 0) and nothing lit inside: uniform density rho over D = K dt
    out = _radiance(_params(4, layer_weight=(0.0, 0.0, 0.0), rho0=0.3), cr, base, albedo, jnp.zeros_like(e))
    D = 0.5 * K
    np.testing.assert_allclose(np.asarray(out[:4]), np.exp(-0.3 * D) * np.asarray(base[:4]), rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(out[4:]), np.asarray(base[4:]))   # off the torn face: untouched
    # bubbles let the ray go deeper: less of the first step, more of what lies behind
    solid = _radiance(_params(4, layer_weight=(0.0, 0.0, 0.0)), cr, base, albedo, jnp.zeros_like(e))
    airy = _radiance(_params(4, layer_threshold=(1.5, 1.5, 1.5), layer_weight=(0.9, 0.9, 0.9)), cr, base, albedo,
                     jnp.zeros_like(e))
    assert np.all(np.asarray(airy[:4]) > np.asarray(solid[:4]) + 1e-3)


def test_crumb_term_gradients_pass_check_grads():
    cr = _synthetic(pc=2, s_deep=4.0)          # inside the compression profile and near the crust
    cr = dataclasses.replace(cr, s=cr.s * jnp.linspace(0.3, 2.0, K)[None])
    r = np.random.default_rng(3)
    base = jnp.asarray(r.uniform(0.1, 1, (3, 3)), jnp.float32)
    albedo = jnp.asarray(r.uniform(0.1, 1, (3, 3)), jnp.float32)
    e = jnp.asarray(r.uniform(0.5, 2, (2, K, 3)), jnp.float32)
    p0 = _params(2, rho0=0.8, amount=0.7)

    @jax.jit
    def f(p):
        return jnp.sum(_radiance(p, cr, base, albedo, e) * jnp.array([0.3, 0.5, 0.7]))

    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree.leaves(jax.grad(f)(p0)))
    check_grads(f, (p0,), order=1, modes=("fwd", "rev"), eps=1e-2, atol=2e-2, rtol=2e-2)
    # the layer scale reaches the picture through the smooth F1 (a hard min would not be smooth)
    g = jax.grad(f)(p0)
    assert float(jnp.abs(g["layer_scale"]).max()) > 1e-4 and float(jnp.abs(g["compress"]).max()) > 1e-5


def _mean_chord(solid, axis_len):
    """Mean length (in samples) of bubble runs (solid < 0.5) along axis 0, by depth band."""
    runs = []
    for j in range(solid.shape[1]):
        lab, n = ndimage.label(solid[:, j] < 0.5)
        for i in range(1, n + 1):
            idx = np.nonzero(lab == i)[0]
            if idx[0] > 0 and idx[-1] < axis_len - 1:      # whole bubbles only
                runs.append((idx.mean(), len(idx)))
    return np.array(runs)


@jax.jit
def _slab(x, n, s, compress):
    return crumb.solid_fraction(x, n, s, (3.0, 3.0, 3.0), (1.0, 0.0, 0.0), (0.4, 0.4, 0.4), 0.05, 0.5, 15.0, compress)


def test_bubbles_are_compressed_toward_the_crust():
    """A slab under a flat crust (normal +z): bubble chords along the normal, near the crust
    (depth 2-5 mm) against the interior (depth 16-30 mm); compress 0 is the control: equal."""
    depth = np.linspace(0.0, 30.0, 301)                  # 0.1 mm along the normal
    lateral = np.linspace(0.0, 300.0, 600)
    s, y = np.meshgrid(depth, lateral, indexing="ij")
    x = jnp.asarray(np.stack([y.ravel(), np.zeros(s.size), -s.ravel()], 1), jnp.float32)
    n = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], jnp.float32), x.shape)
    ratio = {}
    for compress in (0.7, 0.0):
        solid = np.asarray(_slab(x, n, jnp.asarray(s.ravel(), jnp.float32), compress)[0]).reshape(s.shape)
        runs = _mean_chord(solid, len(depth))
        d = runs[:, 0] * (depth[1] - depth[0])
        ratio[compress] = runs[(d > 2.0) & (d < 5.0), 1].mean() / runs[(d > 16.0) & (d < 30.0), 1].mean()
        # the crust: solid at the surface, bubbles fading in across its thickness (0.5 mm here)
        assert np.all(solid[depth <= 0.05] > 0.97) and solid[depth < 0.5].mean() > solid[depth > 16.0].mean() + 0.1
    assert ratio[0.7] < 0.7, ratio
    assert 0.8 < ratio[0.0] < 1.25, ratio


# --------------------------------------------------------------------------- the renderer

@pytest.fixture(scope="module")
def roll(tmp_path_factory):
    pk = load_packet(rig_packet(tmp_path_factory.mktemp("roll") / "roll", "roll", 50.0, px=40))
    p = scaled_preset(load_preset(ROOT / "materials" / "bread-crumb.toml"), 50.0 / 90.0)
    cache = RenderCache()
    sc = cache.scene(pk)

    terms = eqx.filter_jit(shading.shade_terms)

    def render(preset, values=None):
        """(static, params, shade_terms, image) of ``preset``; ``values`` change params only (no rebuild)."""
        pr = {"food": preset}
        st = shading.build_static(pk, sc, pk.photos[0], pr, TINY)
        params = shading.preset_params(pr, st, pk.units)
        params.update({k: jnp.full_like(params[k], v) for k, v in (values or {}).items()})
        t = terms(params, st)
        return st, params, t, np.asarray(shading.resolve(t["coated"] + t["cards"] + t["specular"], st))

    return pk, p, render


def test_roll_cut_plane_is_the_meshs_flat_face():
    m = shape_mesh("roll", 90.0)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    pt, nrm = roll_cut_plane(90.0)
    d = (np.asarray(m.vertices) - pt) @ np.asarray(nrm)
    assert d.max() < 1e-6 and np.sum(np.abs(d) < 1e-6) > 200     # the cut: a flat disc, all else behind it
    p = load_preset(ROOT / "materials" / "bread-crumb.toml")
    np.testing.assert_allclose(p.values["crumb.plane_point"], pt, atol=1e-4)
    np.testing.assert_allclose(p.values["crumb.plane_normal"], nrm, atol=1e-5)


def test_crumb_term_of_shade_is_crumb_radiance_and_density_zero_draws_no_crumb(roll):
    pk, p, render = roll
    st, params, t, img = render(p)
    assert "crumb" in shading.used_terms({"food": p}) and "crumb" in st.terms
    cr = st.crumb
    assert cr.pix.shape[0] > 50 and float(cr.inside.mean()) > 0.9
    # the term: one call of crumb.crumb_radiance on the scatter grid read at the march points
    v = p.converted(pk.units).values
    (grp,) = st.groups
    m_idx, m_w, rows = grp.march
    pre = np.asarray(v["scatter.pre_tint"], np.float32) * np.asarray(grp.sample_amount)[:, None]
    _, m = scatter.scatter_and_read(grp.geom, grp.e_scatter * pre, v["scatter.distance"] / grp.voxel, np.ones(3),
                                    v["scatter.post_tint"], m_idx, m_w)
    e = np.zeros((cr.pix.shape[0] * K, 3), np.float32)
    e[np.asarray(rows)] = np.asarray(m) / (np.asarray(v["scatter.pre_tint"]) * np.asarray(v["scatter.post_tint"]))
    pc = lambda k: np.broadcast_to(np.asarray(v[k], np.float32), (cr.pix.shape[0],) + np.shape(v[k]))  # noqa: E731
    want = jax.jit(crumb.crumb_radiance)(
        t["base"], t["albedo"], pc("crumb.amount"), pc("crumb.color"), pc("crumb.density"), pc("crumb.layer_scale"),
        pc("crumb.layer_weight"), pc("crumb.layer_threshold"), pc("crumb.wall"), pc("crumb.crust"),
        pc("crumb.crust_depth"), pc("crumb.compress"), pc("crumb.shadow"), cr, e.reshape(-1, K, 3))
    np.testing.assert_allclose(np.asarray(t["crumb"]), np.asarray(want), rtol=2e-5, atol=1e-6)
    # the torn face really changes, nothing else does
    on = np.isin(np.arange(st.pos.shape[0]), np.asarray(cr.pix))
    diff = np.abs(np.asarray(t["crumb"]) - np.asarray(t["base"])).max(1)
    assert diff[on].mean() > 0.01 and np.all(diff[~on] == 0)

    # without [crumb]: no crumb data, and the crumb term is the base itself
    no_section = dataclasses.replace(p, sections=p.sections - {"crumb"}, values={**p.values, "crumb.amount": 0.0})
    st0, _, t0, img0 = render(no_section)
    assert st0.crumb is None and "crumb" not in st0.terms and all(g.march is None for g in st0.groups)
    np.testing.assert_array_equal(np.asarray(t0["crumb"]), np.asarray(t0["base"]))
    # density 0: the crumb term is the base exactly (crumb_radiance), so the picture is the one
    # without [crumb] up to float32 rounding (the lobe-1 blur is then one program with the march
    # read, scatter.scatter_and_read, which XLA fuses differently from scatter.scatter)
    _, _, t_d0, img_d0 = render(p, {"crumb.density": 0.0})
    np.testing.assert_array_equal(np.asarray(t_d0["crumb"]), np.asarray(t_d0["base"]))
    np.testing.assert_allclose(img_d0, img0, rtol=1e-5, atol=1e-6)
    assert np.abs(img - img0).max() > 0.02


# --------------------------------------------------------------------------- deformation texture

def _st_map(n=33, const=None):
    """An ST map (n,n,3) f32, row 0 the top: R = u, G = t at the texel centres (the identity), or
    R = G = ``const`` everywhere."""
    c = (np.arange(n) + 0.5) / n
    u, t = np.meshgrid(c, c[::-1])
    img = np.stack([u, t, np.zeros_like(u)], -1) if const is None else np.full((n, n, 3), const)
    return img.astype(np.float32)


def _deformed(cr, tex, axes="xy", scale=40.0):
    dx = crumb.deform_offsets(np.asarray(cr.x).reshape(-1, 3), tex, axes, scale).reshape(cr.x.shape)
    return dataclasses.replace(cr, dx=jnp.asarray(dx))


@jax.jit
def _radiance_d(p, cr, base, albedo, e, amount):
    return crumb.crumb_radiance(base, albedo, p["amount"], p["color"], p["rho0"], p["layer_scale"], p["layer_weight"],
                                p["layer_threshold"], p["wall"], p["crust"], p["crust_depth"], p["compress"],
                                p["shadow"], cr, e, amount)


def test_identity_deformation_leaves_the_crumb_unchanged_and_a_constant_one_flattens_the_plane():
    cr = _synthetic(pc=6, s_deep=4.0)           # x in +-8, inside the texture's +-20 centres
    r = np.random.default_rng(5)
    base = jnp.asarray(r.uniform(0.1, 1, (6, 3)), jnp.float32)
    e = jnp.asarray(r.uniform(0.5, 2, (6, K, 3)), jnp.float32)
    p, one = _params(6, rho0=2.0), jnp.ones(6, jnp.float32)
    ident = _deformed(cr, _st_map())
    assert np.abs(np.asarray(ident.dx)).max() < 1e-4
    np.testing.assert_allclose(np.asarray(_radiance_d(p, ident, base, base, e, one)),
                               np.asarray(_radiance(p, cr, base, base, e)), rtol=1e-5, atol=1e-6)
    # R = G = const: every point's x, y become 0.2 * 40 = 8 mm; points that differ only in x, y
    # (same z, depth and normal per step) then read one density, so one colour
    x = np.asarray(cr.x).copy()
    x[..., 2] = np.linspace(-6.0, 6.0, K)[None]
    flat = dataclasses.replace(cr, x=jnp.asarray(x), n=jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), cr.n.shape))
    b1, e1 = jnp.broadcast_to(base[:1], base.shape), jnp.broadcast_to(e[:1], e.shape)
    const = _radiance_d(p, _deformed(flat, _st_map(const=0.7)), b1, b1, e1, one)
    assert np.abs(np.asarray(const) - np.asarray(const[:1])).max() < 1e-6
    plain = _radiance(p, flat, b1, b1, e1)        # control: without the texture they differ
    assert np.abs(np.asarray(plain) - np.asarray(plain[:1])).max() > 1e-3
    # the density along the projection axis is untouched: the offsets have no z part
    assert np.all(np.asarray(_deformed(flat, _st_map(const=0.7)).dx)[..., 2] == 0)


def test_deform_amount_passes_check_grads():
    tex = _st_map()                     # a slight twist of the identity: offsets of ~0.5 mm
    tex[..., 0] += 0.015 * np.sin(6.0 * tex[..., 1])
    tex[..., 1] -= 0.015 * np.sin(6.0 * tex[..., 0])
    cr = _deformed(_synthetic(pc=2, s_deep=4.0), tex, axes="zx", scale=30.0)
    assert 0.1 < np.abs(np.asarray(cr.dx)).max() < 1.0
    r = np.random.default_rng(6)
    base = jnp.asarray(r.uniform(0.1, 1, (3, 3)), jnp.float32)
    e = jnp.asarray(r.uniform(0.5, 2, (2, K, 3)), jnp.float32)
    p = _params(2, rho0=0.8)

    @jax.jit
    def f(a):
        return jnp.sum(_radiance_d(p, cr, base, base, e, a) * jnp.array([0.3, 0.5, 0.7]))

    a0 = jnp.array([0.4, 0.7], jnp.float32)
    assert float(jnp.abs(jax.grad(f)(a0)).max()) > 1e-4
    check_grads(f, (a0,), order=1, modes=("fwd", "rev"), eps=1e-2, atol=2e-2, rtol=2e-2)


def _crumb_toml(folder, extra):
    text = (ROOT / "materials" / "bread-crumb.toml").read_text().replace("[crumb]\n", "[crumb]\n" + extra, 1)
    f = folder / "crumb.toml"
    f.write_text(text)
    return f


def test_bad_deform_keys_are_errors_naming_file_and_key(tmp_path):
    from lookdev.io.errors import LookdevError

    (tmp_path / "warp.exr").write_bytes(b"")
    sub = tmp_path / "presets"
    sub.mkdir()
    (sub / "w.exr").write_bytes(b"")
    for extra, key in (('deform = "../warp.exr"\n', "crumb.deform"), ('deform = "textures/none.exr"\n', "crumb.deform"),
                       ('deform_amount = 0.5\n', "crumb.deform_amount"),
                       ('deform = "w.exr"\ndeform_axes = "xx"\n', "crumb.deform_axes")):
        f = _crumb_toml(sub, extra)
        with pytest.raises(LookdevError) as e:
            load_preset(f)
        assert e.value.file == str(f) and e.value.key == key, (extra, e.value.key)


def test_deform_preset_round_trips_and_renders(roll, tmp_path):
    from lookdev.io.images import write_exr
    from lookdev.io.preset import preset_from_dict, save_preset, to_dict

    pk, p, render = roll
    (tmp_path / "textures").mkdir()
    write_exr(tmp_path / "textures" / "warp.exr", _st_map(const=0.5))
    f = _crumb_toml(tmp_path, 'deform = "textures/warp.exr"\ndeform_axes = "xy"\ndeform_amount = 0.8\n'
                              'deform_scale = 60.0\n')
    q = load_preset(f)
    assert q.texts == {"crumb.deform": "textures/warp.exr", "crumb.deform_axes": "xy"}
    d = to_dict(q)
    assert d["crumb"]["deform"] == "textures/warp.exr" and d["crumb"]["deform_amount"] == 0.8
    assert preset_from_dict(d, f).texts == q.texts
    out = save_preset(q, tmp_path / "out" / "crumb.toml")          # the texture travels with it
    assert load_preset(out).texts == q.texts and (tmp_path / "out" / "textures" / "warp.exr").is_file()
    assert "deform" not in to_dict(p)["crumb"] and "deform_amount" not in to_dict(p)["crumb"]
    from lookdev.interchange import mtlx   # MaterialX: a filename input, read back relative to the .mtlx

    (back,) = mtlx.import_mtlx(mtlx.write_mtlx(q, tmp_path / "crumb.mtlx"))
    assert back.texts == q.texts and back.values["crumb.deform_amount"] == pytest.approx(0.8)
    # the renderer: without the key no offsets at all; with it the torn face changes
    q = dataclasses.replace(scaled_preset(q, 50.0 / 90.0), file=f)
    st0, _, _, img0 = render(p)
    st1, _, _, img1 = render(q)
    assert st0.crumb.dx is None and st1.crumb.dx is not None
    assert np.abs(img1 - img0).max() > 0.02
