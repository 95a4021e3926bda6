"""Detailed behaviour of the CPO dual solver, recovery step, ``cpo_step`` and the NNLS / LDP
helpers on tiny crafted problems with hand-derived answers (H = I unless stated otherwise).

With ``H = I`` the projected quantities are ``q = |g|²``, ``r = Bg``, ``S = BBᵀ`` and the
problem is ``min gᵀx s.t. |x| ≤ ρ = √(2δ), Bx + c ≤ 0``; the step is ``x = coef_g·g + Bᵀcoef_b``.
"""

from __future__ import annotations

import math
import re
from fractions import Fraction

import numpy as np
import pytest
import scipy.optimize
import torch

from torchrl_cmdp.optim import FEASIBLE, INFEASIBLE, cpo_step, solve_cpo_dual
from torchrl_cmdp.optim._nnls import ldp, nnls

DT = torch.float64
EPS = float(np.finfo(np.float64).eps)


def dual_I(g, B, c, delta, **kw):
    """solve_cpo_dual for H = I."""
    g = np.asarray(g, dtype=float)
    B = np.asarray(B, dtype=float).reshape(-1, g.size)
    return solve_cpo_dual(float(g @ g), B @ g, B @ B.T, c, delta, **kw)


def step_I(g, B, c, delta, **kw):
    g_t = torch.tensor(g, dtype=DT)
    B_t = torch.tensor(np.asarray(B, dtype=float), dtype=DT).reshape(-1, g_t.numel())
    return cpo_step(g_t, B_t, torch.tensor(c, dtype=DT), delta, hinv=lambda v: v.clone(), **kw)


def x_of(sol, g, B):
    """x = coef_g·g + Bᵀcoef_b (H = I)."""
    return sol.coef_g * np.asarray(g, float) + np.asarray(B, float).T @ sol.coef_b.numpy()


# ------------------------------------------------------------------ input validation


@pytest.mark.parametrize("delta", [0.0, -1.0, math.inf, math.nan])
def test_dual_rejects_bad_delta(delta):
    msg = f"delta must be a finite number > 0, got {float(delta)}."
    with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
        solve_cpo_dual(1.0, [0.0], [[1.0]], [0.0], delta)


@pytest.mark.parametrize("which", ["q", "r", "S", "c"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_dual_rejects_non_finite_inputs(which, bad):
    args = {"q": 1.0, "r": [0.0, 0.0], "S": [[1.0, 0.0], [0.0, 1.0]], "c": [0.0, -1.0]}
    if which == "q":
        args["q"] = bad
    elif which == "S":
        args["S"] = [[1.0, 0.0], [0.0, bad]]
    else:
        args[which] = [0.0, bad]
    msg = "q, r, S and c must be finite."
    with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
        solve_cpo_dual(args["q"], args["r"], args["S"], args["c"], 0.5)


def test_cpo_step_validates_inputs():
    g = torch.ones(4, dtype=DT)
    B = torch.zeros(1, 4, dtype=DT)
    one = "pass exactly one of hinv (v -> H^-1 v) or fvp (v -> H v)."
    with pytest.raises(ValueError, match="^" + re.escape(one) + "$"):
        cpo_step(g, B, [0.0], 0.1)
    with pytest.raises(ValueError, match="^" + re.escape(one) + "$"):
        cpo_step(g, B, [0.0], 0.1, hinv=lambda v: v, fvp=lambda v: v)
    msg = "g must be 1-D, got shape (2, 2)."
    with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
        cpo_step(g.reshape(2, 2), B, [0.0], 0.1, hinv=lambda v: v)
    msg = "B must be [K, 4], got (1, 3)."
    with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
        cpo_step(g, [torch.zeros(3, dtype=DT)], [0.0], 0.1, hinv=lambda v: v)
    msg = "c has 2 entries but B has 1 rows."
    with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
        cpo_step(g, B, [0.0, 0.0], 0.1, hinv=lambda v: v)
    msg = "c has 0 entries but B has 1 rows."
    with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
        cpo_step(g, B, [], 0.1, hinv=lambda v: v)


# ------------------------------------------------------------------ crafted branches (H = I)


def test_interior_optimum_no_active_constraint():
    # min x₁ s.t. |x| ≤ 1 (δ = ½), x₂ − 1 ≤ 0: the plane x₂ = 1 only touches the ball, the
    # trust-region optimum x = −ρ g/|g| = (−1, 0) is strictly inside (value −1).
    # λ = √(q/2δ) = 1, ν = 0; x = −g so coef_g = −1, coef_b = 0 (g ⟂ b: unique coefficients).
    g, B, c = [1.0, 0.0], [[0.0, 1.0]], [-1.0]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == FEASIBLE and sol.active == () and not sol.degenerate
    assert sol.n_candidates == 1  # the empty set is the first candidate and is the optimum
    assert sol.lam == pytest.approx(1.0, rel=1e-12)
    assert sol.nu.dtype == DT and sol.nu.tolist() == [0.0]
    assert sol.coef_g == pytest.approx(-1.0, rel=1e-12)
    np.testing.assert_allclose(sol.coef_b.numpy(), [0.0], atol=1e-14)
    np.testing.assert_allclose(x_of(sol, g, B), [-1.0, 0.0], atol=1e-14)
    assert sol.objective == pytest.approx(-1.0, rel=1e-12)
    assert sol.constraint_values.dtype == DT
    np.testing.assert_allclose(sol.constraint_values.numpy(), [-1.0], rtol=1e-12)
    assert sol.quad == pytest.approx(0.5, rel=1e-12)
    assert 0.0 <= sol.kkt_residual < 1e-12


def test_one_active_constraint_closed_form():
    # min −x₁ − x₂ s.t. |x| ≤ 1, x₂ ≤ ½: optimum x = (√¾, ½). Stationarity g + λx + νb = 0:
    # −1 + λ√¾ = 0 ⇒ λ = 2/√3;  −1 + λ/2 + ν = 0 ⇒ ν = 1 − 1/√3 (> 0).  Same as the docstring's
    # λ = √((q − r²/s)/(2δ − c²/s)) = √((2 − 1)/(1 − ¼)).  x = −(1/λ)(g + νb) gives
    # coef_g = −1/λ = −√3/2 and coef_b = −ν/λ = (1 − √3)/2.
    g, B, c = [-1.0, -1.0], [[0.0, 1.0]], [-0.5]
    sol = dual_I(g, B, c, 0.5)
    s3 = math.sqrt(3.0)
    assert sol.status == FEASIBLE and sol.active == (0,) and not sol.degenerate
    assert sol.n_candidates == 2  # ∅ (infeasible: x₂ = 1/√2 > ½), then {0}
    assert sol.lam == pytest.approx(2 / s3, rel=1e-12)
    np.testing.assert_allclose(sol.nu.numpy(), [1 - 1 / s3], rtol=1e-12)
    assert sol.coef_g == pytest.approx(-s3 / 2, rel=1e-12)
    np.testing.assert_allclose(sol.coef_b.numpy(), [(1 - s3) / 2], rtol=1e-12)
    np.testing.assert_allclose(x_of(sol, g, B), [s3 / 2, 0.5], rtol=1e-12)
    assert sol.objective == pytest.approx(-(s3 + 1) / 2, rel=1e-12)
    np.testing.assert_allclose(sol.constraint_values.numpy(), [0.0], atol=1e-14)
    assert sol.quad == pytest.approx(0.5, rel=1e-12)
    assert sol.kkt_residual < 1e-12


def test_two_active_of_three_with_candidate_count():
    # n = 3, g = (−1, −1, −1), constraints (in this order) x₃ ≤ 2, x₁ ≤ 0.3, x₂ ≤ 0.4, δ = ½.
    # Optimum x = (0.3, 0.4, √0.75); λ = 1/√0.75, ν = (0, 1 − 0.3λ, 1 − 0.4λ) (both > 0).
    # Candidates: ∅, {0} (plane outside the ball), {1}, {2} (each leaves the other violated),
    # then {0,1}, {0,2} (plane outside), {1,2} ✓ → 7 examined.
    g = [-1.0, -1.0, -1.0]
    B = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    c = [-2.0, -0.3, -0.4]
    sol = dual_I(g, B, c, 0.5)
    x3 = math.sqrt(0.75)
    lam = 1 / x3
    assert sol.status == FEASIBLE and sol.active == (1, 2) and not sol.degenerate
    assert sol.n_candidates == 7
    assert sol.lam == pytest.approx(lam, rel=1e-12)
    np.testing.assert_allclose(sol.nu.numpy(), [0.0, 1 - 0.3 * lam, 1 - 0.4 * lam], atol=1e-13)
    np.testing.assert_allclose(x_of(sol, g, B), [0.3, 0.4, x3], rtol=1e-12)
    np.testing.assert_allclose(sol.constraint_values.numpy(), [x3 - 2, 0, 0], atol=1e-13)
    assert sol.objective == pytest.approx(-(0.7 + x3), rel=1e-12)
    assert sol.quad == pytest.approx(0.5, rel=1e-12)
    assert sol.kkt_residual < 1e-12


def test_infeasible_single_constraint_recovery():
    # δ = 1/8 (ρ = ½), b = (0, 2), c = 3: 2x₂ + 3 ≤ 0 needs x₂ ≤ −1.5, out of reach.
    # Achiam's recovery x = −√(2δ/s) b = −√(¼/4)(0, 2) = (0, −½) = −Bᵀν with ν = ¼;
    # coef_g = 0, coef_b = −ν; value 2·(−½) + 3 = 2, ½|x|² = δ, gᵀx = −½.
    g, B, c = [0.0, 1.0], [[0.0, 2.0]], [3.0]
    sol = dual_I(g, B, c, 0.125)
    assert sol.status == INFEASIBLE and sol.active == (0,) and sol.degenerate is False
    assert sol.n_candidates == 0 and sol.lam == 0.0 and math.isnan(sol.kkt_residual)
    np.testing.assert_allclose(sol.nu.numpy(), [0.25], rtol=1e-12)
    assert sol.coef_g == 0.0
    np.testing.assert_allclose(sol.coef_b.numpy(), [-0.25], rtol=1e-12)
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, -0.5], atol=1e-14)
    np.testing.assert_allclose(sol.constraint_values.numpy(), [2.0], rtol=1e-12)
    assert sol.objective == pytest.approx(-0.5, rel=1e-12)
    assert sol.quad == pytest.approx(0.125, rel=1e-12)


def test_infeasible_recovery_two_constraints_and_a_slack_one():
    # x₂ ≤ −2 and x₁ ≤ −2 (both violated, out of reach for ρ = 1) plus x₁ + x₂ ≤ 10 (slack).
    # The polyhedron's min-norm point is (−2, −2) (LDP support {0, 1}); scaled onto the ball:
    # x = (−1, −1)/√2 = −Bᵀν with ν = (1/√2, 1/√2, 0).
    g = [1.0, 3.0]
    B = [[0.0, 1.0], [1.0, 0.0], [1.0, 1.0]]
    c = [2.0, 2.0, -10.0]
    sol = dual_I(g, B, c, 0.5)
    h = 1 / math.sqrt(2)
    assert sol.status == INFEASIBLE and sol.active == (0, 1)
    np.testing.assert_allclose(sol.nu.numpy(), [h, h, 0.0], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(sol.coef_b.numpy(), [-h, -h, 0.0], rtol=1e-10, atol=1e-14)
    assert sol.coef_g == 0.0
    np.testing.assert_allclose(x_of(sol, g, B), [-h, -h], rtol=1e-10)
    np.testing.assert_allclose(sol.constraint_values.numpy(), [2 - h, 2 - h, -10 - 2 * h])
    assert sol.objective == pytest.approx(-4 * h, rel=1e-10)
    assert sol.quad == pytest.approx(0.5, rel=1e-10)


def test_contradictory_constraints_descend_sum_of_violated():
    # x₁ ≤ −0.1 and −x₁ ≤ −0.1 cannot both hold (empty polyhedron); 2x₂ + 0.3 ≤ 0 is violated
    # too and x₁ + x₂ − 5 ≤ 0 is slack: d = Σ_{c_k>0} b_k = (0, 2), x = −ρ d/|d| = (0, −ρ) with
    # ρ = ½, i.e. coef_b = −ρ/|d| = −¼ on each violated row (ν = ¼), 0 on the slack one.
    g = [1.0, 1.0]
    B = [[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [1.0, 1.0]]
    c = [0.1, 0.1, 0.3, -5.0]
    sol = dual_I(g, B, c, 0.125)
    assert sol.status == INFEASIBLE and sol.active == (0, 1, 2) and not sol.degenerate
    assert sol.coef_g == 0.0 and sol.lam == 0.0 and sol.n_candidates == 0
    assert math.isnan(sol.kkt_residual)
    np.testing.assert_allclose(sol.coef_b.numpy(), [-0.25, -0.25, -0.25, 0.0], rtol=1e-12)
    np.testing.assert_allclose(sol.nu.numpy(), [0.25, 0.25, 0.25, 0.0], rtol=1e-12)
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, -0.5], atol=1e-14)
    np.testing.assert_allclose(sol.constraint_values.numpy(), [0.1, 0.1, -0.7, -5.5], rtol=1e-12)
    assert sol.quad == pytest.approx(0.125, rel=1e-12)
    assert sol.objective == pytest.approx(-0.5, rel=1e-12)
    res = step_I(g, B, c, 0.125)
    np.testing.assert_allclose(res.step.numpy(), [0.0, -0.5], atol=1e-14)


def test_cancelling_violated_constraints_stay_put():
    # Only x₁ ≤ −0.1 and −x₁ ≤ −0.1: the violated gradients cancel, Σ b_k = 0, no first-order
    # way to reduce the violations: the full-space step is exactly 0.
    res = step_I([1.0, 1.0], [[1.0, 0.0], [-1.0, 0.0]], [0.1, 0.1], 0.125)
    assert res.status == INFEASIBLE and res.active == (0, 1) and res.lam == 0.0
    assert res.step.tolist() == [0.0, 0.0]
    assert res.dual.coef_g == 0.0


def test_cancelling_violated_constraints_predictions_match_zero_step():
    """Was a bug: Σ b̂_k of cancelling gradients was tested against exact zero; its round-off
    (~1e-17) gave ν ~ 1e16 and predicted KL = δ for the zero step."""
    res = step_I([1.0, 1.0], [[1.0, 0.0], [-1.0, 0.0]], [0.1, 0.1], 0.125)
    assert res.predicted_kl == 0.0
    np.testing.assert_allclose(res.predicted_constraints.numpy(), [0.1, 0.1])
    assert res.nu.abs().max().item() < 1.0


def test_zero_objective_gradient_returns_min_norm_feasible_point():
    # g = 0: every feasible point is optimal; the min-norm one of {x₂ ≤ −½} is (0, −½).
    sol = dual_I([0.0, 0.0], [[0.0, 1.0], [1.0, 0.0]], [0.5, -1.0], 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == (0,)
    assert sol.lam == 0.0 and sol.nu.tolist() == [0.0, 0.0] and sol.n_candidates == 0
    assert sol.coef_g == 0.0
    np.testing.assert_allclose(sol.coef_b.numpy(), [-0.5, 0.0], atol=1e-14)
    np.testing.assert_allclose(sol.constraint_values.numpy(), [0.0, -1.0], atol=1e-14)
    assert sol.quad == pytest.approx(0.125, rel=1e-12) and sol.objective == 0.0
    assert 0.0 <= sol.kkt_residual < 1e-15
    # all satisfied: x = 0, nothing active
    sol = dual_I([0.0, 0.0], [[0.0, 1.0]], [-0.5], 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == ()
    assert sol.coef_b.tolist() == [0.0] and sol.quad == 0.0


def test_objective_flat_on_active_plane_is_degenerate():
    # min −x₂ s.t. x₂ ≤ ½, |x| ≤ 1: the whole chord x₂ = ½ is optimal; the min-norm point
    # (0, ½) is returned with λ = 0 and g + νb = 0 ⇒ ν = 1. Candidates ∅ (x₂ = 1 violates),
    # {0} (degenerate, so the enumeration goes on; no more sets since rank[g, b] = 1).
    g, B, c = [0.0, -1.0], [[0.0, 1.0]], [-0.5]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == (0,)
    assert sol.n_candidates == 2 and sol.lam == 0.0
    np.testing.assert_allclose(sol.nu.numpy(), [1.0], rtol=1e-12)
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, 0.5], atol=1e-14)
    assert sol.objective == pytest.approx(-0.5, rel=1e-12)
    assert sol.quad == pytest.approx(0.125, rel=1e-12)
    assert sol.kkt_residual < 1e-12


@pytest.mark.parametrize(
    ("g", "lam", "nu"),
    [
        # r = bᵀg = 1 > 0: the NNLS fit −ĝ ≈ λ̂ẑ + ν̂â uses the ẑ column: λ = r/(√s ρ) = 1, ν = 0
        ([1.0, 1.0], 1.0, 0.0),
        # r = −1 < 0: the b column is used instead: λ = 0, ν = −r/s = 1
        ([1.0, -1.0], 0.0, 1.0),
    ],
)
def test_trust_region_tangent_to_plane_multipliers(g, lam, nu):
    # x₂ + c ≤ 0 with c = 1 + 1e-11 (ρ = 1): the feasible set is (numerically) the single
    # point (0, −1); no exact KKT multipliers exist, the best ones leave the stationarity
    # residual |g − (r/s)b| / |g| = 1/√2 (reported as kkt_residual).
    B, c = [[0.0, 1.0]], [1.0 + 1e-11]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == FEASIBLE and sol.active == (0,) and not sol.degenerate
    assert sol.lam == pytest.approx(lam, abs=1e-9)
    np.testing.assert_allclose(sol.nu.numpy(), [nu], atol=1e-9)
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, -1.0], atol=1e-9)
    assert sol.kkt_residual == pytest.approx(1 / math.sqrt(2), rel=1e-6)


# ------------------------------------------------------------------ NNLS / LDP by hand


def test_nnls_without_columns_is_empty():
    x = nnls(np.zeros((3, 0)), np.ones(3))
    assert x.shape == (0,) and x.dtype == np.float64


def test_nnls_removal_step_by_hand():
    # Columns a₀ = (2, 1), a₁ = (1, 0), b = (1, −0.1). Lawson–Hanson:
    #  w = Aᵀb = (1.9, 1) → a₀ enters, x = (1.9/5, 0) = (0.38, 0);
    #  w₁ = a₁ᵀ(b − 0.38a₀) = 0.24 > 0 → a₁ enters; LS on both: s = (−0.1, 1.2), s₀ < 0, so
    #  step α = 0.38/0.48 to where x₀ hits 0 and drop a₀; LS on a₁ alone: s₁ = 1 → x = (0, 1),
    #  then w₀ = a₀ᵀ(b − a₁) = −0.1 ≤ 0: optimal (residual 0.1).
    A = np.array([[2.0, 1.0], [1.0, 0.0]])
    b = np.array([1.0, -0.1])
    np.testing.assert_allclose(nnls(A, b), [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(nnls(A, b), scipy.optimize.nnls(A, b)[0], atol=1e-14)
    # max_iter bounds the LS solves: 0 stops after the first one, 2 after the drop.
    np.testing.assert_allclose(nnls(A, b, max_iter=0), [0.38, 0.0], rtol=1e-14)
    np.testing.assert_allclose(nnls(A, b, max_iter=2), [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(nnls(A, b, max_iter=3), [0.0, 1.0], atol=1e-15)


def test_nnls_max_iter_counts_least_squares_solves():
    # A = I, b = (2, 1): x₀ enters first (w₀ = 2 > w₁ = 1), LS → (2, 0); then x₁ enters, LS →
    # (2, 1). One solve allowed → (2, 0); two → (2, 1) (the second solve is used even though
    # the limit is then exceeded).
    A, b = np.eye(2), np.array([2.0, 1.0])
    np.testing.assert_allclose(nnls(A, b, max_iter=0), [2.0, 0.0])
    np.testing.assert_allclose(nnls(A, b, max_iter=1), [2.0, 1.0])
    np.testing.assert_allclose(nnls(A, b), [2.0, 1.0])
    A, b = np.eye(3), np.array([3.0, 2.0, 1.0])
    for max_iter, expected in [(0, [3, 0, 0]), (1, [3, 2, 0]), (2, [3, 2, 1]), (None, [3, 2, 1])]:
        np.testing.assert_allclose(nnls(A, b, max_iter=max_iter), expected)


@pytest.mark.parametrize(
    ("A", "b", "expected"),
    [
        # The gradient w = Aᵀb is treated as 0 up to tol = 10·eps·max(m, n)·max(max_j‖a_j‖₁, 1).
        ([[1.0]], [10 * EPS], [0.0]),  # w = tol exactly: stop (≤)
        ([[1.0]], [15 * EPS], [15 * EPS]),  # w = 1.5 tol: solve
        ([[1.0]], [10.5 * EPS], [10.5 * EPS]),  # w = 1.05 tol: solve
        ([[0.5]], [30 * EPS], [60 * EPS]),  # ‖a‖₁ < 1: tol = 10 eps, w = 15 eps
        ([[2.0]], [7.5 * EPS], [0.0]),  # ‖a‖₁ = 2: tol = 20 eps, w = 15 eps
        ([[-2.0]], [-7.5 * EPS], [0.0]),  # |·| in ‖a‖₁: same
        ([[-2.0]], [-12.5 * EPS], [6.25 * EPS]),  # w = 25 eps > 20 eps
        ([[1.0], [0.0]], [15 * EPS, 0.0], [0.0]),  # m = 2: tol = 20 eps
        ([[1.0], [0.0]], [25 * EPS, 0.0], [25 * EPS]),
        ([[1.0, 0.0]], [15 * EPS], [0.0, 0.0]),  # n = 2: tol = 20 eps
        ([[1.0, 0.0]], [25 * EPS], [25 * EPS, 0.0]),
        ([[1.0], [1.0]], [15 * EPS, 15 * EPS], [0.0]),  # ‖a‖₁ = 2 (column sums): tol = 40 eps
        ([[1.0], [1.0]], [25 * EPS, 25 * EPS], [25 * EPS]),  # w = 50 eps
        ([[1.0, 1.0]], [30 * EPS], [30 * EPS, 0.0]),  # row sums are not used: 20 eps
        # the tolerance scales with max|b| too (w's round-off does): b = 1e4, tol = 10 eps · 1e4
        ([[5 * EPS]], [1e4], [0.0]),  # w = 5 eps · 1e4 < tol: numerically a zero column
        ([[20 * EPS]], [1e4], [1e4 / (20 * EPS)]),  # w = 20 eps · 1e4 > tol
    ],
)
def test_nnls_zero_gradient_threshold(A, b, expected):
    np.testing.assert_allclose(nnls(np.array(A), np.array(b)), expected, rtol=1e-12, atol=0)


def test_ldp_without_constraints():
    z, mu = ldp(np.zeros((0, 3)), np.zeros(0))
    assert z.tolist() == [0.0, 0.0, 0.0] and mu.shape == (0,)


@pytest.mark.parametrize(
    ("g", "h", "z", "mu", "rtol"),
    [
        # 1-D: min |z| s.t. g z ≥ h. h > 0: z = h/g and z = gμ ⇒ μ = h/g².
        (2.0, 1.0, 0.5, 0.25, 1e-14),
        (-4.0, 2.0, -0.5, 0.125, 1e-14),
        (2.0, -1.0, 0.0, 0.0, 0.0),  # z = 0 already feasible
        # Lawson–Hanson: denom = 1 − hu = g²/(g²+h²) (cancellation: only a few digits survive);
        # here 1e-10 > 1e-13·max(1, u ≈ 100), resp. ≈ 2e-13 > 1e-13·1: still consistent.
        (1e-7, 0.01, 1e5, 1e12, 1e-4),
        (math.sqrt(2e-13), 1.0, 1 / math.sqrt(2e-13), 1 / 2e-13, 1e-2),
    ],
)
def test_ldp_one_dimensional(g, h, z, mu, rtol):
    z_, mu_ = ldp(np.array([[g]]), np.array([h]))
    np.testing.assert_allclose(z_, [z], rtol=rtol, atol=0)
    np.testing.assert_allclose(mu_, [mu], rtol=rtol, atol=0)


@pytest.mark.parametrize(
    ("g", "h"),
    [
        (math.sqrt(0.5e-13), 1.0),  # denom ≈ 0.5e-13 ≤ 1e-13: numerically inconsistent
        (1e-8, 0.01),  # denom ≈ 1e-12 ≤ 1e-13·u with u ≈ 100
    ],
)
def test_ldp_numerically_inconsistent(g, h):
    z, u = ldp(np.array([[g]]), np.array([h]))
    assert z is None
    # the raw NNLS solution is returned: u = h/(g² + h²)
    np.testing.assert_allclose(u, [h / (g * g + h * h)], rtol=1e-9)


def test_ldp_two_constraints_closed_form():
    # z₁ ≥ 1, z₂ ≥ 2, z₁ + z₂ ≥ −5 in R³: z = (1, 2, 0), μ = (1, 2, 0).
    G = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    z, mu = ldp(G, np.array([1.0, 2.0, -5.0]))
    np.testing.assert_allclose(z, [1.0, 2.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(mu, [1.0, 2.0, 0.0], atol=1e-13)


# ------------------------------------------------------------------ input forms of the dual


def test_dual_accepts_tensors_arrays_and_reshapes():
    # One active constraint (see test_one_active_constraint_closed_form) given in many forms.
    ref = dual_I([-1.0, -1.0], [[0.0, 1.0]], [-0.5], 0.5)
    g = np.array([-1.0, -1.0])
    b = np.array([0.0, 1.0])
    forms = [
        # requires_grad / bfloat16-exact tensors, q as a 1-element tensor, r as a [K, 1] column
        (
            torch.tensor([2.0], dtype=DT, requires_grad=True),
            torch.tensor([[-1.0]], dtype=torch.bfloat16),
            torch.tensor([[1.0]], dtype=torch.bfloat16, requires_grad=True),
            torch.tensor([[-0.5]], dtype=torch.float32),
        ),
        # exact rationals, S flattened, c as a [1, K] row
        ([Fraction(2)], [Fraction(-1)], [Fraction(1)], [[Fraction(-1, 2)]]),
        (np.float32(g @ g), (b @ g)[None], np.array([b @ b]), np.array([[-0.5]], np.float16)),
    ]
    for q, r, S, c in forms:
        sol = solve_cpo_dual(q, r, S, c, 0.5)
        assert sol.status == FEASIBLE and sol.active == (0,)
        assert sol.lam == ref.lam and torch.equal(sol.nu, ref.nu)
        assert sol.coef_g == ref.coef_g and torch.equal(sol.coef_b, ref.coef_b)


def test_dual_two_constraints_given_as_columns_and_flat_gram():
    g = [-1.0, -1.0, -1.0]
    B = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    c = np.array([-2.0, -0.3, -0.4])
    ref = dual_I(g, B, c, 0.5)
    sol = solve_cpo_dual(3.0, (B @ g)[:, None], (B @ B.T).reshape(-1), c[None, :], 0.5)
    assert sol.active == ref.active == (1, 2)
    assert torch.equal(sol.nu, ref.nu) and torch.equal(sol.coef_b, ref.coef_b)


def test_dual_symmetrises_S():
    # S is symmetrised: adding an antisymmetric part changes nothing.
    g = np.array([-1.0, -1.0, -1.0])
    B = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    c = [-0.3, -0.4]
    S = B @ B.T + np.array([[0.0, 0.7], [-0.7, 0.0]])
    sol = solve_cpo_dual(3.0, B @ g, S, c, 0.5)
    ref = dual_I(g, B, c, 0.5)
    assert sol.active == ref.active == (0, 1)
    np.testing.assert_allclose(sol.nu.numpy(), ref.nu.numpy(), rtol=1e-12)
    np.testing.assert_allclose(x_of(sol, g, B), [0.3, 0.4, math.sqrt(0.75)], rtol=1e-12)
