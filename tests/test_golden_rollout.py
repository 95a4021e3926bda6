"""Behaviour is preserved: the env's fixed-seed, fixed-action rollout (``tests/golden_rollout.py``)
against the recorded one — bit for bit where the numpy / MuJoCo versions are the recorded ones,
within float tolerance on any versions."""

import json

import mujoco
import numpy as np
import pytest

from tests.golden_rollout import PATH, SETTINGS, rollout_digest

RECORDED = json.loads(PATH.read_text())


@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_rollout_matches_the_recorded_one(name):
    want, got = RECORDED[name], rollout_digest(name)
    assert got["resets"] == want["resets"]
    assert sorted(got["sums"]) == sorted(want["sums"]), "the env's output keys changed"
    for key, (s, sq) in want["sums"].items():
        np.testing.assert_allclose(got["sums"][key], [s, sq], rtol=1e-6, atol=1e-6, err_msg=key)
    same_versions = want["versions"] == {"numpy": np.__version__, "mujoco": mujoco.__version__}
    if same_versions:
        assert got["sha256"] == want["sha256"], "not bit-identical to the recorded rollout"
