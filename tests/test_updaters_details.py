"""The policy updaters (``torchrl_cmdp.optim.updaters``) against hand and closed-form values.

Most tests drive the updaters with small stub losses whose objective, KL (hence Fisher matrix),
cost surrogates and barrier arguments are explicit quadratics / linear maps of ``d = θ − θ_i``,
so the natural-gradient step, the CPO step, the line search's backtracking count and every
returned diagnostic have exact reference values. One test checks the TRPO step on a real
``IPOLoss`` and Gaussian actor against an explicit Fisher matrix (double-backprop Hessian of the
KL)."""

import math
import re

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_cmdp import ConstraintSet
from torchrl_cmdp.modules import make_gaussian_actor
from torchrl_cmdp.objectives import IPOLoss
from torchrl_cmdp.optim import (
    UPDATE_DIAGNOSTICS,
    CPOUpdater,
    FirstOrderUpdater,
    TrustRegionUpdater,
    flat_params,
)

F64 = torch.float64
TRPO_KEYS = {
    "accepted",
    "step_fraction",
    "line_search_evals",
    "expected_improvement",
    "kl",
    "objective",
    "grad_norm",
    "fvp_calls",
}
CPO_KEYS = {"accepted", "step_fraction", "infeasible", "kl", "objective", "cg_solves", "fvp_calls"}
FO_KEYS = {"accepted", "kl", "objective", "gradient_steps"}


# ---------------------------------------------------------------- stub losses
class _Net(nn.Module):
    def __init__(self, theta: torch.Tensor) -> None:
        super().__init__()
        self.theta = nn.Parameter(theta.clone())
        # a frozen parameter: never part of the step (nor of the flat vectors)
        self.frozen = nn.Parameter(torch.full((2,), 7.0, dtype=F64), requires_grad=False)


class QuadLoss(nn.Module):
    """Maximised objective ``f0 + gᵀd − ½·curv·‖d‖² (+ eᵀd as loss_entropy = −eᵀd)``,
    ``kl(td) = ½ dᵀFd · mean(td["w"])`` (its Hessian: ``F·mean(w)``), ``d = θ − θ_i``; the
    reported ``kl`` is ``kl_report`` times that. Records every call in ``events``."""

    def __init__(self, g, F, *, curv=0.0, f0=0.0, entropy=None, kl_report=1.0, theta0=None):
        super().__init__()
        n = g.numel()
        theta0 = torch.linspace(0.25, 0.75, n, dtype=F64) if theta0 is None else theta0
        self.actor_network = _Net(theta0)
        self.g, self.F, self.curv, self.f0 = g, F, curv, f0
        self.entropy, self.kl_report = entropy, kl_report
        self.one = torch.ones(n, dtype=F64)  # d = (θ − θ_i)·1: a node with saved tensors
        self.events = []
        self.theta_i = None

    def begin_update(self, td):
        self.events.append(("begin", tuple(td.batch_size)))
        self.theta_i = self.actor_network.theta.detach().clone()

    def _d(self):
        return (self.actor_network.theta - self.theta_i) * self.one

    def _kl(self, td):
        d = self._d()
        return 0.5 * (d @ self.F @ d) * td["w"].mean()

    def kl(self, td):
        self.events.append(("kl", tuple(td.batch_size), torch.is_grad_enabled()))
        return self._kl(td)

    def forward(self, td):
        self.events.append(("forward", tuple(td.batch_size), torch.is_grad_enabled()))
        d = self._d()
        f = self.f0 + self.g @ d - 0.5 * self.curv * (d @ d)
        out = {"loss_objective": -f, "kl": self.kl_report * self._kl(td).detach()}
        if self.entropy is not None:
            out["loss_entropy"] = -(self.entropy @ d)
        out.update(self.extra(td, d))
        return TensorDict(out, [])

    def extra(self, td, d):
        return {}

    def count(self, kind):
        return sum(e[0] == kind for e in self.events)


class BarrierQuad(QuadLoss):
    """A :class:`BarrierLoss`: barrier argument ``(a0 − aᵀd)·mean(w)``. It also reports a
    ``surrogate_cost`` without being a ``ConstrainedSurrogateLoss`` (no limits)."""

    def __init__(self, g, F, *, a, a0, num_barriers=1, **kw):
        super().__init__(g, F, **kw)
        self.a, self.a0, self.num_barriers = a, a0, num_barriers
        self.feasibility_calls = 0

    def extra(self, td, d):
        return {
            "barrier_arg": (self.a0 - self.a @ d).reshape(1).detach(),
            "surrogate_cost": torch.zeros(1, dtype=F64),
        }

    def feasibility(self, td, out):
        self.feasibility_calls += 1
        return out["barrier_arg"] * td["w"].mean()


class CPOQuad(QuadLoss):
    """A :class:`ConstrainedSurrogateLoss`: ``surrogate_cost = J + Bd − ½·cost_curv·‖d‖²``,
    ``constraint_gap = J − limits``."""

    def __init__(self, g, F, *, B, J, limits, cost_curv=0.0, **kw):
        super().__init__(g, F, **kw)
        self.B, self.J, self.cost_curv = B, J, cost_curv
        self.num_constraints = B.shape[0]
        self.discounted_limits = limits

    def extra(self, td, d):
        cost = self.J + self.B @ d - 0.5 * self.cost_curv * (d @ d)
        return {"surrogate_cost": cost, "constraint_gap": self.J - self.discounted_limits}


def _td(n=8, w=None, shape=None):
    w = torch.ones(n, dtype=F64) if w is None else w
    td = TensorDict({"w": w, "idx": torch.arange(n)}, [n])
    return td if shape is None else td.reshape(*shape)


def _spd(n, seed=0):
    gen = torch.Generator().manual_seed(seed)
    m = torch.randn(n, n, generator=gen, dtype=F64)
    return m @ m.T / n + 0.5 * torch.eye(n, dtype=F64)


def _theta(loss):
    return loss.actor_network.theta.detach().clone()


def _natural_step(g, A, delta):
    """``sqrt(2δ / gᵀA⁻¹g) · A⁻¹g`` with an explicit solve."""
    s = torch.linalg.solve(A, g)
    return s * math.sqrt(2 * delta / float(g @ s))


G3 = torch.tensor([0.3, -0.2, 0.4], dtype=F64)  # gᵀA⁻¹g < 1 (a clamp at 1 would show)


# ---------------------------------------------------------------- TrustRegionUpdater
def test_trpo_step_is_the_closed_form_natural_gradient_step():
    F = _spd(3)
    loss = QuadLoss(G3, F, f0=0.25)
    up = TrustRegionUpdater(loss, max_kl=0.02, damping=0.1)
    theta_i = _theta(loss)
    info = up.step(_td(8, shape=(2, 4)))
    A = F + 0.1 * torch.eye(3, dtype=F64)
    step = _natural_step(G3, A, 0.02)
    torch.testing.assert_close(_theta(loss) - theta_i, step, rtol=1e-9, atol=1e-12)
    assert set(info) == TRPO_KEYS and set(UPDATE_DIAGNOSTICS) <= set(info)
    assert all(type(v) is float for v in info.values())
    assert info["accepted"] == 1.0 and info["step_fraction"] == 1.0
    assert info["line_search_evals"] == 1.0  # the reference is the begin-of-step loss
    assert info["expected_improvement"] == pytest.approx(float(G3 @ step), rel=1e-9)
    assert info["objective"] == pytest.approx(0.25 + float(G3 @ step), rel=1e-9)
    assert info["kl"] == pytest.approx(0.5 * float(step @ F @ step), rel=1e-9)
    assert info["grad_norm"] == pytest.approx(float(G3.norm()), rel=1e-12)
    assert info["fvp_calls"] == 4.0  # 3 CG iterations (exact in 3-D) + the sᵀHs product
    # begin_update once, on the flattened batch, before anything else
    assert loss.events[0] == ("begin", (8,)) and loss.count("begin") == 1
    assert all(e[1] == (8,) for e in loss.events)
    assert loss.count("forward") == 2  # θ_i (gradient and reference) + one candidate
    # the frozen parameter is not stepped
    assert torch.equal(loss.actor_network.frozen, torch.full((2,), 7.0, dtype=F64))


def test_trpo_cg_iters_bounds_the_solve():
    # one CG iteration from 0: s = (gᵀg / gᵀAg)·g, so the step lies along g
    F = _spd(3, seed=1)
    loss = QuadLoss(G3, F)
    up = TrustRegionUpdater(loss, max_kl=0.01, damping=0.05, cg_iters=1)
    theta_i = _theta(loss)
    info = up.step(_td())
    A = F + 0.05 * torch.eye(3, dtype=F64)
    step = G3 * math.sqrt(2 * 0.01 / float(G3 @ A @ G3))
    torch.testing.assert_close(_theta(loss) - theta_i, step, rtol=1e-9, atol=1e-12)
    assert info["fvp_calls"] == 2.0


def test_trpo_documented_defaults():
    loss = QuadLoss(G3, _spd(3))
    up = TrustRegionUpdater(loss)
    assert (up.max_kl, up.damping, up.cg_iters) == (0.01, 0.01, 10)
    assert (up.max_backtracks, up.backtrack_decay, up.kl_accept_factor) == (20, 0.8, 1.5)
    assert up.fvp_subsample == 1.0 and up.generator is None and up.loss_module is loss
    # the defaults are the step's: δ = 0.01, damping 0.01
    theta_i = _theta(loss)
    up.step(_td())
    step = _natural_step(G3, loss.F + 0.01 * torch.eye(3, dtype=F64), 0.01)
    torch.testing.assert_close(_theta(loss) - theta_i, step, rtol=1e-9, atol=1e-12)
    gen = torch.Generator()
    up = TrustRegionUpdater(loss, max_kl=1, damping=0, cg_iters=3.0, max_backtracks=4.0,
                            backtrack_decay=1 / 2, kl_accept_factor=2, fvp_subsample=0.5,
                            generator=gen)  # fmt: skip
    assert (up.max_kl, up.damping, up.cg_iters, up.max_backtracks) == (1.0, 0.0, 3, 4)
    assert (up.backtrack_decay, up.kl_accept_factor, up.fvp_subsample) == (0.5, 2.0, 0.5)
    assert up.generator is gen
    assert all(type(v) is float for v in (up.max_kl, up.damping, up.kl_accept_factor))
    assert type(up.cg_iters) is int and type(up.max_backtracks) is int


@pytest.mark.parametrize("cls", [TrustRegionUpdater, CPOUpdater])
def test_trust_region_argument_messages(cls):
    loss = CPOQuad(G3, _spd(3), B=torch.zeros(0, 3, dtype=F64), J=torch.zeros(0, dtype=F64),
                   limits=torch.zeros(0, dtype=F64))  # fmt: skip
    name = cls.__name__
    for bad in (0, -1.0, float("nan")):
        msg = f"{name}: 'max_kl' must be > 0, got {bad}."
        with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
            cls(loss, max_kl=bad)
    with pytest.raises(
        ValueError,
        match="^" + re.escape(f"{name}: 'kl_accept_factor' must be ≥ 1, got 0.99.") + "$",
    ):
        cls(loss, kl_accept_factor=0.99)
    cls(loss, max_kl=0.5, kl_accept_factor=1)  # both boundaries allowed
    cls(loss, max_kl=1e-300)


def test_updaters_name_themselves_when_refusing_a_loss():
    class NoKL(nn.Module):
        def __init__(self):
            super().__init__()
            self.actor_network = nn.Linear(1, 1)

        def begin_update(self, td):
            pass

    for cls, proto in ((TrustRegionUpdater, "PolicyLoss"), (FirstOrderUpdater, "PolicyLoss")):
        msg = f"{cls.__name__}: the loss module NoKL is not a {proto} (lacks ['kl']; see "
        with pytest.raises(TypeError, match="^" + re.escape(msg)):
            cls(NoKL())
    msg = (
        "CPOUpdater: the loss module NoKL is not a ConstrainedSurrogateLoss "
        "(lacks ['discounted_limits', 'kl', 'num_constraints']; see "
    )
    with pytest.raises(TypeError, match="^" + re.escape(msg)):
        CPOUpdater(NoKL())


def _linear_search_loss(t_max, **kw):
    """Objective gᵀd − ½c‖d‖² with c chosen so that it improves exactly for t ≤ t_max along the
    natural step Δ (F = I: Δ = sqrt(2δ/‖g‖²)·g/(1 + damping))."""
    F = torch.eye(3, dtype=F64)
    delta = kw.pop("max_kl", 0.01)
    step = _natural_step(G3, F * 1.01, delta)
    curv = 2 * float(G3 @ step) / (t_max * float(step @ step))
    return QuadLoss(G3, F, curv=curv, **kw), step, delta


def test_trpo_line_search_backtracks_to_the_first_improving_candidate():
    loss, step, delta = _linear_search_loss(0.7, f0=-1.0)
    up = TrustRegionUpdater(loss, max_kl=delta)
    theta_i = _theta(loss)
    info = up.step(_td())
    # candidates 1, 0.8 decrease the objective; 0.64 ≤ 0.7 is the first accepted
    assert info["accepted"] == 1.0
    assert info["step_fraction"] == pytest.approx(0.64, rel=1e-12)
    assert info["line_search_evals"] == 3.0
    torch.testing.assert_close(_theta(loss) - theta_i, 0.64 * step, rtol=1e-9, atol=1e-12)
    t = 0.64
    f = -1.0 + t * float(G3 @ step) - 0.5 * loss.curv * t**2 * float(step @ step)
    assert info["objective"] == pytest.approx(f, rel=1e-9)
    assert info["kl"] == pytest.approx(0.5 * t**2 * float(step @ step), rel=1e-9)
    assert info["expected_improvement"] == pytest.approx(float(G3 @ step), rel=1e-9)
    # another decay: 1, 0.5 → 0.5 is accepted at the second candidate
    loss, step, delta = _linear_search_loss(0.7)
    info = TrustRegionUpdater(loss, max_kl=delta, backtrack_decay=0.5).step(_td())
    assert (info["step_fraction"], info["line_search_evals"]) == (0.5, 2.0)


def test_trpo_rejected_step_leaves_parameters_bit_identical():
    loss, step, delta = _linear_search_loss(0.7, f0=0.375)
    up = TrustRegionUpdater(loss, max_kl=delta, max_backtracks=2)  # candidates 1 and 0.8 only
    theta_i = _theta(loss)
    info = up.step(_td())
    assert torch.equal(_theta(loss), theta_i)
    assert info["accepted"] == 0.0 and info["step_fraction"] == 0.0
    assert info["line_search_evals"] == 2.0
    assert info["objective"] == 0.375 and info["kl"] == 0.0  # the reference θ_i's values
    assert info["expected_improvement"] == pytest.approx(float(G3 @ step), rel=1e-9)


def test_trpo_default_line_search_has_twenty_candidates():
    # improvement only for t ≤ 0.8^19.5: the 20th candidate 0.8^19 is too long, the 21st fits
    loss, _, delta = _linear_search_loss(0.8**19.5)
    theta_i = _theta(loss)
    info = TrustRegionUpdater(loss, max_kl=delta).step(_td())
    assert info["accepted"] == 0.0 and info["line_search_evals"] == 20.0
    assert torch.equal(_theta(loss), theta_i)
    loss, _, delta = _linear_search_loss(0.8**18.5)
    info = TrustRegionUpdater(loss, max_kl=delta).step(_td())
    assert info["accepted"] == 1.0 and info["line_search_evals"] == 20.0
    assert info["step_fraction"] == pytest.approx(0.8**19, rel=1e-12)


def test_trpo_kl_acceptance_is_factor_times_max_kl():
    # reported KL at the full step: 1.7δ > 1.5δ (rejected); 0.8²·1.7δ = 1.088δ accepted
    F = torch.eye(3, dtype=F64)
    step = _natural_step(G3, F * 1.01, 0.01)
    kl_full = 0.5 * float(step @ step)
    loss = QuadLoss(G3, F, kl_report=1.7 * 0.01 / kl_full)
    info = TrustRegionUpdater(loss, max_kl=0.01).step(_td())
    assert info["step_fraction"] == 0.8 and info["line_search_evals"] == 2.0
    assert info["kl"] == pytest.approx(0.64 * 1.7 * 0.01, rel=1e-9)
    loss = QuadLoss(G3, F, kl_report=1.7 * 0.01 / kl_full)
    info = TrustRegionUpdater(loss, max_kl=0.01, kl_accept_factor=1.75).step(_td())
    assert info["step_fraction"] == 1.0 and info["kl"] == pytest.approx(0.017, rel=1e-9)
    loss = QuadLoss(G3, F, kl_report=1.4 * 0.01 / kl_full)  # 1.4δ ≤ 1.5δ: the full step
    info = TrustRegionUpdater(loss, max_kl=0.01).step(_td())
    assert info["step_fraction"] == 1.0


def test_trpo_barrier_arguments_must_stay_positive():
    F = torch.eye(3, dtype=F64)
    step = _natural_step(G3, F * 1.01, 0.01)
    a = G3 / float(G3 @ step)  # aᵀ(tΔ) = t: the barrier argument 0.7 − t is > 0 for t < 0.7
    loss = BarrierQuad(G3, F, a=a, a0=0.7)
    theta_i = _theta(loss)
    info = TrustRegionUpdater(loss).step(_td())
    assert info["step_fraction"] == pytest.approx(0.64) and info["line_search_evals"] == 3.0
    torch.testing.assert_close(_theta(loss) - theta_i, 0.64 * step, rtol=1e-9, atol=1e-12)
    assert loss.feasibility_calls == 4  # the reference and the three candidates
    # without barriers (num_barriers = 0) the argument is not consulted: the full step
    loss = BarrierQuad(G3, F, a=a, a0=0.7, num_barriers=0)
    info = TrustRegionUpdater(loss).step(_td())
    assert info["step_fraction"] == 1.0 and loss.feasibility_calls == 0


def test_trpo_entropy_term_is_part_of_the_objective():
    F = _spd(3, seed=2)
    e = torch.tensor([0.1, 0.2, -0.3], dtype=F64)
    loss = QuadLoss(G3, F, entropy=e)
    theta_i = _theta(loss)
    info = TrustRegionUpdater(loss, damping=0.0).step(_td())
    step = _natural_step(G3 + e, F, 0.01)
    torch.testing.assert_close(_theta(loss) - theta_i, step, rtol=1e-9, atol=1e-12)
    assert info["grad_norm"] == pytest.approx(float((G3 + e).norm()), rel=1e-12)
    assert info["objective"] == pytest.approx(float((G3 + e) @ step), rel=1e-9)


def test_trpo_fisher_subsample_uses_the_seeded_rows():
    n = 12
    w = torch.linspace(0.5, 6.0, n, dtype=F64)  # the Fisher scales with the rows' mean w
    F = _spd(3, seed=3)
    loss = QuadLoss(G3, F)
    theta_i = _theta(loss)
    up = TrustRegionUpdater(loss, fvp_subsample=0.5, damping=0.0,
                            generator=torch.Generator().manual_seed(5))  # fmt: skip
    up.step(_td(n, w=w))
    rows = torch.randperm(n, generator=torch.Generator().manual_seed(5))[:6]
    step = _natural_step(G3, F * w[rows].mean(), 0.01)
    assert not math.isclose(float(w[rows].mean()), float(w.mean()))
    torch.testing.assert_close(_theta(loss) - theta_i, step, rtol=1e-9, atol=1e-12)
    kl_sizes = [e[1] for e in loss.events if e[0] == "kl"]
    assert kl_sizes == [(6,)]  # the Fisher's KL on the 6 sub-sampled rows, once


def test_trpo_zero_gradient_is_a_zero_step():
    loss = QuadLoss(torch.zeros(3, dtype=F64), _spd(3))
    theta_i = _theta(loss)
    info = TrustRegionUpdater(loss).step(_td())
    assert torch.equal(_theta(loss), theta_i)  # 0·sqrt(2δ/clamp(0)) = 0, not NaN
    assert info["accepted"] == 1.0 and info["expected_improvement"] == 0.0


def test_trpo_step_on_a_gaussian_actor_matches_the_explicit_fisher():
    torch.manual_seed(0)
    actor = make_gaussian_actor(["observation"], 2, 1, num_cells=[], init_std=0.5).double()
    loss = IPOLoss(actor, ConstraintSet([], allow_empty=True), gamma=0.9)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        td = TensorDict({"observation": torch.randn(32, 2, generator=gen, dtype=F64)}, [32])
        dist = actor.get_dist(td)
        td["loc"], td["scale"] = dist.base_dist.loc, dist.base_dist.scale
        td["action"] = td["loc"] + td["scale"] * torch.randn(32, 1, generator=gen, dtype=F64)
        td["action_log_prob"] = dist.log_prob(td["action"])
    td["advantage"] = torch.randn(32, 1, generator=gen, dtype=F64)
    params = [p for p in actor.parameters() if p.requires_grad]
    loss.begin_update(td)
    g = torch.cat([x.reshape(-1) for x in torch.autograd.grad(-loss(td)["loss_objective"], params)])
    grad_kl = torch.cat(
        [x.reshape(-1) for x in torch.autograd.grad(loss.kl(td), params, create_graph=True)]
    )
    F = torch.stack([
        torch.cat([x.reshape(-1) for x in torch.autograd.grad(gi, params, retain_graph=True)])
        for gi in grad_kl
    ])  # fmt: skip
    A = F + 0.01 * torch.eye(len(g), dtype=F64)
    theta_i = flat_params(params)
    info = TrustRegionUpdater(loss, max_kl=0.005).step(td)
    step = _natural_step(g, A, 0.005)
    assert info["accepted"] == 1.0 and info["step_fraction"] == 1.0
    torch.testing.assert_close(flat_params(params) - theta_i, step, rtol=1e-6, atol=1e-9)
    assert info["expected_improvement"] == pytest.approx(float(g @ step), rel=1e-6)
