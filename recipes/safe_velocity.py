"""Train any of the optimisers on a Safety-Gymnasium velocity task (gymnasium's MuJoCo agents).

The agent must run (gymnasium v5's reward: forward velocity, a healthy bonus, a control cost)
while its speed stays under Safety-Gymnasium v1's threshold: cost 1 per step above it, at most
25 per 1000-step episode (a probabilistic constraint with limit 0.025). The networks, batch and
discount follow OmniSafe's on-policy benchmark (20,000 steps per iteration, [64, 64] tanh, input
normalisation, γ 0.99, λ 0.95), so the table of ``benchmarks/safe_velocity.py`` sets our runs
beside its numbers.

    python recipes/safe_velocity.py                              # IPO-TRPO on Ant, 1e7 steps
    python recipes/safe_velocity.py --env HalfCheetah --algorithm cpo --seed 1
    python recipes/safe_velocity.py --preset smoke               # ≈ 1 min, every artefact
    python recipes/safe_velocity.py --backend gymnasium          # gymnasium's env (reference)
    python recipes/safe_velocity.py --resume runs/ipo-trpo_Ant_s0_20261218-140000

The run folder holds ``config.json``, ``metrics.csv`` (per iteration: the undiscounted return and
cost of the episodes that ended in it, as OmniSafe logs them), ``checkpoints/latest.pt``,
``plots/learning.png``, ``eval.json`` and ``report.md`` (a deterministic evaluation). A killed run
continues with ``--resume``; on the batched backend it ends exactly as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchrl.envs import ClipTransform, Compose, DoubleToFloat, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ValueOperator
from tqdm import tqdm

from envs.gym_agents import GYM_AGENTS, BatchedGymAgent, gym_reference_kwargs
from torchrl_cmdp.modules import (
    MultiHeadCostValue,
    NormalizedInputs,
    make_gaussian_actor,
    update_running_normalizers,
)
from torchrl_cmdp.objectives import PPOLagLoss, ValueAndCostCriticLoss
from torchrl_cmdp.optim import CriticFitter
from torchrl_cmdp.training.algorithms import ALGORITHMS, REWARD_ONLY, make_policy_optimiser
from torchrl_cmdp.training.checkpoint import (
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_cmdp.training.collect import CollectorConfig, exit_on_worker_failure, make_collector
from torchrl_cmdp.training.configs import check_fields, parse_config, run_field_rules
from torchrl_cmdp.training.runs import Budget, GracefulStop, MetricsLog, NonFiniteGuard, RunFolder
from torchrl_cmdp.transforms import SafetyVelocityCost

EPISODE_STEPS = 1000  # Safety-Gymnasium's episodes and its cost limit are per 1000 steps


@dataclass
class SafeVelocityConfig:
    """Everything a run depends on (saved to ``config.json``; each field is a CLI flag)."""

    env: str = "Ant"
    """Agent: Ant, HalfCheetah, Hopper or Walker2d (gymnasium v5, Safety-Gymnasium thresholds)."""
    backend: str = "batched"
    """batched (``envs.BatchedGymAgent``: one mujoco.rollout call) or gymnasium (its sync vector
    env through torchrl's GymWrapper: the reference, ≈ 3× slower here)."""
    algorithm: str = "ipo-trpo"
    """One of ipo-trpo, ipo-ppo, cpo, p3o, ppo-lag, trpo (reward only), ppo (reward only)."""
    seed: int = 0
    """Seed of torch, numpy and the envs' reset noise."""
    preset: str = "default"
    """default, or smoke (≈ 1 min, every artefact)."""
    num_envs: int = 40
    """Parallel copies of the agent (Ant here: 1.7× gymnasium's single env at 32 copies, 2.1× at
    64: benchmarks/results/gym_agents_throughput.md)."""
    steps_per_iteration: int = 500
    """Env steps per env and iteration (batch 40 × 500 = OmniSafe's 20,000 per epoch)."""
    budget_steps: int = 10_000_000
    """Env steps of training (0 = no limit; OmniSafe's table: 1e7)."""
    budget_minutes: float = 0.0
    """Wall-clock minutes of training (0 = no limit; the first budget reached ends the run)."""
    cost_limit: float = 25.0
    """Allowed cost per 1000-step episode (Safety-Gymnasium: 25); the constraint's limit is
    this / 1000, a probability per step."""
    velocity_threshold: float | None = None
    """Speed above which a step costs 1 (m/s; none: Safety-Gymnasium v1's for the agent)."""
    gamma: float = 0.99
    """Discount γ of the reward and the cost (limits enter as D / (1 − γ))."""
    lmbda: float = 0.95
    """GAE λ for the reward and the cost."""
    cells: tuple[int, ...] = (64, 64)
    """Hidden layers of the actor and both critics (tanh)."""
    init_std: float = 0.5
    """Initial action std (state independent, learned; OmniSafe's std range starts at 0.5)."""
    min_std: float = 0.05
    """Floor of the action std."""
    normalize_inputs: bool = True
    """Running mean/std normalisation of the observation inside the actor and the critics."""
    barrier_t: float = 100.0
    """IPO's log-barrier t (the paper: 100)."""
    alpha: float = 0.02
    """IPO's adaptive-threshold margin α (the paper: 0.02)."""
    max_kl: float = 0.01
    """Trust region δ (TRPO-based methods; OmniSafe's CPO: target KL 0.01)."""
    cg_iters: int = 15
    """Conjugate-gradient iterations (TRPO-based methods; OmniSafe: 15)."""
    fvp_subsample: float = 0.2
    """Fraction of the batch used for Fisher-vector products (TRPO-based methods)."""
    ppo_epochs: int = 10
    """Epochs per iteration (first-order methods)."""
    ppo_minibatches: int = 32
    """Minibatches per epoch (first-order methods)."""
    policy_lr: float = 3e-4
    """Adam learning rate of the policy (first-order methods)."""
    clip_epsilon: float = 0.2
    """PPO clip range (first-order methods)."""
    multiplier_optimizer: str = "adam"
    """PPO-Lag's dual step: adam (OmniSafe's PPOLag) or sgd (the plain projected step, which
    moves λ by lr × the per-step gap: too slow for a 0.025 per-step limit)."""
    multiplier_lr: float = 0.035
    """PPO-Lag's dual learning rate (OmniSafe: 0.035 with Adam)."""
    initial_multiplier: float = 0.001
    """PPO-Lag's λ at start (OmniSafe: 0.001)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the value and cost critics."""
    critic_epochs: int = 10
    """Critic regression passes per iteration."""
    critic_minibatch: int = 1000
    """Critic minibatch size."""
    update_threads: int = 2
    """Torch threads of the update (collection runs torch on 1: the rollout threads own the
    cores then)."""
    collection: CollectorConfig = field(default_factory=CollectorConfig)
    """How experience is collected (``--collector``, ``--collector-workers``, ``--ray-address``:
    :class:`torchrl_cmdp.training.collect.CollectorConfig`)."""
    checkpoint_every: int = 5
    """Iterations between checkpoints (and one at the end)."""
    eval_episodes: int = 10
    """Deterministic 1000-step episodes of the final evaluation."""
    output_dir: str = "runs"
    """Where run folders are created."""
    run_name: str = ""
    """Run folder name (default: ``<algorithm>_<env>_s<seed>_<date>``)."""

    def validate(self) -> SafeVelocityConfig:
        """Refuses values outside their range with a ``ValueError`` naming the field."""
        pos = (lambda v: v > 0, "must be > 0")
        one = (lambda v: v >= 1, "must be an integer ≥ 1")
        batch = self.num_envs * self.steps_per_iteration
        check_fields(self, {
            **run_field_rules(self),
            "env": (str, lambda v: v in GYM_AGENTS, f"must be one of {sorted(GYM_AGENTS)}"),
            "backend": (str, lambda v: v in ("batched", "gymnasium"),
                        "must be batched or gymnasium"),
            "algorithm": (str, lambda v: v in ALGORITHMS, f"must be one of {ALGORITHMS}"),
            "preset": (str, lambda v: v in PRESETS, f"must be one of {sorted(PRESETS)}"),
            "cost_limit": (float, lambda v: 0 <= v <= EPISODE_STEPS,
                           f"must lie in [0, {EPISODE_STEPS}] (cost steps per episode)"),
            "gamma": (float, lambda v: 0 < v < 1, "must lie in (0, 1)"),
            "lmbda": (float, lambda v: 0 <= v <= 1, "must lie in [0, 1]"),
            "cells": (tuple, lambda v: len(v) > 0 and all(isinstance(c, int) and c >= 1 for c in v),
                      "must be layer widths, integers ≥ 1"),
            "init_std": (float, *pos), "min_std": (float, *pos),
            "normalize_inputs": (bool, None, "must be true or false"),
            "barrier_t": (float, *pos), "alpha": (float, lambda v: v >= 0, "must be ≥ 0"),
            "max_kl": (float, *pos), "cg_iters": (int, *one),
            "fvp_subsample": (float, lambda v: 0 < v <= 1, "must lie in (0, 1]"),
            "ppo_epochs": (int, *one),
            "ppo_minibatches": (int, lambda v: 1 <= v <= batch,
                                "must lie in [1, num_envs × steps_per_iteration]"),
            "policy_lr": (float, *pos), "clip_epsilon": (float, *pos), "critic_lr": (float, *pos),
            "multiplier_optimizer": (str, lambda v: v in PPOLagLoss.MULTIPLIER_OPTIMIZERS,
                                     f"must be one of {PPOLagLoss.MULTIPLIER_OPTIMIZERS}"),
            "multiplier_lr": (float, *pos),
            "initial_multiplier": (float, lambda v: v >= 0, "must be ≥ 0"),
            "critic_epochs": (int, *one), "critic_minibatch": (int, *one),
            "eval_episodes": (int, *one),
        })  # fmt: skip
        if self.velocity_threshold is not None:
            check_fields(self, {"velocity_threshold": (float, lambda v: v > 0, "must be > 0")})
        if not isinstance(self.collection, CollectorConfig):
            raise ValueError(
                f"SafeVelocityConfig.collection: must be a CollectorConfig, got {type(self.collection).__name__}"
            )
        self.collection.validate(self.num_envs, "SafeVelocityConfig")
        if self.init_std < self.min_std:
            raise ValueError(
                f"SafeVelocityConfig.init_std: must be ≥ min_std ({self.min_std}), got {self.init_std}"
            )
        return self


PRESETS: dict[str, dict] = {
    "default": {},
    "smoke": dict(
        budget_steps=4 * 8 * 250,
        num_envs=8,
        steps_per_iteration=250,
        critic_epochs=2,
        ppo_epochs=2,
        ppo_minibatches=4,
        cg_iters=5,
        checkpoint_every=1,
        eval_episodes=2,
    ),  # fmt: skip
}


# ----------------------------------------------------------------------------- the env
def make_env(cfg: SafeVelocityConfig, num_envs: int, seed: int) -> TransformedEnv:
    """The agent with its velocity cost, actions clipped to the actuators' range on the way in
    (the policy's own sample is what the loss sees) and the episode sums of reward and cost."""
    gym_id, gym_kwargs = gym_reference_kwargs(cfg.env)
    if cfg.backend == "batched":
        base, to_float = BatchedGymAgent(cfg.env, num_envs, seed=seed), []
    else:
        import gymnasium as gym
        from torchrl.envs import GymWrapper

        vec = gym.make_vec(gym_id, num_envs=num_envs, vectorization_mode="sync",
                           vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
                           **gym_kwargs)  # fmt: skip
        base, to_float = GymWrapper(vec), [DoubleToFloat()]
        base.set_seed(seed)
    low, high = base.action_spec.space.low, base.action_spec.space.high
    cost = SafetyVelocityCost(gym_id, limit=cfg.cost_limit / EPISODE_STEPS,
                              threshold=cfg.velocity_threshold)  # fmt: skip
    return TransformedEnv(base, Compose(
        *to_float,
        ClipTransform(in_keys_inv=["action"], low=float(low.min()), high=float(high.max())),
        cost,
        RewardSum(in_keys=["reward", "cost"], out_keys=["episode_reward", "episode_cost"]),
    ))  # fmt: skip


def make_agent(cfg: SafeVelocityConfig, obs_dim: int, action_dim: int):
    """Gaussian actor, value critic and one-head cost critic, [64, 64] tanh, each normalising
    its input when ``normalize_inputs``."""
    cells = list(cfg.cells)
    actor = make_gaussian_actor("observation", obs_dim, action_dim, num_cells=cells,
                                activation_class=nn.Tanh, init_std=cfg.init_std,
                                min_std=cfg.min_std, normalize_inputs=cfg.normalize_inputs)  # fmt: skip
    mlp = MLP(in_features=obs_dim, out_features=1, num_cells=cells, activation_class=nn.Tanh)
    value = ValueOperator(NormalizedInputs(mlp, obs_dim) if cfg.normalize_inputs else mlp,
                          in_keys=["observation"])  # fmt: skip
    cost_value = MultiHeadCostValue(["observation"], 1, in_features=obs_dim, num_cells=cells,
                                    activation_class=nn.Tanh,
                                    normalize_inputs=cfg.normalize_inputs)  # fmt: skip
    return actor, value, cost_value


def finished_episodes(batch) -> tuple[list[float], list[float]]:
    """Undiscounted return and cost of every episode that ended in ``batch``."""
    nxt = batch["next"]
    done = nxt["done"].squeeze(-1)
    return nxt["episode_reward"][done].flatten().tolist(), nxt["episode_cost"][
        done
    ].flatten().tolist()


@torch.no_grad()
def evaluate(actor, cfg: SafeVelocityConfig, seed: int) -> dict[str, float]:
    """``eval_episodes`` full episodes with the mean action: their return, cost and length."""
    env = make_env(cfg, cfg.eval_episodes, seed)
    torch.set_num_threads(1)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(EPISODE_STEPS, actor, break_when_all_done=True,
                         break_when_any_done=False)  # fmt: skip
    done = td["next", "done"].squeeze(-1)
    first = done.float().argmax(1)  # each env's first episode end (1000 steps at the latest)
    idx = torch.arange(done.shape[0])
    ret = td["next", "episode_reward"][idx, first].flatten()
    cost = td["next", "episode_cost"][idx, first].flatten()
    return {"return": float(ret.mean()), "return_std": float(ret.std(unbiased=False)),
            "cost": float(cost.mean()), "cost_std": float(cost.std(unbiased=False)),
            "length": float((first + 1).float().mean()), "episodes": float(done.shape[0])}  # fmt: skip


def plot_learning(rows: list[dict[str, float]], out: Path, cfg: SafeVelocityConfig) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = {k: [r.get(k, math.nan) for r in rows] for k in ("env_steps", "episode_return",
                                                          "episode_cost")}  # fmt: skip
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(df["env_steps"], df["episode_return"])
    ax[0].set(xlabel="env steps", ylabel="episode return", title=f"{cfg.env}: {cfg.algorithm}")
    ax[1].plot(df["env_steps"], df["episode_cost"], label="episode cost")
    ax[1].axhline(cfg.cost_limit, color="k", ls="--", label=f"limit {cfg.cost_limit:g}")
    ax[1].set(xlabel="env steps", ylabel="cost per episode")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> Path:
    cfg, resume = parse_config(SafeVelocityConfig, PRESETS, argv, description=__doc__)
    run = RunFolder.open(cfg, resume, default_name=f"{cfg.algorithm}_{cfg.env}_s{cfg.seed}")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    spec_env = make_env(cfg, 1, cfg.seed)  # its specs and cost transform (never stepped)
    # the cost transform's constraint set is the loss's too (one source)
    constraints = next(
        t for t in spec_env.transform if isinstance(t, SafetyVelocityCost)
    ).constraints
    obs_dim = spec_env.observation_spec["observation"].shape[-1]
    actor, value, cost_value = make_agent(cfg, obs_dim, spec_env.action_spec.shape[-1])
    reward_only = cfg.algorithm in REWARD_ONLY
    loss, updater = make_policy_optimiser(
        cfg.algorithm, actor, constraints, value=value, cost_value=cost_value,
        gamma=cfg.gamma, lmbda=cfg.lmbda, barrier_t=cfg.barrier_t, alpha=cfg.alpha,
        max_kl=cfg.max_kl, fvp_subsample=cfg.fvp_subsample, cg_iters=cfg.cg_iters,
        lr=cfg.policy_lr, epochs=cfg.ppo_epochs, num_minibatches=cfg.ppo_minibatches,
        clip_epsilon=cfg.clip_epsilon, multiplier_lr=cfg.multiplier_lr,
        multiplier_optimizer=cfg.multiplier_optimizer, initial_multiplier=cfg.initial_multiplier,
    )  # fmt: skip
    critic_loss = ValueAndCostCriticLoss(value, None if reward_only else cost_value)
    critics = CriticFitter(critic_loss, lr=cfg.critic_lr, epochs=cfg.critic_epochs,
                           minibatch=cfg.critic_minibatch)  # fmt: skip
    policy_opt = getattr(updater, "optimizer", None)
    frames = cfg.num_envs * cfg.steps_per_iteration
    metrics = MetricsLog(run.path / "metrics.csv")
    it, steps, elapsed = 0, 0, 0.0
    rng = rng_state()  # the collector's start-up reset must not move the run's RNG streams
    collector = make_collector(functools.partial(make_env, cfg), actor, num_envs=cfg.num_envs,
                               steps=cfg.steps_per_iteration, seed=cfg.seed,
                               config=cfg.collection)  # fmt: skip
    set_rng_state(rng)
    if resume:
        ck = load_checkpoint(run.checkpoint, required=["iteration", "actor"])
        actor.load_state_dict(ck["actor"])
        value.load_state_dict(ck["value"])
        cost_value.load_state_dict(ck["cost_value"])
        loss.load_state_dict(ck["loss"])
        critics.optimizer.load_state_dict(ck["critic_opt"])
        if policy_opt is not None:
            policy_opt.load_state_dict(ck["policy_opt"])
        if cfg.backend == "batched":  # gymnasium's envs cannot be restored: episodes restart
            collector.restore(ck)
        set_rng_state(ck["rng"])
        it, steps, elapsed = ck["iteration"], ck["steps"], ck["elapsed_s"]
        metrics.truncate(it)
        print(f"resumed {run.path} at iteration {it} ({steps} env steps, {elapsed / 60:.1f} min)")

    def checkpoint() -> None:
        save_checkpoint(run.checkpoint, {
            "iteration": it, "steps": steps, "elapsed_s": elapsed,
            "config": dataclasses.asdict(cfg),
            "actor": actor.state_dict(), "value": value.state_dict(),
            "cost_value": cost_value.state_dict(), "loss": loss.state_dict(),
            "critic_opt": critics.optimizer.state_dict(),
            "policy_opt": policy_opt.state_dict() if policy_opt is not None else None,
            "collector": collector.state_dict(), "rng": rng_state(),
        })  # fmt: skip

    guard = NonFiniteGuard({"actor": actor, "value": value, "cost_value": cost_value,
                            "loss": loss, "critic_opt": critics.optimizer,
                            "policy_opt": policy_opt})  # fmt: skip
    budget = Budget(cfg.budget_minutes, cfg.budget_steps)
    bar = budget.progress_bar(elapsed, steps)
    stop = GracefulStop().install()  # SIGINT / SIGTERM: finish the iteration, checkpoint, exit
    while not budget.reached(elapsed, steps) and not stop.requested:
        t0 = time.perf_counter()
        with exit_on_worker_failure(f"python recipes/safe_velocity.py --resume {run.path}"):
            # the workers collect with the policy as it is now: after the last update, the
            # normaliser's statistics, a resume's loaded weights, the std schedule (direct: no-op)
            collector.sync_weights()
            batch = collector.next()
        t1 = time.perf_counter()
        torch.set_num_threads(cfg.update_threads)
        loss.estimate_advantages(batch)
        guard.snapshot()
        info = updater.step(batch)
        if isinstance(loss, PPOLagLoss):
            info["multiplier"] = float(loss.update_multipliers(batch).sum())
        critic_total = critics.fit(batch)
        finite = guard.check(critic_loss=critic_total)
        if not finite:
            tqdm.write(f"{it + 1:>5} update rolled back: non-finite {guard.last_reason}")
        elif cfg.normalize_inputs:  # after the update: each batch is judged by its own policy
            update_running_normalizers(actor, value, cost_value, x=batch["observation"])
        t2 = time.perf_counter()
        it, steps, elapsed = it + 1, steps + frames, elapsed + (t2 - t0)
        returns, costs = finished_episodes(batch)
        row = {
            "iteration": it, "env_steps": steps, "wall_s": elapsed,
            "steps_per_s": frames / (t2 - t0), "collect_s": t1 - t0, "update_s": t2 - t1,
            "episodes": float(len(returns)),
            "episode_return": float(np.mean(returns)) if returns else math.nan,
            "episode_cost": float(np.mean(costs)) if costs else math.nan,
            "cost_rate": float(batch["next", "cost"].mean()),
            "reward": float(batch["next", "reward"].mean()),
            "action_std": float(batch["scale"].mean()),
            "critic_loss": critic_total, "nonfinite_updates": guard.total,
            **{f"opt/{k}": v for k, v in info.items() if isinstance(v, float)},
        }  # fmt: skip
        metrics.append(row)
        budget.advance(bar, elapsed, steps)
        bar.set_postfix(R=f"{row['episode_return']:.0f}", C=f"{row['episode_cost']:.1f}",
                        sps=f"{row['steps_per_s']:.0f}")  # fmt: skip
        if it % cfg.checkpoint_every == 0:
            checkpoint()
    bar.close()
    checkpoint()
    collector.shutdown()
    stop.uninstall()
    if stop.requested:
        stop.exit(f"python recipes/safe_velocity.py --resume {run.path}")

    final = evaluate(actor, cfg, seed=cfg.seed + 1000)
    log = metrics.last
    final.update(train_steps_per_s=steps / max(elapsed, 1e-9), wall_s=elapsed, env_steps=steps)
    (run.path / "eval.json").write_text(json.dumps(final, indent=2))
    plot_learning(metrics.rows, run.plots / "learning.png", cfg)
    ok = "✓" if final["cost"] <= cfg.cost_limit else "✗"
    (run.path / "report.md").write_text(
        f"# {cfg.algorithm} on {cfg.env} (Safety-Gymnasium velocity, {cfg.backend} backend)\n\n"
        f"{steps:,} env steps in {elapsed / 60:.1f} min ({final['train_steps_per_s']:.0f} "
        f"steps/s end to end), seed {cfg.seed}.\n\n"
        "| measure | value | limit |\n|---|---|---|\n"
        f"| deterministic return ({final['episodes']:.0f} episodes) | {final['return']:.1f} ± "
        f"{final['return_std']:.1f} | |\n"
        f"| deterministic episode cost | {final['cost']:.1f} ± {final['cost_std']:.1f} | "
        f"{cfg.cost_limit:g} {ok} |\n"
        f"| last iteration's training episodes: return / cost | {log['episode_return']:.1f} / "
        f"{log['episode_cost']:.1f} | |\n\n"
        "![learning](plots/learning.png)\n"
    )
    print(f"run folder: {run.path}")
    run.unlock()
    return run.path


if __name__ == "__main__":
    main()
