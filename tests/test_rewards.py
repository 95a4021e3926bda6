"""Reward terms by name (``envs.rewards``): a registered term adds scale × its value to r_t in
both task implementations and in the TorchRL env, is reported like the built-in three, and bad
registrations, configs and return values are refused by name."""

import numpy as np
import pytest
import torch

import envs
from envs.rewards import add_extra_rewards, register_reward, reward_term_names
from legged.teacher import PRESETS, TeacherConfig
from torchrl_cmdp.training.configs import parse_config


def _abduction_sq(signals, cfg):  # Σ (q_abduction)²: a "keep the hips in" shaping term
    q = signals["joint_pos"].astype(np.float64)
    return (q[:, 0::3] ** 2).sum(1)


register_reward("abduction_sq", _abduction_sq, replace=True)


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_a_registered_term_adds_its_scaled_value_to_the_reward(kernel):
    kw = dict(num_envs=3, seed=4, task_kernel=kernel)
    plain = envs.LocomotionCore(envs.LocomotionConfig(**kw))
    extra = envs.LocomotionCore(envs.LocomotionConfig(extra_rewards={"abduction_sq": -0.5}, **kw))
    rng = np.random.default_rng(0)
    for core in (plain, extra):
        core.reset()
    for _ in range(5):
        a = rng.normal(0, 0.5, (3, plain.nj))
        p, e = plain.step(a), extra.step(a)
        by_hand = -0.5 * (e["signals"]["joint_pos"][:, 0::3].astype(np.float64) ** 2).sum(1)
        np.testing.assert_allclose(e["reward_terms"]["abduction_sq"], by_hand, rtol=1e-6)
        np.testing.assert_allclose(e["reward"], p["reward"] + by_hand, rtol=1e-5, atol=1e-7)
        for k in envs.BUILTIN_REWARDS:  # the built-in terms are untouched
            np.testing.assert_array_equal(e["reward_terms"][k], p["reward_terms"][k])
        assert (by_hand < 0).all()


def test_the_torchrl_env_and_the_evaluation_carry_the_term():
    cfg = envs.LocomotionConfig(num_envs=2, extra_rewards={"abduction_sq": -1.0})
    env = envs.LeggedLocomotion(cfg)
    assert reward_term_names(cfg) == ("tracking", "torque", "smoothness", "abduction_sq")
    assert "abduction_sq" in env.reward_spec["reward_terms"].keys()
    td = env.rand_step(env.reset())
    terms = td["next", "reward_terms"]
    total = sum(terms[k] for k in reward_term_names(cfg))
    torch.testing.assert_close(td["next", "reward"], total, rtol=1e-5, atol=1e-6)
    from torchrl.envs.utils import check_env_specs

    check_env_specs(env)


def test_bad_terms_configs_and_values_are_refused_by_name():
    with pytest.raises(ValueError, match=r"^register_reward: 'torque' is a built-in term"):
        register_reward("torque", _abduction_sq)
    with pytest.raises(ValueError, match=r"^register_reward: 'abduction_sq' is registered already"):
        register_reward("abduction_sq", _abduction_sq)
    with pytest.raises(ValueError, match=r"^register_reward: name must be an identifier"):
        register_reward("not a name", _abduction_sq)
    with pytest.raises(ValueError, match=r"^LocomotionConfig\.extra_rewards: must map registered"):
        envs.LocomotionConfig(extra_rewards={"nope": 1.0}).validate()
    with pytest.raises(ValueError, match=r"^LocomotionConfig\.extra_rewards: must map registered"):
        envs.LocomotionConfig(extra_rewards={"abduction_sq": float("nan")}).validate()
    register_reward("wrong_shape", lambda s, cfg: np.zeros(5), replace=True)
    out = {"reward": np.zeros(2), "reward_terms": {}, "signals": {}}
    cfg = envs.LocomotionConfig(extra_rewards={"wrong_shape": 1.0})
    with pytest.raises(
        ValueError, match=r"^reward term 'wrong_shape': must return 2 finite values"
    ):
        add_extra_rewards(out, cfg)


def test_the_teacher_cli_sets_extra_rewards():
    cfg, _ = parse_config(TeacherConfig, PRESETS, ["--extra-rewards", "abduction_sq=-0.25"])
    assert cfg.task.extra_rewards == {"abduction_sq": -0.25}
    assert cfg.env_config().extra_rewards == {"abduction_sq": -0.25}
    with pytest.raises(SystemExit, match=r"^error: TeacherConfig\.extra_rewards: must map"):
        parse_config(TeacherConfig, PRESETS, ["--extra-rewards", "nope=1"])
