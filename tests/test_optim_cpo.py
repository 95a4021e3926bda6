"""CPO step for K constraints against independent references.

* cvxpy (CLARABEL, SOCP form ``‖Lᵀx‖ ≤ √(2δ)`` with ``H = LLᵀ``) for the trust-region QP
  ``min gᵀx s.t. ½xᵀHx ≤ δ, Bx + c ≤ 0`` and for the minimum-norm point of ``{Bx + c ≤ 0}``
  (the recovery target).
* Achiam et al. (2017)'s closed form for ``K = 1``, re-derived below in the same convention
  (``g = −∇reward``, ``x = −(1/λ)H⁻¹(g + νb)``), independently of the library.

An interior-point solver at tolerance 1e-10 in the objective pins the step only to ~1e-5
(linear objective on a sphere: point error ~ √objective error), hence the 1e-4 comparisons; the
closed-form and KKT tests are tighter.
"""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest
import scipy.optimize
import torch

from torchrl_cmdp.optim import FEASIBLE, INFEASIBLE, cpo_step, solve_cpo_dual
from torchrl_cmdp.optim._nnls import ldp, nnls

pytestmark = pytest.mark.filterwarnings("ignore:Solution may be inaccurate")

SOLVER = "CLARABEL" if "CLARABEL" in cp.installed_solvers() else "SCS"
DT = torch.float64


# ------------------------------------------------------------------ references


def _solve(prob: cp.Problem) -> str:
    if SOLVER == "CLARABEL":
        prob.solve(solver=SOLVER, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    else:  # pragma: no cover - fallback solver
        prob.solve(solver=SOLVER, eps=1e-10, max_iters=200000)
    return prob.status


def cvx_cpo(g, B, c, H, delta):
    """(status, x) of min gᵀx s.t. ½xᵀHx ≤ δ, Bx + c ≤ 0."""
    L = np.linalg.cholesky(H)
    x = cp.Variable(g.shape[0])
    cons = [cp.norm(L.T @ x) <= math.sqrt(2 * delta)]
    if B.shape[0]:
        cons.append(B @ x + c <= 0)
    status = _solve(cp.Problem(cp.Minimize(g @ x), cons))
    return status, (x.value if x.value is not None else None)


def cvx_min_norm(B, c, H):
    """(status, x) of min ½xᵀHx s.t. Bx + c ≤ 0 (the polyhedron's H-closest point to 0)."""
    L = np.linalg.cholesky(H)
    x = cp.Variable(B.shape[1])
    status = _solve(cp.Problem(cp.Minimize(cp.sum_squares(L.T @ x)), [B @ x + c <= 0]))
    return status, (x.value if x.value is not None else None)


def achiam_k1(q, r, s, c, delta):
    """Achiam et al. (2017), K = 1, with g = −∇reward (minimise gᵀx), r = bᵀH⁻¹g.

    Returns (case, λ, ν): x = −(1/λ)H⁻¹(g + νb); or ("infeasible", None, None), in which case
    x = −√(2δ/s) H⁻¹b.
    """
    if c > 0 and c * c / s - 2 * delta > 0:
        return "infeasible", None, None
    A = q - r * r / s
    Bq = 2 * delta - c * c / s
    lam_b = math.sqrt(q / (2 * delta))
    if c < 0 and Bq < 0:  # the constraint plane lies outside the trust region: inactive
        return "inactive", lam_b, 0.0

    def f_a(lam):  # dual with the constraint active, ν = (λc − r)/s
        return -0.5 * (A / lam + Bq * lam) - r * c / s

    def f_b(lam):  # dual with ν = 0
        return -0.5 * (q / lam + 2 * delta * lam)

    lam_a = math.sqrt(A / Bq)
    lam_mid = r / c  # boundary between Λ_a = {λc − r > 0} and Λ_b = {λc − r ≤ 0}
    cands = []
    if lam_mid > 0:
        if c < 0:  # Λ_a = (0, λ_mid), Λ_b = [λ_mid, ∞)
            cands += [("a", min(lam_a, lam_mid)), ("b", max(lam_b, lam_mid))]
        else:  # Λ_a = (λ_mid, ∞), Λ_b = (0, λ_mid]
            cands += [("a", max(lam_a, lam_mid)), ("b", min(lam_b, lam_mid))]
    elif c < 0:  # λc − r < 0 for all λ > 0: only Λ_b
        cands.append(("b", lam_b))
    else:  # c > 0, r ≤ 0: λc − r > 0 for all λ > 0: only Λ_a
        cands.append(("a", lam_a))
    case, lam = max(cands, key=lambda t: f_a(t[1]) if t[0] == "a" else f_b(t[1]))
    nu = max(lam * c - r, 0.0) / s
    return ("active" if nu > 0 else "inactive"), lam, nu


def random_instance(rng, K, n=None, c_range=(-2.0, 1.2)):
    n = int(rng.integers(6, 21)) if n is None else n
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    H = Q @ np.diag(rng.uniform(0.5, 5.0, n)) @ Q.T
    g = rng.normal(size=n)
    B = rng.normal(size=(K, n))
    delta = float(rng.uniform(0.005, 0.05))
    s = np.einsum("ki,ij,kj->k", B, np.linalg.inv(H), B)
    # c_k in units of the distance at which constraint k's plane touches the trust region
    # (|c_k| = √(2δ s_k)): < −1 never binding, (−1, 0) may bind, (0, 1) violated but reachable.
    c = np.sqrt(2 * delta * s) * rng.uniform(*c_range, size=K)
    return g, B, c, H, delta


def run_cpo(g, B, c, H, delta, **kw):
    Hinv = torch.tensor(np.linalg.inv(H), dtype=DT)
    return cpo_step(
        torch.tensor(g, dtype=DT),
        torch.tensor(B, dtype=DT),
        torch.tensor(c, dtype=DT),
        delta,
        hinv=lambda v: Hinv @ v,
        **kw,
    )


def rel_err(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-300))


# ------------------------------------------------------------------ random instances vs cvxpy


def test_random_instances_match_cvxpy():
    rng = np.random.default_rng(2024)
    seen = {"feasible": 0, "infeasible": 0, "violated_but_feasible": 0, "inactive": 0}
    seen_active = set()
    n_done = 0
    for K in (1, 2, 5):
        done_k = 0
        while done_k < 20:
            g, B, c, H, delta = random_instance(rng, K)
            st_mn, x_mn = cvx_min_norm(B, c, H)
            assert st_mn == "optimal"  # random B has full row rank: polyhedron non-empty
            mn_quad = 0.5 * x_mn @ H @ x_mn
            if abs(mn_quad - delta) < 0.02 * delta:
                continue  # too close to the feasibility boundary for a solver to decide
            status, x_ref = cvx_cpo(g, B, c, H, delta)
            res = run_cpo(g, B, c, H, delta)
            x = res.step.numpy()
            assert np.isfinite(x).all()
            assert res.n_solves == K + 1
            if mn_quad < delta:
                assert status.startswith("optimal"), status
                assert res.status == FEASIBLE
                assert rel_err(x, x_ref) <= 1e-4, (K, res.active)
                # consistent predictions and the dual representation x = −(1/λ)H⁻¹(g + Bᵀν)
                assert res.dual.kkt_residual < 1e-9
                assert res.predicted_kl == pytest.approx(0.5 * x @ H @ x, rel=1e-9)
                assert res.predicted_kl <= delta * (1 + 1e-9)
                np.testing.assert_allclose(res.predicted_constraints.numpy(), B @ x + c, atol=1e-10)
                assert (B @ x + c <= 1e-9 * np.abs(c).max()).all()
                assert res.lam > 0 and (res.nu.numpy() >= 0).all()
                x_dual = -np.linalg.solve(H, g + B.T @ res.nu.numpy()) / res.lam
                assert rel_err(x_dual, x) < 1e-8
                seen["feasible"] += 1
                seen["violated_but_feasible"] += int((c > 0).any())
                slack = -(B @ x_ref + c)
                seen["inactive"] += int((slack > 1e-3 * np.abs(c)).any())
                seen_active.add(len(res.active))
                # the active set is where the constraints bind
                bind = np.flatnonzero(slack < 1e-6 * np.abs(c).max())
                assert set(res.active) == set(bind.tolist())
            else:
                assert status == "infeasible", status
                assert res.status == INFEASIBLE
                # recovery = H-closest point of the polyhedron, scaled onto the trust region
                x_rec = math.sqrt(delta / mn_quad) * x_mn
                assert rel_err(x, x_rec) <= 1e-4
                assert 0.5 * x @ H @ x == pytest.approx(delta, rel=1e-9)
                h = B @ x + c
                violated = c > 0
                assert (h[violated] < c[violated]).all()  # violated ones reduced...
                tau = math.sqrt(delta / mn_quad)
                assert (h <= (1 - tau) * c + 1e-10).all()  # ...proportionally, rest stay put
                assert (h[~violated] <= 1e-12).all()
                # x_rec = −H⁻¹Bᵀν with ν ≥ 0
                np.testing.assert_allclose(
                    -np.linalg.solve(H, B.T @ res.nu.numpy()), x, rtol=1e-8, atol=1e-12
                )
                assert (res.nu.numpy() >= 0).all()
                seen["infeasible"] += 1
            done_k += 1
            n_done += 1
    assert n_done == 60
    # the random family covers every regime
    assert seen["feasible"] >= 30 and seen["infeasible"] >= 5, seen
    assert seen["violated_but_feasible"] >= 5 and seen["inactive"] >= 10, seen
    assert {0, 1, 2} <= seen_active, seen_active


# ------------------------------------------------------------------ K = 1 closed form


def test_k1_matches_achiam_closed_form():
    rng = np.random.default_rng(7)
    cases = set()
    for _ in range(300):
        n = int(rng.integers(4, 12))
        g, B, c, H, delta = random_instance(rng, 1, n=n, c_range=(-3.0, 1.5))
        Hi = np.linalg.inv(H)
        b = B[0]
        q, r, s = g @ Hi @ g, b @ Hi @ g, b @ Hi @ b
        case, lam, nu = achiam_k1(q, r, s, c[0], delta)
        if c[0] < 0 and 2 * delta - c[0] ** 2 / s < 0:
            case = "plane_outside"
        cases.add(case)
        res = run_cpo(g, B, c, H, delta)
        dual = solve_cpo_dual(q, [r], [[s]], c, delta)
        if case == "infeasible":
            x_ref = -math.sqrt(2 * delta / s) * Hi @ b
            assert res.status == INFEASIBLE and dual.status == INFEASIBLE
        else:
            x_ref = -(Hi @ (g + nu * b)) / lam
            assert res.status == FEASIBLE
            assert dual.lam == pytest.approx(lam, rel=1e-9)
            assert dual.nu.item() == pytest.approx(nu, rel=1e-8, abs=1e-12 * lam)
            assert (dual.active == (0,)) == (case == "active")
        assert rel_err(res.step.numpy(), x_ref) < 1e-9
    assert cases == {"infeasible", "active", "inactive", "plane_outside"}, cases


# ------------------------------------------------------------------ full space, CG, K = 0


def test_cpo_step_with_fvp_and_cg_matches_exact_inverse():
    rng = np.random.default_rng(3)
    g, B, c, H, delta = random_instance(rng, 5, n=15, c_range=(-1.0, 0.3))
    exact = run_cpo(g, B, c, H, delta)
    Ht = torch.tensor(H, dtype=DT)
    calls = {"n": 0}

    def fvp(v):
        calls["n"] += 1
        return Ht @ v

    res = cpo_step(
        torch.tensor(g, dtype=DT),
        list(torch.tensor(B, dtype=DT)),  # sequence of rows is accepted too
        c.tolist(),
        delta,
        fvp=fvp,
        cg_iters=60,
        cg_residual_tol=1e-28,
    )
    assert res.n_solves == 6 and calls["n"] <= 6 * 60
    assert rel_err(res.step.numpy(), exact.step.numpy()) < 1e-7
    assert res.status == exact.status and res.active == exact.active
    torch.testing.assert_close(res.hinv_B, torch.linalg.solve(Ht, torch.tensor(B, dtype=DT).T).T)


def test_k0_is_the_trpo_step():
    rng = np.random.default_rng(4)
    g, _, _, H, delta = random_instance(rng, 1)
    res = cpo_step(
        torch.tensor(g), torch.zeros(0, g.size, dtype=DT), torch.zeros(0), delta, hinv=None,
        fvp=lambda v: torch.tensor(H) @ v, cg_iters=100, cg_residual_tol=1e-30,
    )  # fmt: skip
    Hig = np.linalg.solve(H, g)
    x_ref = -math.sqrt(2 * delta / (g @ Hig)) * Hig
    assert res.status == FEASIBLE and res.n_solves == 1
    assert rel_err(res.step.numpy(), x_ref) < 1e-9
    with pytest.raises(ValueError, match="exactly one"):
        cpo_step(torch.tensor(g), torch.zeros(0, g.size), [], delta)


def test_scale_invariance_of_g_and_b():
    """Scaling g (or a constraint row with its c) does not change the optimum."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        g, B, c, H, delta = random_instance(rng, 2, c_range=(-1.0, 0.5))
        base = run_cpo(g, B, c, H, delta).step.numpy()
        tiny = run_cpo(1e-9 * g, B, c, H, delta).step.numpy()
        huge = run_cpo(g, 1e6 * B, 1e6 * c, H, delta).step.numpy()
        assert rel_err(tiny, base) < 1e-8 and rel_err(huge, base) < 1e-8


def test_paper_sized_k11_matches_cvxpy():
    """K = 11 (the paper's constraint count), several constraints binding at once."""
    rng = np.random.default_rng(6)
    n_active = []
    for _ in range(4):
        g, B, c, H, delta = random_instance(rng, 11, n=30, c_range=(-1.0, 0.15))
        status, x_ref = cvx_cpo(g, B, c, H, delta)
        res = run_cpo(g, B, c, H, delta)
        if not status.startswith("optimal"):  # "optimal_inaccurate" still gives ~1e-8 here
            assert status == "infeasible" and res.status == INFEASIBLE
            continue
        assert res.status == FEASIBLE and rel_err(res.step.numpy(), x_ref) <= 1e-4
        assert res.dual.kkt_residual < 1e-9
        n_active.append(len(res.active))
    assert len(n_active) >= 2 and max(n_active) >= 2, n_active


def test_float32_inputs_keep_dtype():
    rng = np.random.default_rng(8)
    g, B, c, H, delta = random_instance(rng, 3, n=12, c_range=(-1.0, 0.3))
    Ht = torch.tensor(H, dtype=torch.float32)
    res = cpo_step(
        torch.tensor(g, dtype=torch.float32),
        torch.tensor(B, dtype=torch.float32),
        torch.tensor(c, dtype=torch.float32),
        delta,
        fvp=lambda v: Ht @ v,
        cg_iters=40,
        cg_residual_tol=1e-12,
    )
    assert res.step.dtype == torch.float32
    assert rel_err(res.step.numpy(), run_cpo(g, B, c, H, delta).step.numpy()) < 1e-4


# ------------------------------------------------------------------ degenerate cases


def _objective_matches_cvxpy(g, B, c, H, delta, res):
    status, x_ref = cvx_cpo(g, B, c, H, delta)
    assert status == "optimal"
    x = res.step.numpy()
    assert np.isfinite(x).all() and res.status == FEASIBLE
    assert 0.5 * x @ H @ x <= delta * (1 + 1e-8)
    assert (B @ x + c <= 1e-8).all()
    assert g @ x <= g @ x_ref + 1e-7 * max(1.0, abs(g @ x_ref))
    return x, x_ref


def test_duplicate_and_parallel_constraints():
    rng = np.random.default_rng(11)
    g, B1, c1, H, delta = random_instance(rng, 1, n=8, c_range=(-0.5, 0.5))
    single = run_cpo(g, B1, c1, H, delta).step.numpy()
    # identical duplicate, and the same half-space written with a 2× row
    for B, c in [
        (np.vstack([B1, B1]), np.r_[c1, c1]),
        (np.vstack([B1, 2 * B1]), np.r_[c1, 2 * c1]),
    ]:
        res = run_cpo(g, B, c, H, delta)
        assert rel_err(res.step.numpy(), single) < 1e-8
        _objective_matches_cvxpy(g, B, c, H, delta, res)
    # a parallel but looser copy is irrelevant; a tighter copy dominates
    looser = run_cpo(g, np.vstack([B1, B1]), np.r_[c1, c1 - 0.05], H, delta).step.numpy()
    assert rel_err(looser, single) < 1e-8
    tighter = run_cpo(g, np.vstack([B1, B1]), np.r_[c1, c1 + 0.01], H, delta)
    assert rel_err(tighter.step.numpy(), run_cpo(g, B1, c1 + 0.01, H, delta).step.numpy()) < 1e-8
    # five constraints spanning only two directions (S has rank 2)
    B0 = rng.normal(size=(2, 8))
    mix = rng.normal(size=(5, 2))
    B = mix @ B0
    s = np.einsum("ki,ij,kj->k", B, np.linalg.inv(H), B)
    c = -0.6 * np.sqrt(2 * delta * s)
    res = run_cpo(g, B, c, H, delta)
    x, x_ref = _objective_matches_cvxpy(g, B, c, H, delta, res)
    assert rel_err(x, x_ref) < 1e-4


def test_zero_constraint_gradients():
    rng = np.random.default_rng(12)
    g, B, c, H, delta = random_instance(rng, 2, n=10, c_range=(-0.8, -0.2))
    base = run_cpo(g, B, c, H, delta).step.numpy()
    Z = np.zeros((1, 10))
    # b = 0, c ≤ 0: the constraint (c ≤ 0) always holds and changes nothing
    for cz in (-0.3, 0.0):
        res = run_cpo(g, np.vstack([B, Z]), np.r_[c, cz], H, delta)
        assert res.status == FEASIBLE and rel_err(res.step.numpy(), base) < 1e-9
    # b = 0, c > 0: cannot be fixed to first order -> infeasible, finite recovery that
    # descends the other violated constraints (here: constraint 0, made violated)
    c_viol = c.copy()
    c_viol[0] = 0.01
    res = run_cpo(g, np.vstack([B, Z]), np.r_[c_viol, 0.2], H, delta)
    x = res.step.numpy()
    assert res.status == INFEASIBLE and np.isfinite(x).all()
    assert (B @ x + c_viol)[0] < c_viol[0]
    assert 0.5 * x @ H @ x == pytest.approx(delta, rel=1e-9)
    # all-zero B and g: nothing to do, no NaN
    res = run_cpo(np.zeros(10), np.zeros((2, 10)), np.array([-1.0, 0.0]), H, delta)
    assert res.status == FEASIBLE and torch.equal(res.step, torch.zeros(10, dtype=DT))


def test_zero_objective_gradient():
    rng = np.random.default_rng(13)
    _, B, c, H, delta = random_instance(rng, 3, n=9, c_range=(-1.0, -0.1))
    g0 = np.zeros(9)
    res = run_cpo(g0, B, c, H, delta)  # all satisfied: stay put
    assert res.status == FEASIBLE and np.abs(res.step.numpy()).max() == 0.0
    c2 = c.copy()
    c2[:2] = 0.3 * np.sqrt(2 * delta * np.einsum("ki,ij,kj->k", B, np.linalg.inv(H), B))[:2]
    res = run_cpo(g0, B, c2, H, delta)  # violated but reachable: the min-norm feasible point
    st, x_mn = cvx_min_norm(B, c2, H)
    assert st == "optimal" and res.status == FEASIBLE
    assert rel_err(res.step.numpy(), x_mn) < 1e-4
    assert res.lam == 0.0 and np.isfinite(res.nu.numpy()).all()


def test_objective_parallel_to_constraint_is_degenerate_but_finite():
    rng = np.random.default_rng(14)
    _, B, c, H, delta = random_instance(rng, 2, n=7, c_range=(-0.5, -0.4))
    s0 = B[0] @ np.linalg.solve(H, B[0])
    c[0] = 0.3 * math.sqrt(2 * delta * s0)  # violated, reachable
    g = -2.0 * B[0]  # minimising gᵀx = maximising 2·b₀ᵀx: flat on the plane b₀ᵀx = −c₀
    res = run_cpo(g, B, c, H, delta)
    x, _ = _objective_matches_cvxpy(g, B, c, H, delta, res)
    assert res.dual.degenerate and res.lam == 0.0
    assert (B @ x + c)[0] == pytest.approx(0.0, abs=1e-10)
    # minimum-norm tie-break: x is the H-closest point of the plane b₀ᵀx = −c₀
    Hib = np.linalg.solve(H, B[0])
    np.testing.assert_allclose(x, -c[0] * Hib / s0, rtol=1e-8)


def test_trust_region_tangent_to_constraint_plane():
    """c = √(2δs): the only feasible point is where the plane touches the trust region
    (no KKT multipliers exist there); the step is that point, continuous with recovery."""
    rng = np.random.default_rng(16)
    g, B, _, H, delta = random_instance(rng, 1, n=6)
    Hib = np.linalg.solve(H, B[0])
    s = B[0] @ Hib
    x_touch = -math.sqrt(2 * delta / s) * Hib
    res = run_cpo(g, B, np.array([math.sqrt(2 * delta * s)]), H, delta)
    assert res.status == FEASIBLE and math.isfinite(res.lam)
    assert rel_err(res.step.numpy(), x_touch) < 1e-7
    over = run_cpo(g, B, np.array([math.sqrt(2 * delta * s) * (1 + 1e-6)]), H, delta)
    assert over.status == INFEASIBLE and rel_err(over.step.numpy(), x_touch) < 1e-9


def test_contradictory_linearisations():
    """Empty polyhedron (b and −b both need to decrease): the recovery descends the sum of
    violated constraints and never returns NaN."""
    rng = np.random.default_rng(15)
    g, B, _, H, delta = random_instance(rng, 2, n=8)
    b1, b2 = B
    res = run_cpo(g, np.vstack([b1, -b1]), np.array([0.1, 0.1]), H, delta)
    assert res.status == INFEASIBLE and torch.equal(res.step, torch.zeros(8, dtype=DT))
    res = run_cpo(g, np.vstack([b1, -b1, b2]), np.array([0.1, 0.1, 0.3]), H, delta)
    Hib2 = np.linalg.solve(H, b2)
    x_ref = -math.sqrt(2 * delta / (b2 @ Hib2)) * Hib2
    assert res.status == INFEASIBLE and rel_err(res.step.numpy(), x_ref) < 1e-9


def test_projected_solver_validates_inputs():
    with pytest.raises(ValueError, match="delta"):
        solve_cpo_dual(1.0, [0.0], [[1.0]], [0.0], 0.0)
    with pytest.raises(ValueError, match="finite"):
        solve_cpo_dual(1.0, [math.nan], [[1.0]], [0.0], 0.01)


# ------------------------------------------------------------------ NNLS / least distance


def test_nnls_matches_scipy():
    rng = np.random.default_rng(21)
    for _ in range(40):
        m, n = int(rng.integers(2, 12)), int(rng.integers(1, 12))
        A = rng.normal(size=(m, n))
        b = rng.normal(size=m)
        x = nnls(A, b)
        x_ref, _ = scipy.optimize.nnls(A, b)
        assert (x >= 0).all()
        assert np.linalg.norm(A @ x - b) == pytest.approx(np.linalg.norm(A @ x_ref - b), abs=1e-10)


def test_ldp_min_norm_and_infeasibility():
    rng = np.random.default_rng(22)
    for _ in range(20):
        G = rng.normal(size=(4, 6))
        h = rng.normal(size=4)
        z, mu = ldp(G, h)
        zc = cp.Variable(6)
        _solve(cp.Problem(cp.Minimize(cp.sum_squares(zc)), [G @ zc >= h]))
        np.testing.assert_allclose(z, zc.value, atol=1e-6)
        np.testing.assert_allclose(G.T @ mu, z, atol=1e-10)  # z = Gᵀμ, μ ≥ 0
        assert (mu >= 0).all()
    z, _ = ldp(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0]))  # x ≥ 1 and x ≤ −1
    assert z is None
