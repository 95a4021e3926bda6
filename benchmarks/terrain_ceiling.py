"""How far a flat teacher's traversability is from the terrain curriculum's threshold.

The curriculum raises a type's cap when the mean traversability of 20 episodes at the cap
exceeds ``curriculum_threshold`` (0.8, the paper's setting). This measures where a trained teacher
stands against that: its deterministic evaluation (64 envs × 10 s, the paper's metric) on the flat
plane, with all six domain randomisations, and on the five-type mix at stages 0 (flat tiles,
where every cap starts), 2 and 5, randomised, with the boxes ground. Writes
``terrain_ceiling.{csv,md,png}``.

    python benchmarks/terrain_ceiling.py                 # the v7 teacher and the best one here
    python benchmarks/terrain_ceiling.py --runs benchmarks/results/teacher_default/ce2_seed1
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import save_plot, subplots, write_csv, write_markdown  # noqa: E402

import envs  # noqa: E402
from envs.evaluation import evaluate_policy  # noqa: E402
from legged.runs import load_run  # noqa: E402

# the default teacher (v7 seed 2, 60 min) and the best traversability of any committed teacher
# evaluation (a 93-min fine-tune chain of the v5 walker)
DEFAULT_RUNS = [
    "benchmarks/results/teacher_default/v7_seed2",
    "benchmarks/results/teacher_default/diagnostics/allcmd_kc30_stage4_from_ts05_small_seed0",
]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", nargs="+", default=DEFAULT_RUNS, help="teacher run folders")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--stages", type=int, nargs="+", default=[0, 2, 5])
    args = p.parse_args()
    torch.set_num_threads(1)
    dr = envs.DomainRandomization.paper()
    rows = []
    for run in args.runs:
        kind, tcfg, actor, _, _ = load_run(Path(run))
        if kind != "teacher":
            raise SystemExit(f"error: --runs: {run} is a {kind} run; this measures teachers")
        base = tcfg.env_config(1, 0)
        settings = [("flat", "off", {}), ("flat", "all six", {"randomization": dr})] + [
            (f"mixed, stage {s}", "all six",
             {"terrain": "mixed", "terrain_stage": s, "terrain_ground": "boxes", "randomization": dr})
            for s in args.stages
        ]  # fmt: skip
        for terrain, randomization, over in settings:
            r = evaluate_policy(actor, dataclasses.replace(base, **over), num_envs=args.num_envs,
                                seconds=args.seconds, seed=tcfg.seed + 1000)  # fmt: skip
            rows.append({"teacher": Path(run).name, "terrain": terrain,
                         "randomization": randomization, "traversability": r["traversability"],
                         "tracking_error": r["tracking_error"],
                         "falls_per_env_minute": r["falls_per_env_minute"],
                         "threshold": base.curriculum_threshold})  # fmt: skip
            print(rows[-1], flush=True)
    write_csv(rows, "terrain_ceiling")
    notes = (
        f"Teachers: {', '.join(f'`{r}`' for r in args.runs)}; deterministic evaluation, {args.num_envs} envs × "
        f"{args.seconds:g} s, commands uniform over the training ranges. A cap rises only when the "
        f"window mean at the cap exceeds the threshold ({rows[0]['threshold']}); every cap "
        "starts at stage 0, so the randomised stage-0 row is what the curriculum sees first."
    )
    write_markdown(rows, "terrain_ceiling", "A flat teacher against the terrain curriculum's "
                   "threshold", notes=notes)  # fmt: skip
    fig, ax = subplots(figsize=(9, 4))
    labels = [f"{r['terrain']}\nDR {r['randomization']}" for r in rows]
    teachers = list(dict.fromkeys(r["teacher"] for r in rows))
    ax.bar(range(len(rows)), [r["traversability"] for r in rows],
           color=[f"C{teachers.index(r['teacher'])}" for r in rows])  # fmt: skip
    ax.axhline(rows[0]["threshold"], color="k", ls="--", lw=1, label="curriculum threshold")
    ax.set_xticks(range(len(rows)), labels, fontsize=6, rotation=90)
    ax.set_title(" / ".join(f"C{i}: {t}" for i, t in enumerate(teachers)), fontsize=6)
    ax.set_ylabel("traversability")
    ax.set_ylim(0, 1)
    ax.legend()
    save_plot(fig, "terrain_ceiling")


if __name__ == "__main__":
    main()
