"""The env's constraint signals against physical setups with known answers (gravity off, the robot
held in the air, so nothing but the set-up state moves it): body height and tilt, orthogonal
velocity, foot height, joint torque. Both task implementations (compiled and numpy) are read."""

import math

import mujoco
import numpy as np
import pytest

import envs

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def _floating_core(kernel: str, n: int = 3) -> envs.LocomotionCore:
    core = envs.LocomotionCore(
        envs.LocomotionConfig(num_envs=n, seed=2, init_noise=0.0, task_kernel=kernel)
    )
    core.model.opt.gravity[:] = 0.0  # the envs share this model (no randomisation)
    core.reset()
    return core


def _hold(core) -> np.ndarray:
    """Actions that hold the legs where they are (the nominal pose after a noiseless reset)."""
    return np.zeros((core.N, core.nj))


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_body_height_tilt_and_foot_height_of_a_robot_held_at_a_known_pose(kernel):
    core = _floating_core(kernel)
    heights, rolls = np.array([0.5, 0.8, 1.1]), np.array([0.0, 0.2, -0.35])
    for i in range(core.N):  # base at a known height, rolled about its x axis, at rest
        st = core.state[i]
        st[1 + 2] = heights[i]
        st[1 + 3 : 1 + 7] = [math.cos(rolls[i] / 2), math.sin(rolls[i] / 2), 0.0, 0.0]
        st[1 + core.model.nq :] = 0.0
    out = core.step(_hold(core))
    sig = out["signals"]
    # the base hardly moves in one step with nothing acting on it
    np.testing.assert_allclose(sig["com_frame"][:, 0], heights / core.nominal_height, atol=1e-4)
    np.testing.assert_allclose(sig["com_frame"][:, 1], np.abs(rolls), atol=1e-4)
    # foot height: each foot geom's centre from MuJoCo's kinematics of the state, minus its
    # radius (flat ground at z = 0) — not the foot sensors the env reads
    m, d = core.model, mujoco.MjData(core.model)
    feet = core._dr.feet
    for i in range(core.N):
        mujoco.mj_setState(m, d, core.state[i], _FULL)
        mujoco.mj_kinematics(m, d)
        want = d.geom_xpos[feet, 2] - m.geom_size[feet, 0]
        np.testing.assert_allclose(sig["foot_height"][i], want, atol=1e-6)
    assert not sig["foot_contact"].any() and not sig["body_contact"].any()


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_orthogonal_velocity_is_the_body_frame_vz_and_roll_pitch_rates(kernel):
    core = _floating_core(kernel)
    nq = core.model.nq
    v_world_z = np.array([0.3, -0.2, 0.0])
    w_body = np.array([[0.4, -0.2, 0.0], [0.0, 0.5, 0.3], [-0.3, 0.0, 0.0]])
    for i in range(core.N):
        st = core.state[i]
        st[1 + 2] = 1.0
        st[1 + 3 : 1 + 7] = [1.0, 0.0, 0.0, 0.0]
        st[1 + nq :] = 0.0
        st[1 + nq + 2] = v_world_z[i]  # free joint: linear velocity in the world frame
        st[1 + nq + 3 : 1 + nq + 6] = w_body[i]  # … angular velocity in the body frame
    out = core.step(_hold(core))
    ov = out["signals"]["orthogonal_velocity"]  # (v_z, ω_x, ω_y) of the base, body frame
    # over one 20 ms step the body turns by |ω| dt ≤ 0.012 rad: the readings move by < 0.01
    np.testing.assert_allclose(ov[:, 0], v_world_z, atol=0.01)
    np.testing.assert_allclose(ov[:, 1:], w_body[:, :2], atol=0.01)


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_joint_torque_signal_is_the_pd_demand_kp_times_the_target_offset(kernel):
    core = _floating_core(kernel, n=2)
    for i in range(core.N):
        core.state[i, 1 + 2] = 1.0
        core.state[i, 1 + core.model.nq :] = 0.0
    a = _hold(core)
    delta = np.array([0.05, -0.08])  # rad, on joint 2 of env 0 and joint 7 of env 1
    joints = [2, 7]
    for i, j in enumerate(joints):
        a[i, j] = delta[i] / core.cfg.action_scale
    out = core.step(a)
    tau = out["signals"]["joint_torque"]  # the largest |PD demand| over the substeps, signed
    kp = core.model.actuator_gainprm[core.index.act_order, 0]
    for i, j in enumerate(joints):
        # substep 0 starts at rest on the nominal angle: demand = kp · δ exactly, the largest one
        assert tau[i, j] == pytest.approx(kp[j] * delta[i], rel=1e-9)
        others = np.delete(np.abs(tau[i]), j)
        assert others.max() < 0.1 * abs(kp[j] * delta[i])  # the other joints hardly pulled
