"""Baselines: P3O, PPO-Lagrangian and the CPO surrogates (its update lives in ``optim``)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from torchrl_cmdp.constraints import ConstraintSet
from torchrl_cmdp.objectives.common import ConstrainedPolicyLoss

__all__ = ["P3OLoss", "PPOLagLoss", "CPOLoss"]


def _per_constraint(value: float | Sequence[float], K: int, name: str, cls: str) -> Tensor:
    v = torch.as_tensor(value, dtype=torch.float32).flatten()
    if v.numel() == 1:
        v = v.expand(K).clone()
    if v.numel() != K:
        raise ValueError(f"{cls}: '{name}' has {v.numel()} values for {K} constraints.")
    if (v < 0).any():
        raise ValueError(f"{cls}: '{name}' must be ≥ 0, got {v.tolist()}.")
    return v


class _ClippedSurrogates(ConstrainedPolicyLoss):
    """PPO-clip reward surrogate and pessimistic clipped cost surrogates (per step)."""

    def __init__(self, actor_network, constraints, *, clip_epsilon=0.2, entropy_coef=0.0, **kwargs):
        super().__init__(actor_network, constraints, **kwargs)
        if not 0 < clip_epsilon < 1:
            raise ValueError(
                f"{type(self).__name__}: 'clip_epsilon' must lie in (0, 1), got {clip_epsilon}."
            )
        self.clip_epsilon = float(clip_epsilon)
        self.entropy_coef = float(entropy_coef)

    def _surrogates(self, td: TensorDictBase, multipliers: Tensor | None = None):
        adv, cadv, ratio, dist = self.policy_terms(td)
        if multipliers is not None:  # Lagrangian advantage (A − Σ λ_k A_Ck) / (1 + Σ λ_k)
            adv = (adv - (cadv * multipliers).sum(-1)) / (1.0 + multipliers.sum())
        clipped = ratio.clamp(1 - self.clip_epsilon, 1 + self.clip_epsilon)
        surr_r = torch.minimum(ratio * adv, clipped * adv).mean()
        surr_c = self.pessimistic_cost_term(ratio, clipped, cadv)
        diag = {
            "surrogate_reward": surr_r.detach(),
            "kl": self.kl(td, dist).detach(),
            "clip_fraction": ((ratio - 1).abs() > self.clip_epsilon).float().mean().detach(),
        }
        entropy = dist.entropy().mean()
        diag["entropy"] = entropy.detach()
        if self.entropy_coef:
            diag["loss_entropy"] = -self.entropy_coef * entropy
        return surr_r, surr_c, adv, cadv, diag


class P3OLoss(_ClippedSurrogates):
    """Penalized PPO (Zhang et al., 2022): an exact ReLU penalty on the clipped cost surrogate.

    .. math::

        L(θ) = −L^{CLIP}_R(θ) + \\sum_k κ_k \\,\\mathrm{ReLU}\\big(L^{CLIP}_{C_k}(θ) + (1−γ)(J_k − d_k)\\big)

    where ``L^CLIP_C = E[max(ρ A_C, clip(ρ) A_C)]`` and ``(1−γ)(J_k − d_k) = E[c_k] − D_k`` (per-step
    units). Once a constraint is satisfied with margin its gradient is ignored — the behaviour
    the paper contrasts with IPO.

    Keyword Args:
        kappa: penalty κ (scalar or one per constraint; P3O's default 20).
    """

    def __init__(
        self,
        actor_network,
        constraints: ConstraintSet,
        *,
        kappa: float | Sequence[float] = 20.0,
        **kwargs,
    ) -> None:
        super().__init__(actor_network, constraints, **kwargs)
        self.register_buffer(
            "kappa", _per_constraint(kappa, self.num_constraints, "kappa", "P3OLoss")
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        surr_r, surr_c, _, _, diag = self._surrogates(tensordict)
        J = self.cost_returns(tensordict)
        gap = (1.0 - self.gamma) * (J - self.discounted_limits)
        penalty_arg = surr_c + gap
        penalty = (self.kappa * torch.relu(penalty_arg)).sum()
        return self._out(
            loss_objective=-surr_r + penalty,
            penalty=penalty.detach(),
            penalty_arg=penalty_arg.detach(),
            cost_return=J.detach(),
            **diag,
        )


class PPOLagLoss(_ClippedSurrogates):
    """PPO-Lagrangian: one non-negative multiplier per constraint.

    The policy maximises the clipped surrogate of ``(A − Σ_k λ_k A_{C_k}) / (1 + Σ_k λ_k)``; after
    each batch :meth:`update_multipliers` does projected gradient ascent on the dual,
    ``I_k ← max(0, I_k + η (E[c_k] − D_k))``, ``λ_k = max(0, I_k + k_p (E[c_k] − D_k))``
    (per-step units). ``k_p = 0`` is the plain Lagrangian; ``k_p > 0`` adds the proportional term
    of PID-Lagrangian (Stooke et al., 2020) that damps the primal–dual oscillation.

    ``multiplier_optimizer="adam"`` replaces the plain step on ``I_k`` by a projected Adam step on
    the dual loss ``−I_k (E[c_k] − D_k)`` (β = 0.9, 0.999; ε = 1e-8), as OmniSafe's ``Lagrange``
    does: Adam's step is ≈ η whatever the gap's scale, so λ rises by ≈ η per batch while the
    constraint is violated (the plain step moves by η·gap, ≈ 7× slower on Safety-Gymnasium's
    0.025 per-step limit, and the cost overshoots). Its moments are buffers, so they checkpoint.

    Keyword Args:
        multiplier_lr: η.
        multiplier_kp: k_p.
        initial_multiplier: λ_k at start (scalar or per constraint).
        multiplier_optimizer: ``"sgd"`` (the plain projected step) or ``"adam"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_cmdp import ConstraintSet, ProbabilisticConstraint
        >>> from torchrl_cmdp.modules import make_gaussian_actor
        >>> cs = ConstraintSet([ProbabilisticConstraint("velocity", 0.025)])
        >>> actor = make_gaussian_actor("observation", 4, 2, num_cells=[8])
        >>> lag = PPOLagLoss(actor, cs, multiplier_lr=0.035, multiplier_optimizer="adam")
        >>> over = TensorDict({("next", "cost"): torch.full((100, 1), 0.125)}, [100])
        >>> lag.update_multipliers(over)  # first Adam step: η · sign(gap)
        tensor([0.0350])
    """

    MULTIPLIER_OPTIMIZERS = ("sgd", "adam")
    _ADAM_BETAS, _ADAM_EPS = (0.9, 0.999), 1e-8

    def __init__(
        self,
        actor_network,
        constraints: ConstraintSet,
        *,
        multiplier_lr: float = 0.05,
        multiplier_kp: float = 0.0,
        initial_multiplier: float | Sequence[float] = 0.0,
        multiplier_optimizer: str = "sgd",
        **kwargs,
    ) -> None:
        super().__init__(actor_network, constraints, **kwargs)
        if not multiplier_lr > 0:
            raise ValueError(f"PPOLagLoss: 'multiplier_lr' must be > 0, got {multiplier_lr}.")
        if multiplier_optimizer not in self.MULTIPLIER_OPTIMIZERS:
            raise ValueError(
                f"PPOLagLoss: 'multiplier_optimizer' must be one of {self.MULTIPLIER_OPTIMIZERS}, "
                f"got {multiplier_optimizer!r}."
            )
        self.multiplier_optimizer = multiplier_optimizer
        if not multiplier_kp >= 0:
            raise ValueError(f"PPOLagLoss: 'multiplier_kp' must be ≥ 0, got {multiplier_kp}.")
        self.multiplier_lr, self.multiplier_kp = float(multiplier_lr), float(multiplier_kp)
        init = _per_constraint(
            initial_multiplier, self.num_constraints, "initial_multiplier", "PPOLagLoss"
        )
        self.register_buffer("multipliers", init)
        self.register_buffer("multiplier_integral", init.clone())
        if multiplier_optimizer == "adam":  # only then: older checkpoints keep loading
            self.register_buffer("multiplier_adam_m", torch.zeros_like(init))
            self.register_buffer("multiplier_adam_v", torch.zeros_like(init))
            self.register_buffer("multiplier_adam_steps", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def update_multipliers(self, tensordict: TensorDictBase) -> Tensor:
        """One dual step from the batch's costs; returns the new λ ``[K]``."""
        gap = (1.0 - self.gamma) * (self.cost_returns(tensordict) - self.discounted_limits)
        step = self.multiplier_lr * gap
        if self.multiplier_optimizer == "adam":
            # Adam on the dual loss −I·gap, whose gradient is −gap (bias-corrected moments).
            (b1, b2), t = self._ADAM_BETAS, int(self.multiplier_adam_steps) + 1
            self.multiplier_adam_m.mul_(b1).add_((1 - b1) * gap)
            self.multiplier_adam_v.mul_(b2).add_((1 - b2) * gap.square())
            m_hat = self.multiplier_adam_m / (1 - b1**t)
            v_hat = self.multiplier_adam_v / (1 - b2**t)
            step = self.multiplier_lr * m_hat / (v_hat.sqrt() + self._ADAM_EPS)
            self.multiplier_adam_steps.fill_(t)
        self.multiplier_integral.copy_((self.multiplier_integral + step).clamp_min(0.0))
        self.multipliers.copy_((self.multiplier_integral + self.multiplier_kp * gap).clamp_min(0.0))
        return self.multipliers.clone()

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        lam = self.multipliers
        surr_r, _, _, _, diag = self._surrogates(tensordict, multipliers=lam)
        return self._out(
            loss_objective=-surr_r,
            multipliers=lam.clone(),
            cost_return=self.cost_returns(tensordict).detach(),
            **diag,
        )


class CPOLoss(ConstrainedPolicyLoss):
    """Surrogates for Constrained Policy Optimization (Achiam et al., 2017), K constraints.

    ``forward`` returns the differentiable reward surrogate ``E[ρA]`` (as ``loss_objective = −E[ρA]``)
    and the K linearised cost surrogates ``Ĵ_k(θ) = J_k + E[ρ A_{C_k}]/(1−γ)`` (``surrogate_cost``,
    with gradient), plus ``constraint_gap = J_k − d_k``. The update — K + 1 conjugate-gradient
    solves and the exact dual of the trust-region QP — is :class:`~torchrl_cmdp.optim.CPOUpdater`.
    """

    # Same constructor as ConstrainedPolicyLoss (actor, constraints, gamma, critics, ...).

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        adv, cadv, ratio, dist = self.policy_terms(tensordict)
        surr_r = (ratio * adv).mean()
        J = self.cost_returns(tensordict)
        surr_c = J + self.mean_cost_term(ratio, cadv) / (1.0 - self.gamma)
        return self._out(
            loss_objective=-surr_r,
            surrogate_reward=surr_r.detach(),
            surrogate_cost=surr_c,
            cost_return=J.detach(),
            constraint_gap=(J - self.discounted_limits).detach(),
            kl=self.kl(tensordict, dist),
        )
