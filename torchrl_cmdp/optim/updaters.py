"""Policy updaters that drive the loss modules: a TRPO step (reward-only TRPO, IPO-TRPO), the
CPO step for K constraints, and a first-order minibatch step (PPO, IPO-PPO, P3O, PPO-Lag)."""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from tensordict import TensorDictBase
from torch import Tensor

from torchrl_cmdp.optim.cg import conjugate_gradient
from torchrl_cmdp.optim.cpo import INFEASIBLE, cpo_step
from torchrl_cmdp.optim.fisher import FisherVectorProduct
from torchrl_cmdp.optim.flat import flat_grad
from torchrl_cmdp.optim.line_search import (
    AllPositive,
    ConstraintsSatisfied,
    KLWithin,
    ObjectiveImproved,
    backtracking_line_search,
)
from torchrl_cmdp.optim.protocols import (
    BarrierLoss,
    ConstrainedSurrogateLoss,
    PolicyLoss,
    require,
)

__all__ = ["TrustRegionUpdater", "CPOUpdater", "FirstOrderUpdater", "UPDATE_DIAGNOSTICS"]

#: what every updater's ``step()`` reports (each adds its own: step fraction, CG products, ...):
#: whether the step was taken, the batch KL from the policy that collected it, the objective
UPDATE_DIAGNOSTICS = ("accepted", "kl", "objective")


def _objective(out) -> Tensor:
    """The maximised objective: −(loss_objective + loss_entropy)."""
    total = out["loss_objective"]
    if "loss_entropy" in out.keys():
        total = total + out["loss_entropy"]
    return -total


def _policy_params(loss_module) -> list[Tensor]:
    return [p for p in loss_module.actor_network.parameters() if p.requires_grad]


class _TrustRegionBase:
    def _begin(self, tensordict: TensorDictBase):
        """Flat batch with π_i's quantities stored, the policy parameters, and the loss at θ_i."""
        td = tensordict.reshape(-1)
        self.loss_module.begin_update(td)
        params = _policy_params(self.loss_module)
        return td, params, self.loss_module(td)

    def __init__(
        self,
        loss_module,
        *,
        max_kl: float = 0.01,
        damping: float = 0.01,
        cg_iters: int = 10,
        max_backtracks: int = 20,
        backtrack_decay: float = 0.8,
        kl_accept_factor: float = 1.5,
        fvp_subsample: float = 1.0,
        generator: torch.Generator | None = None,
    ) -> None:
        if not max_kl > 0:
            raise ValueError(f"{type(self).__name__}: 'max_kl' must be > 0, got {max_kl}.")
        if not kl_accept_factor >= 1:
            raise ValueError(
                f"{type(self).__name__}: 'kl_accept_factor' must be ≥ 1, got {kl_accept_factor}."
            )
        require(ConstrainedSurrogateLoss if isinstance(self, CPOUpdater) else PolicyLoss,
                loss_module, type(self).__name__)  # fmt: skip
        self.loss_module = loss_module
        self.max_kl, self.damping, self.cg_iters = float(max_kl), float(damping), int(cg_iters)
        self.max_backtracks, self.backtrack_decay = int(max_backtracks), float(backtrack_decay)
        self.kl_accept_factor = float(kl_accept_factor)
        self.fvp_subsample = float(fvp_subsample)
        self.generator = generator

    def _fvp(self, td: TensorDictBase, params) -> FisherVectorProduct:
        loss = self.loss_module

        def kl_fn(indices=None):
            return loss.kl(td if indices is None else td[indices])

        return FisherVectorProduct(
            kl_fn,
            params,
            damping=self.damping,
            subsample=self.fvp_subsample,
            batch_size=td.numel(),
            generator=self.generator,
        )

    def _info(self, td, out) -> dict[str, Tensor]:
        """What the line search judges a candidate by, from the loss module's output ``out``."""
        loss = self.loss_module
        info = {"objective": _objective(out), "kl": out["kl"]}
        if isinstance(loss, BarrierLoss) and loss.num_barriers > 0:
            info["barrier_args"] = loss.feasibility(td, out)
        if "surrogate_cost" in out.keys() and isinstance(loss, ConstrainedSurrogateLoss):
            info["constraint_values"] = out["surrogate_cost"] - loss.discounted_limits
        return info

    def _evaluate(self, td):
        def evaluate():
            return self._info(td, self.loss_module(td))

        return evaluate

    def _reference(self, td, out) -> dict[str, Tensor]:
        """The line search's reference at θ_i: the loss already evaluated there by :meth:`_begin`
        (the loss is a deterministic function of θ and the batch: no second forward pass)."""
        return {k: v.detach() for k, v in self._info(td, out).items()}


class TrustRegionUpdater(_TrustRegionBase):
    """One TRPO step on a loss module's objective (``−loss_objective``).

    Natural gradient ``s = H⁻¹g`` by conjugate gradient on Fisher-vector products of the mean KL,
    scaled to the trust region ``½ sᵀHs = δ``, then a capped backtracking line search that accepts
    a candidate only if ``KL ≤ kl_accept_factor·δ``, the objective did not decrease and — for
    :class:`~torchrl_cmdp.objectives.IPOLoss` — every barrier argument stays positive. When no
    candidate is accepted, θ is left unchanged.

    Used with ``IPOLoss`` (IPO-TRPO) and with ``IPOLoss`` on an empty constraint set (TRPO).

    Args:
        loss_module: the policy loss (its ``actor_network`` parameters are updated).
        max_kl: δ (public IPO code: 0.01).
        damping: Fisher damping (0.01).
        cg_iters: conjugate-gradient iterations (10).
        max_backtracks, backtrack_decay: line-search cap and factor (20, 0.8: the smallest
            candidate is 0.8¹⁹ ≈ 1.4 % of the step — the log barrier is far more curved than the
            KL model of the trust region, so near a threshold only short steps improve it).
        kl_accept_factor: accepted KL ≤ factor·δ.
        fvp_subsample: fraction of the batch used for Fisher-vector products.
    """

    def step(self, tensordict: TensorDictBase) -> dict[str, float]:
        td, params, out = self._begin(tensordict)
        objective = _objective(out)
        g = flat_grad(objective, params)
        fvp = self._fvp(td, params)
        s = conjugate_gradient(fvp, g, iters=self.cg_iters)
        shs = torch.dot(s, fvp(s)).clamp_min(1e-12)
        full_step = s * torch.sqrt(2 * self.max_kl / shs)
        expected = float(torch.dot(g, full_step))
        evaluate = self._evaluate(td)
        criteria = [KLWithin(self.kl_accept_factor * self.max_kl), ObjectiveImproved()]
        reference = self._reference(td, out)
        if "barrier_args" in reference:
            criteria.append(AllPositive("barrier_args"))
        res = backtracking_line_search(
            params,
            full_step,
            evaluate,
            criteria,
            max_backtracks=self.max_backtracks,
            decay=self.backtrack_decay,
            reference=reference,
        )
        info = res.info
        return {
            "accepted": float(res.accepted),
            "step_fraction": res.step_fraction,
            "line_search_evals": float(res.n_evals),
            "expected_improvement": expected,
            "kl": float(info["kl"]),
            "objective": float(info["objective"]),
            "grad_norm": float(g.norm()),
            "fvp_calls": float(fvp.n_products),
        }


class CPOUpdater(_TrustRegionBase):
    """CPO for K constraints (Achiam et al., 2017) on a :class:`~torchrl_cmdp.objectives.CPOLoss`.

    ``g = −∇E[ρA]``, ``b_k = ∇Ĵ_k`` (one backward per constraint), ``c_k = J_k − d_k``; the step is
    :func:`~torchrl_cmdp.optim.cpo_step` (K + 1 CG solves + the exact dual). The line search
    accepts when KL ≤ factor·δ and the linearised costs do not exceed their limits (or, when
    recovering from an infeasible start, do not get worse), and — when feasible — the reward
    surrogate did not decrease.
    """

    def step(self, tensordict: TensorDictBase) -> dict[str, float]:
        loss = self.loss_module
        td, params, out = self._begin(tensordict)
        K = loss.num_constraints
        g = flat_grad(out["loss_objective"], params, retain_graph=K > 0)  # = −∇ reward surrogate
        B = (
            torch.stack(
                [
                    flat_grad(out["surrogate_cost"][k], params, retain_graph=k < K - 1)
                    for k in range(K)
                ]
            )
            if K
            else g.new_zeros(0, g.numel())
        )
        c = out["constraint_gap"].double()
        fvp = self._fvp(td, params)
        res = cpo_step(g.detach(), B.detach(), c, self.max_kl, fvp=fvp, cg_iters=self.cg_iters)
        evaluate = self._evaluate(td)
        reference = self._reference(td, out)
        criteria = [
            KLWithin(self.kl_accept_factor * self.max_kl),
            ConstraintsSatisfied("constraint_values", allow_infeasible_decrease=True),
        ]
        if res.status != INFEASIBLE:
            criteria.append(ObjectiveImproved())
        ls = backtracking_line_search(
            params,
            res.step,
            evaluate,
            criteria,
            max_backtracks=self.max_backtracks,
            decay=self.backtrack_decay,
            reference=reference,
        )
        return {
            "accepted": float(ls.accepted),
            "step_fraction": ls.step_fraction,
            "infeasible": float(res.status == INFEASIBLE),
            "kl": float(ls.info["kl"]),
            "objective": float(ls.info["objective"]),
            "cg_solves": float(res.n_solves),
            "fvp_calls": float(fvp.n_products),
        }


class FirstOrderUpdater:
    """``epochs`` passes of ``num_minibatches`` Adam steps on ``loss_objective`` (+ entropy).

    The PPO-style step for ``IPOLoss(clip_epsilon=...)``, :class:`~torchrl_cmdp.objectives.P3OLoss`,
    :class:`~torchrl_cmdp.objectives.PPOLagLoss` and reward-only PPO. ``begin_update`` is called on
    the whole batch first, so thresholds and cost returns are those of ``π_i`` in every minibatch.
    Stops early when the batch KL exceeds ``target_kl`` (if set).
    """

    def __init__(
        self,
        loss_module,
        optimizer: torch.optim.Optimizer | None = None,
        *,
        lr: float = 3e-4,
        epochs: int = 5,
        num_minibatches: int = 4,
        max_grad_norm: float | None = 1.0,
        target_kl: float | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if epochs < 1 or num_minibatches < 1:
            raise ValueError(
                f"FirstOrderUpdater: 'epochs' and 'num_minibatches' must be ≥ 1, got {epochs}, {num_minibatches}."
            )
        require(PolicyLoss, loss_module, "FirstOrderUpdater")
        self.loss_module = loss_module
        self.params = _policy_params(loss_module)
        self.optimizer = optimizer or torch.optim.Adam(self.params, lr=lr)
        self.epochs, self.num_minibatches = int(epochs), int(num_minibatches)
        self.max_grad_norm = max_grad_norm
        self.target_kl = target_kl
        self.generator = generator

    def _minibatches(self, n: int) -> Iterable[Tensor]:
        perm = torch.randperm(n, generator=self.generator)
        size = math.ceil(n / self.num_minibatches)
        return perm.split(size)

    def step(self, tensordict: TensorDictBase) -> dict[str, float]:
        loss = self.loss_module
        td = tensordict.reshape(-1)
        loss.begin_update(td)
        n_steps = 0
        for _ in range(self.epochs):
            for idx in self._minibatches(td.numel()):
                out = loss(td[idx])
                objective = -_objective(out)
                self.optimizer.zero_grad(set_to_none=True)
                objective.backward()
                if self.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(self.params, self.max_grad_norm)
                self.optimizer.step()
                n_steps += 1
            if self.target_kl is not None:
                with torch.no_grad():
                    if float(loss.kl(td)) > self.target_kl:
                        break
        with torch.no_grad():
            final = loss(td)
        return {
            "accepted": 1.0,  # a first-order step is always taken (the common diagnostics)
            "kl": float(final["kl"]),
            "objective": float(_objective(final)),
            "gradient_steps": float(n_steps),
        }
