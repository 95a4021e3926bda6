"""The legged-locomotion task suite (dm_control-style) built on torchrl_cmdp's cost terms."""

from envs.robots import *  # noqa: F401,F403  (RobotSpec, built-in robots, MJCF builders)
from envs.robots import __all__ as _robots_all

__all__ = list(_robots_all)
