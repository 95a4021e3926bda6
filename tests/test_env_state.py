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
