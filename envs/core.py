"""The locomotion task on N MuJoCo simulations, in numpy: physics, observations, rewards, signals.

:class:`LocomotionCore` is the one implementation of the task. The TorchRL env
(:class:`envs.LeggedLocomotion`) and the dm_env view (:func:`envs.load`) are thin adapters over it.

Physics is :class:`envs.physics.LocomotionPhysics` (the MuJoCo models, ``mujoco.rollout`` on
``nthread`` threads over a ``[N, nstate]`` array of full physics states); this class is the task:
commands, histories, termination, rewards, signals, observations. PD control happens inside
MuJoCo (position actuators, ``ctrl = q_des``). Everything the task needs is read from sensors
over the ``decimation`` substeps that ``rollout`` returns — base pose and velocities, foot
positions/velocities/touch, and one contact sensor per non-foot collision geom — so there is no
per-env Python loop over contacts. The arithmetic of a step after the physics (torques, feet,
rewards, histories, o_t, p_t) runs as one compiled loop over envs (``envs._task_kernel``,
numba) or as its vectorised numpy reference (``envs._task_numpy``), chosen by
``LocomotionConfig.task_kernel``; the two are tested equal step by step.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from envs import _task_kernel
from envs._task_numpy import task_step_numpy
from envs.command_curriculum import CommandFocus
from envs.config import LocomotionConfig
from envs.layout import TaskLayout
from envs.measures import command_progress, gravity_in_body
from envs.physics import LocomotionPhysics
from envs.randomization import Randomizer, observation_noise_scale
from envs.rewards import add_extra_rewards, reward_inputs
from envs.robot_defaults import robot_defaults
from envs.robots import get_robot
from envs.robots.parts import HIP_SIDEWAYS_ROLES


class LocomotionCore:
    """N simulations of one robot tracking velocity commands, with the paper's signals.

    Methods return plain dicts of numpy arrays with a leading ``N`` dimension:
    ``reset(mask)`` → observations; ``step(actions)`` → observations, rewards, signals, flags.
    """

    def __init__(self, config: LocomotionConfig, output_dtype: type = np.float64) -> None:
        self.cfg = config.validate()
        #: dtype of the float arrays :meth:`step` returns (the arithmetic is float64 either
        #: way); the TorchRL env asks for float32, so nothing is cast after the step
        self.output_dtype = np.dtype(output_dtype)
        if self.output_dtype not in (np.float32, np.float64):
            raise ValueError(
                f"LocomotionCore: 'output_dtype' must be float32 or float64, got {output_dtype}."
            )
        self.spec = get_robot(config.robot)
        N = config.num_envs
        #: the MuJoCo side (models, rollout, sensors' addresses); the names below are its parts
        self.physics = ph = LocomotionPhysics(config, self.spec)
        self.tiles, self.model, self.index, self.nstate = ph.tiles, ph.model, ph.index, ph.nstate
        self.trav_sum, self.trav_count = np.zeros(N), np.zeros(N, dtype=np.int64)
        m = self.model
        self.N, self.nj, self.nl = N, self.spec.n_joints, self.spec.n_legs

        # --- static quantities
        self.q_nominal = np.asarray(self.spec.nominal_pose, dtype=np.float64)
        #: the joints that spread or turn a leg sideways (hip abduction / roll / yaw)
        self.hip_joints = np.array(
            [i for i, r in enumerate(self.spec.joint_roles) if r in HIP_SIDEWAYS_ROLES], dtype=int
        )
        if (config.extra_rewards or {}).get("hip_joint_usage") and not self.hip_joints.size:
            raise ValueError(
                f"LocomotionConfig.extra_rewards['hip_joint_usage']: robot {config.robot!r} has no "
                "joint with a hip abduction / roll / yaw role (RobotSpec legs' joint_roles)"
            )
        per_joint = lambda v: np.broadcast_to(np.asarray(v, np.float64), (self.nj,)).copy()  # noqa: E731
        self.kp, self.kd = per_joint(self.spec.kp), per_joint(self.spec.kd)
        self.torque_limits = per_joint(self.spec.torque_limits)
        self.velocity_limits = per_joint(self.spec.velocity_limits)
        self.joint_pos_ranges = np.asarray(self.spec.semantic_joint_ranges(), dtype=np.float64)
        self.nominal_height = float(self.spec.nominal_base_height)
        self.mass = float(m.body_mass.sum())
        k_hat = (
            config.k_torque
            if config.k_torque is not None
            else robot_defaults(config.robot).k_torque
        )
        ref_mass = config.torque_reference_mass  # m̄; None: the robot's own published mass
        if ref_mass is None:
            ref_mass = self.spec.reference_mass or self.mass
        self.k_torque = config.torque_scale * k_hat * ref_mass / self.mass
        offsets = config.phase_offsets
        if offsets is None:
            offsets = (0.0, math.pi) if self.spec.is_biped else (0.0, math.pi, math.pi, 0.0)
        if len(offsets) != self.nl:
            raise ValueError(
                f"LocomotionConfig.phase_offsets: need {self.nl} values, got {len(offsets)}"
            )
        self.phase_offsets = np.asarray(offsets, dtype=np.float64)
        self.contact_bodies = list(self.index.contact_bodies)
        #: the declared order and widths of o_t and p_t (``envs.layout``)
        self.layout = TaskLayout.build(self.nj, self.nl, self.contact_bodies,
                                       config.height_scan_points, config.policy_dt)  # fmt: skip
        self.obs_dim, self.priv_dim = self.layout.obs_dim, self.layout.priv_dim
        self.foot_radius = float(self.spec.foot_radius)
        ang = np.linspace(0, 2 * np.pi, config.height_scan_points, endpoint=False)
        self._scan_offsets = config.height_scan_radius * np.stack([np.cos(ang), np.sin(ang)], -1)

        self._home_state = ph.home_state
        # domain randomisation: per-env models (model-level properties) and the values applied
        self._dr = Randomizer(config.randomization, self)
        self.randomization = self._dr.nominal.copy()
        ph.use_env_models(self._dr.models)
        self._obs_noise = observation_noise_scale(
            config.randomization.observation_noise, self.nj, self.nl, len(self.layout.history)
        )
        self._qpos0 = 1  # FULLPHYSICS: [time, qpos, qvel, act, ...]

        # --- dynamic state
        self.rng = np.random.default_rng(config.seed)
        self.command_focus = CommandFocus.from_config(config)
        self.state = np.tile(self._home_state, (N, 1))
        self.sensordata = np.zeros((N, m.nsensordata))
        self.command = np.zeros((N, 3))
        self.episode_time = np.zeros(N)
        self.step_count = np.zeros(N, dtype=np.int64)
        self.next_resample = np.zeros(N)
        hist_len = self.layout.history[-1] + 1
        self.err_hist = np.zeros((N, hist_len, 2 * self.nj))  # [q_des − q, q̇] at past policy steps
        self.q_des_hist = np.zeros((N, 2, self.nj))  # q_des at t−1, t−2
        self.action_hist = np.zeros((N, 2, self.nj))  # a at t−1, t−2
        self.air_time = np.zeros((N, self.nl))
        self.swing_max = np.zeros((N, self.nl))
        self.clearance = np.zeros((N, self.nl))
        lat = config.randomization.latency_steps
        self.target_queue = np.tile(self.q_nominal, (N, (int(lat[1]) if lat else 0) + 1, 1))
        self.instability_count = 0
        self._last_obs: dict[str, np.ndarray] | None = None
        self._last_step: dict | None = None  # reward and signals of the last step
        self._ctrl, self._act_identity = ph.ctrl, ph.act_identity  # PD targets per substep
        # the compiled task step (numba; None: the numpy reference)
        self._compiled_task_step = (
            _task_kernel.CompiledTaskStep(self) if config.task_kernel == "numba" else None
        )

    # ------------------------------------------------------------------ checkpointing
    #: Attributes that change while the env runs (everything else is derived from the config).
    DYNAMIC_STATE = (
        "state", "sensordata", "command", "episode_time", "step_count", "next_resample",
        "err_hist", "q_des_hist", "action_hist", "air_time", "swing_max", "clearance",
        "instability_count", "_last_obs", "_last_step", "randomization", "target_queue",
        "trav_sum", "trav_count",
    )  # fmt: skip

    def state_dict(self) -> dict:
        """Everything needed to continue these N simulations bit for bit (incl. the RNG)."""
        out = {k: copy.deepcopy(getattr(self, k)) for k in self.DYNAMIC_STATE}
        out["rng"] = copy.deepcopy(self.rng.bit_generator.state)
        out["tiles"] = self.tiles.state_dict() if self.tiles is not None else None
        focus = self.command_focus
        out["command_focus"] = focus.state_dict() if focus is not None else None
        out["shape"] = (self.N, self.nstate)
        return out

    @staticmethod
    def curriculum_state(state: dict | None) -> dict | None:
        """The terrain curriculum's state inside a :meth:`state_dict` output (``None`` where
        the env had no curriculum): what an evaluation of a checkpoint draws its tiles from."""
        tiles = (state or {}).get("tiles") or {}
        return tiles.get("curriculum")

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`'s output (same robot and ``num_envs``)."""
        if tuple(state.get("shape", ())) != (self.N, self.nstate):
            raise ValueError(
                f"LocomotionCore.load_state_dict: state is for (num_envs, nstate) = "
                f"{tuple(state.get('shape', ()))}, this env has {(self.N, self.nstate)}."
            )
        # entries added after the first checkpoints, meaningful only with features that were
        # off then (randomisation, latency, terrain tiles): absent, the current value stays
        later = {"randomization", "target_queue", "trav_sum", "trav_count", "tiles"}
        missing = [k for k in (*self.DYNAMIC_STATE, "rng") if k not in state and k not in later]
        if missing:
            raise KeyError(f"LocomotionCore.load_state_dict: state lacks {missing}.")
        for k in self.DYNAMIC_STATE:
            if k in state:
                setattr(self, k, copy.deepcopy(state[k]))
        self.rng.bit_generator.state = copy.deepcopy(state["rng"])
        self._dr.apply(self.randomization, np.arange(self.N))  # the models follow the values
        if self.command_focus is not None and state.get("command_focus") is not None:
            self.command_focus.load_state_dict(state["command_focus"])
        if (
            self.tiles is not None and state.get("tiles") is not None
        ):  # rebuilt from (type, stage, episode)
            self.tiles.load_state_dict(
                state["tiles"], self.model, self._dr.models, self.physics.floor
            )

    # ------------------------------------------------------------------ terrain
    @property
    def terrain(self):
        """The height field of every env's tile (``None`` on the flat plane)."""
        return self.tiles.field if self.tiles is not None else None

    @property
    def curriculum(self):
        """The terrain curriculum (``None`` unless ``terrain_curriculum`` is on)."""
        return self.tiles.curriculum if self.tiles is not None else None

    @property
    def _spawn_xy(self):
        return self.tiles.spawn_xy if self.tiles is not None else None

    def terrain_height(self, xy: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """:meth:`LocomotionPhysics.terrain_height`."""
        return self.physics.terrain_height(xy, rows)

    # ------------------------------------------------------------------ reset
    def reset(self, mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Resets the envs where ``mask`` is True (all when ``None``); returns observations."""
        idx = np.arange(self.N) if mask is None else np.flatnonzero(mask)
        if idx.size:
            n = idx.size
            if self.curriculum is not None:  # report the finished episodes, draw the next tiles
                finished = self.trav_count[idx] > 0
                scores = np.clip(self.trav_sum[idx] / np.maximum(self.trav_count[idx], 1), 0, 1)
                self.tiles.new_episodes(idx, scores, finished, self.rng, self.model,
                                        self._dr.models, self.physics.floor)  # fmt: skip
            self.trav_sum[idx], self.trav_count[idx] = 0.0, 0
            st = np.tile(self._home_state, (n, 1))
            q = self.q_nominal + self.rng.uniform(-1, 1, (n, self.nj)) * self.cfg.init_noise
            q = np.clip(q, *np.asarray(self.spec.joint_ranges, float).T)
            st[:, self._qpos0 + self.index.qpos_adr] = q
            if self.terrain is not None:  # each env starts at its tile's centre, on the ground
                xy = self._spawn_xy[idx]
                st[:, self._qpos0 : self._qpos0 + 2] = xy
                st[:, self._qpos0 + 2] += self.terrain_height(xy, idx) + 0.01
            yaw = self.rng.uniform(-np.pi, np.pi, n)
            st[:, self._qpos0 + 3] = np.cos(yaw / 2)
            st[:, self._qpos0 + 4 : self._qpos0 + 7] = np.stack(
                [np.zeros(n), np.zeros(n), np.sin(yaw / 2)], -1
            )
            st[:, 0] = 0.0
            self.state[idx] = st
            self._sample_commands(idx)
            self.episode_time[idx] = 0.0
            self.step_count[idx] = 0
            self.next_resample[idx] = self.cfg.command_resample_s
            self.err_hist[idx] = 0.0
            self.q_des_hist[idx] = q[:, None, :]
            self.action_hist[idx] = 0.0
            self.air_time[idx] = 0.0
            self.swing_max[idx] = 0.0
            self.clearance[idx] = 0.0
            self.target_queue[idx] = q[:, None, :]
            self._dr.sample(self.randomization, idx, self.rng)  # no draw when everything is off
            self.sensordata[idx] = self.physics.reset_sensors(self.state[idx], idx)
        if mask is None or self._last_obs is None:
            self._last_obs = self._observe()
        elif idx.size:
            fresh = self._observe(rows=idx)
            # the last step's observation arrays were returned (and wrapped without a copy by the
            # TorchRL env): write the reset rows into copies, never into what was handed out
            self._last_obs = {k: v.copy() for k, v in self._last_obs.items()}
            for key, value in fresh.items():
                self._last_obs[key][idx] = value
        return self._last_obs

    def stagger_episodes(self) -> None:
        """Spreads the envs over their episodes (random time-limit count in ``[0, max_episode_steps)``
        and time to the next command resample): after a synchronous reset all envs time out and
        change command together (legged_gym: ``init_at_random_ep_len``). The gait clock stays."""
        self.step_count[:] = self.rng.integers(0, self.cfg.max_episode_steps, self.N)
        self.next_resample[:] = self.episode_time + self.rng.uniform(
            0.0, self.cfg.command_resample_s, self.N
        )

    # ------------------------------------------------------------------ per-step bookkeeping
    # (shared by both task-step implementations; the RNG is drawn in this order: commands, noise)
    def _track_traversability(self, command_xy: np.ndarray, vel_xy: np.ndarray) -> None:
        """Accumulates the episode's traversability (reported to the curriculum at its reset)."""
        if self.curriculum is not None:
            progress, moving = command_progress(command_xy, vel_xy)
            self.trav_sum += np.where(moving, progress, 0.0)
            self.trav_count += moving

    def _track_command_lag(self, command: np.ndarray, lin_vel: np.ndarray, yaw_rate: np.ndarray):
        """Feeds the command curriculum this step's commands and tracked body velocities."""
        if self.command_focus is not None:
            tracked = np.concatenate([lin_vel[:, :2], yaw_rate.reshape(-1, 1)], axis=1)
            self.command_focus.update(command, tracked)

    @property
    def k_tracking(self) -> float:
        """This step's tracking weight k_c: ``cfg.k_tracking``, or with ``cfg.k_tracking_end``
        the curriculum's value k_tracking + (k_tracking_end − k_tracking)(1 − mean lag)."""
        cfg, focus = self.cfg, self.command_focus
        if cfg.k_tracking_end is None or focus is None:
            return float(cfg.k_tracking)
        learned = 1.0 - float(focus.lag.mean())
        return float(cfg.k_tracking + (cfg.k_tracking_end - cfg.k_tracking) * learned)

    def _resample_due_commands(self) -> np.ndarray:
        """Draws new commands where their resample time has come; returns those rows. They take
        effect from the next observation on (r_t used the command in o_t)."""
        idx = np.flatnonzero(self.episode_time >= self.next_resample - 1e-9)
        if idx.size:
            self._sample_commands(idx)
            self.next_resample[idx] += self.cfg.command_resample_s
        return idx

    def _add_observation_noise(self, observation: np.ndarray) -> np.ndarray:
        if self.cfg.randomization.observation_noise > 0:
            return observation + self.rng.uniform(-1, 1, observation.shape) * self._obs_noise
        return observation

    def _sample_commands(self, idx: np.ndarray) -> None:
        c = self.cfg
        if c.held_commands:  # probes: env i holds command i mod len (no RNG drawn)
            held = np.asarray(c.held_commands, dtype=np.float64)
            self.command[idx] = held[idx % len(held)]
            return
        lo = np.array([c.command_vx[0], c.command_vy[0], c.command_wz[0]])
        hi = np.array([c.command_vx[1], c.command_vy[1], c.command_wz[1]])
        self.command[idx] = self.rng.uniform(lo, hi, (idx.size, 3))
        if any(p < 1 for p in c.command_keep_prob):  # (no draw at the default: same RNG stream)
            keep = self.rng.random((idx.size, 3)) < np.asarray(c.command_keep_prob)
            self.command[idx] *= keep
        if self.command_focus is not None:
            self.command[idx] = self.command_focus.sample(self.rng, self.command[idx], lo, hi)

    # ------------------------------------------------------------------ step
    def _prepare_controls(self, actions: np.ndarray):
        """``(a, q_des, applied, t_prev, bad_before, any_bad)``: the clipped actions (NaN → the
        nominal target), PD targets, the targets applied now (control latency), written into
        every substep of the rollout's control buffer, each env's clock and its state check."""
        cfg, N, ctrl = self.cfg, self.N, self._ctrl
        if (
            self._compiled_task_step is not None
            and self._act_identity
            and (self.target_queue.shape[1] == 1)
        ):  # the common case in one compiled pass (the numpy lines below are its reference)
            acts = np.asarray(actions).reshape(N, self.nj)
            if acts.dtype.char not in "fd":
                acts = acts.astype(np.float64)
            a, q_des = np.empty((N, self.nj)), np.empty((N, self.nj))
            t_prev, bad_before = np.empty(N), np.empty(N, dtype=bool)
            any_bad = _task_kernel.prepare_step(acts, cfg.action_clip, self.q_nominal,
                                                cfg.action_scale, ctrl, self.state, a, q_des,
                                                t_prev, bad_before)  # fmt: skip
            applied = q_des
        else:
            a = np.clip(
                np.asarray(actions, dtype=np.float64).reshape(N, self.nj),
                -cfg.action_clip,
                cfg.action_clip,
            )
            if np.isnan(a).any():  # a NaN action holds the nominal target (nan_to_num is slow)
                a = np.nan_to_num(a)
            q_des = self.q_nominal + cfg.action_scale * a
            # Control latency: env i applies the target chosen randomization.latency[i] steps ago.
            if self.target_queue.shape[1] > 1:
                self.target_queue = np.roll(self.target_queue, 1, axis=1)
                self.target_queue[:, 0] = q_des
                applied = self.target_queue[np.arange(N), self.randomization.latency]
            else:
                applied = q_des
            if self._act_identity:
                ctrl[:] = applied[:, None, :]
            else:
                ctrl[:, :, self.index.act_order] = applied[:, None, :]
            t_prev = self.state[:, 0].copy()
            bad_before = ~np.isfinite(self.state.sum(1))  # a sum is non-finite iff an entry is
            any_bad = bad_before.any()
        return a, q_des, applied, t_prev, bad_before, any_bad

    def step(self, actions: np.ndarray) -> dict[str, np.ndarray]:
        cfg = self.cfg
        a, q_des, applied, t_prev, bad_before, any_bad = self._prepare_controls(actions)
        if any_bad:
            self.state[bad_before] = self._home_state  # never feed NaN to the simulator
        # the PD law of substep 0 acts on this state; self.state is rebound (not written) below,
        # so this array stays as it is
        start_state = self.state
        states, sens = self.physics.step(self.state, self._ctrl)
        new_state = states[:, -1]
        instab = self.physics.blowups(states, sens, t_prev + cfg.decimation * cfg.sim_dt,
                                      bad_before, compiled=self.use_task_kernel)  # fmt: skip
        blown = bool(instab.any())  # rare: the fix-ups below run only then
        if blown:
            states = np.nan_to_num(states, nan=0.0, posinf=0.0, neginf=0.0)
            sens = np.nan_to_num(sens, nan=0.0, posinf=0.0, neginf=0.0)
        self.state = new_state.copy()  # the rollout buffer is reused next step
        if blown:
            self.state[instab] = self._home_state
        self.sensordata = sens[:, -1].copy()

        air_time_before = self.air_time.copy() if cfg.extra_rewards else None
        out = self._task_step(q_des, a, start_state, states, sens, applied)
        if cfg.extra_rewards:  # registered terms, from this step's signals (envs.rewards)
            add_extra_rewards(out, cfg, reward_inputs(self, start_state, air_time_before, out))
        out["instability"] = instab
        if blown:
            out["terminated"] = out["terminated"] & ~instab
            out["truncated"] = out["truncated"] | instab
            self.instability_count += int(instab.sum())
        if blown and self._last_step is not None:
            # A blown-up transition measures nothing: it repeats the env's previous reward and
            # signals (no bonus, no made-up violation), is truncated, and the env restarts.
            prev = self._last_step
            out["reward"] = np.where(instab, prev["reward"], out["reward"])
            for k, v in out["reward_terms"].items():
                out["reward_terms"][k] = np.where(instab, prev["reward_terms"][k], v)
            out["signals"] = {
                k: np.where(_bcast(instab, v), prev["signals"][k], v).astype(v.dtype)
                for k, v in out["signals"].items()
            }
        elif blown:  # no previous step: neutral zeros
            out["reward"] = np.where(instab, 0.0, out["reward"])
            for k, v in out["reward_terms"].items():
                out["reward_terms"][k] = np.where(instab, 0.0, v)
        self._last_step = {
            "reward": out["reward"],
            "reward_terms": dict(out["reward_terms"]),
            "signals": dict(out["signals"]),
        }
        if blown:
            fresh = self.reset(instab)
            for key in ("observation", "privileged"):
                out[key][instab] = fresh[key][instab]
        out["signals"]["instability"] = instab[:, None]
        self._last_obs = {"observation": out["observation"], "privileged": out["privileged"]}
        return out

    @property
    def use_task_kernel(self) -> bool:
        """Whether the task step runs compiled (``LocomotionConfig.task_kernel``)."""
        return self._compiled_task_step is not None

    def _task_step(self, q_des, a, start_state, states, sens, applied=None) -> dict:
        if self._compiled_task_step is not None:
            return self._compiled_task_step(q_des, a, start_state, states, sens, applied)
        out = task_step_numpy(self, q_des, a, start_state, states, sens, applied)
        return _cast_floats(out, self.output_dtype) if self.output_dtype != np.float64 else out

    # ------------------------------------------------------------------ observations
    def _observe(
        self,
        rows: np.ndarray | None = None,
        gravity_b=None,
        ang_vel_b=None,
        q=None,
        dq=None,
        phase=None,
        base_height=None,
        lin_vel_b=None,
        body_contact=None,
        foot_impulse=None,
        foot_pos=None,
    ) -> dict[str, np.ndarray]:
        """o_t and p_t. After a step the measured quantities are passed in; at a reset they are
        read from the stored states of ``rows`` only (the other envs keep their observation)."""
        cfg = self.cfg
        r = slice(None) if rows is None else rows
        n = self.N if rows is None else len(rows)
        if q is None:  # from the stored state (reset)
            st, s = self.state[r], self.sensordata[r]
            q = st[:, 1 + self.index.qpos_adr]
            dq = st[:, 1 + self.model.nq + self.index.qvel_adr]
            gravity_b = gravity_in_body(s[:, self.index.trunk_quat])
            ang_vel_b, lin_vel_b = s[:, self.index.trunk_gyro], s[:, self.index.trunk_linvel]
            phase = 2 * np.pi * cfg.gait_frequency * self.episode_time[r, None] + self.phase_offsets
            base_height = s[:, self.index.trunk_pos][:, 2]
            body_contact = np.zeros((n, len(self.contact_bodies)), dtype=bool)
            foot_impulse = np.zeros((n, self.nl))
            foot_pos = s[:, self.index.foot_pos]
        nj, layout = self.nj, self.layout
        hist = self.err_hist[r][:, list(layout.history)]  # [n, steps, (q_des − q, q̇)]
        actions = self.action_hist[r]
        observation = layout.concat("observation", {
            "command": self.command[r],
            "gravity": gravity_b,
            "angular_velocity": ang_vel_b,
            "joint_pos": q - self.q_nominal,
            "joint_vel": dq,
            **{f"joint_error_t-{k}": hist[:, i, :nj] for i, k in enumerate(layout.history)},
            **{f"joint_vel_t-{k}": hist[:, i, nj:] for i, k in enumerate(layout.history)},
            "action_t-1": actions[:, 0],
            "action_t-2": actions[:, 1],
            "phase_cos": np.cos(phase),
            "phase_sin": np.sin(phase),
        })  # fmt: skip
        observation = self._add_observation_noise(observation)
        scan_xy = foot_pos[:, :, None, :2] + self._scan_offsets  # [n, L, P, 2]
        scan = (foot_pos[:, :, None, 2] - self.terrain_height(scan_xy, rows)).reshape(n, -1)
        privileged = layout.concat("privileged", {
            "ground_friction": self.randomization.ground_friction[r][:, None],
            "base_height": base_height[:, None],
            "base_linear_velocity": lin_vel_b,
            "body_contact": body_contact.astype(np.float64),
            "foot_impulse": foot_impulse,
            "air_time": self.air_time[r],
            "foot_clearance": self.clearance[r],
            "height_scan": scan,
        })  # fmt: skip
        return {"observation": observation, "privileged": privileged}


def _cast_floats(out: dict, dtype: np.dtype) -> dict:
    """``out`` with every float array (nested dicts included) in ``dtype``."""
    return {
        k: _cast_floats(v, dtype)
        if isinstance(v, dict)
        else (v.astype(dtype) if isinstance(v, np.ndarray) and v.dtype.kind == "f" else v)
        for k, v in out.items()
    }


def _bcast(mask: np.ndarray, v: np.ndarray) -> np.ndarray:
    return mask.reshape(mask.shape + (1,) * (v.ndim - 1))
