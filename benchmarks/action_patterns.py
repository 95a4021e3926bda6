"""Held commands beyond the trained range and phase-locked action patterns on a trained walker:
where its response saturates, and what each constraint and reward term reads there.

Each case holds one command in ``--envs`` envs for ``--seconds`` (deterministic policy; the first
``--settle`` seconds left out) and may add to one joint role of every leg the open-loop pattern
``amplitude · cos(Φ_leg + shift)`` (Φ_leg: the leg's gait-clock phase from the observation, so
the pattern is locked to the trot). Reads the base velocity from the simulator state
(``envs.command_response.base_velocity_from_states``), the mean per-step cost of the ten
env-measured constraints and the three reward terms. Writes ``action_patterns.csv`` and
``action_patterns.md`` in ``--out``.

``--noise`` measures instead what exploration noise on one joint role costs: the stochastic policy
with its std set to 0.1 on every joint but ``--noise-role``, which gets each std of ``--noise``,
on training commands (drawn as in training), ``--envs`` × 8 envs; writes ``action_noise_<role>.csv`` /
``action_noise_<role>.md`` (constraint costs, reward terms, tracking-error parts).

Usage:
    python benchmarks/action_patterns.py benchmarks/results/teacher_default/ts05_small_seed0
    python benchmarks/action_patterns.py benchmarks/results/teacher_default/ts05_small_seed0 --noise 0.1 0.2 0.3 0.5
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp  # noqa: E402

from envs.command_response import base_velocity_from_states  # noqa: E402
from envs.constraints import ENV_CONSTRAINTS  # noqa: E402
from envs.rewards import BUILTIN_REWARDS  # noqa: E402

ROLES = {"abduction": 0, "hip": 1, "knee": 2}
#: (name, command, joint role, amplitude in action units, phase shift in rad)
CASES = [
    ("stand", (0, 0, 0), "abduction", 0.0, 0.0),
    *[(f"v_x {v:g}", (v, 0, 0), "abduction", 0.0, 0.0) for v in (0.25, 0.5, 1.0, 1.5, 2.0)],
    *[(f"v_y {v:g}", (0, v, 0), "abduction", 0.0, 0.0) for v in (0.5, 1.0, 2.0)],
    ("ω_z 1", (0, 0, 1), "abduction", 0.0, 0.0),
    *[(f"v_y 0.5 + abduction {a:+g} cos", (0, 0.5, 0), "abduction", a, 0.0) for a in (0.5, -0.5, 1.0, -1.0)],
    *[(f"v_y 0.5 + abduction {a:+g} sin", (0, 0.5, 0), "abduction", a, np.pi / 2) for a in (1.0, -1.0)],
]  # fmt: skip
REWARDS = BUILTIN_REWARDS


def run_cases(run_dir: Path, n: int, seconds: float, settle: float) -> list[dict]:
    from legged.runs import load_run
    from legged.teacher import make_env

    _, tcfg, actor, _, _ = load_run(run_dir)
    env = make_env(tcfg, n * len(CASES), tcfg.seed + 1000)
    core = env.base_env.core
    held = tuple(tuple(map(float, c[1])) for c in CASES for _ in range(n))
    core.cfg = replace(core.cfg, held_commands=held, episode_length_s=2 * seconds)
    steps, first = int(seconds / core.cfg.policy_dt), int(settle / core.cfg.policy_dt)

    def per_env(values, dtype):  # one value per case → one per env
        return torch.tensor([v for v in values for _ in range(n)], dtype=dtype)

    role = per_env([ROLES[c[2]] for c in CASES], torch.long)
    amp = per_env([c[3] for c in CASES], torch.float32)
    shift = per_env([c[4] for c in CASES], torch.float32)
    nl, N = core.nl, n * len(CASES)
    vel, cost, rew = np.zeros((steps, N, 3)), np.zeros((steps, N, 10)), np.zeros((steps, N, 3))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for t in range(steps):
            td = actor(td)
            o = td["observation"]
            phase = torch.atan2(o[..., -nl:], o[..., -2 * nl : -nl])  # (cos Φ, sin Φ) blocks
            a = td["action"].clone().reshape(N, nl, -1)
            a[torch.arange(N), :, role] += amp[:, None] * torch.cos(phase + shift[:, None])
            td["action"] = a.reshape(td["action"].shape)
            td = env.step(td)
            vel[t] = base_velocity_from_states(core.model, core.state)
            cost[t] = td["next", "cost"].numpy()
            rew[t] = np.stack(
                [td["next", "reward_terms", k].reshape(-1).numpy() for k in REWARDS], -1
            )
            td = env.maybe_reset(step_mdp(td))
    v, c, r = (x[first:].mean(0) for x in (vel, cost, rew))
    rows = []
    for i, (name, cmd, role_name, a, _) in enumerate(CASES):
        sl = slice(i * n, (i + 1) * n)
        row = {"case": name, "cmd": str(tuple(cmd)), "pattern": f"{role_name} {a:+g}" if a else ""}
        row.update({k: float(x) for k, x in zip(("v_x", "v_y", "w_z"), v[sl].mean(0))})
        row.update({f"reward/{k}": float(x) for k, x in zip(REWARDS, r[sl].mean(0))})
        row.update({f"cost/{k}": float(x) for k, x in zip(ENV_CONSTRAINTS, c[sl].mean(0))})
        rows.append(row)
    return rows


def noise_by_role(
    run_dir: Path, n: int, seconds: float, role: str, stds: list[float]
) -> list[dict]:
    """Per-step means of costs, reward terms and tracking-error parts under action noise."""
    import math

    from legged.runs import load_run
    from legged.teacher import make_env

    _, tcfg, actor, _, _ = load_run(run_dir)
    rows = []
    for std in stds:
        env = make_env(tcfg, 8 * n, tcfg.seed + 1000)
        core = env.base_env.core
        torch.manual_seed(tcfg.seed + 1000)  # the action noise: the same draws on every run
        with torch.no_grad():
            log_std = actor.net.head.std_parameter
            log_std.fill_(math.log(0.1))
            log_std.view(core.nl, -1)[:, ROLES[role]] = math.log(std)
        steps = int(seconds / core.cfg.policy_dt)
        cost, rew, err = np.zeros(10), np.zeros(3), np.zeros(3)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = env.reset()
            for _ in range(steps):
                nxt = env.step(actor(td))["next"]
                cost += nxt["cost"].mean(0).numpy()
                rew += [float(nxt["reward_terms", k].mean()) for k in REWARDS]
                c, v = nxt["signals", "command"], nxt["signals", "base_lin_vel"]
                w = nxt["signals", "base_ang_vel"]
                err += [
                    float(((c[:, i] - x[:, i]) ** 2).mean()) for i, x in ((0, v), (1, v), (2, w))
                ]
                td = env.maybe_reset(step_mdp(td.set("next", nxt)))
        row = {"role": role, "std": std, "other_std": 0.1}
        row.update({f"cost/{k}": float(x) for k, x in zip(ENV_CONSTRAINTS, cost / steps)})
        row.update({f"reward/{k}": float(x) for k, x in zip(REWARDS, rew / steps)})
        row.update({f"error/{k}": float(x) for k, x in zip(("vx", "vy", "wz"), err / steps)})
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path, help="a teacher run folder")
    p.add_argument("--envs", type=int, default=8)
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--settle", type=float, default=2.0)
    p.add_argument("--out", type=Path, default=None, help="default: RUN_DIR/evaluation")
    p.add_argument(
        "--noise",
        type=float,
        nargs="*",
        default=None,
        help="action stds of --noise-role to measure (instead of the patterns)",
    )
    p.add_argument("--noise-role", choices=sorted(ROLES), default="abduction")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.noise:
        write_noise(args)
        return
    rows = run_cases(args.run_dir, args.envs, args.seconds, args.settle)
    out = args.out or args.run_dir / "evaluation"
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "action_patterns.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    short = _SHORT
    head = ["case", "v_x", "v_y", "ω_z", "r tracking", "r torque", *short.values()]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["case"], *(f"{r[k]:+.2f}" for k in ("v_x", "v_y", "w_z")),
                 f"{r['reward/tracking']:.2f}", f"{r['reward/torque']:.2f}",
                 *(f"{r['cost/' + k]:.3f}" for k in short)]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (out / "action_patterns.md").write_text(
        f"# Held commands and phase-locked patterns on `{args.run_dir}`\n\n"
        f"{args.envs} envs × {args.seconds:g} s per case, first {args.settle:g} s left out; "
        "per-step means. Command: `python benchmarks/action_patterns.py "
        f"{args.run_dir}`.\n\n{text}"
    )
    print(text)


_SHORT = {"joint_position": "jp", "joint_velocity": "jv", "joint_torque": "jt",
          "body_contact": "bc", "com_frame": "com", "gait_pattern": "gp",
          "orthogonal_velocity": "ov", "contact_velocity": "cv", "foot_clearance": "fc",
          "foot_height": "fh"}  # fmt: skip


def write_noise(args) -> None:
    rows = noise_by_role(args.run_dir, args.envs, args.seconds, args.noise_role, args.noise)
    out = args.out or args.run_dir / "evaluation"
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"action_noise_{args.noise_role}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    head = [f"{args.noise_role} std", "other joints", *_SHORT.values(), "r tracking", "r torque",
            "error v_x / v_y / ω_z"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"{r['std']:g}", "0.1", *(f"{r['cost/' + k]:.3f}" for k in _SHORT),
                 f"{r['reward/tracking']:.2f}", f"{r['reward/torque']:.2f}",
                 " / ".join(f"{r['error/' + k]:.3f}" for k in ("vx", "vy", "wz"))]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (out / f"action_noise_{args.noise_role}.md").write_text(
        f"# Exploration noise by joint role on `{args.run_dir}`\n\n"
        f"Stochastic policy, {8 * args.envs} envs × {args.seconds:g} s on training commands; "
        "per-step means. Command: `python benchmarks/action_patterns.py "
        f"{args.run_dir} --noise {' '.join(f'{x:g}' for x in args.noise)} --noise-role "
        f"{args.noise_role}`.\n\n{text}"
    )
    print(text)


if __name__ == "__main__":
    main()
