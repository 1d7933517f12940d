"""Bounce light from open surfaces (issue #13, extension 3; lighting chapter section 2).

The lighting chapter lights food with "fill and bounce lights", the light that "bounces up from
the tabletop or stovetop", as soft area lights. lookdev implies those bounce lights from the
packet the way it implies reflection cards from lights: every OPEN mesh (a board, a tray; the
scene knows closed from open) is lit by the photo's own lights, and its diffuse radiance lights
the food (every CLOSED object) as an area light, with visibility.

For a receiver point x with unit normal n_x, and the board discretised into emitter samples c
(area A_c, unit normal n_c, shadowed direct irradiance E_c on the side that faces x):

    E_bounce(x) = sum_c rho_slot(c) / pi * E_c * A_c cos_x cos_c / (r^2 + A_c / pi) * V(x, k(c))

with r = |y_c - x|, cos_x = max(n_x . (y_c - x), 0) / r, cos_c = |n_c . (x - y_c)| / r (a board
is two-sided: each side emits what falls on that side). ``r^2 + A/pi`` is the on-axis
point-to-disk form factor (E = L A / (h^2 + A/pi) for a disk of area A at height h), so a
sample close to x stays finite. V is the shadow test from K visibility patches (clusters of the
emitter samples, farthest-point over the lit samples; one shadow map each, geometry.shadows).

rho_slot is the board slot's ``diffuse.color`` parameter, so E_bounce is linear in it: the
static half ``prepare(...).at(...)`` returns B (P, S, 3) = the sum above without rho, per board slot
s, and ``bounce_irradiance`` (JAX) contracts it with the stacked ``diffuse.color``. The
receiving material's ``bounce.amount`` scales it (absent section: amount 0 and the static
data is not even built; ``static.used_terms``).

One bounce only (board -> food): the board is not lit by the food, and food does not light
food through this term. Mitsuba's path tracer at max_depth 3 computes exactly this light on
the food (tests/test_bounce.py).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..geometry import shadows as _sh
from ..geometry.lights import _light_key, emitted
from ..geometry.lights import irradiance as _irradiance
from ..geometry.scene import Scene, merged, surface_samples

EMITTERS = 2048       # emitter samples over the board's useful part (form factors: cheap, P x EMITTERS)
PATCHES = 32          # K visibility patches (shadow maps), each a cluster of emitter samples
PATCH_RES = 128       # texels per side of a patch's shadow map (bounce light is soft)
REACH = 4.0           # board further than REACH food-box diagonals from the food is left out
HORIZON = 0.25        # shadow tests of patches nearer the receiver's horizon fade out (Bounce.at)
_CHUNK = 2048


def _food_box(scene: Scene):
    food = [o for o in scene.objects if o.closed]
    if not food:
        return None
    v = np.concatenate([o.vertices for o in food]).astype(np.float64)
    return np.stack([v.min(0), v.max(0)])


def emitters(scene: Scene, lights: list, quality, n: int = EMITTERS):
    """Emitter samples of the open meshes near the food.

    Returns dict (numpy): pos (N,3) f64, nrm (N,3) f64 unit (the mesh's side +), area (N,),
    e_pos / e_neg (N,3) shadowed direct irradiance on the + / - side, obj (N,) i32 object index.
    Uniform area samples of every open mesh within ``REACH`` food diagonals of the food box
    centre, resampled to at most ``n`` with more near the food (areas keep the sum unbiased).
    """
    box = _food_box(scene)
    opens = [i for i, o in enumerate(scene.objects) if not o.closed]
    empty = {"pos": np.zeros((0, 3)), "nrm": np.zeros((0, 3)), "area": np.zeros(0), "e_pos": np.zeros((0, 3)),
             "e_neg": np.zeros((0, 3)), "obj": np.zeros(0, np.int32)}
    if box is None or not opens:
        return empty
    centre = 0.5 * (box[0] + box[1])
    reach = REACH * max(float(np.linalg.norm(box[1] - box[0])), 1e-9)
    P, N, A, G, O = [], [], [], [], []
    for oi in opens:
        o = scene.objects[oi]
        m = 16 * n      # dense first, so the part within reach holds about n samples or more
        p, _, a, _, _, g = surface_samples(o, n=m, seed=1000 + oi, return_faces=True)
        keep = np.linalg.norm(p.astype(np.float64) - centre, axis=1) < reach
        # the board's flat facets: geometric normals (its emitting sides and its receiver plane)
        P.append(p[keep]), N.append(g[keep]), A.append(a[keep]), G.append(g[keep])
        O.append(np.full(int(keep.sum()), oi, np.int32))
    pos, nrm, area, geo, obj = (np.concatenate(x) for x in (P, N, A, G, O))
    if len(pos) > n:
        # importance by nearness to the food (bounce light falls off as 1/r^2 and a food's
        # underside sits millimetres above the board): p_i ~ 1 / (1 + (d_i / l)^2), d_i the
        # distance to the food box, l a quarter of its diagonal; systematic resampling (fixed
        # offset 0.5, so deterministic), each kept sample's area a_i * count / (n p_i) (unbiased)
        lo_, hi_ = box
        dist = np.linalg.norm(np.maximum(np.maximum(lo_ - pos, pos - hi_), 0.0), axis=1)
        ell = 0.25 * max(float(np.linalg.norm(hi_ - lo_)), 1e-9)
        w = 1.0 / (1.0 + (dist / ell) ** 2)
        prob = w / w.sum()
        idx = np.searchsorted(np.cumsum(prob), (np.arange(n) + 0.5) / n, side="right").clip(0, len(pos) - 1)
        idx, count = np.unique(idx, return_counts=True)
        pos, nrm, geo, obj = pos[idx], nrm[idx], geo[idx], obj[idx]
        area = area[idx] * count / (n * prob[idx])
    pos, nrm = pos.astype(np.float64), nrm.astype(np.float64)
    e_pos = np.zeros((len(pos), 3))
    e_neg = np.zeros((len(pos), 3))
    for L in lights:
        e_pos += _irradiance(L, pos, nrm, scene, quality, geo_normals=geo)
        e_neg += _irradiance(L, pos, -nrm, scene, quality, geo_normals=-geo)
    return {"pos": pos, "nrm": nrm, "area": area.astype(np.float64), "e_pos": e_pos, "e_neg": e_neg, "obj": obj}


def patches(em: dict, k: int = PATCHES) -> tuple[np.ndarray, np.ndarray]:
    """K visibility patch centres (K,3) and each emitter's patch (N,) i32: farthest-point
    sampling over the lit emitters (the first the brightest), every emitter to its nearest."""
    pos = em["pos"]
    power = (em["e_pos"] + em["e_neg"]).max(1) * em["area"]
    lit = np.nonzero(power > 1e-4 * max(float(power.max()), 1e-30))[0] if len(pos) else np.zeros(0, np.int64)
    if len(lit) == 0:
        return np.zeros((0, 3)), np.zeros(len(pos), np.int32)
    chosen = [int(lit[np.argmax(power[lit])])]
    d = np.linalg.norm(pos[lit] - pos[chosen[0]], axis=1)
    for _ in range(min(k, len(lit)) - 1):
        j = int(np.argmax(d))
        chosen.append(int(lit[j]))
        d = np.minimum(d, np.linalg.norm(pos[lit] - pos[lit[j]], axis=1))
    centres = pos[chosen]
    d2 = ((pos[:, None, :] - centres[None]) ** 2).sum(-1)
    return centres, np.argmin(d2, axis=1).astype(np.int32)


def patch_shadows(scene: Scene, em: dict, centres: np.ndarray, res: int = PATCH_RES, pcf: int = 3) -> list:
    """One shadow map (geometry.shadows.point_shadow) per patch centre, fitted to the food box
    (the receivers), the eye lifted off the board towards the food so the board does not
    shadow its own light."""
    V, F, _ = merged(scene)
    box = _food_box(scene)
    c = 0.5 * (box[0] + box[1])
    ext = float(np.linalg.norm(box[1] - box[0]))
    out = []
    for y in centres:
        j = int(np.argmin(np.linalg.norm(em["pos"] - y, axis=1)))
        n = em["nrm"][j] * (1.0 if np.dot(c - y, em["nrm"][j]) >= 0 else -1.0)
        eye = y + n * 2e-3 * ext
        m = _sh.point_shadow(eye, V, F, box, res, pcf, focus=box)
        if m is None:   # the food fills more than one frustum from here: a cube map around the eye
            m = _sh.point_shadow(eye, V, F, box, res, pcf)
        out.append(m)
    return out


class Bounce:
    """The implied bounce lights of one photo (static, numpy): emitter samples, their patches
    and the patches' shadow maps, built once by :func:`prepare`; :meth:`at` evaluates B."""

    def __init__(self, em: dict, centres: np.ndarray, which: np.ndarray, maps: list, slot_of_obj: np.ndarray,
                 n_slots: int):
        self.em, self.centres, self.which, self.maps, self.n_slots = em, centres, which, maps, n_slots
        self.onehot = np.zeros((len(em["pos"]), n_slots))
        self.onehot[np.arange(len(em["pos"])), slot_of_obj[em["obj"]]] = 1.0

    def at(self, points: np.ndarray, normals: np.ndarray, geo_normals: np.ndarray) -> np.ndarray:
        """B (R, S, 3) float32 at receivers (points, shading normals, geometric normals (R,3),
        world space): the bounce irradiance divided by the emitting slot's albedo, so
        E_bounce = sum_s rho_s * B[:, s] (module docstring)."""
        out = np.zeros((len(points), self.n_slots, 3), np.float32)
        if len(points) == 0:
            return out
        em = self.em
        # float32 for the (R, N) matrices: r^2 by expansion loses ~1e-3 mm^2 at 100 mm, far below A/pi
        ys, ny, ar = (np.asarray(em[k], np.float32) for k in ("pos", "nrm", "area"))
        # per emitter, per side: E_c split by slot, (N, 3S), so the sum over emitters is one matmul
        e_pos = (em["e_pos"][:, None, :] * self.onehot[:, :, None]).reshape(len(ys), -1)
        e_neg = (em["e_neg"][:, None, :] * self.onehot[:, :, None]).reshape(len(ys), -1)
        px = np.asarray(points, np.float64)
        nx = np.asarray(normals, np.float64)
        every = np.arange(len(px))   # all patch maps in one batched lookup
        vis = np.stack(_sh.visibility_batch([(m, every) for m in self.maps], px, geo_normals), 1).astype(np.float64)   # (R,K)
        # A patch centre below (or grazing) the receiver's horizon shadows it by the receiver's
        # own surface, but some of the patch's emitters may be above that horizon, and for those
        # the cosine already says what the own surface hides: trust the test only where the
        # centre is clearly above the horizon (a ramp to cos 0.25), so a convex food is not
        # darkened along its terminator of bounce light (measured: 15% too dark without).
        cos_k = (nx @ self.centres.T - (nx * px).sum(1)[:, None]) / np.maximum(
            np.linalg.norm(self.centres[None] - px[:, None], axis=2), 1e-30)
        trust = np.clip(cos_k / HORIZON, 0.0, 1.0)
        vis = trust * vis + (1.0 - trust)
        for a in range(0, len(px), _CHUNK):
            p, nn, v = (x[a:a + _CHUNK].astype(np.float32) for x in (px, nx, vis))
            # receiver -> emitter: r^2 = |y|^2 - 2 x.y + |x|^2, dot products as matmuls
            r2 = np.maximum((ys * ys).sum(1)[None] - 2.0 * p @ ys.T + (p * p).sum(1)[:, None], 0.0)
            r = np.sqrt(np.maximum(r2, 1e-30))
            cos_x = np.maximum(nn @ ys.T - (nn * p).sum(1)[:, None], 0.0) / r
            s = (p @ ny.T - (ys * ny).sum(1)[None]) / r                 # cos at the emitter, + side
            g = (ar[None] / np.float32(np.pi)) * cos_x * np.abs(s) / (r2 + ar[None] / np.float32(np.pi)) * v[:, self.which]   # (r,N)
            # each side emits what falls on that side
            out[a:a + len(p)] = ((g * (s > 0)) @ e_pos.astype(np.float32)
                                 + (g * (s < 0)) @ e_neg.astype(np.float32)).reshape(len(p), self.n_slots, 3)
        return out


def prepare(scene: Scene, lights: list, slot_of_obj: np.ndarray, n_slots: int, quality,
            n: int | None = None, k: int | None = None, res: int | None = None) -> Bounce | None:
    """The photo's bounce lights (slot_of_obj (O,) i32: object index -> slot index, of
    n_slots), or None where the scene has no open mesh, no food or no lit board. n, k, res:
    emitter samples, visibility patches, patch map resolution (default the module's)."""
    n, k, res = n or EMITTERS, k or PATCHES, res or PATCH_RES
    # kept on the scene like its shadow maps: a fit's levels and photos with the same lights reuse it
    key = ("bounce", tuple((_light_key(L), tuple(np.asarray(emitted(L), np.float64).tolist())) for L in lights),
           quality, tuple(int(x) for x in slot_of_obj), int(n_slots), n, k, res, REACH)
    hit = scene.cache.get(key)
    if hit is not None:
        return hit[0]
    out = None
    em = emitters(scene, lights, quality, n)
    centres, which = patches(em, k) if len(em["pos"]) else (np.zeros((0, 3)), None)
    if len(centres):
        out = Bounce(em, centres, which, patch_shadows(scene, em, centres, res), np.asarray(slot_of_obj), n_slots)
    scene.cache.put(key, (out,))
    return out


def bounce_irradiance(bounce_e, diffuse_color, amount):
    """E_bounce (R,3) float32 (JAX): amount (R,) * sum_s diffuse_color (S,3)[s] * bounce_e (R,S,3)[:, s].
    Linear in the board slots' ``diffuse.color``, so gradients reach it."""
    return amount[:, None] * jnp.einsum("rsc,sc->rc", bounce_e, diffuse_color)
