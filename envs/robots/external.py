"""Use any MJCF robot: read its limits into a :class:`RobotSpec`, rebuild it for the task.

:func:`spec_from_mjcf` (also ``RobotSpec.from_mjcf``) reads the file with
``mujoco.MjSpec.from_file``, so ``<include>`` files, mesh/texture directories and MJCF
defaults classes are resolved relative to the file, as MuJoCo itself does.

What is read from the file (compiled model, so angles are in rad):

* actuated hinges: hinge joints driven by an actuator directly, or through a fixed tendon
  (e.g. dm_control's quadruped), unless ``joints`` is given;
* joint ranges (``range``), armature, damping, friction loss;
* torque limits per joint, the tightest of: an actuator's ``forcerange`` times its gear, the
  joint's ``actuatorfrcrange``, and ``|gear * gain| * max|ctrlrange|`` of a plain motor;
* PD gains from position-like actuators (``biastype="affine"`` with ``biasprm[1] = -gain``);
* velocity limits: MJCF has no standard field, so the loader looks for
  ``<custom><numeric name="velocity_limit_<joint>"/>`` or ``name="velocity_limit"``;
* the nominal pose from a keyframe named ``home``/``standing``/``stand`` (else the first
  keyframe, else ``qpos0``).

Configuration arguments fill what the file leaves out (``velocity_limits``,
``torque_limits``); gains (``kp``/``kd``) and ``nominal_pose`` given as arguments replace
the file's. Anything still missing raises ``ValueError`` naming the field.

:func:`robot_mjspec_from_source` turns the file into the task's robot: it removes the
file's world geoms and other top-level bodies (``strip_world``), all actuators, sensors and
keyframes, rewrites the actuated joints from the spec; :func:`envs.robots.build_mjcf` then
adds one position actuator per joint, the standard sensors and the floor.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np

from envs.robots._mjcf_io import (
    _GEOM_BOX,
    _HINGE,
    _actuator_info,
    _actuator_joints,
    _config_lookup,
    _fail,
    _find_root,
    _foot_from_geom,
    _foot_geom,
    _model_pd_gains,
    _model_torque_limits,
    _model_velocity_limits,
    _nominal_from_file,
    _subtree,
)
from envs.robots.spec import (
    ExternalSource,
    Leg,
    PerJoint,
    PerJointRange,
    RobotSpec,
    SemanticRange,
)


def spec_from_mjcf(
    path: str | Path,
    *,
    name: str | None = None,
    velocity_limits: PerJoint | None = None,
    torque_limits: PerJoint | None = None,
    kp: PerJoint | None = None,
    kd: PerJoint | None = None,
    nominal_pose: PerJoint | None = None,
    joint_ranges: PerJointRange | None = None,
    joints: Sequence[str] | None = None,
    foot_bodies: Sequence[str] | None = None,
    foot_geoms: Sequence[str] | None = None,
    leg_names: Sequence[str] | None = None,
    root_body: str | None = None,
    nominal_base_height: float | None = None,
    joint_roles: Mapping[str, str] | None = None,
    semantic_ranges: Mapping[str, SemanticRange] | None = None,
    reference_mass: float | None = None,
    strip_world: bool = True,
    keep_equalities: bool = True,
) -> RobotSpec:
    """Describe the robot in an MJCF file as a :class:`RobotSpec` (module docstring).

    Args:
        path: the MJCF file.
        name: robot name (default: the file's model name).
        velocity_limits: rad/s for joints the file gives none (scalar, per-joint sequence,
            or mapping by joint name).
        torque_limits: N m for joints without a limit in the file.
        kp, kd: PD gains; default: the file's position actuators.
        nominal_pose: standing joint angles; default: keyframe / qpos0.
        joint_ranges: ranges for joints the file leaves unlimited (mapping by joint name or
            per-joint sequence).
        joints: the actuated hinges, in order (default: detected, in model order).
        foot_bodies: bodies carrying the feet (default: leaf bodies of the robot).
        foot_geoms: foot geoms (default: per foot body, the farthest colliding geom,
            spheres preferred).
        leg_names: default: foot geom names (else foot body names).
        root_body: the floating base (default: the top-level free body with most hinges).
        nominal_base_height: default: computed so the lowest foot touches z = 0 at the
            nominal pose with the root's orientation from the file.
        joint_roles: optional semantic role per joint name (enables ``semantic_ranges``).
        semantic_ranges: desirable ranges by role (see :class:`SemanticRange`).
        reference_mass: published mass (kg), if known.
        strip_world: remove the file's world geoms and other top-level bodies on build.
        keep_equalities: keep the file's equality constraints on build.
    """
    path = Path(path)
    if not path.is_file():
        raise _fail("path", f"MJCF file not found: {path}")
    model = mujoco.MjSpec.from_file(str(path)).compile()
    root = _find_root(model, root_body)
    bodies = set(_subtree(model, root))

    # ---- actuated hinges -------------------------------------------------------------
    if joints is not None:
        jids = []
        for jn in joints:
            try:
                j = int(model.joint(jn).id)
            except KeyError:
                raise _fail("joints", f"no joint named {jn!r}") from None
            if int(model.jnt_type[j]) != _HINGE:
                raise _fail("joints", f"joint {jn!r} is not a hinge")
            jids.append(j)
    else:
        driven = {j for a in range(model.nu) for j in _actuator_joints(model, a)}
        hinges = [
            j
            for j in range(model.njnt)
            if int(model.jnt_type[j]) == _HINGE and model.jnt_bodyid[j] in bodies
        ]
        jids = [j for j in hinges if j in driven] if driven else hinges
    if not jids:
        raise _fail("joints", "no actuated hinge joints found in the robot")
    names = [model.joint(j).name for j in jids]

    # ---- feet and legs ---------------------------------------------------------------
    if foot_geoms is not None:
        try:
            fgeoms = [int(model.geom(g).id) for g in foot_geoms]
        except KeyError as exc:
            raise _fail("foot_geoms", f"unknown geom {exc}") from None
    else:
        if foot_bodies is None:
            parents = {int(model.body_parentid[b]) for b in bodies}
            fbodies = [b for b in sorted(bodies) if b not in parents]
        else:
            try:
                fbodies = [int(model.body(b).id) for b in foot_bodies]
            except KeyError as exc:
                raise _fail("foot_bodies", f"unknown body {exc}") from None
        fgeoms = [_foot_geom(model, b) for b in fbodies]
    if leg_names is not None and len(leg_names) != len(fgeoms):
        raise _fail("leg_names", f"expected {len(fgeoms)} names, got {len(leg_names)}")

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    root_pos, root_rot = data.xpos[root].copy(), data.xmat[root].reshape(3, 3).copy()
    legs_raw = []
    assigned: set[int] = set()
    for k, g in enumerate(fgeoms):
        chain: list[int] = []
        b = int(model.geom_bodyid[g])
        while b != root and b != 0:
            adr, num = int(model.body_jntadr[b]), int(model.body_jntnum[b])
            chain[:0] = [j for j in range(adr, adr + num) if j in jids]
            b = int(model.body_parentid[b])
        if not chain:
            raise _fail("foot_bodies", f"foot geom {model.geom(g).name!r} has no actuated joint")
        if assigned & set(chain):
            raise _fail("foot_bodies", "two feet share actuated joints (pass foot_bodies)")
        assigned |= set(chain)
        foot = _foot_from_geom(model, g)
        lname = (
            leg_names[k]
            if leg_names is not None
            else (foot.geom or model.body(int(model.geom_bodyid[g])).name)
        )
        if not foot.geom:
            raise _fail("foot_geoms", f"foot geom of leg {lname!r} must be named in the file")
        y = float((root_rot.T @ (data.geom_xpos[g] - root_pos))[1])
        side = 1 if y > 1e-6 else (-1 if y < -1e-6 else 0)
        roles = tuple((joint_roles or {}).get(model.joint(j).name, "") for j in chain)
        # Joint axes in the root frame at qpos0: they map semantic ranges to joint angles.
        axes = tuple(tuple(float(v) for v in root_rot.T @ data.xaxis[j]) for j in chain)
        legs_raw.append((min(chain), lname, side, foot, chain, roles, axes))
    legs_raw.sort(key=lambda item: item[0])  # legs in model order of their first joint
    ordered = [j for _, _, _, _, chain, _, _ in legs_raw for j in chain]
    extra = [j for j in jids if j not in assigned]
    ordered += extra
    names = [model.joint(j).name for j in ordered]

    # ---- per-joint data --------------------------------------------------------------
    cfg_ranges: dict[str, tuple[float, float]] = {}
    if joint_ranges is not None:
        if isinstance(joint_ranges, Mapping):
            cfg_ranges = {k: tuple(v) for k, v in joint_ranges.items()}  # type: ignore[misc]
        else:
            cfg_ranges = dict(zip(names, (tuple(v) for v in joint_ranges)))  # type: ignore[misc]
    ranges = []
    for j, n in zip(ordered, names):
        if n in cfg_ranges:
            ranges.append(cfg_ranges[n])
        elif model.jnt_limited[j]:
            ranges.append(tuple(float(v) for v in model.jnt_range[j]))
        else:
            raise _fail("joint_ranges", f"joint {n!r} has no range in the file; pass joint_ranges=")

    tau_file = _model_torque_limits(model, ordered)
    tau_cfg = _config_lookup(torque_limits, names, "torque_limits")
    missing = [n for j, n in zip(ordered, names) if j not in tau_file and n not in tau_cfg]
    if missing:
        raise _fail(
            "torque_limits", f"no torque limit in the file for {missing}; pass torque_limits="
        )
    taus = [tau_file.get(j, tau_cfg.get(n, 0.0)) for j, n in zip(ordered, names)]

    vel_file = _model_velocity_limits(model, names)
    vel_cfg = _config_lookup(velocity_limits, names, "velocity_limits")
    missing = [n for n in names if n not in vel_file and n not in vel_cfg]
    if missing:
        raise _fail(
            "velocity_limits",
            f"no velocity limit in the file for {missing} (MJCF has no standard field); "
            "pass velocity_limits=",
        )
    vels = [vel_file.get(n, vel_cfg.get(n, 0.0)) for n in names]

    gains = _model_pd_gains(model, ordered)
    kp_cfg = _config_lookup(kp, names, "kp")
    kd_cfg = _config_lookup(kd, names, "kd")
    kps, kds = [], []
    for j, n in zip(ordered, names):
        if n in kp_cfg:
            kps.append(kp_cfg[n])
        elif j in gains:
            kps.append(gains[j][0])
        else:
            raise _fail("kp", f"no position actuator for {n!r} in the file; pass kp=")
        kds.append(kd_cfg[n] if n in kd_cfg else (gains[j][1] + 0.0 if j in gains else 0.0))

    if nominal_pose is not None:
        nom_cfg = _config_lookup(nominal_pose, names, "nominal_pose")
        missing = [n for n in names if n not in nom_cfg]
        if missing:
            raise _fail("nominal_pose", f"no nominal angle for {missing}")
        nominal = np.array([nom_cfg[n] for n in names])
    else:
        nominal = _nominal_from_file(model, ordered)

    dofs = [int(model.jnt_dofadr[j]) for j in ordered]
    nominal_by_joint = dict(zip(ordered, nominal))

    legs = []
    for _, lname, side, foot, chain, roles, axes in legs_raw:
        # A knee's direction follows from how the nominal pose bends it (see spec module).
        knee_direction = 0
        for j, role, axis in zip(chain, roles, axes):
            bend = nominal_by_joint[j] * axis[int(np.argmax(np.abs(axis)))]
            if role == "knee" and bend != 0.0:
                knee_direction = 1 if bend < 0 else -1
        legs.append(
            Leg(
                name=lname,
                side=side,
                foot=foot,
                knee_direction=knee_direction,
                joints=tuple(model.joint(j).name for j in chain),
                joint_roles=roles,
                joint_axes=axes,
            )
        )

    # ---- base height -------------------------------------------------------------------
    if nominal_base_height is None:
        data.qpos[:] = model.qpos0
        for j, q in zip(ordered, nominal):
            data.qpos[model.jnt_qposadr[j]] = q
        mujoco.mj_kinematics(model, data)
        # Lowest point of each foot: sphere radius, or the deepest box corner.
        lowest = np.inf
        for g in fgeoms:
            if int(model.geom_type[g]) == _GEOM_BOX:
                half = model.geom_size[g]
                corners = np.array(np.meshgrid(*[[-h, h] for h in half])).reshape(3, -1)
                z = data.geom_xpos[g][2] + (data.geom_xmat[g].reshape(3, 3) @ corners)[2].min()
            else:
                z = data.geom_xpos[g][2] - model.geom_size[g][0]
            lowest = min(lowest, float(z))
        nominal_base_height = float(data.xpos[root][2]) - lowest

    source = ExternalSource(
        path=str(path.resolve()),
        root_body=model.body(root).name,
        mass=float(model.body_subtreemass[root]),
        actuators=tuple(_actuator_info(model, a) for a in range(model.nu)),
        strip_world=strip_world,
        keep_equalities=keep_equalities,
    )
    return RobotSpec(
        name=name or model.names[: model.names.index(b"\x00")].decode() or path.stem,
        legs=tuple(legs),
        joint_ranges=tuple(ranges),
        velocity_limits=tuple(vels),
        torque_limits=tuple(taus),
        kp=tuple(kps),
        kd=tuple(kds),
        nominal_pose=tuple(float(q) for q in nominal),
        nominal_base_height=nominal_base_height,
        source=source,
        armature=tuple(float(model.dof_armature[d]) for d in dofs),
        damping=tuple(float(model.dof_damping[d]) for d in dofs),
        frictionloss=tuple(float(model.dof_frictionloss[d]) for d in dofs),
        semantic_ranges=dict(semantic_ranges or {}),
        reference_mass=reference_mass,
        trunk_name=model.body(root).name,
        extra_joints=tuple(model.joint(j).name for j in extra),
    )


def robot_mjspec_from_source(spec: RobotSpec) -> mujoco.MjSpec:
    """Load ``spec.source`` and prepare it for :func:`envs.robots.build_mjcf`.

    Removes (when ``strip_world``) world geoms and top-level bodies other than the robot;
    always removes the file's actuators, sensors and keyframes (their layout refers to the
    original model) and, unless ``keep_equalities``, its equality constraints; rewrites the
    actuated joints' range, armature, damping and friction loss from the spec. Excludes,
    contact pairs and equalities that referred to removed elements are removed too.
    """
    src = spec.source
    if src is None:
        raise _fail("source", "not an external robot")
    mj_spec = mujoco.MjSpec.from_file(src.path)
    removed_bodies: set[str] = set()
    removed_geoms: set[str] = set()
    if src.strip_world:
        for body in list(mj_spec.worldbody.bodies):
            if body.name != src.root_body:
                removed_bodies.add(body.name)
                removed_bodies.update(b.name for b in body.find_all(mujoco.mjtObj.mjOBJ_BODY))
                removed_geoms.update(g.name for g in body.find_all(mujoco.mjtObj.mjOBJ_GEOM))
                mj_spec.delete(body)
        for geom in list(mj_spec.worldbody.geoms):
            removed_geoms.add(geom.name)
            mj_spec.delete(geom)
    for element in [*mj_spec.actuators, *mj_spec.sensors, *mj_spec.keys]:
        mj_spec.delete(element)
    for eq in list(mj_spec.equalities):
        if not src.keep_equalities or {eq.name1, eq.name2} & removed_bodies:
            mj_spec.delete(eq)
    for ex in list(mj_spec.excludes):
        if {ex.bodyname1, ex.bodyname2} & removed_bodies:
            mj_spec.delete(ex)
    for pair in list(mj_spec.pairs):
        if {pair.geomname1, pair.geomname2} & removed_geoms:
            mj_spec.delete(pair)
    to_file_units = 180.0 / math.pi if mj_spec.compiler.degree else 1.0
    for name, (lo, hi), arm, damp, fric in zip(
        spec.joint_names,
        spec.joint_ranges,  # type: ignore[arg-type]
        spec.armature,  # type: ignore[arg-type]
        spec.damping,  # type: ignore[arg-type]
        spec.frictionloss,  # type: ignore[arg-type]
    ):
        joint = mj_spec.joint(name)
        # Joint ranges are written in the file's angle unit (the compiler converts them).
        joint.range = [lo * to_file_units, hi * to_file_units]
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.armature = arm
        # MuJoCo 4 stores damping as [linear, polynomial terms...]; only the linear term is
        # part of the spec, the file's higher-order terms are kept.
        damping = np.array(joint.damping, dtype=float)
        damping[0] = damp
        joint.damping = damping
        joint.frictionloss = fric
    return mj_spec
