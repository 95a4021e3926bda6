"""CostPenalty (the reward-only route: r ← r − Σ w_k c_k) against the costs themselves: a
hand-computed batch, and the same legged env with and without it under one action sequence."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

import envs
from torchrl_cmdp.transforms import CostPenalty


def test_the_penalty_is_the_weighted_sum_of_the_named_columns():
    g = torch.Generator().manual_seed(0)
    cost = torch.rand(5, 3, generator=g)
    reward = torch.randn(5, 1, generator=g)
    t = CostPenalty(["a", "b", "c"], {"c": 2.5, "a": 0.5})
    out = t._call(TensorDict({"reward": reward.clone(), "cost": cost}, [5]))
    expected = reward[:, 0] - (0.5 * cost[:, 0] + 2.5 * cost[:, 2])  # b's weight is 0
    torch.testing.assert_close(out["reward"][:, 0], expected)
    torch.testing.assert_close(out["reward_terms", "cost_penalty"][:, 0], expected - reward[:, 0])


@pytest.mark.parametrize(
    "names, weights, match",
    [
        (["a"], {"b": 1.0}, r"weights for \['b'\], which are not among the costs \['a'\]"),
        (["a"], {"a": -1.0}, r"finite and ≥ 0, got \{'a': -1.0\}"),
        (["a"], {"a": float("nan")}, "finite and ≥ 0"),
    ],
)
def test_bad_weights_are_refused_by_name(names, weights, match):
    with pytest.raises(ValueError, match=match):
        CostPenalty(names, weights)


def test_a_missing_cost_or_a_column_mismatch_is_named():
    t = CostPenalty(["a", "b"], {"a": 1.0})
    with pytest.raises(KeyError, match="no 'cost' in the step's output"):
        t._call(TensorDict({"reward": torch.zeros(2, 1)}, [2]))
    with pytest.raises(ValueError, match=r"the cost has 3 columns, the names are 2"):
        t._call(TensorDict({"reward": torch.zeros(2, 1), "cost": torch.zeros(2, 3)}, [2]))


def test_on_the_legged_env_the_reward_drops_by_exactly_the_weighted_cost():
    weights = {"gait_pattern": 3.0, "contact_velocity": 10.0}

    def env(penalised: bool):
        base = envs.LeggedLocomotion(num_envs=4, seed=3)
        out = TransformedEnv(base, envs.paper_cost_transform(base))
        if penalised:
            names = envs.paper_constraints("go1").measured.names
            out.append_transform(CostPenalty(names, weights))
        return out

    check_env_specs(env(True))
    plain, penalised = env(False), env(True)
    torch.manual_seed(0)
    actions = 0.3 * torch.randn(20, 4, plain.action_spec.shape[-1])
    a, b = plain.reset(), penalised.reset()
    names = list(envs.paper_constraints("go1").measured.names)
    total = 0.0
    for act in actions:
        a = plain.step(a.set("action", act))
        b = penalised.step(b.set("action", act))
        cost = a["next", "cost"]
        torch.testing.assert_close(b["next", "cost"], cost)  # the same transitions
        pen = sum(w * cost[:, names.index(n)] for n, w in weights.items())
        torch.testing.assert_close(b["next", "reward"][:, 0], a["next", "reward"][:, 0] - pen)
        torch.testing.assert_close(b["next", "reward_terms", "cost_penalty"][:, 0], -pen)
        total += float(pen.sum())
        a, b = a["next"].clone(), b["next"].clone()
    assert total > 0  # the sequence did cost something: the comparison is not 0 == 0


def test_teacher_config_checks_the_cost_rewards_against_the_run_constraints():
    from legged.teacher import TeacherConfig

    with pytest.raises(ValueError, match=r"cost_rewards: must map constraint names to finite"):
        TeacherConfig(cost_rewards={"body_contact": -1.0}).validate()
    with pytest.raises(
        ValueError, match=r"cost_rewards: \['gait_pattern'\] are not among the run's measured"
    ):
        TeacherConfig(constraints=("body_contact",), cost_rewards={"gait_pattern": 1.0}).validate()
    TeacherConfig(algorithm="trpo", cost_rewards={"gait_pattern": 1.0}).validate()
