"""The paper's robots that are not among the first five: a Raibo-class and a Hound-class
quadruped (KAIST) and an Atlas-class humanoid.

Kim et al. train seven robots with one recipe (the paper: 11-135 kg; a 0.3 m tall dog with 0.4 m legs up
to a 1.9 m tall humanoid with 0.9 m legs). No description of Raibo or Hound is public, and
nothing is downloaded here, so those two are *class* models: a total mass (Hound's 45 kg is
published; Raibo's 27 kg is our estimate for its class) and the leg layout (both dog-like,
knees pointing back), every other number an estimate chosen to be typical of an electric
quadruped of that mass. The humanoid follows the published Atlas
v4/v5 description (DRC Atlas, Boston Dynamics / IHMC / drake) for its legs; its upper body is
lumped into the trunk. Each docstring says which numbers are which.

Collision geometry is our own simplification into primitives, as for every built-in robot.
PD gains are controller choices (see :mod:`envs.robots.library`).
"""

from __future__ import annotations

from envs.robots.spec import (
    BIPED_SEMANTIC_RANGES,
    QUADRUPED_SEMANTIC_RANGES,
    Body,
    Foot,
    RobotSpec,
    SemanticRange,
)
from envs.robots.templates import (
    BIPED_LAYOUT,
    LinkTemplate,
    box,
    capsule,
    cylinder,
    make_legged_robot,
    quadruped_layout,
)

__all__ = ["ATLAS_SEMANTIC_RANGES", "atlas", "hound", "raibo"]

_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _dog(
    name: str,
    *,
    trunk_mass: float,
    trunk_half: tuple[float, float, float],
    hip: tuple[float, float],
    hip_link: tuple[float, float],
    thigh: tuple[float, float, float],
    shank: tuple[float, float, float],
    abduction_offset: float,
    foot_radius: float,
    nominal: tuple[float, float],
    torque: tuple[float, float],
    velocity: float,
    kp: float,
    kd: float,
    armature: float,
    reference_mass: float,
) -> RobotSpec:
    """A dog-like (all knees backward) quadruped from its segment lengths and masses.

    ``hip``: hip offset (x, y) from the trunk centre; ``hip_link``: (mass, drive radius);
    ``thigh`` / ``shank``: (mass, length, capsule radius); ``nominal``: (hip flexion, knee).
    Link inertias come from the primitive geometry.
    """
    hx, hy = hip
    m_hip, r_hip = hip_link
    m_th, l_th, r_th = thigh
    m_sh, l_sh, r_sh = shank
    template = (
        LinkTemplate(
            "hip",
            "hip_abduction",
            _X,
            (hx, hy, 0.0),
            Body(
                m_hip,
                geoms=(
                    cylinder(
                        r_hip,
                        (0.0, 0.2 * abduction_offset, 0.0),
                        (0.0, 0.8 * abduction_offset, 0.0),
                    ),
                ),
            ),
        ),
        LinkTemplate(
            "thigh",
            "hip_flexion",
            _Y,
            (0.0, abduction_offset, 0.0),
            Body(m_th, geoms=(capsule(r_th, (0.0, 0.0, -0.02), (0.0, 0.0, -0.9 * l_th)),)),
        ),
        LinkTemplate(
            "shank",
            "knee",
            _Y,
            (0.0, 0.0, -l_th),
            Body(m_sh, geoms=(capsule(r_sh, (0.0, 0.0, -0.02), (0.0, 0.0, -0.85 * l_sh)),)),
        ),
    )
    return make_legged_robot(
        name,
        trunk=Body(trunk_mass, geoms=(box(trunk_half),)),
        template=template,
        foot=Foot("sphere", (foot_radius,), (0.0, 0.0, -l_sh), friction=1.0),
        layout=quadruped_layout(x_config=False),
        knee_direction=+1,
        joint_ranges={
            "hip_abduction": (-0.8, 0.8),
            "hip_flexion": (-1.6, 3.5),
            "knee": (-2.8, -0.3),
        },
        nominal_pose={"hip_abduction": 0.0, "hip_flexion": nominal[0], "knee": nominal[1]},
        velocity_limits=velocity,
        torque_limits={"hip_abduction": torque[0], "hip_flexion": torque[0], "knee": torque[1]},
        kp=kp,
        kd=kd,
        armature=armature,
        semantic_ranges=QUADRUPED_SEMANTIC_RANGES,
        reference_mass=reference_mass,
    )


def raibo() -> RobotSpec:
    """Raibo-class quadruped (KAIST RAI Lab; Choi et al., Science Robotics 2023), 27 kg.

    The paper's reference robot (its k̂_τ = 0.005 and the default limits are Raibo's). No
    description of Raibo is public; every number here is an estimate for a dog-like electric
    quadruped of this mass: 27 kg in total (15 kg trunk, 3 kg per leg), 0.52 m between hips,
    0.25 m thigh and shank, 60 / 90 N m hip / knee torque, 25 rad/s.
    """
    return _dog(
        "raibo",
        trunk_mass=15.0,
        trunk_half=(0.28, 0.09, 0.07),
        hip=(0.26, 0.06),
        hip_link=(1.2, 0.05),
        thigh=(1.5, 0.25, 0.03),
        shank=(0.3, 0.25, 0.016),
        abduction_offset=0.09,
        foot_radius=0.025,
        nominal=(0.75, -1.5),
        torque=(60.0, 90.0),
        velocity=25.0,
        kp=240.0,
        kd=6.0,
        armature=0.01,
        reference_mass=27.0,
    )


def hound() -> RobotSpec:
    """Hound-class quadruped (KAIST DRCD Lab; Shin et al., ICRA 2022), 45 kg.

    Published: 45 kg (Guinness World Records 2023; Shin et al., arXiv 2312.17507), hip and
    knee drives side by side at the hip with a belt to the knee, so the legs are light.
    Estimates: 29 kg trunk, 2.8 kg hip link carrying the two drives, 0.9 / 0.3 kg thigh / shank,
    0.32 m segments, 0.6 m between hips, 100 / 150 N m hip / knee torque, 25 rad/s.
    """
    return _dog(
        "hound",
        trunk_mass=29.0,
        trunk_half=(0.32, 0.11, 0.08),
        hip=(0.3, 0.07),
        hip_link=(2.8, 0.07),
        thigh=(0.9, 0.32, 0.03),
        shank=(0.3, 0.32, 0.018),
        abduction_offset=0.11,
        foot_radius=0.03,
        nominal=(0.75, -1.5),
        torque=(100.0, 150.0),
        velocity=25.0,
        kp=600.0,
        kd=15.0,
        armature=0.02,
        reference_mass=45.0,
    )


#: Atlas's hip ranges set by hand, as the paper did for its Atlas ("to prevent the robot from
#: spreading its legs too far to the sides"); the hip yaw stays within Atlas's -0.17 rad stop.
ATLAS_SEMANTIC_RANGES = {
    **BIPED_SEMANTIC_RANGES,
    "hip_yaw": SemanticRange(-0.15, 0.15, relative=True),
    "hip_roll": SemanticRange(-0.1, 0.25, relative=True),
}


def atlas() -> RobotSpec:
    """Atlas-class humanoid, 135 kg, 0.94 m from hip to sole (legs only: 12 DoF).

    Legs from the DRC Atlas v5 description (``atlas_v5.urdf``; the v4 one has the same
    kinematics): joint offsets (hip 0.089 m off the pelvis centre; thigh 0.374 m, shank
    0.422 m; sole 0.076 m below the ankle, 0.26 × 0.13 m), link masses (18.4 kg per leg),
    COMs and the diagonals of the inertia tensors (products dropped), joint ranges, torque
    limits (hip yaw / roll / pitch 275 / 530 / 840, knee 890, ankle pitch / roll 740 / 360 N m)
    and the 12 rad/s velocity limit. The paper's heaviest robot is 135 kg (the v5 file, with
    arms, head and sensors, is 161 kg), so the trunk (pelvis, torso, arms and head lumped into
    one body) is 135 kg minus the legs: 98.2 kg. Estimates: the trunk's COM (0.4 m above the
    hips, over the soles), its inertia (the v5 torso's plus the arms at the shoulders), the
    nominal pose (knees bent 0.6 rad).
    """
    leg_mass = 0.648 + 0.866 + 9.209 + 5.479 + 0.125 + 2.05
    trunk = Body(
        mass=135.0 - 2 * leg_mass,
        inertia=(4.0, 3.6, 1.6),
        com=(0.02, 0.0, 0.4),
        geoms=(
            box((0.11, 0.15, 0.07), (0.0, 0.0, 0.04)),  # pelvis
            box((0.16, 0.2, 0.25), (-0.04, 0.0, 0.4)),  # torso (arms lumped)
        ),
    )
    template = (
        LinkTemplate("uglut", "hip_yaw", _Z, (0.0, 0.089, 0.0),
                     Body(0.648, (0.000743, 0.000688, 0.000412), (0.0053, -0.0034, 0.0031))),
        LinkTemplate("lglut", "hip_roll", _X, (0.0, 0.0, 0.0),
                     Body(0.866, (0.000691, 0.00126856, 0.00106487), (0.0133, 0.017, -0.0312))),
        LinkTemplate(
            "thigh", "hip_pitch", _Y, (0.05, 0.0225, -0.066),
            Body(9.209, (0.09, 0.09, 0.02), (0.0, 0.0, -0.21),
                 (capsule(0.06, (0.0, 0.0, -0.06), (-0.04, 0.0, -0.31)),)),
        ),
        LinkTemplate(
            "shank", "knee", _Y, (-0.05, 0.0, -0.374),
            Body(5.479, (0.077, 0.076, 0.01), (0.001, 0.0, -0.187),
                 (capsule(0.05, (0.0, 0.0, -0.06), (0.0, 0.0, -0.36)),)),
        ),
        LinkTemplate("talus", "ankle_pitch", _Y, (0.0, 0.0, -0.422),
                     Body(0.125, (1.01674e-5, 8.42775e-6, 1.30101e-5))),
        LinkTemplate("foot", "ankle_roll", _X, (0.0, 0.0, 0.0),
                     Body(2.05, (0.002, 0.007, 0.008), (0.027, 0.0, -0.067))),
    )  # fmt: skip
    return make_legged_robot(
        "atlas",
        trunk=trunk,
        template=template,
        foot=Foot("box", (0.13, 0.064, 0.02), (0.0426, 0.0, -0.05645), friction=1.0),
        layout=BIPED_LAYOUT,
        knee_direction=-1,  # knees point forward, bent knee angle > 0
        joint_ranges={
            "hip_yaw": (-0.174358, 0.786794),
            "hip_roll": (-0.523599, 0.523599),
            "hip_pitch": (-1.61234, 0.65764),
            "knee": (0.0, 2.35637),
            "ankle_pitch": (-1.0, 0.7),
            "ankle_roll": (-0.8, 0.8),
        },
        nominal_pose={
            "hip_yaw": 0.0,
            "hip_roll": 0.0,
            "hip_pitch": -0.3,
            "knee": 0.6,
            "ankle_pitch": -0.3,
            "ankle_roll": 0.0,
        },
        velocity_limits=12.0,
        torque_limits={
            "hip_yaw": 275.0,
            "hip_roll": 530.0,
            "hip_pitch": 840.0,
            "knee": 890.0,
            "ankle_pitch": 740.0,
            "ankle_roll": 360.0,
        },
        kp={
            "hip_yaw": 400.0,
            "hip_roll": 1500.0,
            "hip_pitch": 1500.0,
            "knee": 1500.0,
            "ankle_pitch": 1000.0,
            "ankle_roll": 500.0,
        },
        kd={
            "hip_yaw": 10.0,
            "hip_roll": 30.0,
            "hip_pitch": 30.0,
            "knee": 30.0,
            "ankle_pitch": 20.0,
            "ankle_roll": 10.0,
        },
        armature=0.05,  # reflected hydraulic actuator inertia: estimate
        semantic_ranges=ATLAS_SEMANTIC_RANGES,
        reference_mass=135.0,  # the paper's heaviest robot
    )
