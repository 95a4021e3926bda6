"""Deterministic evaluation of a locomotion policy: the paper's metrics from one batched rollout.

:func:`evaluate_policy` runs ``num_envs`` copies of the task for ``seconds`` with the policy's
mean action (torchrl's ``ExplorationType.DETERMINISTIC``) and returns per-step averages:

* ``tracking_error`` — E[‖cmd_vxy − v_xy‖² + (cmd_ωz − ω_z)²] (the paper's metric), and its
  parts ``tracking_error/vx``, ``/vy``, ``/wz``;
* ``cost/<name>`` — each constraint's per-step cost, in the unit of its limit ``D``;
* ``reward/<term>`` — the reward terms; ``torque_sq`` = E‖τ‖² (N²m²) and ``smoothness`` =
  E[‖Δq_des‖² + ‖Δ²q_des‖²] (rad²), the quantities the torque and smoothness rewards scale
  (measured as signals, so they are defined whatever the coefficients, zero included);
* ``traversability`` — :func:`traversability`; ``falls`` — terminations per env-minute;
* ``terrain_mean_stage`` — on generated terrain, the mean stage of the tiles the envs started on.

Example:
    >>> import envs, torch
    >>> from torchrl_cmdp.modules import TeacherActor
    >>> base = envs.LeggedLocomotion(num_envs=2)
    >>> actor = TeacherActor(base.core.obs_dim, base.core.priv_dim, base.core.nj)
    >>> m = evaluate_policy(actor, base.config, num_envs=2, seconds=0.2)
    >>> 0 <= m["traversability"] <= 1
    True
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from envs.command_response import command_response
from envs.config import LocomotionConfig
from envs.constraints import paper_constraints, paper_cost_transform
from envs.locomotion import LeggedLocomotion
from envs.measures import command_progress
from torchrl_cmdp import ConstraintSet

__all__ = [
    "command_response",
    "evaluate_policy",
    "summarize_rollout",
    "tracking_error_parts",
    "traversability",
]


def _tracked_velocity(signals: TensorDictBase) -> torch.Tensor:
    """``(v_x, v_y, ω_z)`` in the body frame, the components the command asks for."""
    return torch.cat([signals["base_lin_vel"][..., :2], signals["base_ang_vel"][..., 2:]], -1)


def tracking_error_parts(signals: TensorDictBase) -> dict[str, float]:
    """``tracking_error/vx``, ``/vy``, ``/wz``: the mean of (cmd_vx − v_x)², (cmd_vy − v_y)² and
    (cmd_ωz − ω_z)² over all steps — which command component the policy does not follow yet
    (their sum is the tracking error)."""
    part = ((signals["command"] - _tracked_velocity(signals)) ** 2).reshape(-1, 3).mean(0)
    return {f"tracking_error/{k}": float(v) for k, v in zip(("vx", "vy", "wz"), part)}


def traversability(command: torch.Tensor, lin_vel: torch.Tensor, min_speed: float = 0.1):
    """Progress along the commanded direction relative to the command, in [0, 1] (Lee et al. 2020).

    Per step ``clip(v_xy·ĉ / ‖c_xy‖, 0, 1)``, averaged over steps whose planar command is at least
    ``min_speed`` (turn-in-place commands carry no direction); NaN when there are none.
    """
    progress, keep = command_progress(
        np.asarray(command[..., :2], dtype=np.float64),
        np.asarray(lin_vel[..., :2], dtype=np.float64),
        min_speed,
    )
    return float(progress[keep].mean()) if keep.any() else float("nan")


def summarize_rollout(
    rollout: TensorDictBase, constraint_names, policy_dt: float
) -> dict[str, float]:
    """The evaluation metrics from a ``[N, T]`` rollout of the task (see the module docstring)."""
    nxt = rollout["next"]
    out: dict[str, float] = {
        "tracking_error": float(nxt["signals", "tracking_error"].mean()),
        "reward": float(nxt["reward"].mean()),
    }
    out.update(tracking_error_parts(nxt["signals"]))
    cost = nxt["cost"].reshape(-1, len(constraint_names)).mean(0)
    out.update({f"cost/{n}": float(c) for n, c in zip(constraint_names, cost.tolist())})
    for k, v in nxt["reward_terms"].items():  # the env's terms (and a CostPenalty's, if any)
        out[f"reward/{k}"] = float(v.mean())
    out["torque_sq"] = float(nxt["signals", "torque_sq"].mean())  # measured: any coefficient
    out["smoothness"] = float(nxt["signals", "smoothness"].mean())
    out["traversability"] = traversability(
        nxt["signals", "command"], nxt["signals", "base_lin_vel"]
    )
    minutes = rollout.batch_size.numel() * policy_dt / 60
    out["falls_per_env_minute"] = float(nxt["terminated"].sum()) / minutes
    out["env_steps"] = float(rollout.batch_size.numel())
    return out


def evaluate_policy(
    policy,
    config: LocomotionConfig,
    *,
    num_envs: int = 64,
    seconds: float = 10.0,
    seed: int = 12345,
    constraints: ConstraintSet | None = None,
    policy_costs: Mapping[str, Callable] | None = None,
    env_transforms=(),
    terrain_curriculum_state: dict | None = None,
) -> dict[str, float]:
    """Runs ``policy`` deterministically and returns the metrics of :func:`summarize_rollout`.

    Args:
        policy: a TorchRL actor reading the env's keys (teacher or student).
        config: the training env's config; ``num_envs`` and ``seed`` are replaced, and commands
            are drawn uniformly from its ranges (``command_keep_prob`` = 1, no ``command_focus``: the
            paper's metric).
        num_envs, seconds: evaluation batch and horizon (paper metric: 64 envs × 10 s).
        seed: evaluation seed (fixed, so every checkpoint sees the same commands).
        constraints: the run's constraint set (default: :func:`paper_constraints` of the robot);
            its measured part gives the ``cost/<name>`` columns.
        policy_costs: ``{name: cost}`` of policy constraints (:func:`paper_policy_costs`), each
            measured as ``cost/<name>`` on 8192 of the visited states.
        env_transforms: extra transforms (e.g. a student's ``InitTracker`` and hidden-state primer).
        terrain_curriculum_state: a training env's ``TerrainCurriculum.state_dict()``: the tiles
            are drawn from its caps (uniform in ``[0, cap]`` per type, as training's next
            episodes), held fixed during the evaluation. Without it a curriculum env starts
            at stage 0 (flat tiles).
    """
    if seconds <= 0 or num_envs < 1:
        raise ValueError(
            f"evaluate_policy: 'seconds' > 0 and 'num_envs' ≥ 1, got {seconds}, {num_envs}."
        )
    # the metric is defined on the uniform command ranges, whatever mixture training drew from
    cfg = replace(config, num_envs=num_envs, seed=seed, command_keep_prob=(1.0, 1.0, 1.0),
                  command_focus=0.0, k_tracking_end=None)  # fmt: skip
    base = LeggedLocomotion(cfg)
    curriculum = base.core.curriculum
    if terrain_curriculum_state is not None:
        if curriculum is None:
            raise ValueError(
                "evaluate_policy: 'terrain_curriculum_state' needs a config with generated "
                f"terrain and terrain_curriculum='curriculum', got terrain={cfg.terrain!r}, "
                f"terrain_curriculum={cfg.terrain_curriculum!r}."
            )
        curriculum.load_state_dict(terrain_curriculum_state)
        curriculum.frozen = True  # the evaluation's episodes do not move the caps
    cs = paper_constraints(cfg.robot) if constraints is None else constraints
    env = TransformedEnv(base, paper_cost_transform(base, cs))
    for t in env_transforms:
        env.append_transform(t)
    names = cs.measured.names
    steps = max(1, int(round(seconds / cfg.policy_dt)))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()  # draws the first tiles (from the caps, on a curriculum)
        stages = None if base.core.tiles is None else base.core.tiles.tile_stage.copy()
        ro = env.rollout(steps, policy, break_when_any_done=False, auto_reset=False, tensordict=td)
        out = summarize_rollout(ro, names, cfg.policy_dt)
        if policy_costs:
            flat = ro.reshape(-1)
            idx = torch.from_numpy(np.random.default_rng(0).permutation(flat.numel())[:8192])
            for name, cost in policy_costs.items():
                out[f"cost/{name}"] = float(cost(policy, flat[idx]))
    out["instabilities"] = float(base.instability_count)
    if stages is not None:
        out["terrain_mean_stage"] = float(stages.mean())
    env.close()
    return out
