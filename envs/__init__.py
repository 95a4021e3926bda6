"""The legged-locomotion task suite (dm_control-style) built on torchrl_cmdp's cost terms.

* :class:`LeggedLocomotion` — the batched TorchRL env (``batch_size=[N]``) over
  :class:`~envs.core.LocomotionCore`, configured by :class:`LocomotionConfig`;
* :func:`paper_constraints`, :func:`paper_cost_transform` (a compiled
  :class:`PaperCostTransform`), :func:`paper_policy_costs` (symmetry) — the paper's 11 constraints;
* :func:`task_layout` — the declared o_t / p_t layout of a config, without building an env;
* :func:`load` — a ``dm_env.Environment`` view (one env) over the same task code;
* :mod:`envs.robots` — robot descriptions, built-in robots and external MJCF loading;
* :func:`reward_only_fields` — the twelve-term reward-only framework the paper compares with;
* :class:`BatchedGymAgent` — gymnasium v5's MuJoCo agents (Ant, HalfCheetah, Hopper, Walker2d),
  N copies in one ``mujoco.rollout`` call, for the Safety-Gymnasium velocity tasks.
"""

from envs.command_curriculum import CommandFocus
from envs.config import TORQUE_COEFFICIENTS, LocomotionConfig
from envs.constraints import (
    ENV_CONSTRAINTS,
    PaperCostTransform,
    available_constraints,
    mirror_functions,
    paper_constraints,
    paper_cost_terms,
    paper_cost_transform,
    paper_policy_costs,
    register_constraint,
    symmetry_cost,
)
from envs.core import LocomotionCore
from envs.dm_env_view import TASKS, LocomotionDMEnv, load
from envs.gym_agents import BatchedGymAgent
from envs.layout import TaskLayout, task_layout
from envs.locomotion import LeggedLocomotion
from envs.randomization import DomainRandomization
from envs.reward_only import GO1_COEFFICIENTS, REWARD_ONLY_TERMS, reward_only_fields
from envs.rewards import BUILTIN_REWARDS, register_reward, reward_term_names
from envs.robot_defaults import PAPER_REFERENCE_MASS, ROBOT_DEFAULTS, RobotDefaults, robot_defaults
from envs.robots import *  # noqa: F401,F403  (RobotSpec, built-in robots, MJCF builders)
from envs.robots import __all__ as _robots_all

__all__ = [
    "BUILTIN_REWARDS",
    "BatchedGymAgent",
    "CommandFocus",
    "DomainRandomization",
    "ENV_CONSTRAINTS",
    "GO1_COEFFICIENTS",
    "REWARD_ONLY_TERMS",
    "PAPER_REFERENCE_MASS",
    "ROBOT_DEFAULTS",
    "RobotDefaults",
    "TORQUE_COEFFICIENTS",
    "LeggedLocomotion",
    "LocomotionConfig",
    "LocomotionCore",
    "LocomotionDMEnv",
    "PaperCostTransform",
    "TASKS",
    "TaskLayout",
    "available_constraints",
    "load",
    "mirror_functions",
    "paper_constraints",
    "paper_cost_terms",
    "robot_defaults",
    "paper_cost_transform",
    "paper_policy_costs",
    "register_constraint",
    "register_reward",
    "reward_only_fields",
    "reward_term_names",
    "symmetry_cost",
    "task_layout",
    *_robots_all,
]
