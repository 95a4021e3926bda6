"""The symmetry constraint ``E_s ‖μ(s) − Ψ_a(μ(Ψ_s(s)))‖₁ ≤ D`` as a differentiable cost."""

from __future__ import annotations

from collections.abc import Callable

from tensordict import TensorDictBase
from torch import Tensor

__all__ = ["SymmetryConstraint"]


def _mean(dist) -> Tensor:
    return getattr(dist, "base_dist", dist).loc


class SymmetryConstraint:
    """A differentiable average constraint on the policy mean's mirror symmetry.

    ``cost(θ) = E_s ‖μ_θ(s) − Ψ_a(μ_θ(Ψ_s(s)))‖₁`` where ``Ψ_s`` mirrors a state (and
    privileged information) about the base's sagittal (XZ) plane and ``Ψ_a`` mirrors an action.
    Unlike the return-based costs it is a function of θ alone, so it enters the IPO objective
    directly (no advantage): ``log(D^i − cost(θ)) / t`` with the adaptive threshold
    ``D^i = max(D, cost(θ_i) + α|D|)`` (:func:`~torchrl_cmdp.thresholds.adaptive_threshold`; per-step
    units — the log barrier's gradient is the same in discounted units).

    Args:
        mirror_state: ``td ↦ td`` returning a copy of the batch with the actor's inputs mirrored.
        mirror_action: ``a ↦ Ψ_a(a)`` on action tensors.
        limit: ``D`` (paper: 0.1).
        name: used in logs (``cost/<name>``).
        mean_key: where the actor writes its mean (default ``"loc"``).
        max_samples: estimate the cost on at most this many states of the batch (an evenly
            strided, deterministic subset — the cost is an average over states, and two extra
            actor passes over a 12k batch cost as much as the rest of a TRPO step); ``None``: all.
    """

    def __init__(
        self,
        mirror_state: Callable[[TensorDictBase], TensorDictBase],
        mirror_action: Callable[[Tensor], Tensor],
        limit: float = 0.1,
        *,
        name: str = "symmetry",
        mean_key: str = "loc",
        max_samples: int | None = None,
    ) -> None:
        if not limit > 0:
            raise ValueError(f"SymmetryConstraint: 'limit' must be > 0, got {limit}.")
        if max_samples is not None and max_samples < 1:
            raise ValueError(f"SymmetryConstraint: 'max_samples' must be ≥ 1, got {max_samples}.")
        self.max_samples = max_samples
        self.mirror_state, self.mirror_action = mirror_state, mirror_action
        self.limit, self.name, self.mean_key = float(limit), name, mean_key

    def cost(self, actor, tensordict: TensorDictBase) -> Tensor:
        """``E_s ‖μ(s) − Ψ_a(μ(Ψ_s(s)))‖₁`` (differentiable in the actor's parameters)."""
        inputs = tensordict.select(*actor.in_keys, strict=False)
        if self.max_samples is not None and inputs.numel() > self.max_samples:
            flat = inputs.reshape(-1)
            inputs = flat[:: -(-flat.numel() // self.max_samples)]
        mu = _mean(actor.get_dist(inputs))
        mu_m = _mean(actor.get_dist(self.mirror_state(inputs.clone(False))))
        return (mu - self.mirror_action(mu_m)).abs().sum(-1).mean()
