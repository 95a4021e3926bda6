"""A few minutes of IPO-TRPO on the legged task: every piece of torchrl_cmdp, end to end.

Go1-class robot, the paper's 3 rewards and 10 env-measured constraints (+ symmetry in the loss),
a teacher actor (privileged encoder + MLP), a value critic and a multi-head cost critic, K-cost
GAE, adaptive thresholds and one natural-gradient step with a feasibility line search per
iteration. It prints each constraint's cost against its limit as training goes. This is a demo
of the library, not the tuned training recipe (that is ``recipes/ipo_teacher.py``, to come).

    python recipes/cmdp_demo.py                  # ≈ 2 min on 2 cores
    python recipes/cmdp_demo.py --iterations 30
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "disable")  # no display needed

import torch  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.modules import MLP, ValueOperator  # noqa: E402

import envs  # noqa: E402
from torchrl_cmdp.modules import MultiHeadCostValue, TeacherActor  # noqa: E402
from torchrl_cmdp.objectives import IPOLoss, ValueAndCostCriticLoss  # noqa: E402
from torchrl_cmdp.optim import (
    CriticFitter,  # noqa: E402
    TrustRegionUpdater,  # noqa: E402
)


@dataclass
class DemoConfig:
    """Settings of the demo (all overridable on the command line)."""

    robot: str = "go1"
    """Built-in robot."""
    num_envs: int = 64
    """Parallel simulations."""
    steps_per_iteration: int = 32
    """Env steps per env and iteration (batch = num_envs × this)."""
    iterations: int = 15
    """Policy updates."""
    gamma: float = 0.99
    """Discount."""
    max_kl: float = 0.01
    """Trust region δ."""
    critic_epochs: int = 5
    """Critic regression passes per iteration."""
    seed: int = 0
    """Seed of torch and the env."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    cfg = DemoConfig()
    for name, value in vars(cfg).items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    cfg = DemoConfig(**vars(parser.parse_args()))
    torch.manual_seed(cfg.seed)

    base = envs.LeggedLocomotion(robot=cfg.robot, num_envs=cfg.num_envs, seed=cfg.seed)
    constraints = envs.paper_constraints(cfg.robot)  # all 11: 10 measured + symmetry
    env = TransformedEnv(base, envs.paper_cost_transform(base, constraints))
    core = base.core
    actor = TeacherActor(core.obs_dim, core.priv_dim, core.nj, latent_dim=16, init_std=0.3)
    value = ValueOperator(
        MLP(
            in_features=core.obs_dim + core.priv_dim,
            out_features=1,
            num_cells=[256, 128],
            activation_class=nn.ELU,
        ),
        in_keys=["observation", "privileged"],
    )
    cost_value = MultiHeadCostValue(
        ["observation", "privileged"],
        len(constraints.measured),  # one head per env-measured cost
        in_features=core.obs_dim + core.priv_dim,
        num_cells=[256, 128],
    )
    policy_costs = envs.paper_policy_costs(
        core.spec, core.layout, constraints
    )  # {"symmetry": SymmetryCost}
    loss = IPOLoss(
        actor,
        constraints,
        gamma=cfg.gamma,
        policy_costs=policy_costs,
        critic_network=value,
        cost_critic_network=cost_value,
    )
    loss.make_value_estimator(lmbda=0.95)
    updater = TrustRegionUpdater(loss, max_kl=cfg.max_kl)
    critic_loss = ValueAndCostCriticLoss(value, cost_value)
    critics = CriticFitter(critic_loss, lr=3e-4, epochs=cfg.critic_epochs, minibatch=512,
                           max_grad_norm=None)  # fmt: skip

    frames = cfg.num_envs * cfg.steps_per_iteration
    collector = Collector(
        env,
        actor,
        frames_per_batch=frames,
        total_frames=frames * cfg.iterations,
        auto_register_policy_transforms=True,
    )
    print(
        f"{'it':>3} {'reward':>8} {'track.err':>9} {'accepted':>8} "
        + " ".join(f"{n[:8]:>8}" for n in constraints.names)
    )
    print(f"{'':>31}" + " ".join(f"{c.limit:>8.3f}" for c in constraints))
    t0 = time.perf_counter()
    for it, batch in enumerate(collector):
        loss.estimate_advantages(batch)
        info = updater.step(batch)
        critics.fit(batch)
        flat = batch.reshape(-1)
        cost = batch["next", "cost"].reshape(-1, len(constraints.measured)).mean(0).tolist()
        with torch.no_grad():  # symmetry after the step, on a part of the batch
            cost.append(float(policy_costs["symmetry"](actor, flat[:4096])))
        reward = batch["next", "reward"].mean().item()
        err = batch["next", "signals", "tracking_error"].mean().item()
        print(
            f"{it:>3} {reward:>8.2f} {err:>9.3f} {info['accepted']:>8.0f} "
            + " ".join(f"{c:>8.3f}" for c in cost)
        )
    collector.shutdown()
    dt = time.perf_counter() - t0
    print(
        f"{cfg.iterations} iterations, {frames * cfg.iterations} env steps in {dt:.0f} s "
        f"({frames * cfg.iterations / dt:.0f} steps/s); simulation blow-ups reset: {base.instability_count}"
    )


if __name__ == "__main__":
    main()
