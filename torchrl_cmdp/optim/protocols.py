"""What the policy updaters require of a loss module — the contract between
:mod:`torchrl_cmdp.optim.updaters` and :mod:`torchrl_cmdp.objectives`, written down.

Every updater drives a :class:`PolicyLoss`; the trust-region line search also asks a
:class:`BarrierLoss` (IPO) whether a candidate keeps every barrier argument positive, and the
CPO step needs a :class:`ConstrainedSurrogateLoss`'s per-constraint surrogates and limits. The
protocols are ``runtime_checkable``: an updater refuses a loss that lacks a member with a
``TypeError`` naming it.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from tensordict import TensorDictBase
from torch import Tensor, nn

__all__ = ["BarrierLoss", "ConstrainedSurrogateLoss", "PolicyLoss", "require"]


@runtime_checkable
class PolicyLoss(Protocol):
    """A policy loss the updaters can step.

    ``loss(td)`` returns a tensordict with ``loss_objective`` (minimised), ``kl`` (mean KL of the
    current policy from the one stored by :meth:`begin_update`) and optionally ``loss_entropy``.
    """

    actor_network: nn.Module

    def begin_update(self, tensordict: TensorDictBase) -> None:
        """Stores π_i's quantities (log-probs, distribution, thresholds) for the whole batch."""

    def kl(self, tensordict: TensorDictBase) -> Tensor:
        """Mean KL(π_i ‖ π_θ) over ``tensordict`` (what the Fisher-vector product differentiates)."""

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase: ...


@runtime_checkable
class BarrierLoss(PolicyLoss, Protocol):
    """A loss with log-barrier terms (IPO): a step is feasible while every argument is > 0."""

    num_barriers: int

    def feasibility(self, tensordict: TensorDictBase, out: TensorDictBase) -> Tensor:
        """The barrier arguments ``[num_barriers]`` at the current policy."""


@runtime_checkable
class ConstrainedSurrogateLoss(PolicyLoss, Protocol):
    """A loss whose output also carries ``surrogate_cost [K]`` and ``constraint_gap [K]`` (CPO)."""

    num_constraints: int
    discounted_limits: Tensor


def require(protocol: type, loss_module: object, who: str) -> None:
    """Raises a ``TypeError`` naming the members of ``protocol`` that ``loss_module`` lacks."""
    if isinstance(loss_module, protocol):
        return
    bases = [c for c in protocol.__mro__ if c not in (Protocol, object) and c.__name__ != "Generic"]
    members = [
        m
        for c in bases
        for m in (*getattr(c, "__annotations__", {}), *vars(c))
        if not m.startswith("_") and not hasattr(loss_module, m)
    ]
    raise TypeError(
        f"{who}: the loss module {type(loss_module).__name__} is not a {protocol.__name__} "
        f"(lacks {sorted(set(members))}; see torchrl_cmdp.optim.protocols)."
    )
