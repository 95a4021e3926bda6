"""Adaptive constraint thresholds (Kim et al., Algorithm 1, step 3)."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["AdaptiveThreshold", "adaptive_threshold"]


def adaptive_threshold(
    limit: torch.Tensor | float, cost: torch.Tensor, alpha: float, *, enabled: bool = True
) -> torch.Tensor:
    """``max(d, J + α·|d|)`` for a limit ``d`` (a tensor ``[K]`` or a number) and the current
    cost ``J`` (detached): the rule of :class:`AdaptiveThreshold`, also for a constraint outside
    a ``ConstraintSet`` (the policy-dependent symmetry constraint). ``enabled=False``: ``d``.

    Example:
        >>> adaptive_threshold(0.1, torch.tensor(0.3), 0.02)
        tensor(0.3020)
    """
    margin = alpha * (limit.abs() if isinstance(limit, torch.Tensor) else abs(limit))
    limit_t = torch.as_tensor(limit, dtype=cost.dtype, device=cost.device)
    if not enabled:
        return limit_t.expand_as(cost).clone()
    return torch.maximum(limit_t, cost.detach() + margin)


class AdaptiveThreshold(nn.Module):
    """``d_k^i = max(d_k, J_k(π_i) + α·|d_k|)``: a threshold the current policy always satisfies.

    The log barrier of IPO is only defined where ``J_k < d_k``. Starting from an infeasible
    policy, the adaptive threshold sits a margin ``α·|d_k|`` above the current cost, so the
    barrier is finite and pushes the cost down step by step until it reaches the real limit,
    from where on ``d_k^i = d_k``.

    The paper writes the margin as ``α·d_k``; we use ``|d_k|`` so that constraints with a
    negative limit (the paper's foot clearance, ``−0.07 m``) also get a positive margin — with
    ``α·d_k < 0`` the threshold would sit *below* the current cost and the barrier would be
    undefined at the very policy it is evaluated at.

    Args:
        limits: the discounted limits ``d_k`` (shape ``[K]``), e.g.
            ``ConstraintSet.discounted_limits(gamma)``.
        alpha: margin factor α (paper: 0.02).
        enabled: ``False`` returns ``d_k`` unchanged (fixed thresholds, for ablations).

    Examples:
        >>> th = AdaptiveThreshold(torch.tensor([2.5, -7.0]), alpha=0.02)
        >>> th(torch.tensor([10.0, -8.0]))   # first infeasible, second feasible
        tensor([10.0500, -7.0000])
    """

    def __init__(self, limits: torch.Tensor, alpha: float = 0.02, *, enabled: bool = True) -> None:
        super().__init__()
        limits = torch.as_tensor(limits, dtype=torch.float32)
        if limits.ndim != 1:
            raise ValueError(
                f"AdaptiveThreshold: 'limits' must have shape [K], got {tuple(limits.shape)}."
            )
        if not torch.isfinite(limits).all():
            raise ValueError("AdaptiveThreshold: 'limits' must be finite.")
        if not alpha >= 0:
            raise ValueError(f"AdaptiveThreshold: 'alpha' must be ≥ 0, got {alpha}.")
        self.register_buffer("limits", limits)
        self.alpha = float(alpha)
        self.enabled = enabled

    @property
    def num_constraints(self) -> int:
        return self.limits.numel()

    def forward(self, cost_returns: torch.Tensor) -> torch.Tensor:
        """Thresholds for the current iteration given ``J_k(π_i)`` (shape ``[K]``)."""
        if cost_returns.shape[-1:] != self.limits.shape:
            raise ValueError(
                f"AdaptiveThreshold: K mismatch — got cost returns of shape "
                f"{tuple(cost_returns.shape)} for {self.num_constraints} limits."
            )
        return adaptive_threshold(
            self.limits.to(cost_returns), cost_returns, self.alpha, enabled=self.enabled
        )

    def extra_repr(self) -> str:
        return f"K={self.num_constraints}, alpha={self.alpha}, enabled={self.enabled}"
