"""Collection through torchrl's collectors: the hand loop they replaced, direct, multisync, ray.

Weak scaling on the legged teacher task: every worker runs the same batch (``--envs-per-worker``
robots × ``--steps`` policy steps), so W workers collect W times as much per iteration.

* **collection** — env steps per second of ``next()`` alone (the teacher actor, stochastic
  actions), median of ``--repeats`` batches after ``--warmup``; ``hand loop`` is the loop the
  recipes had before (policy → ``step_and_maybe_reset`` → stack), measured interleaved with
  ``direct`` batch by batch so that their ratio is not skewed by the machine's load;
* **training** — ``recipes/ipo_teacher.py`` itself for ``--iterations`` iterations in each mode
  (the whole loop: collection, the IPO-TRPO update, critics, weight sync, logging), the median
  of its per-iteration ``steps_per_s`` from the second iteration on.

Then a projection: what W workers on W machines would give, from the measured per-worker rate
and update time (see the notes in the markdown).

    python benchmarks/collector_scaling.py                     # ≈ 10 min here
    python benchmarks/collector_scaling.py --workers 1 2 4     # any W (a cluster: --ray-address)
"""

from __future__ import annotations

import argparse
import csv
import functools
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import results_dir, save_plot, subplots, write_csv, write_markdown  # noqa: E402

from legged.teacher import TeacherConfig, make_agent, make_constraints, make_env, task_layout  # noqa: E402
from torchrl_cmdp.training.collect import CollectorConfig, make_collector  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ipo_teacher.py"


def hand_loop(env, policy, td, steps: int):
    """The recipes' collection before torchrl's collectors (the reference)."""
    out = []
    torch.set_num_threads(1)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(steps):
            td = policy(td)
            step_td, td = env.step_and_maybe_reset(td)
            out.append(step_td)
    return torch.stack(out, dim=1).contiguous(), td


def _number(text: str):
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def collection_rows(args) -> list[dict]:
    cfg = TeacherConfig()
    cs = make_constraints(cfg)
    make = functools.partial(make_env, cfg, constraints=cs)
    torch.manual_seed(0)
    actor, _, _ = make_agent(cfg, task_layout(cfg), cs)
    n, T = args.envs_per_worker, args.steps
    rows = []
    # hand loop vs direct, interleaved batch by batch
    env = make(n, 0)
    td = env.reset()
    t_start = time.perf_counter()
    direct = make_collector(make, actor, num_envs=n, steps=T, seed=0)
    start_direct = time.perf_counter() - t_start
    times: dict[str, list[float]] = {"hand loop": [], "direct": []}
    carrier = [td]

    def hand() -> None:
        carrier[0] = hand_loop(env, actor, carrier[0], T)[1]

    for r in tqdm(range(args.warmup + args.repeats), desc="hand loop vs direct", leave=False):
        th, td_ = _timed(hand), _timed(direct.next)
        if r >= args.warmup:
            times["hand loop"].append(th)
            times["direct"].append(td_)
    direct.shutdown()
    for mode, ts in times.items():
        rows.append({"part": "collection", "mode": mode, "workers": 1, "envs": n,
                     "steps_per_s": n * T / statistics.median(ts),
                     "startup_s": start_direct if mode == "direct" else 0.0})  # fmt: skip
    for mode in args.modes:
        if mode == "direct":
            continue
        for W in args.workers:
            config = CollectorConfig(mode, W, args.ray_address if mode == "ray" else None)
            t0 = time.perf_counter()
            col = make_collector(make, actor, num_envs=W * n, steps=T, seed=0, config=config)
            col.next()
            startup = time.perf_counter() - t0
            ts = []
            for r in tqdm(range(args.warmup + args.repeats), desc=f"{mode} W={W}", leave=False):
                t = _timed(col.next)
                col.sync_weights()  # what a recipe does between batches
                if r >= args.warmup:
                    ts.append(t)
            col.shutdown()
            if mode == "ray":
                import ray

                ray.shutdown()
            rows.append({"part": "collection", "mode": mode, "workers": W, "envs": W * n,
                         "steps_per_s": W * n * T / statistics.median(ts), "startup_s": startup})  # fmt: skip
    return rows


def training_rows(args) -> list[dict]:
    rows = []
    n, T = args.envs_per_worker, args.steps
    cases = [("direct", 1)] + [(m, W) for m in args.modes if m != "direct" for W in args.workers]
    for mode, W in tqdm(cases, desc="training runs", leave=False):
        with tempfile.TemporaryDirectory() as tmp:
            flags = ["--num-envs", str(W * n), "--steps-per-iteration", str(T),
                     "--budget-minutes", "0", "--budget-steps", str(args.iterations * W * n * T),
                     "--eval-every-minutes", "0", "--eval-envs", "8", "--eval-seconds", "1",
                     "--probe-envs", "2", "--probe-seconds", "1", "--probe-settle-s", "0.5",
                     "--video", "false", "--collector", mode, "--collector-workers", str(W),
                     "--output-dir", tmp, "--run-name", "r"]  # fmt: skip
            if mode == "ray" and args.ray_address:
                flags += ["--ray-address", args.ray_address]
            res = subprocess.run([sys.executable, str(RECIPE), *flags], capture_output=True,
                                 text=True, cwd=ROOT)  # fmt: skip
            if res.returncode != 0:
                raise SystemExit(f"{mode} W={W}: the recipe failed:\n{res.stderr[-3000:]}")
            with open(Path(tmp) / "r" / "metrics.csv") as f:
                its = list(csv.DictReader(f))[1:]  # the first iteration warms up

        def med(key: str, its=its) -> float:
            return statistics.median(float(r[key]) for r in its)

        rows.append({"part": "training", "mode": mode, "workers": W, "envs": W * n,
                     "steps_per_s": med("steps_per_s"), "collect_s": med("collect_s"),
                     "update_s": med("update_s")})  # fmt: skip
    return rows


def projection(rows: list[dict], args) -> tuple[list[dict], str]:
    """W workers on W machines, from the measured per-worker collection rate and update time."""
    per = {(r["part"], r["mode"], int(r["workers"])): r for r in rows}
    worker = per.get(("collection", "multisync", 1)) or per[("collection", "direct", 1)]
    batch = args.envs_per_worker * args.steps
    t_collect = batch / float(worker["steps_per_s"])  # per iteration, any W (weak scaling)
    # the update's time vs its batch, affine through the measured points (W = 1 direct, and the
    # largest W of multisync): a fixed part (line search, critic set-up) + a per-sample part
    points = [(batch, float(per[("training", "direct", 1)]["update_s"]))]
    multi = [r for r in rows if r["part"] == "training" and r["mode"] == "multisync"]
    if multi:
        big = max(multi, key=lambda r: int(r["workers"]))
        if int(big["workers"]) > 1:
            points.append((int(big["workers"]) * batch, float(big["update_s"])))
    if len(points) == 2:
        (b1, u1), (b2, u2) = points
        per_sample = (u2 - u1) / (b2 - b1)
        fixed = u1 - per_sample * b1
    else:
        per_sample, fixed = points[0][1] / points[0][0], 0.0
    out = []
    for W in (1, 2, 4, 8, 16, 32, 64):
        update = fixed + per_sample * W * batch
        t = t_collect + update
        out.append({"W": W, "batch": W * batch, "collect_s": t_collect, "update_s": update,
                    "steps_per_s": W * batch / t, "learner_share": update / t})  # fmt: skip
    half = next((r["W"] for r in out if r["learner_share"] >= 0.5), None)
    text = (
        f"\n**Projection** (W machines, one worker each, {args.envs_per_worker} robots × "
        f"{args.steps} steps per worker): collection takes {t_collect:.2f} s per iteration on "
        f"any W (the measured per-worker rate, {float(worker['steps_per_s']):.0f} steps/s, "
        "assumed to hold on a machine of its own; the weight sync is in it), the learner's update "
        f"{fixed:.2f} s + {per_sample * 1e6:.1f} µs per sample (an affine fit through the measured "
        f"updates {', '.join(f'{u:.2f} s at {b}' for b, u in points)}). The learner's share of an "
        f"iteration passes one half at W = {half}; from there adding workers raises the batch "
        f"more than the rate, which tends to {1 / per_sample:.0f} steps/s (the update's own "
        "per-sample rate): beyond it the learner is the bottleneck — a GPU learner, or fewer "
        "Fisher samples / critic epochs per sample, moves it.\n\n"
        "| W | batch | collect s | update s | steps/s | learner share |\n|---|---|---|---|---|---|\n"
        + "\n".join(
            f"| {r['W']} | {r['batch']} | {r['collect_s']:.2f} | {r['update_s']:.2f} | "
            f"{r['steps_per_s']:.0f} | {r['learner_share']:.2f} |"
            for r in out
        )
        + "\n"
    )
    return out, text


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs-per-worker", type=int, default=256)
    p.add_argument("--steps", type=int, default=24, help="policy steps per env and batch")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--modes", nargs="+", default=["direct", "multisync", "ray"])
    p.add_argument("--repeats", type=int, default=8)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--iterations", type=int, default=5, help="recipe iterations per training case")
    p.add_argument("--ray-address", default=None)
    p.add_argument("--skip-training", action="store_true")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite the markdown and plot from the existing CSV (no measurement)",
    )
    args = p.parse_args(argv)
    if args.report_only:
        with open(results_dir() / "collector_scaling.csv") as f:
            rows = [{k: _number(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]
        args.skip_training = not any(r["part"] == "training" for r in rows)
    else:
        rows = collection_rows(args)
        if not args.skip_training:
            rows += training_rows(args)
    hand = next(r for r in rows if r["mode"] == "hand loop")["steps_per_s"]
    for r in rows:
        if r["part"] == "collection":
            r["vs_hand_loop"] = r["steps_per_s"] / hand
    write_csv(rows, "collector_scaling")
    notes = (
        f"Weak scaling: {args.envs_per_worker} robots × {args.steps} policy steps per worker and "
        "batch; `hand loop` and `direct` measured interleaved batch by batch. Training: the "
        f"teacher recipe, {args.iterations} iterations per case (median from the second). On "
        "this 2-core machine every worker shares the same two cores (MuJoCo's rollout threads "
        "use both), so W = 2 measures the overhead of the process / Ray machinery, not a "
        "speed-up; the speed-up needs cores (or machines) per worker.\n"
    )
    if not args.skip_training:
        notes += projection(rows, args)[1]
    write_markdown(
        rows, "collector_scaling", "Collectors: hand loop, direct, multisync, ray", notes
    )
    fig, axes = subplots(1, 2 if not args.skip_training else 1, figsize=(11, 3.8), squeeze=False)
    for ax, part in zip(axes[0], ("collection", "training")):
        sel = [r for r in rows if r["part"] == part]
        ax.bar([f"{r['mode']}\nW={r['workers']}" for r in sel], [r["steps_per_s"] for r in sel],
               color=["C7" if r["mode"] == "hand loop" else f"C{r['workers']}" for r in sel])  # fmt: skip
        ax.set(title=f"{part} (env steps/s)", ylabel="env steps / s")
        ax.tick_params(axis="x", labelsize=8)
    save_plot(fig, "collector_scaling")
    for r in rows:
        print({k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()})


if __name__ == "__main__":
    main()
