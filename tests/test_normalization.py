import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import MLP

from torchrl_cmdp.modules import (
    MultiHeadCostValue,
    NormalizedInputs,
    RunningNormalizer,
    TeacherActor,
    update_running_normalizers,
)


def test_running_statistics_equal_those_of_the_concatenated_batches():
    g = torch.Generator().manual_seed(0)
    scales = torch.tensor([0.02, 1.0, 30.0])
    batches = [torch.randn(n, 3, generator=g) * scales + 5.0 for n in (1, 7, 100, 3)]
    norm = RunningNormalizer(3)
    for b in batches:
        norm.update(b)
    ref = torch.cat(batches).double().numpy()
    np.testing.assert_allclose(norm.mean.double().numpy(), ref.mean(0), rtol=1e-6)
    np.testing.assert_allclose(norm.var.double().numpy(), ref.var(0), rtol=1e-5)
    assert float(norm.count) == 111
    # Leading batch dims are flattened: a [2, 5, 3] update = the same 10 rows.
    x = torch.randn(2, 5, 3, generator=g)
    a, b = RunningNormalizer(3), RunningNormalizer(3)
    a.update(x)
    b.update(x.reshape(10, 3))
    torch.testing.assert_close(a.mean, b.mean)
    torch.testing.assert_close(a.var, b.var)


def test_forward_is_the_clipped_standardisation_and_never_moves_the_statistics():
    norm = RunningNormalizer(2, eps=0.01, clip=3.0)
    norm.update(torch.tensor([[0.0, 1.0], [2.0, 1.0], [4.0, 1.0]]))  # mean (2, 1), var (8/3, 0)
    before = {k: v.clone() for k, v in norm.state_dict().items()}
    y = norm(torch.tensor([[3.0, 1.02], [2.0, 2.0]]))
    std0 = (8 / 3) ** 0.5
    expected = torch.tensor([[1 / (std0 + 0.01), 0.02 / 0.01], [0.0, 3.0]])  # 1 / 0.01 clipped
    torch.testing.assert_close(y, expected)
    for k, v in norm.state_dict().items():
        torch.testing.assert_close(v, before[k])
    # A fresh normaliser is the identity up to eps.
    fresh = RunningNormalizer(2, eps=1e-6)
    torch.testing.assert_close(fresh(torch.tensor([[0.5, -2.0]])), torch.tensor([[0.5, -2.0]]))


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="num_features"):
        RunningNormalizer(0)
    with pytest.raises(ValueError, match="eps"):
        RunningNormalizer(3, eps=0.0)
    norm = RunningNormalizer(3)
    with pytest.raises(ValueError, match="last dim must be 3"):
        norm.update(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="NaN"):
        norm.update(torch.tensor([[0.0, float("nan"), 1.0]]))


def test_normalised_network_is_invariant_to_a_per_feature_affine_change_of_units():
    """Measuring a feature in other units (x → a·x + b, a > 0) changes nothing once the statistics are
    fitted: the point of normalising inputs whose raw scales differ by orders of magnitude."""
    torch.manual_seed(0)
    mlp = MLP(in_features=4, out_features=2, num_cells=[16])
    net = NormalizedInputs(mlp, 4, eps=1e-9)
    net_units = NormalizedInputs(mlp, 4, eps=1e-9)  # same weights
    a, b = torch.tensor([100.0, 0.01, 3.0, 1.0]), torch.tensor([5.0, -1.0, 0.0, 2.0])
    x = torch.randn(256, 4)
    net.normalizer.update(x)
    net_units.normalizer.update(x * a + b)
    q = torch.randn(8, 4)
    torch.testing.assert_close(net(q[:, :2], q[:, 2:]), net_units(q * a + b), atol=1e-5, rtol=1e-4)


def test_teacher_and_cost_critic_normalise_the_concatenated_raw_inputs():
    torch.manual_seed(0)
    actor = TeacherActor(10, 6, 3, latent_dim=4, encoder_cells=[8], normalize_inputs=True)
    critic = MultiHeadCostValue(
        ["observation", "privileged"], 5, in_features=16, num_cells=[8, 8], normalize_inputs=True
    )
    o, p = torch.randn(64, 10) * 3 + 1, torch.randn(64, 6) * 0.05
    x = torch.cat([o, p], -1)
    assert update_running_normalizers(actor, critic, x=x) == 2
    td = TensorDict({"observation": o[:5], "privileged": p[:5]}, [5])
    z = actor.net.normalizer(x[:5])
    torch.testing.assert_close(z, (x[:5] - x.mean(0)) / (x.var(0, unbiased=False).sqrt() + 1e-2))
    latent = actor.net.encoder(z[:, 10:])
    out = actor(td.clone())
    torch.testing.assert_close(out["latent"], latent)
    torch.testing.assert_close(out["loc"], actor.net.head(torch.cat([z[:, :10], latent], -1))[0])
    net = critic.module
    torch.testing.assert_close(critic(td.clone())["cost_value"], net.module(net.normalizer(x[:5])))
    # The statistics are part of the state, so checkpoints and exports carry them.
    assert {"net.normalizer.mean", "net.normalizer.var", "net.normalizer.count"} <= {
        k.split("module.0.module.", 1)[-1] for k in actor.state_dict()
    }
    fresh = TeacherActor(10, 6, 3, latent_dim=4, encoder_cells=[8], normalize_inputs=True)
    fresh.load_state_dict(actor.state_dict())
    torch.testing.assert_close(fresh(td.clone())["loc"], out["loc"])
