"""Standard errors and constraint flags of a fit from its Jacobian at the solution.

Covariance ``s^2 (J^T J)^-1`` with ``s^2 = sum r^2 / (m - n)``, inverted by SVD of the column-
normalised J with singular values floored at 1e-6 of the largest. A parameter is
**unconstrained** when its marginal sensitivity is below 1e-3 or its standard error above 0.25
natural units; directions with a singular value under 1e-3 of the largest are **degenerate**.
"""
from __future__ import annotations

import math

import numpy as np

from .unknowns import Unknown, _dp_dz_np, _from_z_np


SENS_MIN = 1e-3     # unconstrained: marginal sensitivity below this ...


STDERR_MAX = 0.25   # ... or standard error above this (natural units)


DEGENERATE = 1e-3   # singular value ratio of a degenerate direction


def _uncertainty(J: np.ndarray, r: np.ndarray, z: np.ndarray, vars_: list[Unknown], lo, hi, is_log) -> dict:
    """Standard errors (preset units, packet lengths) and constraint flags from the Jacobian J (m, n+e) in z."""
    n = len(vars_)
    J = np.asarray(J, np.float64)
    m = J.shape[0]
    dof = max(m - J.shape[1], 1)
    s2 = float(np.sum(np.asarray(r, np.float64) ** 2) / dof)
    norms = np.linalg.norm(J, axis=0)
    live = norms > 0
    Jn = np.where(live, J / np.where(live, norms, 1.0), 0.0)
    U, S, Vt = np.linalg.svd(Jn, full_matrices=False)
    smax = float(S.max()) if S.size and S.max() > 0 else 1.0
    Sf = np.maximum(S, smax * 1e-6)
    inv_n = (Vt.T / Sf ** 2) @ Vt                           # (J_n^T J_n)^-1
    inv_z = inv_n / np.outer(np.where(live, norms, 1.0), np.where(live, norms, 1.0))
    diag = np.where(live, np.diag(inv_z), np.inf)
    zp = z[:n]
    vals = _from_z_np(zp, lo, hi, is_log)
    dpdz = _dp_dz_np(zp, lo, hi, is_log)
    nat = np.array([1.0 / max(v - var.lo, 1e-12) if var.relative else 1.0 for v, var in zip(vals, vars_)])
    dudz = dpdz * nat                                       # natural units per unit z
    with np.errstate(divide="ignore", invalid="ignore"):
        sens = np.where(np.isfinite(diag[:n]) & (diag[:n] > 0), 1.0 / np.sqrt(diag[:n]) / np.maximum(dudz, 1e-30), 0.0)
        se_z = np.sqrt(s2 * diag[:n])
    se_p = se_z * dpdz
    se_u = se_z * dudz
    flagged = [(sens[i] < SENS_MIN) or not np.isfinite(se_u[i]) or (se_u[i] > STDERR_MAX) for i in range(n)]
    degenerate = []
    for k in np.nonzero(S < DEGENERATE * smax)[0]:
        members = [vars_[j].label for j in range(n) if abs(Vt[k, j]) > 0.3]
        if len(members) >= 1:
            degenerate.append(members)
    for j in range(n):
        if not live[j]:
            degenerate.append([vars_[j].label])
    degenerate = [list(g) for g in dict.fromkeys(tuple(g) for g in degenerate)]
    return {"values": vals, "stderr": se_p, "stderr_natural": se_u, "sensitivity": sens, "flagged": flagged,
            "degenerate": degenerate, "residual_variance": s2, "singular_values": (S / smax).tolist()}


NEAR_ZERO = 0.02    # a switch (amount, strength, softening; range-capped at 1) below this is ~off


# a key whose effect is scaled by another: when that one is ~0 the photos cannot see this one
# (the model's terms, shading.model: Gummi = amount * albedo * light * attenuation(falloff), the
# highlight = strength * D(roughness), softening mixes a blur of softening_distance in by softening)
SCALED_BY = {"gummi.falloff": "gummi.amount", "specular.roughness": "specular.strength",
             "diffuse.softening_distance": "diffuse.softening", "reflection.softness": "reflection.strength",
             "scatter.distance": "scatter.color", "scatter2.distance": "scatter2.color",
             "scatter3.distance": "scatter3.color"}


def why_unconstrained(vars_: list[Unknown], unc: dict, z: np.ndarray, value, seen: dict, unit: str = "sRGB") -> dict:
    """slot -> {key: reason} for every flagged key (one sentence each, for fit.json).

    vars_, unc: the fit's unknowns and :func:`_uncertainty`'s result; z (n,) their solution;
    value(slot, key) -> the key's value at the solution (fitted or kept, packet units; a colour
    as (3,)); seen[slot]: {"point_light", "gummi_light", "backlit"} booleans of the fit photos.
    Reasons, first that applies: the value sits at a bound of its range; the term that scales
    it is ~0; no fit photo has the light that shows it; a degenerate direction (named partners);
    else the photos barely move it (sensitivity / standard error against the thresholds; ``unit``
    names the residual's space for the sensitivity)."""
    from .unknowns import PRODUCT_KEYS

    by_label = {v.label: i for i, v in enumerate(vars_)}
    partners: dict[int, set] = {}
    for g in unc["degenerate"]:
        for lab in g:
            if lab in by_label:
                partners.setdefault(by_label[lab], set()).update(x for x in g if x != lab)
    out: dict[str, dict[str, str]] = {}
    for i, v in enumerate(vars_):
        if not unc["flagged"][i] or v.key in out.get(v.slot, {}):
            continue
        sec = v.key.split(".")[0]
        see = seen.get(v.slot, {})
        zi = float(z[i])
        val = float(unc["values"][i])

        def level(key):
            return float(np.max(np.abs(np.asarray(value(v.slot, key), np.float64))))

        def off(key):
            from ..io.preset import SPECS

            lo = 0.0 if key in PRODUCT_KEYS else SPECS[key].lo
            return level(key) - lo < NEAR_ZERO
        if v.key in PRODUCT_KEYS:   # [0, c_hi] with c_hi far above the start: only 0 is a bound that shows
            at = val < 1e-3
        else:
            # within 1 % of an end, the range capped at 1 (a strength of 0.5 in [0, 100] is not at 0)
            room = 0.01 * min(v.hi - v.lo, 1.0)
            at = (min(val - v.lo, v.hi - val) < room) if not v.log else zi < math.log(1e-3)
        if at and (v.log or v.key in PRODUCT_KEYS):
            why = f"at its lower bound {v.lo:g} ({val:.3g}): the photos push it to the end of its range"
        elif at:
            up = v.hi - val < val - v.lo
            why = (f"at its {'upper' if up else 'lower'} bound {v.hi if up else v.lo:g} ({val:.3g}): the photos "
                   "push it to the end of its range, where it barely moves the render")
        elif v.key in SCALED_BY and SCALED_BY[v.key] != v.key and _has(value, v.slot, SCALED_BY[v.key]) \
                and off(SCALED_BY[v.key]):
            why = (f"{SCALED_BY[v.key]} is ~0 ({level(SCALED_BY[v.key]):.2g} < {NEAR_ZERO:g}) at the solution: the term "
                   "it scales barely shows, so the photos cannot tell this key")
        elif sec == "specular" and not see.get("point_light", True):
            why = "no fit photo has a point-like light, and only those make the specular highlight"
        elif sec == "gummi" and not see.get("gummi_light", True):
            why = "no fit photo has a light whose Gummi map reaches this slot (no light through the food)"
        elif sec in ("scatter", "gummi") and not see.get("backlit", True):
            why = "no backlit fit photo: translucency barely shows in front light"
        elif float(unc["sensitivity"][i]) == 0.0:
            why = "no fit-photo pixel changes with it (its Jacobian column is zero)"
        elif partners.get(i):
            why = (f"degenerate with {', '.join(sorted(partners[i]))}: the photos show only a combination of them "
                   "(a near-zero singular direction of the Jacobian)")
        else:
            why = (f"the photos barely move it: sensitivity {float(unc['sensitivity'][i]):.2g} (threshold {SENS_MIN:g} "
                   f"{unit} RMS per unit), standard error {float(unc['stderr_natural'][i]):.2g} (threshold {STDERR_MAX:g})")
        out.setdefault(v.slot, {})[v.key] = why
    return out


def _has(value, slot, key) -> bool:
    try:
        value(slot, key)
        return True
    except KeyError:
        return False
