"""CPOUpdater and FirstOrderUpdater against hand and closed-form values, on the stub losses of
test_updaters_details (explicit quadratic objectives, KL and cost surrogates)."""

import math
import re

import pytest
import torch
from test_updaters_details import (
    CPO_KEYS,
    F64,
    FO_KEYS,
    G3,
    CPOQuad,
    QuadLoss,
    _natural_step,
    _spd,
    _td,
    _theta,
)  # fmt: skip
from torch import nn

from torchrl_cmdp.optim import (
    UPDATE_DIAGNOSTICS,
    CPOUpdater,
    FirstOrderUpdater,
)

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
