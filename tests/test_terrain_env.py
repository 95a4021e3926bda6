"""The legged env on generated terrain: robots rest on every type, heights are MuJoCo's own."""

import mujoco
import numpy as np
import pytest

from envs import LocomotionConfig, LocomotionCore
from envs.robots import FLOOR_GEOM
from envs.terrain import TERRAINS


@pytest.mark.parametrize("terrain", sorted(TERRAINS))
def test_robot_rests_on_each_terrain_type_at_stage_1_for_2_s(terrain):
    core = LocomotionCore(
        LocomotionConfig(num_envs=2, terrain=terrain, terrain_stage=1, init_noise=0.0)
    )
    core.reset()
    for _ in range(int(2.0 / core.cfg.policy_dt)):
        out = core.step(np.zeros((2, core.nj)))
        # feet never sink more than 1 cm into the ground, nothing else touches it, nobody falls
        assert out["signals"]["foot_height"].min() > -0.01, terrain
        assert not out["signals"]["body_contact"].any(), terrain
        assert not out["terminated"].any(), terrain
    height_ratio = out["signals"]["com_frame"][:, 0]
    assert (np.abs(height_ratio - 1.0) < 0.1).all(), (terrain, height_ratio)
    assert core.instability_count == 0


def test_terrain_height_equals_mujoco_ray_under_each_env():
    core = LocomotionCore(LocomotionConfig(num_envs=4, terrain="mixed", terrain_stage=9))
    core.reset()
    m, d = core.model, mujoco.MjData(core.model)
    mujoco.mj_forward(m, d)
    floor = m.geom(FLOOR_GEOM).id
    rng = np.random.default_rng(0)
    xy = core._spawn_xy[:, None, :] + rng.uniform(-3.5, 3.5, (4, 25, 2))
    ours = core.terrain_height(xy)
    geomid = np.array([-1], dtype=np.int32)
    for p, h in zip(xy.reshape(-1, 2), ours.reshape(-1)):
        # cast straight down onto the ground geom only (geomgroup filter would also work)
        dist = mujoco.mj_ray(
            m, d, np.array([p[0], p[1], 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid
        )
        assert geomid[0] == floor
        # the same triangulated surface MuJoCo collides with: float32 hfield data, ~1e-7 m apart
        assert 5.0 - dist == pytest.approx(h, abs=1e-5)
    assert ours.std() > 0.01  # the stage-9 mix is far from flat


def test_spawn_positions_are_distinct_tiles_and_bad_terrain_names_the_field():
    core = LocomotionCore(LocomotionConfig(num_envs=3, terrain="stairs", terrain_stage=2))
    core.reset()
    base_xy = core.state[:, 1:3]
    assert np.allclose(base_xy, core._spawn_xy)
    assert len({tuple(np.round(p, 3)) for p in base_xy}) == 3
    with pytest.raises(ValueError, match="LocomotionConfig.terrain"):
        LocomotionCore(LocomotionConfig(terrain="lava"))
    with pytest.raises(ValueError, match="LocomotionConfig.terrain_stage"):
        LocomotionCore(LocomotionConfig(terrain="stairs", terrain_stage=10))
