"""The declared o_t / p_t layout (``envs.layout``): widths add up, block errors name the block,
and — in both task implementations — each named block holds the quantity it is named after."""

import numpy as np
import pytest

import envs
from envs.layout import TaskLayout


def test_slices_tile_the_vectors_and_match_the_dims():
    layout = TaskLayout.build(12, 4, ("trunk", "FL_thigh"), 8, 0.02)
    for which, dim in (("observation", layout.obs_dim), ("privileged", layout.priv_dim)):
        sl = list(layout.slices(which).values())
        assert sl[0].start == 0 and sl[-1].stop == dim
        assert all(a.stop == b.start for a, b in zip(sl, sl[1:]))
    # hand count: 3 + 3 + 3 + 12 + 12 + 3·(12 + 12) + 12 + 12 + 4 + 4 = 137
    assert layout.obs_dim == 137
    assert layout.priv_dim == 1 + 1 + 3 + 2 + 4 + 4 + 4 + 4 * 8
    assert layout.history == (1, 2, 3)
    assert TaskLayout.build(12, 4, (), 8, 0.01).history == (2, 4, 6)  # 100 Hz: 0.02 s = 2 steps


def test_concat_names_a_missing_or_misshapen_block():
    layout = TaskLayout.build(2, 2, ("trunk",), 1, 0.02)
    parts = {b.name: np.zeros((3, b.width)) for b in layout.privileged}
    assert layout.concat("privileged", parts).shape == (3, layout.priv_dim)
    with pytest.raises(KeyError, match="air_time"):
        layout.concat("privileged", {k: v for k, v in parts.items() if k != "air_time"})
    with pytest.raises(ValueError, match="'height_scan' has width 5, the layout says 2"):
        layout.concat("privileged", {**parts, "height_scan": np.zeros((3, 5))})
    with pytest.raises(ValueError, match="which must be"):
        layout.slices("action")


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_each_block_holds_what_it_is_named_after(kernel):
    core = envs.LocomotionCore(envs.LocomotionConfig(num_envs=4, task_kernel=kernel, seed=2))
    core.reset()
    rng = np.random.default_rng(0)
    for _ in range(7):
        out = core.step(rng.normal(0, 0.3, (4, core.nj)))
    o, p, s = out["observation"], out["privileged"], out["signals"]
    so, sp = core.layout.slices("observation"), core.layout.slices("privileged")
    np.testing.assert_array_equal(o[:, so["command"]], core.command.astype(o.dtype))
    np.testing.assert_allclose(o[:, so["angular_velocity"]], s["base_ang_vel"], rtol=1e-6)
    np.testing.assert_allclose(o[:, so["joint_pos"]] + core.q_nominal, s["joint_pos"], atol=1e-6)
    np.testing.assert_allclose(o[:, so["joint_vel"]], s["joint_vel"], rtol=1e-6, atol=1e-6)
    phase = 2 * np.pi * core.cfg.gait_frequency * core.episode_time[:, None] + core.phase_offsets
    np.testing.assert_allclose(o[:, so["phase_sin"]], np.sin(phase), atol=1e-6)
    np.testing.assert_allclose(o[:, so["action_t-1"]], core.action_hist[:, 0], atol=1e-6)
    np.testing.assert_allclose(p[:, sp["base_linear_velocity"]], s["base_lin_vel"], rtol=1e-6)
    np.testing.assert_allclose(p[:, sp["foot_clearance"]], s["foot_clearance"], atol=1e-6)
    height = s["com_frame"][:, 0] * core.nominal_height
    np.testing.assert_allclose(p[:, sp["base_height"]][:, 0], height, rtol=1e-5)
    np.testing.assert_array_equal(p[:, sp["body_contact"]], s["body_contact"].astype(p.dtype))


@pytest.mark.parametrize("robot", sorted(envs.ROBOTS))
def test_task_layout_without_an_env_equals_the_envs_layout(robot):
    """Read from the uncompiled MjSpec (contact bodies = the watched geoms' parents), the layout
    equals the one the env builds from its compiled model (geom → body ids)."""
    cfg = envs.LocomotionConfig(robot=robot, num_envs=1, height_scan_points=5, decimation=2)
    core = envs.LocomotionCore(cfg)
    layout = envs.task_layout(cfg)
    assert layout == core.layout
    assert layout.contact_bodies == core.index.contact_bodies
    assert (layout.n_joints, layout.n_legs) == (core.nj, core.nl)
    assert len(layout.contact_bodies) == core.index.geom_to_body.shape[1] >= 1


def test_task_layout_on_terrain_ignores_the_height_field():
    cfg = envs.LocomotionConfig(num_envs=1, terrain="mixed")
    assert envs.task_layout(cfg) == envs.LocomotionCore(cfg).layout
