"""Differentiable costs of the policy itself, for :class:`~torchrl_cmdp.PolicyConstraint` s.

A policy cost is a callable ``(actor, tensordict) ↦ scalar tensor``, differentiable in the actor's
parameters, evaluated on a batch's states. The loss bounds it under the constraint's limit
(:class:`~torchrl_cmdp.objectives.IPOLoss`'s ``policy_costs``).
"""

from __future__ import annotations

from collections.abc import Callable

from tensordict import TensorDictBase
from torch import Tensor

__all__ = ["SymmetryCost"]


def _mean(dist) -> Tensor:  # the Gaussian's mean, also under a tanh/Independent wrapper
    return getattr(dist, "base_dist", dist).loc


class SymmetryCost:
    """The policy mean's mirror asymmetry ``E_s ‖μ_θ(s) − Ψ_a(μ_θ(Ψ_s(s)))‖₁``.

    ``Ψ_s`` mirrors a state (and privileged information) about the base's sagittal (XZ) plane and
    ``Ψ_a`` mirrors an action. A function of θ alone, so it enters the IPO objective directly (no
    advantage): ``log(D^i − cost(θ)) / t`` with the adaptive threshold
    ``D^i = max(D, cost(θ_i) + α|D|)`` (per-step units — the log barrier's gradient is the same in
    discounted units). The paper's limit is ``D = 0.1`` (a
    :class:`~torchrl_cmdp.PolicyConstraint` named ``"symmetry"``).

    Args:
        mirror_state: ``td ↦ td`` returning a copy of the batch with the actor's inputs mirrored.
        mirror_action: ``a ↦ Ψ_a(a)`` on action tensors.
        max_samples: estimate the cost on at most this many states of the batch (an evenly
            strided, deterministic subset — the cost is an average over states, and two extra
            actor passes over a 12k batch cost as much as the rest of a TRPO step); ``None``: all.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_cmdp.modules import make_gaussian_actor
        >>> actor = make_gaussian_actor(["observation"], 2, 2, num_cells=[8])
        >>> td = TensorDict({"observation": torch.randn(4, 2)}, [4])
        >>> same = SymmetryCost(lambda td: td, lambda a: a)  # identity maps: always symmetric
        >>> float(same(actor, td).detach())
        0.0
        >>> flip = SymmetryCost(lambda td: td.set("observation", -td["observation"]), lambda a: -a)
        >>> flip(actor, td).backward()  # differentiable in the actor's parameters
    """

    def __init__(
        self,
        mirror_state: Callable[[TensorDictBase], TensorDictBase],
        mirror_action: Callable[[Tensor], Tensor],
        *,
        max_samples: int | None = None,
    ) -> None:
        if max_samples is not None and max_samples < 1:
            raise ValueError(f"SymmetryCost: 'max_samples' must be ≥ 1, got {max_samples}.")
        self.max_samples = max_samples
        self.mirror_state, self.mirror_action = mirror_state, mirror_action

    def __call__(self, actor, tensordict: TensorDictBase) -> Tensor:
        """``E_s ‖μ(s) − Ψ_a(μ(Ψ_s(s)))‖₁`` (differentiable in the actor's parameters)."""
        inputs = tensordict.select(*actor.in_keys, strict=False)
        if self.max_samples is not None and inputs.numel() > self.max_samples:
            flat = inputs.reshape(-1)
            inputs = flat[:: -(-flat.numel() // self.max_samples)]
        mu = _mean(actor.get_dist(inputs))
        mu_m = _mean(actor.get_dist(self.mirror_state(inputs.clone(False))))
        return (mu - self.mirror_action(mu_m)).abs().sum(-1).mean()
