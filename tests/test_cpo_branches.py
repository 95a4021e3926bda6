"""More of the CPO dual solver, ``cpo_step`` and NNLS / LDP on tiny crafted problems (H = I):
zero constraints and gradients, tolerances relative to each constraint, KKT residuals, result
fields, the degenerate and fallback branches, NNLS against scipy. Helpers: test_cpo_details."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import scipy.optimize
import torch
from test_cpo_details import DT, dual_I, step_I, x_of

from torchrl_cmdp.optim import FEASIBLE, INFEASIBLE, cpo_step
from torchrl_cmdp.optim._nnls import ldp, nnls

# ------------------------------------------------------------------ more crafted branches


@pytest.mark.filterwarnings("error")
def test_constraint_with_zero_c_is_enforced():
    # c = 0, b ≠ 0: x₂ ≤ 0 binds for min −x₁ − x₂: x = (1, 0); λ = 1, ν = 1 (g + λx + νb = 0).
    sol = dual_I([-1.0, -1.0], [[0.0, 1.0]], [0.0], 0.5)
    assert sol.status == FEASIBLE and sol.active == (0,)
    assert sol.lam == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(sol.nu.numpy(), [1.0], rtol=1e-12)
    np.testing.assert_allclose(x_of(sol, [-1.0, -1.0], [[0.0, 1.0]]), [1.0, 0.0], atol=1e-14)
    # rank-one problem (g = −b): the objective is flat on the plane x₂ = 0; min-norm point 0.
    sol = dual_I([0.0, -1.0], [[0.0, 1.0]], [0.0], 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == (0,)
    np.testing.assert_allclose(x_of(sol, [0.0, -1.0], [[0.0, 1.0]]), [0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(sol.nu.numpy(), [1.0], rtol=1e-12)


@pytest.mark.filterwarnings("error")
def test_vacuous_zero_constraint_is_ignored_without_warnings():
    # b = 0 and c = 0 reads 0 ≤ 0: it must not change the TRPO step x = −ρ g/|g| = (−1, 0).
    sol = dual_I([1.0, 0.0], [[0.0, 0.0]], [0.0], 0.5)
    assert sol.status == FEASIBLE and sol.active == () and sol.n_candidates == 1
    np.testing.assert_allclose(x_of(sol, [1.0, 0.0], [[0.0, 0.0]]), [-1.0, 0.0], atol=1e-14)
    assert sol.nu.tolist() == [0.0] and sol.lam == pytest.approx(1.0, rel=1e-12)
    # b = 0, c > 0: cannot be fixed to first order; no other violated constraint: stay put.
    sol = dual_I([1.0, 0.0], [[0.0, 0.0]], [0.2], 0.5)
    assert sol.status == INFEASIBLE and sol.active == (0,)
    assert sol.coef_b.tolist() == [0.0] and sol.quad == 0.0 and sol.objective == 0.0
    res = step_I([1.0, 0.0], [[0.0, 0.0]], [0.2], 0.5)
    assert res.step.tolist() == [0.0, 0.0] and res.predicted_kl == 0.0


@pytest.mark.filterwarnings("error")
def test_zero_gradient_no_warnings():
    sol = dual_I([0.0, 0.0], [[0.0, 1.0]], [0.5], 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.n_candidates == 0


def test_primal_tolerance_is_relative_to_each_constraint():
    # min −x₁ − x₂ (ρ = 1): the TRPO point is (1, 1)/√2. Constraint 1: x₂ ≤ 1/√2 − v.
    # Its violation v at the TRPO point is compared with tol·σ₁, σ₁ = |c₁| + ρ|b₁|, of *that*
    # constraint, whatever the scale of another (slack) constraint 0 or of constraint 1 itself.
    h = 1 / math.sqrt(2)
    g = [-1.0, -1.0, 0.0]
    for scale0, scale1, v in [(1e4, 1.0, 1e-8), (1.0, 1e-6, 1e-8)]:
        B = [[0.0, 0.0, scale0], [0.0, scale1, 0.0]]
        c = [-2.0 * scale0, -scale1 * (h - v)]
        sol = dual_I(g, B, c, 0.5)
        # v/σ₁ ≈ 6e-9 > tol: constraint 1 becomes active and holds with equality
        assert sol.status == FEASIBLE and sol.active == (1,)
        x = x_of(sol, g, B)
        assert x[1] == pytest.approx(h - v, abs=1e-15)
        assert sol.constraint_values[1].item() <= 1e-15 * scale1
        assert sol.kkt_residual < 1e-12


def test_accepted_small_violation_is_reported_as_kkt_residual():
    # min −x₁ − x₂ (ρ = 1), constraint 1000·x₂ − 1000/√2 + 8e-7 ≤ 0 is violated at the TRPO
    # point (1, 1)/√2 by 8e-7, i.e. by 8e-7/σ = 8e-7/(1000/√2 − 8e-7 + 1000) ≈ 4.7e-10 < tol
    # (normalised): the TRPO point is accepted and that normalised violation is the residual.
    h = 1 / math.sqrt(2)
    c0 = -1000 * h + 8e-7
    sol = dual_I([-1.0, -1.0], [[0.0, 1000.0]], [c0], 0.5)
    assert sol.status == FEASIBLE and sol.active == () and sol.n_candidates == 1
    viol = sol.constraint_values[0].item()
    assert viol == pytest.approx(8e-7, rel=1e-6)
    assert sol.kkt_residual == pytest.approx(viol / (abs(c0) + 1000.0), rel=1e-6)


def test_scaled_active_constraint_keeps_kkt_small():
    # test_one_active_constraint_closed_form with the constraint row (and c) scaled by 1e6
    s3 = math.sqrt(3.0)
    sol = dual_I([-1.0, -1.0], [[0.0, 1e6]], [-0.5e6], 0.5)
    assert sol.active == (0,) and sol.lam == pytest.approx(2 / s3, rel=1e-12)
    np.testing.assert_allclose(sol.nu.numpy(), [(1 - 1 / s3) / 1e6], rtol=1e-10)
    assert sol.kkt_residual < 1e-12


def test_tangent_with_small_gradient_kkt_is_scale_free():
    # test_trust_region_tangent_to_plane_multipliers with g scaled by 0.1: the normalised
    # stationarity residual |g − (r/s)b|/|g| = 1/√2 does not change; λ scales with g.
    sol = dual_I([0.1, 0.1], [[0.0, 1.0]], [1.0 + 1e-11], 0.5)
    assert sol.kkt_residual == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    assert sol.lam == pytest.approx(0.1, rel=1e-9)


def test_tangent_flat_objective_reports_trust_region_excess():
    # g = −b, plane x₂ = −(1 + 1e-11) just outside the unit ball (within tol): the objective is
    # flat on the plane; the min-norm point (0, −(1 + 1e-11)) is returned, degenerate, with
    # g + νb = 0 ⇒ ν = 1 and the normalised trust-region excess (|z|² − ρ²)/ρ² ≈ 2e-11 as
    # its KKT residual.
    sol = dual_I([0.0, -1.0], [[0.0, 1.0]], [1.0 + 1e-11], 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == (0,)
    assert sol.lam == 0.0 and sol.n_candidates == 2
    np.testing.assert_allclose(sol.nu.numpy(), [1.0], rtol=1e-9)
    assert sol.quad == pytest.approx(0.5 * (1 + 1e-11) ** 2, rel=1e-14)
    assert sol.kkt_residual == pytest.approx(2e-11, rel=1e-3)


@pytest.mark.parametrize("via_step", [False, True])
def test_feasibility_threshold_uses_tol(via_step):
    # b = (0, 1), g = b, ρ = 1: the polyhedron's min-norm point is at distance c; it is
    # feasible iff c ≤ 1 + tol. With tol = 1e-3: c = 1 + 5e-4 is feasible (x = (0, −1), the
    # TRPO point, within tol of the plane), c = 1 + 1.5e-3 is not (recovery x = (0, −1)).
    kw = {"tol": 1e-3}
    for c, status in [(1 + 5e-4, FEASIBLE), (1 + 1.5e-3, INFEASIBLE), (1 + 5e-3, INFEASIBLE)]:
        if via_step:
            res = step_I([0.0, 1.0], [[0.0, 1.0]], [c], 0.5, **kw)
            assert res.status == status
            np.testing.assert_allclose(res.step.numpy(), [0.0, -1.0], atol=1e-12)
        else:
            assert dual_I([0.0, 1.0], [[0.0, 1.0]], [c], 0.5, **kw).status == status
    # default tol = 1e-9
    assert dual_I([0.0, 1.0], [[0.0, 1.0]], [1 + 5e-10], 0.5).status == FEASIBLE
    assert dual_I([0.0, 1.0], [[0.0, 1.0]], [1 + 2e-9], 0.5).status == INFEASIBLE
    assert step_I([0.0, 1.0], [[0.0, 1.0]], [1 + 2e-9], 0.5).status == INFEASIBLE


def test_degenerate_enumeration_counts_sets_up_to_the_rank():
    # g = (0, −1), x₂ ≤ ½ and 2x₂ ≤ 2 (parallel, rank[g, B] = 1): ∅ (x₂ = 1 violates the first),
    # {0} degenerate (flat objective), {1} (x₂ = 1 violates the first): 3 sets, no pairs.
    g, B, c = [0.0, -1.0], [[0.0, 1.0], [0.0, 2.0]], [-0.5, -2.0]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == (0,)
    assert sol.n_candidates == 3
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, 0.5], atol=1e-14)


# ------------------------------------------------------------------ cpo_step plumbing


def test_cpo_step_result_fields_one_active():
    # H = I, one active constraint (test_one_active_constraint_closed_form): x = (√¾, ½).
    s3 = math.sqrt(3.0)
    res = step_I([-1.0, -1.0], [[0.0, 1.0]], [-0.5], 0.5)
    assert res.status == FEASIBLE and res.active == (0,) and res.n_solves == 2
    np.testing.assert_allclose(res.step.numpy(), [s3 / 2, 0.5], rtol=1e-12)
    assert res.lam == pytest.approx(2 / s3, rel=1e-12)
    np.testing.assert_allclose(res.nu.numpy(), [1 - 1 / s3], rtol=1e-12)
    assert res.predicted_objective == pytest.approx(-(s3 + 1) / 2, rel=1e-12)
    np.testing.assert_allclose(res.predicted_constraints.numpy(), [0.0], atol=1e-14)
    assert res.predicted_kl == pytest.approx(0.5, rel=1e-12)
    assert res.hinv_g.tolist() == [-1.0, -1.0] and res.hinv_B.tolist() == [[0.0, 1.0]]
    assert res.dual.status == FEASIBLE and res.dual.lam == res.lam
    assert res.dual.degenerate is False


def test_cpo_step_python_list_c_is_float64():
    # c as a Python list is used in float64 (not torch's float32 default): x₁ = 0.3 exactly.
    g = torch.tensor([-1.0, -1.0, -1.0], dtype=DT)
    B = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=DT)
    res = cpo_step(g, B, [-2.0, -0.3, -0.4], 0.5, hinv=lambda v: v.clone())
    assert res.active == (1, 2)
    assert res.step[0].item() == pytest.approx(0.3, abs=1e-15)
    assert res.step[1].item() == pytest.approx(0.4, abs=1e-15)
    assert res.predicted_constraints.dtype == DT


def test_cpo_step_casts_B_to_g_dtype():
    g = torch.tensor([-1.0, -1.0], dtype=DT)
    res = cpo_step(g, torch.tensor([[0.0, 1.0]]), [-0.5], 0.5, hinv=lambda v: v.clone())
    assert res.hinv_B.dtype == DT and res.step.dtype == DT
    np.testing.assert_allclose(res.step.numpy(), [math.sqrt(0.75), 0.5], rtol=1e-12)


def test_cpo_step_without_constraints_in_all_forms():
    # K = 0: TRPO step −ρ g/|g| (H = I), whatever form the empty B takes.
    g = torch.tensor([3.0, 4.0], dtype=DT)
    for B in ([], torch.zeros(0, 2, dtype=DT), torch.zeros(0, dtype=DT)):
        res = cpo_step(g, B, [], 0.5, hinv=lambda v: v.clone())
        assert res.status == FEASIBLE and res.n_solves == 1 and res.active == ()
        assert res.hinv_B.shape == (0, 2) and res.nu.shape == (0,)
        np.testing.assert_allclose(res.step.numpy(), [-0.6, -0.8], rtol=1e-12)
        assert res.predicted_kl == pytest.approx(0.5, rel=1e-12)
    # a single constraint may be given as a flat [n] tensor
    res = cpo_step(g, torch.tensor([0.0, 1.0], dtype=DT), [10.0], 0.5, hinv=lambda v: v.clone())
    assert res.hinv_B.shape == (1, 2) and res.status == INFEASIBLE
    # an empty parameter vector: nothing to do
    res = cpo_step(torch.zeros(0, dtype=DT), torch.zeros(0, 0, dtype=DT), [], 0.1, hinv=lambda v: v)
    assert res.step.shape == (0,) and res.status == FEASIBLE


def test_cpo_step_cg_defaults():
    # fvp path: H⁻¹v ≈ conjugate_gradient(fvp, v, iters=10, residual_tol=1e-10) by default
    # (|g|² < 1 so a larger residual_tol would stop CG at once).
    from torchrl_cmdp.optim.cg import conjugate_gradient

    rng = np.random.default_rng(31)
    H = torch.tensor(np.diag(np.linspace(1.0, 50.0, 12)), dtype=DT)
    g = torch.tensor(0.1 * rng.normal(size=12), dtype=DT)
    b = torch.tensor(rng.normal(size=12), dtype=DT)
    fvp = lambda v: H @ v  # noqa: E731
    res = cpo_step(g, b[None], [-10.0], 0.01, fvp=fvp)
    ref_g = conjugate_gradient(fvp, g, iters=10, residual_tol=1e-10)
    assert torch.equal(res.hinv_g, ref_g)
    assert torch.equal(res.hinv_B[0], conjugate_gradient(fvp, b, iters=10, residual_tol=1e-10))
    assert not torch.equal(ref_g, conjugate_gradient(fvp, g, iters=11, residual_tol=1e-10))
    # one CG step from 0 is the steepest-descent step (gᵀg / gᵀHg)·g
    res1 = cpo_step(g, b[None], [-10.0], 0.01, fvp=fvp, cg_iters=1)
    torch.testing.assert_close(res1.hinv_g, (g @ g) / (g @ H @ g) * g, rtol=1e-14, atol=0)
    # cg_residual_tol = 1 > |g|² stops before the first step for g (H⁻¹g ≈ 0)
    res2 = cpo_step(g, b[None], [-10.0], 0.01, fvp=fvp, cg_residual_tol=1.0)
    assert res2.hinv_g.abs().max().item() == 0.0


# ------------------------------------------------------------------ NNLS: more cases


def test_nnls_computes_in_float64():
    # float32 inputs are promoted: min ‖(3, 1)x − (1, 1)‖ over x ≥ 0 is x = 4/10 in float64.
    x = nnls(np.array([[3.0], [1.0]], np.float32), np.array([1.0, 1.0], np.float32))
    assert x.dtype == np.float64 and x[0] == pytest.approx(0.4, rel=1e-15)
    x = nnls(np.array([[3.0], [1.0]]), [Fraction(1), Fraction(1)])
    assert x[0] == pytest.approx(0.4, rel=1e-15)
    z, mu = ldp(np.array([[2.0]], np.float32), [Fraction(1)])
    assert z.dtype == np.float64 and z[0] == pytest.approx(0.5, rel=1e-15)
    z, mu = ldp([[Fraction(2)]], np.array([1.0], np.float32))
    assert mu[0] == pytest.approx(0.25, rel=1e-15)


@pytest.mark.parametrize(
    ("A", "b"),
    [
        # Small integer problems found by fuzzing (mostly exact fits, where round-off in the
        # gradient keeps variables entering): the answer must still match scipy's NNLS.
        ([[1, 1, -2], [1, -2, 2]], [-2196, -217]),
        ([[1, -1, 0, -1, -1], [0, -1, 0, -1, -1], [1, 1, 1, -1, -1]], [7, 0, 18]),
        ([[3, -3, 0, 1], [1, 2, 1, -2], [-1, -2, 1, 2]], [-477, 507, -448]),
        ([[-2, 0, 1, 2, 0, 0], [-1, 0, 2, -3, 1, -1], [0, 0, 1, 0, -1, 0]], [1187, -20450, 20515]),
        (
            [[-1, 2, -1, -3, -2, 0], [1, -1, -3, 2, -2, -2], [0, 2, -1, -2, -1, 0],
             [1, 1, 3, 1, -1, 0], [0, 0, 0, -2, -2, 0]],
            [3440, -15952, 17277, 16631, 3297],
        ),
    ],
)  # fmt: skip
def test_nnls_matches_scipy_on_exact_fits(A, b):
    A = np.array(A, dtype=float)
    b = np.array(b, dtype=float)
    x = nnls(A, b)
    x_ref = scipy.optimize.nnls(A, b)[0]
    assert (x >= 0).all()
    assert np.linalg.norm(A @ x - b) <= np.linalg.norm(A @ x_ref - b) + 1e-9 * np.linalg.norm(b)


def test_nnls_result_is_nonnegative_whatever_max_iter():
    """Was a bug: on this exact fit round-off re-entered a variable until max_iter, and an even
    max_iter returned the last unconstrained iterate [-1142.4, 128.1, 590.8]."""
    from scipy.optimize import nnls as scipy_nnls

    A = np.array([[1.0, 1.0, -2.0], [1.0, -2.0, 2.0]])
    for scale in (1.0, 1e4, 1e7):  # at 1e7 the default call itself returned a −3e6 entry
        b = np.array([-2196.0, -217.0]) * scale
        ref = scipy_nnls(A, b)[0]
        for max_iter in (1, 2, 24, 25, 26, None):
            x = nnls(A, b, max_iter=max_iter)
            assert (x >= 0).all(), (scale, max_iter, x)
        np.testing.assert_allclose(np.linalg.norm(A @ nnls(A, b) - b), np.linalg.norm(A @ ref - b),
                                   rtol=1e-9, atol=1e-9 * scale)  # fmt: skip


# ------------------------------------------------------------------ boundary branches


def test_feasible_within_tol_but_no_candidate_falls_back_to_recovery():
    # x₂ + c ≤ 0 with c = 1 + 0.9e-9 (ρ = 1, tol = 1e-9): the LDP point (0, −c) is within tol
    # of the ball, but the plane's candidate has |ẑ₀|² = c² > 1 + tol and the TRPO point
    # (−1, 0) violates: no candidate, so the recovery step (0, −1) = −Bᵀν, ν = 1, is taken.
    g, B, c = [1.0, 0.0], [[0.0, 1.0]], [1.0 + 0.9e-9]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == INFEASIBLE and sol.active == (0,) and sol.degenerate is False
    assert sol.lam == 0.0 and sol.coef_g == 0.0 and math.isnan(sol.kkt_residual)
    np.testing.assert_allclose(sol.nu.numpy(), [1.0], rtol=1e-12)
    np.testing.assert_allclose(sol.coef_b.numpy(), [-1.0], rtol=1e-12)
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, -1.0], atol=1e-14)
    np.testing.assert_allclose(sol.constraint_values.numpy(), [0.9e-9], rtol=1e-5)
    assert sol.quad == pytest.approx(0.5, rel=1e-12) and sol.objective == 0.0


def test_candidates_outside_the_trust_region_are_never_returned():
    # Feasible set {x₃ ≤ −(1 + 1e-11)} ∩ ball is (numerically) the point (0, 0, −1); the plane
    # x₃ = −1.2 of the slack constraint −x₃ − 1.2 ≤ 0 lies outside the ball, and its
    # min-norm point (0, 0, −1.2) would have a lower objective gᵀx: it must not be chosen.
    g, B, c = [1.0, 0.0, 1.0], [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], [1.0 + 1e-11, -1.2]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == FEASIBLE and sol.active == (0,) and sol.n_candidates == 4
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, 0.0, -1.0], atol=1e-9)
    assert sol.quad == pytest.approx(0.5, rel=1e-9)


def test_nearly_parallel_directions_are_merged():
    # g = −e₁ and b at angle θ = 1.4142e-5 from e₁: the unit-diagonal Gram matrix has
    # eigenvalue 1 − cos θ ≈ 1.0e-10 < rank_tol·λ_max ≈ 2e-10, so g ∥ b is assumed: the
    # objective is flat on the (merged) plane bᵀx ≈ ½ and its min-norm point ≈ (½, 0).
    th = 1.4142e-5
    g, b = [-1.0, 0.0], [math.cos(th), math.sin(th)]
    sol = dual_I(g, [b], [-0.5], 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == (0,) and sol.lam == 0.0
    x = x_of(sol, g, [b])
    assert x[0] == pytest.approx(0.5, rel=1e-9) and abs(x[1]) < 0.5 * th
    # with a smaller rank_tol the directions are kept apart: a regular KKT point
    sol = dual_I(g, [b], [-0.5], 0.5, rank_tol=1e-12)
    assert sol.status == FEASIBLE and not sol.degenerate and sol.lam > 0


def test_degenerate_fallback_prefers_the_lower_objective():
    # min −x₂ with x₂ ≥ −0.2 (index 0) and x₂ ≤ ½ (index 1): ∅ violates x₂ ≤ ½; {0} is the
    # flat plane x₂ = −0.2 (objective 0.2, not KKT), {1} the flat optimal plane x₂ = ½
    # (objective −½), {0, 1} is empty: the min-norm point (0, ½) of the optimal face wins.
    g, B, c = [0.0, -1.0], [[0.0, -1.0], [0.0, 1.0]], [-0.2, -0.5]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == (1,)
    assert sol.n_candidates == 3
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, 0.5], atol=1e-14)


def test_zero_tolerance_still_accepts_exact_active_constraint():
    s3 = math.sqrt(3.0)
    sol = dual_I([-1.0, -1.0], [[0.0, 1.0]], [-0.5], 0.5, tol=0.0)
    assert sol.status == FEASIBLE and sol.active == (0,) and sol.n_candidates == 2
    np.testing.assert_allclose(x_of(sol, [-1.0, -1.0], [[0.0, 1.0]]), [s3 / 2, 0.5], rtol=1e-12)


def test_recovery_ignores_constraints_with_zero_c():
    # Empty polyhedron as in test_contradictory_constraints_descend_sum_of_violated plus a
    # constraint x₂ ≤ 0 with c = 0 (not violated): only c_k > 0 enter d = Σ b_k = (0, ½),
    # so x = (0, −ρ) with coef_b = −ρ/|d| = −1 on the violated rows.
    g = [1.0, 1.0]
    B = [[1.0, 0.0], [-1.0, 0.0], [0.0, 0.5], [0.0, 1.0]]
    c = [0.1, 0.1, 0.3, 0.0]
    sol = dual_I(g, B, c, 0.125)
    assert sol.status == INFEASIBLE and sol.active == (0, 1, 2) and sol.degenerate is False
    np.testing.assert_allclose(sol.coef_b.numpy(), [-1.0, -1.0, -1.0, 0.0], rtol=1e-12)
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, -0.5], atol=1e-14)


def test_nnls_converts_rationals():
    # exact rationals are converted to float64 before use (A and b)
    x = nnls([[Fraction(3)], [Fraction(1)]], [Fraction(1), Fraction(1)])
    assert x.dtype == np.float64 and x[0] == pytest.approx(0.4, rel=1e-15)


def test_nnls_orthogonal_column_with_huge_rhs():
    # aᵀb vanishes up to round-off (|b| ~ 1e13): the answer is 0 (as scipy's).
    A = np.array([[-1.1231373979250443], [1.7302871560738087], [0.4293955000513311],
                  [-0.439801616970461]])  # fmt: skip
    b = np.array([9.4942028457345781e12, 1.0406674937081051e13, -1.2854673764652584e13,
                  4.1461935609218457e12])  # fmt: skip
    # (The zero LS coefficient makes the step length 0/0: numpy's invalid-value warning is
    # silenced here, the result is still right.)
    with np.errstate(invalid="ignore"):
        x = nnls(A, b)
    assert x.shape == (1,) and x[0] == pytest.approx(scipy.optimize.nnls(A, b)[0][0], abs=1e-6)


def test_nnls_huge_rhs_nearly_orthogonal_to_the_columns():
    # ‖b‖ ~ 1e17 with Aᵀb ≈ 0 relative to ‖A‖‖b‖: the NNLS solution is x = 0 (as scipy).
    A = np.array([
        [-0.22425951081013515, 1.1258602319196502, -0.19025878882616662],
        [-0.28218876964316675, -1.1237805889069483, 0.6519042937345432],
        [0.32861527058048706, -0.07310288285468758, 0.8694935206487688],
        [0.58004504602147, -0.7566466280206692, 0.27482385278780574],
        [0.2291282640431952, 1.5386146098567355, 0.3764600148016895],
        [0.7852720191403298, -0.26091095700671274, 0.4812875114692988],
    ])  # fmt: skip
    b = np.array([-1.1712267298259379e17, 5.6305378872598696e16, -1.2176578196357078e17,
                  3.3799558123802368e16, 1.3323763178090968e17, -2.6101536022063812e16])  # fmt: skip
    with np.errstate(invalid="ignore"):
        x = nnls(A, b)
    assert (x >= 0).all()
    x_ref = scipy.optimize.nnls(A, b)[0]
    assert np.linalg.norm(A @ x - b) <= np.linalg.norm(A @ x_ref - b) * (1 + 1e-12)


@pytest.mark.parametrize(
    ("B", "c", "active", "n_cand"),
    [
        # x₁ ≤ √¾ (index 0) and x₂ ≤ ½ (index 1), g = (0, −1). {0} gives (√¾, ½) on the sphere
        # (objective −½, ν₀ < 0: not KKT); {1} is the flat optimal face, same objective,
        # smaller norm: its min-norm point (0, ½) replaces it; {0, 1} is the point (√¾, ½)
        # again (larger norm): kept out.
        ([[1.0, 0.0], [0.0, 1.0]], [-math.sqrt(0.75), -0.5], (1,), 4),
        # x₂ ≤ ½ (index 0) and x₁ ≤ 0.3 (index 1): {0} → (0, ½); {1} (0.3, 0.95) violates
        # x₂ ≤ ½; {0, 1} → (0.3, ½): same objective, larger norm: kept out.
        ([[0.0, 1.0], [1.0, 0.0]], [-0.5, -0.3], (0,), 4),
        # the same plane twice: the first one found is kept (equal objective and norm)
        ([[0.0, 1.0], [0.0, 1.0]], [-0.5, -0.5], (0,), 3),
    ],
)
def test_degenerate_fallback_tie_break_minimum_norm(B, c, active, n_cand):
    g = [0.0, -1.0]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == FEASIBLE and sol.degenerate and sol.active == active
    assert sol.n_candidates == n_cand
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, 0.5], atol=1e-12)


def test_fallback_recovery_heads_for_the_ldp_point_not_the_violated_sum():
    # As test_feasible_within_tol_but_no_candidate_falls_back_to_recovery, plus the violated
    # (c > 0) but not binding x₁ + x₂ + ½ ≤ 0: the recovery goes to the LDP point (0, −c₀)
    # scaled to the ball, (0, −1), only constraint 0 in the support; not along −(b₀ + b₁).
    g, B, c = [1.0, 0.0], [[0.0, 1.0], [1.0, 1.0]], [1.0 + 0.9e-9, 0.5]
    sol = dual_I(g, B, c, 0.5)
    assert sol.status == INFEASIBLE and sol.active == (0,)
    np.testing.assert_allclose(sol.coef_b.numpy(), [-1.0, 0.0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(x_of(sol, g, B), [0.0, -1.0], atol=1e-14)
