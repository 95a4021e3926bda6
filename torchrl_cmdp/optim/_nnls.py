"""Small dense non-negative least squares and least-distance programming (numpy, float64).

Used by the CPO dual solver on ``K``-sized problems; kept dependency-free (no scipy at run
time). Reference: Lawson & Hanson, *Solving Least Squares Problems* (1974), ch. 23.
"""

from __future__ import annotations

import numpy as np

__all__ = ["nnls", "ldp"]

_EPS = float(np.finfo(np.float64).eps)


def nnls(A: np.ndarray, b: np.ndarray, max_iter: int | None = None) -> np.ndarray:
    """Lawson–Hanson active-set NNLS: ``argmin_{x ≥ 0} ‖A x − b‖₂``.

    Finite termination (the passive set strictly improves the objective); sub-problems are
    solved with ``lstsq`` on the passive columns (not the normal equations, which would
    square the condition number).
    """
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    m, n = A.shape
    if n == 0:
        return np.zeros(0)
    max_iter = 5 * n + 10 if max_iter is None else max_iter
    # w = Aᵀ(b − Ax) carries round-off of order eps·‖A‖·‖b‖: the tolerance scales with both (a
    # tolerance blind to ‖b‖ let round-off re-enter a variable until max_iter on exact fits)
    tol = (
        10.0 * _EPS * max(m, n) * max(np.abs(A).sum(axis=0).max(), 1.0) * max(np.abs(b).max(), 1.0)
    )
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    w = A.T @ (b - A @ x)
    it = 0
    while not passive.all():
        free_w = np.where(passive, -np.inf, w)
        j = int(np.argmax(free_w))
        if free_w[j] <= tol:
            break
        passive[j] = True
        while True:
            it += 1
            s = np.zeros(n)
            s[passive] = np.linalg.lstsq(A[:, passive], b, rcond=None)[0]
            if it > max_iter or (s[passive] > 0).all():
                break
            # Step from x towards s until the first passive variable hits zero.
            neg = passive & (s <= 0)
            alpha = np.min(x[neg] / (x[neg] - s[neg]))
            x = x + alpha * (s - x)
            passive &= x > tol
            x[~passive] = 0.0
            if not passive.any():
                s = np.zeros(n)
                break
        if (s[passive] > 0).all():  # else max_iter stopped the inner loop: keep the feasible x
            x = np.where(passive, s, 0.0)
        w = A.T @ (b - A @ x)
        if it > max_iter:
            break
    return x


def ldp(G: np.ndarray, h: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    r"""Least-distance programming: ``argmin ‖z‖₂ s.t. G z ≥ h``.

    Lawson–Hanson: solve ``min_{u ≥ 0} ‖E u − f‖`` with ``E = [Gᵀ; hᵀ]``, ``f = e_{n+1}``;
    with residual ``ρ = E u − f``, the constraints are inconsistent iff ``ρ = 0``, otherwise
    ``z = −ρ_{1:n} / ρ_{n+1}`` and ``μ = u / (1 − hᵀu) ≥ 0`` are the multipliers
    (``z = Gᵀ μ``).

    Returns:
        ``(z, μ)``, with ``z = None`` when the constraints are (numerically) inconsistent.
    """
    G = np.asarray(G, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    k, n = G.shape
    if k == 0:
        return np.zeros(n), np.zeros(0)
    E = np.vstack([G.T, h[None, :]])
    f = np.zeros(n + 1)
    f[-1] = 1.0
    u = nnls(E, f)
    res = E @ u - f
    denom = -res[-1]  # = 1 − hᵀu ∈ [0, 1]
    if denom <= 1e-13 * max(1.0, float(np.abs(u).max(initial=0.0))):
        return None, u
    z = -res[:n] / res[-1]
    return z, u / denom
