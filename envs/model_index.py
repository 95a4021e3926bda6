"""Where a compiled robot model keeps what the task reads: joint addresses in ``qpos`` / ``qvel``,
actuators in the spec's joint order, and the named sensors' slices of ``sensordata`` — computed
once from the ``MjModel`` (``LocomotionCore.index``), so the task implementations, domain
randomisation and tests read named, public fields instead of counting."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs.robots import RobotSpec, foot_sensor_names, sensor_slices

__all__ = ["ModelIndex"]


@dataclass(frozen=True)
class ModelIndex:
    """Addresses in one compiled model (every per-env copy shares them)."""

    qpos_adr: np.ndarray
    """``qpos`` address of each joint, in the spec's joint order [nj]."""
    qvel_adr: np.ndarray
    """``qvel`` (dof) address of each joint [nj]."""
    act_order: np.ndarray
    """Actuator id of each joint [nj]."""
    ctrl_low: np.ndarray
    """Lower control limit per joint (−inf where unlimited) [nj]."""
    ctrl_high: np.ndarray
    """Upper control limit per joint (+inf where unlimited) [nj]."""
    trunk_quat: slice
    """``sensordata`` slice of the trunk's orientation quaternion (world frame)."""
    trunk_gyro: slice
    """… of the trunk's angular velocity (body frame)."""
    trunk_linvel: slice
    """… of the trunk's linear velocity (body frame)."""
    trunk_pos: slice
    """… of the trunk's position (world frame)."""
    foot_pos: np.ndarray
    """``sensordata`` indices of each foot's position (world) [nl, 3]."""
    foot_vel: np.ndarray
    """… of each foot's linear velocity (world) [nl, 3]."""
    foot_touch: np.ndarray
    """… of each foot's touch sensor [nl]."""
    contact: np.ndarray
    """… of each watched geom's contact sensor [n_geoms]."""
    contact_bodies: tuple[str, ...]
    """Bodies whose geoms are watched for contact (first-seen order)."""
    contact_body_index: np.ndarray
    """Body (index into ``contact_bodies``) of each watched geom [n_geoms]."""
    geom_to_body: np.ndarray
    """Geom → body incidence [n_geoms, n_bodies]: "any geom of the body in contact" is one
    matrix product."""

    @classmethod
    def build(cls, m: mujoco.MjModel, spec: RobotSpec, contact_geoms: list[str]) -> ModelIndex:
        act_order = np.array([m.actuator(a).id for a in spec.actuator_names])
        ctrl_range = m.actuator_ctrlrange[act_order]
        limited = m.actuator_ctrllimited[act_order].astype(bool)
        s = sensor_slices(m)
        feet = [foot_sensor_names(leg) for leg in spec.leg_names]
        rows = lambda key: np.stack([np.arange(s[f[key]].start, s[f[key]].stop) for f in feet])  # noqa: E731
        bodies = [m.body(int(m.geom_bodyid[m.geom(g).id])).name for g in contact_geoms]
        contact_bodies = tuple(dict.fromkeys(bodies))
        body_index = np.array([contact_bodies.index(b) for b in bodies], dtype=int)
        geom_to_body = np.zeros((len(bodies), len(contact_bodies)))
        geom_to_body[np.arange(len(bodies)), body_index] = 1.0
        return cls(
            qpos_adr=np.array([m.jnt_qposadr[m.joint(j).id] for j in spec.joint_names]),
            qvel_adr=np.array([m.jnt_dofadr[m.joint(j).id] for j in spec.joint_names]),
            act_order=act_order,
            ctrl_low=np.where(limited, ctrl_range[:, 0], -np.inf),
            ctrl_high=np.where(limited, ctrl_range[:, 1], np.inf),
            trunk_quat=s["trunk_quat"],
            trunk_gyro=s["trunk_gyro"],
            trunk_linvel=s["trunk_linvel"],
            trunk_pos=s["trunk_pos"],
            foot_pos=rows("pos"),
            foot_vel=rows("vel"),
            foot_touch=np.array([s[f["touch"]].start for f in feet]),
            contact=np.array([s[f"contact_{g}"].start for g in contact_geoms], dtype=int),
            contact_bodies=contact_bodies,
            contact_body_index=body_index,
            geom_to_body=geom_to_body,
        )
