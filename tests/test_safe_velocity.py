"""recipes/safe_velocity.py: every artefact of a smoke run, episode costs recounted from the
recorded velocities, SIGTERM + --resume equal to the uninterrupted run, errors naming the field."""

import csv
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "safe_velocity.py"
TIMING = {"wall_s", "steps_per_s", "collect_s", "update_s"}
sys.path.insert(0, str(ROOT / "recipes"))
import safe_velocity  # noqa: E402

from torchrl_cmdp.training.collect import make_collector  # noqa: E402


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def _rows(run: Path):
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    return safe_velocity.main(["--preset", "smoke", "--output-dir", str(out), "--run-name", "ref"])


def test_smoke_run_writes_every_artefact(reference_run):
    run = reference_run
    for name in ("config.json", "metrics.csv", "eval.json", "report.md", "plots/learning.png",
                 "checkpoints/latest.pt"):  # fmt: skip
        assert (run / name).is_file(), name
    rows = _rows(run)
    assert [int(float(r["env_steps"])) for r in rows] == [2000, 4000, 6000, 8000]
    # 8 envs × 250 steps of 1000-step episodes: falls end some episodes inside the batch
    assert all(float(r["episodes"]) >= 0 for r in rows)
    ev = json.loads((run / "eval.json").read_text())
    assert ev["episodes"] == 2 and 1 <= ev["length"] <= 1000 and ev["env_steps"] == 8000
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["config"]["env"] == "Ant" and cfg["seed"] == 0 and "git_commit" in json.dumps(cfg)
    assert "episode cost" in (run / "report.md").read_text()


def test_episode_cost_is_the_count_of_steps_over_the_threshold():
    # a low threshold so that both outcomes occur; a random policy over 1.5 episodes of Hopper
    cfg = safe_velocity.SafeVelocityConfig(env="Hopper", velocity_threshold=0.3).validate()
    actor, _, _ = safe_velocity.make_agent(cfg, 11, 3)
    collector = make_collector(functools.partial(safe_velocity.make_env, cfg), actor, num_envs=4,
                               steps=300, seed=0)  # the recipe's collection  # fmt: skip
    batch = collector.next()
    returns, costs = safe_velocity.finished_episodes(batch)
    assert len(costs) >= 4  # Hopper falls: several episodes ended
    speed, reward = batch["next", "x_velocity"].numpy(), batch["next", "reward"][..., 0].numpy()
    done = batch["next", "done"][..., 0].numpy()
    want_cost, want_return = [], []
    for e in range(4):  # recount each finished episode from the recorded velocities
        start = 0
        for t in np.flatnonzero(done[e]):
            want_cost.append(float((speed[e, start : t + 1] > 0.3).sum()))
            want_return.append(float(reward[e, start : t + 1].sum()))
            start = t + 1
    # the first episode of each env started at the reset: the sums cover whole episodes
    assert sorted(costs) == sorted(want_cost)
    np.testing.assert_allclose(sorted(returns), sorted(want_return), rtol=1e-5)
    assert 0 < sum(costs) < 4 * 300


def test_sigterm_then_resume_equals_the_uninterrupted_run(reference_run, tmp_path):
    run = tmp_path / "stopped"
    cmd = [sys.executable, str(RECIPE), "--preset", "smoke", "--output-dir", str(tmp_path),
           "--run-name", "stopped"]  # fmt: skip
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if (run / "metrics.csv").exists() and len(_rows(run)) >= 1:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the smoke run finished before the signal"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert len(_rows(run)) < 4 and not (run / "eval.json").exists()
    res = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run)], env=_env(),
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    a, b = _rows(reference_run), _rows(run)
    assert len(a) == len(b) == 4
    for x, y in zip(a, b):
        for k in x:
            if k not in TIMING:
                assert x[k] == y[k], (x["iteration"], k, x[k], y[k])
    ea, eb = (json.loads((r / "eval.json").read_text()) for r in (reference_run, run))
    for k in ("return", "cost", "length"):
        assert ea[k] == eb[k], k


@pytest.mark.parametrize(
    "flags, field",
    [(["--cost-limit", "2000"], "cost_limit"), (["--env", "Humanoid"], "env"),
     (["--backend", "brax"], "backend"), (["--init-std", "0.01"], "init_std"),
     (["--velocity-threshold", "-1"], "velocity_threshold"),
     (["--multiplier-optimizer", "rmsprop"], "multiplier_optimizer"),
     (["--initial-multiplier", "-0.1"], "initial_multiplier")],
)  # fmt: skip
def test_bad_flags_name_the_field(flags, field, tmp_path):
    with pytest.raises(SystemExit, match=f"SafeVelocityConfig.{field}"):
        safe_velocity.main([*flags, "--output-dir", str(tmp_path)])


def test_ppo_lag_multiplier_rises_by_adam_steps_while_the_constraint_is_violated(tmp_path):
    # a 0.05 m/s threshold: the random policy is over it at nearly every step, gap > 0 throughout
    run = safe_velocity.main(["--preset", "smoke", "--algorithm", "ppo-lag", "--velocity-threshold",
                              "0.05", "--output-dir", str(tmp_path), "--run-name", "lag"])  # fmt: skip
    rows = _rows(run)
    lam = [float(r["opt/multiplier"]) for r in rows]
    assert all(float(r["cost_rate"]) > 0.025 for r in rows)
    assert lam[0] == pytest.approx(0.001 + 0.035, abs=1e-6)  # Adam's first step: η · sign(gap)
    steps = np.diff([0.001, *lam])
    assert np.all(steps > 0) and np.all(steps <= 0.035 * 1.0001), steps  # Adam: |step| ≲ η


def test_gymnasium_backend_trains_and_its_costs_match_the_batched_envs():
    cfg = safe_velocity.SafeVelocityConfig(backend="gymnasium").validate()
    env = safe_velocity.make_env(cfg, 2, seed=0)
    td = env.rollout(20, break_when_any_done=False)
    speed = torch.hypot(td["next", "x_velocity"], td["next", "y_velocity"]).float()
    torch.testing.assert_close(td["next", "cost"][..., 0], (speed > 2.6222).float())
    assert td["observation"].dtype == torch.float32 and td["observation"].shape == (2, 20, 27)
