"""Conjugate gradient for ``A x = b`` with ``A`` symmetric positive definite, given only
``v ↦ A v`` (a Fisher-vector product in TRPO / CPO)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

__all__ = ["conjugate_gradient"]


def conjugate_gradient(
    Avp: Callable[[Tensor], Tensor],
    b: Tensor,
    iters: int = 10,
    residual_tol: float = 1e-10,
) -> Tensor:
    r"""Approximately solves ``A x = b`` by (at most ``iters`` steps of) conjugate gradient.

    Starting from ``x₀ = 0`` (so ``r₀ = p₀ = b``), each step does

    .. math::
        α_k = \frac{r_kᵀ r_k}{p_kᵀ A p_k},\quad x_{k+1} = x_k + α_k p_k,\quad
        r_{k+1} = r_k − α_k A p_k,\quad p_{k+1} = r_{k+1} + \frac{r_{k+1}ᵀ r_{k+1}}{r_kᵀ r_k} p_k .

    In exact arithmetic it terminates in ``n`` steps; TRPO uses ~10 steps as a cheap
    approximation of ``A⁻¹ b``.

    Args:
        Avp: the matrix-vector product ``v ↦ A v`` (``A`` SPD).
        b: right-hand side, 1-D.
        iters: maximum number of iterations (each costs one ``Avp`` call).
        residual_tol: stop as soon as the *squared* residual norm ``‖r‖²`` falls below this
            (the convention of the reference TRPO code).

    Returns:
        ``x`` with the dtype/device of ``b``.
    """
    if b.dim() != 1:
        raise ValueError(f"b must be 1-D, got shape {tuple(b.shape)}.")
    if iters < 0:
        raise ValueError(f"iters must be >= 0, got {iters}.")
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rdotr = torch.dot(r, r)
    for _ in range(iters):
        if rdotr <= residual_tol:
            break
        Ap = Avp(p)
        pAp = torch.dot(p, Ap)
        # A non-positive curvature means A is not SPD along p (or round-off at convergence):
        # stepping would diverge, so keep the current iterate.
        if not torch.isfinite(pAp) or pAp <= 0:
            break
        alpha = rdotr / pAp
        x = x + alpha * p
        r = r - alpha * Ap
        new_rdotr = torch.dot(r, r)
        p = r + (new_rdotr / rdotr) * p
        rdotr = new_rdotr
    return x
