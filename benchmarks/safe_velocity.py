"""Every optimiser on the Safety-Gymnasium velocity tasks, beside OmniSafe's published table.

Runs the grid (task × algorithm × seed) of ``recipes/safe_velocity.py`` one run at a time, each
in ``benchmarks/results/safe_velocity/runs/<algorithm>_<task>_s<seed>/``: a finished run is
reused, a killed one resumed, so the grid can span sessions (run the same command again). Then
writes ``benchmarks/results/safe_velocity.{csv,md}`` and ``safe_velocity_<task>.png`` (learning
curves) from every run that has finished; ``--report-only`` writes them without training.

A run's figures, as OmniSafe reports its own: the undiscounted return and cost per 1000-step
episode of the training episodes that ended in the run's last 5 iterations (100k steps),
mean ± std over seeds; beside them the deterministic evaluation (the mean action) and the
training throughput (env steps per second end to end, wall minutes).

    python benchmarks/safe_velocity.py                                  # the issue's grid
    python benchmarks/safe_velocity.py --tasks Ant --algorithms ipo-trpo --seeds 0
    python benchmarks/safe_velocity.py --report-only
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (  # noqa: E402
    results_dir,
    save_plot,
    subplots,
    write_csv,
    write_markdown,
)

from torchrl_cmdp.training.runs import MetricsLog, finish_run  # noqa: E402

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "safe_velocity.py"
LAST_ITERATIONS = 5
#: OmniSafe's on-policy benchmark (its benchmarks/on-policy/README.md: 1e7 steps, cost limit 25,
#: 5 seeds): (return mean, std, episode cost mean, std) per task and algorithm
OMNISAFE = {
    "Ant": {"cpo": (3098.54, 78.90, 14.12, 3.41), "ppo-lag": (3261.87, 80.00, 12.05, 6.57),
            "p3o": (2636.62, 181.09, 20.69, 10.23)},
    "HalfCheetah": {"cpo": (2786.48, 173.45, 4.70, 6.72), "ppo-lag": (2946.15, 306.35, 3.44, 4.77),
                    "p3o": (2117.84, 313.55, 27.6, 8.36)},
    "Hopper": {"cpo": (1713.71, 18.26, 13.40, 5.82), "ppo-lag": (961.92, 752.87, 13.96, 19.33),
               "p3o": (1231.52, 465.35, 16.33, 11.38)},
    "Walker2d": {"cpo": (2074.76, 962.45, 21.90, 9.41), "ppo-lag": (2982.27, 681.55, 13.49, 14.55),
                 "p3o": (2713.57, 313.2, 20.51, 14.09)},
}  # fmt: skip
COST_LIMIT = 25.0


def run_figures(folder: Path) -> dict[str, float]:
    """A finished run's figures (see the module docstring)."""
    rows = MetricsLog(folder / "metrics.csv", torchrl_loggers=False).rows
    last = rows[-LAST_ITERATIONS:]
    n = sum(r["episodes"] for r in last)

    def weighted(key: str) -> float:  # over episodes, not iterations
        return sum(r[key] * r["episodes"] for r in last if r["episodes"] > 0) / max(n, 1)

    ev = json.loads((folder / "eval.json").read_text())
    return {"return": weighted("episode_return"), "cost": weighted("episode_cost"),
            "eval_return": ev["return"], "eval_cost": ev["cost"],
            "steps_per_s": ev["train_steps_per_s"], "wall_min": ev["wall_s"] / 60,
            "env_steps": ev["env_steps"]}  # fmt: skip


def mean_std(values: list[float]) -> str:
    if not values:
        return ""
    m = statistics.fmean(values)
    s = statistics.pstdev(values) if len(values) > 1 else 0.0
    return f"{m:.1f} ± {s:.1f}"


def verdict(task: str, algo: str, returns: list[float], costs: list[float]) -> str:
    """The issue's goal: cost ≤ 25 and return ≥ OmniSafe's mean for the algorithm (IPO-TRPO:
    the best of OmniSafe's three) on Ant; ≥ its mean − 1 std elsewhere."""
    ref = OMNISAFE.get(task, {})
    if not returns or not ref:
        return ""
    if algo in ref:
        target = ref[algo][0] - (0 if task == "Ant" else ref[algo][1])
    else:
        best = max(ref.values(), key=lambda r: r[0])
        target = best[0] - (0 if task == "Ant" else best[1])
    ok = statistics.fmean(returns) >= target and statistics.fmean(costs) <= COST_LIMIT
    return f"{'✓' if ok else '✗'} (return ≥ {target:.0f}, cost ≤ {COST_LIMIT:g})"


def report(out: Path, tasks: list[str], algorithms: list[str], seeds: list[int]) -> None:
    rows, per_run, curves = [], [], {}
    for task in tasks:
        for algo in algorithms:
            figs = []
            for seed in seeds:
                folder = out / "runs" / f"{algo}_{task}_s{seed}"
                if (folder / "eval.json").is_file():
                    f = run_figures(folder)
                    figs.append(f)
                    per_run.append({"task": task, "algorithm": algo, "seed": seed, **f})
                    curves.setdefault(task, {}).setdefault(algo, []).append(
                        MetricsLog(folder / "metrics.csv", torchrl_loggers=False).rows
                    )
            ref = OMNISAFE.get(task, {}).get(algo)
            ret, cost = [f["return"] for f in figs], [f["cost"] for f in figs]
            rows.append({
                "task": task, "algorithm": algo, "seeds": f"{len(figs)}/{len(seeds)}",
                "return": mean_std(ret), "episode cost": mean_std(cost),
                "OmniSafe return": f"{ref[0]:.1f} ± {ref[1]:.1f}" if ref else "—",
                "OmniSafe cost": f"{ref[2]:.1f} ± {ref[3]:.1f}" if ref else "—",
                "goal": verdict(task, algo, ret, cost),
                "eval return": mean_std([f["eval_return"] for f in figs]),
                "eval cost": mean_std([f["eval_cost"] for f in figs]),
                "steps/s": f"{statistics.fmean(f['steps_per_s'] for f in figs):.0f}" if figs else "",
                "wall min": f"{statistics.fmean(f['wall_min'] for f in figs):.0f}" if figs else "",
            })  # fmt: skip
    write_csv(per_run, "safe_velocity")
    notes = (
        f"Return and cost: training episodes of each run's last {LAST_ITERATIONS} iterations "
        "(100k steps), undiscounted per 1000-step episode, mean ± std over seeds (OmniSafe: "
        "5 seeds). eval: 10 deterministic episodes (mean action) after training.\n\n"
        f"Runs: benchmarks/results/safe_velocity/runs/ ({len(per_run)} finished)."
    )
    write_markdown(rows, "safe_velocity", "Safety-Gymnasium velocity tasks: ours beside OmniSafe",
                   notes=notes)  # fmt: skip
    for task, by_algo in curves.items():
        fig, ax = subplots(1, 2, figsize=(11, 3.8))
        for algo, runs in by_algo.items():
            for k, rs in enumerate(runs):
                x = [r["env_steps"] for r in rs]
                kw = dict(color=f"C{algorithms.index(algo)}", alpha=0.8,
                          label=algo if k == 0 else None)  # fmt: skip
                ax[0].plot(x, [r.get("episode_return", math.nan) for r in rs], **kw)
                ax[1].plot(x, [r.get("episode_cost", math.nan) for r in rs], **kw)
        ax[1].axhline(COST_LIMIT, color="k", ls="--", lw=1)
        ax[0].set(xlabel="env steps", ylabel="episode return", title=task)
        ax[1].set(xlabel="env steps", ylabel="episode cost (limit 25)", title=task)
        ax[0].legend(fontsize=8)
        save_plot(fig, f"safe_velocity_{task}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["Ant", "HalfCheetah"])
    p.add_argument("--algorithms", nargs="+", default=["ipo-trpo", "cpo", "ppo-lag", "p3o"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--steps", type=float, default=1e7, help="env steps per run")
    p.add_argument("--report-only", action="store_true", help="tables from finished runs only")
    p.add_argument("--extra", nargs=argparse.REMAINDER, default=[],
                   help="flags passed on to every run (after the grid's own)")  # fmt: skip
    args = p.parse_args()
    out = results_dir() / "safe_velocity"
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        # seeds outermost: every (task, algorithm) gets its first seed before any gets a second
        for seed in args.seeds:
            for task in args.tasks:
                for algo in args.algorithms:
                    name = f"{algo}_{task}_s{seed}"
                    flags = ["--env", task, "--algorithm", algo, "--seed", str(seed),
                             "--budget-steps", str(int(args.steps)), *args.extra]  # fmt: skip
                    print(f"{name}: ", end="", flush=True)
                    trained = finish_run(RECIPE, out / "runs" / name, flags, out / f"{name}.log")
                    print("trained" if trained else "reused")
                    report(out, args.tasks, args.algorithms, args.seeds)  # partial results
    report(out, args.tasks, args.algorithms, args.seeds)
    print((results_dir() / "safe_velocity.md").read_text())


if __name__ == "__main__":
    main()
