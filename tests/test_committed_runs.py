"""The run folders committed under ``benchmarks/results`` stay loadable: every checkpoint reads
with the current checkpoint format, and every teacher / student run rebuilds its policy from its
own ``config.json`` with the checkpoint's weights (the README's figures come from these runs)."""

import json
import sys
from pathlib import Path

import pytest
import torch

from torchrl_cmdp.training.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINTS = sorted((ROOT / "benchmarks" / "results").rglob("checkpoints/latest.pt"))
_FOLDERS = [p.parents[1] for p in CHECKPOINTS if (p.parents[1] / "config.json").exists()]


def _is_safe_velocity(run: Path) -> bool:
    return "backend" in json.loads((run / "config.json").read_text())["config"]


RUNS = [r for r in _FOLDERS if not _is_safe_velocity(r)]  # the legged teacher / student runs
SAFE_VELOCITY_RUNS = [r for r in _FOLDERS if _is_safe_velocity(r)]


def test_there_are_committed_runs():
    # the README's default run is among them; an empty glob would make the tests below vacuous
    assert len(RUNS) >= 5
    assert ROOT / "benchmarks/results/teacher_default/focus_seed0" in RUNS


@pytest.mark.parametrize("path", CHECKPOINTS, ids=lambda p: str(p.parents[1].relative_to(ROOT)))
def test_every_committed_checkpoint_loads(path):
    state = load_checkpoint(path)
    assert isinstance(state, dict) and state


@pytest.mark.parametrize("run", RUNS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_committed_run_rebuilds_its_policy(run):
    from legged.runs import load_run

    kind, _, actor, _, _ = load_run(run)
    key = "student" if kind == "student" else "actor"
    saved = load_checkpoint(run / "checkpoints" / "latest.pt")[key]
    # load_state_dict(strict) accepted it; the weights are the checkpoint's, not a fresh init
    ours = actor.state_dict()
    assert saved.keys() == ours.keys()
    assert all(torch.equal(saved[k], ours[k]) for k in saved)


@pytest.mark.parametrize("run", SAFE_VELOCITY_RUNS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_committed_safe_velocity_run_rebuilds_its_policy(run):
    sys.path.insert(0, str(ROOT / "recipes"))
    import safe_velocity

    from torchrl_cmdp.training.configs import load_config

    cfg = load_config(safe_velocity.SafeVelocityConfig, run)
    env = safe_velocity.make_env(cfg, 1, seed=0)
    actor, _, _ = safe_velocity.make_agent(cfg, env.observation_spec["observation"].shape[-1],
                                           env.action_spec.shape[-1])  # fmt: skip
    saved = load_checkpoint(run / "checkpoints" / "latest.pt")["actor"]
    actor.load_state_dict(saved)
    assert all(torch.equal(saved[k], v) for k, v in actor.state_dict().items())

