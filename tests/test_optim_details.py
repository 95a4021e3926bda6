"""The trust-region building blocks' contracts that the mutation run (``make mutation``) found
untested: documented defaults, error messages that name the value, the non-positive-curvature
exit of CG, the Fisher sub-sample's size and the kl_fn call forms, the line search's counting
and result fields, and each acceptance criterion's boundary, name and defaults."""

import pytest
import torch

from torchrl_cmdp.optim import (
    FisherVectorProduct,
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    flat_params,
    set_flat_params_,
)
from torchrl_cmdp.optim.fisher import _accepts_positional
from torchrl_cmdp.optim.line_search import (
    AllOf,
    AllPositive,
    ConstraintsSatisfied,
    KLWithin,
    ObjectiveImproved,
    _name,
    _scalar,
    backtracking_line_search,
)

F64 = torch.float64


def _spd(n: int, cond: float, seed: int = 0) -> torch.Tensor:
    """An SPD matrix with eigenvalues spread log-uniformly over [1, cond]."""
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=F64))
    return q @ torch.diag(torch.logspace(0, torch.log10(torch.tensor(cond)), n, dtype=F64)) @ q.T


# ---------------------------------------------------------------- conjugate gradient
def test_cg_default_is_ten_iterations_and_a_tight_residual():
    A = _spd(12, 1e4)
    b = torch.randn(12, generator=torch.Generator().manual_seed(1), dtype=F64)
    x10 = conjugate_gradient(lambda v: A @ v, b)
    assert torch.equal(x10, conjugate_gradient(lambda v: A @ v, b, iters=10))
    assert not torch.equal(x10, conjugate_gradient(lambda v: A @ v, b, iters=11))
    # a well-conditioned system converges to the solution within the default residual 1e-10
    B = _spd(5, 3.0)
    c = 10 * torch.ones(5, dtype=F64)  # ‖r₀‖² = 500: a loose tolerance would stop at once
    torch.testing.assert_close(
        conjugate_gradient(lambda v: B @ v, c), torch.linalg.solve(B, c), rtol=1e-8, atol=1e-8
    )


def test_cg_stops_at_non_positive_curvature_and_returns_the_iterate():
    neg = torch.diag(torch.tensor([1.0, -1.0], dtype=F64))
    b = torch.tensor([0.0, 1.0], dtype=F64)  # p₀ = b: pᵀAp = −1 < 0 → stop before stepping
    x = conjugate_gradient(lambda v: neg @ v, b)
    assert x is not None and torch.equal(x, torch.zeros(2, dtype=F64))
    flat = torch.diag(torch.tensor([1.0, 0.0], dtype=F64))  # pᵀAp = 0 exactly: no 1/0 step
    x = conjugate_gradient(lambda v: flat @ v, b)
    assert torch.equal(x, torch.zeros(2, dtype=F64))
    # zero iterations are allowed: x₀ = 0
    assert torch.equal(conjugate_gradient(lambda v: v, b, iters=0), torch.zeros(2, dtype=F64))


def test_cg_errors_name_the_value():
    with pytest.raises(ValueError, match=r"b must be 1-D, got shape \(2, 1\)"):
        conjugate_gradient(lambda v: v, torch.ones(2, 1))
    with pytest.raises(ValueError, match="iters must be >= 0, got -1"):
        conjugate_gradient(lambda v: v, torch.ones(2), iters=-1)


# ---------------------------------------------------------------- flat helpers
def test_flat_helpers_defaults_and_messages():
    assert flat_params([]).shape == (0,)
    with pytest.raises(ValueError, match=r"flat must be 1-D, got shape \(1, 3\)"):
        set_flat_params_([torch.zeros(3)], torch.zeros(1, 3))
    w = torch.ones(3, requires_grad=True)
    g = flat_grad((w**2).sum(), [w])
    assert not g.requires_grad  # create_graph defaults to False
    assert flat_grad((w**2).sum(), [w], create_graph=True).requires_grad
    with pytest.raises(ValueError, match=r"output must be a scalar, got shape \(3,\)"):
        flat_grad(w * 2, [w])
    with pytest.raises(
        RuntimeError, match=r"^output does not require grad and allow_unused=False\.$"
    ):
        flat_grad(torch.tensor(1.0), [w], allow_unused=False)


# ---------------------------------------------------------------- Fisher-vector products
def _quadratic_kl(H: torch.Tensor):
    """θ ↦ ½ (θ − θ₀)ᵀ H (θ − θ₀): its Hessian at θ₀ is H (a KL-like function, 0 at θ₀)."""
    theta = torch.zeros(H.shape[0], dtype=F64, requires_grad=True)

    def kl(indices=None):
        return 0.5 * theta @ H @ theta

    return theta, kl


def test_fvp_damping_dtype_and_shape_message():
    H = _spd(4, 10.0)
    theta, kl = _quadratic_kl(H)
    v = torch.tensor([1.0, -2.0, 0.5, 3.0], dtype=F64)
    torch.testing.assert_close(fisher_vector_product(kl, [theta], v, damping=0.5), H @ v + 0.5 * v)
    fvp = FisherVectorProduct(kl, [theta], damping=0.0)
    out = fvp(v.float())  # a float32 vector on float64 parameters: computed in float64
    assert out.dtype == F64
    torch.testing.assert_close(out, H @ v.float().double())
    with pytest.raises(ValueError, match=r"v must have shape \(4,\), got \(3,\)"):
        fvp(torch.ones(3, dtype=F64))


def test_fvp_subsample_size_and_kl_fn_call_forms():
    H = _spd(3, 5.0)
    theta, kl = _quadratic_kl(H)
    seen = []

    def kl_rows(indices):  # positional, no default: must be called with the rows
        seen.append(indices)
        return kl()

    fvp = FisherVectorProduct(kl_rows, [theta], subsample=0.05, batch_size=10)
    assert fvp.subsample == 0.05
    assert fvp.indices.numel() == 1 and seen[-1].numel() == 1  # ⌈0.05·10⌉ = 1 row
    one = FisherVectorProduct(kl_rows, [theta], subsample=0.5, batch_size=1)  # 1 row is enough
    assert one.indices.tolist() == [0]
    FisherVectorProduct(kl_rows, [theta])  # the whole batch: called as kl_fn(None)
    assert seen[-1] is None
    with pytest.raises(
        ValueError, match=r"^subsample < 1 needs a kl_fn\(indices\) that accepts the rows\.$"
    ):
        FisherVectorProduct(lambda: kl(), [theta], subsample=0.5, batch_size=4)
    with pytest.raises(ValueError, match=r"kl_fn must return a scalar, got shape \(2,\)"):
        FisherVectorProduct(lambda idx=None: torch.stack([kl(), kl()]), [theta])
    # a C callable without an inspectable signature is assumed to take the indices
    assert _accepts_positional(min) and not _accepts_positional(lambda: 0)


# ---------------------------------------------------------------- the line search
def _search(evaluate_values, **kw):
    """A 1-parameter search whose candidates' objectives are ``evaluate_values`` in order."""
    p = torch.zeros(1, dtype=F64)
    it = iter(evaluate_values)
    grad_flags = []

    def evaluate():
        grad_flags.append(torch.is_grad_enabled())
        return {"objective": next(it), "kl": 0.0}

    res = backtracking_line_search([p], torch.ones(1, dtype=F64), evaluate,
                                   ObjectiveImproved(), **kw)  # fmt: skip
    return res, p, grad_flags


def test_line_search_defaults_counts_and_result_fields():
    # reference 0, then every candidate worse: rejected after the default 10 candidates
    res, p, flags = _search([0.0] + [-1.0] * 30)
    assert res.accepted is False and res.step_fraction == 0.0
    assert res.n_evals == 11 and len(res.info["history"]) == 10
    assert res.info["reference"] == {"objective": 0.0, "kl": 0.0}
    assert torch.equal(p, torch.zeros(1, dtype=F64))
    assert not any(flags)  # evaluate runs under no_grad by default
    # accepted at the fourth candidate: 1 reference + 4 evaluations; the reference rides along
    res, p, _ = _search([0.0, -1.0, -1.0, -1.0, 2.0])
    assert res.accepted is True and res.n_evals == 5
    assert res.step_fraction == pytest.approx(0.8**3)
    assert res.info["reference"]["objective"] == 0.0
    assert float(p) == pytest.approx(0.8**3)
    _, _, flags = _search([0.0, 1.0], no_grad=False)
    assert all(flags)
    res, _, _ = _search([0.0, -1.0, 5.0], max_backtracks=1)  # one candidate only
    assert res.accepted is False and res.n_evals == 2
    # a float32 step on float64 parameters is scaled in float64: θ = 0.8 · Δ exactly
    p = torch.zeros(1, dtype=F64)
    values = iter([0.0, -1.0, 1.0])
    step = torch.tensor([0.1], dtype=torch.float32)
    backtracking_line_search([p], step, lambda: {"objective": next(values)}, ObjectiveImproved())
    assert float(p) == 0.8 * float(step)  # float32 arithmetic would round 0.8·0.1f first


def test_line_search_argument_messages():
    p = torch.zeros(1)
    ev = lambda: {"objective": 0.0}  # noqa: E731
    with pytest.raises(ValueError, match="max_backtracks must be an integer >= 1, got 0"):
        backtracking_line_search([p], torch.ones(1), ev, ObjectiveImproved(), max_backtracks=0)
    with pytest.raises(ValueError, match=r"decay must lie in \(0, 1\), got 0.0"):
        backtracking_line_search([p], torch.ones(1), ev, ObjectiveImproved(), decay=0.0)
    with pytest.raises(ValueError, match=r"^accept needs at least one criterion\.$"):
        backtracking_line_search([p], torch.ones(1), ev, [])


# ---------------------------------------------------------------- acceptance criteria
def test_scalar_reads_python_floats_in_double_precision():
    assert _scalar(0.1) == 0.1  # not float32's 0.10000000149
    with pytest.raises(ValueError, match=r"expected a scalar, got shape \(2,\)"):
        _scalar(torch.ones(2))


def test_kl_within_boundary_name_and_message():
    assert KLWithin(0.0)({"kl": 0.0}, {})  # a zero bound is allowed and inclusive
    assert KLWithin(0.01).name == "KLWithin(0.01)"
    assert KLWithin(0.1)({"kl": 0.1 - 1e-12}, {})  # judged in double precision
    with pytest.raises(ValueError, match="max_kl must be >= 0, got -1"):
        KLWithin(-1)


def test_objective_improved_boundaries_defaults_and_name():
    ref = {"objective": 1.0}
    assert ObjectiveImproved()({"objective": 1.0}, ref)  # min_ratio 0, no decrease: accepted
    strict = ObjectiveImproved(strict=True)
    assert strict({"objective": 1.5}, ref) and not strict({"objective": 1.0}, ref)
    # expected improvement 1 of the full step, min_ratio 0.5: Δf ≥ 0.5·1·β^k
    crit = ObjectiveImproved(0.5, expected_improvement=1.0)
    assert crit({"objective": 1.5}, ref)  # no step_fraction given: the full step (β^0 = 1)
    assert crit({"objective": 1.5, "step_fraction": 1.0}, ref)  # exactly on the bound
    assert not crit({"objective": 1.25, "step_fraction": 1.0}, ref)
    assert crit({"objective": 1.25, "step_fraction": 0.5}, ref)
    strict_ratio = ObjectiveImproved(0.0, expected_improvement=1.0, strict=True)
    assert strict_ratio({"objective": 1.5}, ref)  # Δf = 0.5 > 0
    assert ObjectiveImproved().name == "ObjectiveImproved(min_ratio=0)"
    with pytest.raises(ValueError, match="min_ratio must be >= 0, got -0.5"):
        ObjectiveImproved(-0.5)


def test_default_keys_names_and_messages_of_the_other_criteria():
    assert AllPositive()({"barrier_args": torch.tensor([0.1, 2.0])}, {})
    assert not AllPositive()({"barrier_args": torch.tensor([0.1, 0.0])}, {})
    cs = ConstraintsSatisfied()
    assert cs.name == "ConstraintsSatisfied('constraint_values')"
    assert cs({"constraint_values": torch.tensor([-0.1])}, {})
    with pytest.raises(ValueError, match="constraint_values: candidate has 2 values, reference 1"):
        cs({"constraint_values": torch.zeros(2)}, {"constraint_values": torch.zeros(1)})
    both = AllOf(KLWithin(0.01), ObjectiveImproved())
    assert both.name == "AllOf(KLWithin(0.01), ObjectiveImproved(min_ratio=0))"
    # AllOf hands each criterion the reference (ObjectiveImproved reads it)
    assert both({"kl": 0.0, "objective": 2.0}, {"objective": 1.0})
    assert not both({"kl": 0.0, "objective": 0.5}, {"objective": 1.0})
    with pytest.raises(ValueError, match=r"^AllOf needs at least one criterion\.$"):
        AllOf()

    def unnamed(candidate, reference):
        return True

    assert _name(unnamed) == repr(unnamed)  # a criterion without .name: its repr
