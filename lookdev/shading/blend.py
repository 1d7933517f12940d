"""Smooth maximum of diffuse and scatter illumination (course notes, chapter 2 section 3).

"Areas with no diffuse illumination would have full contribution from scatter, and areas
where the diffuse illumination is bright would have little or no contribution from scatter
(essentially a max of the diffuse and scatter, smoothed to avoid discontinuities)."

Choice: the p-norm with p = 1 / blend,

    f(d, s) = (d^p + s^p)^(1/p) = m * (a^p + c^p)^blend,   m = max(d, s), a = d/m, c = s/m

Properties (d, s >= 0, blend in [0, 1]):
  * f >= max(d, s), and f(0, s) == s, f(d, 0) == d exactly (one of a, c is exactly 1).
  * Bound: 0 <= f - max(d, s) <= (2^blend - 1) * max(d, s), reached at d == s.
    blend = 0 is a hard max (bound 0); blend = 1 is the plain sum d + s (bound max(d, s)).
  * For blend > 0, C1 in (d, s) everywhere except the single point d = s = 0 (p-norm, p >= 1).
  * Gradients are finite everywhere, including d = 0, s = 0 and blend = 0.
"""
from __future__ import annotations

import jax.numpy as jnp

# p is clamped to 1/_MIN_BLEND: below that the exponent already flattens every ratio < 1
# to 0 in float32, and 1/blend**2 (dp/dblend) would overflow at blend = 0.
_MIN_BLEND = 1e-4


def blend_bound(d, s, blend):
    """Upper bound of f - max(d, s): (2^blend - 1) * max(d, s). Shapes broadcast."""
    return (jnp.exp2(blend) - 1.0) * jnp.maximum(d, s)


def smooth_max(d, s, blend):
    """Smooth max of diffuse ``d`` and scatter ``s`` (both >= 0), softness ``blend`` in [0, 1].

    Elementwise; d, s: (..., 3) float32 (any broadcastable shapes, per channel), blend: scalar
    or broadcastable. Returns float32 of the broadcast shape. See the module docstring for the
    guarantees. Negative inputs are treated as 0 (they cannot come from light).
    """
    d = jnp.asarray(d, jnp.float32)
    s = jnp.asarray(s, jnp.float32)
    # where (not maximum) so the gradient at exactly 0 is the one-sided one from above.
    d = jnp.where(d < 0, 0.0, d)
    s = jnp.where(s < 0, 0.0, s)
    blend = jnp.clip(jnp.asarray(blend, jnp.float32), 0.0, 1.0)
    m = jnp.maximum(d, s)
    pos = m > 0
    m_safe = jnp.where(pos, m, 1.0)
    # Ratios in [0, 1]; the larger of the two is exactly 1.
    a = jnp.where(pos, d / m_safe, 0.0)
    c = jnp.where(pos, s / m_safe, 0.0)
    p = 1.0 / jnp.maximum(blend, _MIN_BLEND)
    # jnp.power's derivative w.r.t. the exponent uses log(x) with x=0 replaced, so a=0 is safe.
    inner = jnp.power(a, p) + jnp.power(c, p)  # in [1, 2]
    # inner ** blend, written with exp/log: inner >= 1 so the log is safe; blend=0 gives 1 exactly.
    return m * jnp.exp(blend * jnp.log(jnp.where(pos, inner, 1.0)))
