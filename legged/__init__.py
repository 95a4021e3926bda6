"""The legged-locomotion application: the teacher's and student's configs, the builders of env,
agent and optimiser from a config, and run-folder loading — shared by ``recipes/`` (each recipe a
leaf that imports no other recipe), the benchmarks and the tests.

Layers (each imports only those before it): ``torchrl_cmdp`` (the CMDP library) → ``envs`` (the
task suite) → ``legged`` (this application) → ``recipes/`` and ``benchmarks/``.
"""

from legged.runs import load_run
from legged.student import RecurrentPolicy, StudentConfig, load_teacher, make_student
from legged.teacher import (
    TeacherConfig,
    make_agent,
    make_constraints,
    make_env,
    make_optimiser,
    task_layout,
    teacher_task,
)

__all__ = [
    "RecurrentPolicy",
    "StudentConfig",
    "TeacherConfig",
    "load_run",
    "load_teacher",
    "make_agent",
    "make_constraints",
    "make_env",
    "make_optimiser",
    "make_student",
    "task_layout",
    "teacher_task",
]
