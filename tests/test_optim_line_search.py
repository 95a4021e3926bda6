"""Capped backtracking line search and its acceptance criteria.

The accepted fractions are derived by hand in the comments (decay = 0.8):
0.8^k = 1, .8, .64, .512, .4096, .32768, .262144, .2097152, .16777216, ...
"""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_cmdp.optim import (
    AllOf,
    AllPositive,
    ConstraintsSatisfied,
    KLWithin,
    ObjectiveImproved,
    backtracking_line_search,
    flat_params,
)

DT = torch.float64


def quadratic_problem():
    """θ ∈ R², objective f(θ) = −‖θ − (1, 0)‖² (maximised), 'KL' = ½‖θ − θ_old‖², θ_old = 0."""
    theta = torch.zeros(2, dtype=DT, requires_grad=True)
    theta_old = theta.detach().clone()
    calls = {"n": 0}

    def evaluate():
        calls["n"] += 1
        t = theta.detach()
        return {
            "objective": -((t - torch.tensor([1.0, 0.0], dtype=DT)) ** 2).sum(),
            "kl": 0.5 * ((t - theta_old) ** 2).sum(),
        }

    return theta, evaluate, calls


def test_overshooting_step_accepts_hand_computed_fraction():
    theta, evaluate, calls = quadratic_problem()
    step = torch.tensor([10.0, 0.0], dtype=DT)
    # f(10·β) ≥ f(0) = −1  ⇔  (10β − 1)² ≤ 1  ⇔  β ≤ 0.2; first 0.8^k ≤ 0.2 is k = 8
    # (0.8^7 = 0.2097 > 0.2, 0.8^8 = 0.1678).
    res = backtracking_line_search([theta], step, evaluate, ObjectiveImproved())
    assert res.accepted
    assert res.step_fraction == pytest.approx(0.8**8, rel=1e-12)
    assert res.n_evals == 1 + 9  # reference + candidates k = 0..8
    assert calls["n"] == res.n_evals
    torch.testing.assert_close(theta.detach(), 0.8**8 * step, rtol=1e-15, atol=0)
    assert [h[0] for h in res.info["history"]] == pytest.approx([0.8**k for k in range(9)])
    assert res.info["history"][-1][1] == [] and res.info["history"][7][1] != []
    assert res.info["step_fraction"] == res.step_fraction


def test_kl_and_objective_together_hand_computed():
    theta, evaluate, _ = quadratic_problem()
    step = torch.tensor([10.0, 0.0], dtype=DT)
    # KL(β) = ½(10β)² = 50β² ≤ 0.5 ⇔ β ≤ 0.1: first 0.8^k ≤ 0.1 is k = 11 (0.8^10 = 0.107,
    # 0.8^11 = 0.0859); the objective test (β ≤ 0.2) is then also met.
    res = backtracking_line_search(
        [theta], step, evaluate, [KLWithin(0.5), ObjectiveImproved()], max_backtracks=15
    )
    assert res.accepted and res.step_fraction == pytest.approx(0.8**11, rel=1e-12)
    # With a different decay: 0.5^k ≤ 0.1 first at k = 4 (0.0625).
    theta2, evaluate2, _ = quadratic_problem()
    res2 = backtracking_line_search(
        [theta2], step, evaluate2, [KLWithin(0.5), ObjectiveImproved()], decay=0.5
    )
    assert res2.accepted and res2.step_fraction == pytest.approx(0.0625, rel=1e-12)


def test_rejection_restores_params_exactly_and_caps_evaluations():
    theta, evaluate, calls = quadratic_problem()
    with torch.no_grad():
        theta.copy_(torch.tensor([0.1234567890123, -0.3], dtype=DT))
    before = flat_params([theta])
    step = torch.tensor([10.0, 0.0], dtype=DT)
    # KL ≤ 0.01 needs β ≤ 0.01414, i.e. k ≥ 20 — beyond a cap of 10 candidates.
    res = backtracking_line_search([theta], step, evaluate, KLWithin(0.01), max_backtracks=10)
    assert not res.accepted and res.step_fraction == 0.0
    assert res.n_evals == 11 and calls["n"] == 11  # 10 candidates + the reference
    assert torch.equal(theta.detach(), before)  # bit-for-bit
    assert len(res.info["history"]) == 10
    # A provided reference saves the extra evaluation.
    calls["n"] = 0
    ref = evaluate()
    calls["n"] = 0
    res = backtracking_line_search(
        [theta], step, evaluate, KLWithin(0.01), max_backtracks=4, reference=ref
    )
    assert res.n_evals == 4 and calls["n"] == 4 and torch.equal(theta.detach(), before)


def test_multi_tensor_params_and_validation():
    a = torch.zeros(2, 2, dtype=DT)
    b = torch.zeros(3, dtype=DT)
    step = torch.arange(7, dtype=DT)
    res = backtracking_line_search(
        [a, b], step, lambda: {"objective": 0.0}, lambda cand, ref: cand["step_fraction"] < 0.6
    )
    # 0.8^k < 0.6 first at k = 2 (0.64 ≥ 0.6 fails, 0.512 passes).
    assert res.accepted and res.step_fraction == pytest.approx(0.512)
    torch.testing.assert_close(torch.cat([a.reshape(-1), b]), 0.512 * step)
    with pytest.raises(ValueError, match="max_backtracks"):
        backtracking_line_search([a, b], step, lambda: {}, KLWithin(1.0), max_backtracks=0)
    with pytest.raises(ValueError, match="decay"):
        backtracking_line_search([a, b], step, lambda: {}, KLWithin(1.0), decay=1.0)
    with pytest.raises(ValueError, match="full_step"):
        backtracking_line_search([a, b], step[:3], lambda: {}, KLWithin(1.0))


def test_kl_within():
    crit = KLWithin(0.02)
    assert crit({"kl": 0.02}, {})
    assert crit({"kl": torch.tensor(0.019)}, {})
    assert not crit({"kl": 0.0201}, {})
    assert not crit({"kl": math.nan}, {})
    assert not crit({"kl": math.inf}, {})


def test_objective_improved():
    ref = {"objective": 1.0}
    crit = ObjectiveImproved()
    assert crit({"objective": 1.0}, ref)  # did not decrease
    assert crit({"objective": 1.5}, ref)
    assert not crit({"objective": 0.999}, ref)
    assert not crit({"objective": math.nan}, ref)
    assert not ObjectiveImproved(strict=True)({"objective": 1.0}, ref)
    # Minimisation flips the sign.
    assert ObjectiveImproved(maximize=False)({"objective": 0.5}, ref)
    assert not ObjectiveImproved(maximize=False)({"objective": 1.5}, ref)
    # Expected improvement E = 2 for the full step, ratio 0.1: need Δf ≥ 0.2·β.
    crit = ObjectiveImproved(min_ratio=0.1, expected_improvement=2.0)
    assert crit({"objective": 1.21, "step_fraction": 1.0}, ref)
    assert not crit({"objective": 1.19, "step_fraction": 1.0}, ref)
    assert crit({"objective": 1.051, "step_fraction": 0.25}, ref)  # need ≥ 0.05
    assert not crit({"objective": 1.049, "step_fraction": 0.25}, ref)
    assert not crit({"objective": 1.19}, ref)  # no step_fraction: full step assumed


def test_all_positive():
    crit = AllPositive("barrier_args")
    assert crit({"barrier_args": torch.tensor([0.1, 2.0, 1e-9])}, {})
    assert not crit({"barrier_args": torch.tensor([0.1, 0.0])}, {})
    assert not crit({"barrier_args": torch.tensor([0.1, -3.0])}, {})
    assert not crit({"barrier_args": torch.tensor([0.1, math.nan])}, {})
    assert crit({"barrier_args": 0.5}, {})


def test_constraints_satisfied():
    crit = ConstraintsSatisfied("h")
    ref = {"h": torch.tensor([-0.5, 0.3, 0.0])}
    # satisfied ones must stay ≤ 0; the violated one (0.3) must not increase.
    assert crit({"h": torch.tensor([-0.1, 0.3, 0.0])}, ref)
    assert crit({"h": torch.tensor([-0.1, 0.2, -1.0])}, ref)
    assert not crit({"h": torch.tensor([0.01, 0.2, -1.0])}, ref)
    assert not crit({"h": torch.tensor([-0.1, 0.31, -1.0])}, ref)
    assert not crit({"h": torch.tensor([-0.1, math.nan, -1.0])}, ref)
    strict = ConstraintsSatisfied("h", allow_infeasible_decrease=False)
    assert not strict({"h": torch.tensor([-0.1, 0.2, -1.0])}, ref)
    assert strict({"h": torch.tensor([-0.1, -0.2, -1.0])}, ref)
    assert ConstraintsSatisfied("h", tol=0.05)({"h": torch.tensor([0.04, 0.3, 0.0])}, ref)


def test_all_of_and_sequence_combination():
    kl, pos = KLWithin(0.1), AllPositive("barrier_args")
    both = AllOf(kl, pos)
    good = {"kl": 0.05, "barrier_args": torch.tensor([1.0])}
    assert both(good, {})
    assert not both({"kl": 0.2, "barrier_args": torch.tensor([1.0])}, {})
    assert not both({"kl": 0.05, "barrier_args": torch.tensor([-1.0])}, {})
    # In the line search a list means all(); failing criteria are reported by name.
    x = torch.zeros(1, dtype=DT)
    state = {"k": 0}

    def evaluate():
        state["k"] += 1
        # candidate 1 (β=1): barrier violated; candidate 2 (β=.8): OK. (first call = reference)
        return {"kl": 0.05, "barrier_args": torch.tensor([-1.0 if state["k"] == 2 else 1.0])}

    res = backtracking_line_search([x], torch.ones(1, dtype=DT), evaluate, [kl, pos])
    assert res.accepted and res.step_fraction == pytest.approx(0.8)
    assert res.info["history"][0][1] == [pos.name]
