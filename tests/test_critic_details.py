"""Details of the critic regression: ``ValueAndCostCriticLoss`` against hand-computed values on
crafted float64 tensors, ``CriticFitter``'s step counts, clipping, learning rate and validation
(measured with a spying optimiser), and ``require``'s error message."""

from typing import Protocol, runtime_checkable

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_cmdp.objectives import ValueAndCostCriticLoss
from torchrl_cmdp.optim import BarrierLoss, CriticFitter, PolicyLoss
from torchrl_cmdp.optim.protocols import require

F64 = torch.float64

# K = 2 heads, 4 rows. Head 0: target [0, 0, 1, 1] (population variance 1/4), errors ±1, 0
# (squared-error mean 1/2, cubed-error mean 0); head 1: target [0, 2, 4, 6] (variance 5),
# errors 1, 0, 0, −2 (squared-error mean 5/4). Normalised: mean(0.5 / 0.25, 1.25 / 5) = 9/8;
# raw: mean(0.5, 1.25) = 7/8.
COST_TARGET = torch.tensor([[0.0, 0.0], [0.0, 2.0], [1.0, 4.0], [1.0, 6.0]], dtype=F64)
COST_PRED = torch.tensor([[1.0, 1.0], [0.0, 2.0], [0.0, 4.0], [1.0, 4.0]], dtype=F64)
COST_MSE = torch.tensor([0.5, 1.25], dtype=F64)


def _cost_critic():
    """A cost critic whose output is its input: the prediction is what the test writes."""
    return TensorDictModule(nn.Identity(), in_keys=["observation"], out_keys=["cost_value"])


def _cost_batch(shape=(4,)):
    return TensorDict(
        {
            "observation": COST_PRED.reshape(*shape, 2).clone(),
            "cost_value_target": COST_TARGET.reshape(*shape, 2).clone(),
        },
        list(shape),
    )


def test_cost_loss_divides_each_head_by_its_target_variance_by_default():
    out = ValueAndCostCriticLoss(None, _cost_critic())(_cost_batch())
    assert set(out.keys()) == {"loss_cost_value", "cost_value_error"}
    assert out.batch_size == torch.Size([])
    torch.testing.assert_close(out["loss_cost_value"], torch.tensor(9 / 8, dtype=F64))
    torch.testing.assert_close(out["cost_value_error"], COST_MSE)
    explicit = ValueAndCostCriticLoss(None, _cost_critic(), normalize_cost_heads=True)
    torch.testing.assert_close(explicit(_cost_batch())["loss_cost_value"], out["loss_cost_value"])


def test_cost_loss_without_normalisation_is_the_mean_of_the_raw_per_head_mse():
    loss = ValueAndCostCriticLoss(None, _cost_critic(), normalize_cost_heads=False)
    out = loss(_cost_batch())
    assert set(out.keys()) == {"loss_cost_value", "cost_value_error"}
    torch.testing.assert_close(out["loss_cost_value"], torch.tensor(7 / 8, dtype=F64))
    torch.testing.assert_close(out["cost_value_error"], COST_MSE)


@pytest.mark.parametrize("shape", [(1, 4), (4, 1), (2, 2)])
def test_cost_loss_pools_every_leading_dimension_per_head(shape):
    """A [B, T, K] batch is the same B·T samples as a flat one: the heads stay the last dim."""
    out = ValueAndCostCriticLoss(None, _cost_critic())(_cost_batch(shape))
    torch.testing.assert_close(out["cost_value_error"], COST_MSE)
    torch.testing.assert_close(out["loss_cost_value"], torch.tensor(9 / 8, dtype=F64))


def test_cost_loss_heads_with_constant_targets_use_the_variance_floor():
    """A constant target has variance 0: the head is divided by the 1e-6 floor, not by 0."""
    td = _cost_batch()
    td["cost_value_target"][:, 0] = 0.5  # head 0: errors 0.5, −0.5, −0.5, 0.5 → MSE 0.25
    out = ValueAndCostCriticLoss(None, _cost_critic())(td)
    torch.testing.assert_close(out["cost_value_error"], torch.tensor([0.25, 1.25], dtype=F64))
    torch.testing.assert_close(
        out["loss_cost_value"], torch.tensor((0.25 / 1e-6 + 1.25 / 5) / 2, dtype=F64)
    )


def test_the_loss_without_any_critic_is_refused_with_its_message():
    with pytest.raises(
        ValueError,
        match=r"^ValueAndCostCriticLoss: give 'value_network' and/or 'cost_value_network'\.$",
    ):
        ValueAndCostCriticLoss()


class _Scribbler(nn.Module):
    """A critic that writes a scratch entry and its output into the tensordict it is given and
    remembers the observation tensor it read."""

    def __init__(self, out_key, width):
        super().__init__()
        self.in_keys, self.out_key, self.width, self.seen = ["observation"], out_key, width, []

    def forward(self, td):
        self.seen.append((td, td["observation"]))
        td["scratch"] = torch.zeros(td.shape)
        td[self.out_key] = torch.zeros(*td.shape, self.width, dtype=F64)
        return td


def test_each_critic_gets_a_shallow_copy_of_its_inputs():
    """The critics write into a fresh tensordict (the caller's keeps its keys, and the value
    critic's writes do not reach the cost critic), which holds the caller's tensors themselves:
    no per-step copy of the observations."""
    td = TensorDict(
        {
            "observation": torch.randn(4, 2, dtype=F64),
            "value_target": torch.zeros(4, 1, dtype=F64),
            "cost_value_target": torch.randn(4, 2, dtype=F64),
            "other": torch.ones(4, dtype=F64),
        },
        [4],
    )
    keys = set(td.keys())
    value, cost = _Scribbler("state_value", 1), _Scribbler("cost_value", 2)
    ValueAndCostCriticLoss(value, cost)(td)
    assert set(td.keys()) == keys
    for net in (value, cost):
        ((given, obs),) = net.seen
        assert given is not td
        assert obs.data_ptr() == td["observation"].data_ptr()
    assert set(value.seen[0][0].keys()) == {"observation", "scratch", "state_value"}
    assert set(cost.seen[0][0].keys()) == {"observation", "scratch", "cost_value"}


# ------------------------------------------------------------------------------------- fitter


class _Scale(nn.Module):
    """V(x) = w · x with a scalar weight (1 by default)."""

    def __init__(self, w=1.0):
        super().__init__()
        self.w = nn.Parameter(torch.tensor(w, dtype=F64))
        self.batches = []

    def forward(self, x):
        self.batches.append(x.shape[0])
        return self.w * x


def _value_loss(w=1.0):
    net = _Scale(w)
    return ValueAndCostCriticLoss(
        TensorDictModule(net, in_keys=["observation"], out_keys=["state_value"])
    ), net


def _value_batch(x, shape=None):
    x = torch.as_tensor(x, dtype=F64).reshape(-1, 1)
    td = TensorDict({"observation": x, "value_target": torch.zeros_like(x)}, [x.shape[0]])
    return td if shape is None else td.reshape(*shape)


class _SpySGD(torch.optim.SGD):
    """SGD that records the gradient norm it is asked to apply, step by step (lr 0: the
    parameters, hence the gradients, stay the same)."""

    def __init__(self, params, lr=0.0):
        super().__init__(params, lr=lr)
        self.norms = []

    def step(self, closure=None):
        grads = [p.grad.reshape(-1) for g in self.param_groups for p in g["params"]]
        self.norms.append(float(torch.linalg.vector_norm(torch.cat(grads))))
        return super().step(closure)


# x = [1, 2], target 0, w = 1: loss = mean(x²) = 2.5, dloss/dw = mean(2 w x²) = 5.
X = [1.0, 2.0]


def test_fitter_defaults():
    loss, net = _value_loss()
    fitter = CriticFitter(loss)
    assert (fitter.epochs, fitter.minibatch, fitter.max_grad_norm) == (5, 4096, 1.0)
    assert fitter.critic_loss is loss
    assert isinstance(fitter.optimizer, torch.optim.Adam)
    (group,) = fitter.optimizer.param_groups
    assert group["lr"] == 1e-3 and group["params"] == [net.w]


def test_fitter_clips_the_gradient_norm_to_one_by_default():
    loss, _ = _value_loss()
    spy = _SpySGD(loss.parameters())
    fitter = CriticFitter(loss, spy, epochs=2)
    assert fitter.optimizer is spy
    fitter.fit(_value_batch(X))
    # 5 clipped to 1 (clip_grad_norm_ scales by max_norm / (norm + 1e-6))
    assert spy.norms == pytest.approx([1.0, 1.0], rel=1e-6)


@pytest.mark.parametrize("max_grad_norm, expected", [(None, 5.0), (0.25, 0.25), (10.0, 5.0)])
def test_fitter_clip_setting(max_grad_norm, expected):
    loss, _ = _value_loss()
    spy = _SpySGD(loss.parameters())
    CriticFitter(loss, spy, epochs=1, max_grad_norm=max_grad_norm).fit(_value_batch(X))
    assert spy.norms == pytest.approx([expected], rel=1e-6)


def test_fitter_default_epochs_and_minibatch_count_the_steps():
    """5 epochs of 4096-sample minibatches: 4097 samples are 2 minibatches, 10 steps."""
    loss, net = _value_loss()
    spy = _SpySGD(loss.parameters())
    CriticFitter(loss, spy).fit(_value_batch(torch.ones(4097)))
    assert len(spy.norms) == 10
    assert sorted(net.batches) == [1] * 5 + [4096] * 5


def test_fitter_flattens_the_batch_dims_and_steps_once_per_minibatch():
    """A [2, 3] batch is 6 samples: minibatches of 4 are 4 + 2, each epoch covers all 6."""
    loss, net = _value_loss()
    spy = _SpySGD(loss.parameters())
    td = _value_batch([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], shape=(2, 3))
    CriticFitter(loss, spy, epochs=3, minibatch=4).fit(td)
    assert len(spy.norms) == 6 and net.batches == [4, 2] * 3


def test_fit_returns_the_last_minibatch_loss_before_its_step():
    loss, net = _value_loss()
    got = CriticFitter(loss, _SpySGD(loss.parameters()), epochs=1).fit(_value_batch(X))
    assert isinstance(got, float) and got == pytest.approx(2.5, rel=1e-12)
    # two steps of plain SGD at lr 0.1 (clip off): w = 1 → 0.5 → 0.25; the second loss is at 0.5
    loss, net = _value_loss()
    sgd = torch.optim.SGD(loss.parameters(), lr=0.1)
    got = CriticFitter(loss, sgd, epochs=2, max_grad_norm=None).fit(_value_batch(X))
    assert got == pytest.approx(2.5 * 0.5**2, rel=1e-12)
    assert net.w.item() == pytest.approx(0.25, rel=1e-12)


@pytest.mark.parametrize("lr", [None, 0.05])
def test_default_optimizer_is_adam_at_lr(lr):
    """Adam's first step moves each parameter by lr · g / (|g| + 1e-8) ≈ lr, whatever |g|."""
    loss, net = _value_loss()
    kw = {} if lr is None else {"lr": lr}
    CriticFitter(loss, epochs=1, **kw).fit(_value_batch(X))
    step = 1e-3 if lr is None else lr
    assert net.w.item() == pytest.approx(1.0 - step, rel=1e-7)


def test_fitter_skips_frozen_parameters():
    loss, net = _value_loss()
    frozen = nn.Parameter(torch.zeros(1, dtype=F64), requires_grad=False)
    loss.register_parameter("frozen", frozen)
    fitter = CriticFitter(loss)
    assert fitter.params == [net.w]


@pytest.mark.parametrize("epochs, minibatch", [(0, 1), (1, 0), (0, 0), (-3, 8)])
def test_fitter_refuses_less_than_one_epoch_or_sample(epochs, minibatch):
    loss, _ = _value_loss()
    with pytest.raises(
        ValueError,
        match=rf"^CriticFitter: 'epochs' and 'minibatch' must be ≥ 1, got {epochs}, {minibatch}\.$",
    ):
        CriticFitter(loss, epochs=epochs, minibatch=minibatch)


def test_fitter_accepts_one_epoch_of_one_sample_minibatches():
    loss, net = _value_loss()
    spy = _SpySGD(loss.parameters())
    fitter = CriticFitter(loss, spy, epochs=1, minibatch=1)
    assert (fitter.epochs, fitter.minibatch) == (1, 1)
    fitter.fit(_value_batch(X))
    assert len(spy.norms) == 2 and net.batches == [1, 1]


# ---------------------------------------------------------------------------------- require


class _Bare:
    pass


def test_require_names_the_loss_class_the_protocol_and_every_missing_member():
    with pytest.raises(
        TypeError,
        match=r"^Updater: the loss module _Bare is not a PolicyLoss "
        r"\(lacks \['actor_network', 'begin_update', 'kl'\]; "
        r"see torchrl_cmdp\.optim\.protocols\)\.$",
    ):
        require(PolicyLoss, _Bare(), "Updater")
    with pytest.raises(
        TypeError,
        match=r"^IPO: the loss module _Bare is not a BarrierLoss "
        r"\(lacks \['actor_network', 'begin_update', 'feasibility', 'kl', 'num_barriers'\]; ",
    ):
        require(BarrierLoss, _Bare(), "IPO")


def test_require_accepts_a_builtin_class_without_annotations():
    """Any class can be the contract, also a builtin one (no ``__annotations__``): its public
    members are what the error lists."""
    require(slice, slice(1), "w")
    with pytest.raises(
        TypeError,
        match=r"^w: the loss module object is not a slice "
        r"\(lacks \['indices', 'start', 'step', 'stop'\]; see torchrl_cmdp\.optim\.protocols\)\.$",
    ):
        require(slice, object(), "w")


class Generic(Protocol):  # a user protocol that happens to share typing.Generic's name
    foo: int


@runtime_checkable
class _OnTopOfGeneric(Generic, Protocol):
    baz: int


class _HasBaz:
    baz = 1


def test_require_names_only_the_members_isinstance_checks():
    """typing skips every base named ``Generic`` when it collects a protocol's members, so
    ``foo`` is not part of ``_OnTopOfGeneric``'s runtime check: ``require`` must not list it."""
    assert isinstance(_HasBaz(), _OnTopOfGeneric)  # the reference: baz alone satisfies it
    require(_OnTopOfGeneric, _HasBaz(), "w")
    with pytest.raises(
        TypeError,
        match=r"^w: the loss module object is not a _OnTopOfGeneric \(lacks \['baz'\]; ",
    ):
        require(_OnTopOfGeneric, object(), "w")
