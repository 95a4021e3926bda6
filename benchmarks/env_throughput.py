"""Control steps per second of the legged env versus raw MuJoCo on the same compiled model.

For N ∈ {64, 256} (flat ground, Go1-class robot, random actions):

* ``env``  — ``TransformedEnv(LeggedLocomotion, paper_cost_transform)``: ``env.rand_step`` through
  TorchRL, i.e. physics + observations + rewards + signals + the 10-constraint cost transform;
* ``raw``  — ``mujoco.rollout`` stepping the *same* compiled model (same contact sensors, same
  solver options, same threads, same decimation) with random PD targets: the simulator ceiling;
* ``raw mj_step`` — one ``MjData`` per env stepped in a Python loop (single thread), for reference.

Rows are also given for the contact-solver settings considered for the default (pyramidal cone
with MuJoCo's default solver vs. elliptic cone with impratio 100 and 100 iterations). The ratio
``env / raw`` is measured in one run.

    python benchmarks/env_throughput.py            # ≈ 2 min
    python benchmarks/env_throughput.py --steps 20 # quicker
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import save_plot, subplots, write_csv, write_markdown  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402

from envs import LeggedLocomotion, LocomotionConfig, paper_cost_transform  # noqa: E402

SOLVERS = {
    "elliptic, impratio 100 (default)": {},
    "pyramidal, MuJoCo defaults": {
        "cone": "pyramidal",
        "impratio": 1.0,
        "iterations": None,
        "ls_iterations": None,
    },
}


def time_env(cfg: LocomotionConfig, steps: int) -> float:
    env = LeggedLocomotion(cfg)
    env = TransformedEnv(env, paper_cost_transform(env))
    td = env.reset()
    for _ in range(3):  # warm-up
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    t = time.perf_counter()
    for _ in range(steps):  # as a collector does: step, then reset the envs that are done
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    return cfg.num_envs * steps / (time.perf_counter() - t)


def time_raw(cfg: LocomotionConfig, steps: int) -> tuple[float, float]:
    core = LeggedLocomotion(cfg).core  # the same compiled model and rollout object
    m, N, dec = core.model, cfg.num_envs, cfg.decimation
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange.T
    state = np.tile(core._home_state, (N, 1))
    for _ in range(3):
        ctrl = rng.uniform(lo, hi, (N, dec, m.nu))
        s, _ = core._rollout.rollout(m, core._datas, state, ctrl)
    t = time.perf_counter()
    for _ in range(steps):
        ctrl = rng.uniform(lo, hi, (N, dec, m.nu))
        s, _ = core._rollout.rollout(m, core._datas, state, ctrl)
        state = s[:, -1]
    raw = N * steps / (time.perf_counter() - t)
    # single-thread mj_step loop, a few steps only
    datas = [mujoco.MjData(m) for _ in range(N)]
    for d in datas:
        mujoco.mj_setState(m, d, core._home_state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    n_loop = max(2, steps // 5)
    t = time.perf_counter()
    for _ in range(n_loop):
        ctrl = rng.uniform(lo, hi, (N, m.nu))
        for i, d in enumerate(datas):
            d.ctrl[:] = ctrl[i]
            for _ in range(dec):
                mujoco.mj_step(m, d)
    loop = N * n_loop / (time.perf_counter() - t)
    return raw, loop


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=60, help="timed control steps per configuration")
    p.add_argument(
        "--threads", type=int, default=2, help="mujoco.rollout threads (and torch threads)"
    )
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    configs = [(n, s) for s in SOLVERS for n in (64, 256)]
    for n, solver in tqdm(configs, desc="configs"):
        cfg = LocomotionConfig(num_envs=n, nthread=args.threads, solver=SOLVERS[solver])
        env_sps = time_env(cfg, args.steps)
        raw_sps, loop_sps = time_raw(cfg, args.steps)
        rows.append(
            {
                "terrain": "flat",
                "solver": solver,
                "N": n,
                "env_steps_per_s": env_sps,
                "raw_rollout_steps_per_s": raw_sps,
                "raw_mj_step_loop_steps_per_s": loop_sps,
                "env_over_raw": env_sps / raw_sps,
            }
        )
    write_csv(rows, "env_throughput")
    fig, ax = subplots(figsize=(8, 4))
    labels = [f"{r['solver'].split(',')[0]}\nN={r['N']}" for r in rows]  # noqa: E501
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["raw_rollout_steps_per_s"] for r in rows], 0.4, label="raw mujoco.rollout")
    ax.bar(x + 0.2, [r["env_steps_per_s"] for r in rows], 0.4, label="LeggedLocomotion + costs")
    ax.set_xticks(x, labels)
    ax.set_ylabel("control steps / s")
    ax.set_title("Go1-class, flat, decimation 4 (50 Hz policy)")
    ax.legend()
    save_plot(fig, "env_throughput")
    default = [r for r in rows if r["solver"].endswith("(default)")]
    notes = "\n".join(
        f"- N = {r['N']}: env / raw = {r['env_over_raw']:.2f} (goal ≥ 0.80) {'✓' if r['env_over_raw'] >= 0.8 else '✗'}"
        for r in default
    )
    write_markdown(rows, "env_throughput", "Legged env throughput vs raw MuJoCo", notes)
    print(notes)


if __name__ == "__main__":
    main()
