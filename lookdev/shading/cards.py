"""Reflection cards, the small specular lobe and the thin coat (lighting chapter, section 4).

The wet look comes from reflections of large shaped objects (softboxes, windows, a sky),
not from a broad specular lobe: "We can control the size of the reflection texture vs. the
width of the falloff at its edges". A card is a shape with a neutral (untinted) radiance;
a shaded point reflects the view ray about its normal and looks the reflected ray up in
every card.

Shapes (``Card.shape``):
  rect   plane at ``centre`` facing ``normal`` (toward the scene), width x height = size
  disk   like rect, radius = size[0]
  sphere ball at ``centre``, radius = size[0]; hit test = closest approach of the ray
  dome   directions within angular radius size[0] (radians) of the axis ``up`` (at infinity)

Edge mask: a C1 smoothstep ramp CENTRED on the shape's edge, of width
``softness * softness_scale * reference size`` (rect: the smaller side; disk / sphere: the
diameter; dome: twice the angular radius). So the 50 % contour stays on the true edge for
every softness (size and softness are independent), softness 0 is a sharp edge and
softness 1 ramps all the way to the centre (a waxy, specular-like falloff).
Only cards in front of the reflected ray count (t > 0; rect/disk also only their front face).
Overlapping cards add (they are emitters; no card occludes another).

Fresnel: the exact unpolarised dielectric Fresnel reflectance from air into ``ior`` (not
Schlick), F(1) = ((n-1)/(n+1))^2. Reflection = strength * F(n.v) * sum of card radiance.

Directions: ``view_dirs`` are unit vectors from the surface point TOWARD the camera.
Image orientation (rect/disk ``image``): u along ``right = normal x up`` (as seen from
behind the card, like the light's own view), v from the top (+up) down. dome and sphere
cards take no image.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry.lights import bilinear as _lights_bilinear
from ..io.errors import LookdevError

SHAPES = ("rect", "disk", "dome", "sphere")


@dataclasses.dataclass(frozen=True)
class Card:
    """One reflection card (a pytree; ``shape`` and ``pattern`` are static).

    centre (3,), normal (3,) unit (rect/disk: facing the scene; unused for sphere), up (3,)
    unit orthogonal to normal (dome: the axis), right (3,) = normal x up, size (2,) (w, h) |
    (radius, radius) | (angular radius rad, _), radiance (3,) linear RGB, softness_scale ()
    multiplies the material's softness for this card, image (H,W,3) | None multiplies the
    radiance, pattern None | (frequency, threshold, seed): a noise-thresholded broken-up
    mask (frequency in cycles per card reference size).
    """

    shape: str
    centre: jax.Array
    normal: jax.Array
    up: jax.Array
    right: jax.Array
    size: jax.Array
    radiance: jax.Array
    softness_scale: jax.Array
    image: jax.Array | None = None
    pattern: tuple | None = None


jax.tree_util.register_dataclass(
    Card, data_fields=["centre", "normal", "up", "right", "size", "radiance", "softness_scale",
                       "image"], meta_fields=["shape", "pattern"])


def _unit_np(v, what):
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise LookdevError(f"card {what} must be a non-zero vector", key="cards")
    return v / n


def make_card(shape, centre=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0),
              size=(1.0, 1.0), radiance=(1.0, 1.0, 1.0), softness_scale=1.0, image=None,
              pattern=None) -> Card:
    """Build a Card, orthonormalising ``up`` against ``normal`` (numpy, static)."""
    if shape not in SHAPES:
        raise LookdevError(f"unknown card shape {shape!r} ({' | '.join(SHAPES)})", key="cards")
    size = np.asarray(size, np.float64).reshape(-1)
    size = np.array([size[0], size[-1]]) if size.size else np.ones(2)
    if np.any(size <= 0):
        raise LookdevError("card size must be > 0", key="cards")
    if shape == "dome":
        axis = _unit_np(up, "up")
        n = axis
        helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 0, 1.0])
        r = np.cross(helper, axis)
        r /= np.linalg.norm(r)
        u = axis
    else:
        n = _unit_np(normal, "normal")
        u = np.asarray(up, np.float64) - np.dot(up, n) * n
        if np.linalg.norm(u) < 1e-9:
            u = np.array([0, 1.0, 0]) if abs(n[1]) < 0.9 else np.array([1.0, 0, 0])
            u = u - np.dot(u, n) * n
        u /= np.linalg.norm(u)
        r = np.cross(n, u)
    from ..geometry.raster import to_device

    f = lambda a: to_device(a, np.float32)  # noqa: E731  (not jnp.asarray: no per-shape XLA program)
    img = None if image is None else f(np.asarray(image, np.float32)[..., :3])
    pat = None if pattern is None else tuple(float(x) for x in pattern[:2]) + (int(pattern[2]),)
    return Card(shape, f(centre), f(n), f(u), f(r), f(size), f(radiance),
                f(softness_scale), img, pat)


# ------------------------------------------------------------------ geometry of one card

def _ramp(d, width):
    """C1 smoothstep from 0 (d <= -width/2) to 1 (d >= width/2); d, width broadcast."""
    t = jnp.clip(d / width + 0.5, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _bilinear(img, u, v):
    # the one bilinear lookup (geometry.lights.bilinear; projector slides use it in numpy)
    return _lights_bilinear(img, u, v, xp=jnp)


def _plane_hit(card: Card, p, r):
    """Local (x, y) of the reflected ray's hit with the card plane and a validity mask."""
    denom = r @ card.normal
    front = denom < -1e-8                      # ray travels against the normal: front face
    t = jnp.sum((card.centre[None] - p) * card.normal[None], -1) / jnp.where(front, denom, -1.0)
    ok = front & (t > 0)
    hit = p + jnp.where(ok, t, 0.0)[:, None] * r
    rel = hit - card.centre[None]
    return rel @ card.right, rel @ card.up, ok


@jax.jit
def card_radiance(card: Card, positions, reflect_dirs, softness):
    """Radiance (N,3) one card contributes along reflected rays (positions (N,3), unit
    reflect_dirs (N,3)); softness scalar or (N,)."""
    p = jnp.asarray(positions, jnp.float32)
    r = jnp.asarray(reflect_dirs, jnp.float32)
    soft = jnp.asarray(softness, jnp.float32) * card.softness_scale
    w, h = card.size[0], card.size[1]
    if card.shape == "rect":
        x, y, ok = _plane_hit(card, p, r)
        ref = jnp.minimum(w, h)
        width = jnp.maximum(soft * ref, 1e-6 * ref)
        mask = _ramp(0.5 * w - jnp.abs(x), width) * _ramp(0.5 * h - jnp.abs(y), width)
        u, v = x / w + 0.5, 0.5 - y / h
    elif card.shape == "disk":
        x, y, ok = _plane_hit(card, p, r)
        ref = 2.0 * w
        width = jnp.maximum(soft * ref, 1e-6 * ref)
        rho = jnp.sqrt(x * x + y * y + 1e-30)
        mask = _ramp(w - rho, width)
        u, v = x / ref + 0.5, 0.5 - y / ref
    elif card.shape == "sphere":
        oc = card.centre[None] - p
        t = jnp.sum(oc * r, -1)
        ok = t > 0
        closest = oc - t[:, None] * r
        rho = jnp.sqrt(jnp.sum(closest * closest, -1) + 1e-30)
        ref = 2.0 * w
        width = jnp.maximum(soft * ref, 1e-6 * ref)
        mask = _ramp(w - rho, width)
        x, y, u, v = closest @ card.right, closest @ card.up, None, None
    elif card.shape == "dome":
        c = jnp.clip(r @ card.up, -1.0 + 1e-6, 1.0 - 1e-6)
        theta = jnp.arccos(c)
        ok = jnp.ones(c.shape, bool)
        ref = 2.0 * w
        width = jnp.maximum(soft * ref, 1e-6 * ref)
        mask = _ramp(w - theta, width)
        x, y, u, v = r @ card.right, r @ jnp.cross(card.up, card.right), None, None
    else:  # make_card validates; a hand-built Card may not
        raise LookdevError(f"unknown card shape {card.shape!r}", key="cards")
    mask = jnp.where(ok, mask, 0.0)
    if card.pattern is not None:
        from .textures import fbm

        freq, thr, seed = card.pattern
        scale = (ref if card.shape != "dome" else 1.0)
        q = jnp.stack([x, y, jnp.zeros_like(x)], -1) * (freq / scale)
        n = fbm(q, seed=seed) * 0.5 + 0.5
        pw = 0.05 + 0.5 * soft  # the broken edges soften with the card
        mask = mask * _ramp(n - thr, pw)
    L = mask[:, None] * card.radiance[None]
    if card.image is not None and u is not None:
        L = L * _bilinear(card.image, u, v)
    return L


# ------------------------------------------------------------------ Fresnel and response

def fresnel(cos_i, ior):
    """Exact unpolarised dielectric Fresnel reflectance, air -> ``ior``. cos_i (...) is the
    cosine to the normal (clamped to [1e-4, 1]); ior broadcastable. Total internal
    reflection (ior < 1) gives 1. F(1) = ((n-1)/(n+1))^2."""
    c = jnp.clip(jnp.asarray(cos_i, jnp.float32), 1e-4, 1.0)
    n = jnp.asarray(ior, jnp.float32)
    g2 = n * n - 1.0 + c * c
    tir = g2 <= 0
    g = jnp.sqrt(jnp.where(tir, 1.0, g2))
    a = (g - c) / (g + c)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    F = 0.5 * a * a * (1.0 + b * b)
    return jnp.where(tir, 1.0, jnp.clip(F, 0.0, 1.0))


def fresnel_schlick(cos_i, ior):
    """Schlick's approximation (for comparison; card_reflection uses the exact form)."""
    c = jnp.clip(jnp.asarray(cos_i, jnp.float32), 0.0, 1.0)
    f0 = ((ior - 1.0) / (ior + 1.0)) ** 2
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


def reflect(view_dirs, normals):
    """Mirror direction of the (toward-camera) view vector about the normal: 2(n.v)n - v."""
    v = jnp.asarray(view_dirs, jnp.float32)
    n = jnp.asarray(normals, jnp.float32)
    return 2.0 * jnp.sum(n * v, -1, keepdims=True) * n - v


def _col(x):
    x = jnp.asarray(x, jnp.float32)
    return x[..., None] if x.ndim >= 1 else x


@jax.jit
def card_reflection(cards, positions, normals, view_dirs, strength, softness, ior):
    """Fresnel-weighted reflection of ``cards`` (sequence of Card): (N,3) linear RGB.

    positions, normals (unit), view_dirs (unit, toward the camera): (N,3); strength,
    softness, ior: scalars or (N,) (per point). Differentiable in strength, softness, ior.
    """
    p = jnp.asarray(positions, jnp.float32)
    if not cards:
        return jnp.zeros(p.shape, jnp.float32)
    r = reflect(view_dirs, normals)
    total = sum(card_radiance(c, p, r, softness) for c in cards)
    cos = jnp.sum(jnp.asarray(normals, jnp.float32) * jnp.asarray(view_dirs, jnp.float32), -1)
    F = fresnel(cos, ior)
    return _col(strength) * F[:, None] * total


@jax.jit
def coat(cards, positions, normals, view_dirs, base, strength, softness, ior):
    """A thin transparent coat (oil, butter, glaze) over ``base`` (N,3):
    base * (1 - clip(strength, 0, 1) * F_coat) + card_reflection(..., strength, softness, ior).
    The base loses what the coat reflects (energy), scaled by the coat's strength so a
    strength-0 coat is no coat at all."""
    cos = jnp.sum(jnp.asarray(normals, jnp.float32) * jnp.asarray(view_dirs, jnp.float32), -1)
    Fc = jnp.clip(jnp.asarray(strength, jnp.float32), 0.0, 1.0) * fresnel(cos, ior)
    return (jnp.asarray(base, jnp.float32) * (1.0 - _col(Fc))
            + card_reflection(cards, positions, normals, view_dirs, strength, softness, ior))


@jax.jit
def specular(normals, view_dirs, light_dirs, light_irradiance, strength, roughness, ior=None):
    """Small sharp GGX lobe for point-like lights: (N,3).

    normals, view_dirs (toward camera): (N,3) unit; light_dirs (N,S,3) unit toward each
    light; light_irradiance (N,S,3) the irradiance each light delivers (cosine included,
    shadowed); strength, roughness: scalars or (N,). GGX D with alpha = roughness (clamped
    to >= 1e-3; roughness 0.05 is a tight highlight), height-correlated Smith visibility;
    neutral colour. ior: if given, the lobe is weighted by F(h.v) / F(1) so it follows the
    same Fresnel rise as the cards while ``strength`` stays the normal-incidence weight.
    L = strength * D * V * E (E already carries n.l).
    """
    n = jnp.asarray(normals, jnp.float32)[:, None, :]
    v = jnp.asarray(view_dirs, jnp.float32)[:, None, :]
    l = jnp.asarray(light_dirs, jnp.float32)
    E = jnp.asarray(light_irradiance, jnp.float32)
    a = jnp.maximum(jnp.asarray(roughness, jnp.float32), 1e-3)
    a = a[:, None] if a.ndim == 1 else a
    h = l + v
    hn = jnp.sqrt(jnp.sum(h * h, -1, keepdims=True))
    h = h / jnp.where(hn > 1e-8, hn, 1.0)
    nh = jnp.clip(jnp.sum(n * h, -1), 0.0, 1.0)
    nl = jnp.sum(n * l, -1)
    nv = jnp.sum(n * v, -1)
    ok = (nl > 0) & (nv > 0)
    nl_c, nv_c = jnp.clip(nl, 1e-4, 1.0), jnp.clip(nv, 1e-4, 1.0)
    a2 = a * a
    D = a2 / (jnp.pi * (nh * nh * (a2 - 1.0) + 1.0) ** 2)
    Vis = 0.5 / (nl_c * jnp.sqrt(nv_c * nv_c * (1 - a2) + a2)
                 + nv_c * jnp.sqrt(nl_c * nl_c * (1 - a2) + a2))
    w = jnp.where(ok, D * Vis, 0.0)
    if ior is not None:
        ior_b = jnp.asarray(ior, jnp.float32)
        ior_b = ior_b[:, None] if ior_b.ndim == 1 else ior_b
        hv = jnp.sum(h * v, -1)
        # normalised by F(1); at ior = 1 both are 0 and the lobe is simply off (no 0/0)
        w = w * fresnel(hv, ior_b) / jnp.maximum(fresnel(jnp.ones_like(hv), ior_b), 1e-8)
    return _col(strength) * jnp.sum(w[..., None] * E, axis=1)


ROUGH_SAMPLES = 6   # n x n cells per rect/disk card (chicken-slab rim-back vs Mitsuba, ΔE00: 4: 0.96, 6: 0.85, 8 and 16: 0.84)


def _area_samples(card: Card, n: int):
    """(S,3) sample points (cell centres of an n x n grid over the card's plane, disk cells outside
    the radius dropped by weight 0), (S,) cell areas and (S,3) radiance (the card's image read at
    each cell's (u, v); plain radiance without one). Rect and disk cards only."""
    g = (jnp.arange(n, dtype=jnp.float32) + 0.5) / n - 0.5           # in (-1/2, 1/2)
    if card.shape == "rect":
        w, h = card.size[0], card.size[1]
    else:   # disk: the bounding square of the radius
        w = h = 2.0 * card.size[0]
    gx, gy = jnp.meshgrid(g * w, g * h, indexing="ij")
    x, y = gx.reshape(-1), gy.reshape(-1)
    pts = card.centre[None] + x[:, None] * card.right[None] + y[:, None] * card.up[None]
    area = jnp.full(x.shape, w * h / (n * n), jnp.float32)
    if card.shape == "disk":
        area = jnp.where(x * x + y * y <= card.size[0] ** 2, area, 0.0)
    L = jnp.broadcast_to(card.radiance[None], pts.shape)
    if card.image is not None:
        L = L * _bilinear(card.image, x / w + 0.5, 0.5 - y / h)
    return pts, area, L


@jax.jit
def rough_card_reflection(cards, positions, normals, view_dirs, strength, softness, ior, roughness):
    """Rough (GGX) reflection of ``cards``: (N,3) linear RGB; the optional ``[reflection] roughness``
    (issue #13: the references' wet layer is a GGX dielectric, Walter et al. 2007).

    Each rect or disk card is integrated as an area emitter over ``ROUGH_SAMPLES``^2 cells with
    the microfacet BRDF of :func:`specular` (GGX D, height-correlated Smith, F(h.v)): per cell the
    irradiance L * A cos_card cos_n / r^2 feeds ``specular`` with ``strength * F(1)``, so
    ``strength`` 1 is the physical dielectric of ``ior`` (``card_reflection``'s meaning) and the
    highlight spreads and dims with ``roughness`` (alpha, clamped to >= 0.02) instead of keeping the
    card's full radiance at its centre. Sphere and dome cards keep the mirror response
    (``card_reflection``: F(n.v) * radiance, softness ramp); a rect/disk card's softness and pattern
    are not used here (the roughness is its falloff). No occlusion between cards and food, as
    ``card_reflection``. positions, normals (unit), view_dirs (unit, toward the camera): (N,3);
    strength, softness, ior, roughness: (N,) per point. Differentiable in all four.
    """
    p = jnp.asarray(positions, jnp.float32)
    n = jnp.asarray(normals, jnp.float32)
    v = jnp.asarray(view_dirs, jnp.float32)
    alpha = jnp.maximum(jnp.asarray(roughness, jnp.float32), 0.02)
    mirror = tuple(c for c in cards if c.shape not in ("rect", "disk"))
    out = card_reflection(mirror, p, n, v, strength, softness, ior)
    f0 = fresnel(jnp.ones(p.shape[:1], jnp.float32), ior)
    for c in cards:
        if c.shape not in ("rect", "disk"):
            continue
        s, area, L = _area_samples(c, ROUGH_SAMPLES)
        d = s[None] - p[:, None]                                    # (N,S,3) point -> cell
        r2 = jnp.maximum(jnp.sum(d * d, -1), 1e-12)
        l = d * jax.lax.rsqrt(r2)[..., None]
        cos_c = jnp.clip(-jnp.sum(l * c.normal, -1), 0.0, None)     # the card emits along its normal
        cos_n = jnp.clip(jnp.sum(l * n[:, None], -1), 0.0, None)
        E = (area[None] * cos_c * cos_n / r2)[..., None] * L[None]   # (N,S,3) irradiance per cell
        out = out + specular(n, v, l, E, jnp.asarray(strength, jnp.float32) * f0, alpha, ior)
    return out


# ------------------------------------------------------------------ cards from a photo

def _get(obj, name, default=None):
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


def cards_from_lights(lights):
    """Every rect light implies a rect card (same place, size, radiance = colour*intensity),
    every sphere light a sphere card, and a dome light a dome card covering the whole sky. Duck-typed lights (kind, position, look_at, up, size,
    color, intensity, extras) or dicts; ``card = false`` (attribute or extras key) disables.
    Returns a tuple of Card."""
    out = []
    for L in lights:
        kind = _get(L, "kind")
        extras = _get(L, "extras", {}) or {}
        if kind not in ("rect", "sphere", "dome"):
            continue
        if _get(L, "card", True) is False or extras.get("card", True) is False:
            continue
        rad = np.asarray(_get(L, "color", (1, 1, 1)), np.float64) * float(_get(L, "intensity", 1.0))
        if kind == "dome":
            # the uniform sky reflects everywhere: an all-covering dome card with a hard edge
            # (softness_scale 0) beyond every direction, so softness never dims it
            out.append(make_card("dome", (0, 0, 0), (0, 0, 1), (0, 1, 0), (1.5 * np.pi, 1.5 * np.pi), rad,
                                 softness_scale=0.0))
            continue
        pos = np.asarray(_get(L, "position"), np.float64)
        size = np.asarray(_get(L, "size", (1.0, 1.0)), np.float64).reshape(-1)
        if kind == "rect":
            look = np.asarray(_get(L, "look_at", (0.0, 0.0, 0.0)), np.float64)
            out.append(make_card("rect", pos, look - pos, _get(L, "up", (0.0, 1.0, 0.0)),
                                 (size[0], size[-1]), rad))
        else:
            out.append(make_card("sphere", pos, (0, 0, 1), (0, 1, 0), (size[0], size[0]), rad))
    return tuple(out)


def cards_from_packet(cards, read_image=None):
    """Packet ``[[photos.cards]]`` (lookdev.io.packet.Card) -> tuple of Card.

    rect/disk face from position toward look_at; dome: axis = ``up``, size[0] = angular
    radius in DEGREES; pattern "broken" = noise-thresholded mask (4 cycles per card, half
    covered). read_image(path) -> (H,W,3) float32 loads ``image`` (default lookdev.io.images).
    """
    out = []
    for c in cards:
        shape = _get(c, "shape")
        rad = np.asarray(_get(c, "color", (1, 1, 1)), np.float64) * float(_get(c, "intensity", 1.0))
        size = np.asarray(_get(c, "size"), np.float64).reshape(-1)
        pattern = (4.0, 0.5, 11) if _get(c, "pattern") == "broken" else None
        img = None
        if _get(c, "image") is not None:
            if read_image is None:
                from ..io.images import read_image as _ri

                read_image = _ri
            img = np.asarray(read_image(_get(c, "image")), np.float32)
            img = img[..., :3] if img.ndim == 3 else np.repeat(img[..., None], 3, -1)
        if shape == "dome":
            out.append(make_card("dome", (0, 0, 0), (0, 0, 1), _get(c, "up", (0, 1, 0)),
                                 (np.radians(size[0]), np.radians(size[0])), rad,
                                 pattern=pattern))
        else:
            pos = np.asarray(_get(c, "position"), np.float64)
            look = np.asarray(_get(c, "look_at", (0.0, 0.0, 0.0)), np.float64)
            sz = (size[0], size[-1]) if shape == "rect" else (size[0], size[0])
            out.append(make_card(shape, pos, look - pos, _get(c, "up", (0.0, 1.0, 0.0)), sz,
                                 rad, image=img, pattern=pattern))
    return tuple(out)


def cards_for_photo(photo, image_cards: bool = True):
    """All cards of a photo: those implied by its lights, then its own ``cards`` (their image
    paths are already resolved by the packet loader). A light at the camera position implies
    no card (the packet loader warns about it). ``image_cards`` False: leave out the cards with
    an ``image`` (and read no file)."""
    cam = _get(photo, "camera")
    cam_p = None if cam is None else np.asarray(_get(cam, "position"), np.float64)
    lights = [L for L in (_get(photo, "lights", ()) or ())
              if cam_p is None or _get(L, "position") is None
              or np.linalg.norm(np.asarray(_get(L, "position"), np.float64) - cam_p) >= 1e-6]
    own = [c for c in (_get(photo, "cards", ()) or ()) if image_cards or _get(c, "image") is None]
    return cards_from_lights(lights) + cards_from_packet(own)


def _slot_of(card: Card) -> tuple:
    return card.shape, card.pattern


def card_layout(photos) -> tuple[tuple, ...]:
    """The card slots that the images of ``photos`` (a packet's) share: (shape, pattern) of
    each card without an image, as many of each as the photo with the most of them has, in the
    order they first appear.

    Why: a card's shape and pattern are static in the shade program, so photos lit differently
    (potato-sphere's rect key lights and its sphere rim light) would compile one program each;
    laid out alike by :func:`laid_out` they run one (issue #14: ~2 CPU s saved per program with
    an empty compile cache)."""
    count: dict[tuple, int] = {}
    for ph in photos:
        own: dict[tuple, int] = {}
        for c in cards_for_photo(ph, image_cards=False):
            own[_slot_of(c)] = own.get(_slot_of(c), 0) + 1
        for k, n in own.items():
            count[k] = max(count.get(k, 0), n)
    return tuple(k for k, n in count.items() for _ in range(n))


def dark_card(shape: str, pattern=None) -> Card:
    """A placeholder card of ``shape`` and ``pattern`` with radiance 0: every card term is
    linear in the radiance and its geometry is finite, so it adds exactly 0."""
    size = (1.5 * np.pi, 1.5 * np.pi) if shape == "dome" else (1.0, 1.0)
    return make_card(shape, size=size, radiance=(0.0, 0.0, 0.0), pattern=pattern)


def laid_out(cards, layout) -> tuple[Card, ...]:
    """``cards`` (a photo's) in the slots of ``layout`` (:func:`card_layout`): each slot takes the
    next of the photo's cards of its (shape, pattern), a :func:`dark_card` where the photo has
    none left; then, in their own order, the cards no slot took (those with an image)."""
    left = list(cards)
    out = []
    for shape, pattern in layout:
        i = next((j for j, c in enumerate(left) if c.image is None and _slot_of(c) == (shape, pattern)), None)
        out.append(dark_card(shape, pattern) if i is None else left.pop(i))
    return tuple(out) + tuple(left)
