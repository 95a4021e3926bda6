"""Loading a teacher or student run folder back into its config and policy."""

from __future__ import annotations

import json
from pathlib import Path

import envs
from legged.student import StudentConfig, load_teacher, make_student
from legged.teacher import TeacherConfig, make_agent, task_layout
from torchrl_cmdp.training.checkpoint import load_checkpoint
from torchrl_cmdp.training.configs import load_config

__all__ = ["load_run"]


def load_run(run_dir: Path):
    """``(kind, teacher_config, actor, run_config, reached)`` of a run folder (kind: teacher |
    student; ``reached``: a teacher's terrain-curriculum state at its checkpoint, else ``None``)."""
    saved = json.loads((run_dir / "config.json").read_text())["config"]
    if "teacher_run" in saved:
        scfg = load_config(StudentConfig, run_dir)
        tcfg, _ = load_teacher(Path(scfg.teacher_run))
        actor = make_student(tcfg, task_layout(tcfg), scfg)
        actor.load_state_dict(
            load_checkpoint(run_dir / "checkpoints" / "latest.pt", required=["student"])["student"]
        )
        return "student", tcfg, actor.eval(), scfg, None
    tcfg = load_config(TeacherConfig, run_dir)
    actor, _, _ = make_agent(tcfg, task_layout(tcfg))
    ck = load_checkpoint(run_dir / "checkpoints" / "latest.pt", required=["actor"])
    actor.load_state_dict(ck["actor"])
    reached = envs.LocomotionCore.curriculum_state(ck.get("env"))
    return "teacher", tcfg, actor.eval(), tcfg, reached
