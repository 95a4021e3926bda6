"""Robot descriptions as validated, immutable data.

A :class:`RobotSpec` holds everything the legged task needs to know about a robot:

* the kinematic tree (trunk + one chain of hinge-jointed links per leg) with masses,
  inertias and primitive collision geometry (built-in robots), **or** a pointer to an
  external MJCF file (:class:`ExternalSource`, see :func:`envs.robots.spec_from_mjcf`);
* per-joint hardware data: ranges, velocity limits, torque limits, armature, damping,
  friction loss;
* the low-level controller: PD gains ``kp``/``kd`` and the nominal (standing) pose;
* task-level data: nominal base height, feet, and the *semantic* joint-position ranges used
  by the joint-position constraint ``c_jp`` (the paper sets them "semantically the same for
  all quadruped robots").

Conventions (built-in robots)
-----------------------------
* Trunk frame: x forward, y left, z up. At ``q = 0`` every link frame is aligned with the
  trunk frame; ``Link.pos`` is the link origin (= joint anchor) in its parent's frame.
* All joint axes are +x (roll/abduction), +y (pitch) or +z (yaw), identical on every leg,
  as on Unitree and ANYmal hardware. Mirrored legs therefore get mirrored joint *angles*
  (see :func:`mirror_factor`), not mirrored axes.
* A positive rotation about +y swings a downward-pointing link backwards (-x). Hence a knee
  that points backwards (Unitree, front legs of ANYmal) bends with a *negative* angle:
  ``knee_direction = +1`` <=> bent knee angle < 0; ``knee_direction = -1`` (hind legs of
  ANYmal's "X" configuration, human-like biped knees) <=> bent knee angle > 0.

Per-joint fields accept a scalar (broadcast), a sequence in :attr:`RobotSpec.joint_names`
order, or a mapping keyed by joint name or joint role (e.g. ``{"knee": 40.0}``); they are
normalised to tuples in ``__post_init__``, so ``dataclasses.replace(spec, kp=50.0)`` is the
way to change a robot by configuration.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

# The parts live in :mod:`envs.robots.parts`; they are re-exported here so that
# ``from envs.robots.spec import Geom`` (etc.) keeps working.
from envs.robots.parts import (  # noqa: F401  (re-exports)
    BIPED_SEMANTIC_RANGES,
    KNEE_ROLES,
    PITCH_ROLES,
    QUADRUPED_SEMANTIC_RANGES,
    ROLL_ROLES,
    YAW_ROLES,
    ActuatorInfo,
    Body,
    ExternalSource,
    Foot,
    FootShape,
    Geom,
    GeomShape,
    Leg,
    Link,
    PerJoint,
    PerJointRange,
    SemanticRange,
    Vec3,
    _fail,
    _is_scalar,
    _normalise_per_joint,
    _normalise_ranges,
    _positive,
    _rotation,
    _vec,
    mirror_factor,
)

# --------------------------------------------------------------------------------------
# RobotSpec
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotSpec:
    """A legged robot for the locomotion task (see the module docstring for conventions).

    Attributes:
        name: robot name.
        legs: legs in a fixed order (quadrupeds: FL, FR, RL, RR; bipeds: L, R).
        joint_ranges: hardware joint ranges (rad), one ``(low, high)`` per joint.
        velocity_limits: joint velocity limits (rad/s), used by ``c_jv``.
        torque_limits: joint torque limits (N m): actuator ``forcerange`` and ``c_jt``.
        kp: PD stiffness (N m/rad) of the position actuators.
        kd: PD damping (N m s/rad) of the position actuators (D target 0).
        nominal_pose: standing joint angles (rad), also the action offset q_nominal.
        nominal_base_height: trunk-origin height (m) over flat ground at the nominal pose.
        trunk: trunk mass/geometry (built-in robots; ``None`` for external ones).
        source: the external MJCF (``None`` for built-in robots). Exactly one of ``trunk``
            and ``source`` is set.
        armature: reflected rotor inertia per joint (kg m^2).
        damping: passive joint damping (N m s/rad), in addition to ``kd``.
        frictionloss: joint dry friction (N m).
        semantic_ranges: desirable ranges by joint role for ``c_jp``; joints whose role is
            not listed use their hardware range.
        reference_mass: published total mass (kg) this model is meant to match, if any.
        exclude_pairs: extra body pairs excluded from collision (MuJoCo already excludes
            parent-child pairs).
        trunk_name: name of the floating base body.
        extra_joints: actuated joints that belong to no leg (external robots only).
    """

    name: str
    legs: tuple[Leg, ...]
    joint_ranges: PerJointRange
    velocity_limits: PerJoint
    torque_limits: PerJoint
    kp: PerJoint
    kd: PerJoint
    nominal_pose: PerJoint
    nominal_base_height: float
    trunk: Body | None = None
    source: ExternalSource | None = None
    armature: PerJoint = 0.0
    damping: PerJoint = 0.0
    frictionloss: PerJoint = 0.0
    semantic_ranges: Mapping[str, SemanticRange] = field(default_factory=dict)
    reference_mass: float | None = None
    exclude_pairs: tuple[tuple[str, str], ...] = ()
    trunk_name: str = "trunk"
    extra_joints: tuple[str, ...] = ()

    # ---- validation -------------------------------------------------------------------

    def __post_init__(self) -> None:
        if not self.name:
            raise _fail("name", "must be non-empty")
        legs = tuple(self.legs)
        if not legs:
            raise _fail("legs", "a robot needs at least one leg")
        object.__setattr__(self, "legs", legs)
        leg_names = [leg.name for leg in legs]
        if len(set(leg_names)) != len(leg_names):
            raise _fail("legs", f"duplicate leg names {leg_names}")
        if (self.trunk is None) == (self.source is None):
            raise _fail("trunk", "exactly one of trunk (built-in) and source (external) is set")
        if self.source is None and any(not leg.links for leg in legs):
            raise _fail("legs", "built-in robots need a kinematic chain (links) for every leg")
        object.__setattr__(self, "extra_joints", tuple(self.extra_joints))
        names = self.joint_names
        if len(set(names)) != len(names):
            raise _fail("joint_names", f"duplicate joint names {list(names)}")
        roles = self.joint_roles

        ranges = _normalise_ranges(self.joint_ranges, names, roles, "joint_ranges")
        object.__setattr__(self, "joint_ranges", ranges)
        for fname in ("velocity_limits", "torque_limits"):
            vals = _normalise_per_joint(getattr(self, fname), names, roles, fname)
            for name, v in zip(names, vals):
                if not (math.isfinite(v) and v > 0):
                    raise _fail(f"{fname}[{name}]", f"must be positive and finite, got {v}")
            object.__setattr__(self, fname, vals)
        for fname in ("kp", "kd", "armature", "damping", "frictionloss"):
            vals = _normalise_per_joint(getattr(self, fname), names, roles, fname)
            for name, v in zip(names, vals):
                if not (math.isfinite(v) and v >= 0):
                    raise _fail(f"{fname}[{name}]", f"must be >= 0 and finite, got {v}")
            object.__setattr__(self, fname, vals)
        if not any(v > 0 for v in self.kp):  # type: ignore[union-attr]
            raise _fail("kp", "all PD stiffnesses are zero")
        nominal = _normalise_per_joint(self.nominal_pose, names, roles, "nominal_pose")
        for name, q, (lo, hi) in zip(names, nominal, ranges):
            if not lo <= q <= hi:
                raise _fail(f"nominal_pose[{name}]", f"{q} outside joint range ({lo}, {hi})")
        object.__setattr__(self, "nominal_pose", nominal)
        object.__setattr__(
            self, "nominal_base_height", _positive(self.nominal_base_height, "nominal_base_height")
        )
        if self.reference_mass is not None:
            object.__setattr__(
                self, "reference_mass", _positive(self.reference_mass, "reference_mass")
            )
        sem = dict(self.semantic_ranges)
        for role, rng in sem.items():
            if not isinstance(rng, SemanticRange):
                sem[role] = SemanticRange(*rng)
        object.__setattr__(self, "semantic_ranges", sem)
        object.__setattr__(
            self, "exclude_pairs", tuple((str(a), str(b)) for a, b in self.exclude_pairs)
        )
        self._check_knees()
        self.semantic_joint_ranges()  # raises if a semantic range misses the hardware range

    def _check_knees(self) -> None:
        """The nominal knee angle must bend the knee the way ``knee_direction`` says."""
        signs = self.semantic_signs()
        q = self.nominal_pose
        i = 0
        for li, leg in enumerate(self.legs):
            for role in leg.joint_roles:
                if role in KNEE_ROLES and leg.knee_direction != 0 and signs[i] * q[i] <= 0:  # type: ignore[index]
                    raise _fail(
                        f"legs[{li}].knee_direction",
                        f"leg {leg.name}: knee_direction={leg.knee_direction} but nominal knee "
                        f"angle {q[i]:+.3f} bends it the other way",  # type: ignore[index]
                    )
                i += 1

    # ---- names and sizes ----------------------------------------------------------------

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Actuated joint names, leg-major (also the actuator names and ``ctrl`` order)."""
        return tuple(j for leg in self.legs for j in leg.joints) + self.extra_joints

    @property
    def joint_roles(self) -> tuple[str, ...]:
        """Semantic role of each joint (``""`` where unknown)."""
        return tuple(r for leg in self.legs for r in leg.joint_roles) + ("",) * len(
            self.extra_joints
        )

    @property
    def actuator_names(self) -> tuple[str, ...]:
        """Position-actuator names (equal to the joint names)."""
        return self.joint_names

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_legs(self) -> int:
        return len(self.legs)

    @property
    def is_biped(self) -> bool:
        return self.n_legs == 2

    @property
    def is_external(self) -> bool:
        return self.source is not None

    @property
    def leg_names(self) -> tuple[str, ...]:
        return tuple(leg.name for leg in self.legs)

    @property
    def foot_body_names(self) -> tuple[str, ...]:
        return tuple(leg.foot.body for leg in self.legs)

    @property
    def foot_geom_names(self) -> tuple[str, ...]:
        return tuple(leg.foot.geom for leg in self.legs)

    @property
    def foot_radius(self) -> float:
        """Largest foot radius (sphere radius / half sole thickness) over the legs."""
        return max(leg.foot.radius for leg in self.legs)

    @property
    def leg_joint_indices(self) -> tuple[tuple[int, ...], ...]:
        """Indices into :attr:`joint_names` of each leg's joints."""
        out, i = [], 0
        for leg in self.legs:
            out.append(tuple(range(i, i + len(leg.joints))))
            i += len(leg.joints)
        return tuple(out)

    @property
    def total_mass(self) -> float:
        """Total mass in kg (sum of the bodies, or the external file's robot mass)."""
        if self.source is not None:
            return self.source.mass
        assert self.trunk is not None
        return self.trunk.mass + sum(lk.body.mass for leg in self.legs for lk in leg.links)

    # ---- semantic joint ranges -------------------------------------------------------------

    def semantic_signs(self) -> tuple[float, ...]:
        """Per joint, +1/-1 mapping the joint angle to its role's semantic direction
        (0 for joints without a known role or axis). The axis' dominant component decides
        (trunk frame at q = 0)."""
        signs: list[float] = []
        for leg in self.legs:
            side = leg.side if leg.side != 0 else 1
            axes: list[Sequence[float] | None] = (
                list(leg.joint_axes) if leg.joint_axes else [None] * len(leg.joints)
            )
            for role, axis in zip(leg.joint_roles, axes):
                if axis is None or not role:
                    signs.append(0.0)
                elif role in ROLL_ROLES:
                    signs.append(side * math.copysign(1.0, axis[0]))
                elif role in YAW_ROLES:
                    signs.append(side * math.copysign(1.0, axis[2]))
                elif role in PITCH_ROLES:
                    signs.append(-math.copysign(1.0, axis[1]))
                elif role in KNEE_ROLES:
                    kd = leg.knee_direction if leg.knee_direction != 0 else 1
                    signs.append(-kd * math.copysign(1.0, axis[1]))
                else:
                    signs.append(0.0)
        signs.extend([0.0] * len(self.extra_joints))
        return tuple(signs)

    def semantic_joint_ranges(self) -> tuple[tuple[float, float], ...]:
        """Desirable joint ranges (rad) for the joint-position constraint ``c_jp``.

        Each joint whose role has a :class:`SemanticRange` gets that range mapped to joint
        angles and intersected with the hardware range; other joints get the hardware range.
        """
        out = []
        signs = self.semantic_signs()
        for name, role, sign, q0, (lo, hi) in zip(
            self.joint_names,
            self.joint_roles,
            signs,
            self.nominal_pose,  # type: ignore[arg-type]
            self.joint_ranges,  # type: ignore[arg-type]
        ):
            rng = self.semantic_ranges.get(role) if role else None
            if rng is None or sign == 0.0:
                out.append((lo, hi))
                continue
            base = q0 if rng.relative else 0.0
            a, b = sorted((base + sign * rng.low, base + sign * rng.high))
            a, b = max(a, lo), min(b, hi)
            if a >= b:
                raise _fail(
                    f"semantic_ranges[{role}]",
                    f"joint {name}: semantic range misses the hardware range ({lo}, {hi})",
                )
            out.append((a, b))
        return tuple(out)

    # ---- kinematics (built-in robots) -------------------------------------------------

    def forward_kinematics(self, q: Sequence[float] | None = None) -> dict[str, np.ndarray]:
        """Positions in the trunk frame of every link origin and foot-geom centre.

        Args:
            q: joint angles in :attr:`joint_names` order (default: the nominal pose).

        Returns:
            ``{body_name: xyz, ..., foot_geom_name: xyz}``.
        """
        if self.source is not None:
            raise NotImplementedError(
                "forward_kinematics needs the built-in kinematic chain; use MuJoCo "
                "(envs.robots.build_model) for external robots"
            )
        qv = np.asarray(self.nominal_pose if q is None else q, dtype=float)
        if qv.shape != (self.n_joints,):
            raise _fail("q", f"expected {self.n_joints} joint angles, got shape {qv.shape}")
        out: dict[str, np.ndarray] = {}
        i = 0
        for leg in self.legs:
            rot, pos = np.eye(3), np.zeros(3)
            for lk in leg.links:
                pos = pos + rot @ np.asarray(lk.pos)
                rot = rot @ _rotation(lk.axis, float(qv[i]))
                out[lk.name] = pos
                i += 1
            out[leg.foot.geom] = pos + rot @ np.asarray(leg.foot.pos)
        return out

    def standing_height(self, q: Sequence[float] | None = None) -> float:
        """Trunk-origin height at which the lowest foot just touches flat ground."""
        fk = self.forward_kinematics(q)
        return float(-min(fk[leg.foot.geom][2] - leg.foot.radius for leg in self.legs))
