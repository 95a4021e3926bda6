"""Domain randomisation: each property, when on, is the value MuJoCo uses in env i (model/data
arrays); when off, the nominal value; latency k delays the applied target by k policy steps."""

import mujoco
import numpy as np
import pytest

import envs
from envs.randomization import OBSERVATION_NOISE, DomainRandomization

N = 4


def _core(dr, **kw):
    core = envs.LocomotionCore(envs.LocomotionConfig(num_envs=N, seed=5, randomization=dr, **kw))
    core.reset()
    return core


def test_everything_off_keeps_the_nominal_model_and_values():
    core = _core(DomainRandomization())
    assert core.physics.env_models is None  # all envs step the one nominal model
    r, m = core.randomization, core.model
    dofs, acts = core.index.qvel_adr, core.index.act_order
    np.testing.assert_array_equal(r.friction_loss, np.tile(m.dof_frictionloss[dofs], (N, 1)))
    np.testing.assert_array_equal(r.kp, np.tile(m.actuator_gainprm[acts, 0], (N, 1)))
    np.testing.assert_array_equal(r.kd, np.tile(-m.actuator_biasprm[acts, 2], (N, 1)))
    assert (r.latency == 0).all() and (
        r.ground_friction == m.geom_friction[core.physics.floor, 0]
    ).all()


@pytest.mark.parametrize(
    "field, value",
    [
        ("friction_loss", (0.05, 0.3)),
        ("damping", (0.05, 0.3)),
        ("kp_scale", (0.8, 1.2)),
        ("kd_scale", (0.8, 1.2)),
        ("foot_radius_scale", (0.9, 1.1)),
        ("ground_friction", (0.4, 1.25)),
        ("foot_offset", 0.01),
    ],
)
def test_each_model_property_is_what_mujoco_uses_in_each_env(field, value):
    core = _core(DomainRandomization(**{field: value}))
    base = envs.LocomotionCore(envs.LocomotionConfig(num_envs=1)).model
    r, models = core.randomization, core.physics.env_models
    dofs, acts, feet, floor = (
        core.index.qvel_adr,
        core.index.act_order,
        core._dr.feet,
        core.physics.floor,
    )
    read = {
        "friction_loss": lambda m: m.dof_frictionloss[dofs],
        "damping": lambda m: m.dof_damping[dofs],
        "kp_scale": lambda m: m.actuator_gainprm[acts, 0],
        "kd_scale": lambda m: -m.actuator_biasprm[acts, 2],
        "foot_radius_scale": lambda m: m.geom_size[feet, 0],
        "ground_friction": lambda m: m.geom_friction[floor, 0],
        "foot_offset": lambda m: m.geom_pos[feet] - base.geom_pos[feet],
    }[field]
    applied = {
        "friction_loss": r.friction_loss, "damping": r.damping, "kp_scale": r.kp, "kd_scale": r.kd,
        "foot_radius_scale": r.foot_radius, "ground_friction": r.ground_friction, "foot_offset": r.foot_offset,
    }[field]  # fmt: skip
    for i in range(N):
        np.testing.assert_allclose(read(models[i]), applied[i], rtol=0, atol=1e-12)
    vals = np.stack([read(m) for m in models])
    assert not np.allclose(vals[0], vals[1]), "envs did not get their own values"
    nominal = read(base)
    if field in ("friction_loss", "damping", "ground_friction"):
        assert (vals >= value[0] - 1e-12).all() and (vals <= value[1] + 1e-12).all()
    elif field == "foot_offset":
        assert np.abs(vals).max() <= value + 1e-12
    else:
        ratio = vals / nominal
        assert (ratio >= value[0] - 1e-9).all() and (ratio <= value[1] + 1e-9).all()
    # every other property stays nominal
    if field != "kp_scale":
        np.testing.assert_array_equal(
            models[0].actuator_gainprm[acts, 0], base.actuator_gainprm[acts, 0]
        )
    if field != "ground_friction":
        assert models[0].geom_friction[floor, 0] == base.geom_friction[floor, 0]


def test_randomised_pd_gains_produce_the_sampled_actuator_force():
    core = _core(DomainRandomization(kp_scale=(0.6, 1.4), kd_scale=(0.6, 1.4)))
    r, acts, dofs = core.randomization, core.index.act_order, core.index.qvel_adr
    for i in range(N):
        m = core.physics.env_models[i]
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, core.state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        d.qvel[dofs] = 0.3
        q = d.qpos[core.index.qpos_adr].copy()
        d.ctrl[acts] = q + 0.05
        mujoco.mj_forward(m, d)
        want = np.clip(r.kp[i] * 0.05 - r.kd[i] * 0.3, -core.torque_limits, core.torque_limits)
        np.testing.assert_allclose(d.actuator_force[acts], want, rtol=1e-9, atol=1e-9)


def test_the_simulation_steps_each_env_with_its_own_model():
    # The per-env model arrays being right (above) is not enough: the physics must use them. Each
    # env's step is replayed with plain mj_step on that env's randomised model and on the nominal
    # one; the env must match the first, and differ from the second.
    core = _core(DomainRandomization(kp_scale=(0.5, 1.5), kd_scale=(0.5, 1.5), damping=(0.1, 0.5)))
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    rng = np.random.default_rng(0)
    differs = 0
    for _ in range(3):
        start = core.state.copy()
        core.step(rng.normal(size=(N, core.nj)))
        ctrl = core._ctrl.copy()  # the PD targets of each substep
        for i in range(N):
            ends = []
            for m in (core.physics.env_models[i], core.model):
                d = mujoco.MjData(m)
                mujoco.mj_setState(m, d, start[i], full)
                for k in range(core.cfg.decimation):
                    d.ctrl[:] = ctrl[i, k]
                    mujoco.mj_step(m, d)
                end = np.empty(mujoco.mj_stateSize(m, full))
                mujoco.mj_getState(m, d, end, full)
                ends.append(end)
            np.testing.assert_allclose(core.state[i], ends[0], rtol=0, atol=1e-10)
            differs += not np.allclose(core.state[i], ends[1], rtol=0, atol=1e-6)
    assert differs == 3 * N  # with gains ×0.5–1.5 no env moves as the nominal robot would


def test_ground_friction_is_the_privileged_friction():
    core = _core(DomainRandomization(ground_friction=(0.3, 1.5)))
    obs = core.reset()
    np.testing.assert_allclose(obs["privileged"][:, 0], core.randomization.ground_friction)
    assert len(set(np.round(core.randomization.ground_friction, 9))) == N


@pytest.mark.parametrize("k", [1, 2, 3])
def test_latency_k_delays_the_applied_target_by_k_steps(k):
    delayed = _core(DomainRandomization(latency_steps=(k, k)))
    ref = _core(DomainRandomization())
    np.testing.assert_array_equal(delayed.state, ref.state)  # same start (drawn before DR)
    assert (delayed.randomization.latency == k).all()
    rng = np.random.default_rng(0)
    actions = rng.normal(0, 0.5, (10, N, delayed.nj))
    q0 = delayed.state[:, 1 + delayed.index.qpos_adr]
    hold = (q0 - delayed.q_nominal) / delayed.cfg.action_scale  # the queue starts at the pose
    for t in range(10):
        delayed.step(actions[t])
        ref.step(hold if t < k else actions[t - k])
        np.testing.assert_allclose(delayed.state[:, 1:], ref.state[:, 1:], atol=1e-12)


def test_observation_noise_stays_within_its_scale_and_spares_privileged_state():
    level = 2.0
    noisy = _core(DomainRandomization(observation_noise=level))
    clean = _core(DomainRandomization())
    a = np.zeros((N, noisy.nj))
    for _ in range(5):
        o_n, o_c = noisy.step(a), clean.step(a)
    diff = o_n["observation"] - o_c["observation"]
    scale = noisy._obs_noise
    assert (np.abs(diff) <= scale + 1e-12).all()
    nj = noisy.nj
    np.testing.assert_allclose(scale[3:6], level * OBSERVATION_NOISE["gravity"])
    np.testing.assert_allclose(scale[9 : 9 + nj], level * OBSERVATION_NOISE["joint_pos"])
    np.testing.assert_allclose(scale[9 + nj : 9 + 2 * nj], level * OBSERVATION_NOISE["joint_vel"])
    assert np.abs(diff[:, 3 : 9 + 2 * nj]).min() > 0  # every noisy element moved
    np.testing.assert_array_equal(diff[:, :3], 0)  # commands are exact
    np.testing.assert_array_equal(o_n["privileged"], o_c["privileged"])


def test_values_are_resampled_per_episode_and_visible_from_the_torchrl_env():
    env = envs.LeggedLocomotion(num_envs=N, seed=1, randomization=DomainRandomization.paper())
    env.reset()
    before = env.randomization.clone()
    assert before["kp"].shape == (N, env.core.nj) and before["latency"].shape == (N,)
    mask = np.array([True, False, True, False])
    env.core.reset(mask)
    after = env.randomization
    assert (after["kp"][~mask] == before["kp"][~mask]).all()
    assert (after["kp"][mask] != before["kp"][mask]).all()


def test_state_roundtrip_with_randomisation_restores_models():
    dr = DomainRandomization.paper()
    core = _core(dr)
    snap = core.state_dict()
    other = envs.LocomotionCore(envs.LocomotionConfig(num_envs=N, seed=77, randomization=dr))
    other.reset()  # another seed: other gains and frictions until the state is loaded
    assert not np.array_equal(other.randomization.kp, core.randomization.kp)
    other.load_state_dict(snap)
    for i in range(N):
        np.testing.assert_array_equal(
            other.physics.env_models[i].actuator_gainprm,
            core.physics.env_models[i].actuator_gainprm,
        )
        np.testing.assert_array_equal(
            other.physics.env_models[i].geom_friction, core.physics.env_models[i].geom_friction
        )
    a = np.random.default_rng(1).normal(0, 0.3, (N, core.nj))
    np.testing.assert_array_equal(core.step(a)["observation"], other.step(a)["observation"])


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(kp_scale=(1.2, 0.8)), "kp_scale: range low > high"),
        (dict(friction_loss=(-0.1, 0.2)), "friction_loss: must be ≥ 0"),
        (dict(ground_friction=(0.0, 1.0)), "ground_friction: must be > 0"),
        (dict(latency_steps=(0, 1.5)), "latency_steps: must be whole policy steps"),
        (dict(observation_noise=-1.0), "observation_noise: must be a finite number ≥ 0"),
        (dict(damping=(0.1,)), "damping: must be a \\(low, high\\) pair"),
    ],
)
def test_invalid_ranges_name_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        envs.LocomotionConfig(randomization=DomainRandomization(**kw)).validate()
