"""The env's dynamic state round-trips: a restored env continues bit for bit."""

from dataclasses import replace

import numpy as np
import pytest

import envs


def _run(core, actions):
    outs = []
    for a in actions:
        out = core.step(a)
        outs.append((out["observation"].copy(), out["privileged"].copy(), out["reward"].copy()))
    return outs


def test_restored_core_continues_identically():
    rng = np.random.default_rng(0)
    cfg = envs.LocomotionConfig(num_envs=4, seed=3, command_resample_s=0.1, episode_length_s=0.3)
    core = envs.LocomotionCore(cfg)
    core.reset()
    _run(core, rng.normal(0, 0.5, (12, 4, core.nj)))  # crosses resamples and time-limit resets
    snap = core.state_dict()
    actions = rng.normal(0, 0.5, (15, 4, core.nj))
    ref = _run(core, actions)

    other = envs.LocomotionCore(replace(cfg, seed=99))  # same task, another seed
    other.reset()
    other.load_state_dict(snap)
    got = _run(other, actions)
    for (o1, p1, r1), (o2, p2, r2) in zip(ref, got):
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(p1, p2)
        np.testing.assert_array_equal(r1, r2)
    # the snapshot is a copy: stepping on did not change it
    assert not np.array_equal(snap["state"], core.state)


def test_state_of_another_batch_size_is_refused():
    a = envs.LocomotionCore(envs.LocomotionConfig(num_envs=4))
    b = envs.LocomotionCore(envs.LocomotionConfig(num_envs=2))
    with pytest.raises(ValueError, match="num_envs"):
        b.load_state_dict(a.state_dict())
    bad = a.state_dict()
    del bad["command"]
    with pytest.raises(KeyError, match="command"):
        a.load_state_dict(bad)


def test_stagger_episodes_spreads_timeouts_and_command_changes():
    cfg = envs.LocomotionConfig(num_envs=16, seed=1, command_resample_s=0.1, episode_length_s=0.2)
    core = envs.LocomotionCore(cfg)
    core.reset()
    core.stagger_episodes()
    T, dt = cfg.max_episode_steps, cfg.decimation * cfg.sim_dt
    counts = core.step_count.copy()
    assert counts.min() >= 0 and counts.max() < T and len(set(counts.tolist())) > 1
    resample_at = core.next_resample.copy()
    assert (resample_at > 0).all() and (resample_at <= cfg.command_resample_s).all()
    first_timeout = np.full(16, -1)
    first_change = np.full(16, -1)
    cmd = core.command.copy()
    for t in range(1, T + 1):
        out = core.step(np.zeros((16, core.nj)))
        first_timeout[(first_timeout < 0) & out["truncated"]] = t
        changed = (core.command != cmd).any(1)
        first_change[(first_change < 0) & changed] = t
    # env i times out after T − count_i steps and changes command at its own resample time
    np.testing.assert_array_equal(first_timeout, T - counts)
    np.testing.assert_array_equal(first_change, np.ceil(resample_at / dt - 1e-9).astype(int))
    assert len(set(first_change.tolist())) > 1
