"""CostTransform on real torchrl envs: specs, rollout shapes, RewardSum episode costs, errors."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import DMControlEnv, EnvBase, GymEnv, RewardSum, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_cmdp import AverageConstraint, ConstraintSet, PolicyConstraint, ProbabilisticConstraint
from torchrl_cmdp.transforms import (
    SAFETY_VELOCITY_THRESHOLDS,
    CostTransform,
    MaxOver,
    SafetyVelocityCost,
    ThresholdExceedance,
    VectorNorm,
)

QUAD_CS = ConstraintSet(
    [
        AverageConstraint("torso_speed", 1.0, unit="m/s"),
        ProbabilisticConstraint("tilt", 0.05),
        AverageConstraint("imu_peak", 5.0),
    ]
)


def quad_terms():
    return [
        VectorNorm("torso_velocity"),
        ThresholdExceedance("torso_upright", 0.9, below=True),
        MaxOver("imu"),
    ]


def quad_env():
    return DMControlEnv("quadruped", "walk")


def test_dm_control_quadruped_specs_rollout_and_episode_cost():
    env = TransformedEnv(quad_env(), CostTransform(QUAD_CS, quad_terms()))
    env.append_transform(RewardSum(in_keys=["reward", "cost"]))
    check_env_specs(env)
    td = env.rollout(6)
    cost = td["next", "cost"]
    assert cost.shape == (6, 3) and cost.dtype == torch.float32
    # The cost columns are the terms evaluated on the step output, in constraint order.
    nxt = td["next"]
    torch.testing.assert_close(cost[:, 0], nxt["torso_velocity"].float().norm(dim=-1))
    torch.testing.assert_close(cost[:, 1], (nxt["torso_upright"][:, 0] < 0.9).float())
    torch.testing.assert_close(cost[:, 2], nxt["imu"].float().amax(-1))
    # RewardSum: episode_cost [K] is the running sum of the per-step costs.
    assert td["next", "episode_cost"].shape == (6, 3)
    torch.testing.assert_close(td["next", "episode_cost"][-1], cost.sum(0))
    assert env.full_reward_spec["cost"].shape == (3,)


def test_serial_env_batch_of_two():
    env = TransformedEnv(SerialEnv(2, quad_env), CostTransform(QUAD_CS, quad_terms()))
    check_env_specs(env)
    td = env.rollout(4)
    assert td["next", "cost"].shape == (2, 4, 3)
    assert env.full_reward_spec["cost"].shape == (2, 3)


def test_gym_ant_safety_velocity_cost_matches_position_differences():
    # Keep x, y in the observation so the speed can be recomputed independently of `info`.
    env = TransformedEnv(
        GymEnv("Ant-v5", exclude_current_positions_from_observation=False),
        SafetyVelocityCost("Ant-v5"),
    )
    env.append_transform(RewardSum(in_keys=["reward", "cost"]))
    check_env_specs(env)
    env.set_seed(3)
    td = env.rollout(20)
    assert td["next", "cost"].shape == (20, 1)
    assert td["next", "episode_cost"].shape == (20, 1)
    dt = 0.05  # Ant-v5: frame_skip 5 x timestep 0.01
    dxy = td["next", "observation"][:, :2] - td["observation"][:, :2]
    speeds = (dxy.norm(dim=-1) / dt).float()
    thr = SAFETY_VELOCITY_THRESHOLDS["Ant"][0]
    torch.testing.assert_close(td["next", "cost"][:, 0], (speeds > thr).float())
    # A threshold between the two middle speeds makes both outcomes appear.
    srt = speeds.sort().values
    mid = float(srt[9] + srt[10]) / 2
    low = SafetyVelocityCost("Ant-v5", threshold=mid).compute_cost(td["next"])
    torch.testing.assert_close(low[:, 0], (speeds > mid).float())
    assert low.sum() == 10


def test_safety_velocity_forward_only_for_halfcheetah():
    t = SafetyVelocityCost("HalfCheetah-v5")
    assert t.threshold == pytest.approx(3.2096) and t.terms[0].in_keys == ("x_velocity",)
    nxt = TensorDict({"x_velocity": torch.tensor([3.3, -4.0, 3.0], dtype=torch.float64)}, [3])
    torch.testing.assert_close(t.compute_cost(nxt), torch.tensor([[1.0], [0.0], [0.0]]))
    assert SafetyVelocityCost("SafetyHumanoidVelocity-v1").threshold == pytest.approx(1.4149)
    with pytest.raises(ValueError, match="env_name"):
        SafetyVelocityCost("HumanoidStandup-v5")


class ScalarCostEnv(EnvBase):
    """A 1-D point that emits a scalar ``cost`` like torchrl's Safety-Gymnasium wrapper."""

    def __init__(self):
        super().__init__(batch_size=[])
        self.observation_spec = Composite(observation=Unbounded(shape=(1,)))
        self.action_spec = Bounded(-1.0, 1.0, shape=(1,))
        self.reward_spec = Composite(
            reward=Unbounded(shape=(1,)), cost=Unbounded(shape=(1,), dtype=torch.float64)
        )

    def _reset(self, td):
        return TensorDict({"observation": torch.zeros(1)}, [])

    def _step(self, td):
        x = td["observation"] + td["action"]
        return TensorDict(
            {
                "observation": x,
                "reward": -x.abs(),
                "cost": (x.abs() > 0.5).double(),
                "done": torch.zeros(1, dtype=torch.bool),
                "terminated": torch.zeros(1, dtype=torch.bool),
            },
            [],
        )

    def _set_seed(self, seed):
        return seed


def test_scalar_cost_env_is_k1():
    env = TransformedEnv(
        ScalarCostEnv(), CostTransform.from_scalar_cost(ProbabilisticConstraint("hazard", 0.1))
    )
    check_env_specs(env)
    policy = TensorDictModule(
        lambda o: torch.full_like(o, 0.3), in_keys=["observation"], out_keys=["action"]
    )
    td = env.rollout(5, policy=policy)
    assert td["next", "cost"].shape == (5, 1) and td["next", "cost"].dtype == torch.float32
    # x = 0.3, 0.6, 0.9, ... -> cost 0, 1, 1, 1, 1
    torch.testing.assert_close(td["next", "cost"][:, 0], torch.tensor([0.0, 1, 1, 1, 1]))


def test_k_mismatch_and_bad_terms():
    with pytest.raises(ValueError, match="K mismatch.*3 constraints.*2 terms"):
        CostTransform(QUAD_CS, quad_terms()[:2])
    with pytest.raises(ValueError, match="missing \\['imu_peak'\\]"):
        CostTransform(QUAD_CS, dict(zip(QUAD_CS.names[:2], quad_terms()[:2])))
    with pytest.raises(ValueError, match="terms\\[1\\]"):
        CostTransform(QUAD_CS, [VectorNorm("x"), "not a term", VectorNorm("y")])
    with pytest.raises(ValueError, match="ConstraintSet"):
        CostTransform(["a"], [VectorNorm("x")])


def test_policy_constraints_get_no_cost_column():
    """A set with a PolicyConstraint costs only its measured part: K = 3 columns, as without it."""
    with_sym = ConstraintSet([*QUAD_CS, PolicyConstraint("symmetry", 0.1, unit="rad")])
    t = CostTransform(with_sym, quad_terms())
    assert t.constraints == QUAD_CS
    with pytest.raises(ValueError, match="missing \\['imu_peak'\\]"):  # a term per measured one
        CostTransform(with_sym, dict(zip(QUAD_CS.names[:2], quad_terms()[:2])))


def test_missing_key_is_reported_when_env_is_built():
    terms = quad_terms()
    terms[2] = MaxOver("no_such_signal")
    with pytest.raises(KeyError, match="imu_peak.*'no_such_signal'"):
        env = TransformedEnv(quad_env(), CostTransform(QUAD_CS, terms))
        env.full_reward_spec  # noqa: B018  (spec time)


def test_nan_cost_raises_or_is_zeroed():
    t = CostTransform(QUAD_CS, quad_terms())
    nxt = TensorDict(
        {
            "torso_velocity": torch.tensor([[0.0, 0.0, float("nan")], [1.0, 0.0, 0.0]]),
            "torso_upright": torch.ones(2, 1),
            "imu": torch.zeros(2, 6),
        },
        [2],
    )
    with pytest.raises(ValueError, match="non-finite.*'torso_speed'"):
        t.compute_cost(nxt)
    z = CostTransform(QUAD_CS, quad_terms(), nan_policy="zero").compute_cost(nxt)
    torch.testing.assert_close(z[:, 0], torch.tensor([0.0, 1.0]))
