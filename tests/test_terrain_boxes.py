"""Stepped terrain as box geoms (``terrain_ground="boxes"``, ``envs.terrain.boxes``).

References: the map itself (the union of the boxes' tops, brute force), MuJoCo's compiler (the
bounding-volume tree it builds; a model compiled from the same boxes, stepped bit for bit alike),
``mj_ray`` (the heights the task queries), and the height-field env (body contact on the same
scripted falls and kneels)."""

import mujoco
import numpy as np
import pytest

from envs import LocomotionConfig, LocomotionCore
from envs.terrain import sphere_contact
from envs.terrain.boxes import BoxPool, box_cover, refit_body_bvh, tile_boxes
from envs.terrain.generators import generate, grid_shape
from envs.terrain.tiles import STEPPED

RES = 0.05
SHAPE = grid_shape((8.0, 8.0), RES)


@pytest.mark.parametrize("terrain", STEPPED)
@pytest.mark.parametrize("stage", [1, 9])
def test_the_union_of_the_boxes_has_the_map_as_its_top(terrain, stage):
    h = generate(terrain, stage, shape=SHAPE, resolution=RES, rng=np.random.default_rng(stage))
    rects, tops = box_cover(h)
    top = np.full(h.shape, -np.inf)
    for (i0, j0, i1, j1), v in zip(rects, tops):
        block = h[i0 : i1 + 1, j0 : j1 + 1]
        assert block.min() == v  # a box never reaches over a lower node
        top[i0 : i1 + 1, j0 : j1 + 1] = np.maximum(top[i0 : i1 + 1, j0 : j1 + 1], v)
    np.testing.assert_array_equal(top, h)
    # the compiled loop is the Python one
    r2, t2 = box_cover(h[:60, :60], compiled=False)
    r1, t1 = box_cover(h[:60, :60])
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(t1, t2)
    # as boxes: node (i, j) owns the square around it, every box reaches 0.2 m below the map
    boxes = tile_boxes(h, RES, (-4.0, -4.0))
    assert len(boxes) == len(rects)
    np.testing.assert_allclose(boxes[:, 2] - boxes[:, 5], h.min() - 0.2)
    lo_x = boxes[:, 0] - boxes[:, 3]
    np.testing.assert_allclose(np.sort(lo_x)[0], -4.0 - RES / 2)


def test_a_flat_map_is_one_box_and_platforms_are_one_box_each():
    rects, tops = box_cover(np.zeros((7, 5)))
    assert rects.tolist() == [[0, 0, 6, 4]] and tops.tolist() == [0.0]
    h = np.kron(np.array([[0.1, 0.3], [0.2, 0.0]]), np.ones((3, 3)))  # four 3 × 3 platforms
    rects, tops = box_cover(h)
    # by hand, lowest first: 0.0 spans the map (every node is ≥ 0); 0.1 grows along y over the
    # 0.3 platform, then down x until the 0.0 platform stops it; 0.2 and 0.3 cover themselves
    assert rects.tolist() == [[0, 0, 5, 5], [0, 0, 2, 5], [3, 0, 5, 2], [0, 3, 2, 5]]
    assert tops.tolist() == [0.0, 0.1, 0.2, 0.3]


def _world_boxes_xml(boxes, extra=""):
    geoms = "".join(
        f'<geom type="box" pos="{b[0]} {b[1]} {b[2]}" size="{b[3]} {b[4]} {b[5]}"/>' for b in boxes
    )
    return f"<mujoco><worldbody>{geoms}{extra}</worldbody></mujoco>"


def test_refit_reproduces_the_tree_mujoco_compiles():
    rng = np.random.default_rng(0)
    boxes = np.column_stack([rng.uniform(-3, 3, (40, 3)), rng.uniform(0.05, 0.4, (40, 3))])
    rotated = '<geom type="box" pos="1 2 0.3" size="0.3 0.1 0.05" euler="0.3 0.2 0.9"/>'
    m = mujoco.MjModel.from_xml_string(_world_boxes_xml(boxes, rotated))
    compiled = m.bvh_aabb.copy()
    m.bvh_aabb[:] = 0.0
    refit_body_bvh(m, 0)
    np.testing.assert_allclose(m.bvh_aabb, compiled, atol=1e-9)


def _go1_on(boxes: np.ndarray | None, pool: BoxPool | None, cfg: LocomotionConfig):
    from envs import get_robot
    from envs.robots import build_mjcf

    spec = build_mjcf(get_robot(cfg.robot), timestep=cfg.sim_dt, floor=False, **cfg.solver)
    if pool is not None:
        pool.add_to(spec, friction=1.0)
        m = spec.compile()
        pool.write(m, pool.geom_ids(m), boxes)
        return m
    for b in boxes:
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, pos=b[:3], size=b[3:],
                                friction=[1.0, 0.005, 0.0001])  # fmt: skip
    return spec.compile()


def test_boxes_written_at_run_time_step_exactly_like_boxes_compiled_in():
    cfg = LocomotionConfig().validate()
    h = generate("discrete_hills", 9, shape=SHAPE, resolution=RES, rng=np.random.default_rng(3))
    boxes = tile_boxes(h, RES, (-4.0, -4.0))
    pool = BoxPool(len(boxes) + 50, (8.0, 8.0))
    written, compiled = _go1_on(boxes, pool, cfg), _go1_on(boxes, None, cfg)
    z0 = float(h[80, 80])
    finals, ncons = [], []
    for m in (written, compiled):
        from envs.robots import home_qpos

        d = mujoco.MjData(m)
        d.qpos[:] = home_qpos(m)
        d.qpos[2] += z0
        act = [m.actuator(i).trnid[0] for i in range(m.nu)]
        q0 = d.qpos[[m.jnt_qposadr[j] for j in act]].copy()
        rng, ncon = np.random.default_rng(0), 0
        for k in range(1500):
            if k % cfg.decimation == 0:
                d.ctrl[:] = q0 + cfg.action_scale * rng.normal(0.0, 0.5, m.nu)
            mujoco.mj_step(m, d)
            ncon += d.ncon
        finals.append(d.qpos.copy())
        ncons.append(ncon)
    np.testing.assert_array_equal(finals[0], finals[1])
    assert ncons[0] == ncons[1] > 1500  # the robot stood on the boxes throughout
    # a tile with more boxes than the pool is refused, naming both counts
    with pytest.raises(ValueError, match=f"needs {len(boxes)} boxes, the pool holds 10"):
        BoxPool(10, (8.0, 8.0)).write(written, pool.geom_ids(written)[:10], boxes)


def test_env_heights_are_mujoco_rays_on_boxes_and_on_the_field():
    core = LocomotionCore(LocomotionConfig(num_envs=5, terrain="mixed", terrain_stage=9,
                                           terrain_ground="boxes"))  # fmt: skip
    core.reset()
    types = [core.tiles.types[t] for t in core.tiles.tile_type]
    assert core.tiles.boxed.tolist() == [t in STEPPED for t in types] and "hills" in types
    ground = set(core.physics.ground_geoms.tolist())
    assert core.tiles.box_fallbacks == 0
    rng = np.random.default_rng(0)
    geomid = np.array([-1], dtype=np.int32)
    for k in range(5):
        m = core.physics.models[k]
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)  # the robot at the model's default pose: rays far from it
        w = core.tiles.window_half - 0.05  # boxes exist in the window around the robot (at spawn)
        xy = core.tiles.window[k] + rng.uniform(-w, w, (60, 2))
        xy = xy[np.linalg.norm(xy, axis=1) > 0.8]
        ours = core.terrain_height(xy[None], np.array([k]))[0]
        for p, z in zip(xy, ours):
            dist = mujoco.mj_ray(m, d, np.array([p[0], p[1], 5.0]), np.array([0.0, 0.0, -1.0]),
                                 None, 1, -1, geomid)  # fmt: skip
            assert int(geomid[0]) in ground, (types[k], p)
            assert 5.0 - dist == pytest.approx(z, abs=1e-5), (types[k], p)
        assert ours.std() > 0.01 or types[k] == "inclining_steps"


def test_the_box_window_follows_the_robot_across_the_tile():
    core = LocomotionCore(LocomotionConfig(num_envs=2, terrain="steps", terrain_stage=9,
                                           terrain_ground="boxes", init_noise=0.0))  # fmt: skip
    core.reset()
    assert np.abs(core.tiles.window).max() == 0.0  # at the spawn point
    pool = core.tiles.pool
    used = [int(core.physics.models[k].geom_contype[core.tiles._pool_ids].sum()) for k in (0, 1)]
    assert 0 < max(used) <= pool.size and core.tiles.box_fallbacks == 0
    # env 0's robot carried 2.6 m along x and 1.1 m along −y (farther than the window's reach)
    core.state[0, 1:3] = [2.6, -1.1]
    core.state[0, 3] += 0.15
    core.step(np.zeros((2, core.nj)))
    np.testing.assert_allclose(core.tiles.window[0], [2.6, -1.1], atol=0.05)
    assert np.abs(core.tiles.window[1]).max() < core.tiles.RECENTRE  # env 1 stayed
    m = core.physics.models[0]
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ground, geomid = set(core.physics.ground_geoms.tolist()), np.array([-1], dtype=np.int32)
    w = core.tiles.window_half - 0.05
    xy = core.tiles.window[0] + np.random.default_rng(1).uniform(-w, w, (40, 2))
    ours = core.terrain_height(xy[None], np.array([0]))[0]
    for p, z in zip(xy, ours):
        dist = mujoco.mj_ray(m, d, np.array([p[0], p[1], 5.0]), np.array([0.0, 0.0, -1.0]),
                             None, 1, -1, geomid)  # fmt: skip
        assert int(geomid[0]) in ground, p  # the model's robot is at its origin, far away
        assert 5.0 - dist == pytest.approx(z, abs=1e-5), p
    assert ours.std() > 0.01


@pytest.mark.parametrize("pose", ["on_back", "on_side", "kneel", "stand"])
@pytest.mark.parametrize("new", ["boxes", "closest"])
def test_body_contact_on_the_new_grounds_equals_the_field_on_scripted_falls_and_kneels(pose, new):
    """On the stairs' 1 m landing (flat under the robot either way) the same start and PD
    targets give the same body-contact flags on MuJoCo's field (one foot contact per prism) as
    on the boxes, or on the field with one contact per touching face (``hfield_contacts=
    "closest"``): step by step once the robot has settled (the last 0.5 s); while it falls or
    kneels, onsets may differ by a step or two (the field's several contacts per foot settle it
    0.5 mm higher): ≤ 1 % of the flags, all in the first 0.5 s, and the same bodies touch."""
    flags = {}
    for ground in ("hfield", new):
        sphere_contact.uninstall()  # the table is process-wide: each run sets its own mode
        core = LocomotionCore(LocomotionConfig(
            num_envs=1, terrain="stairs", terrain_stage=9, init_noise=0.0,
            terrain_ground="boxes" if ground == "boxes" else "hfield",
            hfield_contacts="closest" if ground == "closest" else "mujoco"))  # fmt: skip
        core.reset()
        q0, target = core.q_nominal.copy(), core.q_nominal.copy()
        if pose in ("on_back", "on_side"):  # dropped from 10 cm higher, rolled 180° or 90°
            roll = np.pi if pose == "on_back" else np.pi / 2
            core.state[0, 4:8] = [np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0]
            core.state[0, 3] += 0.1
        elif pose == "kneel":  # every knee folded: the legs touch down as the trunk sinks
            target = q0 + np.tile([0.0, 0.6, -1.2], core.nj // 3)
        seq = []
        for _ in range(int(1.5 / core.cfg.policy_dt)):
            out = core.step(((target - q0) / core.cfg.action_scale)[None])
            seq.append(out["signals"]["body_contact"][0].copy())
        flags[ground] = np.array(seq, dtype=bool)
    sphere_contact.uninstall()
    a, b = flags["hfield"], flags[new]
    settle = int(round(0.5 / core.cfg.policy_dt))
    np.testing.assert_array_equal(b[-settle:], a[-settle:])
    assert (a != b).mean() <= 0.01 and not (a != b)[settle:].any()
    np.testing.assert_array_equal(b.any(0), a.any(0))
    resting = dict(zip(core.contact_bodies, a[-settle:].any(0)))
    expected = {"on_back": {"trunk"}, "on_side": {"FR_thigh", "RR_thigh"}}.get(pose, set())
    assert {k for k, v in resting.items() if v} == expected
    assert a.any() == (pose != "stand")


@pytest.mark.parametrize("terrain", ["flat", "hills"])
def test_boxes_without_a_stepped_type_name_the_field(terrain):
    with pytest.raises(ValueError, match=r"^LocomotionConfig.terrain_ground: 'boxes' builds the"):
        LocomotionConfig(terrain=terrain, terrain_ground="boxes").validate()


def test_randomised_friction_and_priority_reach_every_box():
    from envs.randomization import DomainRandomization

    core = LocomotionCore(LocomotionConfig(
        num_envs=3, terrain="steps", terrain_stage=5, terrain_ground="boxes",
        randomization=DomainRandomization(ground_friction=(0.4, 1.25))))  # fmt: skip
    core.reset()
    ground = core.physics.ground_geoms
    assert len(ground) == 1 + core.tiles.pool.size
    for k in range(3):
        m = core.physics.models[k]
        np.testing.assert_array_equal(m.geom_friction[ground, 0],
                                      core.randomization.ground_friction[k])  # fmt: skip
        # the ground decides a contact's friction: its priority is above every robot geom's
        robot = np.setdiff1d(np.arange(m.ngeom), ground)
        assert m.geom_priority[ground].min() > m.geom_priority[robot].max()
    assert len(set(core.randomization.ground_friction.tolist())) == 3


def test_the_field_view_shows_the_tile_for_rendering_and_restores_the_model():
    core = LocomotionCore(LocomotionConfig(num_envs=2, terrain="stairs", terrain_stage=9,
                                           terrain_ground="boxes"))  # fmt: skip
    core.reset()
    m, floor, ids = core.physics.models[0], core.physics.floor, core.tiles._pool_ids
    before = (m.geom_pos.copy(), m.geom_rgba.copy(), m.bvh_aabb.copy())
    with core.tiles.field_view(m, 0, floor):
        assert m.geom_pos[floor, 2] == core.tiles._field_z and (m.geom_rgba[ids, 3] == 0).all()
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)  # what the renderer draws: the stairs on the field, in place
        assert d.geom_xpos[floor, 2] == pytest.approx(core.tiles._field_z)
    for a, b in zip(before, (m.geom_pos, m.geom_rgba, m.bvh_aabb)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("curriculum", ["off", "curriculum"])
def test_a_restored_box_terrain_env_continues_bit_for_bit(curriculum):
    cfg = LocomotionConfig(num_envs=3, terrain="mixed", terrain_stage=6, terrain_ground="boxes",
                           terrain_curriculum=curriculum, seed=3)  # fmt: skip
    a = LocomotionCore(cfg)
    a.reset()
    a.state[:, 1:3] += [[1.3, 0.0], [0.0, -0.9], [0.7, 0.7]]  # every window must move
    a.state[:, 3] += 0.2
    rng = np.random.default_rng(0)
    for _ in range(30):
        a.step(rng.normal(0.0, 0.5, (3, a.nj)))
    assert (np.abs(a.tiles.window).max(1) > 0.3).sum() >= 2
    saved = a.state_dict()
    b = LocomotionCore(cfg)
    b.load_state_dict(saved)
    np.testing.assert_array_equal(b.tiles.window, a.tiles.window)
    for _ in range(20):
        act = rng.normal(0.0, 0.5, (3, a.nj))
        oa, ob = a.step(act), b.step(act)
        np.testing.assert_array_equal(ob["privileged"], oa["privileged"])
        np.testing.assert_array_equal(ob["reward"], oa["reward"])
    np.testing.assert_array_equal(b.state, a.state)
