"""Held-command response: the velocity reading from the simulator state against hand-derived
kinematics, the probe rows, the tolerance check and the report section."""

import math

import mujoco
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

import envs
from envs.command_response import (
    PROBE_COMMANDS,
    base_velocity_from_states,
    command_response,
    command_response_table,
    probes_within_tolerance,
)

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS

_FREE_BODY = """
<mujoco>
  <option gravity="0 0 0" timestep="0.002" integrator="RK4"/>
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint/>
      <geom type="box" size="0.2 0.1 0.05" mass="5" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def test_reading_of_a_free_body_spinning_while_it_drifts_matches_hand_kinematics():
    """No gravity, no contact: the world velocity stays v_w while the body spins at ω about
    world z, so its own-frame velocity is Rz(−ψ(t)) v_w with ψ(t) = ψ0 + ω t."""
    m = mujoco.MjModel.from_xml_string(_FREE_BODY)
    d = mujoco.MjData(m)
    psi0, w = 0.6, 0.7
    v_w = np.array([0.4, -0.25, 0.0])
    d.qpos[3:7] = _yaw_quat(psi0)
    d.qvel[:3] = v_w
    d.qvel[3:6] = [0.0, 0.0, w]  # a free joint's angular velocity is in the body frame
    states, times = [], []
    for _ in range(500):  # 1 s
        mujoco.mj_step(m, d)
        s = np.empty(mujoco.mj_stateSize(m, _FULL))
        mujoco.mj_getState(m, d, s, _FULL)
        states.append(s)
        times.append(d.time)
    got = base_velocity_from_states(m, np.stack(states))
    psi = psi0 + w * np.asarray(times)
    want_x = np.cos(psi) * v_w[0] + np.sin(psi) * v_w[1]
    want_y = -np.sin(psi) * v_w[0] + np.cos(psi) * v_w[1]
    np.testing.assert_allclose(got[:, 0], want_x, atol=1e-6)
    np.testing.assert_allclose(got[:, 1], want_y, atol=1e-6)
    np.testing.assert_allclose(got[:, 2], w, atol=1e-9)


def test_reading_ignores_roll_and_pitch_only_through_the_body_axes():
    """A body pitched by θ moving along world x: its own x velocity is v cos θ (hand value)."""
    m = mujoco.MjModel.from_xml_string(_FREE_BODY)
    theta = 0.3
    s = np.zeros(mujoco.mj_stateSize(m, _FULL))
    s[1 + 3 : 1 + 7] = [math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0]  # about y
    s[1 + m.nq : 1 + m.nq + 3] = [0.5, 0.0, 0.0]
    got = base_velocity_from_states(m, s)
    np.testing.assert_allclose(got, [0.5 * math.cos(theta), 0.0, 0.0], atol=1e-12)


def test_reading_on_the_robot_pushed_at_a_known_speed_matches_its_velocimeter():
    """The Go1 model lifted clear of the ground, gravity off, launched with a known planar velocity
    and yaw rate while a scripted policy holds the nominal pose: the reading equals the launch
    kinematics and the env's own velocimeter (two independent routes to the same number)."""
    env = envs.LeggedLocomotion(num_envs=3, seed=1, init_noise=0.0)  # legs at the nominal pose
    core = env.core
    core.model.opt.gravity[:] = 0.0  # the envs share this model (no randomisation)
    td = env.reset()  # (its observation is not read: the scripted policy holds the pose)
    v_b = np.array([[0.5, 0.0], [0.0, -0.4], [0.3, 0.3]])
    w = np.array([0.0, 0.0, 0.8])
    nq = core.model.nq
    for i in range(3):
        st = core.state[i]
        st[1 + 2] += 1.0  # 1 m up: no contact
        st[1 + 3 : 1 + 7] = _yaw_quat(0.0)
        st[1 + nq : 1 + nq + 3] = [v_b[i, 0], v_b[i, 1], 0.0]
        st[1 + nq + 3 : 1 + nq + 6] = [0.0, 0.0, w[i]]
    nominal = TensorDictModule(
        lambda o: torch.zeros(o.shape[0], core.nj), in_keys=["observation"], out_keys=["action"]
    )
    dt = core.cfg.policy_dt
    for k in range(10):  # 0.2 s
        td = env.step(nominal(td))
        got = base_velocity_from_states(core.model, core.state)
        psi = w * dt * (k + 1)
        want_x = np.cos(psi) * v_b[:, 0] + np.sin(psi) * v_b[:, 1]
        want_y = -np.sin(psi) * v_b[:, 0] + np.cos(psi) * v_b[:, 1]
        np.testing.assert_allclose(got[:, 0], want_x, atol=0.02)
        np.testing.assert_allclose(got[:, 1], want_y, atol=0.02)
        np.testing.assert_allclose(got[:, 2], w, atol=0.02)
        sensor = td["next", "signals"]
        # the velocimeter sits at the IMU site, a few mm off the base origin: ω × r ≲ 5e-3 m/s
        np.testing.assert_allclose(got[:, :2], sensor["base_lin_vel"][:, :2].numpy(), atol=5e-3)
        np.testing.assert_allclose(got[:, 2], sensor["base_ang_vel"][:, 2].numpy(), atol=1e-4)
        td = td["next"]


def test_held_commands_give_each_env_its_probe_and_are_never_resampled():
    cfg = envs.LocomotionConfig(num_envs=5, held_commands=((1.0, 0.0, 0.0), (0.0, -0.5, 0.3)),
                                command_resample_s=0.1)  # fmt: skip
    env = envs.LeggedLocomotion(cfg)
    env.reset()
    want = np.array([[1.0, 0, 0], [0, -0.5, 0.3]] * 2 + [[1.0, 0, 0]])
    np.testing.assert_array_equal(env.core.command, want)
    env.rollout(10)  # 0.2 s: two resample times passed
    np.testing.assert_array_equal(env.core.command, want)
    assert torch.equal(
        env.reset()["observation"][:, :3], torch.as_tensor(want, dtype=torch.float32)
    )
    with pytest.raises(ValueError, match=r"held_commands: entry 1"):
        envs.LocomotionConfig(held_commands=((1.0, 0.0, 0.0), (0.0, float("nan"), 0.0))).validate()
    with pytest.raises(ValueError, match=r"held_commands: entry 0"):
        envs.LocomotionConfig(held_commands=((1.0, 0.0),)).validate()


def test_command_response_rows_for_a_standing_policy():
    base = envs.LeggedLocomotion(num_envs=1)
    from torchrl_cmdp.modules import TeacherActor

    actor = TeacherActor(base.core.obs_dim, base.core.priv_dim, base.core.nj)  # ≈ nominal pose
    rows = command_response(actor, base.config, PROBE_COMMANDS, num_envs=2, seconds=1.0,
                            settle_s=0.5)  # fmt: skip
    assert [(r["cmd_vx"], r["cmd_vy"], r["cmd_wz"]) for r in rows] == list(PROBE_COMMANDS)
    for r, cmd in zip(rows, PROBE_COMMANDS):  # a standing robot follows none of the moves
        assert abs(r["v_x"]) < 0.1 and abs(r["v_y"]) < 0.1 and abs(r["w_z"]) < 0.2
        assert r["err_v_x"] == pytest.approx(abs(r["v_x"] - cmd[0]))
        assert r["err_v_y"] == pytest.approx(abs(r["v_y"] - cmd[1]))
        assert r["err_w_z"] == pytest.approx(abs(r["w_z"] - cmd[2]))
        assert r["falls"] == 0 and r["envs"] == 2
    assert [r["within"] for r in rows] == [0.0] * 7 + [1.0]  # only "stand" is followed
    assert probes_within_tolerance(rows) == 1
    table = command_response_table(rows)
    assert len(table) == 2 + len(rows) and table[-1].endswith("| 0 | ✓ |")
    assert table[2].startswith("| (1, 0, 0) |") and table[2].endswith("✗ |")
    with pytest.raises(ValueError, match="settle_s"):
        command_response(actor, base.config, seconds=1.0, settle_s=2.0)


def test_command_keep_prob_zeroes_components_at_their_rates():
    cfg = envs.LocomotionConfig(num_envs=4000, command_keep_prob=(1.0, 0.0, 0.25), seed=3)
    core = envs.LocomotionCore(cfg)
    core.reset()
    c = core.command
    assert np.all(c[:, 0] != 0) and np.all(c[:, 1] == 0)
    assert abs(np.mean(c[:, 2] != 0) - 0.25) < 0.03  # binomial std ≈ 0.007
    # drawn components stay uniform on their ranges: E|U(−1, 1)| = 0.5
    assert abs(np.abs(c[c[:, 2] != 0, 2]).mean() - 0.5) < 0.03
    # the default draws nothing extra: the reset's stream is joint noise, yaw, then the commands
    a = envs.LocomotionCore(envs.LocomotionConfig(num_envs=8, seed=3))
    a.reset()
    rng = np.random.default_rng(3)
    rng.uniform(-1, 1, (8, a.nj)), rng.uniform(-np.pi, np.pi, 8)
    np.testing.assert_array_equal(a.command, rng.uniform([-1, -0.5, -1], [1, 0.5, 1], (8, 3)))
    with pytest.raises(ValueError, match="command_keep_prob"):
        envs.LocomotionConfig(command_keep_prob=(1.0, 1.5, 1.0)).validate()
