"""Evaluate a teacher or student run: N deterministic episodes → report card, plots, video.

    python recipes/evaluate.py RUN_DIR                     # 64 envs × 10 s, the paper's metric
    python recipes/evaluate.py RUN_DIR --num-envs 128 --seconds 20 --seed 3 --no-video

Reads ``RUN_DIR/config.json`` (a teacher run of ``ipo_teacher.py`` or a student run of
``student.py``) and ``RUN_DIR/checkpoints/latest.pt``; writes ``RUN_DIR/evaluation/`` with
``eval.json``, ``command_response.json`` (the held-command probes: velocity reached per axis, read
from the simulator state), ``report.md`` (constraint table, command-response table) and ``plots/``
(from the run's metrics, and ``command_response.png``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from torchrl_cmdp.training.headless import choose_mujoco_gl

choose_mujoco_gl()  # before mujoco is imported: OSMesa for the video where installed, else off

import torch  # noqa: E402
from torchrl.envs import InitTracker  # noqa: E402

import envs  # noqa: E402
from envs.command_response import command_response, command_response_table  # noqa: E402
from envs.evaluation import evaluate_policy  # noqa: E402
from envs.report import write_report  # noqa: E402
from legged.runs import load_run  # noqa: E402
from legged.student import RecurrentPolicy  # noqa: E402
from legged.teacher import make_constraints  # noqa: E402
from torchrl_cmdp.training.checkpoint import CheckpointError  # noqa: E402
from torchrl_cmdp.training.configs import OneLineArgumentParser  # noqa: E402
from torchrl_cmdp.training.runs import MetricsLog, RunFolder  # noqa: E402


def main(argv: list[str] | None = None) -> Path:
    p = OneLineArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path, help="a teacher or student run folder")
    p.add_argument(
        "--num-envs", type=int, default=64, help="evaluation envs (episodes run in parallel)"
    )
    p.add_argument("--seconds", type=float, default=10.0, help="episode length (s)")
    p.add_argument(
        "--seed", type=int, default=None, help="evaluation seed (default: the run's seed + 1000)"
    )
    p.add_argument("--no-video", action="store_true", help="skip the video")
    p.add_argument(
        "--probe-seconds",
        type=float,
        default=8.0,
        help="how long each held command of the command-response probe runs (s; the first "
        "min(2 s, half of it) settle)",
    )
    p.add_argument("--probe-envs", type=int, default=8, help="envs per held command")
    p.add_argument(
        "--command-response",
        action="store_true",
        help="(always on now; accepted so that older commands still run)",
    )
    args = p.parse_args(argv)
    finite = lambda v: math.isfinite(v) and v > 0  # noqa: E731
    for flag, ok, allowed in (
        ("num_envs", lambda v: v >= 1, "an integer ≥ 1"),
        ("seconds", finite, "a finite number > 0"),
        ("seed", lambda v: v is None or 0 <= v < 2**32, "an integer in [0, 2**32)"),
        ("probe_seconds", finite, "a finite number > 0"),
        ("probe_envs", lambda v: v >= 1, "an integer ≥ 1"),
    ):
        if not ok(getattr(args, flag)):
            raise SystemExit(f"error: --{flag.replace('_', '-')}: must be {allowed}, got "
                             f"{getattr(args, flag)!r}")  # fmt: skip
    if not (args.run_dir / "config.json").is_file():
        raise SystemExit(f"error: {args.run_dir} is not a run folder (no config.json)")
    torch.set_num_threads(1)
    kind, tcfg, actor, rcfg, reached = load_run(args.run_dir)
    base_cfg = tcfg.env_config(1, 0)  # evaluation sets its own env count and seed
    seed = tcfg.seed + 1000 if args.seed is None else args.seed
    # the run's constraints; a student (recurrent) is not measured on the policy constraints
    constraints = make_constraints(tcfg)
    constraints = constraints if kind == "teacher" else constraints.measured
    policy_costs = envs.paper_policy_costs(
        envs.get_robot(tcfg.robot), envs.task_layout(base_cfg), constraints
    )
    extra = (InitTracker(), actor.make_tensordict_primer()) if kind == "student" else ()
    result = evaluate_policy(actor, base_cfg, num_envs=args.num_envs, seconds=args.seconds, seed=seed,
                             constraints=constraints, policy_costs=policy_costs, env_transforms=extra,
                             terrain_curriculum_state=reached)  # fmt: skip
    out = RunFolder(args.run_dir / "evaluation")
    out.name = args.run_dir.name
    out.plots.mkdir(parents=True, exist_ok=True)
    (out.path / "eval.json").write_text(
        json.dumps({"kind": kind, "seed": seed, **result}, indent=2)
    )
    import dataclasses

    report_cfg = dataclasses.replace(tcfg, seed=getattr(rcfg, "seed", tcfg.seed), eval_envs=args.num_envs,
                                     eval_seconds=args.seconds,
                                     algorithm=tcfg.algorithm if kind == "teacher" else "distillation")  # fmt: skip
    video_actor = (
        None if args.no_video else (actor if kind == "teacher" else RecurrentPolicy(actor))
    )
    settle = min(2.0, args.probe_seconds / 2)
    make_transforms = (
        None if kind == "teacher" else (lambda: (InitTracker(), actor.make_tensordict_primer()))
    )
    probes = command_response(actor, base_cfg, num_envs=args.probe_envs, seconds=args.probe_seconds,
                              settle_s=settle, seed=seed, make_transforms=make_transforms)  # fmt: skip
    (out.path / "command_response.json").write_text(json.dumps(probes, indent=2))
    report = write_report(out, report_cfg, constraints, result,
                          MetricsLog(args.run_dir / "metrics.csv", torchrl_loggers=False),
                          actor=video_actor, env_config=base_cfg, title=f"{kind.capitalize()} evaluation",
                          command_response=probes, probe_seconds=(args.probe_seconds, settle))  # fmt: skip
    print("\n".join(command_response_table(probes)))
    print(f"{kind} {args.run_dir}: tracking error {result['tracking_error']:.4f}; report {report}")
    return report


if __name__ == "__main__":
    try:
        main()
    except (CheckpointError, FileNotFoundError) as err:
        raise SystemExit(f"error: {err}") from None
