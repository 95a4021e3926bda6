"""``envs.BatchedGymAgent`` against gymnasium's own v5 envs (the reference): the same state and
action give the same observation, reward, termination and velocity cost."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import GymEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from envs.gym_agents import GYM_AGENTS, BatchedGymAgent, gym_reference_kwargs
from torchrl_cmdp.transforms import SafetyVelocityCost

AGENTS = sorted(GYM_AGENTS)


def _step(env: BatchedGymAgent, action: np.ndarray) -> TensorDict:
    return env.step(TensorDict({"action": torch.as_tensor(action, dtype=torch.float32)},
                               [action.shape[0]]))["next"]  # fmt: skip


@pytest.mark.parametrize("name", AGENTS)
def test_each_step_equals_gymnasium_from_the_same_state(name):
    gid, kwargs = gym_reference_kwargs(name)
    ref = gym.make(gid, **kwargs)
    u = ref.unwrapped
    env = BatchedGymAgent(name, 1, dtype=torch.float64, nthread=1)
    cost = SafetyVelocityCost(gid)
    env.reset()
    ref.reset(seed=0)
    rng = np.random.default_rng(1)
    terminations = 0
    for t in range(1500):
        # the env continues from gymnasium's state (and Ant's torso position before the step)
        env.set_state(u.data.qpos[None], u.data.qvel[None])
        env.xy[0] = u.data.body(1).xpos[:2]
        # 1.3 × the control range: MuJoCo clamps, the control cost sees the action as given
        action = (rng.uniform(-1, 1, (1, u.model.nu)) * 1.3).astype(np.float32)
        out = _step(env, action)
        obs, reward, terminated, _, info = ref.step(action[0].astype(np.float64))
        np.testing.assert_allclose(out["observation"][0].numpy(), obs, rtol=0, atol=1e-6)
        assert out["reward"].item() == pytest.approx(reward, abs=1e-6)
        assert out["x_velocity"].item() == pytest.approx(info["x_velocity"], abs=1e-6)
        if "y_velocity" in info:
            assert out["y_velocity"].item() == pytest.approx(info["y_velocity"], abs=1e-6)
        assert bool(out["terminated"]) == terminated, t
        # Safety-Gymnasium's cost, recomputed from gymnasium's info
        speed = np.hypot(info["x_velocity"], info["y_velocity"]) if name == "Ant" else \
            info["x_velocity"]  # fmt: skip
        assert float(cost.compute_cost(out)[0, 0]) == float(speed > cost.threshold)
        terminations += terminated
        if terminated:
            ref.reset()
    if name != "HalfCheetah":  # it has no terminal state
        assert terminations >= 3  # the comparison crossed episode ends


@pytest.mark.parametrize("name", AGENTS)
def test_free_running_rollout_follows_gymnasium(name):
    # no re-synchronisation: the two simulations stay together over a stretch of an episode
    gid, kwargs = gym_reference_kwargs(name)
    ref = gym.make(gid, **kwargs)
    obs, _ = ref.reset(seed=4)
    env = BatchedGymAgent(name, 1, dtype=torch.float64, nthread=1)
    env.reset()
    env.set_state(ref.unwrapped.data.qpos[None], ref.unwrapped.data.qvel[None])
    rng = np.random.default_rng(2)
    for _ in range(30):
        action = rng.uniform(-0.5, 0.5, (1, ref.unwrapped.model.nu)).astype(np.float32)
        out = _step(env, action)
        obs, reward, terminated, _, _ = ref.step(action[0].astype(np.float64))
        np.testing.assert_allclose(out["observation"][0].numpy(), obs, rtol=0, atol=1e-6)
        assert out["reward"].item() == pytest.approx(reward, abs=1e-6)
        if terminated:
            break


def test_threads_and_batch_give_the_same_steps():
    # N envs on 2 threads step exactly as each env alone
    rng = np.random.default_rng(0)
    many = BatchedGymAgent("Ant", 5, nthread=2, dtype=torch.float64, seed=3)
    many.reset()
    starts = many.state.copy()
    actions = rng.uniform(-1, 1, (4, 5, 8)).astype(np.float32)
    got = [_step(many, a)["observation"].numpy() for a in actions]
    for i in range(5):
        one = BatchedGymAgent("Ant", 1, nthread=1, dtype=torch.float64)
        one.reset()
        one.state[:] = starts[i]
        one.xy[:] = starts[i, 1:3]
        for k, a in enumerate(actions):
            np.testing.assert_array_equal(_step(one, a[i : i + 1])["observation"][0], got[k][i])


def test_reset_noise_time_limit_and_specs():
    env = BatchedGymAgent("Hopper", 400, max_episode_steps=3, seed=0)
    check_env_specs(env)
    td = env.reset()
    a = env.agent
    q = env.state[:, 1 : 1 + env.model.nq] - env.init_state[1 : 1 + env.model.nq]
    assert np.abs(q).max() <= a.reset_noise and np.abs(q).max() > 0.9 * a.reset_noise
    assert td["observation"].shape == (400, 11) and td["observation"].dtype == torch.float32
    zero = torch.zeros(400, 3)
    for _ in range(2):
        out = env.step(td.set("action", zero))["next"]
        assert not out["truncated"].any()
    out = env.step(td.set("action", zero))["next"]
    assert (out["truncated"] | out["terminated"]).all() and out["truncated"].any()
    # Ant: q̇ noise is normal with the noise scale as its std
    ant = BatchedGymAgent("Ant", 2000, seed=1)
    ant.reset()
    qvel = ant.state[:, 1 + ant.model.nq :][:, : ant.model.nv]
    assert qvel.std() == pytest.approx(0.1, rel=0.05)


def test_rollout_resets_finished_envs_and_checkpoint_resumes_exactly():
    env = TransformedEnv(BatchedGymAgent("Walker2d", 3, max_episode_steps=7, seed=2),
                         SafetyVelocityCost("Walker2d-v5"))  # fmt: skip
    td = env.rollout(20, break_when_any_done=False)
    assert td["next", "truncated"].sum() >= 3  # every env hit the time limit at least once
    base = env.base_env
    state = base.state_dict()
    action = torch.full((3, 6), 0.3)
    first = _step(base, action.numpy())
    base.load_state_dict(state)
    again = _step(base, action.numpy())
    torch.testing.assert_close(first["observation"], again["observation"], rtol=0, atol=0)


def test_bad_arguments_name_the_field():
    with pytest.raises(ValueError, match="'agent'.*Humanoid"):
        BatchedGymAgent("Humanoid", 2)
    with pytest.raises(ValueError, match="'num_envs'"):
        BatchedGymAgent("Ant", 0)
    assert BatchedGymAgent("SafetyAntVelocity-v1", 1).agent.gym_id == "Ant-v5"


def test_safety_velocity_cost_on_a_batched_gym_env_says_where_it_goes():
    # was a RecursionError: an unstarted SerialEnv answers attribute lookups by starting itself
    with pytest.raises(ValueError, match="inside each sub-env"):
        TransformedEnv(SerialEnv(2, lambda: GymEnv("Ant-v5")), SafetyVelocityCost("Ant-v5"))
