"""Distil a teacher run into a blind GRU student (observations only), DAgger-style.

The student (GRU encoder over o_t → predicted latent l̄_t, MLP actor on [o_t, l̄_t]) acts in the
env while the teacher, which sees the privileged state, labels every visited state with its
mean action ā and latent l. Loss (paper): ‖ā − a‖² + ‖l̄ − l‖², by truncated back-propagation
through time over each collected chunk. Early iterations mix in the teacher's actions (each env
follows the teacher with probability β, decaying linearly to 0) so the student first sees the
states of a walking robot.

    python recipes/student.py benchmarks/results/teacher_default/seed0
    python recipes/student.py TEACHER_RUN --preset smoke
    python recipes/student.py --resume runs/student_go1_s0_...

The run folder mirrors the teacher's (config.json, metrics.csv, checkpoints/latest.pt, plots/,
report.md with the same constraint table) and adds the teacher's evaluation for comparison.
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
from torchrl.envs import InitTracker  # noqa: E402
from torchrl.envs.utils import ExplorationType  # noqa: E402
from torchrl.modules import set_recurrent_mode  # noqa: E402

import envs  # noqa: E402
from envs.evaluation import evaluate_policy  # noqa: E402
from envs.report import write_report  # noqa: E402
from envs.rewards import reward_term_names  # noqa: E402
from legged.student import (  # noqa: E402
    PRESETS,
    RecurrentPolicy,
    StudentConfig,
    load_teacher,
    make_student,
    student_env,
)
from legged.teacher import make_constraints, task_layout  # noqa: E402
from torchrl_cmdp.training.checkpoint import (  # noqa: E402
    CheckpointError,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_cmdp.training.collect import make_collector  # noqa: E402
from torchrl_cmdp.training.configs import parse_config  # noqa: E402
from torchrl_cmdp.training.runs import Budget, GracefulStop, MetricsLog, NonFiniteGuard, RunFolder  # noqa: E402


# ----------------------------------------------------------------------------- the loop's pieces
class DaggerPolicy(torch.nn.Module):
    """The student acts (its mean action), the teacher labels every step; the envs in
    :attr:`follow` take the teacher's action instead (DAgger's β-mixture, one draw per env and
    iteration: :meth:`draw`)."""

    def __init__(self, student, teacher, num_envs: int) -> None:
        super().__init__()
        self.student, self.teacher = student, teacher
        self.follow = torch.zeros(num_envs, dtype=torch.bool)

    def draw(self, beta: float, gen: torch.Generator) -> None:
        """Each env follows the teacher for the next batch with probability ``beta``."""
        self.follow = torch.rand(self.follow.shape, generator=gen) < beta

    def forward(self, td):
        label = self.teacher(td.select("observation", "privileged"))
        td = self.student(td)
        td["teacher_loc"], td["teacher_latent"] = label["loc"], label["latent"]
        td["action"] = torch.where(self.follow[:, None], label["loc"], td["loc"])
        return td


def make_dagger_collector(tcfg, student, teacher, num_envs: int, steps: int, seed: int):
    """``(policy, collector)``: torchrl's direct collector over the student's env with
    :class:`DaggerPolicy` (mean actions; the recipe draws ``policy.follow`` per iteration)."""
    policy = DaggerPolicy(student, teacher, num_envs)
    rng = rng_state()  # the collector's start-up reset must not move the run's RNG streams
    collector = make_collector(functools.partial(student_env, tcfg, student), policy,
                               num_envs=num_envs, steps=steps, seed=seed,
                               exploration_type=ExplorationType.DETERMINISTIC)  # fmt: skip
    set_rng_state(rng)
    return policy, collector


def distillation_loss(student, chunk, latent_weight: float):
    """‖ā − a‖² + w‖l̄ − l‖² on whole sequences (GRU reset where ``is_init``)."""
    with set_recurrent_mode(True):
        out = student(chunk.select("observation", "is_init", "student_hidden_state").clone(False))
    action = ((out["loc"] - chunk["teacher_loc"]) ** 2).sum(-1).mean()
    latent = ((out["student_latent"] - chunk["teacher_latent"]) ** 2).sum(-1).mean()
    return action + latent_weight * latent, action.detach(), latent.detach()


def main(argv: list[str] | None = None) -> Path:
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("-"):  # positional TEACHER_RUN
        argv = ["--teacher-run", argv[0], *argv[1:]]
    cfg, resume = parse_config(StudentConfig, PRESETS, argv, description=__doc__)
    tcfg, teacher = load_teacher(Path(cfg.teacher_run))
    run = RunFolder.open(cfg, resume, default_name=f"student_{tcfg.robot}_s{cfg.seed}")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)

    student = make_student(tcfg, task_layout(tcfg), cfg)
    policy, collector = make_dagger_collector(tcfg, student, teacher, cfg.num_envs,
                                              cfg.steps_per_iteration, cfg.seed)  # fmt: skip
    base = collector.collector.env.base_env
    opt = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    # the teacher run's constraints; the (recurrent) student is measured on the env's ten
    teacher_constraints = make_constraints(tcfg)
    constraints = teacher_constraints.measured
    metrics = MetricsLog(run.path / "metrics.csv")
    it, steps, elapsed = 0, 0, 0.0
    if resume:
        ck = load_checkpoint(run.checkpoint, required=["iteration", "student"])
        student.load_state_dict(ck["student"])
        opt.load_state_dict(ck["opt"])
        collector.restore(ck)
        set_rng_state(ck["rng"])
        gen.set_state(ck["gen"])
        it, steps, elapsed = ck["iteration"], ck["steps"], ck["elapsed_s"]
        metrics.truncate(it)
        print(f"resumed {run.path} at iteration {it} ({steps} env steps)")

    def checkpoint() -> None:
        save_checkpoint(
            run.checkpoint,
            {
                "iteration": it, "steps": steps, "elapsed_s": elapsed,
                "config": dataclasses.asdict(cfg), "student": student.state_dict(),
                "opt": opt.state_dict(), "collector": collector.state_dict(),
                "rng": rng_state(), "gen": gen.get_state(),
            },
        )  # fmt: skip

    budget = Budget(cfg.budget_minutes, cfg.budget_steps)
    # a minibatch step that leaves NaN/inf behind is undone and counted
    guard = NonFiniteGuard({"student": student, "opt": opt}, max_in_a_row=cfg.max_nonfinite_updates)

    frames = cfg.num_envs * cfg.steps_per_iteration
    bar = budget.progress_bar(elapsed, steps)
    stop = GracefulStop().install()  # SIGINT / SIGTERM: finish the iteration, checkpoint, exit
    while not budget.reached(elapsed, steps) and not stop.requested:
        t0 = time.perf_counter()
        beta = max(0.0, 1.0 - it / max(1, cfg.beta_iterations))
        policy.draw(beta, gen)
        batch = collector.next()
        t1 = time.perf_counter()
        torch.set_num_threads(cfg.update_threads)
        for _ in range(cfg.epochs):
            for idx in torch.randperm(cfg.num_envs, generator=gen).chunk(cfg.num_minibatches):
                total_loss, a_loss, l_loss = distillation_loss(
                    student, batch[idx], cfg.latent_weight
                )
                guard.snapshot()
                opt.zero_grad()
                total_loss.backward()
                torch.nn.utils.clip_grad_norm_(student.parameters(), 1.0)
                opt.step()
                try:
                    guard.check(loss=float(total_loss))
                except FloatingPointError as err:
                    checkpoint()
                    raise SystemExit(f"error: iteration {it + 1}: {err} Checkpoint: "
                                     f"{run.checkpoint}") from None  # fmt: skip
        t2 = time.perf_counter()
        it, steps, elapsed = it + 1, steps + frames, elapsed + (t2 - t0)
        nxt = batch["next"]
        cost = nxt["cost"].reshape(-1, len(constraints)).mean(0)
        row = {
            "iteration": it, "env_steps": steps, "wall_s": elapsed, "steps_per_s": frames / (t2 - t0),
            "collect_s": t1 - t0, "update_s": t2 - t1, "beta": beta,
            "loss/action": float(a_loss), "loss/latent": float(l_loss),
            "reward": float(nxt["reward"].mean()),
            "tracking_error": float(nxt["signals", "tracking_error"].mean()),
            **{f"reward/{k}": float(nxt["reward_terms", k].mean()) for k in reward_term_names(base.core.cfg)},
            **{f"cost/{n}": c for n, c in zip(constraints.names, cost.tolist())},
            "falls": float(nxt["terminated"].sum()),
            "nonfinite_updates": guard.total,
        }  # fmt: skip
        metrics.append(row)
        budget.advance(bar, elapsed, steps)
        bar.set_postfix(beta=f"{beta:.2f}", a=f"{row['loss/action']:.4f}", l=f"{row['loss/latent']:.4f}",
                        err=f"{row['tracking_error']:.3f}")  # fmt: skip
        if it % cfg.checkpoint_every == 0:
            checkpoint()
    bar.close()
    checkpoint()
    collector.shutdown()
    stop.uninstall()
    if stop.requested:
        stop.exit(f"python recipes/student.py --resume {run.path}")

    torch.set_num_threads(1)
    extra = lambda: [InitTracker(), student.make_tensordict_primer()]  # noqa: E731
    final = evaluate_policy(student, base.config, num_envs=cfg.eval_envs, seconds=cfg.eval_seconds,
                            seed=tcfg.seed + 1000, constraints=constraints, env_transforms=extra())  # fmt: skip
    teacher_eval = evaluate_policy(teacher, base.config, num_envs=cfg.eval_envs, seconds=cfg.eval_seconds,
                                   seed=tcfg.seed + 1000, constraints=teacher_constraints,
                                   policy_costs=envs.paper_policy_costs(base.core.spec, base.core.layout, teacher_constraints))  # fmt: skip
    final["teacher/tracking_error"] = teacher_eval["tracking_error"]
    final["tracking_error_ratio"] = final["tracking_error"] / max(
        teacher_eval["tracking_error"], 1e-9
    )
    (run.path / "eval.json").write_text(
        json.dumps({"student": final, "teacher": teacher_eval}, indent=2)
    )
    report_cfg = dataclasses.replace(tcfg, seed=cfg.seed, eval_envs=cfg.eval_envs, eval_seconds=cfg.eval_seconds,
                                     algorithm=f"distillation of {Path(cfg.teacher_run).name} ({tcfg.algorithm})")  # fmt: skip
    path = write_report(run, report_cfg, constraints, final, metrics, title="Student",
                        actor=RecurrentPolicy(student) if cfg.video else None, env_config=base.config)  # fmt: skip
    with open(path, "a") as f:
        f.write(
            "\n## Student vs teacher (same evaluation)\n\n| | student | teacher | ratio |\n|---|---|---|---|\n"
            f"| tracking error | {final['tracking_error']:.4f} | {teacher_eval['tracking_error']:.4f} | "
            f"{final['tracking_error_ratio']:.3f} |\n"
        )
    print(f"run folder: {run.path}")
    return run.path


if __name__ == "__main__":
    try:
        main()
    except (CheckpointError, FileNotFoundError, FileExistsError) as err:
        raise SystemExit(f"error: {err}") from None
