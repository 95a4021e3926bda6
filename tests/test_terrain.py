"""Terrain: generators match their parameters, height queries match MuJoCo, curriculum rules."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from envs.terrain import (
    TERRAINS,
    HeightField,
    TerrainCurriculum,
    add_hfield,
    discrete_hills,
    generate,
    hills,
    inclining_steps,
    stage_params,
    stairs,
    steps,
    tile_maps,
)

RES = 0.05
SHAPE = (121, 101)  # 6 m × 5 m, deliberately not square
N_STAGES = 10
TYPES = list(TERRAINS)


def _runs(line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run lengths (nodes) and run values of a 1-D array of piecewise-constant levels."""
    change = np.flatnonzero(np.diff(line) != 0) + 1
    starts = np.r_[0, change]
    lengths = np.diff(np.r_[starts, line.size])
    return lengths, line[starts]


def _mujoco_heights(field: HeightField, xy: np.ndarray) -> np.ndarray:
    """Heights that MuJoCo sees: vertical rays from above onto the hfield built by add_hfield."""
    spec = mujoco.MjSpec()
    add_hfield(spec, field, name="terrain")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    top = float(field.heights.max()) + 1.0
    geomid = np.zeros(1, np.int32)
    down = np.array([0.0, 0.0, -1.0])
    out = np.empty(len(xy))
    for k, (x, y) in enumerate(xy):
        dist = mujoco.mj_ray(model, data, np.array([x, y, top]), down, None, 1, -1, geomid)
        assert dist >= 0 and geomid[0] == 0, "ray missed the terrain"
        out[k] = top - dist
    return out


# ----------------------------------------------------------------------------- stages
@pytest.mark.parametrize("terrain", TYPES)
@pytest.mark.parametrize("n_stages", [2, N_STAGES])
def test_stage_zero_is_exactly_flat(terrain, n_stages):
    for seed in range(3):
        h = generate(
            terrain, 0, n_stages, shape=SHAPE, resolution=RES, rng=np.random.default_rng(seed)
        )
        assert h.shape == SHAPE and h.dtype == np.float64
        assert np.all(h == 0.0)


@pytest.mark.parametrize("terrain", TYPES)
def test_stage_params_are_linear_from_low_to_high(terrain):
    t = TERRAINS[terrain]
    assert stage_params(terrain, 0, N_STAGES) == t.low
    assert t.low[0] == 0.0 and t.high[0] > 0
    np.testing.assert_allclose(stage_params(terrain, N_STAGES - 1, N_STAGES), t.high)
    mid = np.array(stage_params(terrain, 3, 7))
    np.testing.assert_allclose(mid, np.array(t.low) + (np.array(t.high) - t.low) * 0.5)
    first = [stage_params(terrain, s, N_STAGES)[0] for s in range(N_STAGES)]
    assert np.all(np.diff(first) > 0), "the height parameter must grow with the stage"
    with pytest.raises(ValueError):
        stage_params(terrain, N_STAGES, N_STAGES)
    with pytest.raises(ValueError):
        stage_params(terrain, -1, N_STAGES)


def test_stage_ranges_fit_a_small_quadruped():
    assert 0.12 <= TERRAINS["stairs"].high[0] <= 0.15
    assert all(t.high[0] <= 0.15 for t in TERRAINS.values())


@pytest.mark.parametrize("terrain", TYPES)
def test_same_seed_same_map(terrain):
    a = generate(terrain, 5, shape=SHAPE, resolution=RES, rng=np.random.default_rng(7))
    b = generate(terrain, 5, shape=SHAPE, resolution=RES, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------- statistics
@pytest.mark.parametrize("amplitude", [0.02, 0.1])
def test_hills_amplitude_and_roughness(amplitude):
    for seed in range(3):
        smooth = hills(amplitude, 0.0, shape=SHAPE, resolution=RES, rng=np.random.default_rng(seed))
        # amplitude = half the peak-to-peak of the smooth part (exact; the brief asks for 5%)
        assert smooth.min() == pytest.approx(-amplitude, rel=1e-9)
        assert smooth.max() == pytest.approx(amplitude, rel=1e-9)
        # smooth: neighbouring nodes (5 cm apart) differ by far less than the amplitude
        assert np.abs(np.diff(smooth, axis=0)).max() < 0.1 * amplitude
        r = 0.03
        rough = hills(amplitude, r, shape=SHAPE, resolution=RES, rng=np.random.default_rng(seed))
        diff = rough - smooth  # same seed: same smooth part, roughness added on top
        assert np.abs(diff).max() <= r + 1e-12
        assert np.abs(diff).max() >= 0.95 * r
        assert diff.std() == pytest.approx(r / np.sqrt(3) * 0.75, rel=0.25)  # bilinear shrinks it
        assert rough.max() - rough.min() <= 2 * (amplitude + r) + 1e-12


@pytest.mark.parametrize(("height", "block_size"), [(0.1, 0.4), (0.05, 1.0), (0.08, 0.33)])
def test_discrete_hills_heights_and_block_sizes(height, block_size):
    h = discrete_hills(
        height, block_size, shape=SHAPE, resolution=RES, rng=np.random.default_rng(1)
    )
    assert np.abs(h).max() <= height
    b = int(round(block_size / RES))
    lo = -(-b // 2)
    n_blocks = 0
    block_heights = []
    for ci in range(SHAPE[0] // b):  # full cells only
        for cj in range(SHAPE[1] // b):
            cell = h[ci * b : (ci + 1) * b, cj * b : (cj + 1) * b]
            mask = cell != 0
            ii, jj = np.nonzero(mask)
            sx, sy = ii.max() - ii.min() + 1, jj.max() - jj.min() + 1
            assert mask.sum() == sx * sy, "a block must be one filled rectangle"
            assert lo <= sx <= b and lo <= sy <= b
            assert abs(sx * RES - block_size) <= block_size / 2 + RES
            vals = cell[mask]
            assert np.all(vals == vals[0]), "a block has one height"
            block_heights.append(vals[0])
            n_blocks += 1
    assert n_blocks >= 10
    block_heights = np.array(block_heights)
    assert block_heights.min() < -0.5 * height and block_heights.max() > 0.5 * height


@pytest.mark.parametrize(("height", "width"), [(0.12, 0.3), (0.05, 0.8), (0.1, 0.37)])
def test_steps_platforms(height, width):
    h = steps(height, width, shape=SHAPE, resolution=RES, rng=np.random.default_rng(2))
    assert h.min() >= 0 and h.max() <= height
    w = int(round(width / RES))
    assert abs(w * RES - width) <= RES / 2 + 1e-12
    for axis, line_idx in ((0, SHAPE[1] // 2), (1, SHAPE[0] // 2), (0, 3)):
        line = h[:, line_idx] if axis == 0 else h[line_idx, :]
        lengths, _ = _runs(line)
        assert np.all(lengths[1:-1] == w), "interior platforms are exactly w nodes wide"
        assert np.all(lengths[[0, -1]] <= w)
    # square platforms: the map is constant on each w×w platform → pattern of a block matrix
    cx, cy = SHAPE[0] // 2, SHAPE[1] // 2
    i0, j0 = cx - w // 2, cy - w // 2  # the centre platform
    centre = h[i0 : i0 + w, j0 : j0 + w]
    assert np.all(centre == centre[0, 0])
    assert h[i0 - 1, cy] != centre[0, 0] and h[i0 + w, cy] != centre[0, 0]
    # the whole map is a grid of w×w platforms aligned with the centre one (edges cropped)
    bi = np.floor_divide(np.arange(SHAPE[0]) - i0, w)
    bj = np.floor_divide(np.arange(SHAPE[1]) - j0, w)
    rep_i, rep_j = np.maximum(i0 + bi * w, 0), np.maximum(j0 + bj * w, 0)
    np.testing.assert_array_equal(h, h[rep_i[:, None], rep_j[None, :]])
    assert len(np.unique(h)) == len(np.unique(bi)) * len(np.unique(bj))  # one level each


def _check_staircase_line(line, step_height, step_width, sign=1.0):
    d = np.diff(line)
    risers = d[d != 0]
    assert len(risers) >= 3
    np.testing.assert_allclose(risers, sign * step_height, atol=1e-3)  # every riser, ±1 mm
    np.testing.assert_allclose(risers, sign * step_height, rtol=1e-12)  # (in fact exact)
    lengths, _ = _runs(line)
    treads = lengths[1:-1] * RES  # interior treads, in metres (riser midpoint to midpoint)
    assert np.all(np.abs(treads - step_width) <= RES + 1e-12), treads


@pytest.mark.parametrize("stage", [1, 4, N_STAGES - 1])
def test_inclining_steps_risers_and_treads(stage):
    sh, sw = stage_params("inclining_steps", stage, N_STAGES)
    h = inclining_steps(sh, sw, shape=SHAPE, resolution=RES)
    assert np.all(h == h[:, :1]), "constant across y"
    assert np.all(np.diff(h[:, 0]) >= 0), "monotonic along +x"
    _check_staircase_line(h[:, 0], sh, sw)
    assert h[SHAPE[0] // 2, 0] == 0.0, "centre tread at height 0"
    _check_staircase_line(inclining_steps(0.1, 0.33, shape=SHAPE, resolution=RES)[:, 0], 0.1, 0.33)


@pytest.mark.parametrize("stage", [1, 5, N_STAGES - 1])
@pytest.mark.parametrize("direction", ["up", "down"])
def test_stairs_risers_and_treads(stage, direction):
    sh, sw = stage_params("stairs", stage, N_STAGES)
    h = stairs(sh, sw, shape=SHAPE, resolution=RES, direction=direction)
    sign = 1.0 if direction == "up" else -1.0
    cx, cy = SHAPE[0] // 2, SHAPE[1] // 2
    assert h[cx, cy] == 0.0
    for line in (h[cx:, cy], h[cx, cy:], h[cx::-1, cy], h[cx, cy::-1]):  # outwards, 4 ways
        assert np.all(sign * np.diff(line) >= 0)
        _check_staircase_line(line, sh, sw, sign)
    # anywhere on the map a step along x or y is 0 or exactly one riser
    for d in (np.diff(h, axis=0), np.diff(h, axis=1)):
        nz = np.abs(d[d != 0])
        np.testing.assert_allclose(nz, sh, rtol=1e-12)
    # central landing of 2·round(0.5/res)+1 nodes (≈ 1 m), then rings of exactly round(w/res)
    for line in (h[cx:, cy], h[cx, cy:]):
        lengths, _ = _runs(line)
        assert lengths[0] == round(0.5 / RES) + 1
        assert np.all(lengths[1:-1] == round(sw / RES))


# ----------------------------------------------------------------------------- queries
def _field(terrain, stage, seed=0):
    h = generate(
        terrain, stage, N_STAGES, shape=SHAPE, resolution=RES, rng=np.random.default_rng(seed)
    )
    return HeightField(h, RES, origin=(-2.3, 0.7))


@pytest.mark.parametrize("terrain", TYPES)
def test_query_exact_at_nodes_and_on_planes(terrain):
    f = _field(terrain, N_STAGES - 1)
    xy = f.node_xy()
    for interp in ("bilinear", "mujoco"):
        np.testing.assert_allclose(f.height(xy, interp), f.heights, rtol=0, atol=1e-12)
    # both interpolations reproduce a plane exactly, anywhere inside
    plane = HeightField(0.3 + 0.2 * xy[..., 0] - 0.1 * xy[..., 1], RES, f.origin)
    pts = f.origin + np.random.default_rng(0).random((7, 11, 2)) * f.extent
    expect = 0.3 + 0.2 * pts[..., 0] - 0.1 * pts[..., 1]
    for interp in ("bilinear", "mujoco"):
        got = plane.height(pts, interp)
        assert got.shape == (7, 11)
        np.testing.assert_allclose(got, expect, atol=1e-12)
    # outside: clamped to the edge
    far = np.array([[f.origin[0] - 5, f.origin[1]], [1e3, 1e3]])
    np.testing.assert_allclose(f.height(far), [f.heights[0, 0], f.heights[-1, -1]])
    with pytest.raises(ValueError):
        f.height(xy, "cubic")


@pytest.mark.parametrize("terrain", TYPES)
@pytest.mark.parametrize("stage", [1, 5, N_STAGES - 1])
def test_heights_match_mujoco_rays(terrain, stage):
    f = _field(terrain, stage, seed=stage)
    rng = np.random.default_rng(stage)
    pts = f.origin + rng.random((150, 2)) * f.extent
    ni, nj = rng.integers(0, SHAPE[0], 30), rng.integers(0, SHAPE[1], 30)
    nodes = f.node_xy()[ni, nj]
    xy = np.concatenate([pts, nodes])
    mj = _mujoco_heights(f, xy)
    default = f.height(xy)  # interp="mujoco": MuJoCo's own triangles
    assert np.abs(default - mj).max() < 1e-5  # the brief asks for 1 cm; float32 storage limits it
    np.testing.assert_allclose(mj[-30:], f.heights[ni, nj], atol=1e-5)  # exact at the nodes
    # bilinear differs from MuJoCo's triangles by at most a quarter of the cell's twist
    bil = f.height(xy, "bilinear")
    u = np.clip((xy - f.origin) / RES, 0, np.array(SHAPE) - 1)
    i = np.minimum(np.floor(u).astype(int), np.array(SHAPE) - 2)
    hh = f.heights
    twist = np.abs(
        hh[i[:, 0], i[:, 1]]
        - hh[i[:, 0] + 1, i[:, 1]]
        - hh[i[:, 0], i[:, 1] + 1]
        + hh[i[:, 0] + 1, i[:, 1] + 1]
    )
    assert np.all(np.abs(bil - mj) <= twist / 4 + 1e-5)
    if terrain in ("hills", "inclining_steps"):
        assert np.abs(bil - mj).max() < 0.01


def test_flat_map_hfield():
    f = HeightField(np.full((11, 21), 0.25), 0.1, origin=(1.0, -1.0))
    xy = f.origin + np.random.default_rng(0).random((20, 2)) * f.extent
    np.testing.assert_allclose(_mujoco_heights(f, xy), 0.25, atol=1e-6)
    assert f.mujoco_size()[:2] == pytest.approx((0.5, 1.0))


def test_tiles_one_per_env():
    rng = np.random.default_rng(3)
    shape = (41, 31)
    maps = [generate(t, N_STAGES - 1, shape=shape, resolution=RES, rng=rng) for t in TYPES]
    tiles = tile_maps(maps, RES, n_cols=3)
    assert tiles.field.shape == (3 * 41, 2 * 31)
    np.testing.assert_allclose(tiles.field.center, 0.0, atol=1e-12)
    np.testing.assert_allclose(tiles.centers, tiles.origins + (np.array(shape) - 1) * RES / 2)
    local = HeightField(np.zeros(shape), RES).node_xy()
    probe = rng.random((50, 2)) * (np.array(shape) - 1) * RES
    for k, m in enumerate(maps):
        np.testing.assert_allclose(tiles.field.height(local + tiles.origins[k]), m, atol=1e-12)
        own = HeightField(m, RES, tiles.origins[k]).height(probe + tiles.origins[k])
        np.testing.assert_allclose(tiles.field.height(probe + tiles.origins[k]), own, atol=1e-12)
    # the combined map in MuJoCo
    xy = tiles.field.origin + rng.random((100, 2)) * tiles.field.extent
    np.testing.assert_allclose(_mujoco_heights(tiles.field, xy), tiles.field.height(xy), atol=1e-5)
    with pytest.raises(ValueError):
        tile_maps([np.zeros((3, 3)), np.zeros((4, 3))], RES)


# ----------------------------------------------------------------------------- curriculum
def _script():
    """(type, stage, score, expected caps after the update); n_stages=4, threshold 0.5, window 3."""
    s, h = "stairs", "hills"
    return [
        (s, 0, 1.0, {h: 0, s: 0}),
        (s, 0, 1.0, {h: 0, s: 0}),
        (s, 1, 1.0, {h: 0, s: 0}),  # not at the cap: ignored
        (h, 0, 1.0, {h: 0, s: 0}),  # other type: its own window
        (s, 0, 0.0, {h: 0, s: 1}),  # window [1, 1, 0]: mean 0.67 > 0.5 → raise, window cleared
        (s, 0, 1.0, {h: 0, s: 1}),  # below the cap: ignored
        (s, 1, 0.5, {h: 0, s: 1}),
        (s, 1, 0.5, {h: 0, s: 1}),
        (s, 1, 0.5, {h: 0, s: 1}),  # mean 0.5 is not > 0.5: hold
        (s, 1, 0.6, {h: 0, s: 2}),  # window slides to [0.5, 0.5, 0.6]: 0.533 → raise
        (h, 0, 0.0, {h: 0, s: 2}),
        (h, 0, 1.0, {h: 1, s: 2}),  # hills window [1, 0, 1]: 0.67 → raise
        (s, 2, 0.9, {h: 1, s: 2}),
        (s, 2, 0.9, {h: 1, s: 2}),
        (s, 2, 0.9, {h: 1, s: 3}),  # reaches the last stage
        (s, 3, 1.0, {h: 1, s: 3}),
        (s, 3, 1.0, {h: 1, s: 3}),
        (s, 3, 1.0, {h: 1, s: 3}),  # never past n_stages - 1
        (h, 1, 0.1, {h: 1, s: 3}),
    ]


def test_curriculum_scripted_caps():
    cur = TerrainCurriculum(["hills", "stairs"], n_stages=4, threshold=0.5, window=3)
    assert cur.caps.tolist() == [0, 0]
    for k, (t, st, sc, caps) in enumerate(_script()):
        raised = cur.update(t, st, sc)
        got = {"hills": cur.cap("hills"), "stairs": cur.cap("stairs")}
        assert got == caps, f"step {k}: {got} != {caps}"
        assert raised == (k in (4, 9, 11, 14))
    assert cur.window_scores("stairs") == []  # at the last stage nothing is recorded


def test_curriculum_batched_update_equals_sequential():
    script = _script()
    a = TerrainCurriculum(["hills", "stairs"], n_stages=4, threshold=0.5, window=3)
    b = TerrainCurriculum(["hills", "stairs"], n_stages=4, threshold=0.5, window=3)
    for t, st, sc, _ in script:
        a.update(t, st, sc)
    b.update([t for t, *_ in script], [x[1] for x in script], np.array([x[2] for x in script]))
    assert a.state_dict() == b.state_dict()
    with pytest.raises(ValueError):
        a.update("hills", 0, 1.5)
    with pytest.raises(ValueError):
        a.update(["hills"], [0, 1], [0.5])


def test_curriculum_sampling_respects_caps():
    cur = TerrainCurriculum(n_stages=6, threshold=0.5, window=1)
    for k, t in enumerate(cur.types):  # caps 0, 1, 2, 3, 4
        for s in range(k):
            cur.update(t, s, 1.0)
    assert cur.caps.tolist() == [0, 1, 2, 3, 4]
    n = 20000
    kind, stage = cur.sample(n, np.random.default_rng(0))
    assert kind.shape == stage.shape == (n,)
    counts = np.bincount(kind, minlength=5)
    assert np.all(np.abs(counts - n / 5) < 300)  # ±5σ
    for k in range(5):
        st = stage[kind == k]
        assert st.min() == 0 and st.max() == k
        freq = np.bincount(st) / st.size
        np.testing.assert_allclose(freq, 1 / (k + 1), atol=0.04)


def test_curriculum_uniform_and_frozen_modes():
    teacher = TerrainCurriculum(n_stages=5, threshold=0.5, window=1)
    teacher.update(["stairs", "stairs", "hills"], [0, 1, 0], [1.0, 1.0, 1.0])
    student = TerrainCurriculum(n_stages=5, uniform=True)
    kind, stage = student.sample(5000, np.random.default_rng(1))
    for k in range(len(student.types)):
        assert set(stage[kind == k].tolist()) == set(range(5))
    assert not student.update("hills", 0, 1.0) and student.caps.tolist() == [0] * 5
    frozen = TerrainCurriculum(n_stages=5, threshold=0.5, window=1, frozen=True)
    frozen.load_state_dict(json.loads(json.dumps(teacher.state_dict())))
    assert frozen.cap("stairs") == 2 and frozen.cap("hills") == 1
    assert not frozen.update("stairs", 2, 1.0) and frozen.cap("stairs") == 2
    kind, stage = frozen.sample(2000, np.random.default_rng(2))
    assert stage[kind == frozen.type_index("stairs")].max() == 2
    assert stage[kind == frozen.type_index("steps")].max() == 0


def test_curriculum_state_json_round_trip():
    script = _script()
    a = TerrainCurriculum(["hills", "stairs"], n_stages=4, threshold=0.5, window=3)
    for t, st, sc, _ in script[:8]:  # mid-way: stairs cap 1 with a partly filled window
        a.update(t, st, sc)
    state = json.loads(json.dumps(a.state_dict()))
    assert state["caps"] == {"hills": 0, "stairs": 1}
    assert state["scores"]["stairs"] == [0.5, 0.5]
    b = TerrainCurriculum(["hills", "stairs"], n_stages=4, threshold=0.5, window=3)
    b.load_state_dict(state)
    assert b.state_dict() == a.state_dict()
    for t, st, sc, caps in script[8:]:  # both continue identically
        assert a.update(t, st, sc) == b.update(t, st, sc)
        assert {"hills": b.cap("hills"), "stairs": b.cap("stairs")} == caps
    ka, sa = a.sample(100, np.random.default_rng(5))
    kb, sb = b.sample(100, np.random.default_rng(5))
    np.testing.assert_array_equal(ka, kb)
    np.testing.assert_array_equal(sa, sb)
    with pytest.raises(ValueError):
        TerrainCurriculum(["hills"], n_stages=4).load_state_dict(state)
