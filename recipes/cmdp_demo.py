"""A two-minute tour of the CMDP pieces on dm_control's quadruped (random policy).

Builds a torchrl env with a :class:`CostTransform` (3 constraints with physical units),
collects a batch with torchrl's ``Collector``, estimates per-constraint advantages with
:class:`MultiCostGAE` and a :class:`MultiHeadCostValue` critic, and prints each constraint's
measured cost against its limit.

    python recipes/cmdp_demo.py --frames 2000
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "disable")  # no display needed

import torch  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.envs import DMControlEnv, DoubleToFloat, RewardSum, TransformedEnv  # noqa: E402

from torchrl_cmdp import AverageConstraint, ConstraintSet, ProbabilisticConstraint  # noqa: E402
from torchrl_cmdp.modules import MultiHeadCostValue  # noqa: E402
from torchrl_cmdp.objectives import MultiCostGAE  # noqa: E402
from torchrl_cmdp.transforms import (  # noqa: E402
    CostTransform,
    MaxOver,
    ThresholdExceedance,
    VectorNorm,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000, help="env steps to collect")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount")
    args = parser.parse_args()

    constraints = ConstraintSet(
        [
            AverageConstraint("torso_speed", 0.5, unit="m/s"),
            ProbabilisticConstraint("tilted", 0.05),
            AverageConstraint("imu_peak", 10.0, unit="sensor units"),
        ]
    )
    terms = [
        VectorNorm("torso_velocity"),
        ThresholdExceedance("torso_upright", 0.9, below=True),
        MaxOver("imu"),
    ]
    env = TransformedEnv(DMControlEnv("quadruped", "walk"), DoubleToFloat())
    env.append_transform(CostTransform(constraints, terms))
    env.append_transform(RewardSum(in_keys=["reward", "cost"]))
    obs_keys = ["egocentric_state", "torso_velocity", "torso_upright", "imu"]
    obs_dim = sum(env.observation_spec[k].shape[-1] for k in obs_keys)

    collector = Collector(env, policy=None, frames_per_batch=args.frames, total_frames=args.frames)
    batch = next(iter(collector))
    collector.shutdown()

    critic = MultiHeadCostValue(obs_keys, len(constraints), in_features=obs_dim, num_cells=[64, 64])
    gae = MultiCostGAE(gamma=args.gamma, lmbda=0.95, value_network=critic, normalization="center")
    batch = gae(batch.unsqueeze(0))

    cost = batch["next", "cost"].reshape(-1, len(constraints))
    print(f"collected {cost.shape[0]} steps; cost_advantage {tuple(batch['cost_advantage'].shape)}")
    print(f"{'constraint':<14}{'kind':<15}{'mean cost':>12}{'limit':>10}  ok")
    for k, c in enumerate(constraints):
        mean = cost[:, k].mean().item()
        print(
            f"{c.name:<14}{c.kind:<15}{mean:>12.4f}{c.limit:>10.4f}  {'✓' if mean <= c.limit else '✗'}"
        )
    print(
        "discounted limits d = D/(1-γ):",
        [round(v, 3) for v in constraints.discounted_limits(args.gamma).tolist()],
    )
    assert torch.isfinite(batch["cost_advantage"]).all()


if __name__ == "__main__":
    main()
