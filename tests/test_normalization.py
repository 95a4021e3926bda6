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


# ----------------------------------------------------------------------------- PopArt
def test_popart_preserves_outputs_across_updates_and_tracks_the_target_moments():
    from torchrl_cmdp.modules import PopArtOutput

    torch.manual_seed(0)
    critic = PopArtOutput(MLP(in_features=4, out_features=2, num_cells=[16]), 2, momentum=0.25)
    x = torch.randn(50, 4)
    t1 = torch.stack([torch.full((300,), -1000.0), torch.zeros(300)], -1) + torch.randn(300, 2)
    t2 = 3 * t1 + 7
    before = critic(x)
    critic.update(t1)  # the first update only sets (μ, σ): V ≈ μ from the start
    torch.testing.assert_close(critic(x), critic.mean + critic.std * before)
    outputs = [critic(x)]
    critic.update(t2)
    # W' = Wσ/σ', b' = (σb + μ − μ')/σ': exact
    torch.testing.assert_close(critic(x), outputs[0], atol=1e-3, rtol=1e-6)
    # hand values: the first batch's moments, then an EMA with weight 0.25 on the second
    m1, s1 = t1.double().mean(0), t1.double().square().mean(0)
    m2, s2 = t2.double().mean(0), t2.double().square().mean(0)
    mean, second = 0.75 * m1 + 0.25 * m2, 0.75 * s1 + 0.25 * s2
    torch.testing.assert_close(critic.mean.double(), mean, rtol=1e-5, atol=1e-3)
    std = (second - mean.square()).clamp_min(0).sqrt()
    torch.testing.assert_close(critic.std.double(), std, rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(critic.normalize(t2), (t2 - critic.mean) / critic.std)


def test_popart_critic_fits_returns_of_order_a_thousand_where_the_plain_one_cannot():
    """Targets V = −1000 + 50·x₀ (returns of a −10-per-step reward at γ = 0.99): after PopArt's
    update the network only regresses x₀ (unit scale); 300 Adam steps at lr 1e-3 fit it, while
    the same MLP without it is still hundreds off (its output layer must travel to −1000)."""
    from torchrl_cmdp.modules import PopArtOutput
    from torchrl_cmdp.objectives import ValueAndCostCriticLoss

    def fit(popart: bool) -> float:
        torch.manual_seed(1)
        net = MLP(in_features=3, out_features=1, num_cells=[32, 32])
        module = PopArtOutput(net, 1) if popart else net
        from torchrl.modules import ValueOperator

        value = ValueOperator(module, in_keys=["observation"])
        loss = ValueAndCostCriticLoss(value)
        x = torch.randn(2048, 3)
        td = TensorDict({"observation": x, "value_target": -1000 + 50 * x[:, :1]}, [2048])
        if popart:
            module.update(td["value_target"])
        opt = torch.optim.Adam(value.parameters(), lr=1e-3)
        for _ in range(300):
            opt.zero_grad()
            loss(td)["loss_value"].backward()
            opt.step()
        with torch.no_grad():
            return float((value(td.clone())["state_value"] - td["value_target"]).abs().mean())

    assert fit(popart=True) < 5.0  # 0.5 % of the level, 10 % of the slope's std
    assert fit(popart=False) > 100.0


def test_popart_loss_is_the_squared_error_in_network_units_and_bad_input_is_named():
    from torchrl.modules import ValueOperator

    from torchrl_cmdp.modules import PopArtOutput
    from torchrl_cmdp.objectives import ValueAndCostCriticLoss

    module = PopArtOutput(MLP(in_features=2, out_features=1, num_cells=[4]), 1)
    module.update(torch.tensor([[10.0], [30.0]]))  # μ = 20, σ = 10
    value = ValueOperator(module, in_keys=["observation"])
    td = TensorDict({"observation": torch.randn(6, 2), "value_target": torch.randn(6, 1)}, [6])
    with torch.no_grad():
        pred = value(td.clone())["state_value"]
        got = ValueAndCostCriticLoss(value)(td)["loss_value"]
    torch.testing.assert_close(got, ((pred - td["value_target"]) / 10).square().mean())
    with pytest.raises(ValueError, match="NaN"):
        module.update(torch.tensor([[float("nan")]]))
    with pytest.raises(ValueError, match="last nn.Linear must have 3 outputs"):
        PopArtOutput(MLP(in_features=2, out_features=1, num_cells=[4]), 3)
    with pytest.raises(ValueError, match="momentum"):
        PopArtOutput(MLP(in_features=2, out_features=1, num_cells=[4]), 1, momentum=0.0)
