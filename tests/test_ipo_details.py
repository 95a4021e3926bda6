"""IPOLoss, SymmetryCost, extended_log and adaptive_threshold behaviour that the mutation run
(``make mutation``, ``benchmarks/results/mutation/``) found untested: float64 precision of the
barrier and thresholds, the frozen policy thresholds of an update, several policy constraints,
the entropy term and diagnostics against closed forms, SymmetryCost's subsampling and batch
shapes, and the argument checks' messages."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor

from torchrl_cmdp import AverageConstraint, ConstraintSet, PolicyConstraint, SymmetryCost
from torchrl_cmdp.modules import make_gaussian_actor
from torchrl_cmdp.objectives import IPOLoss, extended_log
from torchrl_cmdp.thresholds import AdaptiveThreshold, adaptive_threshold

F64 = torch.float64


@pytest.fixture
def actor():
    torch.manual_seed(0)
    return make_gaussian_actor(["observation"], 3, 2, num_cells=[8], init_std=0.4).double()


def _batch(actor, n=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        td = actor(TensorDict({"observation": torch.randn(n, 3, generator=g, dtype=F64)}, [n]))
    td["advantage"] = torch.randn(n, 1, generator=g, dtype=F64)
    td["cost_advantage"] = torch.randn(n, 1, generator=g, dtype=F64)
    td["next", "cost"] = torch.full((n, 1), 0.2, dtype=F64)
    return td


# ---------------------------------------------------------------- precision of the barrier math
def test_extended_log_is_float64_exact_on_both_branches():
    x = torch.tensor([2e-3, 5e-4, -1.0], dtype=F64)
    out = extended_log(x, 1e-3)
    expected = torch.tensor(
        [
            math.log(2e-3),
            math.log(1e-3) + (5e-4 - 1e-3) / 1e-3,
            math.log(1e-3) + (-1 - 1e-3) / 1e-3,
        ],
        dtype=F64,
    )
    assert out.dtype == F64
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-14)  # ε rounded to float32: ~5e-8


def test_adaptive_threshold_function_by_hand_in_float64():
    j = torch.tensor(0.3, dtype=F64)
    assert adaptive_threshold(0.1, j, 0.02).item() == 0.3 + 0.02 * 0.1  # enabled by default
    assert adaptive_threshold(0.1, torch.tensor(0.0, dtype=F64), 0.02).item() == 0.1  # not 0.1f
    # a negative limit: the margin is α|d| > 0
    assert adaptive_threshold(-0.07, torch.tensor(-0.2, dtype=F64), 0.02).item() == -0.07
    low = adaptive_threshold(-0.07, torch.tensor(-0.06, dtype=F64), 0.02).item()
    assert low == -0.06 + 0.02 * 0.07
    lim = torch.tensor([0.5, -2.0], dtype=F64)
    cost = torch.tensor([[0.7, -3.0], [0.1, -1.0]], dtype=F64)
    torch.testing.assert_close(
        adaptive_threshold(lim, cost, 0.1),
        torch.tensor([[0.75, -2.0], [0.5, -0.8]], dtype=F64),
        rtol=0,
        atol=1e-15,
    )
    off = adaptive_threshold(0.1, cost, 0.02, enabled=False)
    assert off.shape == cost.shape and (off == 0.1).all()


def test_adaptive_threshold_module_computes_the_margin_in_the_returns_dtype():
    limits = torch.tensor([0.1, -0.07])  # float32 buffer, float64 returns
    th = AdaptiveThreshold(limits, alpha=0.02)
    J = torch.tensor([0.3, -0.01], dtype=F64)
    lim64 = limits.double()
    expected = torch.maximum(lim64, J + 0.02 * lim64.abs())
    out = th(J)
    assert out.dtype == F64
    assert torch.equal(out, expected)  # a float32 margin differs by ~1e-10


# ---------------------------------------------------------------- argument checks
@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"barrier_t": 0.0}, r"'barrier_t' must be > 0, got \[0.0\]"),
        ({"barrier_t": -5.0}, r"'barrier_t' must be > 0"),
        ({"clip_epsilon": 0.0}, r"'clip_epsilon' must lie in \(0, 1\), got 0.0"),
        ({"clip_epsilon": 1.0}, r"'clip_epsilon' must lie in \(0, 1\), got 1.0"),
        ({"clip_epsilon": 1.5}, r"'clip_epsilon' must lie in \(0, 1\)"),
    ],
)
def test_bad_barrier_and_clip_arguments_name_the_argument(actor, kw, match):
    cs = ConstraintSet([AverageConstraint("c", 0.5)])
    with pytest.raises(ValueError, match=match):
        IPOLoss(actor, cs, **kw)


def test_small_positive_barrier_t_and_clip_are_accepted(actor):
    cs = ConstraintSet([AverageConstraint("c", 0.5)])
    loss = IPOLoss(actor, cs, barrier_t=0.5, clip_epsilon=0.999)
    assert loss.barrier_t.tolist() == [0.5] and loss.policy_t == 0.5


# ---------------------------------------------------------------- entropy and diagnostics
def test_entropy_term_and_diagnostics_match_closed_forms(actor):
    cs = ConstraintSet([AverageConstraint("c", 0.5)])
    td = _batch(actor)
    scale = td["scale"]
    # a diagonal Gaussian's entropy: Σ_i ½ log(2πe σ_i²), averaged over the batch
    entropy = (0.5 * torch.log(2 * math.pi * math.e * scale**2)).sum(-1).mean()
    plain = IPOLoss(actor, cs, gamma=0.9)(td)
    assert "loss_entropy" not in plain.keys()  # entropy_coef defaults to 0
    assert "clip_fraction" not in plain.keys()  # the TRPO form has no clipping
    torch.testing.assert_close(plain["entropy"], entropy)
    torch.testing.assert_close(plain["cost_return"], torch.tensor([0.2 / 0.1]))  # float32 J
    assert float(plain["kl"]) == pytest.approx(0.0, abs=1e-12)  # at the behaviour policy
    bonus = IPOLoss(actor, cs, gamma=0.9, entropy_coef=0.05)(td)
    torch.testing.assert_close(bonus["loss_entropy"], -0.05 * entropy)
    assert bonus["loss_entropy"].requires_grad


def test_thresholds_method_gives_the_iterations_adaptive_thresholds(actor):
    cs = ConstraintSet([AverageConstraint("a", 0.1), AverageConstraint("b", 0.5)])
    td = _batch(actor)
    td["cost_advantage"] = torch.zeros(8, 2, dtype=F64)
    td["next", "cost"] = torch.tensor([0.3, 0.2], dtype=F64).expand(8, 2).clone()
    loss = IPOLoss(actor, cs, gamma=0.9, alpha=0.02)
    # J = E[c]/(1−γ) = (3, 2); d = D/(1−γ) = (1, 5): the first is infeasible → J + α|d|
    torch.testing.assert_close(
        loss.thresholds(td).double(), torch.tensor([3.0 + 0.02, 5.0], dtype=F64)
    )


def test_no_policy_constraints_give_empty_policy_terms(actor):
    loss = IPOLoss(actor, ConstraintSet([AverageConstraint("c", 0.5)]))
    td = _batch(actor)
    assert loss.policy_cost_values(td).shape == (0,)
    assert loss.policy_thresholds(torch.zeros(0)).shape == (0,)
    assert loss.num_barriers == 1


# ---------------------------------------------------------------- policy constraints
def _param_costs(actor):
    """Two policy costs of θ alone: Σw² of the first layer and of the output layer (≥ 0)."""
    layers = [m for m in actor.modules() if isinstance(m, nn.Linear)]
    return {
        "first": lambda a, td: (layers[0].weight ** 2).sum(),
        "last": lambda a, td: (layers[-1].weight ** 2).sum(),
    }, layers


def test_policy_thresholds_are_frozen_at_begin_update_for_several_constraints(actor):
    costs, layers = _param_costs(actor)
    with torch.no_grad():
        g0 = torch.stack([c(actor, None) for c in costs.values()])
    # limits at half the current costs: both are infeasible, thresholds g0 + α|D|
    D = [float(g0[0]) / 2, float(g0[1]) / 2]
    cs = ConstraintSet([AverageConstraint("c", 0.5), PolicyConstraint("first", D[0]),
                        PolicyConstraint("last", D[1])])  # fmt: skip
    loss = IPOLoss(actor, cs, gamma=0.9, policy_costs=costs)
    assert loss.num_barriers == 3
    td = _batch(actor)
    td["cost_advantage"].zero_()  # the return-based barrier stays at d − J = 5 − 2
    loss.begin_update(td)
    frozen = g0 + 0.02 * torch.tensor(D, dtype=F64)
    with torch.no_grad():  # a candidate of the line search: the output layer's weights grow
        layers[-1].weight.mul_(1.5)
    out = loss(td)
    g1 = torch.stack([g0[0], (layers[-1].weight ** 2).sum().detach()])
    torch.testing.assert_close(out["policy_threshold"], frozen)  # not moved with the candidate
    torch.testing.assert_close(out["policy_cost"], g1)
    torch.testing.assert_close(out["policy_barrier_arg"], frozen - g1)
    # the first barrier keeps its margin, the second is crossed: counted and reported infeasible
    assert out["policy_barrier_arg"][0] > 0 > out["policy_barrier_arg"][1]
    assert int(out["barrier_violated"]) == 1
    assert loss.feasibility(td, out).tolist() == pytest.approx(
        [float(out["barrier_arg"][0]), *(frozen - g1).tolist()]
    )
    # without begin_update the thresholds follow the candidate (g1 + α|D|): the frozen ones differ
    fresh = IPOLoss(actor, cs, gamma=0.9, policy_costs=costs)(_batch(actor))
    torch.testing.assert_close(fresh["policy_threshold"], g1 + 0.02 * torch.tensor(D, dtype=F64))


# ---------------------------------------------------------------- SymmetryCost
def _doubling_cost(**kw):
    """Identity state mirror, a ↦ −a: the cost is E‖μ(s) + μ(s)‖₁ = 2·E‖μ(s)‖₁."""
    return SymmetryCost(lambda td: td, lambda a: -a, **kw)


def _mean_l1(actor, td):
    with torch.no_grad():
        return 2 * actor.get_dist(td.select("observation")).base_dist.loc.abs().sum(-1).mean()


def test_symmetry_cost_subsamples_an_even_stride(actor):
    obs = torch.randn(10, 3, dtype=F64)
    td = TensorDict({"observation": obs}, [10])
    full = _doubling_cost()(actor, td)
    torch.testing.assert_close(full, _mean_l1(actor, td))
    # 10 states, at most 3: stride ⌈10/3⌉ = 4 → states 0, 4, 8
    sub = _doubling_cost(max_samples=3)(actor, td)
    torch.testing.assert_close(sub, _mean_l1(actor, td[torch.tensor([0, 4, 8])]))
    assert not torch.allclose(sub, full)
    one = _doubling_cost(max_samples=1)(actor, td)  # one state: the first
    torch.testing.assert_close(one, _mean_l1(actor, td[:1]))
    # a [2, 5] batch: the stride runs over the flattened states, the mean over all of them
    td2 = td.reshape(2, 5)
    torch.testing.assert_close(_doubling_cost()(actor, td2), full)
    torch.testing.assert_close(_doubling_cost(max_samples=3)(actor, td2), sub)
    with pytest.raises(ValueError, match="'max_samples' must be ≥ 1, got 0"):
        SymmetryCost(lambda td: td, lambda a: a, max_samples=0)


def test_symmetry_cost_reads_the_mean_of_a_plain_normal():
    torch.manual_seed(1)
    net = nn.Linear(2, 4)

    def loc_scale(x):
        out = net(x)
        return out[..., :2], out[..., 2:].exp()

    module = TensorDictModule(loc_scale, in_keys=["observation"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"],
                               distribution_class=torch.distributions.Normal)  # fmt: skip
    td = TensorDict({"observation": torch.randn(6, 2)}, [6])
    assert not hasattr(actor.get_dist(td), "base_dist")
    with torch.no_grad():
        loc = net(td["observation"])[..., :2]
    torch.testing.assert_close(_doubling_cost()(actor, td), 2 * loc.abs().sum(-1).mean())
