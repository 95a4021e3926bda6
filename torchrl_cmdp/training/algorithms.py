"""Every optimiser by name: the policy loss and its updater for ``"ipo-trpo"``, ``"cpo"``, ...

One place decides what an algorithm name means, for every recipe (the legged teacher, the
Safety-Gymnasium velocity benchmark) and for users composing their own loop:

=============  ==========================================  ===================================
name           loss                                        updater
=============  ==========================================  ===================================
``ipo-trpo``   :class:`IPOLoss` (log barrier, adaptive d)   :class:`TrustRegionUpdater`
``ipo-ppo``    :class:`IPOLoss` with a clip range           :class:`FirstOrderUpdater`
``cpo``        :class:`CPOLoss`                             :class:`CPOUpdater`
``p3o``        :class:`P3OLoss`                             :class:`FirstOrderUpdater`
``ppo-lag``    :class:`PPOLagLoss`                          :class:`FirstOrderUpdater`
``trpo``       :class:`IPOLoss` without constraints         :class:`TrustRegionUpdater`
``ppo``        :class:`IPOLoss` without constraints, clip   :class:`FirstOrderUpdater`
=============  ==========================================  ===================================

The order of one iteration, as the recipes run it::

    batch = collect(...)                       # the policy π_i that the trust region is around
    loss.estimate_advantages(batch)            # GAE for the reward and every cost (K-cost GAE)
    info = updater.step(batch)                 # π_i → π_{i+1}; info ⊇ UPDATE_DIAGNOSTICS
    if isinstance(loss, PPOLagLoss): loss.update_multipliers(batch)
    critic_fitter.fit(batch)                   # value and cost critics on the batch's targets
    update_running_normalizers(actor, critics, x=inputs)   # after: each batch judged by its π
"""

from __future__ import annotations

from collections.abc import Mapping

from torchrl_cmdp.constraints import ConstraintSet
from torchrl_cmdp.objectives import CPOLoss, IPOLoss, P3OLoss, PPOLagLoss
from torchrl_cmdp.optim import CPOUpdater, FirstOrderUpdater, TrustRegionUpdater

__all__ = ["ALGORITHMS", "REWARD_ONLY", "make_policy_optimiser"]

ALGORITHMS = ("ipo-trpo", "ipo-ppo", "cpo", "p3o", "ppo-lag", "trpo", "ppo")
#: the algorithms that optimise the reward alone (their cost critic is never fitted)
REWARD_ONLY = ("trpo", "ppo")


def make_policy_optimiser(
    algorithm: str,
    actor,
    constraints: ConstraintSet,
    *,
    value,
    cost_value=None,
    gamma: float = 0.99,
    lmbda: float = 0.95,
    barrier_t: float = 100.0,
    alpha: float = 0.02,
    max_kl: float = 0.01,
    fvp_subsample: float = 1.0,
    cg_iters: int = 10,
    lr: float = 3e-4,
    epochs: int = 5,
    num_minibatches: int = 4,
    clip_epsilon: float = 0.2,
    multiplier_lr: float = 0.05,
    multiplier_optimizer: str = "sgd",
    initial_multiplier: float = 0.0,
    policy_costs: Mapping | None = None,
    terminal_cost: str = "none",
):
    """``(loss, updater)`` of ``algorithm`` (one of :data:`ALGORITHMS`) with its value estimator
    (GAE, ``lmbda``; the costs' ``terminal_cost``, "none" or "absorbing") made.

    Args:
        algorithm: the optimiser's name.
        actor: the stochastic policy (a torchrl ``ProbabilisticActor``).
        constraints: the constraint set; reward-only algorithms ignore it, and only the IPO
            losses take its policy constraints (their costs: ``policy_costs``).

    Keyword Args:
        value: the reward critic; ``cost_value``: the K-head cost critic (not for reward-only).
        gamma, lmbda: discount and GAE λ (for the reward and every cost).
        barrier_t, alpha: IPO's log-barrier t and adaptive-threshold margin α.
        max_kl, fvp_subsample, cg_iters: the trust-region step (TRPO, IPO-TRPO, CPO).
        lr, epochs, num_minibatches, clip_epsilon: the first-order step (PPO family).
        multiplier_lr, multiplier_optimizer, initial_multiplier: PPO-Lagrangian's dual step
            (:class:`PPOLagLoss`; ``"adam"`` with 0.035 and 0.001 is OmniSafe's PPOLag).
        policy_costs: ``{name: differentiable cost}`` of the set's policy constraints.

    Examples:
        >>> import torch
        >>> from torchrl.modules import MLP, ValueOperator
        >>> from torchrl_cmdp import ConstraintSet, ProbabilisticConstraint
        >>> from torchrl_cmdp.modules import MultiHeadCostValue, make_gaussian_actor
        >>> cs = ConstraintSet([ProbabilisticConstraint("velocity", 0.025)])
        >>> actor = make_gaussian_actor("observation", 4, 2, num_cells=[8])
        >>> value = ValueOperator(MLP(in_features=4, out_features=1, num_cells=[8]), ["observation"])
        >>> cost_value = MultiHeadCostValue(["observation"], 1, in_features=4, num_cells=[8])
        >>> loss, updater = make_policy_optimiser("cpo", actor, cs, value=value, cost_value=cost_value)
        >>> type(loss).__name__, type(updater).__name__
        ('CPOLoss', 'CPOUpdater')
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"'algorithm' must be one of {ALGORITHMS}, got {algorithm!r}.")
    reward_only = algorithm in REWARD_ONLY
    if not reward_only and cost_value is None:
        raise ValueError(f"'cost_value': {algorithm!r} needs a cost critic (K heads).")
    cs = ConstraintSet([], allow_empty=True) if reward_only else constraints
    common = dict(gamma=gamma, critic_network=value)
    if not reward_only:
        common["cost_critic_network"] = cost_value
    if not algorithm.startswith("ipo"):
        cs = cs.measured  # only the IPO losses bound a policy constraint
    ipo_costs = policy_costs if cs.policy else None
    first_order = dict(lr=lr, epochs=epochs, num_minibatches=num_minibatches)
    trust = dict(max_kl=max_kl, fvp_subsample=fvp_subsample, cg_iters=cg_iters)
    if algorithm in ("ipo-trpo", "trpo"):
        loss = IPOLoss(actor, cs, barrier_t=barrier_t, alpha=alpha, policy_costs=ipo_costs,
                       **common)  # fmt: skip
        updater = TrustRegionUpdater(loss, **trust)
    elif algorithm in ("ipo-ppo", "ppo"):
        loss = IPOLoss(actor, cs, barrier_t=barrier_t, alpha=alpha, policy_costs=ipo_costs,
                       clip_epsilon=clip_epsilon, **common)  # fmt: skip
        updater = FirstOrderUpdater(loss, **first_order)
    elif algorithm == "cpo":
        loss = CPOLoss(actor, cs, **common)
        updater = CPOUpdater(loss, **trust)
    elif algorithm == "p3o":
        loss = P3OLoss(actor, cs, clip_epsilon=clip_epsilon, **common)
        updater = FirstOrderUpdater(loss, **first_order)
    else:  # ppo-lag
        loss = PPOLagLoss(actor, cs, clip_epsilon=clip_epsilon, multiplier_lr=multiplier_lr,
                          multiplier_optimizer=multiplier_optimizer,
                          initial_multiplier=initial_multiplier, **common)  # fmt: skip
        updater = FirstOrderUpdater(loss, **first_order)
    loss.make_value_estimator(lmbda=lmbda, terminal_cost=terminal_cost)
    return loss, updater
