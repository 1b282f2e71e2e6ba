"""One cycle of restarted GMRES, shared by the link solve (solve.solver) and the ray transport's
bounce tail (solve.transport)."""
from __future__ import annotations

import numpy as np


def gmres_cycle(apply, r: np.ndarray, beta: float, m: int, goal: float, basis_dtype=np.float64):
    """At most ``m`` Krylov steps on ``apply(s) = r`` from s = 0, in a weighted space where the
    caller's inner product is the plain one: ``apply`` maps a float64 array shaped like ``r`` to
    the operator's (weighted) image, ``beta`` = ||r||. Stops early once the residual estimate is
    at most ``goal`` x beta (or the space is exhausted). Returns (the step, the steps taken).
    ``basis_dtype``: the Krylov vectors' storage (float32 halves their memory)."""
    basis = [(r / beta).astype(basis_dtype)]
    hess = np.zeros((m + 1, m))
    k_done = 0
    y = np.zeros(0)
    for j in range(m):
        u = apply(basis[j].astype(np.float64))
        for i in range(j + 1):
            hess[i, j] = float(np.vdot(basis[i], u))
            u -= hess[i, j] * basis[i]
        hess[j + 1, j] = float(np.linalg.norm(u))
        k_done = j + 1
        e1 = np.zeros(k_done + 1)
        e1[0] = beta
        y, *_ = np.linalg.lstsq(hess[:k_done + 1, :k_done], e1, rcond=None)
        resid = float(np.linalg.norm(e1 - hess[:k_done + 1, :k_done] @ y))
        if hess[j + 1, j] <= 1e-14 * beta or resid <= goal * beta:
            break
        basis.append((u / hess[j + 1, j]).astype(basis_dtype))
    step = np.zeros(r.shape)
    for yi, bi in zip(y, basis[:k_done]):
        step += yi * bi
    return step, k_done
