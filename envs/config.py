"""Configuration of the legged locomotion task (one typed dataclass, validated)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from envs.randomization import DomainRandomization

#: Paper's torque coefficients k̂_τ per robot class (Kim et al., reward table). The biped uses
#: Atlas's value scaled to its mass class (estimate).
TORQUE_COEFFICIENTS: dict[str, float] = {
    "go1": 0.025,
    "mini_cheetah": 0.03,
    "anymal_b": 0.005,
    "anymal_c": 0.003,
    "biped": 0.002,
}


@dataclass
class LocomotionConfig:
    """Blind velocity-command tracking for one robot (paper's teacher task).

    Every field is validated by :meth:`validate`; errors name the field and the allowed range.
    """

    robot: str = "go1"
    """Built-in robot name (``envs.ROBOTS``)."""
    num_envs: int = 256
    """Number of parallel simulations N (the env's batch size)."""
    sim_dt: float = 0.005
    """Physics time step (s)."""
    decimation: int = 4
    """Physics steps per policy step: 0.005 s × 4 = 50 Hz. The paper's 100 Hz (2) was no faster
    per wall-clock minute here and simulates 0.64× the robot time per second
    (benchmarks/results/policy_rate/README.md)."""
    action_scale: float = 0.4
    """σ_a in q_des = q_nominal + σ_a·a (rad)."""
    action_clip: float = 10.0
    """Actions are clipped to [−action_clip, action_clip] before scaling."""
    episode_length_s: float = 20.0
    """Time limit (s); reaching it truncates the episode."""
    command_resample_s: float = 5.0
    """Commands are resampled every this many seconds."""
    command_vx: tuple[float, float] = (-1.0, 1.0)
    """Forward velocity command range (m/s)."""
    command_vy: tuple[float, float] = (-0.5, 0.5)
    """Lateral velocity command range (m/s)."""
    command_wz: tuple[float, float] = (-1.0, 1.0)
    """Yaw-rate command range (rad/s)."""
    command_keep_prob: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Probability that each command component (v_x, v_y, ω_z) is drawn from its range at a
    (re)sample; otherwise it is 0 — pure forward, lateral or turning commands then occur often
    (MuJoCo Playground's Go1 joystick keeps the components with (0.9, 0.25, 0.5)). (1, 1, 1):
    every component always drawn (the paper's uniform ranges)."""
    held_commands: tuple[tuple[float, float, float], ...] = ()
    """Non-empty: env i always gets command ``held_commands[i % len]`` (v_x, v_y, ω_z) instead of
    draws from the ranges — for held-command probes and videos (``envs.command_response``)."""
    gait_frequency: float = 2.0
    """Phase-clock frequency f (Hz) in Φ = 2πft + Φ_0."""
    phase_offsets: tuple[float, ...] | None = None
    """Φ_0 per leg; default trot [0, π, π, 0] (quadruped) or [0, π] (biped)."""
    tracking_kernel: str = "l2"
    """Command-tracking reward: ``"l2"`` −k_c(‖Δv_xy‖² + Δω_z²) or ``"exp"``
    k_c(exp(−‖Δv_xy‖²) + exp(−1.5 Δω_z²))."""
    k_tracking: float = 10.0
    """k_c."""
    k_smoothness: float = 0.06
    """k_s."""
    torque_scale: float = 1.0
    """s_τ in k_τ = s_τ·k̂_τ·m̄/m."""
    k_torque: float | None = None
    """k̂_τ; ``None`` takes the paper's value for the robot (``TORQUE_COEFFICIENTS``)."""
    fall_height_ratio: float = 0.4
    """Terminate when base height < ratio × nominal height."""
    fall_tilt: float = 1.2
    """Terminate when the base tilt (angle of body z to world z) exceeds this (rad)."""
    com_height_ratio: tuple[float, float] = (0.6, 1.5)
    """c_com: allowed base height as a fraction of the nominal height."""
    com_max_tilt: float = 0.4
    """c_com: allowed base tilt (rad)."""
    ground_friction: float = 1.0
    """Floor friction (privileged information; randomised by the DR issue)."""
    terrain: str = "flat"
    """``"flat"`` (a plane), one of ``envs.terrain.TERRAINS`` (every env gets its own tile of that
    type), or ``"mixed"`` (tile types cycle over all five)."""
    terrain_stage: int = 0
    """Difficulty stage of the generated tiles (0 = flat, up to ``terrain_n_stages − 1``)."""
    terrain_n_stages: int = 10
    """Number of stages each terrain parameter range is split into."""
    terrain_resolution: float = 0.05
    """Height-field node spacing (m). MuJoCo collides a geom with every triangle prism under it,
    so a foot on a 5 cm grid makes ~4 contacts where a plane makes 1; 0.1 halves the physics
    cost on rough ground (benchmarks/results/env_throughput.md) at the price of blunter edges."""
    terrain_curriculum: str = "off"
    """``"off"``: every tile at ``terrain_stage``; ``"curriculum"``: at each reset env i's tile is
    regenerated at a stage drawn uniformly in [0, N_max] of a type drawn uniformly, and N_max rises
    with the traversability at the cap (``envs.terrain.TerrainCurriculum``); ``"uniform"``: stages
    uniform over all stages (student)."""
    curriculum_threshold: float = 0.8
    """A cap rises when the mean traversability of the window at the cap exceeds this."""
    curriculum_window: int = 20
    """Episodes at the cap per type averaged for a decision."""
    height_scan_radius: float = 0.08
    """Radius of the height-scan circle around each foot (m)."""
    height_scan_points: int = 8
    """Points per foot on that circle."""
    init_noise: float = 0.1
    """Uniform noise (rad) added to the nominal joint pose at reset."""
    max_joint_velocity: float = 1e3
    """|q̇| above this (rad/s) counts as a simulation blow-up (env reset, ``instability``)."""
    nthread: int = 2
    """Threads of ``mujoco.rollout`` (more cores: raise it; no code change)."""
    task_kernel: str = "numba"
    """How the task's per-step arithmetic runs: ``"numba"`` (one compiled loop over envs,
    ``envs._task_kernel``; needs the numba package) or ``"numpy"`` (the vectorised reference
    it is tested against)."""
    solver: dict = field(default_factory=dict)
    """Keyword arguments of ``envs.robots.build_mjcf`` for the contact solver; empty: its defaults
    (elliptic cone, impratio 100, 100/50 iterations — no slower here than the pyramidal default
    in ``benchmarks/env_throughput.py``, and feet do not creep while standing)."""
    randomization: DomainRandomization = field(default_factory=DomainRandomization)
    """Domain randomisation (``envs.randomization``); everything off by default,
    ``DomainRandomization.paper()`` turns all six properties on."""
    seed: int = 0
    """Seed of commands, resets and initial noise."""

    @property
    def policy_dt(self) -> float:
        return self.sim_dt * self.decimation

    @property
    def max_episode_steps(self) -> int:
        return int(round(self.episode_length_s / self.policy_dt))

    def validate(self) -> LocomotionConfig:
        from envs.robots import ROBOTS

        def bad(name: str, msg: str) -> ValueError:
            return ValueError(f"LocomotionConfig.{name}: {msg}")

        if self.robot not in ROBOTS:
            raise bad(
                "robot", f"unknown robot {self.robot!r}; built-in robots are {sorted(ROBOTS)}"
            )
        if not (isinstance(self.num_envs, int) and self.num_envs >= 1):
            raise bad("num_envs", f"must be an integer ≥ 1, got {self.num_envs!r}")
        if not (isinstance(self.decimation, int) and self.decimation >= 1):
            raise bad("decimation", f"must be an integer ≥ 1, got {self.decimation!r}")
        for name in (
            "sim_dt",
            "action_scale",
            "episode_length_s",
            "command_resample_s",
            "gait_frequency",
            "fall_height_ratio",
            "fall_tilt",
            "com_max_tilt",
            "ground_friction",
            "action_clip",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise bad(name, f"must be a finite number > 0, got {v!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**32):
            raise bad("seed", f"must be an integer in [0, 2**32), got {self.seed!r}")
        for name in ("k_tracking", "k_smoothness", "torque_scale", "init_noise"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise bad(name, f"must be a finite number ≥ 0, got {v!r}")
        if self.k_torque is not None and not (
            isinstance(self.k_torque, (int, float)) and math.isfinite(self.k_torque)
            and self.k_torque >= 0
        ):  # fmt: skip
            raise bad("k_torque", f"must be None or a finite number ≥ 0, got {self.k_torque!r}")
        for name in ("command_vx", "command_vy", "command_wz", "com_height_ratio"):
            r = getattr(self, name)
            if len(r) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in r):
                raise bad(name, f"must be 2 finite numbers (low, high), got {r!r}")
            lo, hi = r
            if not lo <= hi:
                raise bad(name, f"range low > high: ({lo}, {hi})")
        for name in ("max_joint_velocity", "height_scan_radius"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise bad(name, f"must be a finite number > 0, got {v!r}")
        if not (isinstance(self.terrain_n_stages, int) and self.terrain_n_stages >= 1):
            raise bad("terrain_n_stages", f"must be an integer ≥ 1, got {self.terrain_n_stages!r}")
        if len(self.command_keep_prob) != 3 or not all(
            isinstance(p, (int, float)) and 0 <= p <= 1 for p in self.command_keep_prob
        ):
            raise bad(
                "command_keep_prob",
                f"must be 3 probabilities in [0, 1], got {self.command_keep_prob!r}",
            )
        for i, c in enumerate(self.held_commands):
            if len(c) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in c):
                raise bad("held_commands", f"entry {i} must be 3 finite numbers, got {c!r}")
        if self.task_kernel not in ("numba", "numpy"):
            raise bad("task_kernel", f"must be 'numba' or 'numpy', got {self.task_kernel!r}")
        if self.tracking_kernel not in ("l2", "exp"):
            raise bad("tracking_kernel", f"must be 'l2' or 'exp', got {self.tracking_kernel!r}")
        if not (isinstance(self.nthread, int) and self.nthread >= 1):
            raise bad("nthread", f"must be ≥ 1, got {self.nthread}")
        from envs.terrain import TERRAINS

        if self.terrain not in ("flat", "mixed", *TERRAINS):
            raise bad(
                "terrain",
                f"must be 'flat', 'mixed' or one of {sorted(TERRAINS)}, got {self.terrain!r}",
            )
        if not 0 <= self.terrain_stage < self.terrain_n_stages:
            raise bad(
                "terrain_stage",
                f"must lie in [0, {self.terrain_n_stages - 1}], got {self.terrain_stage}",
            )
        if self.terrain_curriculum not in ("off", "curriculum", "uniform"):
            raise bad(
                "terrain_curriculum",
                f"must be 'off', 'curriculum' or 'uniform', got {self.terrain_curriculum!r}",
            )
        if self.terrain_curriculum != "off" and self.terrain == "flat":
            raise bad("terrain_curriculum", "needs a generated terrain (terrain='mixed' or a type)")
        if not (isinstance(self.curriculum_threshold, (int, float))
                and 0 <= self.curriculum_threshold <= 1):  # fmt: skip
            raise bad(
                "curriculum_threshold", f"must lie in [0, 1], got {self.curriculum_threshold}"
            )
        if not (isinstance(self.curriculum_window, int) and self.curriculum_window >= 1):
            raise bad("curriculum_window", f"must be ≥ 1, got {self.curriculum_window}")
        if not 0.01 <= self.terrain_resolution <= 0.5:
            raise bad(
                "terrain_resolution", f"must lie in [0.01, 0.5] m, got {self.terrain_resolution}"
            )
        if not (isinstance(self.height_scan_points, int) and self.height_scan_points >= 1):
            raise bad("height_scan_points", f"must be ≥ 1, got {self.height_scan_points}")
        if isinstance(self.randomization, dict):  # from a JSON config
            self.randomization = DomainRandomization(**self.randomization)
        if not isinstance(self.randomization, DomainRandomization):
            raise bad(
                "randomization",
                f"must be a DomainRandomization, got {type(self.randomization).__name__}",
            )
        self.randomization.validate()
        return self

    def to_dict(self) -> dict:
        return asdict(self)
