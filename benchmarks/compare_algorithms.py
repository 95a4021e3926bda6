"""IPO vs CPO vs P3O (and IPO-PPO, PPO-Lagrangian, reward-only TRPO) on the legged task.

Protocol: every run is ``recipes/ipo_teacher.py`` with the teacher's defaults — the same task,
networks, seeds and wall-clock budget (60 min; an algorithm with a dearer update gets fewer env
steps, which is the comparison the paper makes) — and only ``--algorithm`` (or, for the
sensitivity rows, one IPO-TRPO knob) changed. Seeds: 3 for ipo-trpo, cpo and p3o, 1 for the
others. Sensitivity (IPO-TRPO, seed 0): α ∈ {0, 0.1} and t ∈ {20, 500} beside the defaults'
α 0.02 / t 100, and the torque / smoothness coefficients ×2 (the paper's claim: the reward term
moves, the constraints still hold). Runs go one at a time (``--workers W`` where there are
more cores) into ``benchmarks/results/compare/runs/<name>/``; a finished run is reused and a
killed one resumed, so the comparison can span sessions (run the same command again).

Statistics over seeds: the interquartile mean (IQM) and a 95 % bootstrap interval of it
(percentile method, ``scipy.stats.bootstrap``; one task, so stratification is over seeds only).

Outputs (``benchmarks/results/compare/``): ``runs.csv`` (one row per run: final evaluation,
constraint costs, command response, timing), ``algorithms.md`` (the three tables: constraint
satisfaction, performance, time), ``curves.png`` (evaluation tracking error against env steps
and against wall time).

    python benchmarks/compare_algorithms.py                     # the full comparison
    python benchmarks/compare_algorithms.py --smoke             # 2 algorithms × 1 seed, ≈ 2 min
    python benchmarks/compare_algorithms.py --report-only       # tables from finished runs
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import results_dir, save_plot, subplots, write_csv, write_markdown  # noqa: E402

from legged.teacher import TeacherConfig, make_constraints  # noqa: E402
from torchrl_cmdp.training.configs import load_config  # noqa: E402
from torchrl_cmdp.training.runs import MetricsLog, finish_run  # noqa: E402

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ipo_teacher.py"
SEEDS = {"ipo-trpo": 3, "cpo": 3, "p3o": 3, "ipo-ppo": 1, "ppo-lag": 1, "trpo": 1}
SENSITIVITY = {
    "alpha0": ["--alpha", "0"], "alpha0.1": ["--alpha", "0.1"],
    "t20": ["--barrier-t", "20"], "t500": ["--barrier-t", "500"],
    "torque_x2": ["--torque-scale", "1.0"], "smoothness_x2": ["--k-smoothness", "0.12"],
}  # fmt: skip


@dataclass(frozen=True)
class Run:
    name: str
    """Folder name under ``runs/``."""
    group: str
    """The row it counts towards: an algorithm or a sensitivity setting."""
    flags: tuple[str, ...]
    """The recipe's flags."""


def plan(smoke: bool, algorithms: list[str], sensitivity: bool) -> list[Run]:
    """The runs, seeds outermost (every algorithm gets a first seed before any gets a second)."""
    if smoke:
        return [Run(f"{a}_s0", a, ("--algorithm", a, "--seed", "0", "--preset", "smoke",
                                   "--video", "false")) for a in algorithms]  # fmt: skip
    runs = [Run(f"{a}_s{s}", a, ("--algorithm", a, "--seed", str(s)))
            for s in range(max(SEEDS[a] for a in algorithms)) for a in algorithms if s < SEEDS[a]]  # fmt: skip
    if sensitivity:
        runs += [Run(f"ipo-trpo_{k}_s0", f"ipo-trpo {k}", ("--algorithm", "ipo-trpo", "--seed",
                                                           "0", *v)) for k, v in SENSITIVITY.items()]  # fmt: skip
    return runs


# ----------------------------------------------------------------------------- statistics
def iqm(x) -> float:
    """Interquartile mean: the mean of the middle 50 % (25 % cut from each end)."""
    return float(stats.trim_mean(np.asarray(x, dtype=float), 0.25))


def iqm_interval(x, *, confidence: float = 0.95, resamples: int = 2000, seed: int = 0):
    """``(low, high)`` percentile-bootstrap interval of the IQM of ``x`` (one value: itself)."""
    x = np.asarray(x, dtype=float)
    if x.size < 2 or np.all(x == x[0]):
        return float(x[0]), float(x[0])
    res = stats.bootstrap((x,), iqm, confidence_level=confidence, n_resamples=resamples,
                          method="percentile", vectorized=False, random_state=seed)  # fmt: skip
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def summary(x) -> str:
    """``IQM [low, high]`` of a list (one value: the value)."""
    if len(x) == 0:
        return ""
    if len(x) == 1:
        return f"{x[0]:.3g}"
    lo, hi = iqm_interval(x)
    return f"{iqm(x):.3g} [{lo:.3g}, {hi:.3g}]"


# ----------------------------------------------------------------------------- one run's figures
def run_figures(folder: Path) -> dict[str, float]:
    """A finished run's final evaluation, its constraint costs against their limits, the held
    command response and its time per iteration."""
    ev = json.loads((folder / "eval.json").read_text())
    probes = json.loads((folder / "command_response.json").read_text())
    rows = MetricsLog(folder / "metrics.csv", torchrl_loggers=False).rows
    constraints = make_constraints(load_config(TeacherConfig, folder))
    out = {k: ev[k] for k in ("tracking_error", "reward", "torque_sq", "smoothness",
                              "traversability", "falls_per_env_minute")}  # fmt: skip
    for c in constraints:
        cost = ev[f"cost/{c.name}"]
        out[f"cost/{c.name}"] = cost
        out[f"violated/{c.name}"] = float(cost > c.limit)
    out["violations"] = sum(v for k, v in out.items() if k.startswith("violated/"))
    for axis, key in (("v_x", "err_v_x"), ("v_y", "err_v_y"), ("w_z", "err_w_z")):
        out[f"probe_max_err/{axis}"] = max(p[key] for p in probes)
    out["env_steps"] = rows[-1]["env_steps"]
    out["wall_min"] = rows[-1]["wall_s"] / 60
    out["iteration_s"] = statistics.median(r["collect_s"] + r["update_s"] for r in rows)
    out["update_share"] = statistics.median(r["update_s"] / (r["collect_s"] + r["update_s"])
                                            for r in rows)  # fmt: skip
    return out


def limits(folder: Path) -> dict[str, float]:
    return {c.name: c.limit for c in make_constraints(load_config(TeacherConfig, folder))}


# ----------------------------------------------------------------------------- report
def report(out: Path, runs: list[Run]) -> Path:
    done = [
        (r, out / "runs" / r.name) for r in runs if (out / "runs" / r.name / "eval.json").is_file()
    ]
    per_run = [{"run": r.name, "group": r.group, **run_figures(f)} for r, f in done]
    write_csv(per_run or [{"run": ""}], "compare/runs")
    groups = list(dict.fromkeys(r.group for r in runs))
    by_group = {g: [p for p in per_run if p["group"] == g] for g in groups}
    lim = limits(done[0][1]) if done else {}
    constraint_rows, perf_rows, time_rows = [], [], []
    for g in groups:
        ps = by_group[g]
        if not ps:
            continue
        constraint_rows.append({"algorithm": g, "seeds": len(ps), **{
            f"{n} (≤ {lim[n]:g})": f"{summary([p[f'cost/{n}'] for p in ps])} "
                                   f"({int(sum(p[f'violated/{n}'] for p in ps))}✗)" for n in lim}})  # fmt: skip
        perf_rows.append({"algorithm": g, "seeds": len(ps), **{
            k: summary([p[k] for p in ps]) for k in (
                "reward", "torque_sq", "smoothness", "traversability", "tracking_error",
                "probe_max_err/v_x", "probe_max_err/v_y", "probe_max_err/w_z")}})  # fmt: skip
        time_rows.append({"algorithm": g, "seeds": len(ps), **{
            k: summary([p[k] for p in ps]) for k in ("iteration_s", "update_share", "env_steps",
                                                     "wall_min")}})  # fmt: skip
    notes = "\n\n".join([
        "Each cell: IQM [95 % bootstrap interval] over seeds (one seed: its value); in the "
        "constraint table, (n✗) counts the seeds whose evaluated cost exceeds the limit.",
        "## Performance (final deterministic evaluation; probe_max_err: the largest held-command "
        "error over the probe set, m/s or rad/s)", _table(perf_rows),
        "## Time (medians over each run's iterations)", _table(time_rows),
        f"Runs: benchmarks/results/compare/runs/ ({len(done)} of {len(runs)} finished).",
    ])  # fmt: skip
    path = write_markdown(constraint_rows or [{"algorithm": "(no finished run)"}],
                          "compare/algorithms", "Algorithms on the legged task: constraint "
                          "satisfaction (evaluated cost per constraint)", notes=notes)  # fmt: skip
    fig, ax = subplots(1, 2, figsize=(11, 3.8))
    for k, g in enumerate(groups):
        for j, f in enumerate(f for r, f in done if r.group == g):
            rows = [x for x in MetricsLog(f / "metrics.csv", torchrl_loggers=False).rows
                    if "eval/tracking_error" in x]  # fmt: skip
            kw = dict(color=f"C{k % 10}", label=g if j == 0 else None, alpha=0.8)
            ax[0].plot(
                [x["env_steps"] for x in rows], [x["eval/tracking_error"] for x in rows], **kw
            )
            ax[1].plot(
                [x["wall_s"] / 60 for x in rows], [x["eval/tracking_error"] for x in rows], **kw
            )
    ax[0].set(xlabel="env steps", ylabel="tracking error (evaluation)")
    ax[1].set(xlabel="wall minutes", ylabel="tracking error (evaluation)")
    if done:
        ax[0].legend(fontsize=7)
    save_plot(fig, "compare/curves")
    return path


def _table(rows: list[dict]) -> str:
    from _common import markdown_table

    return markdown_table(rows) if rows else "(no finished run)"


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--algorithms", nargs="+", default=list(SEEDS), choices=list(SEEDS))
    p.add_argument("--smoke", action="store_true",
                   help="ipo-trpo and p3o, 1 seed each, the recipe's smoke preset")  # fmt: skip
    p.add_argument("--no-sensitivity", action="store_true", help="leave out the α / t / ×2 runs")
    p.add_argument("--workers", type=int, default=1, help="runs at once (1 on a 2-core machine)")
    p.add_argument("--report-only", action="store_true", help="tables from finished runs only")
    args = p.parse_args(argv)
    algorithms = ["ipo-trpo", "p3o"] if args.smoke else args.algorithms
    runs = plan(args.smoke, algorithms, sensitivity=not (args.smoke or args.no_sensitivity))
    out = results_dir() / "compare"
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        lock = threading.Lock()  # one report at a time when runs finish together

        def one(r: Run) -> None:
            trained = finish_run(RECIPE, out / "runs" / r.name, r.flags, out / f"{r.name}.log")
            with lock:
                print(f"{r.name}: {'trained' if trained else 'reused'}", flush=True)
                report(out, runs)  # partial results as they come

        with ThreadPoolExecutor(max(1, args.workers)) as pool:
            list(pool.map(one, runs))
    path = report(out, runs)
    print(path.read_text())
    return path


if __name__ == "__main__":
    main()
