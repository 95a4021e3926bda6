"""The compiled task step (``envs._task_kernel``) against the numpy reference, step by step."""

import numpy as np
import pytest

from envs import DomainRandomization
from envs.config import LocomotionConfig
from envs.core import LocomotionCore

pytest.importorskip("numba")


def _flatten(out: dict, prefix: str = "") -> dict:
    flat = {}
    for k, v in out.items():
        if isinstance(v, dict):
            flat.update(_flatten(v, f"{prefix}{k}/"))
        else:
            flat[prefix + k] = np.asarray(v)
    return flat


@pytest.mark.parametrize(
    "overrides",
    [
        dict(robot="go1"),
        dict(robot="anymal_c", tracking_kernel="exp", decimation=2, tracking_weights=(2, 3, .5)),
        dict(robot="biped", terrain="mixed", terrain_stage=3, terrain_curriculum="curriculum",
             randomization=DomainRandomization.paper()),
        dict(robot="go1", command_focus=0.8, command_focus_halflife_steps=3, k_tracking_end=60.0),
    ],
    ids=["go1-flat", "anymal_c-exp-100Hz", "biped-terrain-DR", "go1-tracking-curriculum"],
)  # fmt: skip
def test_compiled_step_equals_numpy_reference(overrides):
    """60 steps (with falls, resets and command resamples) of both paths from the same seed:
    every output and every piece of dynamic state agrees to 1e-9."""
    cfgs = [
        LocomotionConfig(num_envs=6, seed=3, command_resample_s=0.3, episode_length_s=0.5,
                         task_kernel=kind, **overrides)
        for kind in ("numpy", "numba")
    ]  # fmt: skip
    ref, fast = (LocomotionCore(c) for c in cfgs)
    assert not ref.use_task_kernel and fast.use_task_kernel
    rng = np.random.default_rng(0)
    for core in (ref, fast):
        core.reset()
    for t in range(60):
        act = rng.normal(0.0, 1.5, (6, ref.nj))  # large: joints hit limits, bodies touch down
        if t % 5 == 2:  # a NaN holds the nominal target; ±inf and beyond the box are clipped
            act[0, 1], act[1, 2], act[2, 3], act[3, 0] = np.nan, np.inf, -1e3, 50.0
        if t % 2:  # the TorchRL env passes float32 actions
            act = act.astype(np.float32)
        outs = [_flatten(core.step(act)) for core in (ref, fast)]
        assert outs[0].keys() == outs[1].keys()
        for k in outs[0]:
            assert outs[0][k].shape == outs[1][k].shape, k
            assert outs[0][k].dtype == outs[1][k].dtype or k.startswith("signals/"), k
            np.testing.assert_allclose(
                outs[1][k], outs[0][k], rtol=1e-9, atol=1e-9, err_msg=f"{k} @ {t}"
            )
        done = outs[0]["terminated"] | outs[0]["truncated"]
        for core in (ref, fast):
            core.reset(done)
        for k in LocomotionCore.DYNAMIC_STATE:
            a, b = getattr(ref, k), getattr(fast, k)
            if isinstance(a, np.ndarray):
                np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9, err_msg=k)
    assert ref.rng.bit_generator.state == fast.rng.bit_generator.state


def test_unknown_task_kernel_is_a_clear_error():
    with pytest.raises(ValueError, match="task_kernel"):
        LocomotionConfig(task_kernel="cython").validate()


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_float32_outputs_are_the_float64_outputs_rounded(kernel):
    """The TorchRL env's core (``output_dtype`` float32) computes in float64 and rounds only
    what it returns: every output equals the float64 core's cast to float32, bit for bit
    (30 steps with falls, resets and command resamples)."""
    cfg = LocomotionConfig(
        num_envs=4, seed=1, command_resample_s=0.3, episode_length_s=0.5, task_kernel=kernel
    )
    c64, c32 = LocomotionCore(cfg), LocomotionCore(cfg, output_dtype=np.float32)
    rng = np.random.default_rng(0)
    for core in (c64, c32):
        core.reset()
    for t in range(30):
        act = rng.normal(0.0, 1.5, (4, c64.nj))
        o64, o32 = (_flatten(core.step(act)) for core in (c64, c32))
        assert o64.keys() == o32.keys()
        for k, v in o64.items():
            if v.dtype.kind == "f":
                assert o32[k].dtype == np.float32, k
                np.testing.assert_array_equal(o32[k], v.astype(np.float32), err_msg=f"{k} @ {t}")
            else:
                np.testing.assert_array_equal(o32[k], v, err_msg=f"{k} @ {t}")
        done = o64["terminated"] | o64["truncated"]
        for core in (c64, c32):
            core.reset(done)


def test_output_dtype_other_than_float32_or_float64_is_a_clear_error():
    with pytest.raises(ValueError, match="output_dtype"):
        LocomotionCore(LocomotionConfig(num_envs=1), output_dtype=np.float16)
