"""Train a constraint-satisfying locomotion teacher with IPO-TRPO (the main job).

The paper's recipe on the built-in Go1-class quadruped: 3 rewards, 11 constraints (10 measured by
the env + the policy's mirror symmetry), a teacher actor (privileged MLP encoder + MLP actor, a
Gaussian with state-independent std), a value critic and a multi-head cost critic, K-cost GAE,
adaptive thresholds (α = 0.02) and a log barrier (t = 100) optimised by a TRPO step.

    python recipes/ipo_teacher.py                          # default: 45 min on this 2-core machine
    python recipes/ipo_teacher.py --preset smoke           # ≤ 2 min, every artefact (CI)
    python recipes/ipo_teacher.py --algorithm p3o --seed 1 --budget-minutes 20
    python recipes/ipo_teacher.py --limit contact_velocity=0.1 --k-tracking 5
    python recipes/ipo_teacher.py --resume runs/ipo-trpo_go1_s0_20261214-060000

The run folder holds ``config.json`` (config, seed, package versions, git commit), ``metrics.csv``
(one row per iteration), ``checkpoints/latest.pt`` (atomic; policy, critics, optimiser, env and RNG
states), ``plots/*.png`` and ``report.md`` (the constraint-satisfaction table of a deterministic
evaluation). A killed run continues with ``--resume`` and ends exactly as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_cmdp.headless import choose_mujoco_gl

choose_mujoco_gl()  # before mujoco is imported: OSMesa for the video where installed, else off

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402
from torchrl.modules import MLP, ValueOperator  # noqa: E402
from tqdm import tqdm  # noqa: E402

import envs  # noqa: E402
from envs.command_response import command_response, command_response_table  # noqa: E402
from envs.evaluation import evaluate_policy, tracking_error_parts  # noqa: E402
from envs.report import constraint_line, write_report  # noqa: E402
from torchrl_cmdp import ConstraintSet  # noqa: E402
from torchrl_cmdp.checkpoint import CheckpointError, load_checkpoint, save_checkpoint  # noqa: E402
from torchrl_cmdp.modules import (  # noqa: E402
    MultiHeadCostValue,
    NormalizedInputs,
    PopArtOutput,
    TeacherActor,
    update_running_normalizers,
)
from torchrl_cmdp.objectives import (  # noqa: E402
    CPOLoss,
    IPOLoss,
    P3OLoss,
    PPOLagLoss,
    ValueAndCostCriticLoss,
)
from torchrl_cmdp.optim import CPOUpdater, FirstOrderUpdater, TrustRegionUpdater  # noqa: E402
from torchrl_cmdp.runs import (  # noqa: E402
    Budget,
    GracefulStop,
    MetricsLog,
    NonFiniteGuard,
    RunFolder,
    check_fields,
    load_config,
    parse_config,
    run_field_rules,
)

ALGORITHMS = ("ipo-trpo", "ipo-ppo", "cpo", "p3o", "ppo-lag", "trpo", "ppo")


@dataclass
class TeacherConfig:
    """Everything a run depends on (saved to ``config.json``; each field is a CLI flag)."""

    robot: str = "go1"
    """Built-in robot (``envs.ROBOTS``)."""
    algorithm: str = "ipo-trpo"
    """One of ipo-trpo, ipo-ppo, cpo, p3o, ppo-lag, trpo (reward only), ppo (reward only)."""
    seed: int = 0
    """Seed of torch, the env and the evaluation."""
    budget_minutes: float = 45.0
    """Wall-clock budget of training (evaluation and report come after it); 0 = no limit."""
    budget_steps: int = 0
    """Env-step budget; 0 = no limit. With both set, the first reached ends training. A
    step budget makes a run reproducible to the bit (a time budget depends on the machine)."""
    decimation: int = 4
    """Physics steps (5 ms) per policy step: 4 = 50 Hz, 2 = the paper's 100 Hz (no faster here:
    benchmarks/results/policy_rate/README.md)."""
    num_envs: int = 512
    """Parallel simulations."""
    steps_per_iteration: int = 24
    """Policy steps per env and iteration (batch = num_envs × this)."""
    gamma: float = 0.99
    """Discount γ (limits enter as D / (1 − γ))."""
    lmbda: float = 0.95
    """GAE λ for the reward and every cost."""
    barrier_t: float = 100.0
    """IPO's log-barrier t (paper: 100)."""
    alpha: float = 0.02
    """Adaptive-threshold margin α (paper: 0.02)."""
    max_kl: float = 0.02
    """Trust region δ (TRPO-based methods). Every step of the δ = 0.01 runs was accepted at its full
    natural-gradient length, i.e. δ bound the step; the mean's step scales with √δ·σ. δ = 0.05
    (seed 1) backtracked to 0.8 of the step and was no better at 15 min (0.494 vs 0.420–0.483)."""
    fvp_subsample: float = 0.2
    """Fraction of the batch used for Fisher-vector products (TRPO-based methods)."""
    cg_iters: int = 10
    """Conjugate-gradient iterations (TRPO-based methods)."""
    ppo_epochs: int = 5
    """Epochs per iteration (first-order methods)."""
    ppo_minibatches: int = 4
    """Minibatches per epoch (first-order methods)."""
    policy_lr: float = 1e-3
    """Adam learning rate of the policy (first-order methods)."""
    clip_epsilon: float = 0.2
    """PPO clip range (first-order methods)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the value and cost critics."""
    critic_epochs: int = 5
    """Critic regression passes per iteration. Fitting both critics is the largest part of the
    update (5 passes: 0.57–0.67 s of a 2.4 s iteration, profiled on 512 × 24 steps); 2 passes
    give 17% more steps in 45 min but were not better per seed (seed 1 0.185 vs 0.250, seed 0
    0.377 vs 0.169: benchmarks/results/teacher_default/README.md)."""
    critic_minibatch: int = 4096
    """Critic minibatch size."""
    stagger_episodes: bool = True
    """Start training with the envs spread over their episodes (random time-limit count and
    command-resample time), so timeouts and command changes are not synchronous."""
    init_std: float = 0.1
    """Initial action std (state independent). From 0.3 the first ~8 min went into shrinking it
    to 0.1 while the mean barely moved (benchmarks/results/teacher_default/README.md); 0.6
    drowned the signal in jitter."""
    min_std: float = 0.1
    """Floor of the action std; with ``std_decay_steps`` > 0, where the std schedule ends.
    Learned without a floor, the std fell to 0.05 within 20 min and, the TRPO step being
    KL-bounded (mean step ∝ σ√δ), the mean's steps shrank with it; at the 0.1 floor it stays
    there all run (the learned std presses against it)."""
    std_decay_steps: int = 0
    """> 0: the std is not learned but scheduled — it falls linearly from ``init_std`` to
    ``min_std`` over this many env steps, and the trust region grows as δ·(init_std / std)², so
    the mean's step (∝ σ√δ) stays what it was at ``init_std``. 0 (default): learned, floored at
    ``min_std``. Motive: the exploration noise itself costs constraint budget (the v4 seed-0
    policy has orthogonal velocity 0.147 deterministic, 0.202 / 0.314 with std 0.05 / 0.1 on its
    actions, against a 0.35 limit). Measured on seed 1 (benchmarks/results/teacher_default/
    README.md): a fixed 0.05 from the start learned the trot slower (0.805 at 15 min, v4 0.489);
    0.1 → 0.05 over 5 M steps was ahead at 15 min (0.436) but behind v4 per env step by 30 min
    (0.352 at 10.3 M steps, v4 0.279), so it is not the default."""
    normalize_inputs: bool = True
    """Running mean/std normalisation of ``[observation, privileged]`` inside the actor and both
    critics (``RunningNormalizer``, updated after each policy update). Raw, the base velocity the
    tracking reward is about spans ~0.05 while joint velocities span ~2 (measured on a
    floor_seed1 rollout). With it seed 1 walked forward within 45 min (0.250 vs 0.404 without;
    seed 0: 0.169; benchmarks/results/teacher_default/README.md). Runs made before this field
    existed had none."""
    normalize_values: bool = False
    """PopArt output scaling of the value critic (``PopArtOutput``): its network regresses
    ``(V − μ) / σ`` with (μ, σ) moving averages of the value targets, updated after each GAE
    with the outputs preserved exactly."""
    actor_cells: tuple[int, ...] = (128, 64, 32)
    """Hidden layers of the actor MLP. legged_gym's flat-ground size; on this machine the update
    (critic fitting and the TRPO step) took 1.0–1.2 s per 512 × 24 batch with it against
    1.75–2.1 s with (256, 128, 64) — 5.0–5.6k instead of 3.5–4.1k steps/s in the same hour.
    Seeds 0 / 1: 0.165 / 0.236 (v3's larger nets: 0.169 / 0.250), ahead of v3 per env step in
    the middle of training (benchmarks/results/teacher_default/README.md)."""
    critic_cells: tuple[int, ...] = (128, 64, 32)
    """Hidden layers of the value and cost critics (see ``actor_cells``)."""
    latent_dim: int = 16
    """Size of the privileged encoder's latent."""
    symmetry: bool = True
    """Add the paper's symmetry constraint (IPO methods; limit 0.1)."""
    limits: dict[str, float] = field(default_factory=dict)
    """Constraint-limit overrides by name (``--limit contact_velocity=0.1``)."""
    tracking_kernel: str = "l2"
    """Command-tracking reward kernel: ``l2`` (paper default) or ``exp``."""
    k_tracking: float = 10.0
    """k_c of the tracking reward."""
    k_smoothness: float = 0.06
    """k_s of the smoothness reward."""
    torque_scale: float = 0.5
    """s_τ in k_τ = s_τ·k̂_τ·m̄/m — the one reward knob the paper adjusts per robot. With s_τ 1 the
    Go1 walker followed half the forward command ((1, 0, 0) → 0.50 m/s; an 8-min fine-tune at 0.3
    took its v_x error part 0.082 → 0.038); from scratch, seed 1 reached 0.189 with 0.5 against
    0.236 with 1, ahead at every evaluation from 10 min on (0.2 learned slower in the first
    15 min: benchmarks/results/teacher_default/README.md)."""
    command_vx: tuple[float, float] = (-1.0, 1.0)
    """Forward velocity command range (m/s)."""
    command_vy: tuple[float, float] = (-0.5, 0.5)
    """Lateral velocity command range (m/s)."""
    command_wz: tuple[float, float] = (-1.0, 1.0)
    """Yaw-rate command range (rad/s)."""
    command_keep_prob: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Probability that each training command component (v_x, v_y, ω_z) is drawn from its range,
    else 0 (``LocomotionConfig.command_keep_prob``). Evaluation always draws all three."""
    terrain: str = "flat"
    """``flat``, ``mixed`` (the five types) or one terrain type (``envs.terrain.TERRAINS``)."""
    terrain_curriculum: str = "curriculum"
    """On generated terrain: ``curriculum`` (stage caps rise with traversability), ``uniform`` or
    ``off`` (every tile at stage 0)."""
    curriculum_threshold: float = 0.8
    """A terrain type's stage cap rises when the mean traversability of its last
    ``curriculum_window`` episodes at the cap exceeds this (in [0, 1])."""
    curriculum_window: int = 20
    """Episodes at the cap, per terrain type, averaged for a curriculum decision."""
    domain_randomization: bool = False
    """Turn on all six randomisations (``envs.DomainRandomization.paper()``)."""
    eval_envs: int = 64
    """Envs of the final deterministic evaluation (paper metric: 64)."""
    eval_seconds: float = 10.0
    """Length of the final evaluation (s)."""
    eval_every_minutes: float = 5.0
    """Also evaluate during training this often (learning curve vs wall time); 0 = never."""
    probe_envs: int = 8
    """Envs per held command of the final command-response probe (``envs.command_response``:
    forward, backward, left, right, turn left / right, a mix, stand)."""
    probe_seconds: float = 8.0
    """How long each probe command is held (s)."""
    probe_settle_s: float = 2.0
    """The first seconds of each probe are left out of the reached velocity (s)."""
    checkpoint_every: int = 10
    """Write ``checkpoints/latest.pt`` every this many iterations (and at the end, and on
    SIGINT / SIGTERM)."""
    max_nonfinite_updates: int = 3
    """An update that leaves a non-finite parameter or critic loss is rolled back and counted
    (``nonfinite_updates`` in metrics.csv); this many in a row stop the run."""
    video: bool = True
    """Render one evaluation episode to ``video.mp4`` when a renderer is available."""
    video_seconds: float = 6.0
    """Length of that video (s)."""
    update_threads: int = 2
    """Torch threads of the update (collection runs torch on 1 thread: MuJoCo's rollout threads
    own the cores then; measured here the update takes 1.2 s on 2 threads vs 2.2 s on 1)."""
    symmetry_samples: int = 2048
    """States per batch on which the symmetry cost is estimated (all: 0)."""
    init_from: str = ""
    """A run folder whose checkpoint initialises the actor and both critics (fine-tuning: other
    terrain, limits or rewards); the optimiser, thresholds and env start fresh. Empty: from
    scratch."""
    output_dir: str = "runs"
    """Parent folder of the run folder."""
    run_name: str = ""
    """Run folder name; empty: ``<algorithm>_<robot>_s<seed>_<date>``."""
    preset: str = "default"
    """``default`` or ``smoke`` (a ≤ 2 min run that writes every artefact)."""

    def validate(self) -> TeacherConfig:
        """Refuses values outside their range with a ``ValueError`` naming the field."""
        pos, nonneg = (lambda v: v > 0, "must be > 0"), (lambda v: v >= 0, "must be ≥ 0")
        at_least_1 = (lambda v: v >= 1, "must be an integer ≥ 1")
        cells = (lambda v: all(isinstance(c, int) and c >= 1 for c in v),
                 "must be layer widths, integers ≥ 1")  # fmt: skip
        flags = ("stagger_episodes", "normalize_inputs", "normalize_values", "symmetry",
                 "domain_randomization")  # fmt: skip
        rules = {
            **run_field_rules(self),
            "algorithm": (str, lambda v: v in ALGORITHMS, f"must be one of {ALGORITHMS}"),
            "gamma": (float, lambda v: 0 < v < 1, "must lie in (0, 1)"),
            "lmbda": (float, lambda v: 0 <= v <= 1, "must lie in [0, 1]"),
            "barrier_t": (float, *pos),
            "alpha": (float, *nonneg),
            "max_kl": (float, *pos),
            "fvp_subsample": (float, lambda v: 0 < v <= 1, "must lie in (0, 1]"),
            "cg_iters": (int, *at_least_1),
            "ppo_epochs": (int, *at_least_1),
            "ppo_minibatches": (
                int,
                lambda v: 1 <= v <= self.num_envs * self.steps_per_iteration,
                "must lie in [1, num_envs × steps_per_iteration]",
            ),
            "policy_lr": (float, *pos),
            "clip_epsilon": (float, *pos),
            "critic_lr": (float, *pos),
            "critic_epochs": (int, *at_least_1),
            "critic_minibatch": (int, *at_least_1),
            "init_std": (float, *pos),
            "min_std": (
                float,
                lambda v: 0 < v <= self.init_std,
                f"must lie in (0, init_std = {self.init_std}]",
            ),
            "std_decay_steps": (int, nonneg[0], "must be an integer ≥ 0 (0 = off)"),
            "actor_cells": (tuple, *cells),
            "critic_cells": (tuple, *cells),
            "latent_dim": (int, *at_least_1),
            "limits": (
                dict,
                lambda v: all(isinstance(k, str) for k in v),
                "must map names to limits",
            ),
            "eval_every_minutes": (float, nonneg[0], "must be ≥ 0 (0 = never)"),
            "probe_envs": (int, *at_least_1),
            "probe_seconds": (float, *pos),
            "probe_settle_s": (
                float,
                lambda v: 0 <= v < self.probe_seconds,
                f"must lie in [0, probe_seconds = {self.probe_seconds})",
            ),
            "max_nonfinite_updates": (int, *at_least_1),
            "video_seconds": (float, *pos),
            "symmetry_samples": (int, nonneg[0], "must be an integer ≥ 0 (0 = all states)"),
            "init_from": (
                str,
                lambda v: not v or (Path(v) / "checkpoints" / "latest.pt").is_file(),
                "must be empty or a run folder with checkpoints/latest.pt",
            ),
            "preset": (str, lambda v: v in PRESETS, f"must be one of {sorted(PRESETS)}"),
            "terrain_curriculum": (
                str,
                lambda v: v in ("curriculum", "uniform", "off"),
                "must be 'curriculum', 'uniform' or 'off'",
            ),
            **{f: (bool, None, "must be true or false") for f in flags},
        }
        check_fields(self, rules)
        try:  # the env's own fields (robot, rewards, commands, terrain) by its own rules
            self.env_config().validate()
        except ValueError as err:
            raise ValueError(
                f"TeacherConfig.{str(err).removeprefix('LocomotionConfig.')}"
            ) from None
        try:
            for k, v in self.limits.items():
                if not (isinstance(v, (int, float)) and math.isfinite(v)):
                    raise ValueError(f"{k}={v!r} must be a finite number")
            envs.paper_constraints(self.robot, **self.limits)
        except (ValueError, TypeError, KeyError) as err:
            raise ValueError(f"TeacherConfig.limits: {str(err).strip(chr(39))}") from None
        return self

    def env_config(self, num_envs: int | None = None, seed: int | None = None):
        """The :class:`envs.LocomotionConfig` of this run's training env."""
        flat = self.terrain == "flat"

        def as_tuple(v):  # a JSON list back to a tuple; anything else is left to validate()
            return tuple(v) if isinstance(v, (list, tuple)) else v

        return envs.LocomotionConfig(
            robot=self.robot,
            num_envs=self.num_envs if num_envs is None else num_envs,
            seed=self.seed if seed is None else seed,
            decimation=self.decimation,
            tracking_kernel=self.tracking_kernel,
            k_tracking=self.k_tracking,
            k_smoothness=self.k_smoothness,
            torque_scale=self.torque_scale,
            command_vx=as_tuple(self.command_vx),
            command_vy=as_tuple(self.command_vy),
            command_wz=as_tuple(self.command_wz),
            command_keep_prob=as_tuple(self.command_keep_prob),
            terrain=self.terrain,
            terrain_curriculum="off" if flat else self.terrain_curriculum,
            curriculum_threshold=self.curriculum_threshold,
            curriculum_window=self.curriculum_window,
            randomization=envs.DomainRandomization.paper()
            if self.domain_randomization
            else envs.DomainRandomization(),
        )


# Values for fields that older runs' config.json lack, as those runs ran (``load_config``). Set
# after the class: a string-annotated ClassVar is not recognised when the script runs as
# ``__main__`` under another runner (``python -m cProfile``), and a dict field is refused.
TeacherConfig.LEGACY_DEFAULTS = {"normalize_inputs": False, "std_decay_steps": 0}

PRESETS: dict[str, dict] = {
    "default": {},
    "smoke": dict(
        budget_minutes=0.0,
        budget_steps=64 * 16 * 6,
        num_envs=64,
        steps_per_iteration=16,
        critic_epochs=2,
        eval_envs=8,
        eval_seconds=1.0,
        eval_every_minutes=0.0,
        checkpoint_every=2,
        video_seconds=1.0,
        probe_envs=2,
        probe_seconds=1.0,
        probe_settle_s=0.5,
        # the std schedule (off by default) runs to its end within the run, so the resume test
        # covers it
        std_decay_steps=64 * 16 * 4,
        min_std=0.05,
    ),
}


# ----------------------------------------------------------------------------- building blocks
def make_env(cfg: TeacherConfig, num_envs: int, seed: int) -> TransformedEnv:
    """The task with the paper's cost transform (costs [N, 10] under ``("next", "cost")``)."""
    base = envs.LeggedLocomotion(cfg.env_config(num_envs, seed))
    return TransformedEnv(base, envs.paper_cost_transform(base, **cfg.limits))


def make_agent(cfg: TeacherConfig, core) -> tuple[TeacherActor, ValueOperator, MultiHeadCostValue]:
    actor = TeacherActor(
        core.obs_dim,
        core.priv_dim,
        core.nj,
        latent_dim=cfg.latent_dim,
        actor_cells=cfg.actor_cells,
        init_std=cfg.init_std,
        min_std=cfg.min_std,
        normalize_inputs=cfg.normalize_inputs,
    )
    if cfg.std_decay_steps > 0:  # scheduled, not learned (``scheduled_std``)
        actor.net.head.std_parameter.requires_grad_(False)
    width = core.obs_dim + core.priv_dim
    value_net = MLP(
        in_features=width, out_features=1, num_cells=list(cfg.critic_cells), activation_class=nn.ELU
    )
    value_net = NormalizedInputs(value_net, width) if cfg.normalize_inputs else value_net
    if cfg.normalize_values:
        value_net = PopArtOutput(value_net, 1)
    value = ValueOperator(value_net, in_keys=["observation", "privileged"])
    cost_value = MultiHeadCostValue(
        ["observation", "privileged"],
        len(envs.ENV_CONSTRAINTS),
        in_features=width,
        num_cells=list(cfg.critic_cells),
        normalize_inputs=cfg.normalize_inputs,
    )
    return actor, value, cost_value


def make_optimiser(cfg: TeacherConfig, actor, value, cost_value, core, constraints: ConstraintSet):
    """The policy loss and its updater for ``cfg.algorithm``."""
    algo = cfg.algorithm
    reward_only = algo in ("trpo", "ppo")
    cs = ConstraintSet([], allow_empty=True) if reward_only else constraints
    common = dict(gamma=cfg.gamma, critic_network=value)
    if not reward_only:
        common["cost_critic_network"] = cost_value
    symmetry = (
        envs.symmetry_constraint(core, max_samples=cfg.symmetry_samples or None)
        if cfg.symmetry and algo.startswith("ipo")
        else None
    )
    first_order = dict(lr=cfg.policy_lr, epochs=cfg.ppo_epochs, num_minibatches=cfg.ppo_minibatches)
    trust = dict(max_kl=cfg.max_kl, fvp_subsample=cfg.fvp_subsample, cg_iters=cfg.cg_iters)
    if algo in ("ipo-trpo", "trpo"):
        loss = IPOLoss(
            actor, cs, barrier_t=cfg.barrier_t, alpha=cfg.alpha, symmetry=symmetry, **common
        )
        updater = TrustRegionUpdater(loss, **trust)
    elif algo in ("ipo-ppo", "ppo"):
        loss = IPOLoss(
            actor, cs, barrier_t=cfg.barrier_t, alpha=cfg.alpha, symmetry=symmetry,
            clip_epsilon=cfg.clip_epsilon, **common,
        )  # fmt: skip
        updater = FirstOrderUpdater(loss, **first_order)
    elif algo == "cpo":
        loss = CPOLoss(actor, cs, **common)
        updater = CPOUpdater(loss, **trust)
    elif algo == "p3o":
        loss = P3OLoss(actor, cs, clip_epsilon=cfg.clip_epsilon, **common)
        updater = FirstOrderUpdater(loss, **first_order)
    elif algo == "ppo-lag":
        loss = PPOLagLoss(actor, cs, clip_epsilon=cfg.clip_epsilon, **common)
        updater = FirstOrderUpdater(loss, **first_order)
    else:
        raise ValueError(f"TeacherConfig: 'algorithm' must be one of {ALGORITHMS}, got {algo!r}.")
    loss.make_value_estimator(lmbda=cfg.lmbda)
    return loss, updater, symmetry


def collect(env, actor, td, steps: int):
    """``steps`` policy steps of every env (stochastic actions); partial resets as torchrl's."""
    out = []
    torch.set_num_threads(1)  # MuJoCo's rollout threads use the cores while the env steps
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(steps):
            td = actor(td)
            step_td, td = env.step_and_maybe_reset(td)
            out.append(step_td)
    return torch.stack(out, dim=1).contiguous(), td


def scheduled_std(cfg: TeacherConfig, steps: int) -> float | None:
    """The action std after ``steps`` env steps (``std_decay_steps``); None: the std is learned."""
    if cfg.std_decay_steps <= 0:
        return None
    f = min(1.0, steps / cfg.std_decay_steps)
    return cfg.init_std + f * (cfg.min_std - cfg.init_std)


def fit_critics(critic_loss, critic_opt, batch, cfg: TeacherConfig) -> float:
    flat = batch.reshape(-1).select(*critic_loss.in_keys)  # 4 of the batch's 45 entries
    last = 0.0
    for _ in range(cfg.critic_epochs):
        for idx in torch.randperm(flat.numel()).split(cfg.critic_minibatch):
            critic_opt.zero_grad()
            total = critic_loss.total(critic_loss(flat[idx]))
            total.backward()
            nn.utils.clip_grad_norm_(critic_opt.param_groups[0]["params"], 1.0)
            critic_opt.step()
            last = float(total.detach())
    return last


def rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> Path:
    cfg, resume = parse_config(TeacherConfig, PRESETS, argv, description=__doc__)
    run = RunFolder.open(cfg, resume, default_name=f"{cfg.algorithm}_{cfg.robot}_s{cfg.seed}")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    env = make_env(cfg, cfg.num_envs, cfg.seed)
    base, core = env.base_env, env.base_env.core
    constraints = envs.paper_constraints(cfg.robot, **cfg.limits)
    actor, value, cost_value = make_agent(cfg, core)
    loss, updater, symmetry = make_optimiser(cfg, actor, value, cost_value, core, constraints)
    reward_only = cfg.algorithm in ("trpo", "ppo")
    critic_loss = ValueAndCostCriticLoss(value, None if reward_only else cost_value)
    critic_params = list(value.parameters()) + (
        [] if reward_only else list(cost_value.parameters())
    )
    critic_opt = torch.optim.Adam(critic_params, lr=cfg.critic_lr)
    policy_opt = getattr(updater, "optimizer", None)

    frames = cfg.num_envs * cfg.steps_per_iteration
    metrics = MetricsLog(run.path / "metrics.csv")
    it, steps, elapsed = 0, 0, 0.0

    def load_networks(ck: dict) -> None:
        actor.load_state_dict(ck["actor"])
        value.load_state_dict(ck["value"])
        cost_value.load_state_dict(ck["cost_value"])

    td = env.reset()
    if resume:
        ck = load_checkpoint(run.checkpoint, required=["iteration", "actor", "env", "carrier"])
        load_networks(ck)
        loss.load_state_dict(ck["loss"])
        critic_opt.load_state_dict(ck["critic_opt"])
        if policy_opt is not None:
            policy_opt.load_state_dict(ck["policy_opt"])
        base.load_state_dict(ck["env"])
        td = ck["carrier"]
        set_rng_state(ck["rng"])
        it, steps, elapsed = ck["iteration"], ck["steps"], ck["elapsed_s"]
        metrics.truncate(it)
        print(f"resumed {run.path} at iteration {it} ({steps} env steps, {elapsed / 60:.1f} min)")
    else:
        if cfg.init_from:
            path = Path(cfg.init_from) / "checkpoints" / "latest.pt"
            ck = load_checkpoint(path, required=["actor", "value", "cost_value"])
            source = load_config(TeacherConfig, cfg.init_from)
            if source.normalize_inputs != cfg.normalize_inputs:
                raise SystemExit(
                    f"--init-from {cfg.init_from}: that run has normalize_inputs="
                    f"{source.normalize_inputs}; add --normalize-inputs {source.normalize_inputs}."
                )
            try:
                load_networks(ck)
            except RuntimeError as err:  # other layer sizes
                raise SystemExit(
                    f"--init-from {cfg.init_from}: its networks do not fit this config "
                    f"(robot, cells, latent): {str(err).splitlines()[0]}"
                ) from None
            print(f"initialised from {cfg.init_from} (its iteration {ck.get('iteration')})")
        if cfg.stagger_episodes:
            core.stagger_episodes()

    def checkpoint() -> None:
        save_checkpoint(
            run.checkpoint,
            {
                "iteration": it,
                "steps": steps,
                "elapsed_s": elapsed,
                "config": dataclasses.asdict(cfg),
                "actor": actor.state_dict(),
                "value": value.state_dict(),
                "cost_value": cost_value.state_dict(),
                "loss": loss.state_dict(),
                "critic_opt": critic_opt.state_dict(),
                "policy_opt": policy_opt.state_dict() if policy_opt is not None else None,
                "env": base.state_dict(),
                "carrier": td,
                "rng": rng_state(),
            },
        )

    def evaluate(num_envs: int = cfg.eval_envs) -> dict[str, float]:
        torch.set_num_threads(1)
        # on a curriculum: the terrain its caps have reached, not a fresh curriculum's flat tiles
        reached = base.core.curriculum.state_dict() if base.core.curriculum is not None else None
        return evaluate_policy(actor, base.config, num_envs=num_envs, seconds=cfg.eval_seconds,
                               seed=cfg.seed + 1000, limits=cfg.limits, symmetry=symmetry,
                               terrain_curriculum_state=reached)  # fmt: skip

    # an update that leaves NaN/inf behind is undone (the batch is dropped) and counted
    guard = NonFiniteGuard(
        {"actor": actor, "value": value, "cost_value": cost_value, "loss": loss,
         "critic_opt": critic_opt, "policy_opt": policy_opt},
        max_in_a_row=cfg.max_nonfinite_updates,
    )  # fmt: skip
    budget = Budget(cfg.budget_minutes, cfg.budget_steps)
    bar = budget.progress_bar(elapsed, steps)
    tqdm.write(constraint_line(constraints, None, header=True))
    stop = GracefulStop().install()  # SIGINT / SIGTERM: finish the iteration, checkpoint, exit
    next_eval = (
        (elapsed // (60 * cfg.eval_every_minutes) + 1) * 60 * cfg.eval_every_minutes
        if cfg.eval_every_minutes > 0
        else float("inf")
    )
    while not budget.reached(elapsed, steps) and not stop.requested:
        t0 = time.perf_counter()
        std = scheduled_std(cfg, steps)
        if std is not None:  # set before collecting: the batch's policy is the one updated
            actor.net.head.set_std(std)
            if hasattr(updater, "max_kl"):
                updater.max_kl = cfg.max_kl * (cfg.init_std / std) ** 2
        batch, td = collect(env, actor, td, cfg.steps_per_iteration)
        t1 = time.perf_counter()
        torch.set_num_threads(cfg.update_threads)
        loss.estimate_advantages(batch)
        if cfg.normalize_values:  # towards this batch's targets; V(s) itself is unchanged
            value.module.update(batch[critic_loss.tensor_keys.value_target])
        t_gae = time.perf_counter()
        guard.snapshot()
        info = updater.step(batch)
        if isinstance(loss, PPOLagLoss):
            loss.update_multipliers(batch)
        t_policy = time.perf_counter()
        critic_total = fit_critics(critic_loss, critic_opt, batch, cfg)
        t_critic = time.perf_counter()
        try:
            finite = guard.check(critic_loss=critic_total)
        except FloatingPointError as err:
            checkpoint()  # the last finite networks, for a look or a resume with other settings
            raise SystemExit(
                f"error: iteration {it + 1}: {err} Checkpoint: {run.checkpoint}"
            ) from None
        if not finite:
            tqdm.write(f"{it + 1:>5} update rolled back: non-finite {guard.last_reason}")
        elif cfg.normalize_inputs:  # after the update, so each batch is judged by its own policy
            x = torch.cat([batch["observation"], batch["privileged"]], dim=-1)
            update_running_normalizers(actor, value, cost_value, x=x)
        t2 = time.perf_counter()
        it += 1
        steps += frames
        elapsed += t2 - t0
        nxt = batch["next"]
        cost = nxt["cost"].reshape(-1, len(constraints)).mean(0)
        row = {
            "iteration": it,
            "env_steps": steps,
            "wall_s": elapsed,
            "steps_per_s": frames / (t2 - t0),
            "collect_s": t1 - t0,
            "update_s": t2 - t1,
            # the update's parts (benchmarks/iteration_profile.py)
            "gae_s": t_gae - t1,
            "policy_step_s": t_policy - t_gae,
            "critic_fit_s": t_critic - t_policy,
            "normalizer_s": t2 - t_critic,
            "reward": float(nxt["reward"].mean()),
            "tracking_error": float(nxt["signals", "tracking_error"].mean()),
            **tracking_error_parts(nxt["signals"]),
            **{
                f"reward/{k}": float(nxt["reward_terms", k].mean())
                for k in ("tracking", "torque", "smoothness")
            },
            **{f"cost/{n}": c for n, c in zip(constraints.names, cost.tolist())},
            "action_std": float(batch["scale"].mean()),
            **({"max_kl": updater.max_kl} if hasattr(updater, "max_kl") else {}),
            "critic_loss": critic_total,
            "episodes_done": float(nxt["done"].sum()),
            "falls": float(nxt["terminated"].sum()),
            "nonfinite_updates": guard.total,
            **{f"opt/{k}": v for k, v in info.items() if isinstance(v, float)},
        }
        if core.curriculum is not None:  # the curriculum state over training (plots/curriculum.png)
            row.update(
                {
                    f"curriculum/{t}": float(c)
                    for t, c in zip(core.curriculum.types, core.curriculum.caps)
                }
            )
            row["curriculum/mean_stage"] = float(core.tiles.tile_stage.mean())
        t3 = time.perf_counter()
        if symmetry is not None:
            with torch.no_grad():
                row["cost/symmetry"] = float(symmetry.cost(actor, batch.reshape(-1)[:4096]))
        if elapsed >= next_eval:
            # The learning curve's deterministic evaluations count against the time budget.
            t4 = time.perf_counter()
            ev = evaluate()
            row.update({f"eval/{k}": v for k, v in ev.items()})
            next_eval += 60 * cfg.eval_every_minutes
            row["eval_s"] = time.perf_counter() - t4
        # logging counts against the budget too (it is part of what an iteration costs)
        row["log_s"] = time.perf_counter() - t3 - row.get("eval_s", 0.0)
        elapsed += time.perf_counter() - t3
        metrics.append(row)
        budget.advance(bar, elapsed, steps)
        parts = "/".join(f"{row[f'tracking_error/{k}']:.3f}" for k in ("vx", "vy", "wz"))
        bar.set_postfix(sps=f"{row['steps_per_s']:.0f}", R=f"{row['reward']:.2f}",
                        err=f"{row['tracking_error']:.3f}")  # fmt: skip
        extra = {"symmetry": row["cost/symmetry"]} if "cost/symmetry" in row else {}
        tqdm.write(
            f"{it:>5} err vx/vy/wz {parts}  "
            + constraint_line(constraints, cost.tolist(), extra=extra)
        )
        if it % cfg.checkpoint_every == 0:
            checkpoint()
    bar.close()
    checkpoint()
    stop.uninstall()
    if stop.requested:
        stop.exit(f"python recipes/ipo_teacher.py --resume {run.path}")

    # --- final deterministic evaluation → report card, plots, video
    final = evaluate()
    (run.path / "eval.json").write_text(json.dumps(final, indent=2))
    probes = command_response(actor, base.config, num_envs=cfg.probe_envs,
                              seconds=cfg.probe_seconds, settle_s=cfg.probe_settle_s,
                              seed=cfg.seed + 1000)  # fmt: skip
    (run.path / "command_response.json").write_text(json.dumps(probes, indent=2))
    write_report(
        run,
        cfg,
        constraints,
        final,
        metrics,
        actor=actor if cfg.video else None,
        env_config=base.config,
        symmetry_limit=0.1 if symmetry is not None else None,
        video_seconds=cfg.video_seconds,
        command_response=probes,
        probe_seconds=(cfg.probe_seconds, cfg.probe_settle_s),
    )
    tqdm.write("\n".join(command_response_table(probes)))
    print(f"run folder: {run.path}")
    return run.path


if __name__ == "__main__":
    try:
        main()
    except (CheckpointError, FileNotFoundError, FileExistsError) as err:
        raise SystemExit(f"error: {err}") from None
