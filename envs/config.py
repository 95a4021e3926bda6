"""Configuration of the legged locomotion task (one typed dataclass, validated)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from envs.randomization import DomainRandomization
from envs.robot_defaults import ROBOT_DEFAULTS

#: Largest reward coefficient or weight accepted: beyond it the reward overflows to inf on
#: ordinary errors (a coefficient that large is a typo, not a choice).
K_MAX = 1e6

#: k̂_τ per robot (the paper's reward table; the rest of each robot's row: ``ROBOT_DEFAULTS``).
TORQUE_COEFFICIENTS: dict[str, float] = {n: d.k_torque for n, d in ROBOT_DEFAULTS.items()}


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
    command_focus: float = 0.0
    """Command curriculum (``envs.command_curriculum.CommandFocus``): a (re)sampled command is
    single-axis with probability ``command_focus × min(1, command_focus_gain × (max − min))`` of
    the axes' lags (the share of the commanded motion not followed), on an axis drawn ∝
    (lag − min lag)²; 0: off (the paper's draws)."""
    command_focus_gain: float = 1.0
    """g > 0 in the focus share above: 1 proportional to the lag gap; g > 1 saturates at
    ``command_focus`` once the gap reaches 1/g."""
    command_focus_commanded_only: bool = False
    """Measure each axis's lag only on the steps where that axis is commanded (≠ 0)
    (``CommandFocus.commanded_only``); False: on every step."""
    command_focus_halflife_steps: float = 250.0
    """Half-life of the lag's running sums, in policy steps (250 ≈ 10 iterations of 24 steps)."""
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
    """k_c (with ``k_tracking_end``: its value while no axis is followed)."""
    tracking_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """w_a per axis (v_x, v_y, ω_z) in the tracking reward: ``l2`` −k_c Σ_a w_a Δ_a², ``exp``
    k_c(exp(−w_x Δv_x² − w_y Δv_y²) + exp(−1.5 w_z Δω_z²)); (1, 1, 1): the paper's. The tracking
    *error* (metric, command lag) stays unweighted. (1, 4, 1) weighs each axis by 1 / its
    command half-range² (±1, ±0.5, ±1), so ignoring a full lateral command costs as much as
    ignoring a full forward one."""
    k_tracking_end: float | None = None
    """Tracking-weight curriculum: k_c rises from ``k_tracking`` to this as the command
    curriculum's mean lag ℓ̄ falls, k_c = k_tracking + (k_tracking_end − k_tracking)(1 − ℓ̄)
    (needs ``command_focus`` > 0, whose lags it reads; with ``held_commands`` no lag is measured and
    k_c = ``k_tracking``); None: k_c = ``k_tracking`` throughout."""
    k_smoothness: float = 0.06
    """k_s."""
    extra_rewards: dict[str, float] = field(default_factory=dict)
    """Registered reward terms (``envs.register_reward``) added to r_t, name → scale
    (``--extra-rewards NAME=SCALE``); empty: the paper's three terms only."""
    torque_scale: float = 1.0
    """s_τ in k_τ = s_τ·k̂_τ·m̄/m."""
    k_torque: float | None = None
    """k̂_τ; ``None`` takes the paper's value for the robot (``envs.ROBOT_DEFAULTS``)."""
    torque_reference_mass: float | None = None
    """m̄ (kg) in k_τ = s_τ·k̂_τ·m̄/m, m the simulated robot's mass. ``None``: the robot's own
    published mass (m̄/m only corrects the model's mass error: k̂_τ acts as tuned for that
    robot; the suite's default, on which its Go1 defaults were tuned); ``envs.PAPER_REFERENCE_MASS``
    (27 kg, Raibo): the paper's compensation across robots (Go1 × 2.25, Atlas × 0.2)."""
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
    so with ``hfield_contacts="mujoco"`` a foot on a 5 cm grid makes ~4 contacts where a plane
    makes 1, and 0.1 halves the physics cost on rough ground (benchmarks/results/
    env_throughput.md) at the price of blunter edges; the default ``"closest"`` contacts make the
    5 cm grid the cheaper one (benchmarks/results/ground_representation.md)."""
    terrain_ground: str = "hfield"
    """What MuJoCo collides with on generated terrain: ``"hfield"`` (every type on the height
    field) or ``"boxes"`` (the stepped types — discrete hills, steps, inclining steps, stairs — as
    box geoms with vertical risers, ≈ 1 contact per foot instead of ≈ 3; hills stay on the field;
    every env then gets its own ``MjModel``: ``envs.terrain.boxes``)."""
    hfield_contacts: str = "closest"
    """Sphere (foot) contacts with the height field: ``"closest"`` — one per touching face, edge
    or vertex of the surface, at the exact closest points (``envs.terrain.sphere_contact``; on
    hills 4.9 contacts per step instead of 13 and half the ``mj_step`` time) — or ``"mujoco"``,
    MuJoCo's one per prism within the margin. ``"closest"`` also puts an exact guard in front of
    MuJoCo's search for the other convex geoms (skipped where a geom is above the ground under
    it). Process-wide (MuJoCo's collision table): envs of one process must agree."""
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
        """Refuses values of the wrong kind or outside their range with a ``ValueError``
        ``"LocomotionConfig.<field>: <allowed>, got <value>"``."""
        from envs.rewards import check_reward_coefficients, registered_rewards
        from envs.robots import ROBOTS
        from envs.terrain import TERRAINS
        from torchrl_cmdp.training.configs import check_fields

        def number(lo: float, hi: float = math.inf, *, open_lo: bool = True):
            ok = (lambda v: lo < v <= hi) if open_lo else (lambda v: lo <= v <= hi)
            lo_s, hi_s = (
                ("(" if open_lo else "[") + f"{lo:g}",
                f"{hi:g}]" if hi < math.inf else "∞)",
            )
            return (float, ok, f"must be a finite number in {lo_s}, {hi_s}")

        def integer(lo: int, hi: int | None = None):
            ok = lambda v: lo <= v and (hi is None or v <= hi)  # noqa: E731
            return (int, ok, f"must be an integer ≥ {lo}" + (f" and ≤ {hi}" if hi else ""))

        def finite(v) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        pair = (tuple, lambda v: len(v) == 2 and all(map(finite, v)) and v[0] <= v[1],
                "must be 2 finite numbers (low ≤ high)")  # fmt: skip
        choice = lambda *c: (str, lambda v: v in c, f"must be one of {c}")  # noqa: E731
        optional = lambda rule: (object, lambda v: v is None or (  # noqa: E731
            finite(v) and rule[1](v)), f"{rule[2]} or None")  # fmt: skip
        rules = {
            "robot": (str, lambda v: v in ROBOTS, f"must be a built-in robot {sorted(ROBOTS)}"),
            "num_envs": integer(1),
            "sim_dt": number(1e-4, 0.02, open_lo=False),
            "decimation": integer(1, 50),
            "action_scale": number(0, 2),
            "action_clip": number(0),
            "episode_length_s": number(0),
            "command_resample_s": number(0),
            "command_vx": pair,
            "command_vy": pair,
            "command_wz": pair,
            "command_keep_prob": (
                tuple,
                lambda v: len(v) == 3 and all(finite(p) and 0 <= p <= 1 for p in v),
                "must be 3 probabilities in [0, 1]",
            ),
            "command_focus": number(0, 1, open_lo=False),
            "command_focus_gain": number(0),
            "command_focus_commanded_only": (bool, None, "must be True or False"),
            "command_focus_halflife_steps": number(1, open_lo=False),
            "held_commands": (tuple, None, "must be a tuple of (v_x, v_y, ω_z) triples"),
            "gait_frequency": number(0, 10),
            "phase_offsets": (
                object,
                lambda v: v is None or (isinstance(v, (tuple, list)) and all(map(finite, v))),
                "must be None or finite numbers",
            ),
            "tracking_kernel": choice("l2", "exp"),
            "k_tracking": number(0, K_MAX, open_lo=False),
            "tracking_weights": (
                tuple,
                lambda v: (
                    len(v) == 3 and all(finite(w) and 0 <= w <= K_MAX for w in v) and max(v) > 0
                ),
                f"must be 3 finite weights in [0, {K_MAX:g}], not all 0",
            ),
            "k_tracking_end": optional(number(0, K_MAX, open_lo=False)),
            "k_smoothness": number(0, K_MAX, open_lo=False),
            "extra_rewards": (
                dict,
                lambda v: all(
                    k in registered_rewards() and finite(s) and abs(s) <= K_MAX
                    for k, s in v.items()
                ),
                f"must map registered reward terms {list(registered_rewards())} "
                f"(envs.register_reward) to finite scales within ±{K_MAX:g}",
            ),
            "torque_scale": number(0, K_MAX, open_lo=False),
            "k_torque": optional(number(0, K_MAX, open_lo=False)),
            "torque_reference_mass": optional(number(0, 1e4)),
            "fall_height_ratio": number(0, 1),
            "fall_tilt": number(0, math.pi),
            "com_height_ratio": pair,
            "com_max_tilt": number(0, math.pi),
            "ground_friction": number(0, 10),
            "terrain": choice("flat", "mixed", *TERRAINS),
            "terrain_n_stages": integer(1, 100),
            "terrain_resolution": number(0.01, 0.5, open_lo=False),
            "terrain_ground": choice("hfield", "boxes"),
            "hfield_contacts": choice("closest", "mujoco"),
            "terrain_curriculum": choice("off", "curriculum", "uniform"),
            "curriculum_threshold": number(0, 1, open_lo=False),
            "curriculum_window": integer(1),
            "height_scan_radius": number(0, 1),
            "height_scan_points": integer(1, 64),
            "init_noise": number(0, 1, open_lo=False),
            "max_joint_velocity": number(0),
            "nthread": integer(1),
            "task_kernel": choice("numba", "numpy"),
            "solver": (dict, lambda v: all(isinstance(k, str) for k in v), "must be a dict"),
            "seed": (int, lambda v: 0 <= v < 2**32, "must be an integer in [0, 2**32)"),
        }
        check_fields(self, rules)
        check_reward_coefficients(self.extra_rewards)
        for i, c in enumerate(self.held_commands):
            if not (isinstance(c, (tuple, list)) and len(c) == 3 and all(map(finite, c))):
                raise ValueError(
                    f"LocomotionConfig.held_commands: entry {i} must be 3 finite numbers, got {c!r}"
                )
        if self.episode_length_s < self.policy_dt:
            raise ValueError(
                f"LocomotionConfig.episode_length_s: must be ≥ one policy step "
                f"({self.policy_dt:g} s), got {self.episode_length_s!r}"
            )
        if self.k_tracking_end is not None and self.command_focus <= 0:
            raise ValueError(
                "LocomotionConfig.k_tracking_end: follows the command curriculum's lag, so it "
                f"needs command_focus > 0, got command_focus={self.command_focus!r}"
            )
        if self.com_height_ratio[0] <= 0:
            raise ValueError(
                f"LocomotionConfig.com_height_ratio: low must be > 0, got {self.com_height_ratio}"
            )
        if self.terrain_stage not in range(self.terrain_n_stages) or isinstance(
            self.terrain_stage, bool
        ):
            raise ValueError(
                f"LocomotionConfig.terrain_stage: must be an integer in "
                f"[0, {self.terrain_n_stages - 1}], got {self.terrain_stage!r}"
            )
        if self.terrain_curriculum != "off" and self.terrain == "flat":
            raise ValueError(
                "LocomotionConfig.terrain_curriculum: needs a generated terrain (terrain='mixed' "
                "or a type)"
            )
        if self.terrain_ground == "boxes" and self.terrain in ("flat", "hills"):
            raise ValueError(
                "LocomotionConfig.terrain_ground: 'boxes' builds the stepped types; it needs "
                f"terrain='mixed' or one of them, got terrain={self.terrain!r}"
            )
        if isinstance(self.randomization, dict):  # from a JSON config
            try:
                self.randomization = DomainRandomization(**self.randomization)
            except TypeError as err:
                raise ValueError(f"LocomotionConfig.randomization: {err}") from None
        if not isinstance(self.randomization, DomainRandomization):
            raise ValueError(
                "LocomotionConfig.randomization: must be a DomainRandomization, got "
                f"{type(self.randomization).__name__}"
            )
        self.randomization.validate()
        return self

    def to_dict(self) -> dict:
        return asdict(self)
