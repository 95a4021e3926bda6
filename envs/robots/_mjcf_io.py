"""Reading a compiled MuJoCo model: the helpers behind :func:`envs.robots.external.spec_from_mjcf`.

Finding the floating base and its subtree, the actuated joints and what drives them
(:class:`~envs.robots.spec.ActuatorInfo`), torque/velocity limits and PD gains from the
file, the nominal pose from a keyframe, and the feet's contact geoms; plus the lookup of
per-joint configuration values that fill what the file leaves out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from envs.robots.parts import ActuatorInfo, Foot, _is_scalar

_HOME_KEYS = ("home", "standing", "stand")

# MuJoCo's pybind enums compare unreliably with numpy integers (``np.int32(0) in (enum,)``
# is False), so every model-array comparison below goes through plain ints.
_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_TRN_JOINT = int(mujoco.mjtTrn.mjTRN_JOINT)
_TRN_JOINTINPARENT = int(mujoco.mjtTrn.mjTRN_JOINTINPARENT)
_TRN_TENDON = int(mujoco.mjtTrn.mjTRN_TENDON)
_WRAP_JOINT = int(mujoco.mjtWrap.mjWRAP_JOINT)
_GAIN_FIXED = int(mujoco.mjtGain.mjGAIN_FIXED)
_BIAS_NONE = int(mujoco.mjtBias.mjBIAS_NONE)
_BIAS_AFFINE = int(mujoco.mjtBias.mjBIAS_AFFINE)
_GEOM_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_GEOM_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)


def _fail(field_name: str, message: str) -> ValueError:
    return ValueError(f"{field_name}: {message}")


def _enum_name(value: Any) -> str:
    name = getattr(value, "name", str(value))
    return name.split("_", 1)[-1].lower()


def _config_lookup(value: Any, names: Sequence[str], field_name: str) -> dict[str, float]:
    """Config value (scalar / per-joint sequence / mapping by joint name) -> {joint: v}."""
    if value is None:
        return {}
    if _is_scalar(value):
        return {n: float(value) for n in names}
    if isinstance(value, Mapping):
        unknown = set(value) - set(names)
        if unknown:
            raise _fail(field_name, f"unknown joints {sorted(unknown)}; joints are {list(names)}")
        return {k: float(v) for k, v in value.items()}
    vals = [float(v) for v in value]
    if len(vals) != len(names):
        raise _fail(
            field_name, f"expected {len(names)} values (joints {list(names)}), got {len(vals)}"
        )
    return dict(zip(names, vals))


def _subtree(model: mujoco.MjModel, root: int) -> list[int]:
    """Body ids of the subtree rooted at ``root`` (in id order)."""
    out = []
    for b in range(model.nbody):
        a = b
        while a != 0 and a != root:
            a = int(model.body_parentid[a])
        if a == root:
            out.append(b)
    return out


def _find_root(model: mujoco.MjModel, root_body: str | None) -> int:
    if root_body is not None:
        try:
            return int(model.body(root_body).id)
        except KeyError:
            raise _fail("root_body", f"no body named {root_body!r}") from None
    # The floating base with the most hinges below it is the robot (files may contain
    # other free bodies, e.g. dm_control's ball).
    best, best_hinges = -1, 0
    for b in range(1, model.nbody):
        if model.body_parentid[b] != 0:
            continue
        jnt = range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b])
        if not any(int(model.jnt_type[j]) == _FREE for j in jnt):
            continue
        bodies = set(_subtree(model, b))
        hinges = sum(
            1
            for j in range(model.njnt)
            if int(model.jnt_type[j]) == _HINGE and model.jnt_bodyid[j] in bodies
        )
        if hinges > best_hinges:
            best, best_hinges = b, hinges
    if best < 0:
        raise _fail("root_body", "no top-level body with a free joint and hinges found")
    return best


def _actuator_joints(model: mujoco.MjModel, a: int) -> list[int]:
    """Joints moved by actuator ``a`` (directly or through a fixed tendon)."""
    trn = int(model.actuator_trntype[a])
    target = int(model.actuator_trnid[a, 0])
    if trn in (_TRN_JOINT, _TRN_JOINTINPARENT):
        return [target]
    if trn == _TRN_TENDON:
        adr, num = int(model.tendon_adr[target]), int(model.tendon_num[target])
        return [
            int(model.wrap_objid[w])
            for w in range(adr, adr + num)
            if int(model.wrap_type[w]) == _WRAP_JOINT
        ]
    return []


def _actuator_info(model: mujoco.MjModel, a: int) -> ActuatorInfo:
    trn = mujoco.mjtTrn(int(model.actuator_trntype[a]))
    target_id = int(model.actuator_trnid[a, 0])
    obj = {
        mujoco.mjtTrn.mjTRN_JOINT: mujoco.mjtObj.mjOBJ_JOINT,
        mujoco.mjtTrn.mjTRN_JOINTINPARENT: mujoco.mjtObj.mjOBJ_JOINT,
        mujoco.mjtTrn.mjTRN_TENDON: mujoco.mjtObj.mjOBJ_TENDON,
        mujoco.mjtTrn.mjTRN_SITE: mujoco.mjtObj.mjOBJ_SITE,
        mujoco.mjtTrn.mjTRN_BODY: mujoco.mjtObj.mjOBJ_BODY,
    }.get(trn)
    target = (mujoco.mj_id2name(model, obj, target_id) or "") if obj is not None else ""
    ctrl = (
        tuple(float(v) for v in model.actuator_ctrlrange[a])
        if model.actuator_ctrllimited[a]
        else None
    )
    force = (
        tuple(float(v) for v in model.actuator_forcerange[a])
        if model.actuator_forcelimited[a]
        else None
    )
    return ActuatorInfo(
        name=model.actuator(a).name,
        trntype=_enum_name(trn),
        target=target,
        ctrlrange=ctrl,  # type: ignore[arg-type]
        forcerange=force,  # type: ignore[arg-type]
        gear=float(model.actuator_gear[a, 0]),
        gaintype=_enum_name(mujoco.mjtGain(int(model.actuator_gaintype[a]))),
        biastype=_enum_name(mujoco.mjtBias(int(model.actuator_biastype[a]))),
        gainprm0=float(model.actuator_gainprm[a, 0]),
        biasprm=tuple(float(v) for v in model.actuator_biasprm[a, :3]),  # type: ignore[arg-type]
    )


def _model_torque_limits(model: mujoco.MjModel, joints: Sequence[int]) -> dict[int, float]:
    """Tightest torque limit per joint found in the file (joint id -> N m)."""
    limits: dict[int, list[float]] = {j: [] for j in joints}
    for j in joints:
        if model.jnt_actfrclimited[j]:
            limits[j].append(float(np.max(np.abs(model.jnt_actfrcrange[j]))))
    for a in range(model.nu):
        if int(model.actuator_trntype[a]) not in (_TRN_JOINT, _TRN_JOINTINPARENT):
            continue  # a tendon actuator's force is shared among joints: no per-joint limit
        j = int(model.actuator_trnid[a, 0])
        if j not in limits:
            continue
        gear = abs(float(model.actuator_gear[a, 0]))
        if model.actuator_forcelimited[a]:
            limits[j].append(gear * float(np.max(np.abs(model.actuator_forcerange[a]))))
        elif (
            int(model.actuator_biastype[a]) == _BIAS_NONE
            and int(model.actuator_gaintype[a]) == _GAIN_FIXED
            and model.actuator_ctrllimited[a]
        ):
            # Plain motor: force = gain * ctrl, so the control range bounds the torque.
            gain = abs(float(model.actuator_gainprm[a, 0]))
            limits[j].append(gear * gain * float(np.max(np.abs(model.actuator_ctrlrange[a]))))
    return {j: min(v) for j, v in limits.items() if v}


def _model_pd_gains(model: mujoco.MjModel, joints: Sequence[int]) -> dict[int, tuple[float, float]]:
    """(kp, kd) in joint space from position-like actuators acting on one joint."""
    out: dict[int, tuple[float, float]] = {}
    for a in range(model.nu):
        if int(model.actuator_trntype[a]) != _TRN_JOINT:
            continue
        j = int(model.actuator_trnid[a, 0])
        if j not in joints:
            continue
        gain = float(model.actuator_gainprm[a, 0])
        bias = model.actuator_biasprm[a]
        if (
            int(model.actuator_gaintype[a]) == _GAIN_FIXED
            and int(model.actuator_biastype[a]) == _BIAS_AFFINE
            and gain > 0
            and math.isclose(float(bias[1]), -gain, rel_tol=1e-9)
        ):
            g2 = float(model.actuator_gear[a, 0]) ** 2  # length = gear*q, torque = gear*force
            out[j] = (g2 * gain, -g2 * float(bias[2]))
    return out


def _model_velocity_limits(model: mujoco.MjModel, names: Sequence[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    numerics = {model.numeric(i).name: model.numeric(i).data for i in range(model.nnumeric)}
    for n in names:
        data = numerics.get(f"velocity_limit_{n}", numerics.get("velocity_limit"))
        if data is not None and len(data) >= 1:
            out[n] = float(data[0])
    return out


def _nominal_from_file(model: mujoco.MjModel, joints: Sequence[int]) -> np.ndarray:
    names = [model.key(k).name for k in range(model.nkey)]
    qpos = model.qpos0
    for key in _HOME_KEYS:
        if key in names:
            qpos = model.key(key).qpos
            break
    else:
        if model.nkey:
            qpos = model.key(0).qpos
    return np.array([qpos[model.jnt_qposadr[j]] for j in joints], dtype=float)


def _foot_geom(model: mujoco.MjModel, body: int) -> int:
    """The colliding geom of ``body`` farthest from its origin (spheres preferred)."""
    cands = [
        g
        for g in range(
            model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body]
        )
        if model.geom_contype[g] or model.geom_conaffinity[g]
    ]
    if not cands:
        raise _fail("foot_geoms", f"body {model.body(body).name!r} has no colliding geom")
    spheres = [g for g in cands if int(model.geom_type[g]) == _GEOM_SPHERE]
    pool = spheres or cands
    return max(pool, key=lambda g: float(np.linalg.norm(model.geom_pos[g])))


def _foot_from_geom(model: mujoco.MjModel, g: int) -> Foot:
    size = model.geom_size[g]
    if int(model.geom_type[g]) == _GEOM_BOX:
        shape, dims = "box", tuple(float(s) for s in size)
    else:
        # spheres (and, approximately, capsule/cylinder ends): the first size is the radius
        shape, dims = "sphere", (float(size[0]),)
    return Foot(
        shape,  # type: ignore[arg-type]
        dims,
        tuple(float(v) for v in model.geom_pos[g]),  # type: ignore[arg-type]
        float(model.geom_friction[g, 0]) or 1.0,
        body=model.body(int(model.geom_bodyid[g])).name,
        geom=model.geom(g).name,
    )
