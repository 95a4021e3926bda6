"""Rough ground against flat ground, timed round by round in one process.

``env_throughput.py`` times each configuration on its own, minutes apart, and this machine's
cores drift by up to 1.5× over minutes (its flat rows moved from 14.6k to 21.5k steps/s between
two runs of the same code), so a ratio of two of its rows carries that drift. Here every round
times the flat env, the rough env, and the raw ``mujoco.rollout`` replay of each one's physics
inputs, back to back; each ratio is the median of the per-round ratios. Rough = the five types at
stage 9 with all six randomisations, as the terrain issue's goal states it (env ≥ 0.6× the flat
env, raw rollout ≥ 0.7× the flat raw rate), per ground representation. Writes
``rough_vs_flat.{csv,md,png}``.

    python benchmarks/rough_vs_flat.py
    python benchmarks/rough_vs_flat.py --rounds 5 --num-envs 64     # quicker
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch
from torchrl.envs import TransformedEnv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import save_plot, subplots, write_csv, write_markdown  # noqa: E402
from env_throughput import random_actions, run_steps, timed_round  # noqa: E402

from envs import (  # noqa: E402
    DomainRandomization,
    LeggedLocomotion,
    LocomotionConfig,
    paper_cost_transform,  # noqa: E402
)
from envs.terrain import sphere_contact  # noqa: E402

#: ground representations of the rough mix: (label, terrain_ground, hfield_contacts)
GROUNDS = [
    ("field, MuJoCo's contacts", "hfield", "mujoco"),
    ("field, closest contacts", "hfield", "closest"),
    ("boxes + field, MuJoCo's contacts", "boxes", "mujoco"),
    ("boxes + field, closest contacts (default with boxes)", "boxes", "closest"),
]


class Timed:
    """An env and the raw replay of its physics inputs, timed over a round of random actions."""

    def __init__(self, cfg: LocomotionConfig, action_std: float) -> None:
        base = LeggedLocomotion(cfg)
        self.env = TransformedEnv(base, paper_cost_transform(base))
        self.core, self.std = base.core, action_std
        self.td = run_steps(self.env, self.env.reset(), random_actions(self.env, 3, action_std))
        self.out = self.core.physics.out_state.copy(), self.core.physics.out_sens.copy()

    def round(self, steps: int) -> tuple[float, float]:
        """(env steps/s, raw rollout steps/s) over ``steps`` control steps."""
        actions = random_actions(self.env, steps, self.std)
        self.td, env_rate, raw_rate, _ = timed_round(
            self.env, self.core, self.td, actions, self.out
        )
        return env_rate, raw_rate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[64, 256])
    p.add_argument("--steps", type=int, default=20, help="timed control steps per round")
    p.add_argument("--rounds", type=int, default=11)
    p.add_argument("--threads", type=int, default=2, help="mujoco.rollout threads")
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    for n in args.num_envs:
        flat = Timed(LocomotionConfig(num_envs=n, nthread=args.threads), 0.3)
        flat_dr = Timed(LocomotionConfig(num_envs=n, nthread=args.threads,
                                         randomization=DomainRandomization.paper()), 0.3)  # fmt: skip
        for label, ground, contacts in GROUNDS:
            sphere_contact.uninstall()  # process-wide: this rough env sets the mode it asks for
            rough = Timed(LocomotionConfig(num_envs=n, nthread=args.threads, terrain="mixed",
                                           terrain_stage=9, terrain_ground=ground,
                                           hfield_contacts=contacts,
                                           randomization=DomainRandomization.paper()), 0.3)  # fmt: skip
            env_r, raw_r, env_dr, raw_dr, rates = [], [], [], [], []
            for _ in range(args.rounds):  # flat, flat + DR and rough back to back in each round
                fe, fr = flat.round(args.steps)
                de, dr = flat_dr.round(args.steps)
                re, rr = rough.round(args.steps)
                env_r.append(re / fe)
                raw_r.append(rr / fr)
                env_dr.append(re / de)
                raw_dr.append(rr / dr)
                rates.append((fe, re, fr, rr))
            med = statistics.median
            rows.append({
                "ground": label, "N": n,
                "env_vs_flat_env": med(env_r), "env_vs_flat_min": min(env_r),
                "env_vs_flat_max": max(env_r), "raw_vs_flat_raw": med(raw_r),
                "raw_vs_flat_raw_min": min(raw_r), "raw_vs_flat_raw_max": max(raw_r),
                "env_vs_flat_dr_env": med(env_dr), "raw_vs_flat_dr_raw": med(raw_dr),
                "flat_env_steps_per_s": med(r[0] for r in rates),
                "rough_env_steps_per_s": med(r[1] for r in rates),
                "flat_raw_steps_per_s": med(r[2] for r in rates),
                "rough_raw_steps_per_s": med(r[3] for r in rates),
            })  # fmt: skip
            r = rows[-1]
            print(f"N={n} {label}: env {r['env_vs_flat_env']:.2f}× flat, raw "
                  f"{r['raw_vs_flat_raw']:.2f}× flat raw", flush=True)  # fmt: skip
    sphere_contact.uninstall()
    write_csv(rows, "rough_vs_flat")
    notes = (
        f"Median over {args.rounds} rounds of {args.steps} control steps; in each round the flat "
        "env, the flat env with all six randomisations and the rough env (the five types at stage "
        "9, all six randomisations) run back to back, each followed by the raw `mujoco.rollout` "
        "replay of its own physics inputs. Goal of the terrain issue: `env_vs_flat_env` ≥ 0.6 and "
        "`raw_vs_flat_raw` ≥ 0.7. `*_dr_*`: against the flat env with the same randomisations."
    )
    write_markdown(rows, "rough_vs_flat", "Rough ground vs flat ground, round by round",
                   notes=notes)  # fmt: skip
    fig, ax = subplots(figsize=(9, 4))
    x = range(len(rows))
    ax.bar([i - 0.2 for i in x], [r["env_vs_flat_env"] for r in rows], 0.4, label="env")
    ax.bar([i + 0.2 for i in x], [r["raw_vs_flat_raw"] for r in rows], 0.4, label="raw rollout")
    ax.axhline(0.6, color="C0", ls="--", lw=1)
    ax.axhline(0.7, color="C1", ls="--", lw=1)
    ax.set_xticks(list(x), [f"{r['ground']}\nN={r['N']}" for r in rows], fontsize=6, rotation=30)
    ax.set_ylabel("rough / flat (same round)")
    ax.legend()
    save_plot(fig, "rough_vs_flat")


if __name__ == "__main__":
    main()
