"""The command curriculum (``envs.command_curriculum.CommandFocus``): the lag against hand values
and against a recomputation from the env's own signals, the focused draw's statistics (scipy),
resume, and that evaluation and probes never see it."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

import envs
from envs.command_curriculum import CommandFocus
from legged.teacher import TeacherConfig
from torchrl_cmdp.training.configs import replace_fields


def test_lag_matches_the_hand_computed_forgetting_sums():
    # half-life 1 step: each update halves the old sums (which start at 1, 1: full lag)
    f = CommandFocus(focus=0.5, halflife_steps=1)
    f.update(np.array([[2.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 1.0]]))
    # err² = 0.5·1 + (1, 0, 0) = (1.5, 0.5, 0.5); c² = 0.5·1 + (4, 0, 1) = (4.5, 0.5, 1.5)
    np.testing.assert_allclose(f.lag, [1 / 3, 1.0, 1 / 3])
    f.update(np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]] * 2))
    # err² = (0.75, 0.25, 0.25) + (0, 0, 0); c² = (2.25, 0.25, 0.75) + (2, 0, 0)
    np.testing.assert_allclose(f.lag, [0.75 / 4.25, 1.0, 1 / 3])
    # weights ∝ (lag − min lag)², focus share = focus · (max − min)
    lag = np.array([0.75 / 4.25, 1.0, 1 / 3])
    w = (lag - lag.min()) ** 2
    np.testing.assert_allclose(f.axis_weights(), w / w.sum())
    assert f.axis_weights()[0] == 0.0, "the best-followed axis is never focused"
    assert f.focus_probability == pytest.approx(0.5 * (1.0 - 0.75 / 4.25))


def test_lag_is_clipped_and_weights_stay_a_distribution():
    f = CommandFocus(focus=1.0, halflife_steps=5)
    for _ in range(100):  # moving the wrong way: error larger than the command
        f.update(np.array([[1.0, 0.5, 1.0]]), np.array([[-1.0, 0.5, 1.0]]))
    np.testing.assert_allclose(f.lag, [1.0, 0.0, 0.0], atol=1e-4)  # (the start sums decayed)
    np.testing.assert_allclose(f.axis_weights(), [1.0, 0.0, 0.0], atol=1e-6)
    f.err_sq[:] = 0.0  # perfect on every axis: no preference, and no focus
    np.testing.assert_allclose(f.axis_weights(), [1 / 3] * 3)
    assert f.focus_probability == 0.0


def test_axes_that_lag_alike_leave_the_draws_as_they_are():
    f = CommandFocus(focus=1.0, halflife_steps=10)  # the start: every axis lags fully
    rng = np.random.default_rng(0)
    drawn = rng.uniform(-1, 1, (1000, 3))
    np.testing.assert_array_equal(f.sample(rng, drawn, -np.ones(3), np.ones(3)), drawn)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"focus": 1.5, "halflife_steps": 10}, "focus: must lie in \\[0, 1\\]"),
        ({"focus": 0.5, "halflife_steps": 0.5}, "halflife_steps: must be ≥ 1"),
        ({"focus": 0.5, "halflife_steps": 10, "power": 0}, "power: must be > 0"),
    ],
)
def test_bad_arguments_name_the_argument(kw, match):
    with pytest.raises(ValueError, match=match):
        CommandFocus(**kw)


def test_the_focused_draw_has_the_configured_share_axes_and_values():
    f = CommandFocus(focus=0.4, halflife_steps=10)
    f.err_sq, f.cmd_sq = np.array([0.5, 1.0, 0.0]), np.ones(3)  # lag (0.5, 1, 0) → (0.2, 0.8, 0)
    lo, hi = np.array([-1.0, -0.5, -1.0]), np.array([1.0, 0.5, 1.0])
    rng = np.random.default_rng(0)
    n = 40_000
    drawn = rng.uniform(lo, hi, (n, 3))
    out = f.sample(rng, drawn, lo, hi)
    focused = (out != 0).sum(1) == 1
    unchanged = (out == drawn).all(1)
    assert (focused ^ unchanged).all(), "a row is either focused or left as drawn"
    share = focused.mean()
    assert abs(share - 0.4) < 4 * np.sqrt(0.4 * 0.6 / n), share
    axis = np.argmax(out[focused] != 0, axis=1)
    counts = np.bincount(axis, minlength=3)
    assert counts[2] == 0, "an axis with zero lag is never focused"
    chi = stats.chisquare(counts[:2], focused.sum() * np.array([0.2, 0.8]))
    assert chi.pvalue > 1e-3, (counts, chi)
    for a in (0, 1):  # the focused value is uniform over that axis's range
        v = out[focused][axis == a, a]
        ks = stats.kstest(v, stats.uniform(loc=lo[a], scale=hi[a] - lo[a]).cdf)
        assert ks.pvalue > 1e-3, (a, ks)


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_the_env_feeds_the_lag_its_own_commands_and_velocities(kernel):
    """The core's lag sums, recomputed from the signals its steps returned (command and body
    velocity), with the forgetting factor of the configured half-life."""
    cfg = envs.LocomotionConfig(num_envs=6, command_focus=0.7, command_focus_halflife_steps=20,
                                task_kernel=kernel, command_resample_s=0.5, seed=3)  # fmt: skip
    core = envs.LocomotionCore(cfg)
    core.reset()
    rng = np.random.default_rng(1)
    decay, err, cmd = 0.5 ** (1 / 20), np.ones(3), np.ones(3)
    for _ in range(120):
        out = core.step(rng.normal(0, 0.3, (6, core.nj)))
        s = out["signals"]
        c = s["command"]
        v = np.concatenate([s["base_lin_vel"][:, :2], s["base_ang_vel"][:, 2:]], 1)
        err = decay * err + ((c - v) ** 2).sum(0)
        cmd = decay * cmd + (c**2).sum(0)
    np.testing.assert_allclose(core.command_focus.err_sq, err, rtol=1e-5)
    np.testing.assert_allclose(core.command_focus.cmd_sq, cmd, rtol=1e-5)
    # a policy of noise follows nothing: every axis lags (nearly) fully
    assert (core.command_focus.lag > 0.8).all(), core.command_focus.lag


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_the_tracking_weight_follows_the_mean_lag(kernel):
    """k_c = k_tracking + (k_tracking_end − k_tracking)(1 − mean ℓ), ℓ from before the step: the
    tracking reward each step returns is −k_c × its tracking error, k_c recomputed by hand from
    the lag sums (set here as if v_x were followed and ω_z half), then from the sums the steps
    themselves accumulate."""
    cfg = envs.LocomotionConfig(num_envs=5, command_focus=0.5, command_focus_halflife_steps=4,
                                k_tracking=10.0, k_tracking_end=50.0, task_kernel=kernel,
                                seed=2)  # fmt: skip
    core = envs.LocomotionCore(cfg)
    core.reset()
    assert core.k_tracking == 10.0  # every axis lags fully at the start
    core.command_focus.err_sq = np.array([0.0, 1.0, 0.5])  # lags (0, 1, 0.5): mean 0.5
    assert core.k_tracking == pytest.approx(30.0)
    rng = np.random.default_rng(4)
    seen = set()
    for _ in range(25):
        f = core.command_focus
        lag = np.clip(f.err_sq / f.cmd_sq, 0, 1)
        k = 10.0 + 40.0 * (1.0 - lag.mean())
        out = core.step(rng.normal(0, 0.2, (5, core.nj)))
        np.testing.assert_allclose(
            out["reward_terms"]["tracking"], -k * out["signals"]["tracking_error"][:, 0],
            rtol=1e-5, atol=1e-6,
        )  # fmt: skip
        seen.add(round(k, 3))
        core.reset(out["terminated"] | out["truncated"])
    assert len(seen) >= 4  # the weight moved with the lags (30 → ~10 as noise lags fully)


def test_the_tracking_weight_needs_the_command_curriculum():
    with pytest.raises(ValueError, match="k_tracking_end: .*needs command_focus > 0"):
        envs.LocomotionConfig(k_tracking_end=30.0).validate()
    with pytest.raises(ValueError, match="TeacherConfig.k_tracking_end: must be a finite"):
        replace_fields(TeacherConfig(), k_tracking_end=-1.0).validate()
    with pytest.raises(ValueError, match="TeacherConfig.k_tracking_end"):
        replace_fields(TeacherConfig(), k_tracking_end=30.0, command_focus=0.0).validate()
    # held-command probes measure no lag: k_c stays k_tracking
    held = envs.LocomotionConfig(num_envs=1, command_focus=1.0, k_tracking_end=50.0,
                                 held_commands=((1.0, 0, 0),))  # fmt: skip
    assert envs.LocomotionCore(held).k_tracking == 10.0


def test_a_restored_env_continues_the_same_commands_and_lag():
    cfg = envs.LocomotionConfig(num_envs=4, command_focus=0.9, command_resample_s=0.2, seed=5)
    a = envs.LocomotionCore(cfg)
    a.reset()
    zeros = np.zeros((4, a.nj))
    for _ in range(30):
        a.step(zeros)
    a.command_focus.err_sq *= np.array([0.01, 1.0, 1.0])  # as if v_x were followed: focus on
    b = envs.LocomotionCore(cfg)
    b.load_state_dict(a.state_dict())
    for _ in range(40):
        a.step(zeros)
        b.step(zeros)
        np.testing.assert_array_equal(a.command, b.command)
    np.testing.assert_array_equal(a.command_focus.err_sq, b.command_focus.err_sq)
    assert a.command_focus.focus_probability > 0.3  # (the scaled sum is forgotten slowly)
    # 40 steps at 0.2 s resamples: focused single-axis commands did occur
    assert ((a.command != 0).sum(1) == 1).any()


def test_off_by_default_and_never_in_probes_or_evaluation():
    assert envs.LocomotionCore(envs.LocomotionConfig(num_envs=2)).command_focus is None
    held = envs.LocomotionConfig(num_envs=2, command_focus=1.0, held_commands=((1.0, 0, 0),))
    assert envs.LocomotionCore(held).command_focus is None
    # evaluation draws the paper's commands: the same metrics with or without the curriculum
    import torch
    from tensordict.nn import TensorDictModule

    from envs.evaluation import evaluate_policy

    class Stand(torch.nn.Module):
        def forward(self, obs):
            return torch.zeros(obs.shape[:-1] + (12,))

    policy = TensorDictModule(Stand(), in_keys=["observation"], out_keys=["action"])
    base = envs.LocomotionConfig(num_envs=2)
    plain = evaluate_policy(policy, base, num_envs=2, seconds=0.4, seed=7)
    focused = evaluate_policy(policy, replace(base, command_focus=1.0), num_envs=2, seconds=0.4,
                              seed=7)  # fmt: skip
    assert plain == focused
    weighted = evaluate_policy(policy, replace(base, command_focus=1.0, k_tracking_end=50.0),
                               num_envs=2, seconds=0.4, seed=7)  # fmt: skip
    assert plain == weighted  # (its rewards at k_tracking)


@pytest.mark.parametrize(
    "field, value, match",
    [
        (
            "command_focus",
            1.5,
            "TeacherConfig.command_focus: must be a finite number in \\[0, 1\\]",
        ),
        ("command_focus", -0.1, "TeacherConfig.command_focus"),
        ("command_focus_halflife_steps", 0.5, "TeacherConfig.command_focus_halflife_steps"),
    ],
)
def test_teacher_config_refuses_bad_curriculum_fields(field, value, match):
    with pytest.raises(ValueError, match=match):
        replace_fields(TeacherConfig(), **{field: value}).validate()


@pytest.mark.parametrize(
    ("lag_vy", "gain", "expected"),
    [
        (0.3, 1.0, 0.8 * 0.3),
        (0.3, 2.0, 0.8 * 0.6),
        (0.5, 2.0, 0.8),
        (0.9, 2.0, 0.8),
        (0.1, 4.0, 0.32),
    ],
)
def test_focus_gain_scales_the_share_up_to_focus(lag_vy, gain, expected):
    f = CommandFocus(focus=0.8, halflife_steps=10, gain=gain)
    f.err_sq, f.cmd_sq = np.array([0.0, lag_vy, 0.0]), np.ones(3)  # gap = lag_vy
    assert f.focus_probability == pytest.approx(expected)  # 0.8·min(1, g·gap) by hand


def test_focus_gain_is_validated_in_both_configs():
    with pytest.raises(ValueError, match="CommandFocus.gain: must be > 0"):
        CommandFocus(focus=0.5, halflife_steps=10, gain=0.0)
    with pytest.raises(ValueError, match="command_focus_gain"):
        envs.LocomotionConfig(command_focus=0.5, command_focus_gain=-1.0).validate()
    with pytest.raises(ValueError, match="command_focus_gain"):
        replace_fields(TeacherConfig(), command_focus_gain=0.0).validate()
    core = envs.LocomotionCore(
        envs.LocomotionConfig(num_envs=2, command_focus=0.5, command_focus_gain=3.0)
    )
    assert core.command_focus.gain == 3.0


def test_commanded_only_lag_ignores_drift_on_uncommanded_axes():
    # single-axis lateral commands; the policy follows v_y exactly and drifts 0.3 on the others
    cmd = np.array([[0.0, 0.5, 0.0], [1.0, 0.0, 0.0]])
    vel = np.array([[0.3, 0.5, 0.3], [0.5, 0.0, 0.3]])
    plain = CommandFocus(focus=1.0, halflife_steps=1e9)  # no forgetting: plain sums
    masked = CommandFocus(focus=1.0, halflife_steps=1e9, commanded_only=True)
    for f in (plain, masked):
        f.err_sq, f.cmd_sq = np.zeros(3), np.zeros(3)
        f.update(cmd, vel)
    # by hand: plain err (0.09 + 0.25, 0, 0.09 + 0.09), cmd (1, 0.25, 0)
    np.testing.assert_allclose(plain.err_sq, [0.34, 0.0, 0.18])
    np.testing.assert_allclose(plain.lag, [0.34, 0.0, 1.0])  # ω_z: error and no command
    # masked: v_x counts only row 1 (0.25), ω_z nothing (never commanded → lag 1 by definition)
    np.testing.assert_allclose(masked.err_sq, [0.25, 0.0, 0.0])
    np.testing.assert_allclose(masked.lag, [0.25, 0.0, 1.0])
    core = envs.LocomotionCore(
        envs.LocomotionConfig(num_envs=2, command_focus=0.5, command_focus_commanded_only=True)
    )
    assert core.command_focus.commanded_only
    with pytest.raises(ValueError, match="command_focus_commanded_only"):
        envs.LocomotionConfig(command_focus_commanded_only="yes").validate()
