"""The distillation pieces of recipes/student.py: its loss by hand, and the teacher-action mixing
on a real env (each env follows the teacher for the whole chunk with probability β)."""

import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from legged.student import StudentConfig, make_student
from legged.teacher import TeacherConfig, make_agent, make_env

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import student as recipe  # noqa: E402

TCFG = TeacherConfig(num_envs=4, actor_cells=(16,), latent_dim=3)


@pytest.fixture(scope="module")
def parts():
    torch.manual_seed(0)
    core = make_env(TCFG, 1, 0).base_env.core
    teacher, _, _ = make_agent(TCFG, core.layout)
    student = make_student(TCFG, core.layout, StudentConfig(hidden_size=8))
    return core, teacher.eval(), student


def test_distillation_loss_by_hand(parts):
    core, _, student = parts
    # a student whose action mean and latent are exactly zero: the loss is then the teacher's
    # labels' squared norms, ‖ā‖² + w‖l‖² = 12 · 0.5² + w · 3 · 1² per step
    with torch.no_grad():
        for p in student.parameters():
            p.zero_()
    n, t = 2, 5
    chunk = TensorDict(
        {
            "observation": torch.randn(n, t, core.obs_dim),
            "is_init": torch.zeros(n, t, 1, dtype=torch.bool),
            "student_hidden_state": torch.zeros(n, t, 1, 8),
            "teacher_loc": torch.full((n, t, core.nj), 0.5),
            "teacher_latent": torch.ones(n, t, 3),
        },
        [n, t],
    )
    total, action, latent = recipe.distillation_loss(student, chunk, latent_weight=0.25)
    assert float(action) == pytest.approx(12 * 0.25)
    assert float(latent) == pytest.approx(3.0)
    assert float(total.detach()) == pytest.approx(3.0 + 0.25 * 3.0)


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0])
def test_each_env_follows_the_teacher_for_the_whole_chunk_with_probability_beta(parts, beta):
    core, teacher, _ = parts
    torch.manual_seed(1)
    student = make_student(TCFG, core.layout, StudentConfig(hidden_size=8))
    policy, collector = recipe.make_dagger_collector(TCFG, student, teacher, 8, 4, seed=3)
    gen = torch.Generator().manual_seed(7)
    follow = torch.rand(8, generator=torch.Generator().manual_seed(7)) < beta  # the same draw
    policy.draw(beta, gen)
    batch = collector.next()
    teacher_acts = (batch["action"] == batch["teacher_loc"]).all(-1)  # [envs, T]
    student_acts = (batch["action"] == batch["loc"]).all(-1)
    assert (teacher_acts == follow[:, None]).all() and (student_acts == ~follow[:, None]).all()
    assert not (batch["loc"] == batch["teacher_loc"]).all(-1).any()  # the two policies differ
    if beta == 0.5:
        assert 0 < int(follow.sum()) < 8  # this draw mixes both kinds
