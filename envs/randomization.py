"""Domain randomisation for the legged suite (the paper's six properties), each switchable.

:class:`DomainRandomization` is a field of :class:`~envs.config.LocomotionConfig`; every
property is off by default and is turned on by giving it a range:

=====================  ==============================================  =======================
property               what MuJoCo uses in env i                       sampled
=====================  ==============================================  =======================
observation noise      o_t + U(−s, s) per element (legged_gym scales)  every step
motor friction         ``dof_frictionloss`` (N·m), ``dof_damping``      per episode
PD gains               actuator ``gainprm[0] = kp``, ``biasprm = (0,   per episode
                       −kp, −kd)`` as kp·U(lo, hi), kd·U(lo, hi)
foot position/radius   foot ``geom_pos`` + U(±offset), ``geom_size[0]``  per episode
                       × U(lo, hi)
ground friction        floor ``geom_friction[0]`` (the ground decides)  per episode
control latency        the PD target of k policy steps ago, k ∈ [lo,   per episode
                       hi] integers
=====================  ==============================================  =======================

Model-level properties give every env its own ``MjModel`` copy (``mujoco.rollout`` steps a
list of models); the values applied are kept per env in :class:`RandomizationState`, exposed by
``LocomotionCore.randomization`` and ``LeggedLocomotion.randomization`` for tests and logs.

Example:
    >>> import envs
    >>> dr = DomainRandomization(ground_friction=(0.4, 1.25), latency_steps=(0, 2))
    >>> core = envs.LocomotionCore(envs.LocomotionConfig(num_envs=3, randomization=dr))
    >>> _ = core.reset()
    >>> bool(((core.randomization.ground_friction >= 0.4) & (core.randomization.ground_friction <= 1.25)).all())
    True
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, fields

import numpy as np

from torchrl_cmdp.training.checkpoint import register_dataclass

__all__ = [
    "DomainRandomization",
    "RandomizationState",
    "OBSERVATION_NOISE",
    "observation_noise_scale",
]

Range = tuple[float, float] | None

#: Per-component noise half-widths at ``observation_noise = 1`` (legged_gym's defaults):
#: projected gravity, body angular velocity (rad/s), joint positions (rad), joint velocities (rad/s).
OBSERVATION_NOISE = {"gravity": 0.05, "ang_vel": 0.2, "joint_pos": 0.01, "joint_vel": 1.5}


def observation_noise_scale(level: float, nj: int, nl: int, n_history: int) -> np.ndarray:
    """Half-width of the uniform noise on each element of o_t (layout of ``LocomotionCore``):
    command, gravity, angular velocity, q, q̇, ``n_history`` × (q error, q̇), 2 past actions,
    phase clock. Commands, the policy's own past actions and the clock are exact."""
    nz = OBSERVATION_NOISE
    err = np.concatenate([np.full(nj, nz["joint_pos"]), np.full(nj, nz["joint_vel"])])
    parts = [
        np.zeros(3),
        np.full(3, nz["gravity"]),
        np.full(3, nz["ang_vel"]),
        np.full(nj, nz["joint_pos"]),
        np.full(nj, nz["joint_vel"]),
        np.tile(err, n_history),
        np.zeros(2 * nj),
        np.zeros(2 * nl),
    ]
    return level * np.concatenate(parts)


@dataclass
class DomainRandomization:
    """Which physical properties are randomised, and over which ranges (``None`` = off)."""

    observation_noise: float = 0.0
    """Scale of the uniform observation noise (× :data:`OBSERVATION_NOISE`); 0 = off."""
    friction_loss: Range = None
    """Joint dry friction ``dof_frictionloss`` range (N·m), e.g. (0.0, 0.3)."""
    damping: Range = None
    """Joint viscous damping ``dof_damping`` range (N·m·s/rad), e.g. (0.0, 0.3)."""
    kp_scale: Range = None
    """Multiplier of the nominal P gain, e.g. (0.8, 1.2)."""
    kd_scale: Range = None
    """Multiplier of the nominal D gain, e.g. (0.8, 1.2)."""
    foot_offset: float = 0.0
    """Half-width (m) of the uniform offset of each foot's collision sphere, per axis; 0 = off."""
    foot_radius_scale: Range = None
    """Multiplier of each foot's collision radius, e.g. (0.9, 1.1)."""
    ground_friction: Range = None
    """Ground (Coulomb) friction range, e.g. (0.4, 1.25)."""
    latency_steps: tuple[int, int] | None = None
    """Control latency in whole policy steps, e.g. (0, 2): the PD target applied is the one the
    policy chose k steps earlier."""

    @classmethod
    def paper(cls) -> DomainRandomization:
        """Every property on, with ranges typical of sim-to-real work on ~10–50 kg quadrupeds."""
        return cls(
            observation_noise=1.0,
            friction_loss=(0.0, 0.3),
            damping=(0.0, 0.3),
            kp_scale=(0.8, 1.2),
            kd_scale=(0.8, 1.2),
            foot_offset=0.01,
            foot_radius_scale=(0.9, 1.1),
            ground_friction=(0.4, 1.25),
            latency_steps=(0, 2),
        )

    @property
    def model_level(self) -> bool:
        """Does any property change the ``MjModel`` (so that each env needs its own copy)?"""
        return (
            any(
                getattr(self, n) is not None
                for n in (
                    "friction_loss",
                    "damping",
                    "kp_scale",
                    "kd_scale",
                    "foot_radius_scale",
                    "ground_friction",
                )
            )
            or self.foot_offset > 0
        )

    def validate(self, prefix: str = "LocomotionConfig.randomization") -> DomainRandomization:
        def bad(name: str, msg: str) -> ValueError:
            return ValueError(f"{prefix}.{name}: {msg}")

        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("observation_noise", "foot_offset"):
                if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                        and math.isfinite(v) and v >= 0):  # fmt: skip
                    raise bad(f.name, f"must be a finite number ≥ 0, got {v!r}")
                continue
            if v is None:
                continue
            if (
                not isinstance(v, (tuple, list))
                or len(v) != 2
                or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                    for x in v
                )
            ):
                raise bad(
                    f.name, f"must be a (low, high) pair of finite numbers or None, got {v!r}"
                )
            lo, hi = v
            if lo > hi:
                raise bad(f.name, f"range low > high: ({lo}, {hi})")
            if f.name in ("friction_loss", "damping") and lo < 0:
                raise bad(f.name, f"must be ≥ 0, got ({lo}, {hi})")
            if (
                f.name in ("kp_scale", "kd_scale", "foot_radius_scale", "ground_friction")
                and lo <= 0
            ):
                raise bad(f.name, f"must be > 0, got ({lo}, {hi})")
            if f.name == "latency_steps" and not (
                all(float(x).is_integer() for x in v) and lo >= 0 and hi <= 10
            ):
                raise bad(f.name, f"must be whole policy steps in [0, 10], got ({lo}, {hi})")
        return self


@register_dataclass
@dataclass
class RandomizationState:
    """The values each env currently uses (``[N, ...]`` arrays, nominal where a property is off)."""

    friction_loss: np.ndarray
    damping: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    foot_offset: np.ndarray
    foot_radius: np.ndarray
    ground_friction: np.ndarray
    latency: np.ndarray
    extra: dict = field(default_factory=dict)

    def copy(self) -> RandomizationState:
        return copy.deepcopy(self)


class Randomizer:
    """Samples :class:`RandomizationState` rows and writes them into per-env models.

    Used by :class:`~envs.core.LocomotionCore`; ``models`` is the env's list of ``MjModel``
    (``None`` when no property is model-level: then every env shares the nominal model).
    """

    def __init__(self, cfg: DomainRandomization, core) -> None:
        self.cfg = cfg
        m, N = core.model, core.N
        self.dofs = core.index.qvel_adr
        self.acts = core.index.act_order
        self.feet = np.array([m.geom(g).id for g in core.spec.foot_geom_names])
        self.floor = core.physics.floor
        self.ground = core.physics.ground_geoms
        self.nominal = RandomizationState(
            friction_loss=np.tile(m.dof_frictionloss[self.dofs], (N, 1)),
            damping=np.tile(m.dof_damping[self.dofs], (N, 1)),
            kp=np.tile(core.kp, (N, 1)),
            kd=np.tile(core.kd, (N, 1)),
            foot_offset=np.zeros((N, len(self.feet), 3)),
            foot_radius=np.tile(m.geom_size[self.feet, 0], (N, 1)),
            ground_friction=np.full(N, float(m.geom_friction[self.floor, 0])),
            latency=np.zeros(N, dtype=np.int64),
        )
        self.foot_pos0 = m.geom_pos[self.feet].copy()
        # per-env models: for model-level properties, or for a ground rewritten per env (boxes)
        per_env = cfg.model_level or core.physics.per_env_models
        self.models = [copy.copy(m) for _ in range(N)] if per_env else None

    def sample(self, state: RandomizationState, idx: np.ndarray, rng: np.random.Generator) -> None:
        """Draws new values for the envs ``idx`` (episode start) and applies them."""
        c, n, nom = self.cfg, idx.size, self.nominal
        if n == 0:
            return

        def u(rng_, shape):
            return rng.uniform(rng_[0], rng_[1], shape)

        nj, nf = state.kp.shape[1], state.foot_radius.shape[1]
        if c.friction_loss is not None:
            state.friction_loss[idx] = u(c.friction_loss, (n, nj))
        if c.damping is not None:
            state.damping[idx] = u(c.damping, (n, nj))
        if c.kp_scale is not None:
            state.kp[idx] = nom.kp[idx] * u(c.kp_scale, (n, 1))
        if c.kd_scale is not None:
            state.kd[idx] = nom.kd[idx] * u(c.kd_scale, (n, 1))
        if c.foot_offset > 0:
            state.foot_offset[idx] = rng.uniform(-c.foot_offset, c.foot_offset, (n, nf, 3))
        if c.foot_radius_scale is not None:
            state.foot_radius[idx] = nom.foot_radius[idx] * u(c.foot_radius_scale, (n, nf))
        if c.ground_friction is not None:
            state.ground_friction[idx] = u(c.ground_friction, (n,))
        if c.latency_steps is not None:
            lo, hi = (int(x) for x in c.latency_steps)
            state.latency[idx] = rng.integers(lo, hi + 1, n)
        self.apply(state, idx)

    def apply(self, state: RandomizationState, idx: np.ndarray) -> None:
        """Writes the values of ``idx`` into their models (also after a checkpoint restore)."""
        if self.models is None:
            return
        for i in idx:
            m = self.models[i]
            m.dof_frictionloss[self.dofs] = state.friction_loss[i]
            m.dof_damping[self.dofs] = state.damping[i]
            m.actuator_gainprm[self.acts, 0] = state.kp[i]
            m.actuator_biasprm[self.acts, 1] = -state.kp[i]
            m.actuator_biasprm[self.acts, 2] = -state.kd[i]
            m.geom_pos[self.feet] = self.foot_pos0 + state.foot_offset[i]
            m.geom_size[self.feet, 0] = state.foot_radius[i]
            m.geom_rbound[self.feet] = state.foot_radius[i]  # sphere: bounding radius = radius
            m.geom_friction[self.ground, 0] = state.ground_friction[i]
