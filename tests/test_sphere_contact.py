"""The sphere–height-field contacts of ``envs.terrain.sphere_contact`` against independent
references: MuJoCo's own plane–sphere contact and trajectory on the same plane, MuJoCo's own
prism-by-prism height-field contacts (their nearest one), and hand-derived valley / ridge
geometry."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from mujoco import rollout
from scipy.spatial.transform import Rotation

from envs.terrain import sphere_contact as sc

N = 33  # nodes per axis: the field's x-slope data c / 32 is exact in float32


@pytest.fixture(autouse=True)
def _mujoco_table_restored():
    yield
    sc.uninstall()


def scene(data: np.ndarray, *, size=(1.0, 1.0, 0.4, 0.1), euler=(0, 0, 0), pos=(0, 0, 0),
          radius=0.05, plane_quat=None, plane_pos=None) -> mujoco.MjModel:  # fmt: skip
    """A height field (``data [nrow, ncol]`` in [0, 1]) and a free sphere; optionally, instead
    of the field, a plane with the given pose."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    if plane_quat is None:
        spec.add_hfield(name="h", nrow=data.shape[0], ncol=data.shape[1], size=list(size),
                        userdata=data.ravel().tolist())  # fmt: skip
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="h", pos=list(pos),
                                quat=Rotation.from_euler("xyz", euler).as_quat(scalar_first=True))  # fmt: skip
    else:
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1],
                                pos=list(plane_pos), quat=list(plane_quat))  # fmt: skip
    body = spec.worldbody.add_body(name="ball")
    body.add_freejoint()
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], friction=[0.8, 0.01, 0.001]
    )
    return spec.compile()


def place(m: mujoco.MjModel, xyz) -> mujoco.MjData:
    d = mujoco.MjData(m)
    d.qpos[:3] = xyz
    mujoco.mj_kinematics(m, d)
    return d


def slope_field() -> np.ndarray:
    return np.tile(np.arange(N, dtype=np.float32) / (N - 1), (N, 1))  # height rises along x


def equivalent_plane(size, euler, pos):
    """Pose of the plane that holds slope_field's surface: z = (x + sx) / (2 sx) · sz in the
    field's frame, turned by the field's rotation."""
    sx, sz = size[0], size[2]
    tilt = Rotation.from_euler("y", -np.arctan(sz / (2 * sx)))
    rot = Rotation.from_euler("xyz", euler)
    centre = rot.apply([0.0, 0.0, sz / 2]) + np.asarray(pos)  # the surface at x = 0
    return (rot * tilt).as_quat(scalar_first=True), centre


@pytest.mark.parametrize("euler", [(0, 0, 0), (0.2, -0.3, 0.7)])
def test_on_a_planar_patch_the_one_contact_is_the_planes(euler):
    size, pos = (1.0, 1.0, 0.4, 0.1), (0.3, -0.2, 0.1)
    field = scene(slope_field(), size=size, euler=euler, pos=pos)
    quat, centre = equivalent_plane(size, euler, pos)
    plane = scene(None, plane_quat=quat, plane_pos=centre)
    rot = Rotation.from_euler("xyz", euler)
    rng = np.random.default_rng(0)
    for _ in range(30):
        x, y = rng.uniform(-0.7, 0.7, 2)
        gap = rng.uniform(-0.04, 0.004)  # penetrating up to 4 cm, or just inside a 5 mm margin
        local = np.array([x, y, (x + 1) / 2 * 0.4]) + (0.05 + gap) * np.array(
            [-0.2, 0, 1]
        ) / np.hypot(0.2, 1)
        xyz = rot.apply(local) + pos
        ours = sc.sphere_hfield(field, place(field, xyz), 0, 1, margin=0.005)
        fn = sc._PROTO(sc._TABLE[mujoco.mjtGeom.mjGEOM_PLANE.value * sc._NGEOM + sc._SPHERE])
        ref = np.zeros((1, 10))
        d = place(plane, xyz)
        assert fn(plane._address, d._address, ref.ctypes.data, 0, 1, 0.005) == 1
        mj = sc.sphere_hfield(field, place(field, xyz), 0, 1, margin=0.005, which="mujoco")
        assert len(ours) == 1 and len(mj) >= 1
        np.testing.assert_allclose(ours[0, :7], ref[0, :7], atol=1e-6)
        assert ours[0, 0] == pytest.approx(gap, abs=1e-6)


def test_a_ball_rolls_down_the_field_as_down_the_plane():
    """Same start, same contacts: the trajectory on the sloped field is the plane's; MuJoCo's own
    field function (several contacts per prism) is not."""
    size, euler, pos = (1.0, 1.0, 0.4, 0.1), (0.0, 0.0, 0.4), (0.0, 0.0, 0.0)
    field = scene(slope_field(), size=size, euler=euler, pos=pos)
    quat, centre = equivalent_plane(size, euler, pos)
    plane = scene(None, plane_quat=quat, plane_pos=centre)
    start = Rotation.from_euler("xyz", euler).apply([0.6, 0.1, 0.4 * 0.8 + 0.06]) + pos

    def trajectory(m) -> np.ndarray:
        d = place(m, start)
        d.qvel[:3] = [0.0, 0.5, 0.0]
        out = []
        for _ in range(600):
            mujoco.mj_step(m, d)
            out.append(d.qpos[:3].copy())
        return np.array(out)

    reference = trajectory(plane)
    assert np.ptp(reference[:, 0]) > 0.1  # it rolled
    sc.install()
    np.testing.assert_allclose(trajectory(field), reference, atol=1e-6)
    sc.uninstall()
    assert np.abs(trajectory(field) - reference).max() > 1e-4


def test_the_nearest_contact_is_mujocos_nearest_on_rough_ground():
    """On a rough field (5 cm of relief every 6 cm, a sphere of 2.3 cm), for random positions
    touching it: our deepest contact is the deepest of MuJoCo's prism contacts, every one of
    ours has its normal along centre − surface point, and we never report more."""
    rng = np.random.default_rng(1)
    data = rng.random((N, N)).astype(np.float32)
    m = scene(data, size=(1.0, 1.0, 0.05, 0.1), euler=(0.1, 0.05, 0.3), radius=0.023)
    rot = Rotation.from_euler("xyz", (0.1, 0.05, 0.3))
    counts = []
    for _ in range(300):
        x, y = rng.uniform(-0.8, 0.8, 2)
        z = 0.06
        for z in np.linspace(0.08, -0.02, 201):  # lower until MuJoCo sees a touch
            if len(sc.sphere_hfield(m, place(m, rot.apply([x, y, z])), 0, 1, which="mujoco")):
                break
        d = place(m, rot.apply([x, y, z - rng.uniform(0, 0.003)]))
        mj = sc.sphere_hfield(m, d, 0, 1, margin=0.002, which="mujoco")
        ours = sc.sphere_hfield(m, d, 0, 1, margin=0.002)
        assert len(ours) >= 1
        assert ours[:, 0].min() == pytest.approx(mj[:, 0].min(), abs=1e-6)
        centre = d.geom_xpos[1]
        surface = ours[:, 1:4] - ours[:, 4:7] * (ours[:, :1] / 2)
        toward = (centre - surface) / np.linalg.norm(centre - surface, axis=1, keepdims=True)
        np.testing.assert_allclose(ours[:, 4:7], toward, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(centre - surface, axis=1) - 0.023, ours[:, 0],
                                   atol=1e-9)  # fmt: skip
        assert len(ours) <= len(mj)
        counts.append((len(ours), len(mj)))
    ours_n, mj_n = np.array(counts).T
    assert ours_n.mean() < 0.7 * mj_n.mean()


@pytest.mark.parametrize("shape", ["valley", "ridge"])
def test_a_valley_gives_two_contacts_and_a_ridge_one(shape):
    """z = k |x| (valley) or sz − k |x| (ridge), k = sz / sx: a sphere centred over the crease at
    height z0 is at z0 / √(1 + k²) from each side of the valley (two contacts, normals
    (∓k, 0, 1) / √(1 + k²)) and at z0 − sz from the ridge line (one contact, normal +z)."""
    v = np.abs(np.arange(N) - (N - 1) / 2) / ((N - 1) / 2)
    data = np.tile((v if shape == "valley" else 1.0 - v).astype(np.float32), (N, 1))
    sz, r = 0.4, 0.05
    m = scene(data, size=(1.0, 1.0, sz, 0.1), radius=r)
    k = sz / 1.0
    z0 = 0.05 if shape == "valley" else sz + 0.04
    out = sc.sphere_hfield(m, place(m, [0.0, 0.13, z0]), 0, 1)
    if shape == "valley":
        assert len(out) == 2
        np.testing.assert_allclose(out[:, 0], z0 / np.hypot(1, k) - r, atol=1e-6)
        normals = sorted(map(tuple, out[:, 4:7].round(9)))
        np.testing.assert_allclose(normals, [(-k / np.hypot(1, k), 0, 1 / np.hypot(1, k)),
                                             (k / np.hypot(1, k), 0, 1 / np.hypot(1, k))], atol=1e-6)  # fmt: skip
    else:
        assert len(out) == 1
        np.testing.assert_allclose(out[0, :7], [z0 - sz - r, 0, 0.13, sz + (z0 - sz - r) / 2, 0, 0, 1],
                                   atol=1e-6)  # fmt: skip


def test_deep_penetration_and_the_field_edge_are_mujocos():
    m = scene(slope_field(), radius=0.05)
    for xyz in ([0.0, 0.0, 0.1], [0.98, 0.3, 0.42], [0.3, -0.99, 0.27]):  # centre under / edges
        d = place(m, xyz)
        np.testing.assert_array_equal(sc.sphere_hfield(m, d, 0, 1, 0.01),
                                      sc.sphere_hfield(m, d, 0, 1, 0.01, which="mujoco"))  # fmt: skip
    assert len(sc.sphere_hfield(m, place(m, [0.0, 0.0, 0.1]), 0, 1, 0.0)) >= 1


def test_the_table_entry_is_used_by_rollout_threads_and_given_back():
    rng = np.random.default_rng(2)
    m = scene(rng.random((N, N)).astype(np.float32) * 0.5, size=(1.0, 1.0, 0.1, 0.1), radius=0.03)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    start = np.zeros((8, mujoco.mj_stateSize(m, full)))
    d = mujoco.MjData(m)
    for i in range(8):
        d.qpos[:3] = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.12]
        mujoco.mj_getState(m, d, start[i], full)

    def serial() -> tuple[np.ndarray, list[int]]:
        end, ncon = np.zeros_like(start), []
        for i, s in enumerate(start):
            mujoco.mj_setState(m, d, s, full)
            for _ in range(300):
                mujoco.mj_step(m, d)
                ncon.append(d.ncon)
            mujoco.mj_getState(m, d, end[i], full)
        return end, ncon

    mujoco_end, mujoco_ncon = serial()
    sc.install()
    assert sc.installed()
    states, _ = rollout.rollout([m] * 8, [mujoco.MjData(m) for _ in range(2)], start, nstep=300)
    ours_end, ours_ncon = serial()
    np.testing.assert_array_equal(states[:, -1], ours_end)  # the threads used our function
    assert sum(ours_ncon) < sum(mujoco_ncon) and np.abs(ours_end - mujoco_end).max() > 1e-6
    sc.uninstall()
    assert not sc.installed()
    np.testing.assert_array_equal(serial()[0], mujoco_end)


def test_envs_of_one_process_must_agree_on_the_mode():
    sc.use("closest")
    sc.use("closest")
    with pytest.raises(ValueError, match="hfield_contacts='mujoco'.*already uses 'closest'"):
        sc.use("mujoco")
    with pytest.raises(ValueError, match="hfield_contacts must be one of"):
        sc.use("prisms")
    sc.uninstall()
    sc.use("mujoco")
    assert not sc.installed()


@pytest.mark.parametrize("kind", ["capsule", "box", "cylinder", "ellipsoid"])
def test_other_geoms_get_exactly_mujocos_contacts_and_skip_its_search_above_the_ground(kind):
    """The guard in front of MuJoCo's (height field, convex geom) function returns MuJoCo's
    contacts unchanged wherever there are any, and no contact only where MuJoCo finds none —
    over random poses from touching to well above a rough, turned field. (In a step, MuJoCo
    then orders a step's contacts differently — same set, so only the solver's rounding moves.)"""
    rng = np.random.default_rng(3)
    spec = mujoco.MjSpec()
    data = rng.random((N, N)).astype(np.float32)
    spec.add_hfield(
        name="h", nrow=N, ncol=N, size=[1.0, 1.0, 0.08, 0.1], userdata=data.ravel().tolist()
    )
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="h", pos=[0.1, 0, 0.05],
                            quat=Rotation.from_euler("xyz", (0.1, -0.05, 0.4)).as_quat(scalar_first=True))  # fmt: skip
    body = spec.worldbody.add_body(name="b")
    body.add_freejoint()
    size = {"capsule": [0.03, 0.1, 0], "box": [0.1, 0.05, 0.03], "cylinder": [0.04, 0.06, 0],
            "ellipsoid": [0.08, 0.05, 0.03]}[kind]  # fmt: skip
    body.add_geom(
        type=getattr(mujoco.mjtGeom, f"mjGEOM_{kind.upper()}"), size=size, pos=[0.02, -0.01, 0.0]
    )
    m = spec.compile()
    t = int(m.geom_type[1])
    guard, theirs = sc._PROTO(sc._GUARDS[t].address), sc._PROTO(sc._MUJOCO_GUARDED[t])
    skipped = touching = 0
    for _ in range(400):
        d = mujoco.MjData(m)
        d.qpos[:3] = [*rng.uniform(-0.7, 0.7, 2), rng.uniform(0.0, 0.35)]
        d.qpos[3:7] = Rotation.random(random_state=rng).as_quat(scalar_first=True)
        mujoco.mj_kinematics(m, d)
        margin = rng.choice([0.0, 0.01])
        ours, ref = np.zeros((50, 10)), np.zeros((50, 10))
        n = guard(m._address, d._address, ours.ctypes.data, 0, 1, margin)
        n_ref = theirs(m._address, d._address, ref.ctypes.data, 0, 1, margin)
        assert n == n_ref
        np.testing.assert_array_equal(ours[:n], ref[:n])
        touching += n_ref > 0
        skipped += n_ref == 0
    assert touching > 40 and skipped > 40  # poses on both sides of the guard's test
