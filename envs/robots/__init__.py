"""Robots for the legged-locomotion suite.

* :class:`RobotSpec` and its parts (:class:`Body`, :class:`Geom`, :class:`Link`,
  :class:`Leg`, :class:`Foot`, :class:`SemanticRange`) describe a robot;
* :func:`build_mjcf` turns a spec into a ``mujoco.MjSpec`` with position (PD) actuators,
  sensors and a floor (:func:`add_floor`); :func:`build_model` compiles it;
* :data:`ROBOTS` / :func:`get_robot` hold the built-in robots (``go1``, ``mini_cheetah``,
  ``anymal_c``, ``anymal_b``, ``biped``);
* :func:`spec_from_mjcf` reads any MJCF robot (limits, gains, feet) from its file.
"""

from envs.robots.builder import (
    FLOOR_GEOM,
    ROOT_JOINT,
    TRUNK_SENSORS,
    TRUNK_SITE,
    add_contact_sensors,
    add_floor,
    build_mjcf,
    build_model,
    foot_sensor_names,
    foot_site_name,
    home_qpos,
    sensor_slices,
)
from envs.robots.external import spec_from_mjcf
from envs.robots.library import (
    ROBOTS,
    LegLayout,
    LinkTemplate,
    anymal_b,
    anymal_c,
    biped,
    get_robot,
    go1,
    make_legged_robot,
    mini_cheetah,
)
from envs.robots.spec import (
    BIPED_SEMANTIC_RANGES,
    QUADRUPED_SEMANTIC_RANGES,
    ActuatorInfo,
    Body,
    ExternalSource,
    Foot,
    Geom,
    Leg,
    Link,
    RobotSpec,
    SemanticRange,
)

__all__ = [
    "BIPED_SEMANTIC_RANGES",
    "FLOOR_GEOM",
    "QUADRUPED_SEMANTIC_RANGES",
    "ROBOTS",
    "ROOT_JOINT",
    "TRUNK_SENSORS",
    "TRUNK_SITE",
    "ActuatorInfo",
    "Body",
    "ExternalSource",
    "Foot",
    "Geom",
    "Leg",
    "LegLayout",
    "Link",
    "LinkTemplate",
    "RobotSpec",
    "SemanticRange",
    "add_contact_sensors",
    "add_floor",
    "anymal_b",
    "anymal_c",
    "biped",
    "build_mjcf",
    "build_model",
    "foot_sensor_names",
    "foot_site_name",
    "get_robot",
    "go1",
    "home_qpos",
    "make_legged_robot",
    "mini_cheetah",
    "sensor_slices",
    "spec_from_mjcf",
]
