"""The student's configuration, its builders, and loading a teacher run.

:class:`StudentConfig` is what a distillation run depends on (each field a flag of
``recipes/student.py``); :func:`load_teacher` rebuilds a teacher run's config and actor from its
folder; :func:`make_student` and :func:`student_env` build the GRU student and its env;
:class:`RecurrentPolicy` steps a student one call at a time (the video's one-env rollout).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torchrl.envs import InitTracker

import envs
from legged.teacher import TeacherConfig, make_agent, make_env, task_layout
from torchrl_cmdp.modules import StudentActor
from torchrl_cmdp.training.checkpoint import load_checkpoint
from torchrl_cmdp.training.configs import check_fields, load_config, run_field_rules

__all__ = [
    "PRESETS",
    "RecurrentPolicy",
    "StudentConfig",
    "load_teacher",
    "make_student",
    "student_env",
]


@dataclass
class StudentConfig:
    """Distillation settings (saved to ``config.json``; each field is a CLI flag)."""

    teacher_run: str = ""
    """Run folder of the teacher (``recipes/ipo_teacher.py``); also the first positional argument."""
    seed: int = 0
    """Seed of torch and the env."""
    budget_minutes: float = 15.0
    """Wall-clock budget of distillation; 0 = no limit."""
    budget_steps: int = 0
    """Env-step budget; 0 = no limit (the first budget reached ends training)."""
    num_envs: int = 256
    """Parallel simulations."""
    steps_per_iteration: int = 32
    """Policy steps per env and iteration = the BPTT chunk length."""
    epochs: int = 4
    """Passes over each chunk."""
    num_minibatches: int = 4
    """Minibatches (of whole env sequences) per pass."""
    lr: float = 1e-3
    """Adam learning rate."""
    latent_weight: float = 1.0
    """Weight of ‖l̄ − l‖² against ‖ā − a‖²."""
    beta_iterations: int = 30
    """Iterations over which the teacher-acting probability β decays from 1 to 0."""
    hidden_size: int = 128
    """GRU hidden size."""
    eval_envs: int = 64
    """Envs of the final deterministic evaluation."""
    eval_seconds: float = 10.0
    """Length of the final evaluation (s)."""
    checkpoint_every: int = 10
    """Write ``checkpoints/latest.pt`` every this many iterations (and at the end)."""
    video: bool = True
    """Render one evaluation episode when a renderer is available."""
    update_threads: int = 2
    """Torch threads of the update (collection uses 1)."""
    output_dir: str = "runs"
    """Parent folder of the run folder."""
    run_name: str = ""
    """Run folder name; empty: ``student_<robot>_s<seed>_<date>``."""
    preset: str = "default"
    """``default`` or ``smoke``."""
    max_nonfinite_updates: int = 3
    """A minibatch step that leaves a non-finite parameter or loss is rolled back and counted
    (``nonfinite_updates`` in metrics.csv); this many in a row stop the run."""

    def validate(self) -> StudentConfig:
        """Refuses values outside their range with a ``ValueError`` naming the field."""
        one = (lambda v: v >= 1, "must be an integer ≥ 1")
        teacher = (
            lambda v: bool(v) and (Path(v) / "checkpoints" / "latest.pt").is_file()
            and (Path(v) / "config.json").is_file(),
            "must be a teacher run folder with config.json and checkpoints/latest.pt "
            "(student.py TEACHER_RUN)",
        )  # fmt: skip
        check_fields(self, {
            **run_field_rules(self),
            "teacher_run": (str, *teacher),
            "epochs": (int, *one),
            "num_minibatches": (int, lambda v: 1 <= v <= self.num_envs,
                                "must lie in [1, num_envs]"),
            "lr": (float, lambda v: v > 0, "must be > 0"),
            "latent_weight": (float, lambda v: v >= 0, "must be ≥ 0"),
            "beta_iterations": (int, lambda v: v >= 0, "must be an integer ≥ 0"),
            "hidden_size": (int, *one),
            "max_nonfinite_updates": (int, *one),
            "preset": (str, lambda v: v in PRESETS, f"must be one of {sorted(PRESETS)}"),
        })  # fmt: skip
        return self


PRESETS: dict[str, dict] = {
    "default": {},
    "smoke": dict(
        budget_minutes=0.0,
        budget_steps=32 * 16 * 4,
        num_envs=32,
        steps_per_iteration=16,
        epochs=1,
        beta_iterations=2,
        eval_envs=8,
        eval_seconds=1.0,
        checkpoint_every=2,
        video=False,
    ),
}


def load_teacher(run_dir: Path):
    """The teacher's config and actor from its run folder."""
    tcfg = load_config(TeacherConfig, run_dir)
    ck = load_checkpoint(run_dir / "checkpoints" / "latest.pt", required=["actor"])
    actor, _, _ = make_agent(tcfg, task_layout(tcfg))
    actor.load_state_dict(ck["actor"])
    return tcfg, actor.eval()


def student_env(tcfg: TeacherConfig, student: StudentActor, num_envs: int, seed: int):
    env = make_env(tcfg, num_envs, seed)
    env.append_transform(InitTracker())
    env.append_transform(student.make_tensordict_primer())
    return env


def make_student(tcfg: TeacherConfig, layout: envs.TaskLayout, cfg: StudentConfig) -> StudentActor:
    """The GRU student for ``tcfg``'s task (``layout``: :func:`legged.teacher.task_layout`)."""
    return StudentActor(
        layout.obs_dim,
        layout.n_joints,
        latent_dim=tcfg.latent_dim,
        hidden_size=cfg.hidden_size,
        actor_cells=tcfg.actor_cells,
    )


class RecurrentPolicy:
    """Student for the one-env video rollout (keeps its own hidden state across calls)."""

    def __init__(self, student: StudentActor) -> None:
        self.student, self.h = student, None

    def __call__(self, td):
        n = td.batch_size.numel()
        if self.h is None:
            self.h = torch.zeros(n, 1, self.student.module[0].module[0].gru.hidden_size)
        td = td.clone(False)
        td["student_hidden_state"] = self.h
        td["is_init"] = torch.zeros(n, 1, dtype=torch.bool)
        out = self.student(td)
        self.h = out["next", "student_hidden_state"]
        return out
