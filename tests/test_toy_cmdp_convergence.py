"""Every optimiser on a CMDP whose constrained optimum is known in closed form (tests/toy_cmdp.py).

Tolerances (stated): the constrained methods end with ‖μ − μ*‖ ≤ TOL_MU and wᵀμ ≤ D + TOL_C;
TOL_C covers the batch noise of J (std of the 1024-sample cost mean is 0.009) that every
method's feasibility decision sees. Reward-only TRPO/PPO converge to the unconstrained optimum
a_r and violate the constraint by > 0.5.
"""

import pytest
import torch
import toy_cmdp as toy

from torchrl_cmdp import ConstraintSet
from torchrl_cmdp.objectives import CPOLoss, IPOLoss, P3OLoss, PPOLagLoss
from torchrl_cmdp.optim import CPOUpdater, FirstOrderUpdater, TrustRegionUpdater

ITERS, N = 150, 1024


def _train(make, iters=ITERS):
    g = torch.Generator().manual_seed(0)
    actor = toy.make_actor()
    loss, updater = make(actor)
    for _ in range(iters):
        td = toy.sample_batch(actor, N, g, with_costs=loss.num_constraints > 0)
        updater.step(td)
        if isinstance(loss, PPOLagLoss):
            loss.update_multipliers(td)
    return toy.policy_mean(actor)


def _first_order(loss, lr=3e-3):
    return loss, FirstOrderUpdater(loss, lr=lr, epochs=5, num_minibatches=4)


CONSTRAINED = {
    "ipo-trpo": (
        lambda a: (
            loss := IPOLoss(a, toy.constraints(), gamma=toy.GAMMA),
            TrustRegionUpdater(loss, max_kl=0.02),
        ),
        0.08,
        0.03,
    ),
    "ipo-ppo": (
        lambda a: _first_order(IPOLoss(a, toy.constraints(), gamma=toy.GAMMA, clip_epsilon=0.2)),
        0.08,
        0.03,
    ),
    "cpo": (
        lambda a: (
            loss := CPOLoss(a, toy.constraints(), gamma=toy.GAMMA),
            CPOUpdater(loss, max_kl=0.02),
        ),
        0.08,
        0.03,
    ),
    "p3o": (lambda a: _first_order(P3OLoss(a, toy.constraints(), gamma=toy.GAMMA)), 0.08, 0.03),
    # The Lagrangian keeps a residual primal-dual oscillation of ~±0.06 around the optimum.
    "ppo-lag": (
        lambda a: _first_order(
            PPOLagLoss(a, toy.constraints(), gamma=toy.GAMMA, multiplier_lr=0.5, multiplier_kp=5.0)
        ),
        0.1,
        0.07,
    ),
}


@pytest.mark.parametrize("name", list(CONSTRAINED))
def test_constrained_methods_reach_the_closed_form_optimum(name):
    make, tol_mu, tol_c = CONSTRAINED[name]
    mu = _train(make)
    err = float((mu - toy.optimum()).norm())
    cost = float(mu @ toy.W)
    assert err <= tol_mu, (
        f"{name}: ‖μ − μ*‖ = {err:.3f} (μ = {mu.tolist()}, μ* = {toy.optimum().tolist()})"
    )
    assert cost <= toy.LIMIT + tol_c, f"{name}: E[c] = {cost:.3f} > D = {toy.LIMIT}"


@pytest.mark.parametrize("algo", ["trpo", "ppo"])
def test_reward_only_reaches_the_unconstrained_optimum_and_violates(algo):
    empty = ConstraintSet([], allow_empty=True)

    def make(a):
        if algo == "trpo":
            loss = IPOLoss(a, empty, gamma=toy.GAMMA)
            return loss, TrustRegionUpdater(loss, max_kl=0.02)
        return _first_order(IPOLoss(a, empty, gamma=toy.GAMMA, clip_epsilon=0.2), lr=1e-2)

    mu = _train(make, iters=80)
    assert float((mu - toy.A_R).norm()) <= 0.05
    assert float(mu @ toy.W) > toy.LIMIT + 0.5
