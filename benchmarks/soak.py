"""Soak: a default teacher training killed with SIGKILL at random moments and resumed each time
ends with the same metrics as an uninterrupted run of the same step budget.

Two runs of ``recipes/ipo_teacher.py`` with the default config, a fixed env-step budget and no
periodic evaluation (evaluations are scheduled by wall time, which differs between the runs):

1. ``reference/``: uninterrupted.
2. ``killed/``: started, then ``SIGKILL``-ed ``--kills`` times and ``--resume``-d after each kill
   until it finishes. Kill moments are drawn (seeded) over *iterations*, not wall time, so every
   drawn kill lands inside training however loaded the machine is: kill j waits until
   metrics.csv holds ``k_j`` rows (k_j uniform over 2–98 % of the run), then a further random
   fraction of one reference iteration's time, so the process dies mid-iteration.

Then every metrics.csv row (timing columns aside) and the final ``eval.json`` are compared.
Writes ``soak.csv`` (one row per kill), ``soak.md`` (kill table + comparison), ``soak.png``
(both learning curves, kills marked). Resumable: a finished reference is reused, and a killed
run already under way continues with the kills still to come (``kills.json``).

Usage:
    python benchmarks/soak.py                          # 1200 iterations (14.7 M steps), 6 kills
    python benchmarks/soak.py --iterations 12 --num-envs 64 --kills 2   # a quick check
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ipo_teacher.py"
#: wall-clock columns: differ between any two runs
TIMING = {"wall_s", "steps_per_s", "collect_s", "update_s", "gae_s", "policy_step_s",
          "critic_fit_s", "normalizer_s", "log_s", "eval_s"}  # fmt: skip


def _rows(run: Path) -> list[dict[str, str]]:
    if not (run / "metrics.csv").is_file():
        return []
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _train_args(args, name: str) -> list[str]:
    steps = args.iterations * args.num_envs * 24
    return [sys.executable, str(RECIPE), "--budget-steps", str(steps), "--budget-minutes", "0",
            "--num-envs", str(args.num_envs), "--eval-every-minutes", "0", "--video", "false",
            "--seed", str(args.seed), "--output-dir", str(args.out), "--run-name", name]  # fmt: skip


def _log(args, name: str):
    return open(args.out / f"{name}.log", "a")


def reference(args) -> float:
    """Runs (or reuses) the uninterrupted run; returns its training wall time (s)."""
    run = args.out / "reference"
    if not (run / "eval.json").is_file():
        if run.exists():  # a reference killed by the machine: resume it, it is not the subject
            cmd = [sys.executable, str(RECIPE), "--resume", str(run)]
        else:
            cmd = _train_args(args, "reference")
        print("reference:", " ".join(cmd[1:]), flush=True)
        with _log(args, "reference") as log:
            subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=True)
    return float(_rows(run)[-1]["wall_s"])


def killed(args, ref_wall: float) -> list[dict]:
    """Runs the killed run to its end; returns one record per kill."""
    run = args.out / "killed"
    state_path = args.out / "kills.json"
    if state_path.is_file():
        state = json.loads(state_path.read_text())
    else:
        rng = np.random.default_rng(args.seed)
        at = rng.choice(np.arange(int(0.02 * args.iterations), int(0.98 * args.iterations)),
                        size=args.kills, replace=False)  # fmt: skip
        delay = rng.uniform(0.0, 1.0, args.kills) * ref_wall / args.iterations
        order = np.argsort(at)
        state = {"after_rows": [int(at[i]) for i in order],
                 "delay_s": [float(delay[i]) for i in order], "done": []}  # fmt: skip
        state_path.write_text(json.dumps(state, indent=2))
    if (run / "eval.json").is_file():
        return state["done"]
    if state["done"] and not (run / "checkpoints" / "latest.pt").exists():
        # kills recorded but no checkpoint to resume (e.g. a fresh clone: checkpoints are not
        # committed): the killed run starts over with the same kill points
        print("killed run has no checkpoint to resume: starting it over", flush=True)
        state["done"] = []
        state_path.write_text(json.dumps(state, indent=2))
    ran = sum(d["ran_s"] for d in state["done"])  # this run's processes' time so far
    while True:
        first = not (run / "checkpoints" / "latest.pt").exists()
        cmd = _train_args(args, "killed") if first else [sys.executable, str(RECIPE), "--resume",
                                                        str(run)]  # fmt: skip
        if first and run.exists():  # killed before its first checkpoint: start over
            import shutil

            shutil.rmtree(run)
        j = len(state["done"])
        todo = j < len(state["after_rows"])
        with _log(args, "killed") as log:
            t0 = time.monotonic()
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
            if todo:
                while proc.poll() is None and len(_rows(run)) < state["after_rows"][j]:
                    time.sleep(0.05)
                t_row = time.monotonic()
                while proc.poll() is None and time.monotonic() - t_row < state["delay_s"][j]:
                    time.sleep(0.01)
            if proc.poll() is None and todo:
                rows_at_kill = len(_rows(run))
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                dt = time.monotonic() - t0
                ran += dt
                from torchrl_cmdp.training.checkpoint import load_checkpoint

                path = run / "checkpoints" / "latest.pt"  # none yet: the next start is afresh
                ck = load_checkpoint(path)["iteration"] if path.exists() else 0
                rec = {"kill": j + 1, "at_s": round(ran, 1), "ran_s": dt,
                       "iteration_running": rows_at_kill + 1, "checkpoint_iteration": ck,
                       "iterations_lost": rows_at_kill - ck}  # fmt: skip
                state["done"].append(rec)
                state_path.write_text(json.dumps(state, indent=2))
                print(f"kill {rec['kill']}: at {rec['at_s']:.0f} s, iteration "
                      f"{rec['iteration_running']} running, checkpoint at {ck}", flush=True)  # fmt: skip
                continue
            rc = proc.wait()
        if rc != 0:
            raise SystemExit(f"error: the killed run's process exited with {rc}; see killed.log")
        return state["done"]


def compare(args) -> dict:
    ra, rb = _rows(args.out / "reference"), _rows(args.out / "killed")
    worst = {"rows": (len(ra), len(rb)), "max_abs": 0.0, "max_rel": 0.0, "where": ""}
    for x, y in zip(ra, rb):
        for k, v in x.items():
            if k in TIMING or k.startswith("opt/fvp") or v in ("", None) or y.get(k) in ("", None):
                continue
            a, b = float(v), float(y[k])
            d = abs(a - b)
            if d > worst["max_abs"]:
                worst.update(max_abs=d, max_rel=d / max(abs(a), 1e-12),
                             where=f"iteration {x['iteration']}, {k}")  # fmt: skip
    ea = json.loads((args.out / "reference" / "eval.json").read_text())
    eb = json.loads((args.out / "killed" / "eval.json").read_text())
    worst["eval"] = {k: (ea[k], eb.get(k)) for k in ea}
    worst["eval_max_abs"] = max(abs(ea[k] - eb[k]) for k in ea if math.isfinite(ea[k]))
    return worst


def write(args, kills: list[dict], cmp: dict, ref_wall: float) -> None:
    with open(args.out / "soak.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(kills[0]) if kills else ["kill"])
        w.writeheader()
        w.writerows(kills)
    ra = _rows(args.out / "reference")
    lines = [
        "# Soak: SIGKILL at random moments + `--resume` vs an uninterrupted run",
        "",
        f"Default teacher config, seed {args.seed}, {args.iterations} iterations × "
        f"{args.num_envs} envs × 24 steps = {int(float(ra[-1]['env_steps'])):,} env steps, no periodic "
        f"evaluation. Reference training time {ref_wall / 60:.1f} min. Command: "
        f"`python benchmarks/soak.py --iterations {args.iterations} --num-envs {args.num_envs} "
        f"--kills {args.kills} --seed {args.seed}`.",
        "",
        "Kill points are drawn over iterations (seeded): kill j waits until metrics.csv holds "
        "k_j rows (k_j uniform over 2–98 % of the run) and a further random fraction of one "
        "reference iteration, then sends SIGKILL; `--resume` follows at once.",
        "",
        "| kill | at (s of the killed run's processes) | iteration running | checkpoint "
        "iteration | iterations redone |",
        "|---|---|---|---|---|",
        *[
            f"| {k['kill']} | {k['at_s']:.0f} | {k['iteration_running']} | "
            f"{k['checkpoint_iteration']} | {k['iterations_lost']} |"
            for k in kills
        ],  # fmt: skip
        "",
        f"metrics.csv: {cmp['rows'][0]} / {cmp['rows'][1]} rows (reference / killed); largest "
        f"difference over every non-timing column: {cmp['max_abs']:.3g} (relative "
        f"{cmp['max_rel']:.3g}{', at ' + cmp['where'] if cmp['where'] else ''}).",
        f"Final evaluation (eval.json): largest difference {cmp['eval_max_abs']:.3g}; tracking "
        f"error {cmp['eval']['tracking_error'][0]:.6f} / {cmp['eval']['tracking_error'][1]:.6f}.",
    ]
    (args.out / "soak.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, style in (("reference", "-"), ("killed", "--")):
        rows = _rows(args.out / name)
        ax.plot([float(r["env_steps"]) / 1e6 for r in rows],
                [float(r["tracking_error"]) for r in rows], style, label=name)  # fmt: skip
    per_it = args.num_envs * 24 / 1e6
    for k in kills:
        ax.axvline(k["iteration_running"] * per_it, color="r", alpha=0.4, lw=0.8)
    ax.set_xlabel("env steps (M); red: SIGKILL")
    ax.set_ylabel("training tracking error")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "soak.png", dpi=120)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=1200)
    p.add_argument("--num-envs", type=int, default=512)
    p.add_argument("--kills", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "soak")
    args = p.parse_args(argv)
    if args.iterations < 1 or args.kills < 0 or args.num_envs < 1:
        raise SystemExit("error: --iterations and --num-envs must be ≥ 1, --kills ≥ 0")
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    ref_wall = reference(args)
    kills = killed(args, ref_wall)
    cmp = compare(args)
    write(args, kills, cmp, ref_wall)
    print((args.out / "soak.md").read_text())


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
