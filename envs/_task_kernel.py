"""The task's per-step arithmetic as one compiled loop over envs (numba).

:func:`envs._task_numpy.task_step_numpy` is the reference: vectorised numpy, ~100 array
operations per control step, each a few µs of dispatch on arrays of a few hundred numbers — at
N = 64 that took half as long as the physics (``benchmarks/results/env_throughput.md``). :func:`task_step` computes the same quantities in
one pass per env (torques, contacts, feet, rewards, histories, termination, o_t and p_t) and is
tested against the reference (``tests/test_task_kernel.py``). What is rare or random (command
resampling, observation noise, the curriculum's progress, blow-up handling) stays in Python.

``numba`` is a dependency of the package (``task_kernel="numpy"`` runs the reference instead).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["CompiledTaskStep", "blowups", "prepare_step", "task_step"]


def _task_step(
    states, sens, start_state, q_des, a, applied, kp, kd,  # physics of this step, actions, gains
    qpos_idx, qvel_idx, ctrl_low, ctrl_high, torque_limits,  # joints
    s_quat, s_gyro, s_linvel, s_pos, s_fpos, s_fvel, s_touch, s_contact, contact_body,  # sensors
    phase_offsets, q_nominal, hist_steps, params,  # layout and scalars
    ground_feet, ground_base, ground_scan, scan_offsets, ground_friction, command,  # terrain
    episode_time, step_count, air_time, swing_max, clearance, err_hist, q_des_hist,  # state
    action_hist,
    observation, privileged, reward, r_track, r_torque, r_smooth, joint_torque, body_contact,
    com_frame, foot_contact, desired_contact, foot_velocity_xy, foot_slip, foot_height,
    tracking_error, terminated, truncated, joint_pos, joint_vel, orthogonal_velocity,
    base_lin_vel, base_ang_vel, foot_clearance, command_out, torque_sq_out, smoothness_out,  # out
):  # fmt: skip
    N, dec = states.shape[0], states.shape[1]
    nj, nl, nb = qpos_idx.shape[0], s_touch.shape[0], body_contact.shape[1]
    n_scan = scan_offsets.shape[0]
    n_hist = err_hist.shape[1]
    (dt, sim_dt, freq, foot_radius, k_track, exp_kernel, k_torque, k_smooth, fall_height,
     fall_tilt, nominal_height, max_steps, w_x, w_y, w_z) = params  # fmt: skip
    two_pi_f = 2.0 * math.pi * freq
    for n in range(N):
        # --- torques the PD law applied in each substep (on the state before it)
        tau_sq = 0.0
        for j in range(nj):
            tgt = min(max(applied[n, j], ctrl_low[j]), ctrl_high[j])
            best, best_abs = 0.0, -1.0
            for k in range(dec):
                if k == 0:
                    qp, dqp = start_state[n, qpos_idx[j]], start_state[n, qvel_idx[j]]
                else:
                    qp, dqp = states[n, k - 1, qpos_idx[j]], states[n, k - 1, qvel_idx[j]]
                demand = kp[n, j] * (tgt - qp) - kd[n, j] * dqp
                if abs(demand) > best_abs:
                    best, best_abs = demand, abs(demand)
                lim = torque_limits[j]
                t = min(max(demand, -lim), lim)
                tau_sq += t * t
            joint_torque[n, j] = best
        s = sens[n, dec - 1]
        # --- base: gravity in the body frame, velocities
        w, x, y, z = s[s_quat[0]], s[s_quat[1]], s[s_quat[2]], s[s_quat[3]]
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        gx = -(2.0 * (x * z - w * y))
        gy = -(2.0 * (y * z + w * x))
        gz = -(1.0 - 2.0 * (x * x + y * y))
        # --- time, phase
        episode_time[n] += dt
        step_count[n] += 1
        # --- feet
        for leg in range(nl):
            phase = two_pi_f * episode_time[n] + phase_offsets[leg]
            desired = math.sin(phase) >= 0.0
            desired_contact[n, leg] = desired
            contact = s[s_touch[leg]] > 0.0
            foot_contact[n, leg] = contact
            fh = s[s_fpos[leg, 2]] - foot_radius - ground_feet[n, leg]
            foot_height[n, leg] = fh
            slip_sum, n_in, impulse = 0.0, 0, 0.0
            for k in range(dec):
                touch = sens[n, k, s_touch[leg]]
                impulse += touch
                if touch > 0.0:
                    vx, vy = sens[n, k, s_fvel[leg, 0]], sens[n, k, s_fvel[leg, 1]]
                    slip_sum += math.sqrt(vx * vx + vy * vy)
                    n_in += 1
            foot_slip[n, leg] = slip_sum / n_in if n_in > 0 else 0.0
            privileged[n, 5 + nb + leg] = impulse * sim_dt
            if contact:
                foot_velocity_xy[n, leg, 0] = s[s_fvel[leg, 0]]
                foot_velocity_xy[n, leg, 1] = s[s_fvel[leg, 1]]
            else:
                foot_velocity_xy[n, leg, 0] = 0.0
                foot_velocity_xy[n, leg, 1] = 0.0
            air_time[n, leg] = 0.0 if contact else air_time[n, leg] + dt
            # clearance: a swing's peak foot height, recorded when that swing ends
            swing = not desired
            if math.sin(phase - two_pi_f * dt) < 0.0 and not swing:
                clearance[n, leg] = swing_max[n, leg]
            swing_max[n, leg] = max(swing_max[n, leg], fh) if swing else 0.0
        for b in range(nb):
            body_contact[n, b] = False
        for g in range(s_contact.shape[0]):
            for k in range(dec):
                if sens[n, k, s_contact[g]] > 0.0:
                    body_contact[n, contact_body[g]] = True
        # --- rewards
        ex = command[n, 0] - s[s_linvel[0]]
        ey = command[n, 1] - s[s_linvel[1]]
        ew = command[n, 2] - s[s_gyro[2]]
        err_xy, err_wz = ex * ex + ey * ey, ew * ew
        tracking_error[n, 0] = err_xy + err_wz
        w_xy, w_wz = w_x * (ex * ex) + w_y * (ey * ey), w_z * (ew * ew)  # = err_* when w = 1
        if exp_kernel > 0.0:
            rt = k_track * (math.exp(-w_xy) + math.exp(-1.5 * w_wz))
        else:
            rt = -k_track * (w_xy + w_wz)
        torque_sq_out[n, 0] = tau_sq / dec
        rq = -k_torque * tau_sq / dec
        d1, d2 = 0.0, 0.0
        for j in range(nj):
            q1, q2 = q_des_hist[n, 0, j], q_des_hist[n, 1, j]
            d1 += (q_des[n, j] - q1) ** 2
            d2 += (q_des[n, j] - 2.0 * q1 + q2) ** 2
        smoothness_out[n, 0] = d1 + d2
        rs = -k_smooth * (d1 + d2)
        # summed in float64 whatever the outputs' dtype
        r_track[n], r_torque[n], r_smooth[n], reward[n] = rt, rq, rs, rt + rq + rs
        # --- histories (after the rewards, which use the previous targets)
        last = states[n, dec - 1]
        for j in range(nj):
            joint_pos[n, j] = last[qpos_idx[j]]
            joint_vel[n, j] = last[qvel_idx[j]]
        for c in range(3):
            base_lin_vel[n, c] = s[s_linvel[c]]
            base_ang_vel[n, c] = s[s_gyro[c]]
            command_out[n, c] = command[n, c]
        orthogonal_velocity[n, 0] = s[s_linvel[2]]
        orthogonal_velocity[n, 1] = s[s_gyro[0]]
        orthogonal_velocity[n, 2] = s[s_gyro[1]]
        for h in range(n_hist - 1, 0, -1):
            for c in range(2 * nj):
                err_hist[n, h, c] = err_hist[n, h - 1, c]
        for j in range(nj):
            err_hist[n, 0, j] = q_des[n, j] - last[qpos_idx[j]]
            err_hist[n, 0, nj + j] = last[qvel_idx[j]]
            q_des_hist[n, 1, j] = q_des_hist[n, 0, j]
            q_des_hist[n, 0, j] = q_des[n, j]
            action_hist[n, 1, j] = action_hist[n, 0, j]
            action_hist[n, 0, j] = a[n, j]
        # --- termination
        tilt = math.acos(min(max(-gz, -1.0), 1.0))
        base_height = s[s_pos[2]] - ground_base[n]
        com_frame[n, 0] = base_height / nominal_height
        com_frame[n, 1] = tilt
        fallen = base_height < fall_height or tilt > fall_tilt
        terminated[n] = fallen
        truncated[n] = step_count[n] >= max_steps and not fallen
        # --- o_t: command, gravity, ω, q − q₀, q̇, error history, action history, clock
        o = observation[n]
        o[0], o[1], o[2] = command[n, 0], command[n, 1], command[n, 2]
        o[3], o[4], o[5] = gx, gy, gz
        o[6], o[7], o[8] = s[s_gyro[0]], s[s_gyro[1]], s[s_gyro[2]]
        i = 9
        for j in range(nj):
            o[i + j] = last[qpos_idx[j]] - q_nominal[j]
            o[i + nj + j] = last[qvel_idx[j]]
        i += 2 * nj
        for h in hist_steps:
            for c in range(2 * nj):
                o[i + c] = err_hist[n, h, c]
            i += 2 * nj
        for h in range(2):
            for j in range(nj):
                o[i + j] = action_hist[n, h, j]
            i += nj
        for leg in range(nl):
            phase = two_pi_f * episode_time[n] + phase_offsets[leg]
            o[i + leg] = math.cos(phase)
            o[i + nl + leg] = math.sin(phase)
        # --- p_t: friction, height, v, body contact, impulse (above), air time, clearance, scan
        p = privileged[n]
        p[0], p[1] = ground_friction[n], base_height
        p[2], p[3], p[4] = s[s_linvel[0]], s[s_linvel[1]], s[s_linvel[2]]
        for b in range(nb):
            p[5 + b] = 1.0 if body_contact[n, b] else 0.0
        i = 5 + nb + nl
        for leg in range(nl):
            p[i + leg] = air_time[n, leg]
            p[i + nl + leg] = clearance[n, leg]
            foot_clearance[n, leg] = clearance[n, leg]
        i += 2 * nl
        for leg in range(nl):
            fz = s[s_fpos[leg, 2]]
            for k in range(n_scan):
                p[i + leg * n_scan + k] = fz - ground_scan[n, leg, k]


def _blowups(states, sens, t_expected, qvel_start, nv, max_qvel, instab):
    """Sets ``instab[n]`` where env ``n``'s step blew up: a non-finite state or sensor value in
    any substep, a joint speed above ``max_qvel`` at the last one, or a clock that did not
    reach ``t_expected[n]`` (MuJoCo resets a data on a bad-QACC warning). One pass instead of
    numpy's eight over the rollout's buffers."""
    N, dec = states.shape[0], states.shape[1]
    for n in range(N):
        bad = instab[n]
        for k in range(dec):
            for i in range(states.shape[2]):
                if not math.isfinite(states[n, k, i]):
                    bad = True
            for i in range(sens.shape[2]):
                if not math.isfinite(sens[n, k, i]):
                    bad = True
        last = states[n, dec - 1]
        for i in range(qvel_start, qvel_start + nv):
            if abs(last[i]) > max_qvel:
                bad = True
        if abs(last[0] - t_expected[n]) > 1e-6:
            bad = True
        instab[n] = bad


def _prepare_step(actions, clip, q_nominal, scale, ctrl, state, a, q_des, t_prev, bad_before):
    """The control step's inputs in one pass (``LocomotionCore.step``'s numpy lines, for the
    common case of no control latency and actuators in joint order): ``a`` = the clipped
    actions with NaN → 0 (the nominal target), ``q_des = q_nominal + scale·a`` copied into
    every substep of ``ctrl``, each env's clock ``t_prev`` and ``bad_before`` = a non-finite
    entry in its state. Returns whether any state is bad."""
    N, nj = a.shape
    any_bad = False
    for n in range(N):
        for j in range(nj):
            x = actions[n, j]
            x = 0.0 if math.isnan(x) else min(max(x, -clip), clip)
            a[n, j] = x
            q_des[n, j] = q_nominal[j] + scale * x
            for k in range(ctrl.shape[1]):
                ctrl[n, k, j] = q_des[n, j]
        t_prev[n] = state[n, 0]
        bad = False
        for i in range(state.shape[1]):
            if not math.isfinite(state[n, i]):
                bad = True
        bad_before[n] = bad
        any_bad = any_bad or bad
    return any_bad


task_step = numba.njit(cache=True, nogil=True)(_task_step)
blowups = numba.njit(cache=True, nogil=True)(_blowups)
prepare_step = numba.njit(cache=True, nogil=True)(_prepare_step)


class CompiledTaskStep:
    """``envs._task_numpy.task_step_numpy``'s quantities from :func:`task_step`, for one core.

    Holds the static arrays the kernel reads (sensor and joint addresses, gains, scalars); per
    step it allocates the outputs, runs the kernel, and does in Python what is rare or random:
    the curriculum's progress, command resampling (patched into o_t) and observation noise.
    """

    def __init__(self, core) -> None:
        self.core = core
        cfg = core.cfg
        ar = lambda sl: np.arange(sl.start, sl.stop)  # noqa: E731
        # addresses in a FULLPHYSICS state row: [time, qpos, qvel, ...]
        qpos_idx, qvel_idx = 1 + core.index.qpos_adr, 1 + core.model.nq + core.index.qvel_adr
        self._static = (
            qpos_idx, qvel_idx, core.index.ctrl_low, core.index.ctrl_high, core.torque_limits,
            ar(core.index.trunk_quat), ar(core.index.trunk_gyro), ar(core.index.trunk_linvel), ar(core.index.trunk_pos),
            core.index.foot_pos, core.index.foot_vel, core.index.foot_touch, core.index.contact, core.index.contact_body_index,
            core.phase_offsets, core.q_nominal, np.asarray(core.layout.history, dtype=np.int64),
        )  # fmt: skip
        # the kernel's scalars; k_c (index 4) is filled in per step (it may follow the curriculum)
        self._scalars = (
            cfg.policy_dt, cfg.sim_dt, cfg.gait_frequency, core.foot_radius, cfg.k_tracking,
            float(cfg.tracking_kernel == "exp"), core.k_torque, cfg.k_smoothness,
            cfg.fall_height_ratio * core.nominal_height, cfg.fall_tilt, core.nominal_height,
            float(cfg.max_episode_steps), *map(float, cfg.tracking_weights),
        )  # fmt: skip
        P = core.cfg.height_scan_points
        self._flat_ground = (
            np.zeros((core.N, core.nl)),
            np.zeros(core.N),
            np.zeros((core.N, core.nl, P)),
        )

    def __call__(self, q_des, a, start_state, states, sens, applied=None) -> dict:
        core = self.core
        N, nj, nl = core.N, core.nj, core.nl
        s = sens[:, -1]
        if core.terrain is None:
            ground_feet, ground_base, ground_scan = self._flat_ground
        else:
            foot_pos = s[:, core.index.foot_pos]
            ground_feet = core.terrain_height(foot_pos[..., :2])
            ground_base = core.terrain_height(s[:, core.index.trunk_pos][:, :2])
            ground_scan = core.terrain_height(foot_pos[:, :, None, :2] + core._scan_offsets)
        # outputs in the core's output dtype (float32 for TorchRL: no cast afterwards); the
        # arithmetic is float64 either way
        f = lambda *shape: np.empty(shape, dtype=core.output_dtype)  # noqa: E731
        b = lambda *shape: np.empty(shape, dtype=bool)  # noqa: E731
        obs, priv = f(N, core.obs_dim), f(N, core.priv_dim)
        reward, r_track, r_torque, r_smooth = f(N), f(N), f(N), f(N)
        joint_torque, body_contact, com_frame = f(N, nj), b(N, len(core.contact_bodies)), f(N, 2)
        foot_contact, desired_contact, foot_vel = b(N, nl), b(N, nl), f(N, nl, 2)
        foot_slip, foot_height, tracking_error = f(N, nl), f(N, nl), f(N, 1)
        terminated, truncated = b(N), b(N)
        joint_pos, joint_vel, orthogonal_velocity = f(N, nj), f(N, nj), f(N, 3)
        base_lin_vel, base_ang_vel, command_out = f(N, 3), f(N, 3), f(N, 3)
        foot_clearance, torque_sq, smoothness = f(N, nl), f(N, 1), f(N, 1)
        command = core.command.copy()
        r = core.randomization
        sc = self._scalars
        scalars = sc[:4] + (core.k_tracking,) + sc[5:]
        task_step(
            states, sens, start_state, q_des, a, q_des if applied is None else applied,
            np.ascontiguousarray(r.kp), np.ascontiguousarray(r.kd), *self._static, scalars,
            ground_feet, ground_base, ground_scan, core._scan_offsets, r.ground_friction, command,
            core.episode_time, core.step_count, core.air_time, core.swing_max, core.clearance,
            core.err_hist, core.q_des_hist, core.action_hist,
            obs, priv, reward, r_track, r_torque, r_smooth, joint_torque, body_contact,
            com_frame, foot_contact, desired_contact, foot_vel, foot_slip, foot_height,
            tracking_error, terminated, truncated, joint_pos, joint_vel, orthogonal_velocity,
            base_lin_vel, base_ang_vel, foot_clearance, command_out, torque_sq, smoothness,
        )  # fmt: skip
        if core.curriculum is not None:  # (its arguments are copies: build them only then)
            core._track_traversability(command[:, :2], s[:, core.index.trunk_linvel][:, :2])
        core._track_command_lag(command, base_lin_vel, base_ang_vel[:, 2])
        idx = core._resample_due_commands()
        if idx.size:
            obs[idx, :3] = core.command[idx]  # o_t carries the new command (the kernel: the old)
        obs = core._add_observation_noise(obs).astype(core.output_dtype, copy=False)
        signals = {
            "joint_pos": joint_pos,
            "joint_vel": joint_vel,
            "joint_torque": joint_torque,
            "body_contact": body_contact,
            "com_frame": com_frame,
            "foot_contact": foot_contact,
            "desired_contact": desired_contact,
            "orthogonal_velocity": orthogonal_velocity,
            "foot_velocity_xy": foot_vel,
            "foot_slip": foot_slip,
            "foot_clearance": foot_clearance,
            "foot_height": foot_height,
            "command": command_out,
            "base_lin_vel": base_lin_vel,
            "base_ang_vel": base_ang_vel,
            "tracking_error": tracking_error,
            "torque_sq": torque_sq,
            "smoothness": smoothness,
        }
        return {
            "observation": obs,
            "privileged": priv,
            "reward": reward,
            "reward_terms": {"tracking": r_track, "torque": r_torque, "smoothness": r_smooth},
            "signals": signals,
            "terminated": terminated,
            "truncated": truncated,
        }
