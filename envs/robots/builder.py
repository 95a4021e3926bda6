"""RobotSpec -> ``mujoco.MjSpec``: the simulation model of the locomotion task.

What :func:`build_mjcf` produces (built-in and external robots alike):

* a floating trunk (free joint ``"root"``) and one hinge per actuated joint, with ranges,
  armature, passive damping and friction loss from the spec;
* one **position actuator** per joint, named like the joint, implementing the PD law inside
  MuJoCo: ``gainprm=[kp]``, ``biasprm=[0, -kp, -kd]``, so ``tau = kp (ctrl - q) - kd qdot``
  with ``ctrl = q_des`` (D target 0), clipped to ``forcerange = ±torque_limit``
  (``forcelimited``); ``ctrlrange`` is the joint range;
* foot geoms named ``spec.foot_geom_names``;
* sensors (see :data:`TRUNK_SENSORS` and :func:`foot_sensor_names`): trunk position,
  orientation quaternion, local angular velocity (gyro), local linear velocity
  (velocimeter) and linear acceleration at site ``"trunk_imu"``; per foot its world
  position and world linear velocity (for the contact-velocity / clearance constraints) and
  a touch sensor (normal contact force summed over a site slightly larger than the foot);
* collision filtering: every robot geom collides with the floor and with every robot geom
  of a *non-adjacent* body (MuJoCo's parent-child filter, plus ``spec.exclude_pairs``), so
  self-collision between e.g. two legs or a shank and the trunk is detected;
* a ``"home"`` keyframe (nominal pose at the nominal base height, ``ctrl = q_nominal``);
* a flat floor from :func:`add_floor` (the terrain module replaces this one function).

Solver defaults: the ``implicitfast`` integrator treats the actuators' velocity term
``-kd qdot`` implicitly, which keeps stiff-damped PD loops on light links stable at 5 ms.
Contacts use an elliptic friction cone with ``impratio=100`` (as the MuJoCo Menagerie
ANYmal B model does): with MuJoCo's default soft pyramidal friction, feet loaded sideways by a
standing robot creep outwards (measured for the built-in ANYmal C holding its nominal pose:
feet drift 41 mm in 9 s and the trunk ends 7 cm low), while the elliptic/impratio setting
cuts the drift to 0.5 mm (trunk 1.1 cm low, the PD sag) at no measurable cost per step.
"""

from __future__ import annotations

from typing import Literal

import mujoco
import numpy as np

from envs.robots.external import robot_mjspec_from_source
from envs.robots.spec import Body, Geom, RobotSpec

Integrator = Literal["euler", "implicit", "implicitfast", "rk4"]
Cone = Literal["pyramidal", "elliptic"]

_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
_GEOM_TYPES = {
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}

#: Name of the free joint of the trunk.
ROOT_JOINT = "root"
#: Name of the trunk's IMU site (at the trunk origin).
TRUNK_SITE = "trunk_imu"
#: Name of the floor geom created by :func:`add_floor`.
FLOOR_GEOM = "floor"
#: Trunk sensors: name -> (MuJoCo sensor type, dimension).
TRUNK_SENSORS: dict[str, tuple[mujoco.mjtSensor, int]] = {
    "trunk_pos": (mujoco.mjtSensor.mjSENS_FRAMEPOS, 3),
    "trunk_quat": (mujoco.mjtSensor.mjSENS_FRAMEQUAT, 4),
    "trunk_gyro": (mujoco.mjtSensor.mjSENS_GYRO, 3),
    "trunk_linvel": (mujoco.mjtSensor.mjSENS_VELOCIMETER, 3),
    "trunk_acc": (mujoco.mjtSensor.mjSENS_ACCELEROMETER, 3),
}
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
# Extra size of the touch-sensor site around a foot: the contact point lies inside the
# penetration region, so a slightly inflated foot volume always contains it.
_TOUCH_MARGIN = 0.005


def foot_sensor_names(leg: str) -> dict[str, str]:
    """Sensor names of one leg's foot: ``{"pos": ..., "vel": ..., "touch": ...}``."""
    return {"pos": f"{leg}_foot_pos", "vel": f"{leg}_foot_vel", "touch": f"{leg}_foot_touch"}


def foot_site_name(leg: str) -> str:
    """Name of the site used by a foot's sensors."""
    return f"{leg}_foot_site"


def add_floor(
    mj_spec: mujoco.MjSpec,
    *,
    size: tuple[float, float] = (50.0, 50.0),
    friction: float = 1.0,
    name: str = FLOOR_GEOM,
) -> mujoco.MjsGeom:
    """Add a flat ground plane (and a light) to the world.

    This is the single place where terrain is created; the terrain module replaces it with a
    height field.

    Args:
        mj_spec: the model being built.
        size: plane half-extents in x and y (m).
        friction: sliding friction coefficient (the feet carry their own; MuJoCo uses the
            maximum of the two geoms).
        name: geom name.
    """
    add_scene_visuals(mj_spec)
    floor = mj_spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[size[0], size[1], 0.1],
        friction=[friction, 0.005, 0.0001],
        condim=3,
        rgba=[1.0, 1.0, 1.0, 1.0],
        material=GROUND_MATERIAL,
    )
    floor.contype = 1
    floor.conaffinity = 1
    return floor


#: Material of the ground (a checker with squares of about 0.2 m: speed is readable in a video).
GROUND_MATERIAL = "ground"


def add_scene_visuals(mj_spec: mujoco.MjSpec) -> None:
    """What a rendered frame needs and physics ignores (idempotent): a sky gradient, the ground
    material, a soft sun without shadows plus a shadow-casting spotlight that follows the robot
    (a world-spanning shadow map aliases into dark triangles on the far ground), and a near
    clipping plane that keeps depth precision. The textures are small (≈ 0.12 MB per model copy,
    which domain randomisation makes per env)."""
    textures = {t.name: t for t in mj_spec.textures}
    if not any(t.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX for t in textures.values()):
        mj_spec.add_texture(name="sky_gradient", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                            builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.55, 0.7, 0.9],
                            rgb2=[0.95, 0.97, 1.0], width=64, height=384)  # fmt: skip
    if GROUND_MATERIAL not in {m.name for m in mj_spec.materials}:
        if GROUND_MATERIAL not in textures:
            mj_spec.add_texture(name=GROUND_MATERIAL, type=mujoco.mjtTexture.mjTEXTURE_2D,
                                builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                                rgb1=[0.42, 0.46, 0.5], rgb2=[0.62, 0.66, 0.7],
                                mark=mujoco.mjtMark.mjMARK_EDGE, markrgb=[0.85, 0.85, 0.85],
                                width=128, height=128)  # fmt: skip
        mat = mj_spec.add_material(name=GROUND_MATERIAL, texrepeat=[6, 6], texuniform=True)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = GROUND_MATERIAL
    lights = {light.name for light in mj_spec.worldbody.lights}
    if "sun" not in lights:
        mj_spec.worldbody.add_light(name="sun", pos=[0.0, 0.0, 5.0], dir=[0.0, 0.0, -1.0],
                                    type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                                    castshadow=False, diffuse=[0.5, 0.5, 0.5])  # fmt: skip
    if "follow" not in lights:
        mj_spec.worldbody.add_light(name="follow", pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0],
                                    mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM, castshadow=True,
                                    cutoff=50.0, diffuse=[0.5, 0.5, 0.5])  # fmt: skip
    mj_spec.visual.quality.shadowsize = 2048
    mj_spec.visual.map.znear = 0.05
    mj_spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    mj_spec.visual.headlight.diffuse = [0.3, 0.3, 0.3]


def build_mjcf(
    spec: RobotSpec,
    *,
    timestep: float = 0.005,
    floor: bool = True,
    integrator: Integrator = "implicitfast",
    cone: Cone = "elliptic",
    impratio: float = 100.0,
    iterations: int | None = 100,
    ls_iterations: int | None = 50,
    sensors: bool = True,
) -> mujoco.MjSpec:
    """Build the MuJoCo model of ``spec`` (call ``.compile()`` on the result).

    Args:
        spec: the robot (built-in or external).
        timestep: physics step (s).
        floor: add the flat floor of :func:`add_floor`.
        integrator: MuJoCo integrator (see the module docstring for the default).
        cone: friction cone type (module docstring).
        impratio: frictional-to-normal constraint impedance ratio (module docstring).
        iterations, ls_iterations: constraint-solver iterations (MuJoCo's defaults). They
            are set for external files too, because files tuned for MJX (e.g. the Go1 file
            with ``iterations=1``) diverge on CPU MuJoCo under stiff PD gains; ``None``
            keeps the file's values.
        sensors: add the standard sensors (module docstring).

    Returns:
        The editable ``mujoco.MjSpec``.
    """
    if not timestep > 0:
        raise ValueError(f"timestep: must be positive, got {timestep}")
    if integrator not in _INTEGRATORS:
        raise ValueError(f"integrator: expected one of {sorted(_INTEGRATORS)}, got {integrator!r}")
    if cone not in _CONES:
        raise ValueError(f"cone: expected one of {sorted(_CONES)}, got {cone!r}")
    if not impratio >= 1.0:
        raise ValueError(f"impratio: must be >= 1, got {impratio}")
    if spec.source is not None:
        mj_spec = robot_mjspec_from_source(spec)
    else:
        mj_spec = _build_builtin_robot(spec)
    _add_position_actuators(mj_spec, spec)
    mj_spec.option.timestep = timestep
    mj_spec.option.integrator = _INTEGRATORS[integrator]
    mj_spec.option.cone = _CONES[cone]
    mj_spec.option.impratio = impratio
    if iterations is not None:
        mj_spec.option.iterations = int(iterations)
    if ls_iterations is not None:
        mj_spec.option.ls_iterations = int(ls_iterations)
    if sensors:
        _add_sensors(mj_spec, spec)
    add_scene_visuals(mj_spec)
    if floor:
        add_floor(mj_spec)
    _add_home_key(mj_spec, spec)
    return mj_spec


def build_model(spec: RobotSpec, **kwargs: object) -> mujoco.MjModel:
    """Compile :func:`build_mjcf` (keyword arguments are passed through)."""
    return build_mjcf(spec, **kwargs).compile()  # type: ignore[arg-type]


def sensor_slices(model: mujoco.MjModel) -> dict[str, slice]:
    """Map each named sensor to its slice of ``MjData.sensordata`` (for vectorised reads)."""
    out = {}
    for i in range(model.nsensor):
        adr, dim = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        out[model.sensor(i).name] = slice(adr, adr + dim)
    return out


def home_qpos(model: mujoco.MjModel) -> np.ndarray:
    """The ``"home"`` keyframe's qpos (nominal pose at nominal height)."""
    return model.key("home").qpos.copy()


# --------------------------------------------------------------------------------------
# internals
# --------------------------------------------------------------------------------------


def _add_geoms(
    mj_body: mujoco.MjsBody, geoms: tuple[Geom, ...], mass: float | None, prefix: str
) -> list[mujoco.MjsGeom]:
    """Add collision geoms; with ``mass`` the geoms share it in proportion to volume, so
    MuJoCo's inertia-from-geoms gives exactly that body mass."""
    total_volume = sum(g.volume for g in geoms)
    created = []
    for k, g in enumerate(geoms):
        kwargs: dict[str, object] = {
            "name": f"{prefix}_col{k}",
            "type": _GEOM_TYPES[g.shape],
            "size": list(g.size) + [0.0] * (3 - len(g.size)),
            "condim": 3,
            "rgba": [0.35, 0.38, 0.42, 1.0],
        }
        if g.fromto is not None:
            kwargs["fromto"] = list(g.fromto)
        else:
            kwargs["pos"] = list(g.pos)
        if mass is not None:
            kwargs["mass"] = mass * g.volume / total_volume
        geom = mj_body.add_geom(**kwargs)
        geom.contype = 1
        geom.conaffinity = 1
        created.append(geom)
    return created


def _set_inertial(mj_body: mujoco.MjsBody, body: Body) -> bool:
    """Explicit inertial if given; returns True when MuJoCo must use the geoms instead."""
    if body.inertia is None:
        return True
    mj_body.explicitinertial = True
    mj_body.mass = body.mass
    mj_body.ipos = list(body.com)
    mj_body.inertia = list(body.inertia)
    return False


def _build_builtin_robot(spec: RobotSpec) -> mujoco.MjSpec:
    assert spec.trunk is not None
    mj_spec = mujoco.MjSpec()
    mj_spec.modelname = spec.name
    mj_spec.compiler.degree = False  # every angle in this package is in radians
    mj_spec.compiler.autolimits = True

    trunk = mj_spec.worldbody.add_body(name=spec.trunk_name, pos=[0, 0, spec.nominal_base_height])
    trunk.add_freejoint(name=ROOT_JOINT)
    from_geoms = _set_inertial(trunk, spec.trunk)
    _add_geoms(trunk, spec.trunk.geoms, spec.trunk.mass if from_geoms else None, spec.trunk_name)

    params = dict(
        zip(
            spec.joint_names,
            zip(spec.joint_ranges, spec.armature, spec.damping, spec.frictionloss),  # type: ignore[arg-type]
        )
    )
    for leg in spec.legs:
        parent = trunk
        for link in leg.links:
            rng, armature, damping, frictionloss = params[link.joint]
            body = parent.add_body(name=link.name, pos=list(link.pos))
            body.add_joint(
                name=link.joint,
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=list(link.axis),
                range=list(rng),
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                armature=armature,
                damping=damping,
                frictionloss=frictionloss,
            )
            from_geoms = _set_inertial(body, link.body)
            geoms = link.body.geoms
            foot_here = link is leg.links[-1]
            if foot_here:
                # The foot geom is part of the last link: it shares that link's mass (by
                # volume) when the inertia comes from the geometry.
                geoms = geoms + (Geom(leg.foot.shape, leg.foot.size, None, leg.foot.pos),)
            created = _add_geoms(body, geoms, link.body.mass if from_geoms else None, link.name)
            if foot_here:
                foot = created[-1]
                foot.name = leg.foot.geom
                foot.friction = [leg.foot.friction, 0.005, 0.0001]
                foot.rgba = [0.1, 0.1, 0.1, 1.0]
                # Feet win the contact-parameter mix against any terrain (like rubber pads).
                foot.priority = 1
            parent = body
    for a, b in spec.exclude_pairs:
        mj_spec.add_exclude(bodyname1=a, bodyname2=b)
    return mj_spec


def _add_position_actuators(mj_spec: mujoco.MjSpec, spec: RobotSpec) -> None:
    """One position actuator per joint: the PD law runs inside MuJoCo."""
    for name, (lo, hi), kp, kd, tau in zip(
        spec.joint_names,
        spec.joint_ranges,  # type: ignore[arg-type]
        spec.kp,  # type: ignore[arg-type]
        spec.kd,  # type: ignore[arg-type]
        spec.torque_limits,  # type: ignore[arg-type]
    ):
        act = mj_spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kd)
        # set_to_position writes gainprm=[kp], biasprm=[0,-kp,-kv]; make it explicit anyway
        # so the PD law does not depend on that helper's conventions.
        act.gainprm[0] = kp
        act.biasprm[:3] = [0.0, -kp, -kd]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [lo, hi]  # rad; MuJoCo does not rescale actuator ranges by angle unit
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-tau, tau]


def _foot_site_size(shape: int, size: np.ndarray) -> list[float]:
    if shape == _BOX:
        return [float(s) + _TOUCH_MARGIN for s in size]
    # spheres, capsules, ...: a sphere around the geom's bounding radius in its first size
    return [float(size[0]) + _TOUCH_MARGIN, 0.0, 0.0]


def _add_sensors(mj_spec: mujoco.MjSpec, spec: RobotSpec) -> None:
    """Standard sensors; foot sites are placed on the compiled foot geoms' frames."""
    names_in_use = {s.name for s in mj_spec.sites}
    for leg in spec.legs:
        if foot_site_name(leg.name) in names_in_use:
            raise ValueError(f"legs: site name {foot_site_name(leg.name)!r} already in the model")
    if TRUNK_SITE in names_in_use:
        raise ValueError(f"trunk_name: site name {TRUNK_SITE!r} already in the model")
    # Compile once (robot only) to read resolved foot-geom frames and sizes, which may come
    # from MJCF defaults classes or fromto specifications in external files.
    probe = mj_spec.compile()
    mj_spec.body(spec.trunk_name).add_site(name=TRUNK_SITE, pos=[0, 0, 0], group=4)
    for leg in spec.legs:
        gid = probe.geom(leg.foot.geom).id
        shape = int(probe.geom_type[gid])
        site_type = mujoco.mjtGeom.mjGEOM_BOX if shape == _BOX else mujoco.mjtGeom.mjGEOM_SPHERE
        mj_spec.body(leg.foot.body).add_site(
            name=foot_site_name(leg.name),
            type=site_type,
            size=_foot_site_size(shape, probe.geom_size[gid]),
            pos=probe.geom_pos[gid].tolist(),
            quat=probe.geom_quat[gid].tolist(),
            group=4,
            rgba=[1.0, 0.3, 0.1, 0.3],
        )
    site = mujoco.mjtObj.mjOBJ_SITE
    for name, (stype, _) in TRUNK_SENSORS.items():
        mj_spec.add_sensor(name=name, type=stype, objtype=site, objname=TRUNK_SITE)
    for leg in spec.legs:
        names = foot_sensor_names(leg.name)
        fsite = foot_site_name(leg.name)
        mj_spec.add_sensor(
            name=names["pos"], type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=site, objname=fsite
        )
        mj_spec.add_sensor(
            name=names["vel"], type=mujoco.mjtSensor.mjSENS_FRAMELINVEL, objtype=site, objname=fsite
        )
        mj_spec.add_sensor(
            name=names["touch"], type=mujoco.mjtSensor.mjSENS_TOUCH, objtype=site, objname=fsite
        )


def _add_home_key(mj_spec: mujoco.MjSpec, spec: RobotSpec) -> None:
    """Keyframe ``"home"``: nominal pose at nominal base height, ctrl = nominal pose."""
    probe = mj_spec.compile()
    qpos = probe.qpos0.copy()
    adr = int(probe.jnt_qposadr[_free_joint_id(probe, spec)])
    qpos[adr + 2] = spec.nominal_base_height
    for name, q in zip(spec.joint_names, spec.nominal_pose):  # type: ignore[arg-type]
        qpos[probe.jnt_qposadr[probe.joint(name).id]] = q
    ctrl = np.asarray(spec.nominal_pose, dtype=float)
    mj_spec.add_key(name="home", qpos=qpos.tolist(), ctrl=ctrl.tolist())


def _free_joint_id(model: mujoco.MjModel, spec: RobotSpec) -> int:
    """Id of the root body's free joint (external robots may leave it unnamed)."""
    bid = model.body(spec.trunk_name).id
    for j in range(model.body_jntadr[bid], model.body_jntadr[bid] + model.body_jntnum[bid]):
        if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE):
            return int(j)
    raise ValueError(f"source.root_body: body {spec.trunk_name!r} has no free joint")


def add_contact_sensors(
    mj_spec: mujoco.MjSpec, foot_geoms: set[str], ground: set[str] = frozenset()
) -> list[str]:
    """Adds a contact sensor to every collidable non-foot geom of the robot (not the floor, nor
    the ``ground`` geoms); returns their names (body contact = any of them touching anything:
    terrain or the robot itself)."""
    out = []
    for i, g in enumerate(list(mj_spec.geoms)):
        skip = g.name == FLOOR_GEOM or g.name in foot_geoms or g.name in ground
        if skip or (g.contype == 0 and g.conaffinity == 0):
            continue
        if not g.name:
            g.name = f"_geom{i}"
        mj_spec.add_sensor(
            name=f"contact_{g.name}",
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=g.name,
            intprm=[1, 0, 1],  # data = "found", no reduction, one slot: 1 if any contact
        )
        out.append(g.name)
    return out
