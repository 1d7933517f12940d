"""Standard errors and constraint flags of a fit from its Jacobian at the solution.

Covariance ``s^2 (J^T J)^-1`` with ``s^2 = sum r^2 / (m - n)``, inverted by SVD of the column-
normalised J with singular values floored at 1e-6 of the largest. A parameter is
**unconstrained** when its marginal sensitivity is below 1e-3 or its standard error above 0.25
natural units; directions with a singular value under 1e-3 of the largest are **degenerate**.
"""
from __future__ import annotations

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
