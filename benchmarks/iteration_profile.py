"""Where a teacher iteration's wall time goes: collect / GAE / policy step / critic fit / the rest.

Every run of ``recipes/ipo_teacher.py`` times each phase of each iteration in its
``metrics.csv`` (``collect_s``, ``gae_s``, ``policy_step_s``, ``critic_fit_s``, ``normalizer_s``,
``log_s``, ``eval_s``). This script summarises them — the median seconds per phase and each
phase's share of the median iteration, measured within one run — for the run folders given, or
for a fresh run of the default configuration it launches (``--iterations`` iterations, step
budget, no periodic evaluation), and checks the goal: the update (GAE + policy step + critic fit
+ normaliser) ≤ 35 % of the iteration. Runs older than the per-phase columns are profiled as
collect vs update (their whole update under ``policy_step_s``).

    python benchmarks/iteration_profile.py                            # fresh default run, 60 iterations
    python benchmarks/iteration_profile.py --iterations 30 --extra --critic-epochs 2
    python benchmarks/iteration_profile.py benchmarks/results/teacher_default/ts05_small_seed0

Writes ``benchmarks/results/iteration_profile.{csv,md,png}`` (or ``--name``).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import save_plot, subplots, write_csv, write_markdown  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: (column in metrics.csv, label); the update is the middle four
PHASES = (
    ("collect_s", "collect"),
    ("gae_s", "GAE"),
    ("policy_step_s", "policy step"),
    ("critic_fit_s", "critic fit"),
    ("normalizer_s", "normaliser"),
    ("log_s", "logging"),
)
UPDATE = ("gae_s", "policy_step_s", "critic_fit_s", "normalizer_s")
GOAL_UPDATE_SHARE = 0.35


def profile(run_dir: Path, skip: int = 3) -> dict:
    """Median seconds per phase over a run's iterations (the first ``skip`` are warm-up: numba
    and torch first calls) and each phase's share of the sum of medians."""
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f)][skip:]
    if not rows:
        raise SystemExit(f"{run_dir}: fewer than {skip + 1} iterations in metrics.csv")
    if rows[0].get("policy_step_s"):
        med = {k: statistics.median(float(r[k] or 0.0) for r in rows) for k, _ in PHASES}
    else:  # a run older than the per-phase timings: collect vs the whole update only
        med = {k: 0.0 for k, _ in PHASES}
        med["collect_s"] = statistics.median(float(r["collect_s"]) for r in rows)
        med["policy_step_s"] = statistics.median(float(r["update_s"]) for r in rows)
    evals = [float(r["eval_s"]) for r in rows if r.get("eval_s")]
    total = sum(med.values())
    out = {"run": run_dir.name, "iterations": len(rows)}
    out.update({f"{k}": v for k, v in med.items()})
    out["iteration_s"] = total
    out.update({f"share_{k[:-2]}": v / total for k, v in med.items()})
    out["update_share"] = sum(med[k] for k in UPDATE) / total
    out["steps_per_iteration"] = float(rows[-1]["env_steps"]) / float(rows[-1]["iteration"])
    out["steps_per_s"] = out["steps_per_iteration"] / total
    out["periodic_eval_s"] = statistics.median(evals) if evals else 0.0
    return out


def fresh_run(iterations: int, num_envs: int, steps: int, extra: list[str], out: Path) -> Path:
    # the final evaluation is not profiled: kept short
    cmd = [sys.executable, str(ROOT / "recipes" / "ipo_teacher.py"), "--budget-minutes", "0",
           "--budget-steps", str(iterations * num_envs * steps), "--num-envs", str(num_envs),
           "--steps-per-iteration", str(steps), "--eval-every-minutes", "0", "--video", "false",
           "--eval-envs", "8", "--eval-seconds", "1", "--probe-envs", "1", "--probe-seconds", "1",
           "--probe-settle-s", "0.5", "--output-dir", str(out), "--run-name", "profile",
           *extra]  # fmt: skip
    print(" ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)
    return out / "profile"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="*", type=Path, help="run folders (default: a fresh run)")
    p.add_argument("--iterations", type=int, default=60, help="iterations of the fresh run")
    p.add_argument("--num-envs", type=int, default=512, help="envs of the fresh run")
    p.add_argument("--steps-per-iteration", type=int, default=24, help="of the fresh run")
    p.add_argument("--extra", nargs=argparse.REMAINDER, default=[],
                   help="flags passed to the fresh run's recipe")  # fmt: skip
    p.add_argument("--name", default="iteration_profile", help="result file name")
    args = p.parse_args(argv)
    runs = list(args.runs)
    tmp = None
    if not runs:
        tmp = tempfile.TemporaryDirectory()
        runs = [fresh_run(args.iterations, args.num_envs, args.steps_per_iteration, args.extra,
                          Path(tmp.name))]  # fmt: skip
    rows = [profile(r) for r in runs]
    write_csv(rows, args.name)
    fig, ax = subplots(figsize=(7, 1.2 + 0.6 * len(rows)))
    for i, r in enumerate(rows):
        left = 0.0
        for j, (k, label) in enumerate(PHASES):
            ax.barh(i, r[k], left=left, color=f"C{j}", label=label if i == 0 else None)
            left += r[k]
    ax.set_yticks(range(len(rows)), [r["run"] for r in rows], fontsize=8)
    ax.set(xlabel="median seconds per iteration", title="where an iteration's time goes")
    ax.legend(fontsize=7, ncol=3)
    save_plot(fig, args.name)
    cols = ["run", "iterations", "steps_per_iteration", "iteration_s", "steps_per_s",
            *[k for k, _ in PHASES], "update_share", "periodic_eval_s"]  # fmt: skip
    notes = "\n".join(
        f"- `{r['run']}`: update (GAE + policy step + critic fit + normaliser) "
        f"{100 * r['update_share']:.0f} % of the iteration (goal ≤ {100 * GOAL_UPDATE_SHARE:.0f} %) "
        f"{'✓' if r['update_share'] <= GOAL_UPDATE_SHARE else '✗'}; collect "
        f"{100 * r['share_collect']:.0f} %"
        for r in rows
    )
    path = write_markdown(rows, args.name, "Where a teacher iteration's time goes", notes, cols)
    print(path.read_text().split("## Command")[0])
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
