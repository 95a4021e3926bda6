import pytest
import torch
from tensordict import TensorDict
from torch.distributions import Normal

from torchrl_cmdp.modules import (
    MultiHeadCostValue,
    SeparateCostValues,
    StudentActor,
    TeacherActor,
    count_parameters,
    make_gaussian_actor,
    matched_separate_width,
    update_running_normalizers,
)


def test_multi_head_has_at_most_15_percent_of_separate_params_at_k10():
    mh = MultiHeadCostValue(["observation"], 10, in_features=100, num_cells=[256, 256])
    sep = SeparateCostValues(["observation"], 10, in_features=100, num_cells=[256, 256])
    # Hand count: backbone (101·256 + 257·256) + heads 257·10; separate: 10·(101·256 + 257·256 + 257)
    assert count_parameters(mh) == 101 * 256 + 257 * 256 + 257 * 10
    assert count_parameters(sep) == 10 * (101 * 256 + 257 * 256 + 257)
    assert count_parameters(mh) / count_parameters(sep) <= 0.15


def test_matched_width_matches_param_count():
    mh = MultiHeadCostValue(["observation"], 10, in_features=100, num_cells=[256, 256])
    w = matched_separate_width(100, 10, count_parameters(mh))
    small = SeparateCostValues(["observation"], 10, in_features=100, num_cells=[w, w])
    bigger = SeparateCostValues(["observation"], 10, in_features=100, num_cells=[w + 1, w + 1])
    assert count_parameters(small) <= count_parameters(mh) < count_parameters(bigger)


def test_heads_are_linear_maps_of_one_backbone():
    mh = MultiHeadCostValue(["a", "b"], 4, in_features=7, num_cells=[32, 16])
    td = TensorDict({"a": torch.randn(5, 3), "b": torch.randn(5, 4)}, [5])
    out = mh(td)["cost_value"]
    net = mh.module
    feat = net.backbone(torch.cat([td["a"], td["b"]], -1))
    for k in range(4):
        torch.testing.assert_close(out[:, k], feat @ net.heads.weight[k] + net.heads.bias[k])
    sep = SeparateCostValues(["a", "b"], 4, in_features=7, num_cells=[8, 8])
    out = sep(td)["cost_value"]
    for k in range(4):
        torch.testing.assert_close(
            out[:, k : k + 1], sep.module.nets[k](torch.cat([td["a"], td["b"]], -1))
        )


def test_critic_requires_in_features():
    with pytest.raises(ValueError, match="in_features"):
        MultiHeadCostValue(["observation"], 3)
    with pytest.raises(ValueError, match="num_costs"):
        MultiHeadCostValue(["observation"], 0, in_features=3)


def test_gaussian_actor_std_is_state_independent_and_log_prob_is_normal():
    actor = make_gaussian_actor(["observation"], 5, 3, num_cells=[16], init_std=0.3)
    td = actor(TensorDict({"observation": torch.randn(6, 5)}, [6]))
    scale = td["scale"]
    torch.testing.assert_close(scale, torch.full_like(scale, 0.3))  # same for every state
    ref = Normal(td["loc"], td["scale"]).log_prob(td["action"]).sum(-1)
    torch.testing.assert_close(td["action_log_prob"], ref)


def test_gaussian_actor_normalizes_its_concatenated_inputs():
    actor = make_gaussian_actor(["a", "b"], 5, 2, num_cells=[16], normalize_inputs=True)
    a, b = torch.randn(500, 2) * 4 + 3, torch.randn(500, 3) * 0.01 - 1
    assert update_running_normalizers(actor, x=torch.cat([a, b], -1)) == 1
    out = actor(TensorDict({"a": a[:7], "b": b[:7]}, [7]))
    x = torch.cat([a, b], -1)
    # by hand: the population moments of every sample the normaliser saw, ε = 1e-2
    z = (x[:7] - x.mean(0)) / (x.var(0, unbiased=False).sqrt() + 1e-2)
    head = actor.module[0].module.module  # ProbabilisticActor → TensorDictModule → NormalizedInputs
    torch.testing.assert_close(out["loc"], head(z.clamp(-10, 10))[0], rtol=1e-5, atol=1e-6)
    assert out["loc"].abs().max() > 0  # (the head is not zero: the comparison can fail)


def test_teacher_latent_is_encoder_of_privileged_state():
    actor = TeacherActor(
        obs_dim=10, privileged_dim=6, action_dim=3, latent_dim=4, encoder_cells=[8]
    )
    td = TensorDict({"observation": torch.randn(2, 10), "privileged": torch.randn(2, 6)}, [2])
    out = actor(td)
    torch.testing.assert_close(out["latent"], actor.net.encoder(td["privileged"]))
    loc, _ = actor.net.head(torch.cat([td["observation"], out["latent"]], -1))
    torch.testing.assert_close(out["loc"], loc)
    # The privileged input matters.
    td2 = td.clone()
    td2["privileged"] = td2["privileged"] + 1.0
    assert not torch.allclose(actor(td2)["loc"], out["loc"])


def test_student_gru_carries_hidden_state_like_torch_gru():
    torch.manual_seed(0)
    student = StudentActor(obs_dim=5, action_dim=2, latent_dim=3, hidden_size=8, actor_cells=[16])
    gru_module = student.module[0].module[0]
    to_latent = student.module[0].module[1].module
    obs = torch.randn(4, 5)  # 4 time steps, batch of one
    h = torch.zeros(1, 8)
    latents = []
    for t in range(4):
        td = TensorDict(
            {
                "observation": obs[t : t + 1],
                "is_init": torch.tensor([[t == 0]]),
                "student_hidden_state": h.unsqueeze(0),
            },
            [1],
        )
        out = student(td)
        latents.append(out["student_latent"])
        h = out["next", "student_hidden_state"][0]
    # Reference: torch's GRU over the whole sequence with the same weights.
    ref_gru = torch.nn.GRU(5, 8, batch_first=True)
    ref_gru.load_state_dict(gru_module.gru.state_dict())
    seq, _ = ref_gru(obs.unsqueeze(0))
    torch.testing.assert_close(torch.cat(latents), to_latent(seq[0]), atol=1e-5, rtol=1e-5)


def test_student_training_mode_restarts_the_gru_where_an_episode_starts_inside_a_chunk():
    # Distillation trains on [envs, T] chunks in recurrent mode. Env 0 starts an episode at steps
    # 0 and 3 (the primer wrote a zero hidden state there); env 1's chunk continues an episode,
    # so its GRU must start from the hidden state carried at step 0. Elsewhere the stored hidden
    # states are junk the GRU must not read (it runs its own recurrence through the chunk).
    from torchrl.modules import set_recurrent_mode

    torch.manual_seed(0)
    student = StudentActor(obs_dim=5, action_dim=2, latent_dim=3, hidden_size=8, actor_cells=[16])
    gru_module, to_latent = student.module[0].module[0], student.module[0].module[1].module
    obs = torch.randn(2, 6, 5)
    is_init = torch.zeros(2, 6, 1, dtype=torch.bool)
    is_init[0, 0] = is_init[0, 3] = True
    hidden = 10 * torch.randn(2, 6, 1, 8)
    hidden[0, 0] = hidden[0, 3] = 0.0
    h0 = hidden[1, 0].clone()
    td = TensorDict(
        {"observation": obs, "is_init": is_init, "student_hidden_state": hidden}, [2, 6]
    )
    with set_recurrent_mode(True):
        latent = student(td)["student_latent"]
    ref = torch.nn.GRU(5, 8, batch_first=True)
    ref.load_state_dict(gru_module.gru.state_dict())
    zero = torch.zeros(1, 1, 8)
    for env, a, b, start in [(0, 0, 3, zero), (0, 3, 6, zero), (1, 0, 6, h0[None])]:
        seq, _ = ref(obs[env : env + 1, a:b], start)
        torch.testing.assert_close(latent[env, a:b], to_latent(seq[0]), atol=1e-5, rtol=1e-5)


def test_teacher_actor_std_floor_clamps_and_stops_the_std_gradient():
    from tensordict import TensorDict

    from torchrl_cmdp.modules import TeacherActor

    actor = TeacherActor(obs_dim=5, privileged_dim=3, action_dim=2, init_std=0.2, min_std=0.1)
    td = TensorDict({"observation": torch.randn(4, 5), "privileged": torch.randn(4, 3)}, [4])
    log_std = actor.net.head.scale.state_independent_scale
    assert torch.allclose(actor(td.clone())["scale"], torch.full((4, 2), 0.2))
    with torch.no_grad():
        log_std.copy_(torch.tensor([torch.log(torch.tensor(0.05)), torch.log(torch.tensor(0.3))]))
    out = actor(td.clone())
    torch.testing.assert_close(out["scale"][0], torch.tensor([0.1, 0.3]))  # hand values
    out["scale"].sum().backward()
    assert log_std.grad[0] == 0 and log_std.grad[1] == pytest.approx(4 * 0.3, rel=1e-5)
    with pytest.raises(ValueError, match="init_std.*min_std"):
        TeacherActor(obs_dim=5, privileged_dim=3, action_dim=2, init_std=0.05, min_std=0.1)
    with pytest.raises(ValueError, match="min_std"):
        TeacherActor(obs_dim=5, privileged_dim=3, action_dim=2, min_std=0.0)


def test_set_std_sets_every_dimension_and_refuses_values_below_the_floor():
    actor = TeacherActor(obs_dim=5, privileged_dim=3, action_dim=2, init_std=0.2, min_std=0.05)
    td = TensorDict({"observation": torch.randn(4, 5), "privileged": torch.randn(4, 3)}, [4])
    head = actor.net.head
    head.set_std(0.07)
    torch.testing.assert_close(actor(td.clone())["scale"], torch.full((4, 2), 0.07))
    head.set_std(0.05)  # the floor itself is allowed
    torch.testing.assert_close(actor(td.clone())["scale"], torch.full((4, 2), 0.05))
    with pytest.raises(ValueError, match="set_std.*min_std"):
        head.set_std(0.04)


@pytest.mark.parametrize("normalize_inputs", [False, True])
def test_cost_critic_loads_a_changed_constraint_set_by_name(normalize_inputs):
    """Added, removed and reordered constraints: the backbone and every kept head are the saved
    ones bit for bit, a new head is this critic's own fresh row, a removed one is gone."""
    torch.manual_seed(0)
    kw = dict(in_features=5, num_cells=[16, 8], normalize_inputs=normalize_inputs)
    old = MultiHeadCostValue(["x"], num_costs=3, **kw)
    if normalize_inputs:  # a normaliser with statistics, not its initial identity
        update_running_normalizers(old, x=torch.randn(64, 5) * 3 + 1)
    new = MultiHeadCostValue(["x"], num_costs=3, **kw)
    fresh = {k: v.clone() for k, v in new.state_dict().items()}
    added = new.load_state_dict_by_name(old.state_dict(), ["a", "b", "c"], ["c", "new", "a"])
    assert added == ["new"]
    saved, got = old.state_dict(), new.state_dict()
    for key in saved:
        if key.endswith(("heads.weight", "heads.bias")):
            assert torch.equal(got[key][0], saved[key][2]) and torch.equal(
                got[key][2], saved[key][0]
            )
            assert torch.equal(got[key][1], fresh[key][1])  # the new head: untouched
        else:
            assert torch.equal(got[key], saved[key]), key
    x = TensorDict({"x": torch.randn(7, 5)}, [7])
    v_old, v_new = old(x.clone())["cost_value"], new(x.clone())["cost_value"]
    assert torch.equal(v_new[:, [2, 0]], v_old[:, [0, 2]])  # "b" was removed


def test_cost_critic_by_name_refuses_what_does_not_fit():
    a = MultiHeadCostValue(["x"], num_costs=2, in_features=3, num_cells=[4])
    b = MultiHeadCostValue(["x"], num_costs=2, in_features=3, num_cells=[4])
    with pytest.raises(
        ValueError, match=r"^MultiHeadCostValue\.load_state_dict_by_name: 3 names for 2 heads$"
    ):
        b.load_state_dict_by_name(a.state_dict(), ["p", "q"], ["p", "q", "r"])
    with pytest.raises(ValueError, match=r"repeated entries in saved_names \['p', 'p'\]$"):
        b.load_state_dict_by_name(a.state_dict(), ["p", "p"], ["p", "q"])
    with pytest.raises(ValueError, match=r"the saved critic has 2 heads, saved_names has 3$"):
        b.load_state_dict_by_name(a.state_dict(), ["p", "q", "r"], ["p", "q"])
    normed = MultiHeadCostValue(["x"], num_costs=2, in_features=3, num_cells=[4],
                                normalize_inputs=True)  # fmt: skip
    with pytest.raises(KeyError, match="lacks or the other way round"):
        b.load_state_dict_by_name(normed.state_dict(), ["p", "q"], ["p", "q"])
