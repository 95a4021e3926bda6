"""The paper's robot table: every built-in robot of the paper trained by one recipe.

Protocol: each robot is ``recipes/ipo_teacher.py --robot NAME --seed 0`` with the teacher's
defaults and a wall-clock budget (45 min; the humanoid 90 min). Nothing else changes per robot
but the paper's per-robot values (``envs.ROBOT_DEFAULTS``: k̂_τ and three limits). Runs go one
at a time into ``benchmarks/results/robot_table/runs/<robot>/``; a finished run is reused (after
checking that its saved config is this protocol's in every field) and a killed one resumed
(run the same command again). ``--smoke`` writes to ``benchmarks/results/robot_table_smoke/``.

The table (``robot_table.md``, the paper's layout): one row per robot, one column per
constraint with the evaluated cost (its limit in brackets where it differs from the default),
then the goal's parts: all constraints satisfied, a trot / walk (gait cost under its limit),
the held-command probes followed within tolerances scaled to the robot's size
(``envs.command_response.size_scaled_tolerance``: the velocity tolerances × √(h / h_Go1), h the
nominal base height; yaw rate unscaled: a looser bar for a bigger robot, so the count under
the unscaled tolerance is shown beside it), the tracking error, traversability and RMS joint
torque per kg; below it a picture row (one frame per robot holding 1 m/s forward).

    python benchmarks/robot_table.py                  # 7 runs, ≈ 6 h here; rerun to resume
    python benchmarks/robot_table.py --smoke          # atlas only, the recipe's smoke preset (≈ 1 min)
    python benchmarks/robot_table.py --report-only    # the table from finished runs
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (  # noqa: E402
    markdown_table,
    results_dir,
    save_plot,
    subplots,
    write_csv,
    write_markdown,  # noqa: E402
)

import envs  # noqa: E402
from envs.command_response import (  # noqa: E402
    PROBE_TOLERANCE,
    probe_follows,
    size_scaled_tolerance,
)
from legged.teacher import PRESETS, TeacherConfig, make_constraints  # noqa: E402
from torchrl_cmdp.training.configs import config_flags, load_config, parse_config  # noqa: E402
from torchrl_cmdp.training.runs import MetricsLog, finish_run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ipo_teacher.py"
#: the paper's table order, with each robot's training budget (min)
BUDGETS = {"raibo": 45, "hound": 45, "go1": 45, "mini_cheetah": 45, "anymal_b": 45,
           "anymal_c": 45, "atlas": 90}  # fmt: skip
SHORT = {"joint_position": "c_jp", "joint_velocity": "c_jv", "joint_torque": "c_jt",
         "body_contact": "c_bc", "com_frame": "c_com", "gait_pattern": "c_gp",
         "orthogonal_velocity": "c_ov", "contact_velocity": "c_cv", "foot_clearance": "c_fc",
         "foot_height": "c_fh", "symmetry": "c_sym"}  # fmt: skip


def flags(robot: str, smoke: bool) -> list[str]:
    if smoke:
        return ["--robot", robot, "--seed", "0", "--preset", "smoke", "--video", "false"]
    return ["--robot", robot, "--seed", "0", "--budget-minutes", str(BUDGETS[robot])]


#: fields that name where a run lives, not how it trains
_NOT_PROTOCOL = ("output_dir", "run_name")


def check_protocol(folder: Path, robot: str, smoke: bool) -> None:
    """Refuses a run folder whose saved config differs from this protocol's in any field but
    where it lives (robot, seed, preset, budget, but also a ``--limit``, ``--k-torque`` or an
    ``--init-from`` given by hand): a smoke run or a hand-made run is never counted as a row."""
    if not (folder / "config.json").is_file():
        return
    got = load_config(TeacherConfig, folder)
    want, _ = parse_config(TeacherConfig, PRESETS, flags(robot, smoke))

    def value(cfg, name: str, owner: str | None):
        return getattr(getattr(cfg, owner) if owner else cfg, name)

    diff = {
        name: (value(got, name, owner), value(want, name, owner))
        for name, (owner, _, _) in config_flags(TeacherConfig).items()
        if name not in _NOT_PROTOCOL and value(got, name, owner) != value(want, name, owner)
    }
    if diff:
        shown = ", ".join(f"{k} {g!r} (protocol: {w!r})" for k, (g, w) in sorted(diff.items()))
        raise SystemExit(f"{folder}: started with {shown}, not this table's protocol; move it "
                         "away and run again")  # fmt: skip


def robot_figures(folder: Path) -> dict:
    """A finished run's row: constraint costs and limits, the goal's parts and the figures."""
    cfg = load_config(TeacherConfig, folder)
    ev = json.loads((folder / "eval.json").read_text())
    constraints = make_constraints(cfg)
    need = ["tracking_error", "traversability", "torque_sq", "falls_per_env_minute"]
    need += [f"cost/{c.name}" for c in constraints]
    missing = [k for k in need if k not in ev]
    if missing:
        raise ValueError(f"{folder}/eval.json: no {missing}; rerun its evaluation "
                         "(python recipes/evaluate.py FOLDER)")  # fmt: skip
    probes = json.loads((folder / "command_response.json").read_text())
    rows = MetricsLog(folder / "metrics.csv", torchrl_loggers=False).rows
    if not rows:
        raise ValueError(f"{folder}/metrics.csv: no rows; the run's log is missing")
    spec = envs.get_robot(cfg.robot)
    mass = float(envs.build_model(spec).body_mass.sum())
    tol = size_scaled_tolerance(spec.nominal_base_height,
                                envs.get_robot("go1").nominal_base_height)  # fmt: skip
    out: dict = {"robot": cfg.robot, "mass_kg": mass}
    satisfied = 0
    for c in constraints:
        cost = ev[f"cost/{c.name}"]
        out[f"cost/{c.name}"], out[f"limit/{c.name}"] = cost, c.limit
        satisfied += int(cost <= c.limit)
    out["satisfied"] = satisfied
    out["constraints"] = len(constraints)
    out["gait_ok"] = out["cost/gait_pattern"] <= out["limit/gait_pattern"]
    out["tolerance"] = tol
    out["probes_followed"] = sum(probe_follows(p, tol) for p in probes)
    out["probes_followed_unscaled"] = sum(probe_follows(p, PROBE_TOLERANCE) for p in probes)
    out["probes"] = len(probes)
    for axis in ("v_x", "v_y", "w_z"):  # NaN (every env of a probe fell) propagates
        out[f"probe_max_err/{axis}"] = float(np.max([p[f"err_{axis}"] for p in probes]))
    out["tracking_error"] = ev["tracking_error"]
    out["traversability"] = ev["traversability"]
    out["falls_per_env_minute"] = ev["falls_per_env_minute"]
    # torque_sq is Σ_j τ_j² per step: RMS over joints, per kg of robot
    out["rms_torque_per_kg"] = math.sqrt(ev["torque_sq"] / spec.n_joints) / mass
    out["env_steps"] = rows[-1]["env_steps"]
    out["wall_min"] = rows[-1]["wall_s"] / 60
    out["goal"] = (satisfied == out["constraints"] and out["gait_ok"] and out["probes"] > 0
                   and out["probes_followed"] == out["probes"])  # fmt: skip
    return out


def progress(folder: Path, robot: str) -> str:
    """Where an unfinished run stands: "not started" or "in progress: X of Y min, N M steps"."""
    rows = []
    if (folder / "metrics.csv").is_file():
        rows = MetricsLog(folder / "metrics.csv", torchrl_loggers=False).rows
    if not rows:
        return "not started"
    last = rows[-1]
    return (f"in progress: {last['wall_s'] / 60:.0f} of {BUDGETS[robot]} min, "
            f"{last['env_steps'] / 1e6:.1f} M steps")  # fmt: skip


def picture(folder: Path, png: Path) -> str:
    """One frame of the run's policy holding 1 m/s forward (cached until the run changes)."""
    if png.is_file() and png.stat().st_mtime >= (folder / "eval.json").stat().st_mtime:
        return f"![{folder.name}]({png.parent.name}/{png.name})"
    from envs.video import render_still
    from legged.runs import load_run

    _, tcfg, actor, _, _ = load_run(folder)
    note = render_still(actor, tcfg.env_config(1, 0), png)
    return f"![{folder.name}]({png.parent.name}/{png.name})" if png.is_file() else note


def _shown(folder: Path) -> str:
    try:
        return str(folder.resolve().relative_to(ROOT))
    except ValueError:
        return folder.name


def report(out: Path, folders: dict[str, Path], pictures: bool = True) -> Path:
    done = {r: f for r, f in folders.items() if (f / "eval.json").is_file()}
    figs = [robot_figures(f) for f in done.values()]
    write_csv([{k: v for k, v in f.items() if k != "tolerance"} for f in figs] or [{"robot": ""}],
              f"{out.name}/robot_table")  # fmt: skip
    default = {c.name: c.limit for c in envs.paper_constraints("raibo")}
    by_robot = {f["robot"]: f for f in figs}
    table = []
    for robot, folder in folders.items():  # the paper's order; an unfinished run says so
        if robot not in by_robot:
            table.append({"robot": robot, "budget": progress(folder, robot), "goal": "—"})
            continue
        f = by_robot[robot]
        row = {"robot": f["robot"], "mass (kg)": round(f["mass_kg"], 1)}
        for name, short in SHORT.items():
            lim = f[f"limit/{name}"]
            mark = "" if f[f"cost/{name}"] <= lim else " ✗"
            extra = f" [{lim:g}]" if lim != default[name] else ""
            row[short] = f"{f[f'cost/{name}']:.3f}{extra}{mark}"
        tol = " / ".join(f"{t:.3f}" for t in f["tolerance"])
        row.update({
            "satisfied": f"{f['satisfied']}/{f['constraints']}",
            "trot / walk": f["gait_ok"],
            "probes followed (tolerance)": f"{f['probes_followed']}/{f['probes']} ({tol})",
            "unscaled": f"{f['probes_followed_unscaled']}/{f['probes']}",
            "tracking error": f["tracking_error"], "traversability": f["traversability"],
            "RMS τ per kg (N·m/kg)": f["rms_torque_per_kg"],
            "budget": f"{f['wall_min']:.0f} min, {f['env_steps'] / 1e6:.1f} M steps",
            "goal": f["goal"],
        })  # fmt: skip
        table.append(row)
    pics = ""
    if pictures and done:
        (out / "frames").mkdir(exist_ok=True)
        cells = {r: picture(f, out / "frames" / f"{r}.png") for r, f in done.items()}
        pics = markdown_table([cells])
    limits = ", ".join(f"{SHORT[n]} {v:g}" for n, v in default.items())
    notes = "\n\n".join([
        f"Default limits: {limits}; a robot's own limit is in brackets; ✗: over its limit. "
        "Goal per robot: every constraint satisfied, gait cost under its limit, every held "
        "probe followed within the size-scaled tolerance (v_x / v_y / ω_z) with no fall.",
        "## Pictures (each robot holding 1 m/s forward, 3 s in)", pics or "(none yet)",
        f"Runs: {', '.join(f'{r}: `{_shown(f)}`' for r, f in done.items()) or 'none finished'} "
        f"({len(done)} of {len(folders)} finished).",
    ])  # fmt: skip
    finished = next((row for row in table if "mass (kg)" in row), None)
    path = write_markdown(table, f"{out.name}/robot_table",
                          "The paper's robot table: one recipe, one set of constraints",
                          notes=notes, columns=list(finished or ("robot", "budget", "goal")))  # fmt: skip
    fig, ax = subplots(1, 2, figsize=(10, 3.6))
    names = [f["robot"] for f in figs]
    ax[0].bar(names, [f["tracking_error"] for f in figs], color="C0")
    ax[0].set(ylabel="tracking error (evaluation)")
    ax[1].bar(names, [f["probes_followed"] / max(f["probes"], 1) for f in figs], color="C2")
    ax[1].set(ylabel="share of held probes followed", ylim=(0, 1))
    for a in ax:
        a.tick_params(axis="x", rotation=30)
    save_plot(fig, f"{out.name}/robot_table")
    return path


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--robots", nargs="+", default=list(BUDGETS), choices=list(BUDGETS))
    p.add_argument("--smoke", action="store_true", help="atlas only, the recipe's smoke preset")
    p.add_argument("--report-only", action="store_true", help="the table from finished runs")
    p.add_argument("--no-pictures", action="store_true", help="leave out the picture row")
    args = p.parse_args(argv)
    robots = ["atlas"] if args.smoke else args.robots
    out = results_dir() / ("robot_table_smoke" if args.smoke else "robot_table")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    # the table holds every robot of the protocol that has finished, not only those trained now
    folders = {r: out / "runs" / r for r in (robots if args.smoke else BUDGETS)}
    for r in folders:
        check_protocol(folders[r], r, args.smoke)
    if not args.report_only:
        for r in robots:
            trained = finish_run(RECIPE, folders[r], flags(r, args.smoke), out / f"{r}.log")
            print(f"{r}: {'trained' if trained else 'reused'}", flush=True)
            report(out, folders, pictures=not args.no_pictures)  # partial results as they come
    path = report(out, folders, pictures=not args.no_pictures)
    print(path.read_text())
    return path


if __name__ == "__main__":
    main()
