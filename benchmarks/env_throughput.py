"""Control steps per second of the legged env versus raw MuJoCo on the same compiled model.

For N ∈ {64, 256} (flat ground, Go1-class robot, random actions):

* ``env``  — ``TransformedEnv(LeggedLocomotion, paper_cost_transform)``: random actions through
  TorchRL, i.e. physics + observations + rewards + signals + the 10-constraint cost transform
  (the compiled ``PaperCostTransform``; the ``costs = terms`` rows evaluate its generic terms one
  by one instead);
* ``raw``  — ``mujoco.rollout`` stepping the *same* compiled model (same contact sensors, same
  solver options, same threads, same decimation) from the very states and with the very PD
  targets the env produced in the timed run (recorded, then replayed): the simulator ceiling
  for identical physics work;
* ``raw mj_step`` — the same inputs through a single-thread ``mj_step`` loop, for reference;
* ``zero-work env`` — the ceiling the TorchRL stack leaves: an env whose ``_step`` is only the
  env's own ``mujoco.rollout`` call followed by the output the env produced (recorded), stepped
  through the same ``TransformedEnv`` + cost transform + partial resets, each round versus the
  raw replay of those calls (``zero_work_env_over_raw``). Python after a rollout runs slower
  than back to back (the simulation has just filled both cores' caches), so this is below what
  the stack's back-to-back cost (``torchrl_floor_ms_per_step``) suggests. ``bare_env_*``: the
  same for the bare env (``EnvBase.step`` alone, no ``TransformedEnv`` or cost transform).

Rows are also given for the contact-solver settings considered for the default (pyramidal cone
with MuJoCo's default solver vs. elliptic cone with impratio 100 and 100 iterations), with all
six domain randomisations on, and on rough ground (the five terrain types mixed at their last
stage, all randomisations on: issue 5's rows, each compared with the flat row of its solver).
Random actions are N(0, 0.3²) — the initial policy's distribution — drawn before each timed
loop (sampling them is a policy's cost, not the env's: ≈ 0.1 ms per step at N = 64 in-loop),
unless ``--action-std 0``
(uniform over the ±10 action box, which makes every robot thrash on the ground: on a height
field that multiplies contacts far beyond anything training sees). The ratio ``env / raw`` is
measured in one run.

    python benchmarks/env_throughput.py            # ≈ 2 min
    python benchmarks/env_throughput.py --steps 20 # quicker
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table, save_plot, subplots, write_csv, write_markdown  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402

from envs import LeggedLocomotion, LocomotionConfig, paper_cost_transform  # noqa: E402
from envs.randomization import DomainRandomization  # noqa: E402
from envs.terrain import sphere_contact  # noqa: E402

PYRAMIDAL = "pyramidal, MuJoCo defaults"
SOLVERS = {
    "elliptic, impratio 100 (default)": {},
    PYRAMIDAL: {
        "cone": "pyramidal",
        "impratio": 1.0,
        "iterations": None,
        "ls_iterations": None,
    },
}


def random_actions(env, steps: int, std: float) -> list[torch.Tensor]:
    """``steps`` action batches, drawn before the timed loop (a policy's cost is not the env's;
    the raw replay pays none either): Gaussian N(0, std²) (the initial policy's distribution),
    or — ``std = 0`` — uniform over the action box (±10: every robot thrashes on the ground)."""
    if std <= 0:
        return [env.action_spec.rand() for _ in range(steps)]
    return [(torch.randn(env.action_spec.shape) * std).clamp(-10, 10) for _ in range(steps)]


def run_steps(env, td, actions: list[torch.Tensor]):
    """Steps ``env`` through ``actions`` as a collector does: step, then reset the envs that
    are done. Returns the next root tensordict."""
    for a in actions:
        td["action"] = a
        _, td = env.step_and_maybe_reset(td)
    return td


def raw_rollout(core, inputs, out: tuple[np.ndarray, np.ndarray]) -> None:
    """``mujoco.rollout`` of the env's recorded ``(state, ctrl)`` calls, with the env's own
    arguments (models, datas, decimation) and output buffers ``out``: its physics and nothing else."""
    for state, ctrl in inputs:
        core.physics.rollout.rollout(core.physics.models, core.physics.datas, state, ctrl, skip_checks=True,
                              nstep=core.cfg.decimation, state=out[0], sensordata=out[1])  # fmt: skip


def timed_round(env, core, td, actions, out):
    """One round: ``env`` stepped through ``actions`` (its rollout calls recorded), then, right
    away, the raw replay of those calls. Returns ``(td, env steps/s, raw steps/s, recorded)``."""
    rollout_fn, recorded = core.physics.rollout.rollout, []

    def recording(model, datas, initial_state, ctrl, **kw):
        recorded.append((initial_state.copy(), ctrl.copy()))
        return rollout_fn(model, datas, initial_state, ctrl, **kw)

    core.physics.rollout.rollout = recording
    try:
        t = time.perf_counter()
        td = run_steps(env, td, actions)
        env_rate = core.cfg.num_envs * len(actions) / (time.perf_counter() - t)
    finally:
        core.physics.rollout.rollout = rollout_fn
    t = time.perf_counter()
    raw_rollout(core, recorded, out)  # identical physics work, nothing else
    return td, env_rate, core.cfg.num_envs * len(actions) / (time.perf_counter() - t), recorded


def time_env_and_replay(
    cfg: LocomotionConfig,
    steps: int,
    rounds: int,
    action_std: float = 0.3,
    fused_costs: bool = True,
) -> dict[str, float]:
    """Steps/s of the env and of raw ``mujoco.rollout`` replaying the env's exact physics inputs.

    The machine's speed drifts (shared cores), so each of ``rounds`` rounds times ``steps`` env
    steps and then, right away, the replay of the same inputs; the ratio is the median of the
    per-round ratios. A single-thread ``mj_step`` loop on part of the inputs is given for reference.
    ``fused_costs=False`` evaluates the cost terms one by one instead of the compiled pass.
    """
    env = LeggedLocomotion(cfg)
    core = env.core
    env = TransformedEnv(env, paper_cost_transform(env, fused=fused_costs))
    td = env.reset()
    td = run_steps(env, td, random_actions(env, 3, action_std))  # warm-up
    m = core.model
    out = core.physics.out_state.copy(), core.physics.out_sens.copy()
    env_rates, raw_rates, ratios = [], [], []
    for _ in range(rounds):
        actions = random_actions(env, steps, action_std)
        td, env_rate, raw_rate, recorded = timed_round(env, core, td, actions, out)
        env_rates.append(env_rate)
        raw_rates.append(raw_rate)
        ratios.append(env_rate / raw_rate)
    breakdown = _step_breakdown(env, steps, td, action_std)
    zero_work = _zero_work_env(env, steps, rounds, td, action_std)
    zero_work_bare = _zero_work_env(env.base_env, steps, rounds, td, action_std, "bare_env_")
    data = mujoco.MjData(m)
    sub = recorded[: max(2, steps // 6)]
    t = time.perf_counter()
    for state, ctrl in sub:
        for i in range(cfg.num_envs):
            mi = m if core.physics.env_models is None else core.physics.env_models[i]
            mujoco.mj_setState(mi, data, state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
            for k in range(cfg.decimation):
                data.ctrl[:] = ctrl[i, k]
                mujoco.mj_step(mi, data)
    loop = cfg.num_envs * len(sub) / (time.perf_counter() - t)
    med = statistics.median
    return {
        "env_steps_per_s": med(env_rates),
        "raw_rollout_steps_per_s": med(raw_rates),
        "raw_mj_step_loop_steps_per_s": loop,
        "env_over_raw": med(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        **breakdown,
        **zero_work,
        **zero_work_bare,
    }


def _step_breakdown(env, steps: int, td, action_std: float) -> dict[str, float]:
    """Where one control step's time goes (ms), from timers around the layers of the stack:
    MuJoCo's rollout, the task step (``LocomotionCore.step`` around it; compiled or numpy), the numpy → TensorDict
    conversion (``LeggedLocomotion._step`` around that), the cost transform, and the rest
    (TorchRL's ``step_and_maybe_reset`` machinery, partial resets)."""
    base = env.base_env
    core, cost = base.core, env.transform
    acc: dict[str, float] = {}

    def timed(obj, name: str, key: str):
        f = getattr(obj, name)

        def g(*a, **k):
            t = time.perf_counter()
            out = f(*a, **k)
            acc[key] = acc.get(key, 0.0) + time.perf_counter() - t
            return out

        setattr(obj, name, g)
        return f

    originals = [
        (core.physics.rollout, "rollout", timed(core.physics.rollout, "rollout", "physics")),
        (core, "step", timed(core, "step", "core")),
        (base, "_step", timed(base, "_step", "base")),
        (cost, "compute_cost", timed(cost, "compute_cost", "cost")),
    ]
    actions = random_actions(env, steps, action_std)
    try:
        t = time.perf_counter()
        td = run_steps(env, td, actions)
        total = time.perf_counter() - t
    finally:  # the floor measurement after this one needs the env unwrapped
        for obj, name, f in originals:
            setattr(obj, name, f)
    ms = {k: 1e3 * v / steps for k, v in acc.items()}
    return {
        "physics_ms": ms["physics"],
        "task_ms": ms["core"] - ms["physics"],
        "to_tensordict_ms": ms["base"] - ms["core"],
        "cost_transform_ms": ms["cost"],
        "torchrl_rest_ms": 1e3 * total / steps - ms["base"] - ms["cost"],
    }


def physics_breakdown(steps: int = 800, num_envs: int = 8) -> list[dict]:
    """MuJoCo's own timers (µs per ``mj_step``, one thread) and contacts per step, flat vs each
    terrain type at its last stage: where rough ground's extra physics time goes.

    The robot starts on each env's tile and is held at its nominal pose with N(0, 0.3²) action
    noise (σ_a = 0.4), as in the throughput rows."""
    from envs.terrain import TERRAINS

    rows = []
    for terrain in ("flat", *TERRAINS):
        kw = {} if terrain == "flat" else {"terrain": terrain, "terrain_stage": 9}
        cfg = LocomotionConfig(num_envs=num_envs, nthread=1, **kw)
        env = LeggedLocomotion(cfg)
        env.reset()
        core, rng = env.core, np.random.default_rng(0)
        m, d = core.model, mujoco.MjData(core.model)
        ncon = []
        for i in range(num_envs):
            mujoco.mj_setState(m, d, core.state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
            for k in range(steps):
                if k % cfg.decimation == 0:  # one action per control step, as the env
                    a = rng.normal(0.0, 0.3, core.nj)
                    d.ctrl[core.index.act_order] = core.q_nominal + cfg.action_scale * a
                mujoco.mj_step(m, d)
                ncon.append(d.ncon)
        T = mujoco.mjtTimer

        def us(timer, d=d) -> float:
            return 1e6 * d.timer[timer].duration / max(d.timer[timer].number, 1)

        rows.append(
            {
                "terrain": "flat" if terrain == "flat" else f"{terrain}, stage 9",
                "contacts_per_step": float(np.mean(ncon)),
                "mj_step_us": us(T.mjTIMER_STEP),
                "collision_us": us(T.mjTIMER_POS_COLLISION),
                "narrowphase_us": us(T.mjTIMER_COL_NARROW),
                "constraint_solver_us": us(T.mjTIMER_CONSTRAINT),
            }
        )
        env.close()
    for r in rows:
        r["mj_step_vs_flat"] = r["mj_step_us"] / rows[0]["mj_step_us"]
    return rows


def _record_stack_io(env, td, actions) -> tuple[list, list, list]:
    """Steps ``env`` through ``actions`` once, recording what the base env's ``_step`` and
    ``_reset`` returned and the inputs of each step's ``mujoco.rollout`` call."""
    base = getattr(env, "base_env", env)
    core = base.core
    step_fn, reset_fn, rollout_fn = base._step, base._reset, core.physics.rollout.rollout
    steps_out, resets_out, physics_in = [], [], []

    def rec_step(t):
        out = step_fn(t)
        steps_out.append(out.clone())
        return out

    def rec_reset(t=None, **kw):
        out = reset_fn(t, **kw)
        resets_out.append(out.clone())
        return out

    def rec_rollout(model, datas, initial_state, ctrl, **kw):
        physics_in.append((initial_state.copy(), ctrl.copy()))
        return rollout_fn(model, datas, initial_state, ctrl, **kw)

    base._step, base._reset, core.physics.rollout.rollout = rec_step, rec_reset, rec_rollout
    try:
        run_steps(env, td, actions)
    finally:
        base._step, base._reset, core.physics.rollout.rollout = step_fn, reset_fn, rollout_fn
    return steps_out, resets_out, physics_in


def _replay_through_stack(env, td, actions, recorded, physics: bool) -> float:
    """Seconds to step ``env``'s TorchRL stack (``TransformedEnv``, ``EnvBase.step``, partial
    resets, the cost transform) through ``actions`` with the base env's work replaced by the
    ``recorded`` outputs — after the same ``mujoco.rollout`` call as the env made, if
    ``physics``. The stack sees the very TensorDicts the env produced, so it takes the same
    branches (the same partial resets)."""
    base = getattr(env, "base_env", env)
    core = base.core
    steps_out, resets_out, physics_in = recorded
    it_s = iter([o.clone() for o in steps_out])  # (the stack writes into them)
    it_r, it_p = iter([o.clone() for o in resets_out]), iter(physics_in)
    out = core.physics.out_state.copy(), core.physics.out_sens.copy()
    step_fn, reset_fn = base._step, base._reset

    def zero_work_step(t):
        if physics:
            raw_rollout(core, [next(it_p)], out)
        return next(it_s)

    base._step, base._reset = zero_work_step, lambda t=None, **kw: next(it_r)
    try:
        t0 = time.perf_counter()
        run_steps(env, td.clone(), actions)
        return time.perf_counter() - t0
    finally:
        base._step, base._reset = step_fn, reset_fn


def _zero_work_env(
    env, steps: int, rounds: int, td, action_std: float, prefix: str = ""
) -> dict[str, float]:
    """What the TorchRL stack leaves of the raw ceiling for an env whose own work is free.

    * ``torchrl_floor_ms_per_step``: the stack alone (no physics either), back to back, caches
      warm;
    * ``zero_work_env_over_raw``: per round, an env whose ``_step`` is *only* the env's own
      ``mujoco.rollout`` call (then the recorded output) through the same stack, versus the
      raw replay of those calls right after — the median of the per-round ratios. No env
      behind this stack, on this machine, can beat it: Python code after a rollout runs slower
      than back to back, since the simulation has just filled both cores' caches.

    ``env`` is the ``TransformedEnv`` or, for the share of ``EnvBase.step`` alone, the bare
    ``LeggedLocomotion`` (then no cost transform runs).
    """
    actions = random_actions(env, steps, action_std)
    td = td.exclude("next")  # the same start for the recording and every replay
    recorded = _record_stack_io(env, td.clone(), actions)
    core = getattr(env, "base_env", env).core
    floor_s = _replay_through_stack(env, td, actions, recorded, physics=False)
    out = core.physics.out_state.copy(), core.physics.out_sens.copy()
    ratios = []
    for _ in range(rounds):
        stack_s = _replay_through_stack(env, td, actions, recorded, physics=True)
        t = time.perf_counter()
        raw_rollout(core, recorded[2], out)
        ratios.append((time.perf_counter() - t) / stack_s)
    return {
        f"{prefix}torchrl_floor_ms_per_step": 1e3 * floor_s / steps,
        f"{prefix}zero_work_env_over_raw": statistics.median(ratios),
        f"{prefix}zero_work_ratio_min": min(ratios),
        f"{prefix}zero_work_ratio_max": max(ratios),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20, help="timed control steps per round")
    p.add_argument(
        "--rounds", type=int, default=11, help="rounds (env, then raw replay) per configuration"
    )
    p.add_argument(
        "--threads", type=int, default=2, help="mujoco.rollout threads (and torch threads)"
    )
    p.add_argument(
        "--action-std",
        type=float,
        default=0.3,
        help="random actions ~ N(0, std²) (0: uniform over the ±10 action box)",
    )
    p.add_argument(
        "--num-envs", type=int, nargs="+", default=[64, 256], help="env counts N (each config)"
    )
    p.add_argument("--terrains", nargs="+", default=None,
                   help='only these rough rows and the flat reference rows, e.g. "mixed" '
                        '"mixed, boxes" (default: every row); no MuJoCo-timer breakdown')  # fmt: skip
    p.add_argument("--name", default="env_throughput", help="result files' name")
    args = p.parse_args()
    sizes = tuple(args.num_envs)
    rows = []
    # torch intra-op threads: 1 is what a collector worker uses (the env's torch work is tiny);
    # 2 shows what OpenMP threads competing with rollout's threads cost in a single process.
    default = next(iter(SOLVERS))
    # DR rows: all six randomisations on (DomainRandomization.paper()); rough rows: every env on
    # its own tile, the five types mixed, at the last stage, all randomisations on (issue 5)
    # task-kernel rows: the numpy reference of the task step instead of the compiled loop
    configs = (
        [(n, s, 1, "flat", False, "numba", True) for s in SOLVERS for n in sizes]
        + [(n, default, 1, "flat", False, "numba", False) for n in sizes]
        + [(n, default, 1, "flat", False, "numpy", True) for n in sizes]
        + [(n, default, 2, "flat", False, "numba", True) for n in sizes]
        + [(n, default, 1, "flat", True, "numba", True) for n in sizes]
        + [(n, default, 1, "mixed", True, "numba", True) for n in sizes]
        + [(n, default, 1, "mixed, 10 cm", True, "numba", True) for n in sizes]
        + [(n, PYRAMIDAL, 1, "mixed, 10 cm", True, "numba", True) for n in sizes]
        # the stepped types as box geoms (terrain_ground="boxes"), hills on the 5 / 10 cm field
        + [(n, default, 1, "mixed, boxes", True, "numba", True) for n in sizes]
        + [(n, default, 1, "mixed, boxes, 10 cm", True, "numba", True) for n in sizes]
        # "closest": one foot contact per touching face of the field (hfield_contacts="closest",
        # envs.terrain.sphere_contact), the default; rows without it use MuJoCo's own contacts
        + [(n, default, 1, "mixed, closest", True, "numba", True) for n in sizes]
        + [(n, default, 1, "mixed, boxes, closest", True, "numba", True) for n in sizes]
    )
    if args.terrains:  # a subset, beside the flat rows every ratio refers to (with / without DR)
        rough = [c for c in configs if c[3] in args.terrains]
        solvers = {default} | {c[1] for c in rough}
        flat = [c for c in configs
                if c[3] == "flat" and c[1] in solvers and c[2] == 1 and c[5] == "numba" and c[6]]  # fmt: skip
        configs = flat + rough
    # cost rows: the compiled PaperCostTransform (default) or its generic terms one by one
    for n, solver, torch_threads, terrain, dr, kernel, fused in tqdm(configs, desc="configs"):
        torch.set_num_threads(torch_threads)
        stage = 0 if terrain == "flat" else 9
        cfg = LocomotionConfig(
            num_envs=n,
            nthread=args.threads,
            solver=SOLVERS[solver],
            terrain=terrain.split(",")[0],
            terrain_resolution=0.1 if "10 cm" in terrain else 0.05,
            terrain_ground="boxes" if "boxes" in terrain else "hfield",
            hfield_contacts="closest" if "closest" in terrain else "mujoco",
            terrain_stage=stage,
            randomization=DomainRandomization.paper() if dr else DomainRandomization(),
            task_kernel=kernel,
        )
        sphere_contact.uninstall()  # process-wide: each row's env sets the mode it asks for
        res = time_env_and_replay(cfg, args.steps, args.rounds, args.action_std, fused)
        label = "flat" if terrain == "flat" else f"{terrain}, stage 9"
        rows.append(
            {"terrain": label, "randomization": "all six" if dr else "off", "solver": solver,
             "task_kernel": kernel, "costs": "compiled" if fused else "terms", "N": n,
             "torch_threads": torch_threads, **res}
        )  # fmt: skip
    # every row is compared with the flat row of the same N and solver (no randomisation)
    flat = {
        (r["N"], r["solver"]): r["env_steps_per_s"]
        for r in rows
        if r["terrain"] == "flat"
        and r["torch_threads"] == 1
        and r["randomization"] == "off"
        and r["task_kernel"] == "numba"
        and r["costs"] == "compiled"
    }
    for r in rows:
        r["env_vs_flat_same_N"] = r["env_steps_per_s"] / flat[(r["N"], r["solver"])]
        # the simulator alone on this model vs the flat env: no env code can beat this ratio
        r["raw_vs_flat_env"] = r["raw_rollout_steps_per_s"] / flat[(r["N"], r["solver"])]
    write_csv(rows, args.name)
    fig, ax = subplots(figsize=(8, 4))
    labels = [
        f"{r['terrain'].split(',')[0]}{'+DR' if r['randomization'] != 'off' else ''}, "
        f"{r['solver'].split(',')[0]}{', numpy task' if r['task_kernel'] == 'numpy' else ''}"
        f"{', cost terms' if r['costs'] == 'terms' else ''}"
        f"\nN={r['N']}, t={r['torch_threads']}"
        for r in rows
    ]
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["raw_rollout_steps_per_s"] for r in rows], 0.4, label="raw mujoco.rollout")
    ax.bar(x + 0.2, [r["env_steps_per_s"] for r in rows], 0.4, label="LeggedLocomotion + costs")
    ax.set_xticks(x, labels)
    ax.set_ylabel("control steps / s")
    ax.set_title("Go1-class, decimation 4 (50 Hz policy)")
    ax.tick_params(axis="x", labelsize=7)
    ax.legend()
    save_plot(fig, args.name)
    notes = "\n".join(
        f"- N = {r['N']}, torch threads {r['torch_threads']}, task {r['task_kernel']}, "
        f"costs {r['costs']}: "
        f"env / raw = {r['env_over_raw']:.2f} "
        f"(goal ≥ 0.80) {'✓' if r['env_over_raw'] >= 0.8 else '✗'}; an env doing no work but its "
        f"rollout call, behind the same TorchRL stack: {r['zero_work_env_over_raw']:.2f} "
        f"({r['zero_work_ratio_min']:.2f}–{r['zero_work_ratio_max']:.2f}), without the "
        f"TransformedEnv and cost transform (bare EnvBase.step): "
        f"{r['bare_env_zero_work_env_over_raw']:.2f}; the stack alone, back to back: "
        f"{r['torchrl_floor_ms_per_step']:.2f} ms/step"
        for r in rows
        if r["solver"] == default and r["terrain"] == "flat" and r["randomization"] == "off"
    )
    notes += "\n" + "\n".join(
        f"- {r['terrain']}, randomisation {r['randomization']}, N = {r['N']}: "
        f"{r['env_vs_flat_same_N']:.2f}× the flat env's steps/s"
        + (
            f" (issue 5's goal for rough + all DR ≥ 0.6×; raw MuJoCo alone on this model: "
            f"{r['raw_vs_flat_env']:.2f}×)"
            if r["terrain"] != "flat"
            else ""
        )
        for r in rows
        if r["randomization"] != "off"
    )
    notes += "\n\nWhere a step's time goes (ms per control step, default solver, flat, no randomisation):\n\n"
    notes += markdown_table(
        [r for r in rows if r["solver"] == default and r["randomization"] == "off"],
        ["N", "torch_threads", "task_kernel", "costs", "physics_ms", "task_ms", "to_tensordict_ms",
         "cost_transform_ms", "torchrl_rest_ms"],
    )  # fmt: skip
    if not args.terrains:
        phys = physics_breakdown()
        write_csv(phys, "env_physics_breakdown")
        notes += (
            "\n\nMuJoCo's own timers (µs per `mj_step`, one thread, 8 envs × 800 physics steps, "
            "nominal pose + N(0, 0.3²) actions; `env_physics_breakdown.csv`):\n\n"
            + markdown_table(phys)
        )
    write_markdown(rows, args.name, "Legged env throughput vs raw MuJoCo", notes)
    print(notes)


if __name__ == "__main__":
    main()
