"""IPO / P3O / PPO-Lag / CPO loss modules: gradients vs finite differences, hand values, errors."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_cmdp import (
    AverageConstraint,
    ConstraintSet,
    PolicyConstraint,
    ProbabilisticConstraint,
    SymmetryCost,
)
from torchrl_cmdp.modules import MultiHeadCostValue, make_gaussian_actor
from torchrl_cmdp.objectives import (
    CPOLoss,
    IPOLoss,
    P3OLoss,
    PPOLagLoss,
    ValueAndCostCriticLoss,
    extended_log,
)
from torchrl_cmdp.optim import flat_grad, flat_params, set_flat_params_
from torchrl_cmdp.thresholds import AdaptiveThreshold

CS = ConstraintSet([ProbabilisticConstraint("p", 0.1), AverageConstraint("a", 0.5, unit="m/s")])
GAMMA = 0.9


def _batch(actor, n=64, seed=0, cost_scale=1.0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        td = actor(
            TensorDict({"observation": torch.randn(n, 3, generator=g, dtype=torch.float64)}, [n])
        )
    td["advantage"] = torch.randn(n, 1, generator=g, dtype=torch.float64)
    td["cost_advantage"] = torch.randn(n, 2, generator=g, dtype=torch.float64)
    td["next", "cost"] = torch.rand(n, 2, generator=g, dtype=torch.float64) * cost_scale
    return td


@pytest.fixture
def actor():
    torch.manual_seed(0)
    return make_gaussian_actor(["observation"], 3, 2, num_cells=[8]).double()


def test_adaptive_threshold_hand_values():
    th = AdaptiveThreshold(torch.tensor([2.5, 20.0, -7.0]), alpha=0.02)
    J = torch.tensor([10.0, 1.0, -6.0])
    # infeasible -> J + α|d|; feasible -> d; negative limit uses |d| so the margin is positive
    torch.testing.assert_close(th(J), torch.tensor([10.05, 20.0, -6.0 + 0.14]))
    torch.testing.assert_close(
        AdaptiveThreshold(torch.tensor([2.5]), enabled=False)(torch.tensor([9.0])),
        torch.tensor([2.5]),
    )
    with pytest.raises(ValueError, match="K mismatch"):
        th(torch.zeros(2))
    with pytest.raises(ValueError, match="alpha"):
        AdaptiveThreshold(torch.tensor([1.0]), alpha=-1)


def test_adaptive_threshold_edges_batched_returns_and_bad_limits():
    assert AdaptiveThreshold(torch.tensor([1.0])).alpha == 0.02  # the paper's α by default
    th = AdaptiveThreshold(torch.tensor([2.5, -7.0]), alpha=0.0)  # α = 0 allowed: max(d, J)
    torch.testing.assert_close(th(torch.tensor([3.0, -8.0])), torch.tensor([3.0, -7.0]))
    # a batch of cost returns [B, K] (one per sample of a batch) is thresholded row by row
    batched = AdaptiveThreshold(torch.tensor([1.0, 2.0]), alpha=0.5)(torch.tensor([[0.0, 5.0]] * 3))
    torch.testing.assert_close(batched, torch.tensor([[1.0, 6.0]] * 3))
    with pytest.raises(ValueError, match=r"K mismatch .* \(3,\) for 2 limits"):
        th(torch.zeros(3))
    with pytest.raises(ValueError, match=r"'limits' must have shape \[K\], got \(1, 2\)"):
        AdaptiveThreshold(torch.ones(1, 2))
    with pytest.raises(ValueError, match="^AdaptiveThreshold: 'limits' must be finite.$"):
        AdaptiveThreshold(torch.tensor([1.0, float("nan")]))
    # stored as float32 whatever it was given in (a float64 config list or tensor)
    assert AdaptiveThreshold(torch.tensor([1.0], dtype=torch.float64)).limits.dtype == torch.float32


def test_ipo_objective_hand_value_at_old_policy(actor):
    td = _batch(actor)
    td["cost_advantage"] = td["cost_advantage"] - td["cost_advantage"].mean(0) + 0.001
    loss = IPOLoss(actor, CS, gamma=GAMMA, barrier_t=100.0)
    out = loss(td)
    J = td["next", "cost"].mean(0) / (1 - GAMMA)
    d = CS.discounted_limits(GAMMA).double()
    d_i = torch.maximum(d, J + 0.02 * d.abs())
    # ratio = 1: surrogate reward = mean of standardised advantage = 0; Ĵ = J + mean(A_C)/(1-γ)
    J_hat = J + td["cost_advantage"].mean(0) / (1 - GAMMA)
    torch.testing.assert_close(out["surrogate_cost"].double(), J_hat, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out["threshold"].double(), d_i, atol=1e-5, rtol=1e-5)
    expected = -(torch.log(d_i - J_hat) / 100).sum()
    torch.testing.assert_close(out["loss_objective"].double(), expected, atol=1e-6, rtol=1e-6)
    assert out["kl"].abs() < 1e-10


@pytest.mark.parametrize("clip", [None, 0.2])
def test_ipo_gradient_equals_finite_differences(actor, clip):
    td = _batch(actor)
    # zero-mean cost advantages keep every barrier argument positive around θ_i
    td["cost_advantage"] = td["cost_advantage"] - td["cost_advantage"].mean(0)
    # a wide adaptive margin keeps the barrier on its log branch at the perturbed θ
    loss = IPOLoss(actor, CS, gamma=GAMMA, clip_epsilon=clip, alpha=0.5)
    loss.begin_update(td)
    params = [p for p in actor.parameters()]
    theta = flat_params(params)
    # move off θ_i so the ratio (and the clipping) is non-trivial
    set_flat_params_(
        params,
        theta
        + 0.05
        * torch.randn(theta.shape, generator=torch.Generator().manual_seed(1), dtype=theta.dtype),
    )
    theta = flat_params(params)
    grad = flat_grad(loss(td)["loss_objective"], params)
    eps = 1e-6
    fd = torch.zeros_like(theta)
    for i in range(theta.numel()):
        for sgn in (1, -1):
            e = theta.clone()
            e[i] += sgn * eps
            set_flat_params_(params, e)
            with torch.no_grad():
                fd[i] += sgn * loss(td)["loss_objective"] / (2 * eps)
    set_flat_params_(params, theta)
    assert loss(td)["barrier_arg"].min() > 0
    torch.testing.assert_close(grad, fd, atol=1e-6, rtol=1e-4)


def test_ipo_no_nan_when_barrier_argument_is_not_positive(actor):
    # Fixed thresholds and costs far above the limits: every d − Ĵ < 0.
    td = _batch(actor, cost_scale=10.0)
    loss = IPOLoss(actor, CS, gamma=GAMMA, adaptive=False)
    out = loss(td)
    assert (out["barrier_arg"] < 0).all()
    assert torch.isfinite(out["loss_objective"]) and out["barrier_violated"] == 2
    grad = flat_grad(out["loss_objective"], list(actor.parameters()))
    assert torch.isfinite(grad).all() and grad.norm() > 0
    # The recovery direction descends the violated costs: a small step along −grad lowers Ĵ.
    params = list(actor.parameters())
    set_flat_params_(params, flat_params(params) - 1e-3 * grad)
    assert (loss(td)["surrogate_cost"] < out["surrogate_cost"]).all()
    # extended_log: log above ε, linear (C¹) below
    x = torch.tensor([2.0, 1e-3, 0.0, -1.0], dtype=torch.float64)
    torch.testing.assert_close(extended_log(x, 1e-3)[:2], torch.log(x[:2]))
    torch.testing.assert_close(
        extended_log(x, 1e-3)[2:],
        torch.log(torch.tensor(1e-3, dtype=torch.float64)) + (x[2:] - 1e-3) / 1e-3,
    )


def test_reward_only_ipo_is_the_trpo_surrogate(actor):
    td = _batch(actor)
    loss = IPOLoss(
        actor, ConstraintSet([], allow_empty=True), gamma=GAMMA, normalize_advantage=False
    )
    params = list(actor.parameters())
    set_flat_params_(params, flat_params(params) + 0.1)
    out = loss(td)
    logp = actor.get_dist(td.select("observation")).log_prob(td["action"])
    ref = (torch.exp(logp - td["action_log_prob"]) * td["advantage"][:, 0]).mean()
    torch.testing.assert_close(out["loss_objective"], -ref)
    assert out["barrier_arg"].numel() == 0


def test_p3o_penalty_hand_value_and_pplag_multipliers(actor):
    td = _batch(actor)
    loss = P3OLoss(actor, CS, gamma=GAMMA, kappa=[20.0, 5.0])
    out = loss(td)
    # at ρ = 1: penalty_k = κ_k ReLU(mean A_C,k + mean c_k − D_k)
    arg = td["cost_advantage"].mean(0) + td["next", "cost"].mean(0) - CS.limits.double()
    torch.testing.assert_close(out["penalty_arg"].double(), arg, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(
        out["penalty"].double(),
        (torch.tensor([20.0, 5.0]).double() * arg.clamp_min(0)).sum(),
        atol=1e-4,
        rtol=1e-5,
    )

    lag = PPOLagLoss(actor, CS, gamma=GAMMA, multiplier_lr=0.5)
    gap = td["next", "cost"].mean(0) - CS.limits.double()
    lam = lag.update_multipliers(td)
    torch.testing.assert_close(lam.double(), (0.5 * gap).clamp_min(0), atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="kappa"):
        P3OLoss(actor, CS, kappa=[1.0, 2.0, 3.0])


def _batch_with_ratios(actor, ratio, adv, cadv, cost):
    """4 states whose likelihood ratios π_θ/π_i are exactly ``ratio`` (old log-probs shifted)."""
    g = torch.Generator().manual_seed(4)
    with torch.no_grad():
        td = actor(TensorDict({"observation": torch.randn(4, 3, generator=g).double()}, [4]))
        logp = actor.get_dist(td.select("observation")).log_prob(td["action"])
    d = torch.float64
    td["action_log_prob"] = logp - torch.tensor(ratio, dtype=d).log()
    td["advantage"] = torch.tensor(adv, dtype=d)[:, None]
    td["cost_advantage"] = torch.tensor(cadv, dtype=d)
    td["next", "cost"] = torch.tensor(cost, dtype=d).expand(4, 2).clone()
    return td


# ρ = (0.5, 0.9, 1.1, 1.5) with ε = 0.2: the first and last samples sit outside the clip range on
# either side. Reward surrogate by hand: min(ρA, clip(ρ)A) = (0.5, −0.9, −1.1, 1.2) → mean −0.075.
# Cost surrogates max(ρA_C, clip(ρ)A_C): column 0 (0.8, 0.9, −1.1, −1.2) → −0.15; column 1
# (−0.1, 0.045, 0.22, 0) → 0.04125.
RATIO, ADV = [0.5, 0.9, 1.1, 1.5], [1.0, -1.0, -1.0, 1.0]
CADV = [[1.0, -0.2], [1.0, 0.05], [-1.0, 0.2], [-1.0, 0.0]]


# Advantages of unequal size (with |A| = 1, ρ·A and ρ/A coincide): min(ρA, clip(ρ)A) =
# (min(1, 1.6), −0.9, −0.55, min(0.75, 0.6)) → mean 0.0375.
ADV_UNEVEN = [2.0, -1.0, -0.5, 0.5]


def test_clipped_ipo_hand_values_away_from_ratio_one(actor):
    td = _batch_with_ratios(actor, RATIO, ADV_UNEVEN, CADV, [0.05, 0.3])
    loss = IPOLoss(actor, CS, gamma=GAMMA, clip_epsilon=0.2, normalize_advantage=False)
    out = loss(td)
    assert float(out["surrogate_reward"]) == pytest.approx(0.0375)
    # Ĵ = E[c]/(1−γ) + pessimistic term/(1−γ) = (0.5 − 1.5, 3.0 + 0.4125); d_i = (1.0, 5.0)
    torch.testing.assert_close(out["surrogate_cost"], torch.tensor([-1.0, 3.4125]).double())
    torch.testing.assert_close(out["barrier_arg"], torch.tensor([2.0, 1.5875]).double())
    expected = -(0.0375 + (torch.tensor([2.0, 1.5875]).double().log() / 100).sum())
    torch.testing.assert_close(out["loss_objective"], expected)
    assert float(out["clip_fraction"]) == 0.5


def test_p3o_and_pid_lagrangian_hand_values_away_from_ratio_one(actor):
    # per-step costs (0.05, 0.7) against D = (0.1, 0.5): the second is violated by 0.2
    td = _batch_with_ratios(actor, RATIO, ADV, CADV, [0.05, 0.7])
    p3o = P3OLoss(actor, CS, gamma=GAMMA, kappa=[20.0, 5.0], normalize_advantage=False)
    out = p3o(td)
    # penalty argument = pessimistic term + E[c] − D = (−0.15 − 0.05, 0.04125 + 0.2)
    torch.testing.assert_close(out["penalty_arg"], torch.tensor([-0.2, 0.24125]).double())
    assert float(out["loss_objective"].detach()) == pytest.approx(0.075 + 5 * 0.24125)

    lag = PPOLagLoss(actor, CS, gamma=GAMMA, multiplier_lr=0.5, multiplier_kp=2.0,
                     normalize_advantage=False)  # fmt: skip
    # gap (−0.05, 0.2): integral max(0, 0.5·gap) = (0, 0.1); λ = max(0, I + 2·gap) = (0, 0.5)
    torch.testing.assert_close(lag.update_multipliers(td), torch.tensor([0.0, 0.5]))
    # Lagrangian advantage (A − 0.5·A_C1)/1.5 = (1.1, −1.025, −1.1, 1)/1.5; clipped surrogate by
    # hand: (0.36667, −0.615, −0.80667, 0.8) → mean −0.06375
    assert float(lag(td)["loss_objective"].detach()) == pytest.approx(0.06375)
    # the integral accumulates, the proportional term does not: I = (0, 0.2), λ = (0, 0.6)
    torch.testing.assert_close(lag.update_multipliers(td), torch.tensor([0.0, 0.6]))


def test_adam_dual_step_matches_torch_adam_on_the_dual_loss(actor):
    """Reference: torch.optim.Adam on a parameter I with loss −I·gap, clamped at 0 after each
    step (OmniSafe's Lagrange), over gaps that change sign and drive one multiplier to the clamp."""
    K = len(CS)
    lag = PPOLagLoss(actor, CS, gamma=GAMMA, multiplier_lr=0.035, multiplier_optimizer="adam",
                     initial_multiplier=[0.001, 0.05])  # fmt: skip
    ref = torch.nn.Parameter(torch.tensor([0.001, 0.05]))
    opt = torch.optim.Adam([ref], lr=0.035)
    limits = torch.tensor([0.1, 0.5])
    for i, rates in enumerate([(0.3, 0.6), (0.2, 0.4), (0.05, 0.1), (0.0, 0.1), (0.4, 0.45)] * 2):
        cost = torch.tensor(rates).expand(16, K).double()
        td = TensorDict({("next", "cost"): cost}, [16])
        lam = lag.update_multipliers(td)
        opt.zero_grad()
        gap = torch.tensor(rates) - limits  # (1−γ)(J − d) = E[c] − D
        (-(ref * gap).sum()).backward()
        opt.step()
        with torch.no_grad():
            ref.clamp_(min=0.0)
        torch.testing.assert_close(lam, ref.detach(), msg=f"step {i}")
    assert float(lag.multipliers.min()) == 0.0  # the projection was exercised
    # the moments are state: a fresh loss loading the state dict takes the identical next step
    twin = PPOLagLoss(actor, CS, gamma=GAMMA, multiplier_lr=0.035, multiplier_optimizer="adam")
    twin.load_state_dict(lag.state_dict())
    td = TensorDict({("next", "cost"): torch.full((16, K), 0.3).double()}, [16])
    torch.testing.assert_close(twin.update_multipliers(td), lag.update_multipliers(td))
    with pytest.raises(ValueError, match=r"^PPOLagLoss: 'multiplier_optimizer' must be one of"):
        PPOLagLoss(actor, CS, multiplier_optimizer="rmsprop")


def test_cpo_surrogates_have_gradients(actor):
    td = _batch(actor)
    out = CPOLoss(actor, CS, gamma=GAMMA)(td)
    assert out["surrogate_cost"].requires_grad and out["surrogate_cost"].shape == (2,)
    J = td["next", "cost"].mean(0) / (1 - GAMMA)
    torch.testing.assert_close(
        out["constraint_gap"].double(),
        J - CS.discounted_limits(GAMMA).double(),
        atol=1e-5,
        rtol=1e-5,
    )


def test_symmetry_cost_is_zero_for_a_symmetric_policy_and_differentiable():
    torch.manual_seed(0)
    actor = make_gaussian_actor(["observation"], 2, 2, num_cells=[], init_std=0.3)

    def mirror_state(td):
        td["observation"] = -td["observation"]
        return td

    sym = SymmetryCost(mirror_state, lambda a: -a)
    td = TensorDict({"observation": torch.randn(32, 2)}, [32])
    lin = actor.module[0].module.module.mean[0]
    with torch.no_grad():
        lin.bias.zero_()  # μ(s) = Ws is odd: μ(s) = −μ(−s) -> symmetric under (Ψ_s, Ψ_a) = (−s, −a)
    assert sym(actor, td).item() < 1e-6
    with torch.no_grad():
        lin.bias.fill_(0.25)  # now ‖μ(s) − Ψ_a(μ(Ψ_s s))‖₁ = ‖2b‖₁ = 1.0
    c = sym(actor, td)
    torch.testing.assert_close(c, torch.tensor(1.0))
    c.backward()
    assert lin.bias.grad.abs().sum() > 0
    # inside IPO a policy constraint is an extra barrier, reported separately
    with torch.no_grad():
        td = actor(td)
    td["advantage"] = torch.randn(32, 1)
    cs = ConstraintSet([PolicyConstraint("symmetry", 0.1, unit="rad")])
    loss = IPOLoss(actor, cs, gamma=GAMMA, policy_costs={"symmetry": sym})
    assert loss.num_constraints == 0 and loss.num_barriers == 1
    loss.begin_update(td)
    out = loss(td)
    torch.testing.assert_close(out["policy_threshold"], torch.tensor([1.0 + 0.02 * 0.1]))
    torch.testing.assert_close(out["policy_cost"], torch.tensor([1.0]))
    # the barrier is log(D^i − g)/t on top of the (empty) return-based part
    expected = torch.log(torch.tensor(0.002)) / 100.0
    torch.testing.assert_close(out["barrier"], expected)
    torch.testing.assert_close(loss.feasibility(td, out), torch.tensor([0.002]))
    # fixed thresholds (adaptive=False) hold for the policy barrier too: D, not the cost
    fixed = IPOLoss(actor, cs, gamma=GAMMA, policy_costs={"symmetry": sym}, adaptive=False)
    fixed.begin_update(td)
    torch.testing.assert_close(fixed(td)["policy_threshold"], torch.tensor([0.1]))


def test_policy_constraints_need_their_costs_and_an_ipo_loss():
    actor = make_gaussian_actor(["observation"], 2, 2, num_cells=[8])
    cs = ConstraintSet([AverageConstraint("c", 0.5), PolicyConstraint("symmetry", 0.1)])
    with pytest.raises(
        ValueError, match=r"one cost per policy constraint \['symmetry'\].*missing \['symmetry'\]"
    ):
        IPOLoss(actor, cs)
    with pytest.raises(ValueError, match=r"unknown \['gait'\]"):
        IPOLoss(actor, cs, policy_costs={"symmetry": lambda a, td: 0, "gait": lambda a, td: 0})
    with pytest.raises(
        ValueError, match=r"CPOLoss: policy constraints \['symmetry'\] are not supported"
    ):
        CPOLoss(actor, cs)
    assert CPOLoss(actor, cs.measured).num_constraints == 1
    with pytest.raises(ValueError, match="PolicyConstraint 'symmetry': field 'limit' must be > 0"):
        PolicyConstraint("symmetry", 0.0)
    assert ConstraintSet.from_dict(cs.to_dict()) == cs


def test_critic_loss_one_step_reduces_both_and_checks_k():
    torch.manual_seed(0)
    from torchrl.modules import MLP, ValueOperator

    value = ValueOperator(
        MLP(in_features=3, out_features=1, num_cells=[16]), in_keys=["observation"]
    )
    cost_value = MultiHeadCostValue(["observation"], 2, in_features=3, num_cells=[16])
    td = TensorDict(
        {
            "observation": torch.randn(128, 3),
            "value_target": torch.randn(128, 1),
            "cost_value_target": torch.randn(128, 2) * torch.tensor([0.01, 10.0]),
        },
        [128],
    )
    loss = ValueAndCostCriticLoss(value, cost_value)
    assert loss.in_keys == ["observation", "value_target", "cost_value_target"]
    # what it reads is all it needs: the loss on the selected entries is the loss on all
    noisy = td.update({"unused": torch.randn(128, 5)})
    torch.testing.assert_close(loss(noisy.select(*loss.in_keys)), loss(noisy))
    opt = torch.optim.Adam(list(value.parameters()) + list(cost_value.parameters()), lr=1e-2)
    first = loss(td)
    for _ in range(50):
        out = loss(td)
        opt.zero_grad()
        loss.total(out).backward()
        opt.step()
    last = loss(td)
    assert (
        last["loss_value"] < first["loss_value"]
        and last["loss_cost_value"] < first["loss_cost_value"]
    )
    td["cost_value_target"] = torch.randn(128, 3)
    with pytest.raises(ValueError, match="K mismatch"):
        loss(td)


def test_bad_inputs_name_the_field(actor):
    td = _batch(actor)
    with pytest.raises(KeyError, match="cost_advantage"):
        IPOLoss(actor, CS, gamma=GAMMA)(td.exclude("cost_advantage"))
    bad = td.clone()
    bad["cost_advantage"] = torch.randn(64, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="K mismatch.*cost_advantage"):
        IPOLoss(actor, CS, gamma=GAMMA)(bad)
    bad = td.clone()
    bad["next", "cost"][0, 0] = float("nan")
    with pytest.raises(ValueError, match="'cost' contains NaN"):
        IPOLoss(actor, CS, gamma=GAMMA)(bad)
    with pytest.raises(ValueError, match="K mismatch.*3 heads"):
        IPOLoss(
            actor, CS, cost_critic_network=MultiHeadCostValue(["observation"], 3, in_features=3)
        )
    with pytest.raises(ValueError, match="barrier_t"):
        IPOLoss(actor, CS, barrier_t=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="gamma"):
        IPOLoss(actor, CS, gamma=1.0)


def test_set_keys_routes_inputs_and_value_estimators_write_both_advantages(actor):
    from torchrl.modules import MLP, ValueOperator

    td = _batch(actor)
    td["my_cost_adv"] = td.pop("cost_advantage")
    loss = IPOLoss(actor, CS, gamma=GAMMA)
    with pytest.raises(KeyError, match="cost_advantage"):
        loss(td)
    loss.set_keys(cost_advantage="my_cost_adv")
    assert torch.isfinite(loss(td)["loss_objective"])

    # make_value_estimator: GAE for the reward and MultiCostGAE for the K costs, on [B, T] data
    value = ValueOperator(
        MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation"]
    ).double()
    critic = MultiHeadCostValue(["observation"], 2, in_features=3, num_cells=[8]).double()
    loss = IPOLoss(actor, CS, gamma=GAMMA, critic_network=value, cost_critic_network=critic)
    loss.make_value_estimator(lmbda=0.9)
    seq = _batch(actor, n=10).exclude("advantage", "cost_advantage").unsqueeze(0)
    seq["next", "observation"] = torch.randn(1, 10, 3, dtype=torch.float64)
    seq["next", "reward"] = torch.randn(1, 10, 1, dtype=torch.float64)
    seq["next", "done"] = torch.zeros(1, 10, 1, dtype=torch.bool)
    seq["next", "terminated"] = torch.zeros(1, 10, 1, dtype=torch.bool)
    loss.estimate_advantages(seq)
    assert seq["advantage"].shape == (1, 10, 1) and seq["cost_advantage"].shape == (1, 10, 2)
    # "center": each cost advantage has zero mean over the batch
    torch.testing.assert_close(
        seq["cost_advantage"].mean((0, 1)), torch.zeros(2, dtype=torch.float64), atol=1e-9, rtol=0
    )


def test_critic_loss_finite_on_a_single_row_and_set_keys_keeps_estimator_settings(actor):
    critic = MultiHeadCostValue(["observation"], 2, in_features=3, num_cells=[8])
    td = TensorDict({"observation": torch.randn(1, 3), "cost_value_target": torch.randn(1, 2)}, [1])
    out = ValueAndCostCriticLoss(None, critic)(td)
    assert torch.isfinite(out["loss_cost_value"])
    loss = IPOLoss(actor, CS, gamma=GAMMA)
    loss.make_value_estimator(lmbda=0.97, cost_normalization="none")
    loss.set_keys(sample_log_prob="old_log_prob")
    assert float(loss._value_estimator.lmbda) == pytest.approx(0.97)
    assert loss._cost_value_estimator.normalization == "none"
    from torchrl.objectives.utils import ValueEstimators

    with pytest.raises(ValueError, match="only GAE"):
        loss.make_value_estimator(ValueEstimators.TD0)
