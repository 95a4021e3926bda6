"""Train a constraint-satisfying locomotion teacher with IPO-TRPO (the main job).

The paper's recipe on the built-in Go1-class quadruped: 3 rewards, 11 constraints (10 measured by
the env + the policy's mirror symmetry), a teacher actor (privileged MLP encoder + MLP actor, a
Gaussian with state-independent std), a value critic and a multi-head cost critic, K-cost GAE,
adaptive thresholds (α = 0.02) and a log barrier (t = 100) optimised by a TRPO step.

    python recipes/ipo_teacher.py                          # default: 60 min on this 2-core machine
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
import functools
import json
import time
from pathlib import Path

from torchrl_cmdp.training.headless import choose_mujoco_gl

choose_mujoco_gl()  # before mujoco is imported: OSMesa for the video where installed, else off

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

import envs  # noqa: E402
from envs.command_response import command_response, command_response_table  # noqa: E402
from envs.evaluation import evaluate_policy, tracking_error_parts  # noqa: E402
from envs.report import constraint_line, write_report  # noqa: E402
from legged.collection import env_diagnostics, load_diagnostic_state, train_env  # noqa: E402
from legged.teacher import (  # noqa: E402
    PRESETS,
    TeacherConfig,
    make_agent,
    make_constraints,
    make_env,
    make_optimiser,
    scheduled_std,
    task_layout,
)
from torchrl_cmdp.modules import update_running_normalizers  # noqa: E402
from torchrl_cmdp.objectives import PPOLagLoss, ValueAndCostCriticLoss  # noqa: E402
from torchrl_cmdp.optim import CriticFitter  # noqa: E402
from torchrl_cmdp.training.algorithms import REWARD_ONLY  # noqa: E402
from torchrl_cmdp.training.checkpoint import (  # noqa: E402
    CheckpointError,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_cmdp.training.collect import PolicyCollector, exit_on_worker_failure, make_collector  # noqa: E402
from torchrl_cmdp.training.configs import load_config, parse_config  # noqa: E402
from torchrl_cmdp.training.runs import Budget, GracefulStop, MetricsLog, NonFiniteGuard, RunFolder  # noqa: E402


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> Path:
    cfg, resume = parse_config(TeacherConfig, PRESETS, argv, description=__doc__)
    run = RunFolder.open(cfg, resume, default_name=f"{cfg.algorithm}_{cfg.robot}_s{cfg.seed}")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    constraints = make_constraints(cfg)  # one set: env costs, loss, critic heads, report
    layout = task_layout(cfg)  # the o_t / p_t widths, without an env (it may live in workers)
    actor, value, cost_value = make_agent(cfg, layout, constraints)
    loss, updater, policy_costs = make_optimiser(cfg, actor, value, cost_value, layout, constraints)
    reward_only = cfg.algorithm in REWARD_ONLY
    critic_loss = ValueAndCostCriticLoss(value, None if reward_only else cost_value)
    critic_params = list(value.parameters()) + (
        [] if reward_only else list(cost_value.parameters())
    )
    critic_opt = torch.optim.Adam(critic_params, lr=cfg.critic_lr)
    critics = CriticFitter(critic_loss, critic_opt, epochs=cfg.critic_epochs,
                           minibatch=cfg.critic_minibatch)  # fmt: skip
    policy_opt = getattr(updater, "optimizer", None)

    frames = cfg.num_envs * cfg.steps_per_iteration
    metrics = MetricsLog(run.path / "metrics.csv")
    it, steps, elapsed = 0, 0, 0.0

    def load_networks(ck: dict) -> None:
        actor.load_state_dict(ck["actor"])
        value.load_state_dict(ck["value"])
        cost_value.load_state_dict(ck["cost_value"])

    fresh_heads: list[str] = []  # cost-critic heads of constraints the --init-from run lacked
    if resume:
        ck = load_checkpoint(run.checkpoint, required=["iteration", "actor"])
        load_networks(ck)
        loss.load_state_dict(ck["loss"])
        critic_opt.load_state_dict(ck["critic_opt"])
        if policy_opt is not None:
            policy_opt.load_state_dict(ck["policy_opt"])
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
            parent = make_constraints(source)
            try:
                actor.load_state_dict(ck["actor"])
                value.load_state_dict(ck["value"])
                # by constraint name: the run may add, drop or re-limit constraints; a
                # reward-only parent never fitted its cost critic, so every head starts fresh
                if source.algorithm in REWARD_ONLY:
                    fresh_heads = list(constraints.measured.names)
                else:
                    fresh_heads = cost_value.load_state_dict_by_name(
                        ck["cost_value"], parent.measured.names, constraints.measured.names
                    )
            except (RuntimeError, KeyError, ValueError) as err:  # other layer sizes
                raise SystemExit(
                    f"--init-from {cfg.init_from}: its networks do not fit this config "
                    f"(robot, cells, latent): {str(err).splitlines()[0]}"
                ) from None
            lineage = {
                "parent": str(cfg.init_from),
                "parent_iteration": ck.get("iteration"),
                "constraints_added": [n for n in constraints.names if n not in parent.names],
                "constraints_removed": [n for n in parent.names if n not in constraints.names],
                "limits_changed": {
                    n: [parent[n].limit, constraints[n].limit]
                    for n in constraints.names
                    if n in parent.names and parent[n].limit != constraints[n].limit
                },
            }
            run.record(lineage=lineage)
            print(f"initialised from {cfg.init_from} (its iteration {ck.get('iteration')}); "
                  f"constraints added {lineage['constraints_added']}, removed "
                  f"{lineage['constraints_removed']}, limits changed {lineage['limits_changed']}")  # fmt: skip

    # The batched env, in this process (collector "direct") or one per worker process; its
    # episodes are staggered after its first reset, except when a run resumes.
    make_train_env = functools.partial(train_env, cfg, constraints=constraints,
                                       stagger=cfg.stagger_episodes and not resume)  # fmt: skip
    rng = rng_state()  # the collector's start-up reset must not move the run's RNG streams
    collector = make_collector(make_train_env, actor, num_envs=cfg.num_envs,
                               steps=cfg.steps_per_iteration, seed=cfg.seed,
                               config=cfg.collection)  # fmt: skip
    set_rng_state(rng)
    if collector.mode == "direct":
        env = collector.collector.env
    else:  # a local copy of one worker's env, never stepped: it reads the workers' states
        env = make_env(cfg, cfg.num_envs // cfg.collection.collector_workers, cfg.seed, constraints)
    base, core = env.base_env, env.base_env.core
    if resume:
        collector.restore(ck)

    def worker_states() -> list[dict]:
        """Every worker's env state (direct: this process's env, live)."""
        if collector.mode == "direct":
            return [base.state_dict()]
        return PolicyCollector.env_states(collector.state_dict())

    def diagnostics() -> dict[str, float]:
        """:func:`env_diagnostics`, the mean over the workers' envs."""
        if collector.mode == "direct":
            return env_diagnostics(core)
        rows = []
        for state in worker_states():
            load_diagnostic_state(core, state)
            rows.append(env_diagnostics(core))
        return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}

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
                "collector": collector.state_dict(),
                "rng": rng_state(),
            },
        )

    def evaluate(num_envs: int = cfg.eval_envs) -> dict[str, float]:
        torch.set_num_threads(1)
        # on a curriculum: the terrain its caps have reached (worker 0's), not a fresh
        # curriculum's flat tiles
        reached = envs.LocomotionCore.curriculum_state(worker_states()[0])
        return evaluate_policy(actor, base.config, num_envs=num_envs, seconds=cfg.eval_seconds,
                               seed=cfg.seed + 1000, constraints=constraints,
                               policy_costs=policy_costs, terrain_curriculum_state=reached)  # fmt: skip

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
        with exit_on_worker_failure(f"python recipes/ipo_teacher.py --resume {run.path}"):
            # the workers collect with the policy as it is now: after the last update, the
            # normaliser's statistics, a resume's loaded weights, the std schedule (direct: no-op)
            collector.sync_weights()
            batch = collector.next()
        t1 = time.perf_counter()
        torch.set_num_threads(cfg.update_threads)
        if fresh_heads and not reward_only:  # new heads predict nothing yet: fit them first
            for _ in range(3):  # (targets bootstrap from the head itself: a few passes)
                loss.estimate_advantages(batch)
                critics.fit(batch)
            tqdm.write(f"fitted the new cost-critic heads {fresh_heads} before the first update")
            fresh_heads = []
        loss.estimate_advantages(batch)
        if cfg.normalize_values:  # towards this batch's targets; V(s) itself is unchanged
            value.module.update(batch[critic_loss.tensor_keys.value_target])
        t_gae = time.perf_counter()
        guard.snapshot()
        info = updater.step(batch)
        if isinstance(loss, PPOLagLoss):
            loss.update_multipliers(batch)
        t_policy = time.perf_counter()
        critic_total = critics.fit(batch)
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
        cost = nxt["cost"].reshape(-1, len(constraints.measured)).mean(0)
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
                f"reward/{k}": float(v.mean())  # the env's terms (+ a CostPenalty's)
                for k, v in nxt["reward_terms"].items()
            },
            **{f"cost/{n}": c for n, c in zip(constraints.measured.names, cost.tolist())},
            "action_std": float(batch["scale"].mean()),
            **({"max_kl": updater.max_kl} if hasattr(updater, "max_kl") else {}),
            "critic_loss": critic_total,
            "episodes_done": float(nxt["done"].sum()),
            "falls": float(nxt["terminated"].sum()),
            "nonfinite_updates": guard.total,
            **{f"opt/{k}": v for k, v in info.items() if isinstance(v, float)},
        }
        t3 = time.perf_counter()
        # the env's curricula over training (plots/curriculum.png), the command lag
        row.update(diagnostics())
        with torch.no_grad():  # the policy constraints' costs (symmetry) on this batch
            for name, g in policy_costs.items():
                row[f"cost/{name}"] = float(g(actor, batch.reshape(-1)[:4096]))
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
        tqdm.write(f"{it:>5} err vx/vy/wz {parts}  "
                   + constraint_line(constraints, [row[f"cost/{n}"] for n in constraints.names]))  # fmt: skip
        if it % cfg.checkpoint_every == 0:
            checkpoint()
    bar.close()
    checkpoint()
    stop.uninstall()
    if stop.requested:
        collector.shutdown()
        stop.exit(f"python recipes/ipo_teacher.py --resume {run.path}")

    # --- final deterministic evaluation → report card, plots, video
    final = evaluate()
    collector.shutdown()  # (the evaluation reads the curriculum the workers reached)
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
