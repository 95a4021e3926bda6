"""Env steps per second of gymnasium's MuJoCo agents: gymnasium's own env vs ``BatchedGymAgent``.

Per agent, random uniform actions in the control range, the same number of env steps each:

* ``gymnasium single`` — one ``gym.make(...)`` env stepped in a Python loop (the reference rate
  the issue's 3× is measured against);
* ``gymnasium sync vector`` — ``gym.make_vec(..., "sync")`` of N envs through torchrl's
  ``GymWrapper`` + ``DoubleToFloat`` + ``SafetyVelocityCost`` (the recipe's ``--backend gymnasium``);
* ``batched`` — ``envs.BatchedGymAgent`` with N copies through ``TransformedEnv`` +
  ``SafetyVelocityCost`` (the recipe's default backend), partial resets included;
* the ceilings: ``raw mj_step`` — the agent's model stepped ``frame_skip`` MuJoCo steps per env
  step in a C loop on one thread (no observation, reward or Python env: what one core's physics
  allows), and ``raw rollout`` — ``mujoco.rollout`` alone on N copies and every core, chained
  from its own states (what the batched env could reach with no Python around it).

Every rate is measured in the same run; ``vs single`` is the ratio to the first row of its agent.

    python benchmarks/gym_agents_throughput.py                 # ≈ 2 min
    python benchmarks/gym_agents_throughput.py --agents Ant --steps 5000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import torch
from mujoco import rollout

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import save_plot, subplots, write_csv, write_markdown  # noqa: E402
from torchrl.envs import Compose, DoubleToFloat, GymWrapper, TransformedEnv  # noqa: E402

from envs.gym_agents import BatchedGymAgent, gym_reference_kwargs  # noqa: E402
from torchrl_cmdp.transforms import SafetyVelocityCost  # noqa: E402


def single(agent: str, steps: int) -> float:
    gid, kw = gym_reference_kwargs(agent)
    env = gym.make(gid, **kw)
    env.reset(seed=0)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, *env.action_space.shape))
    t = time.perf_counter()
    for a in acts:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def torchrl_env(env, steps: int) -> float:
    n = env.batch_size[0]
    td = env.reset()
    low, high = env.action_spec.space.low, env.action_spec.space.high
    acts = low + (high - low) * torch.rand(steps // n, *env.action_spec.shape)
    t = time.perf_counter()
    for a in acts:
        td["action"] = a
        _, td = env.step_and_maybe_reset(td)
    return (steps // n) * n / (time.perf_counter() - t)


def vector(agent: str, n: int, steps: int) -> float:
    gid, kw = gym_reference_kwargs(agent)
    vec = gym.make_vec(gid, num_envs=n, vectorization_mode="sync",
                       vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}, **kw)  # fmt: skip
    env = TransformedEnv(GymWrapper(vec), Compose(DoubleToFloat(), SafetyVelocityCost(gid)))
    return torchrl_env(env, steps)


def raw_mj_step(agent: str, steps: int) -> float:
    env = BatchedGymAgent(agent, 1)
    m, d = env.model, mujoco.MjData(env.model)
    mujoco.mj_setState(m, d, env.init_state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    ctrl = np.random.default_rng(0).uniform(-1, 1, (steps, m.nu))
    t = time.perf_counter()
    for c in ctrl:
        d.ctrl[:] = c
        mujoco.mj_step(m, d, nstep=env.agent.frame_skip)
        if not env.agent.healthy(d.qpos[None], d.qvel[None])[0]:
            mujoco.mj_setState(m, d, env.init_state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return steps / (time.perf_counter() - t)


def raw_rollout(agent: str, n: int, steps: int) -> float:
    env = BatchedGymAgent(agent, n)
    m, fs, threads = env.model, env.agent.frame_skip, len(env.datas)
    sim = rollout.Rollout(nthread=threads)
    datas = [mujoco.MjData(m) for _ in range(threads)]
    state = np.tile(env.init_state, (n, 1))
    out = np.zeros((n, fs, env.nstate))
    ctrl = np.random.default_rng(0).uniform(-1, 1, (steps // n, n, 1, m.nu)).repeat(fs, axis=2)
    t = time.perf_counter()
    for c in ctrl:
        sim.rollout([m] * n, datas, state, c, skip_checks=True, nstep=fs, state=out)
        state = out[:, -1].copy()
        bad = ~env.agent.healthy(env._qpos(state), env._qvel(state))
        state[bad] = env.init_state
    return (steps // n) * n / (time.perf_counter() - t)


def batched(agent: str, n: int, steps: int) -> float:
    gid, _ = gym_reference_kwargs(agent)
    return torchrl_env(TransformedEnv(BatchedGymAgent(agent, n, seed=0), SafetyVelocityCost(gid)),
                       steps)  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", nargs="+", default=["Ant", "HalfCheetah", "Hopper", "Walker2d"])
    p.add_argument("--steps", type=int, default=20_000, help="env steps per measurement")
    p.add_argument("--num-envs", nargs="+", type=int, default=[16, 32, 64])
    args = p.parse_args()
    torch.set_num_threads(1)  # as the recipe collects: rollout's threads own the cores
    rows = []
    for agent in args.agents:
        ref = single(agent, args.steps // 4)
        rows.append({"agent": agent, "env": "gymnasium single", "num_envs": 1,
                     "steps_per_s": ref, "vs_single": 1.0})  # fmt: skip
        r = raw_mj_step(agent, args.steps // 4)
        rows.append({"agent": agent, "env": "raw mj_step (1 thread)", "num_envs": 1,
                     "steps_per_s": r, "vs_single": r / ref})  # fmt: skip
        for n in args.num_envs:
            for name, fn in (("gymnasium sync vector", vector), ("batched", batched),
                             ("raw rollout (all threads)", raw_rollout)):  # fmt: skip
                r = fn(agent, n, args.steps)
                rows.append({"agent": agent, "env": name, "num_envs": n, "steps_per_s": r,
                             "vs_single": r / ref})  # fmt: skip
        print(*(f"{r['agent']} {r['env']} N={r['num_envs']}: {r['steps_per_s']:.0f}/s "
                f"({r['vs_single']:.1f}×)" for r in rows if r["agent"] == agent), sep="\n")  # fmt: skip
    write_csv(rows, "gym_agents_throughput")
    best = {a: max(r["vs_single"] for r in rows if r["agent"] == a and r["env"] == "batched")
            for a in args.agents}  # fmt: skip
    notes = "Best batched / gymnasium single: " + ", ".join(
        f"{a} {v:.1f}×" for a, v in best.items()) + " (goal: ≥ 3×)."  # fmt: skip
    write_markdown(rows, "gym_agents_throughput",
                   "Gymnasium MuJoCo agents: env steps per second", notes=notes)  # fmt: skip
    fig, ax = subplots(figsize=(8, 3.8))
    labels = [f"{r['agent']}\n{r['env'].replace('gymnasium ', 'gym ')} {r['num_envs']}"
              for r in rows]  # fmt: skip
    ax.bar(range(len(rows)), [r["steps_per_s"] for r in rows],
           color=["C0" if r["env"] == "batched" else "C3" if r["env"].startswith("raw") else "C7"
                  for r in rows])  # fmt: skip
    ax.set_xticks(range(len(rows)), labels, fontsize=6, rotation=90)
    ax.set_ylabel("env steps / s")
    save_plot(fig, "gym_agents_throughput")


if __name__ == "__main__":
    main()
