"""Learning curves of the default teacher runs against wall time and env steps (issue 6's goal).

Reads the run folders of ``python recipes/ipo_teacher.py`` (default settings, one per seed),
takes their periodic deterministic evaluations (64 envs × 10 s, every 5 min of training) and
final evaluation, and writes ``teacher_learning.{csv,md,png}``: tracking error vs wall time per
seed with the plain-PPO anchor measured on this machine (DESIGN.md: 0.69 / 0.47 / 0.25 at
15 / 30 / 45 min) and the goal (≤ 0.20 within 45 min), and every constraint's evaluated cost
against its limit. The goal is stated in wall time, but this machine's speed drifts between
sessions (the same code and config made 12.0–14.1 M steps in 45 min), so the tracking error is
also plotted against env steps: that panel compares sample efficiency, the first compares what a
run achieved in its 45 minutes.

    python benchmarks/teacher_learning.py benchmarks/results/teacher_default/seed0 \\
        benchmarks/results/teacher_default/seed1 benchmarks/results/teacher_default/floor_seed1
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import save_plot, subplots, write_csv, write_markdown  # noqa: E402

import envs  # noqa: E402
from legged.teacher import TeacherConfig  # noqa: E402
from torchrl_cmdp.training.configs import load_config  # noqa: E402

ANCHOR = [(15, 0.69), (30, 0.47), (45, 0.25)]  # plain PPO from scratch, DESIGN.md
GOAL = 0.20


def load(run: Path) -> tuple[list[dict], dict, dict]:
    with open(run / "metrics.csv", newline="") as f:
        rows = [{k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]
    cfg = json.loads((run / "config.json").read_text())
    final = json.loads((run / "eval.json").read_text())
    return rows, cfg, final


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    args = p.parse_args()
    constraints = None
    out = []
    fig, axes = subplots(1, 3, figsize=(16, 4))
    for k, run in enumerate(args.runs):
        # tab10 repeats after 10 runs: the 11th and later get dashed lines
        style = {"color": f"C{k % 10}", "ls": "-" if k < 10 else "--", "marker": "o"}
        rows, cfg, final = load(run)
        seed, name = cfg["config"]["seed"], run.name
        tcfg = load_config(TeacherConfig, run)  # flat (older runs) or nested config.json
        constraints = constraints or envs.paper_constraints(tcfg.robot, **tcfg.limits)
        evals = [(r["wall_s"] / 60, r) for r in rows if "eval/tracking_error" in r]
        last = rows[-1]
        evals.append((last["wall_s"] / 60, {f"eval/{k}": v for k, v in final.items()}))
        # a periodic evaluation follows the iteration of its row; the final one the last row
        steps = [r["env_steps"] for r in rows if "eval/tracking_error" in r] + [last["env_steps"]]
        for i, (minutes, r) in enumerate(evals):
            entry = {"run": name, "seed": seed, "eval": "final" if i == len(evals) - 1 else "periodic",
                     "wall_min": minutes, "env_steps_M": steps[i] / 1e6,
                     "tracking_error": r["eval/tracking_error"]}  # fmt: skip
            for c in constraints.measured:
                entry[c.name] = r.get(f"eval/cost/{c.name}")
            entry["symmetry"] = r.get("eval/cost/symmetry")  # (not measured by the oldest runs)
            entry["all_satisfied"] = all(
                entry[c.name] is not None and entry[c.name] <= c.limit for c in constraints.measured
            ) and (entry["symmetry"] is None or entry["symmetry"] <= constraints["symmetry"].limit)
            out.append(entry)
        axes[0].plot([m for m, _ in evals], [r["eval/tracking_error"] for _, r in evals], **style,
                     label=f"{name} (seed {seed}, {last['env_steps'] / last['wall_s']:.0f} steps/s)")  # fmt: skip
        axes[1].plot([s / 1e6 for s in steps], [r["eval/tracking_error"] for _, r in evals], **style,
                     label=name)  # fmt: skip
        axes[2].plot([m for m, _ in evals], [r.get("eval/cost/gait_pattern") for _, r in evals], **style,
                     label=f"gait, {name}")  # fmt: skip
    axes[0].plot(*zip(*ANCHOR), "s--", color="grey", label="plain PPO anchor (no constraints)")
    axes[0].axhline(GOAL, color="g", ls=":", label="goal 0.20")
    axes[0].axhline(0.74, color="k", ls=":", lw=0.8, label="standing still")
    axes[0].axvline(45, color="k", lw=0.5)
    axes[0].set(
        xlabel="wall time (min)",
        ylabel="tracking error (deterministic eval)",
        title="velocity tracking",
    )
    axes[1].axhline(GOAL, color="g", ls=":", label="goal 0.20")
    axes[1].set(xlabel="env steps (M)", ylabel="tracking error (deterministic eval)",
                title="sample efficiency (machine speed factored out)")  # fmt: skip
    axes[2].axhline(0.25, color="r", ls="--", label="gait limit 0.25")
    axes[2].set(xlabel="wall time (min)", ylabel="gait cost", title="trot (gait pattern cost)")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    save_plot(fig, "teacher_learning")
    write_csv(out, "teacher_learning")
    finals = [e for e in out if e["eval"] == "final"]
    notes = "\n".join(
        f"- {e['run']} (seed {e['seed']}): final tracking error {e['tracking_error']:.3f} at {e['wall_min']:.1f} min "
        f"and {e['env_steps_M']:.1f} M steps "
        f"(goal ≤ {GOAL}: {'✓' if e['tracking_error'] <= GOAL else '✗'}), gait {e['gait_pattern']:.3f} "
        f"(≤ 0.25 {'✓' if e['gait_pattern'] <= 0.25 else '✗'}), all constraints satisfied: "
        f"{'✓' if e['all_satisfied'] else '✗'}"
        for e in finals
    )
    write_markdown(
        out, "teacher_learning", "Default teacher: learning curve vs wall time and env steps", notes
    )
    print(notes)


if __name__ == "__main__":
    main()
