"""Evaluation metrics against hand values; the report card's table and plots."""

import math

import pytest
import torch

import envs
from envs.evaluation import evaluate_policy, tracking_error_parts, traversability
from envs.report import constraint_line, plot_run
from torchrl_cmdp.modules import TeacherActor


def test_traversability_hand_values():
    c = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]])
    full = traversability(c, torch.tensor([[1.0, 0.3, 0.0], [0.0, 0.9, 0.0], [5.0, 5.0, 0.0]]))
    assert full == 1.0  # progress clipped at the command; the turn-in-place row is ignored
    half = traversability(c[:2], torch.tensor([[0.5, -2.0, 0], [0.0, 0.25, 0]]))
    assert math.isclose(half, 0.5, abs_tol=1e-7)
    assert traversability(c[:1], torch.tensor([[-1.0, 0.0, 0.0]])) == 0.0  # backwards = no progress
    assert math.isnan(traversability(c[2:], torch.zeros(1, 3)))


def test_tracking_error_parts_tell_the_three_axes_apart():
    from tensordict import TensorDict

    # two steps; each axis off by its own amount, and the unused components (v_z, ω_x, ω_y) large
    cmd = torch.tensor([[1.0, 0.5, -1.0], [0.0, 0.0, 0.0]])
    lin = torch.tensor([[0.7, 0.5, 9.0], [0.0, -0.2, 9.0]])
    ang = torch.tensor([[9.0, 9.0, -1.0], [9.0, 9.0, 0.5]])
    sig = TensorDict({"command": cmd, "base_lin_vel": lin, "base_ang_vel": ang}, [2])
    parts = tracking_error_parts(sig)
    # by hand: v_x (0.3² + 0) / 2, v_y (0 + 0.2²) / 2, ω_z (0 + 0.5²) / 2
    assert parts["tracking_error/vx"] == pytest.approx(0.045)
    assert parts["tracking_error/vy"] == pytest.approx(0.02)
    assert parts["tracking_error/wz"] == pytest.approx(0.125)


def test_standing_policy_scores_the_command_distribution_and_satisfies_static_constraints():
    base = envs.LeggedLocomotion(num_envs=2)
    actor = TeacherActor(base.core.obs_dim, base.core.priv_dim, base.core.nj)  # ≈ nominal pose
    m = evaluate_policy(actor, base.config, num_envs=16, seconds=2.0, seed=3)
    # standing still: E‖c_xy‖² + E c_wz² = (1/3 + 1/12) + 1/3 = 0.75 for the default ranges
    assert 0.5 < m["tracking_error"] < 1.0
    parts = [m[f"tracking_error/{k}"] for k in ("vx", "vy", "wz")]
    assert math.isclose(sum(parts), m["tracking_error"], rel_tol=1e-5)  # the metric's three parts
    # standing still, each part ≈ E[c²] of its range: 1/3, 1/12, 1/3 (16 envs × 2 s: loose)
    assert 0.15 < parts[0] < 0.55 and 0.02 < parts[1] < 0.17 and 0.15 < parts[2] < 0.55
    assert m["cost/joint_position"] == 0 and m["cost/body_contact"] == 0
    assert m["traversability"] < 0.1 and m["falls_per_env_minute"] == 0
    assert m["torque_sq"] > 0 and m["env_steps"] == 16 * 100
    # reward terms are the coefficients times the physical quantities
    assert math.isclose(m["reward/torque"], -base.core.k_torque * m["torque_sq"], rel_tol=1e-4)
    assert math.isclose(m["reward/smoothness"], -base.config.k_smoothness * m["smoothness"],
                        rel_tol=1e-4)  # fmt: skip


def test_torque_and_smoothness_are_measured_when_their_rewards_are_off():
    # the rewards do not act on the simulation: with both coefficients 0 the same policy, seed
    # and commands give the same E‖τ‖² and smoothness (once 0/0 = NaN, when read off the rewards)
    from dataclasses import replace

    base = envs.LeggedLocomotion(num_envs=2)
    actor = TeacherActor(base.core.obs_dim, base.core.priv_dim, base.core.nj)
    on = evaluate_policy(actor, base.config, num_envs=4, seconds=0.5, seed=5)
    off_cfg = replace(base.config, torque_scale=0.0, k_smoothness=0.0)
    off = evaluate_policy(actor, off_cfg, num_envs=4, seconds=0.5, seed=5)
    assert off["reward/torque"] == 0 and off["reward/smoothness"] == 0
    assert off["torque_sq"] == pytest.approx(on["torque_sq"], rel=1e-6) and on["torque_sq"] > 0
    assert off["smoothness"] == pytest.approx(on["smoothness"], rel=1e-6) and on["smoothness"] > 0


def test_constraint_line_and_plots(tmp_path):
    cs = envs.paper_constraints("go1")
    line = constraint_line(cs, [0.0] * 8 + [-0.1, 0.2, 0.15])  # fc −0.1 ≤ −0.05 ✓, fh 0.2 > 0.09 ✗
    assert line.count("✓") == 9 and line.endswith("fh 0.200✗  sym 0.150✗")
    rows = [{"wall_s": 60.0 * i, "reward": -i, "tracking_error": 0.7 - 0.1 * i,
             **{f"cost/{n}": 0.01 * i for n in cs.names}} for i in range(4)]  # fmt: skip
    paths = plot_run(rows, cs, tmp_path)
    assert [p.name for p in paths] == ["learning_curves.png", "constraints.png", "reward_terms.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_evaluation_on_a_curriculum_draws_its_tiles_from_the_reached_caps():
    cfg = envs.LocomotionConfig(num_envs=2, terrain="mixed", terrain_curriculum="curriculum")
    base = envs.LeggedLocomotion(cfg)
    actor = TeacherActor(base.core.obs_dim, base.core.priv_dim, base.core.nj)
    fresh = evaluate_policy(actor, base.config, num_envs=8, seconds=0.1)
    assert fresh["terrain_mean_stage"] == 0  # a fresh curriculum starts flat
    cur = base.core.curriculum
    cur.caps[:] = [0, 0, 3, 3, 3]
    state = cur.state_dict()
    m = evaluate_policy(
        actor, base.config, num_envs=40, seconds=0.1, terrain_curriculum_state=state
    )
    # uniform in [0, cap] per type: mean (0 + 0 + 1.5 · 3) / 5 = 0.9 in expectation
    assert 0.3 < m["terrain_mean_stage"] < 1.5
    assert cur.caps.tolist() == [0, 0, 3, 3, 3]  # the training curriculum is untouched
    flat = envs.LocomotionConfig(num_envs=2)
    with pytest.raises(ValueError, match="terrain_curriculum_state"):
        evaluate_policy(actor, flat, num_envs=2, seconds=0.1, terrain_curriculum_state=state)


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
@pytest.mark.parametrize("randomized", [False, True])
def test_torque_reward_equals_mujocos_own_actuator_forces(kernel, randomized):
    # The torque term (and E‖τ‖², torque_sq, which the evaluation recovers from it) against an
    # independent computation: MuJoCo itself steps each env's model from the same pre-step state
    # with the same targets, and its actuator_force before each substep is the τ the robot got.
    import mujoco
    import numpy as np

    dr = envs.DomainRandomization.paper() if randomized else envs.DomainRandomization()
    cfg = envs.LocomotionConfig(num_envs=4, seed=1, task_kernel=kernel, randomization=dr)
    core = envs.LocomotionCore(cfg)
    core.reset()
    rng = np.random.default_rng(0)
    for t in range(12):
        # full-scale actions, some beyond the clip: targets far enough to saturate the torque
        a = rng.uniform(-1.5, 1.5, (4, core.nj)) * cfg.action_clip
        before = core.state.copy()
        out = core.step(a)
        if t < 8 and not randomized:
            continue  # (the unrandomised case: compare the last steps, once the robot moves)
        for i in range(4):
            m = core.physics.models[i]
            d = mujoco.MjData(m)
            mujoco.mj_setState(m, d, before[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
            tau_sq = []
            for k in range(cfg.decimation):
                d.ctrl[:] = core._ctrl[i, k]
                mujoco.mj_forward(m, d)
                tau_sq.append(float((d.actuator_force**2).sum()))
                mujoco.mj_step(m, d)
            ref = -core.k_torque * np.mean(tau_sq)
            assert out["reward_terms"]["torque"][i] == pytest.approx(ref, rel=1e-6), (t, i)
            assert out["signals"]["torque_sq"][i, 0] == pytest.approx(np.mean(tau_sq), rel=1e-6)
    # the targets were far: some torque hit its limit, so the clip was part of what was compared
    assert np.abs(d.actuator_force).max() == pytest.approx(core.torque_limits.max(), rel=1e-9)
