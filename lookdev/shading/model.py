"""The Ratatouille food shading model, assembled: ``shade(params, static)``, pure JAX.

Radiance of a shaded point (all terms per RGB channel, lights summed; course notes chapter 2
sections 3-4, lighting chapter sections 3-4), each term one call of its module's function:

    albedo   = diffuse.color * textures * browning, jittered per object       (textures.albedo)
    E        = direct irradiance at the point (shadowed)                       (static.direct_light)
               + bounce.amount * sum_s board_color_s * B_s, the light of the lit open meshes
               (only where a preset has [bounce]; it feeds E_soft and scatter too) (bounce.py)
    E_soft   = normalised short blur of whole-surface irradiance, no tint      (scatter.scatter)
    diffuse  = albedo / pi * mix(E, E_soft, softening * (1 - fleck mask))      (scatter.softened_diffuse)
    scatter  = amount * post_tint * blur(pre_tint * E_surface; distance) / pi  (scatter.scatter_radiance)
               summed over the lobes [scatter], [scatter2], [scatter3] a preset switches on
               (static.used_lobes; d'Eon & Luebke 2007, GPU Gems 3 ch. 14: a few Gaussians)
    base     = smooth_max(diffuse, scatter; blend)                             (blend.smooth_max)
    crumb    = base with the marched crumb mixed in on the torn face, where a preset has [crumb]
               (course notes ch. 2 section 4.4)                                (crumb.crumb_radiance)
    gummi    = gummi.amount * albedo / pi * sum_l w_l E0_l clamp(exp(-falloff t_l), 0, 1) (1 - n.l_l)/2
                                                                               (gummi.gummi_radiance)
    depth    = only where a preset has [depth_tint] (issue #13 ext. 2; course notes ch. 2, the soup
               shader's "depth tinting"), else crumb + gummi: with t the view ray's path inside the
               food, T = depth_tint.color ** (t / depth_tint.distance) per channel, a = amount,
               depth = (1 - a T) crumb + a T L_behind + gummi, L_behind the dome where the ray
               leaves the scene (Gummi, light already through the food, is not thinned) (depth.depth_tint)
    coated   = depth * (1 - clip(coat.strength, 0, 1) F_coat) + coat cards     (cards.coat)
    cards    = reflection.strength * F(ior) * card radiance                   (cards.card_reflection)
    specular = specular.strength * GGX lobe of point-like lights               (cards.specular)
    L        = coated + cards + specular

``params``: key -> (S, ...) float32 stacked per slot (``stack_params``, ``preset_params``).
"""
from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from ..io.preset import LOBE_SECTIONS, PARAMS, Preset, to_params
from . import blend as _blend
from . import bounce as _bounce
from . import cards as _cards
from . import crumb as _crumb
from . import depth as _depth
from . import gummi as _gummi
from . import scatter as _scatter
from . import textures as _tex
from .static import JITTER, ROUGH, StaticPhoto


def stack_params(params_by_slot: dict[str, dict], slot_names: tuple[str, ...]) -> dict[str, jax.Array]:
    """slot -> {key: value} into key -> (S, ...) float32 arrays, in ``slot_names`` order."""
    return {p.key: jnp.stack([jnp.asarray(params_by_slot[s][p.key], jnp.float32) for s in slot_names]) for p in PARAMS}


TERMS = ("albedo", "diffuse", "scatter", "base", "crumb", "gummi", "depth", "coated", "cards", "specular")


def shade_terms(params: dict[str, jax.Array], st: StaticPhoto) -> dict[str, jax.Array]:
    """Every term of the model at the shaded points, each (P,3) float32, keyed by ``TERMS``.

    Each term is one call of the function that owns it (textures.albedo, scatter.softened_diffuse,
    scatter.scatter_radiance, blend.smooth_max, crumb.crumb_radiance, gummi.gummi_radiance, depth.depth_tint, cards.coat,
    cards.card_reflection, cards.specular); ``shade_points`` is ``coated + cards + specular``.
    tests/test_terms.py checks each against a direct call, so no copy can drift.
    """
    sl = st.slot
    gp = lambda k: params[k][sl]  # noqa: E731  per-point parameter
    P = st.pos.shape[0]
    albedo = _tex.albedo(gp("diffuse.color"), st.tex_cell, gp("texture.cellular_color"), st.tex_noise,
                         gp("texture.noise_color"), st.tex_brown, gp("browning.amount"), gp("browning.color"),
                         st.jitter if JITTER in st.terms else None, gp("jitter.hue"), gp("jitter.value"))
    e_direct = st.e_diffuse
    if st.bounce_e is not None:   # board light adds to the direct light (None: the seed's program)
        e_direct = e_direct + _bounce.bounce_irradiance(st.bounce_e, params["diffuse.color"], gp("bounce.amount"))
    blurred, soft, e_march = _blurs(params, st, e_direct)
    diffuse = _scatter.softened_diffuse(albedo, e_direct, soft, gp("diffuse.softening"), st.fleck)
    scatter = _scatter.scatter_radiance(gp("scatter.amount") * st.pv_scatter, blurred[0])
    # extra lobes add before the smooth max (one blend for the sum); with st.lobes == 1 this loop
    # is empty and the program is the seed's one-lobe model, op for op
    for sec, b in zip(LOBE_SECTIONS[1:st.lobes], blurred[1:]):
        scatter = scatter + _scatter.scatter_radiance(gp(f"{sec}.amount") * st.pv_scatter, b)
    base = _blend.smooth_max(diffuse, scatter, gp("scatter.blend")[:, None])
    crumb = base
    if st.crumb is not None:   # only where a preset has [crumb] (static.used_terms): else base, untouched
        cs = sl[st.crumb.pix]
        gc = lambda k: params[k][cs]  # noqa: E731  per torn-face point
        crumb = _crumb.crumb_radiance(base, albedo, gc("crumb.amount"), gc("crumb.color"), gc("crumb.density"),
                                      gc("crumb.layer_scale"), gc("crumb.layer_weight"), gc("crumb.layer_threshold"),
                                      gc("crumb.wall"), gc("crumb.crust"), gc("crumb.crust_depth"),
                                      gc("crumb.compress"), gc("crumb.shadow"), st.crumb, e_march,
                                      gc("crumb.deform_amount") if st.crumb.dx is not None else None)
    gummi = jnp.zeros((P, 3), jnp.float32)
    if st.gummi_t.shape[1] > 0:   # a diffuse light of transmitted colour
        gummi = _gummi.gummi_radiance(albedo, gp("gummi.amount"), st.gummi_e, gp("gummi.falloff"), st.gummi_t)
    body = crumb
    if st.depth is not None:   # only where a preset has [depth_tint] (static.used_terms): else untouched
        # Gummi is light that came through the food's thickness from a light: not thinned again
        body = _depth.depth_tint(crumb, gp("depth_tint.amount"), gp("depth_tint.distance"), gp("depth_tint.color"),
                                 st.depth)
    body = body + gummi
    # the oily coat over base + Gummi: its base keeps (1 - F) however strong the coat
    coated = _cards.coat(st.cards, st.pos, st.nrm, st.view, body, gp("coat.strength"), gp("coat.softness"),
                         gp("coat.ior"))
    cards = _cards.card_reflection(st.cards, st.pos, st.nrm, st.view, gp("reflection.strength"),
                                   gp("reflection.softness"), gp("reflection.ior"))
    if ROUGH in st.terms:   # GGX cards (reflection.roughness > 0 in some preset; slots at 0 keep mirror cards)
        rough = gp("reflection.roughness")
        cards = jnp.where((rough > 0)[:, None],
                          _cards.rough_card_reflection(st.cards, st.pos, st.nrm, st.view, gp("reflection.strength"),
                                                       gp("reflection.softness"), gp("reflection.ior"), rough),
                          cards)
    spec = jnp.zeros((P, 3), jnp.float32)
    if st.spec_l.shape[1] > 0:
        spec = _cards.specular(st.nrm, st.view, st.spec_l, st.spec_e, gp("specular.strength"), gp("specular.roughness"),
                               gp("reflection.ior"))
    return {"albedo": albedo, "diffuse": diffuse, "scatter": scatter, "base": base, "crumb": crumb, "gummi": gummi,
            "depth": body, "coated": coated, "cards": cards, "specular": spec}


def _blurs(params: dict[str, jax.Array], st: StaticPhoto,
           e_direct: jax.Array | None = None) -> tuple[tuple[jax.Array, ...], jax.Array, jax.Array | None]:
    """Per scatter lobe (``st.lobes`` of them, ``LOBE_SECTIONS`` order) the (P,3) float32 blurred
    scatter irradiance (its post_tint applied, before amount/pi), and the (P,3) softened
    irradiance (points outside every grid keep their direct irradiance), one grid at a time.

    Every lobe is the same IIR blur (``scatter.scatter``) on the group's one grid, with its own
    pre_tint, distance and post_tint: a sum of Gaussians (d'Eon & Luebke 2007, GPU Gems 3 ch. 14)
    of the seed's uniform-tint lobe (course notes ch. 2 section 3). ``e_direct`` (P,3): the
    points' irradiance (default ``st.e_diffuse``; with bounce light added when it is on); a
    group with bounce data adds its bounce irradiance to both whole-surface irradiances.

    Third: with a crumb (``st.crumb``), the (Pc,STEPS,3) irradiance at its march points, lobe 1's
    blurred grid read there (``scatter.scatter_and_read``, the same grid as the shaded points)
    with the lobe's pre/post tints divided out, the entry point's direct irradiance where no grid
    covers the slot; else None.
    """
    sl = st.slot
    P = st.pos.shape[0]
    secs = LOBE_SECTIONS[:st.lobes]
    scat = [jnp.zeros((P, 3), jnp.float32) for _ in secs]
    soft = st.e_diffuse if e_direct is None else e_direct
    e_march = None
    if st.crumb is not None:
        Pc, K = st.crumb.s.shape
        e_march = jnp.repeat(soft[st.crumb.pix], K, axis=0)   # (Pc*K, 3) fallback
        m_slot = jnp.repeat(sl[st.crumb.pix], K)
    for grp in st.groups:
        e_sc, e_so = grp.e_scatter, grp.e_soft
        if grp.bounce_e is not None:
            e_b = _bounce.bounce_irradiance(grp.bounce_e, params["diffuse.color"],
                                            params["bounce.amount"][grp.sample_slot])
            e_sc, e_so = e_sc + e_b, e_so + e_b
        # A grid of one slot has one pre_tint per lobe: the blur is linear, so blur(pre * E) =
        # pre * blur(E) and the tint is applied after it. Same image to float rounding, and the
        # fit's derivatives in the tints (and in scatter.color) then skip the blur.
        own = len(grp.slots) == 1
        if own:
            e_in = [e_sc * grp.sample_amount[:, None]] * len(secs)
        else:
            e_in = [e_sc * (params[f"{sec}.pre_tint"][grp.sample_slot] * grp.sample_amount[:, None]) for sec in secs]
        for si in grp.slots:
            mine = (sl[grp.pix] == si)[:, None]
            for li, sec in enumerate(secs):
                # distances in voxels: the geometry's layout has voxel = 1 (see build_static)
                dist = params[f"{sec}.distance"][si] / grp.voxel
                tint = params[f"{sec}.pre_tint"][si] * params[f"{sec}.post_tint"][si]
                post = jnp.ones(3) if own else params[f"{sec}.post_tint"][si]   # own grid: both tints after
                if li == 0 and grp.march is not None:   # the crumb reads lobe 1's grid inside the loaf too
                    m_idx, m_w, rows = grp.march
                    s_term, m_term = _scatter.scatter_and_read(grp.geom, e_in[li], dist, jnp.ones(3), post, m_idx, m_w)
                    # the crumb's own colour is crumb.color, so it reads the grid without the lobe's
                    # tints (on a shared grid divided out again: exact, they are per slot); amount /
                    # pi stay the crumb's (crumb_radiance)
                    ok = tint > 1e-6
                    m_term = jnp.where(ok, m_term if own else m_term / jnp.where(ok, tint, 1.0), 0.0)
                    e_march = e_march.at[rows].set(jnp.where((m_slot[rows] == si)[:, None], m_term, e_march[rows]))
                else:
                    s_term = _scatter.scatter(grp.geom, e_in[li], dist, jnp.ones(3), post)
                if own:
                    s_term = s_term * tint
                scat[li] = scat[li].at[grp.pix].set(jnp.where(mine, s_term, scat[li][grp.pix]))
            so_term = _scatter.scatter(grp.geom, e_so, params["diffuse.softening_distance"][si] / grp.voxel,
                                       jnp.ones(3), jnp.ones(3))
            soft = soft.at[grp.pix].set(jnp.where(mine, so_term, soft[grp.pix]))
    if e_march is not None:
        e_march = e_march.reshape(st.crumb.s.shape + (3,))
    return tuple(scat), soft, e_march


def shade_points(params: dict[str, jax.Array], st: StaticPhoto) -> jax.Array:
    """Radiance (P,3) float32 at the shaded points. ``params``: key -> (S, ...) (see stack_params)."""
    t = shade_terms(params, st)
    return t["coated"] + t["cards"] + t["specular"]


def resolve(points_rgb: jax.Array, st: StaticPhoto) -> jax.Array:
    """Box-filter shaded supersamples into the (H, W, 3) image (background 0); a point of an
    adaptively supersampled static counts ``st.weight`` supersamples (static.adaptive_on)."""
    if st.weight is not None:
        points_rgb = points_rgb * st.weight[:, None]
    img = jax.ops.segment_sum(points_rgb, st.pix, num_segments=st.height * st.width)
    return (img / float(st.ss * st.ss)).reshape(st.height, st.width, 3)


def shade(params: dict[str, jax.Array], st: StaticPhoto) -> jax.Array:
    """(H, W, 3) float32 scene-linear Rec.709 image of the photo."""
    return resolve(shade_points(params, st), st)


_shade_jit = eqx.filter_jit(shade)


def shade_jit(params: dict[str, jax.Array], st: StaticPhoto) -> jax.Array:
    """:func:`shade`, jitted. The photo's ``behind`` (composited outside ``shade``, which never
    reads it) is left out of the program's arguments, so photos with and without a dome run one
    program (issue 14)."""
    return _shade_jit(params, st if st.behind is None else dataclasses.replace(st, behind=None))


def preset_params(presets: dict[str, Preset], st: StaticPhoto, units: str) -> dict[str, jax.Array]:
    """Stacked JAX parameters for ``shade`` from bound presets (lengths in packet ``units``)."""
    return stack_params({s: to_params(presets[s], units) for s in st.slot_names}, st.slot_names)
