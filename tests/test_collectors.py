"""torchrl_cmdp.training.collect: torchrl's collectors (direct, multisync, ray) against the hand
loop they replace (policy → ``step_and_maybe_reset`` → stack), bit for bit; their checkpoint
state; weight sync; a dead worker; the recipes on several workers with SIGTERM + resume."""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from legged.teacher import TeacherConfig, make_agent, make_constraints, make_env, task_layout
from torchrl_cmdp.training.checkpoint import load_checkpoint
from torchrl_cmdp.training.collect import (
    WORKER_SEED_STRIDE,
    BaseEnvState,
    CollectorConfig,
    CollectorWorkerError,
    PolicyCollector,
    make_collector,
)
from torchrl_cmdp.training.configs import replace_fields

ROOT = Path(__file__).resolve().parents[1]
HAS_RAY = importlib.util.find_spec("ray") is not None
N, T = 8, 6


def _cfg() -> TeacherConfig:
    return replace_fields(TeacherConfig(), num_envs=N, domain_randomization=True)


CFG = _cfg()
CONSTRAINTS = make_constraints(CFG)
#: picklable: the workers build their envs from it
MAKE_ENV = functools.partial(make_env, CFG, constraints=CONSTRAINTS)


def _actor(seed: int = 0):
    torch.manual_seed(seed)
    actor, _, _ = make_agent(CFG, task_layout(CFG), CONSTRAINTS)
    return actor


def hand_loop(env, policy, td, steps: int):
    """The reference: what the recipes did before the collectors."""
    out = []
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(steps):
            td = policy(td)
            step_td, td = env.step_and_maybe_reset(td)
            out.append(step_td)
    return torch.stack(out, dim=1), td


def assert_same(a, b) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for k in a.keys(True, True):
        assert torch.equal(a[k], b[k]), k


def test_direct_collector_gives_the_hand_loops_batches_bit_for_bit():
    actor = _actor()
    env = MAKE_ENV(N, 3)  # the same env seed and torch RNG state at the first action
    td = env.reset()
    rng = torch.get_rng_state()
    first, td = hand_loop(env, actor, td, T)
    second, _ = hand_loop(env, actor, td, T)
    col = make_collector(MAKE_ENV, actor, num_envs=N, steps=T, seed=3)
    torch.set_rng_state(rng)
    assert_same(col.next().clone(), first)
    assert_same(col.next().clone(), second)  # across the batch boundary: the carrier
    # the learner's own module, not a copy: an in-place update shows in the next batch at once
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(0.5)
    batch = col.next()
    assert not batch["loc"].requires_grad
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        loc = actor(batch.select("observation", "privileged").clone())["loc"]
    assert torch.equal(batch["loc"], loc)
    col.shutdown()


def test_stagger_episodes_fires_once_after_the_first_reset_and_not_when_disabled():
    from legged.collection import StaggerEpisodes

    counts = {}
    for enabled in (True, False):
        env = MAKE_ENV(N, 0)
        env.append_transform(StaggerEpisodes(enabled))
        env.reset()
        core = env.base_env.core
        counts[enabled] = core.step_count.copy()
        core.step_count[:] = 7
        env.reset()  # a later full reset: episodes start over, no second stagger
        assert (core.step_count == 0).all()
    assert (counts[False] == 0).all()
    assert len(set(counts[True].tolist())) > N // 2  # spread over the episode
    assert counts[True].max() < CFG.task.max_episode_steps


def test_direct_state_dict_resumes_bit_for_bit():
    actor = _actor()
    col = make_collector(MAKE_ENV, actor, num_envs=N, steps=T, seed=1)
    col.next()
    state, rng = col.state_dict(), torch.get_rng_state()
    expected = col.next().clone()
    torch.manual_seed(123)  # a fresh process: other RNG state, a fresh env
    other = make_collector(MAKE_ENV, actor, num_envs=N, steps=T, seed=1)
    other.load_state_dict(state)
    torch.set_rng_state(rng)
    assert_same(other.next(), expected)
    with pytest.raises(ValueError, match="collector='multisync' with 2"):
        other.load_state_dict({**state, "mode": "multisync", "workers": 2})


def test_restore_takes_a_checkpoint_of_either_format():
    """A run's checkpoint holds ``"collector"`` (state_dict); one from before the collectors
    holds the env's own state and the carrier: both continue the same batches."""
    actor = _actor()
    col = make_collector(MAKE_ENV, actor, num_envs=N, steps=T, seed=2)
    col.next()
    new_format = {"collector": col.state_dict()}
    legacy = {"env": col.collector.env.base_env.state_dict(), "carrier": col.carrier.clone()}
    rng = torch.get_rng_state()
    expected = col.next().clone()
    for ck in (new_format, legacy):
        torch.manual_seed(7)
        other = make_collector(MAKE_ENV, actor, num_envs=N, steps=T, seed=2)
        other.restore(ck)
        torch.set_rng_state(rng)
        assert_same(other.next(), expected)
    with pytest.raises(KeyError, match=r"no 'collector' entry .* it has \['iteration'\]"):
        other.restore({"iteration": 3})
    other.config = CollectorConfig(collector="multisync", collector_workers=2)  # as a W=2 run
    with pytest.raises(ValueError, match="from before the collectors.*--collector direct"):
        other.restore(legacy)


def test_base_env_state_carries_the_simulator_through_the_transforms_state_dict():
    actor = _actor()
    a, b = MAKE_ENV(N, 0), MAKE_ENV(N, 99)
    for env in (a, b):
        env.append_transform(BaseEnvState())
    td = a.reset()
    _, td = hand_loop(a, actor, td, 30)  # episodes, randomisation, RNG moved on
    b.reset()
    b.transform.load_state_dict(a.transform.state_dict())
    actions = torch.rand(5, N, a.action_spec.shape[-1]) * 2 - 1
    for act in actions:  # the same actions from the restored state: the same transitions
        sa = a.step(td.clone().set("action", act))
        sb = b.step(td.clone().set("action", act))
        assert_same(sa["next"], sb["next"])
        td = sa["next"].clone()
    key = next(iter(a.transform.state_dict()))
    assert key.endswith(BaseEnvState.KEY) and a.transform.state_dict()[key].dtype == torch.uint8


@pytest.mark.parametrize("mode", ["multisync", pytest.param("ray", marks=pytest.mark.skipif(
    not HAS_RAY, reason="Ray not installed: pip install -e '.[distributed]'"))])  # fmt: skip
def test_workers_rows_equal_an_in_process_reference_and_weights_sync(mode, ray_local):
    """Worker w runs envs [w·n, (w+1)·n) of the batch, seeded seed + w·stride (env and action
    noise): its rows are the hand loop's in this process from the same seeds."""
    W, n, seed = 2, N // 2, 5
    actor = _actor()
    col = make_collector(MAKE_ENV, actor, num_envs=N, steps=T, seed=seed,
                         config=CollectorConfig(mode, W))  # fmt: skip
    try:
        batch = col.next().clone()
        assert tuple(batch.batch_size) == (N, T)
        for w in range(W):
            torch.manual_seed(seed + w * WORKER_SEED_STRIDE)
            env = MAKE_ENV(n, seed + w * WORKER_SEED_STRIDE)
            ref, _ = hand_loop(env, actor, env.reset(), T)
            rows = batch[w * n : (w + 1) * n]
            for k in ("observation", "action", ("next", "reward"), ("next", "cost")):
                assert torch.equal(rows[k], ref[k]), (w, k)
        # an update reaches the workers: parameters and the normaliser's buffers
        with torch.no_grad():
            for p in actor.parameters():
                p.mul_(0.5)
            for name, buf in actor.named_buffers():
                if buf.is_floating_point() and "mean" in name:
                    buf.add_(0.25)
        col.sync_weights()
        batch = col.next()
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            loc = actor(batch.select("observation", "privileged").clone())["loc"]
        torch.testing.assert_close(batch["loc"], loc, rtol=0, atol=1e-6)
        # the state round trip: every worker's simulator state comes back
        state = col.state_dict()
        assert state["workers"] == W and len(PolicyCollector.env_states(state)) == W
        col.next()
        col.load_state_dict(state)
        back = PolicyCollector.env_states(col.state_dict())
        for s, b in zip(PolicyCollector.env_states(state), back):
            assert s["shape"] == b["shape"] and (s["state"] == b["state"]).all()
            assert s["rng"] == b["rng"]
    finally:
        col.shutdown()


@pytest.mark.parametrize("mode", ["multisync", pytest.param("ray", marks=pytest.mark.skipif(
    not HAS_RAY, reason="Ray not installed: pip install -e '.[distributed]'"))])  # fmt: skip
def test_a_worker_killed_mid_batch_gives_a_clear_error_not_a_hang(mode, ray_local):
    col = make_collector(MAKE_ENV, _actor(), num_envs=N, steps=400, seed=0,
                         config=CollectorConfig(mode, 2))  # fmt: skip
    try:
        col.next()
        pid = col.worker_pids()[0]
        threading.Timer(0.3, lambda: os.kill(pid, signal.SIGKILL)).start()
        t0 = time.monotonic()
        with pytest.raises(CollectorWorkerError, match=f"{mode} collector: a worker failed"):
            col.next()
        assert time.monotonic() - t0 < 60
    finally:
        with contextlib.suppress(Exception):  # the dead worker may make shutdown complain
            col.shutdown()


@pytest.mark.parametrize(
    "values, field, match",
    [
        (dict(collector="mpi"), "collector", "must be one of"),
        (dict(collector="direct", collector_workers=2), "collector_workers", "must be 1"),
        (
            dict(collector="multisync", collector_workers=0),
            "collector_workers",
            "must be an integer",
        ),
        (
            dict(collector="multisync", collector_workers=3),
            "collector_workers",
            "num_envs = 8 must",
        ),
        (
            dict(collector="multisync", collector_workers=2, ray_address="auto"),
            "ray_address",
            "only",
        ),
    ],
)
def test_a_bad_collector_config_names_the_field(values, field, match):
    with pytest.raises(ValueError, match=f"CollectorConfig.{field}: {match}"):
        CollectorConfig(**values).validate(N)
    with pytest.raises(ValueError, match=f"TeacherConfig.{field}: {match}"):
        replace_fields(CFG, **values).validate()


# ----------------------------------------------------------------------------- the recipes
def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "disable"}


def _rows(run: Path) -> list[dict]:
    import csv

    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("mode", ["multisync", pytest.param("ray", marks=pytest.mark.skipif(
    not HAS_RAY, reason="Ray not installed: pip install -e '.[distributed]'"))])  # fmt: skip
def test_teacher_smoke_on_two_workers_sigterm_and_resume(mode, tmp_path):
    """The smoke preset on 2 workers: stopped after a checkpoint (multisync: Ctrl-C to the whole
    process group; ray: SIGTERM), then --resume ends the run with every row and the report, each
    worker's simulators continuing from the saved state."""
    run = tmp_path / "r"
    recipe = ROOT / "recipes" / "ipo_teacher.py"
    cmd = [sys.executable, str(recipe), "--preset", "smoke", "--video", "false",
           "--collector", mode, "--collector-workers", "2", "--output-dir", str(tmp_path),
           "--run-name", "r"]  # fmt: skip
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)  # fmt: skip
    deadline = time.time() + 400
    while time.time() < deadline and proc.poll() is None:
        if (run / "checkpoints" / "latest.pt").exists() and len(_rows(run)) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before the signal: " + proc.stderr.read()[-2000:]
    # multisync: Ctrl-C, which reaches the workers too (they must outlive it); ray: SIGTERM
    sig = signal.SIGINT if mode == "multisync" else signal.SIGTERM
    if mode == "multisync":
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + sig, err[-3000:]
    stopped = _rows(run)
    assert 2 <= len(stopped) < 6 and not (run / "eval.json").exists()
    ck = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert ck["iteration"] == len(stopped)
    saved = PolicyCollector.env_states(ck["collector"])
    assert len(saved) == 2
    res = subprocess.run([sys.executable, str(recipe), "--resume", str(run)], env=_env(),
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    rows = _rows(run)
    assert [int(float(r["iteration"])) for r in rows] == list(range(1, 7))
    assert (run / "eval.json").exists() and (run / "report.md").exists()
    config = json.loads((run / "config.json").read_text())["config"]
    assert config["collection"] == {"collector": mode, "collector_workers": 2, "ray_address": None}
    # every worker's simulator continued from the saved state: an env that did not reset since
    # the resume has its saved episode step count + the steps run since (a fresh env, or one
    # restored wrongly, counts from 0: the saved counts are staggered, > 0)
    since = (6 - len(stopped)) * 16
    final = PolicyCollector.env_states(
        load_checkpoint(run / "checkpoints" / "latest.pt")["collector"]
    )
    continued = 0
    for s, f in zip(saved, final):
        ok = (f["step_count"] == s["step_count"] + since) | (f["step_count"] < since)
        assert ok.all(), (s["step_count"], f["step_count"])
        continued += int(
            ((f["step_count"] == s["step_count"] + since) & (s["step_count"] > 0)).sum()
        )
    assert continued >= 8, continued


@pytest.fixture
def ray_local(request):
    """A local Ray with 2 CPUs for the ray cases (started by the collector itself; shut down
    after the test so the next one starts clean)."""
    yield
    if "ray" in request.node.name and HAS_RAY:
        import ray

        ray.shutdown()
