"""IPO: interior-point policy optimisation with adaptive thresholds (Kim et al., Algorithm 1)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from torchrl_cmdp.constraints import ConstraintSet
from torchrl_cmdp.objectives.common import ConstrainedPolicyLoss
from torchrl_cmdp.thresholds import AdaptiveThreshold, adaptive_threshold

__all__ = ["IPOLoss", "extended_log"]


def extended_log(x: Tensor, eps: float | Tensor) -> Tensor:
    """``log x`` for ``x ≥ ε``, continued linearly below: ``log ε + (x − ε)/ε``.

    Finite everywhere, C¹ at ``ε``, and its slope ``1/ε`` where a barrier argument is ≤ 0
    makes the gradient descend the violated costs (the defined recovery).
    """
    eps = torch.as_tensor(eps, dtype=x.dtype, device=x.device)
    safe = torch.where(x > eps, x, eps)
    return torch.where(x > eps, safe.log(), eps.log() + (x - eps) / eps)


class IPOLoss(ConstrainedPolicyLoss):
    """IPO objective with a log barrier per constraint, for a TRPO step or a PPO-clip step.

    With ``ρ = π_θ/π_i``, standardised reward advantage ``A`` and zero-mean cost advantages
    ``A_Ck``, the maximised objective is

    .. math::

        L(θ) = E[ρ A] + \\sum_k \\frac{1}{t_k} \\log\\big(d_k^i − \\hat J_k(θ)\\big),
        \\qquad \\hat J_k(θ) = J_k(π_i) + \\frac{E[ρ A_{C_k}]}{1 − γ},

    with the adaptive thresholds ``d_k^i = max(d_k, J_k(π_i) + α|d_k|)``
    (:class:`~torchrl_cmdp.thresholds.AdaptiveThreshold`). ``loss_objective = −L``.
    With ``clip_epsilon`` set, ``E[ρA]`` becomes PPO's clipped surrogate and each ``E[ρA_C]`` its
    pessimistic (max) counterpart — IPO's original first-order form.

    Barrier arguments ``≤ ε`` never give NaN/inf: the log continues linearly
    (:func:`extended_log`), so the gradient descends the violated costs; ``barrier_violated``
    counts them. For a TRPO step use :class:`~torchrl_cmdp.optim.TrustRegionUpdater`, whose line
    search also rejects any candidate with a non-positive argument.

    Args:
        actor_network: probabilistic Gaussian actor writing ``loc``/``scale``.
        constraints: the K constraints (empty: reward-only TRPO/PPO, same code path).

    Keyword Args:
        gamma: discount γ.
        barrier_t: t (scalar or one per constraint; paper 100).
        alpha: adaptive-threshold margin (paper 0.02); ``adaptive=False`` uses ``d_k`` as is.
        clip_epsilon: ``None`` for the TRPO form, a float for the PPO-clip form.
        entropy_coef: entropy bonus coefficient.
        barrier_eps: ε of the extended log.
        policy_costs: ``{name: cost}`` for each :class:`~torchrl_cmdp.PolicyConstraint` of
            ``constraints``, a cost being ``(actor, tensordict) ↦ scalar`` differentiable in θ
            (e.g. :class:`~torchrl_cmdp.SymmetryCost`). Each adds the barrier
            ``log(D^i − g(θ)) / t̄`` (``t̄`` the mean of ``barrier_t``, per-step units) with the
            adaptive threshold ``D^i = max(D, g(θ_i) + α|D|)`` fixed at :meth:`begin_update`.
        critic_network / cost_critic_network / normalize_advantage: see
            :class:`~torchrl_cmdp.objectives.ConstrainedPolicyLoss`.

    Returns (``forward``): a TensorDict with ``loss_objective`` (and ``loss_entropy``), and detached
    diagnostics ``surrogate_reward``, ``surrogate_cost`` [K], ``cost_return`` [K], ``threshold`` [K],
    ``barrier_arg`` [K], ``barrier``, ``barrier_violated``, ``kl``, ``entropy``, ``clip_fraction``,
    and with policy constraints ``policy_cost`` [P], ``policy_threshold`` [P], ``policy_barrier_arg``
    [P] (in :attr:`policy_constraints` order).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_cmdp import ConstraintSet, AverageConstraint
        >>> from torchrl_cmdp.modules import make_gaussian_actor
        >>> actor = make_gaussian_actor(["observation"], 3, 2, num_cells=[8])
        >>> cs = ConstraintSet([AverageConstraint("c", 0.5)])
        >>> loss = IPOLoss(actor, cs, gamma=0.9)
        >>> with torch.no_grad():
        ...     td = actor(TensorDict({"observation": torch.randn(16, 3)}, [16]))
        >>> td["advantage"] = torch.randn(16, 1); td["cost_advantage"] = torch.randn(16, 1)
        >>> td["next", "cost"] = torch.rand(16, 1)
        >>> out = loss(td)
        >>> out["loss_objective"].backward()
    """

    supports_policy_constraints = True

    def __init__(
        self,
        actor_network,
        constraints: ConstraintSet,
        *,
        gamma: float = 0.99,
        barrier_t: float | Sequence[float] = 100.0,
        alpha: float = 0.02,
        adaptive: bool = True,
        clip_epsilon: float | None = None,
        entropy_coef: float = 0.0,
        barrier_eps: float = 1e-3,
        policy_costs: Mapping[str, Callable[..., Tensor]] | None = None,
        **kwargs,
    ) -> None:
        super().__init__(actor_network, constraints, gamma=gamma, **kwargs)
        t = torch.as_tensor(barrier_t, dtype=torch.float32).flatten()
        # The policy barriers use the mean t (t is a scalar in the paper).
        self.policy_t = float(t.mean())
        if t.numel() == 1:
            t = t.expand(self.num_constraints).clone()
        if t.numel() != self.num_constraints:
            raise ValueError(
                f"IPOLoss: 'barrier_t' has {t.numel()} values for {self.num_constraints} constraints."
            )
        if (t <= 0).any():
            raise ValueError(f"IPOLoss: 'barrier_t' must be > 0, got {t.tolist()}.")
        if clip_epsilon is not None and not 0 < clip_epsilon < 1:
            raise ValueError(f"IPOLoss: 'clip_epsilon' must lie in (0, 1), got {clip_epsilon}.")
        self.register_buffer("barrier_t", t)
        self.threshold = AdaptiveThreshold(self.discounted_limits, alpha, enabled=adaptive)
        self.clip_epsilon = clip_epsilon
        self.entropy_coef = float(entropy_coef)
        self.barrier_eps = float(barrier_eps)
        names = self.policy_constraints.names
        costs = dict(policy_costs or {})
        if set(costs) != set(names):
            raise ValueError(
                f"IPOLoss: 'policy_costs' must give one cost per policy constraint {names}, got "
                f"{sorted(costs)} (missing {sorted(set(names) - set(costs))}, unknown "
                f"{sorted(set(costs) - set(names))})."
            )
        self.policy_costs = [costs[n] for n in names]

    @property
    def num_barriers(self) -> int:
        """Barrier terms: one per return-based and one per policy constraint."""
        return self.num_constraints + len(self.policy_costs)

    def policy_cost_values(self, tensordict: TensorDictBase) -> Tensor:
        """``g_j(θ)`` of each policy constraint on ``tensordict``'s states, shape ``[P]``."""
        values = [g(self.actor_network, tensordict).reshape(()) for g in self.policy_costs]
        return torch.stack(values) if values else self.discounted_limits.new_zeros(0)

    def policy_thresholds(self, cost: Tensor) -> Tensor:
        """The policy constraints' thresholds at their current costs ``[P]`` (the same adaptive
        rule, and the same ``adaptive`` switch, as the return-based constraints)."""
        th = self.threshold  # its alpha and switch, not copies of them
        # one by one with the limits as Python numbers: the margin α|D| in double precision
        return torch.stack([
            adaptive_threshold(c.limit, cost[j], th.alpha, enabled=th.enabled)
            for j, c in enumerate(self.policy_constraints)
        ]) if len(cost) else cost.clone()  # fmt: skip

    _POLICY_KEY = "_cmdp_policy_threshold"

    def begin_update(self, tensordict: TensorDictBase) -> TensorDictBase:
        super().begin_update(tensordict)
        if self.policy_costs:
            with torch.no_grad():
                c = self.policy_cost_values(tensordict)
            thr = self.policy_thresholds(c)
            tensordict.set(self._POLICY_KEY, thr.expand(*tensordict.batch_size, len(thr)).clone())
        return tensordict

    def thresholds(self, tensordict: TensorDictBase) -> Tensor:
        """``d_k^i`` for this iteration, shape ``[K]``."""
        return self.threshold(self.cost_returns(tensordict))

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        adv, cadv, ratio, dist = self.policy_terms(tensordict)
        if self.clip_epsilon is None:
            surr_r = (ratio * adv).mean()
            cost_term = self.mean_cost_term(ratio, cadv)
            clip_fraction = None
        else:
            eps = self.clip_epsilon
            clipped = ratio.clamp(1 - eps, 1 + eps)
            surr_r = torch.minimum(ratio * adv, clipped * adv).mean()
            # Pessimistic for costs: the larger of the clipped and unclipped terms.
            cost_term = self.pessimistic_cost_term(ratio, clipped, cadv)
            clip_fraction = ((ratio - 1).abs() > eps).float().mean().detach()

        J = self.cost_returns(tensordict)
        d_i = self.threshold(J)
        surr_c = J + cost_term / (1.0 - self.gamma)
        arg = d_i - surr_c
        barrier = (extended_log(arg, self.barrier_eps) / self.barrier_t).sum()
        violated = (arg <= self.barrier_eps).sum()

        policy = {}
        if self.policy_costs:
            g = self.policy_cost_values(tensordict)
            g_thr = tensordict.get(self._POLICY_KEY, None)
            g_thr = self.policy_thresholds(g) if g_thr is None else g_thr.reshape(-1, len(g))[0]
            g_arg = g_thr - g
            barrier = barrier + (extended_log(g_arg, self.barrier_eps) / self.policy_t).sum()
            violated = violated + (g_arg <= self.barrier_eps).sum()
            policy = {
                "policy_cost": g.detach(),
                "policy_threshold": g_thr.detach(),
                "policy_barrier_arg": g_arg.detach(),
            }

        entropy = dist.entropy().mean() if hasattr(dist, "entropy") else None
        loss = -(surr_r + barrier)
        out = {
            "loss_objective": loss,
            "surrogate_reward": surr_r.detach(),
            "surrogate_cost": surr_c.detach(),
            "cost_return": J.detach(),
            "threshold": d_i.detach(),
            "barrier_arg": arg.detach(),
            "barrier": barrier.detach(),
            "barrier_violated": violated.detach(),
            "kl": self.kl(tensordict, dist).detach(),
            "clip_fraction": clip_fraction,
            **policy,
        }
        if entropy is not None:
            out["entropy"] = entropy.detach()
            if self.entropy_coef:
                out["loss_entropy"] = -self.entropy_coef * entropy
        return self._out(**out)

    # -- pieces the trust-region updater needs -------------------------------------------
    def feasibility(self, tensordict: TensorDictBase, out: TensorDict) -> Tensor:
        """Barrier arguments (every one must stay > 0 in the line search)."""
        args = out["barrier_arg"]
        if "policy_barrier_arg" in out.keys():
            args = torch.cat([args, out["policy_barrier_arg"].reshape(-1)])
        return args
