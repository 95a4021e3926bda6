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


# ---------------------------------------------------------------- CPOUpdater
R2 = 1 / math.sqrt(2)
B_ACTIVE = torch.tensor([[R2, R2]], dtype=F64)
G2 = torch.tensor([1.0, 0.0], dtype=F64)  # maximise x₁


def _cpo_loss(B, J, limits, *, damping=0.1, **kw):
    """H = F + damping·I = I."""
    F = (1 - damping) * torch.eye(2, dtype=F64)
    return CPOQuad(G2, F, B=B, J=torch.tensor(J, dtype=F64),
                   limits=torch.tensor(limits, dtype=F64), **kw)  # fmt: skip


def test_cpo_inactive_constraint_gives_the_trpo_step():
    loss = _cpo_loss(B_ACTIVE, [0.0], [10.0], cost_curv=1.0)
    theta_i = _theta(loss)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1).step(_td(4, shape=(2, 2)))
    R = math.sqrt(0.04)
    torch.testing.assert_close(_theta(loss) - theta_i, R * G2, rtol=1e-9, atol=1e-12)
    assert set(info) == CPO_KEYS and set(UPDATE_DIAGNOSTICS) <= set(info)
    assert all(type(v) is float for v in info.values())
    assert info["accepted"] == 1.0 and info["step_fraction"] == 1.0
    assert info["infeasible"] == 0.0 and info["cg_solves"] == 2.0
    assert info["fvp_calls"] == 2.0  # H = I: each CG solve converges in one product
    assert info["kl"] == pytest.approx(0.5 * 0.9 * R**2, rel=1e-9)
    assert info["objective"] == pytest.approx(R, rel=1e-9)
    assert loss.events[0] == ("begin", (4,)) and loss.count("begin") == 1
    # one forward at θ_i (gradients and the line search's reference) + one candidate
    assert loss.count("forward") == 2


class _BarrierCPOQuad(CPOQuad):
    """Both a ConstrainedSurrogateLoss and a BarrierLoss (as IPOLoss is)."""

    num_barriers = 1

    def feasibility(self, td, out):
        self.events.append(("feasibility", tuple(td.batch_size)))
        return torch.ones(1, dtype=F64)


def test_cpo_on_a_barrier_loss_hands_the_batch_to_feasibility():
    J, limits = torch.tensor([0.0], dtype=F64), torch.tensor([10.0], dtype=F64)
    loss = _BarrierCPOQuad(G2, 0.9 * torch.eye(2, dtype=F64), B=B_ACTIVE, J=J, limits=limits)
    theta_i = _theta(loss)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1).step(_td(6))
    torch.testing.assert_close(_theta(loss) - theta_i, 0.2 * G2, rtol=1e-9, atol=1e-12)
    assert info["accepted"] == 1.0
    assert [e for e in loss.events if e[0] == "feasibility"] == [("feasibility", (6,))] * 2


def _active_step(c, R):
    """max x₁ s.t. ‖x‖ ≤ R, (x₁ + x₂)/√2 + c ≤ 0 (active): the circle ∩ line point with larger x₁."""
    b = B_ACTIVE[0]
    perp = torch.tensor([R2, -R2], dtype=F64)
    return -c * b + math.sqrt(R**2 - c**2) * perp


def test_cpo_active_constraint_step_is_the_closed_form_optimum():
    # J − d = −0.05; the unconstrained step (R, 0) would violate: (R/√2 − 0.05 > 0)
    loss = _cpo_loss(B_ACTIVE, [0.05], [0.1], cost_curv=1.0)
    theta_i = _theta(loss)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1).step(_td())
    x = _active_step(-0.05, 0.2)
    torch.testing.assert_close(_theta(loss) - theta_i, x, rtol=1e-8, atol=1e-10)
    assert info["accepted"] == 1.0 and info["step_fraction"] == 1.0
    assert info["infeasible"] == 0.0
    assert info["objective"] == pytest.approx(float(x[0]), rel=1e-8)


def test_cpo_two_constraints_use_their_own_gradients_and_gaps():
    B = torch.cat([torch.tensor([[0.0, 1.0]], dtype=F64), B_ACTIVE])  # the first one is slack
    loss = _cpo_loss(B, [-10.0, 0.05], [0.0, 0.1], cost_curv=1.0)
    theta_i = _theta(loss)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1).step(_td())
    torch.testing.assert_close(_theta(loss) - theta_i, _active_step(-0.05, 0.2), rtol=1e-8,
                               atol=1e-10)  # fmt: skip
    assert info["cg_solves"] == 3.0 and info["fvp_calls"] == 3.0


def test_cpo_feasible_step_backtracks_until_the_objective_improves():
    x = _active_step(-0.05, 0.2)
    curv = 2 * float(x[0]) / (0.7 * float(x @ x))  # f(tx) ≥ 0 exactly for t ≤ 0.7
    loss = _cpo_loss(B_ACTIVE, [0.05], [0.1], cost_curv=1.0, curv=curv)
    theta_i = _theta(loss)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1).step(_td())
    assert info["step_fraction"] == pytest.approx(0.64) and info["accepted"] == 1.0
    torch.testing.assert_close(_theta(loss) - theta_i, 0.64 * x, rtol=1e-8, atol=1e-10)
    # a cap of 2 candidates rejects: θ bit-identical, the reference's values reported
    loss = _cpo_loss(B_ACTIVE, [0.05], [0.1], cost_curv=1.0, curv=curv, f0=0.125)
    theta_i = _theta(loss)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1, max_backtracks=2).step(_td())
    assert torch.equal(_theta(loss), theta_i)
    assert info["accepted"] == 0.0 and info["step_fraction"] == 0.0
    assert info["objective"] == 0.125 and info["kl"] == 0.0
    # a decay of 0.5: 1 (rejected), 0.5 (accepted)
    loss = _cpo_loss(B_ACTIVE, [0.05], [0.1], cost_curv=1.0, curv=curv)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1, backtrack_decay=0.5).step(_td())
    assert info["step_fraction"] == 0.5


def test_cpo_infeasible_start_recovers_without_the_objective_criterion():
    # c = 0.5 > R: no step in the trust region is feasible; recovery −R·b decreases x₁
    loss = _cpo_loss(B_ACTIVE, [0.6], [0.1], cost_curv=1.0)
    theta_i = _theta(loss)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1).step(_td())
    x = -0.2 * B_ACTIVE[0]
    torch.testing.assert_close(_theta(loss) - theta_i, x, rtol=1e-8, atol=1e-10)
    assert info["infeasible"] == 1.0 and info["accepted"] == 1.0
    assert info["step_fraction"] == 1.0 and info["objective"] < 0
    # the violated constraint may stay violated but must not get worse: a cost that rises
    # along the recovery step (curvature −40: +0.8·t² beats −0.2·t) is backtracked
    loss = _cpo_loss(B_ACTIVE, [0.6], [0.1], cost_curv=-40.0)
    info = CPOUpdater(loss, max_kl=0.02, damping=0.1).step(_td())
    # h(t) − h(0) = −0.2t + 0.8t² ≤ 0 ⇔ t ≤ 0.25: 0.8^7 = 0.2097 is the first
    assert info["step_fraction"] == pytest.approx(0.8**7)


def test_cpo_kl_acceptance_and_cg_iters():
    # reported KL at the full step 1.7δ: one backtrack; factor 1.75 accepts the full step
    F = 0.9 * torch.eye(2, dtype=F64)
    kl_full = 0.5 * 0.9 * 0.04
    for factor, frac in ((1.5, 0.8), (1.75, 1.0)):
        J, limits = torch.tensor([0.0], dtype=F64), torch.tensor([10.0], dtype=F64)
        loss = CPOQuad(G2, F, B=B_ACTIVE, J=J, limits=limits, kl_report=1.7 * 0.02 / kl_full)
        info = CPOUpdater(loss, max_kl=0.02, damping=0.1, kl_accept_factor=factor).step(_td())
        assert info["step_fraction"] == frac
    # K = 0 and one CG iteration: H⁻¹g ≈ (gᵀg/gᵀHg)·g, so the step is sqrt(2δ/gᵀHg)·g
    F = _spd(3, seed=4)
    loss = CPOQuad(G3, F, B=torch.zeros(0, 3, dtype=F64), J=torch.zeros(0, dtype=F64),
                   limits=torch.zeros(0, dtype=F64))  # fmt: skip
    theta_i = _theta(loss)
    info = CPOUpdater(loss, max_kl=0.01, damping=0.0, cg_iters=1).step(_td())
    step = G3 * math.sqrt(2 * 0.01 / float(G3 @ F @ G3))
    torch.testing.assert_close(_theta(loss) - theta_i, step, rtol=1e-9, atol=1e-12)
    assert info["cg_solves"] == 1.0 and info["fvp_calls"] == 1.0 and info["infeasible"] == 0.0


def test_cpo_without_constraints_is_the_trpo_step():
    F = _spd(3, seed=5)
    loss = CPOQuad(G3, F, B=torch.zeros(0, 3, dtype=F64), J=torch.zeros(0, dtype=F64),
                   limits=torch.zeros(0, dtype=F64))  # fmt: skip
    theta_i = _theta(loss)
    info = CPOUpdater(loss).step(_td())
    step = _natural_step(G3, F + 0.01 * torch.eye(3, dtype=F64), 0.01)
    torch.testing.assert_close(_theta(loss) - theta_i, step, rtol=1e-9, atol=1e-12)
    assert info["accepted"] == 1.0 and info["cg_solves"] == 1.0


# ---------------------------------------------------------------- FirstOrderUpdater
def _fo_loss(g=None, **kw):
    g = torch.tensor([3.0, 4.0], dtype=F64) if g is None else g  # ‖g‖ = 5
    return QuadLoss(g, torch.eye(2, dtype=F64), theta0=torch.tensor([0.25, -0.5], dtype=F64),
                    **kw)  # fmt: skip


def _sgd(loss, lr=1.0):
    return torch.optim.SGD([loss.actor_network.theta], lr=lr)


def test_first_order_defaults():
    loss = _fo_loss()
    up = FirstOrderUpdater(loss)
    assert (up.epochs, up.num_minibatches, up.max_grad_norm, up.target_kl) == (5, 4, 1.0, None)
    assert up.generator is None and up.loss_module is loss
    assert isinstance(up.optimizer, torch.optim.Adam)
    (group,) = up.optimizer.param_groups
    assert group["lr"] == 3e-4 and group["params"] == [loss.actor_network.theta]
    assert up.params == [loss.actor_network.theta]
    theta_i = _theta(loss)
    info = up.step(_td(8))
    assert info["gradient_steps"] == 20.0  # 5 epochs × 4 minibatches
    # Adam moves each coordinate by ≈ lr per step along the (constant) gradient's sign
    torch.testing.assert_close(_theta(loss) - theta_i, torch.full((2,), 20 * 3e-4, dtype=F64))
    assert FirstOrderUpdater(loss, lr=0.5).optimizer.param_groups[0]["lr"] == 0.5
    up = FirstOrderUpdater(loss, epochs=2.0, num_minibatches=3.0)
    assert type(up.epochs) is int and type(up.num_minibatches) is int


def test_first_order_argument_messages():
    loss = _fo_loss()
    for epochs, mb in ((0, 4), (5, 0), (-1, -1)):
        msg = f"FirstOrderUpdater: 'epochs' and 'num_minibatches' must be ≥ 1, got {epochs}, {mb}."
        with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
            FirstOrderUpdater(loss, epochs=epochs, num_minibatches=mb)
    FirstOrderUpdater(loss, epochs=1, num_minibatches=1)


def test_first_order_minibatches_and_step_count():
    loss = _fo_loss()
    up = FirstOrderUpdater(loss, _sgd(loss, lr=0.0), epochs=2, num_minibatches=4,
                           generator=torch.Generator().manual_seed(3))  # fmt: skip
    info = up.step(_td(10, shape=(2, 5)))
    assert set(info) == FO_KEYS and set(UPDATE_DIAGNOSTICS) <= set(info)
    assert all(type(v) is float for v in info.values())
    assert info["gradient_steps"] == 8.0 and info["accepted"] == 1.0
    # ⌈10/4⌉ = 3 rows per minibatch: 3, 3, 3, 1 per epoch, then the whole batch once
    sizes = [e[1] for e in loss.events if e[0] == "forward"]
    assert sizes == [(3,), (3,), (3,), (1,)] * 2 + [(10,)]
    assert loss.events[0] == ("begin", (10,)) and loss.count("begin") == 1
    # the rows: the seeded permutation, split, drawn afresh each epoch
    gen = torch.Generator().manual_seed(3)
    expected = [torch.randperm(10, generator=gen).split(3) for _ in range(2)]
    seen = []
    loss2 = _fo_loss()
    orig = loss2.forward

    def forward(td):
        seen.append(td["idx"].clone())
        return orig(td)

    loss2.forward = forward
    FirstOrderUpdater(loss2, _sgd(loss2, lr=0.0), epochs=2, num_minibatches=4,
                      generator=torch.Generator().manual_seed(3)).step(_td(10))  # fmt: skip
    assert [s.tolist() for s in seen[:-1]] == [c.tolist() for ep in expected for c in ep]
    # grad mode: minibatch losses with gradients, the final diagnostic evaluation without
    flags = [e[2] for e in loss.events if e[0] == "forward"]
    assert flags == [True] * 8 + [False]


def test_first_order_clips_the_gradient_norm():
    g = torch.tensor([3.0, 4.0], dtype=F64)
    for max_norm, expected in ((1.0, g / 5), (2.0, 2 * g / 5), (None, g)):
        loss = _fo_loss()
        theta_i = _theta(loss)
        kw = {} if max_norm == 1.0 else {"max_grad_norm": max_norm}
        FirstOrderUpdater(loss, _sgd(loss), epochs=1, num_minibatches=1, **kw).step(_td(4))
        torch.testing.assert_close(_theta(loss) - theta_i, expected, rtol=1e-6, atol=0)


def test_first_order_minimises_the_objective_plus_entropy_and_zeroes_gradients():
    g = torch.tensor([0.5, -0.25], dtype=F64)
    e = torch.tensor([0.125, 0.5], dtype=F64)
    loss = _fo_loss(g, entropy=e, f0=2.0)
    theta_i = _theta(loss)
    up = FirstOrderUpdater(loss, _sgd(loss, lr=0.5), epochs=3, num_minibatches=1,
                           max_grad_norm=None)  # fmt: skip
    info = up.step(_td(4))
    # each SGD step moves by lr·(g + e) (constant gradient; accumulated gradients would not)
    d = 3 * 0.5 * (g + e)
    torch.testing.assert_close(_theta(loss) - theta_i, d, rtol=0, atol=1e-15)
    assert info["gradient_steps"] == 3.0
    assert info["objective"] == pytest.approx(2.0 + float((g + e) @ d), rel=1e-12)
    assert info["kl"] == pytest.approx(0.5 * float(d @ d), rel=1e-12)


class _PartlyUsedLoss(QuadLoss):
    """A second parameter ``u`` enters the loss only at the first forward pass."""

    def __init__(self):
        super().__init__(torch.tensor([1.0], dtype=F64), torch.eye(1, dtype=F64))
        self.actor_network.u = nn.Parameter(torch.tensor([2.0], dtype=F64))
        self.calls = 0

    def forward(self, td):
        out = super().forward(td)
        self.calls += 1
        if self.calls == 1:
            out["loss_objective"] = out["loss_objective"] + self.actor_network.u.sum()
        return out


def test_first_order_a_parameter_without_gradient_is_not_stepped():
    # gradients are reset to None: SGD skips u once it gets no gradient (a zeroed gradient
    # would let its momentum move it on)
    loss = _PartlyUsedLoss()
    u = loss.actor_network.u
    opt = torch.optim.SGD(loss.actor_network.parameters(), lr=0.5, momentum=0.9)
    FirstOrderUpdater(loss, opt, epochs=3, num_minibatches=1, max_grad_norm=None).step(_td(4))
    assert float(u.detach()) == 1.5 and u.grad is None


def test_first_order_stops_early_once_the_kl_exceeds_the_target():
    g = torch.tensor([1.0, 0.5], dtype=F64)  # one SGD step (lr 1): d = g, KL = ½‖g‖² = 0.625
    runs = {}
    for target in (0.625, 0.6, 2.5, None):
        loss = _fo_loss(g)
        up = FirstOrderUpdater(loss, _sgd(loss), epochs=4, num_minibatches=1,
                               max_grad_norm=None, target_kl=target)  # fmt: skip
        runs[target] = (up.step(_td(4))["gradient_steps"], loss)
    # KL after epoch k is ½k²·1.25: equal to the target is not beyond it
    assert runs[0.625][0] == 2.0 and runs[0.6][0] == 1.0 and runs[2.5][0] == 3.0
    assert runs[None][0] == 4.0 and runs[None][1].count("kl") == 0
    kl_calls = [e for e in runs[0.625][1].events if e[0] == "kl"]
    assert kl_calls == [("kl", (4,), False)] * 2  # on the whole batch, without gradients
