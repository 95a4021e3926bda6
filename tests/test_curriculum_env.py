"""The terrain curriculum inside the env: tiles regenerated per reset at curriculum stages,
MuJoCo's surface = the query map, caps raised by scripted traversability, state round-trip."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from envs import LocomotionConfig, LocomotionCore
from envs.robots import FLOOR_GEOM
from envs.terrain import generate, grid_shape

N = 5


def _core(**kw):
    cfg = LocomotionConfig(num_envs=N, terrain="mixed", terrain_curriculum="curriculum",
                           curriculum_window=2, seed=3, **kw)  # fmt: skip
    core = LocomotionCore(cfg)
    core.reset()
    return core


def _ray_heights(core, env, pts):
    m = core.model if core.physics.env_models is None else core.physics.env_models[env]
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    geomid = np.array([-1], dtype=np.int32)
    out = []
    for p in pts:
        dist = mujoco.mj_ray(
            m, d, np.array([p[0], p[1], 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid
        )
        assert geomid[0] == m.geom(FLOOR_GEOM).id
        out.append(5.0 - dist)
    return np.array(out)


def test_caps_start_at_zero_so_every_first_tile_is_flat():
    core = _core()
    assert (core.curriculum.caps == 0).all() and (core.tiles.tile_stage == 0).all()
    assert np.abs(core.terrain.heights).max() == 0.0


def test_reset_tiles_follow_the_caps_and_match_mujoco_surface():
    core = _core()
    state = core.curriculum.state_dict()
    state["caps"] = {t: 6 for t in core.tiles.types}
    core.curriculum.load_state_dict(state)
    core.reset()
    assert (core.tiles.tile_stage <= 6).all() and core.tiles.tile_stage.max() > 0
    shape = grid_shape((8.0, 8.0), 0.05)
    rng = np.random.default_rng(0)
    for k in range(N):
        # the tile is the generator's map for (type, stage) from its own seeded stream
        want = generate(core.tiles.types[core.tiles.tile_type[k]], int(core.tiles.tile_stage[k]), 10, shape=shape,
                        resolution=0.05, rng=np.random.default_rng([3, 7919, k, int(core.tiles.tile_episode[k])]))  # fmt: skip
        col, row = k % core.tiles.cols, k // core.tiles.cols
        nx, ny = shape
        got = core.terrain.heights[col * nx : (col + 1) * nx, row * ny : (row + 1) * ny]
        np.testing.assert_allclose(got, np.clip(want, *core.tiles.z_range))
        pts = core._spawn_xy[k] + rng.uniform(-3.5, 3.5, (15, 2))
        np.testing.assert_allclose(_ray_heights(core, k, pts), core.terrain_height(pts), atol=0.01)
        # the robot spawned on its new tile, just above the ground
        base = core.state[k, 1:4]
        assert base[2] > core.terrain_height(base[None, :2])[0]


def test_scripted_traversability_raises_and_holds_the_caps():
    core = _core()
    assert (core.tiles.tile_stage == 0).all()
    t0 = core.tiles.tile_type.copy()
    # two finished episodes at the cap (window 2) with score 0.9 > 0.8 per type → cap 0 → 1
    for _ in range(2):
        at_cap = core.tiles.tile_stage == core.curriculum.caps[core.tiles.tile_type]
        core.trav_sum[:] = 0.9 * 100
        core.trav_count[:] = 100
        core.reset(at_cap)
    raised = {core.tiles.types[t] for t in np.unique(t0)}
    for t in core.tiles.types:
        assert core.curriculum.cap(t) <= 1
    assert any(core.curriculum.cap(t) == 1 for t in raised)
    # low scores at the cap hold the caps
    caps = core.curriculum.caps.copy()
    for _ in range(4):
        core.trav_sum[:] = 0.5 * 100
        core.trav_count[:] = 100
        core.reset()
    np.testing.assert_array_equal(core.curriculum.caps, caps)


def test_curriculum_state_and_tiles_roundtrip_through_state_dict():
    core = _core()
    state = core.curriculum.state_dict()
    state["caps"] = {t: 4 for t in core.tiles.types}
    core.curriculum.load_state_dict(state)
    core.reset()
    snap = core.state_dict()
    other = LocomotionCore(replace(core.cfg, seed=3))
    other.reset()
    other.load_state_dict(snap)
    np.testing.assert_array_equal(other.terrain.heights, core.terrain.heights)
    np.testing.assert_array_equal(other.model.hfield_data, core.model.hfield_data)
    assert other.curriculum.state_dict() == core.curriculum.state_dict()
    # what recipes/evaluate.py reads from a checkpoint's env state: the reached caps
    assert LocomotionCore.curriculum_state(snap)["caps"] == {t: 4 for t in core.tiles.types}
    flat = LocomotionCore(LocomotionConfig(num_envs=2))
    assert LocomotionCore.curriculum_state(flat.state_dict()) is None
    assert LocomotionCore.curriculum_state(None) is None
    a = np.zeros((N, core.nj))
    np.testing.assert_array_equal(core.step(a)["privileged"], other.step(a)["privileged"])


def test_uniform_mode_spans_all_stages_and_bad_settings_name_the_field():
    core = LocomotionCore(
        LocomotionConfig(num_envs=40, terrain="hills", terrain_curriculum="uniform", seed=1)
    )
    core.reset()
    assert core.tiles.tile_stage.max() >= 7 and core.tiles.tile_stage.min() <= 2
    with pytest.raises(ValueError, match="terrain_curriculum"):
        LocomotionConfig(terrain="flat", terrain_curriculum="curriculum").validate()
    with pytest.raises(ValueError, match="terrain_curriculum"):
        LocomotionConfig(terrain="hills", terrain_curriculum="sometimes").validate()
    with pytest.raises(ValueError, match="curriculum_threshold"):
        LocomotionConfig(
            terrain="hills", terrain_curriculum="curriculum", curriculum_threshold=1.5
        ).validate()


@pytest.mark.parametrize("curriculum", ["off", "curriculum"])
def test_per_env_models_hold_only_their_own_tile_and_match_the_queries(curriculum):
    from envs import DomainRandomization

    cfg = LocomotionConfig(num_envs=4, terrain="mixed", terrain_stage=4, terrain_curriculum=curriculum,
                           randomization=DomainRandomization(ground_friction=(0.5, 1.0)), seed=2)  # fmt: skip
    core = LocomotionCore(cfg)
    if curriculum == "curriculum":
        state = core.curriculum.state_dict()
        state["caps"] = {t: 5 for t in core.tiles.types}
        core.curriculum.load_state_dict(state)
    core.reset()
    nx, ny = core.tiles.shape
    rng = np.random.default_rng(1)
    heights = []
    for k in range(4):
        m = core.physics.env_models[k]
        assert m.hfield_nrow[0] * m.hfield_ncol[0] == nx * ny  # one tile, not all N
        pts = rng.uniform(-3.5, 3.5, (12, 2))  # env k's own world, centred on its tile
        want = core.terrain_height(pts[None], rows=np.array([k]))[0]
        np.testing.assert_allclose(_ray_heights(core, k, pts), want, atol=0.01)
        heights.append(want)
        assert core.state[k, 3] > core.terrain_height(core.state[k, 1:3][None], np.array([k]))[0]
    assert np.std(np.concatenate(heights)) > 0.005  # the tiles are not flat
