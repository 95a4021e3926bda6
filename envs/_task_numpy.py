"""The task's per-step arithmetic in vectorised numpy: the reference of the compiled loop.

``envs._task_kernel.task_step`` computes the same quantities in one compiled pass per env and is
tested against this function step by step (``tests/test_task_kernel.py``);
``LocomotionConfig(task_kernel="numpy")`` runs this one.
"""

from __future__ import annotations

import numpy as np

from envs.measures import gravity_in_body

__all__ = ["task_step_numpy"]


def task_step_numpy(core, q_des, a, start_state, states, sens, applied=None) -> dict:
    """One control step's task arithmetic for ``core`` (a :class:`~envs.core.LocomotionCore`)
    after its physics: torques, contacts, feet, rewards, histories, termination, o_t and p_t."""
    cfg = core.cfg
    dt = cfg.policy_dt
    nq = core.model.nq
    q_sub = states[:, :, 1 + core.index.qpos_adr]  # after each substep
    dq_sub = states[:, :, 1 + nq + core.index.qvel_adr]
    # The PD law of substep k acts on the state *before* it, on the target MuJoCo clamps to
    # the actuator's ctrlrange: that is the torque the robot actually gets.
    q_pre = np.concatenate([start_state[:, None, 1 + core.index.qpos_adr], q_sub[:, :-1]], 1)
    dq_pre = np.concatenate([start_state[:, None, 1 + nq + core.index.qvel_adr], dq_sub[:, :-1]], 1)
    target = np.clip(
        q_des if applied is None else applied, core.index.ctrl_low, core.index.ctrl_high
    )
    kp, kd = core.randomization.kp[:, None], core.randomization.kd[:, None]
    tau_demand = kp * (target[:, None] - q_pre) - kd * dq_pre  # [N, dec, nj]
    tau = np.clip(tau_demand, -core.torque_limits, core.torque_limits)
    q, dq = q_sub[:, -1], dq_sub[:, -1]
    s = sens[:, -1]
    gravity_b = gravity_in_body(s[:, core.index.trunk_quat])
    lin_vel_b, ang_vel_b = s[:, core.index.trunk_linvel], s[:, core.index.trunk_gyro]
    base_pos = s[:, core.index.trunk_pos]
    foot_pos = s[:, core.index.foot_pos]  # [N, L, 3]
    foot_vel_sub = sens[:, :, core.index.foot_vel]  # [N, dec, L, 3]
    touch_sub = sens[:, :, core.index.foot_touch]  # [N, dec, L]
    contact_sub = sens[:, :, core.index.contact] > 0  # [N, dec, G]

    # --- time, phase, commands
    core.episode_time += dt
    core.step_count += 1
    phase = 2 * np.pi * cfg.gait_frequency * core.episode_time[:, None] + core.phase_offsets
    desired_contact = np.sin(phase) >= 0  # swing iff sin Φ < 0

    # --- contacts and feet
    foot_contact = touch_sub[:, -1] > 0
    ground = core.terrain_height(foot_pos[..., :2])
    foot_height = foot_pos[..., 2] - core.foot_radius - ground
    in_contact_sub = touch_sub > 0
    slip = np.linalg.norm(foot_vel_sub[..., :2], axis=-1)  # [N, dec, L]
    n_contact = in_contact_sub.sum(1)
    foot_slip = np.where(
        n_contact > 0, (slip * in_contact_sub).sum(1) / np.maximum(n_contact, 1), 0.0
    )
    foot_impulse = touch_sub.sum(1) * cfg.sim_dt
    core.air_time = np.where(foot_contact, 0.0, core.air_time + dt)
    swing = ~desired_contact
    # clearance: a swing's peak foot height, recorded when that swing ends (swing → stance)
    prev_phase = phase - 2 * np.pi * cfg.gait_frequency * dt
    swing_ended = (np.sin(prev_phase) < 0) & ~swing
    core.clearance = np.where(swing_ended, core.swing_max, core.clearance)
    core.swing_max = np.where(swing, np.maximum(core.swing_max, foot_height), 0.0)
    body_contact = (contact_sub.any(1) @ core.index.geom_to_body) > 0

    # --- rewards
    k_track = core.k_tracking  # from the lags before this step (as the compiled kernel)
    core._track_traversability(core.command[:, :2], lin_vel_b[:, :2])
    core._track_command_lag(core.command, lin_vel_b, ang_vel_b[:, 2])
    d2 = (core.command - np.concatenate([lin_vel_b[:, :2], ang_vel_b[:, 2:]], 1)) ** 2
    err_xy, err_wz = d2[:, 0] + d2[:, 1], d2[:, 2]
    wx, wy, wz = cfg.tracking_weights
    w_xy, w_wz = wx * d2[:, 0] + wy * d2[:, 1], wz * d2[:, 2]  # = err_* when w = 1 (exactly)
    if cfg.tracking_kernel == "l2":
        r_track = -k_track * (w_xy + w_wz)
    else:
        r_track = k_track * (np.exp(-w_xy) + np.exp(-1.5 * w_wz))
    torque_sq = (tau**2).sum(-1).mean(1)  # Σ_j τ_j², averaged over the substeps
    q1, q2 = core.q_des_hist[:, 0], core.q_des_hist[:, 1]
    smoothness = ((q_des - q1) ** 2).sum(1) + ((q_des - 2 * q1 + q2) ** 2).sum(1)
    r_torque = -core.k_torque * torque_sq
    r_smooth = -cfg.k_smoothness * smoothness

    # --- histories (after rewards, which use the previous targets)
    core.err_hist = np.roll(core.err_hist, 1, axis=1)
    core.err_hist[:, 0] = np.concatenate([q_des - q, dq], -1)
    core.q_des_hist = np.stack([q_des, q1], 1)
    core.action_hist = np.stack([a, core.action_hist[:, 0]], 1)

    # --- termination
    tilt = np.arccos(np.clip(-gravity_b[:, 2], -1, 1))
    base_height = base_pos[:, 2] - core.terrain_height(base_pos[:, :2])
    fallen = (base_height < cfg.fall_height_ratio * core.nominal_height) | (tilt > cfg.fall_tilt)
    timeout = core.step_count >= cfg.max_episode_steps

    signals = {
        "joint_pos": q,
        "joint_vel": dq,
        "joint_torque": np.take_along_axis(tau_demand, np.abs(tau_demand).argmax(1)[:, None], 1)[
            :, 0
        ],
        "body_contact": body_contact,
        "com_frame": np.stack([base_height / core.nominal_height, tilt], -1),
        "foot_contact": foot_contact,
        "desired_contact": desired_contact,
        "orthogonal_velocity": np.stack([lin_vel_b[:, 2], ang_vel_b[:, 0], ang_vel_b[:, 1]], -1),
        "foot_velocity_xy": np.where(foot_contact[..., None], foot_vel_sub[:, -1, :, :2], 0.0),
        "foot_slip": foot_slip,
        "foot_clearance": core.clearance.copy(),
        "foot_height": foot_height,
        "command": core.command.copy(),
        "base_lin_vel": lin_vel_b,
        "base_ang_vel": ang_vel_b,
        "tracking_error": (err_xy + err_wz)[:, None],
        "torque_sq": torque_sq[:, None],
        "smoothness": smoothness[:, None],
    }
    core._resample_due_commands()
    obs = core._observe(None, gravity_b, ang_vel_b, q, dq, phase, base_height, lin_vel_b,
                        body_contact, foot_impulse, foot_pos)  # fmt: skip
    return {
        **obs,
        "reward": r_track + r_torque + r_smooth,
        "reward_terms": {"tracking": r_track, "torque": r_torque, "smoothness": r_smooth},
        "signals": signals,
        "terminated": fallen,
        "truncated": timeout & ~fallen,
    }
