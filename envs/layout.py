"""The declared layout of the teacher's observation o_t and privileged state p_t.

One list of named blocks per vector, each with its width and how the sagittal reflection
(y → −y) acts on it. The env builds o_t / p_t by concatenating its blocks in this order
(:meth:`TaskLayout.concat` checks every width), the symmetry constraint's mirror maps walk the
same list (``envs.constraints.mirror_functions``), and anything that needs a block's position
(analysis, a student reading part of p_t) asks :meth:`TaskLayout.slices` instead of counting.

Mirror kinds: ``none`` (unchanged), ``command`` (v_x, −v_y, −ω_z), ``gravity`` and ``linear`` (a
polar vector: −y), ``angular`` (a pseudo-vector: −x, −z), ``joints`` (per joint: partner joint,
signed), ``legs`` (per leg: partner leg), ``bodies`` (per contact body: partner body),
``scan`` (per leg and scan point: partner leg, point angle θ → −θ).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from envs.robots import add_contact_sensors, build_mjcf, get_robot

if TYPE_CHECKING:
    from envs.config import LocomotionConfig

__all__ = ["Block", "TaskLayout", "history_steps", "task_layout"]

MIRROR_KINDS = ("none", "command", "gravity", "linear", "angular", "joints", "legs", "bodies",
                "scan")  # fmt: skip


@dataclass(frozen=True)
class Block:
    """A named run of entries of o_t or p_t."""

    name: str
    width: int
    mirror: str

    def __post_init__(self) -> None:
        if self.mirror not in MIRROR_KINDS:
            raise ValueError(f"Block {self.name!r}: mirror must be one of {MIRROR_KINDS}")


def history_steps(policy_dt: float) -> tuple[int, ...]:
    """Past policy steps whose joint errors and velocities o_t carries. Paper: −0.02/−0.04/−0.06 s
    (at 100 Hz); at other rates the nearest whole policy steps, at least one step apart."""
    k = max(1, round(0.02 / policy_dt))
    return (k, 2 * k, 3 * k)


@dataclass(frozen=True)
class TaskLayout:
    """o_t and p_t as ordered blocks (see the module docstring).

    Example:
        >>> layout = TaskLayout.build(n_joints=12, n_legs=4, contact_bodies=("trunk",),
        ...                           scan_points=8, policy_dt=0.02)
        >>> layout.obs_dim, layout.priv_dim, layout.n_joints
        (137, 50, 12)
        >>> layout.slices("observation")["joint_pos"]
        slice(9, 21, None)
    """

    observation: tuple[Block, ...]
    privileged: tuple[Block, ...]
    history: tuple[int, ...]
    scan_points: int
    n_joints: int
    n_legs: int
    contact_bodies: tuple[str, ...]
    """Bodies watched for contact (p_t's ``body_contact`` entries, in this order)."""

    @classmethod
    def build(
        cls,
        n_joints: int,
        n_legs: int,
        contact_bodies: tuple[str, ...] | list[str],
        scan_points: int,
        policy_dt: float,
    ) -> TaskLayout:
        nj, nl = n_joints, n_legs
        hist = history_steps(policy_dt)
        obs = [
            Block("command", 3, "command"),
            Block("gravity", 3, "gravity"),
            Block("angular_velocity", 3, "angular"),
            Block("joint_pos", nj, "joints"),
            Block("joint_vel", nj, "joints"),
        ]
        for k in hist:  # err_hist rows: [q_des − q, q̇] at t − k
            obs += [
                Block(f"joint_error_t-{k}", nj, "joints"),
                Block(f"joint_vel_t-{k}", nj, "joints"),
            ]
        obs += [
            Block("action_t-1", nj, "joints"),
            Block("action_t-2", nj, "joints"),
            Block("phase_cos", nl, "legs"),
            Block("phase_sin", nl, "legs"),
        ]
        priv = [
            Block("ground_friction", 1, "none"),
            Block("base_height", 1, "none"),
            Block("base_linear_velocity", 3, "linear"),
            Block("body_contact", len(contact_bodies), "bodies"),
            Block("foot_impulse", nl, "legs"),
            Block("air_time", nl, "legs"),
            Block("foot_clearance", nl, "legs"),
            Block("height_scan", nl * scan_points, "scan"),
        ]
        return cls(tuple(obs), tuple(priv), hist, scan_points, nj, nl, tuple(contact_bodies))

    def blocks(self, which: str) -> tuple[Block, ...]:
        if which not in ("observation", "privileged"):
            raise ValueError(
                f"TaskLayout: which must be 'observation' or 'privileged', got {which!r}"
            )
        return self.observation if which == "observation" else self.privileged

    @property
    def obs_dim(self) -> int:
        return sum(b.width for b in self.observation)

    @property
    def priv_dim(self) -> int:
        return sum(b.width for b in self.privileged)

    def slices(self, which: str) -> dict[str, slice]:
        """Block name → its slice of the vector."""
        out, i = {}, 0
        for b in self.blocks(which):
            out[b.name] = slice(i, i + b.width)
            i += b.width
        return out

    def concat(self, which: str, parts: dict[str, np.ndarray]) -> np.ndarray:
        """The vector from its blocks ``parts[name] [n, width]``, in layout order."""
        blocks = self.blocks(which)
        if set(parts) != {b.name for b in blocks}:
            raise KeyError(
                f"TaskLayout.concat({which!r}): got blocks {sorted(parts)}, the layout has "
                f"{[b.name for b in blocks]}"
            )
        for b in blocks:
            if parts[b.name].shape[-1] != b.width:
                raise ValueError(
                    f"TaskLayout.concat({which!r}): block {b.name!r} has width "
                    f"{parts[b.name].shape[-1]}, the layout says {b.width}"
                )
        return np.concatenate([parts[b.name] for b in blocks], -1)


def task_layout(config: LocomotionConfig) -> TaskLayout:
    """The layout of the task ``config`` describes, read from the robot's ``MjSpec`` without
    compiling it — what a network's input width or the mirror maps need before (or without) an
    env. The env's own ``core.layout`` is the same object's twin, built from the compiled model."""
    spec = get_robot(config.robot)
    mj_spec = build_mjcf(spec, timestep=config.sim_dt, floor=True, **config.solver)
    watched = add_contact_sensors(mj_spec, set(spec.foot_geom_names))
    bodies = tuple(dict.fromkeys(mj_spec.geom(g).parent.name for g in watched))
    return TaskLayout.build(
        spec.n_joints, spec.n_legs, bodies, config.height_scan_points, config.policy_dt
    )
