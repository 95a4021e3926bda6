"""Report card of a locomotion run: constraint-satisfaction table, metrics, plots, video.

:func:`write_report` turns a run's ``metrics.csv`` and a final deterministic evaluation
(:func:`envs.evaluation.evaluate_policy`) into ``report.md`` and ``plots/*.png``:

* ``plots/learning_curves.png`` — reward and tracking error against wall time (training batches
  and periodic deterministic evaluations);
* ``plots/constraints.png`` — one panel per constraint, its cost against its limit line;
* ``plots/reward_terms.png`` — the three reward terms.

:func:`constraint_line` is the one-line "cost/limit ✓" summary the recipes print per iteration.
"""

from __future__ import annotations

import math
import resource
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from envs.video import render_probe_montage, render_video
from torchrl_cmdp import ConstraintSet

__all__ = ["constraint_line", "plot_run", "render_video", "write_report"]

_SHORT = {
    "joint_position": "jp",
    "joint_velocity": "jv",
    "joint_torque": "jt",
    "body_contact": "bc",
    "com_frame": "com",
    "gait_pattern": "gp",
    "orthogonal_velocity": "ov",
    "contact_velocity": "cv",
    "foot_clearance": "fc",
    "foot_height": "fh",
    "symmetry": "sym",
}


def constraint_line(
    constraints: ConstraintSet,
    costs: Sequence[float] | None,
    *,
    header: bool = False,
) -> str:
    """``jp 0.010✓ jv …`` — each constraint's cost (in the set's order) against its limit — or
    the limits when ``header``."""
    parts = []
    for i, c in enumerate(constraints):
        short = _SHORT.get(c.name, c.name[:4])
        if header:
            parts.append(f"{short}≤{c.limit:g}")
        else:
            parts.append(f"{short} {costs[i]:.3f}{'✓' if costs[i] <= c.limit else '✗'}")
    return ("limits: " if header else "") + "  ".join(parts)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(
    rows: Sequence[Mapping[str, float]],
    constraints: ConstraintSet,
    plots: Path,
):
    """Writes the three PNGs from metrics rows; returns their paths."""
    plt = _plt()
    plots.mkdir(parents=True, exist_ok=True)

    def series(key):
        pts = [(r["wall_s"] / 60, r[key]) for r in rows if key in r and math.isfinite(r[key])]
        return ([p[0] for p in pts], [p[1] for p in pts]) if pts else ([], [])

    paths = []
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(*series("reward"), label="training batch")
    ax[0].plot(*series("eval/reward"), "o-", label="deterministic eval")
    ax[0].set(xlabel="wall time (min)", ylabel="reward per step", title="reward")
    ax[1].plot(*series("tracking_error"), label="training batch")
    ax[1].plot(*series("eval/tracking_error"), "o-", label="deterministic eval")
    for k, c in zip(("vx", "vy", "wz"), ("C2", "C3", "C4")):  # a mean can hide a missing axis
        ax[1].plot(
            *series(f"eval/tracking_error/{k}"), ".--", color=c, lw=0.8, label=f"eval {k} part"
        )
    ax[1].axhline(0.74, color="grey", ls=":", label="standing still")
    ax[1].set(xlabel="wall time (min)", ylabel="‖Δv_xy‖² + Δω_z²", title="tracking error")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    paths.append(plots / "learning_curves.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    names, limits = constraints.names, [c.limit for c in constraints]
    cols = 4
    nrow = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(3.2 * cols, 2.4 * nrow), squeeze=False)
    for i, (n, lim) in enumerate(zip(names, limits)):
        a = axes[i // cols][i % cols]
        a.plot(*series(f"cost/{n}"), lw=1, label="train")
        a.plot(*series(f"eval/cost/{n}"), "o", ms=3, label="eval")
        a.axhline(lim, color="r", ls="--", lw=1, label="limit")
        a.set_title(n, fontsize=9)
        a.tick_params(labelsize=7)
        a.grid(alpha=0.3)
    for j in range(len(names), nrow * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].legend(fontsize=7)
    fig.supxlabel("wall time (min)", fontsize=9)
    fig.tight_layout()
    paths.append(plots / "constraints.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    def save(fig, ax, name: str) -> Path:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(plots / name, dpi=110)
        plt.close(fig)
        return plots / name

    curriculum = sorted(
        {k for r in rows for k in r if k.startswith("curriculum/") and k != "curriculum/mean_stage"}
    )
    if curriculum:
        fig, ax = plt.subplots(figsize=(6, 3.4))
        for k in curriculum:
            ax.step(*series(k), where="post", label=k.split("/", 1)[1])
        ax.plot(*series("curriculum/mean_stage"), "k:", lw=1, label="mean stage played")
        ax.set(xlabel="wall time (min)", ylabel="stage cap N_max", title="terrain curriculum")
        paths.append(save(fig, ax, "curriculum.png"))

    fig, ax = plt.subplots(figsize=(5, 3.4))
    terms = dict.fromkeys(k.split("/", 1)[1] for r in rows for k in r if k.startswith("reward/"))
    for k in terms:  # the built-in three and any registered term the run had
        ax.plot(*series(f"reward/{k}"), label=k)
    ax.set(xlabel="wall time (min)", ylabel="reward term per step", title="reward terms")
    paths.append(save(fig, ax, "reward_terms.png"))
    return paths


def peak_memory_gib() -> float:
    """Peak resident memory of this process and its finished children (GiB)."""
    kib = (
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        + resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    )
    return kib / 2**20


def write_report(
    run,
    cfg,
    constraints: ConstraintSet,
    final: Mapping[str, float],
    metrics,
    *,
    actor=None,
    env_config=None,
    title: str = "Teacher",
    video_seconds: float = 6.0,
    command_response: Sequence[Mapping[str, float]] | None = None,
    probe_seconds: tuple[float, float] = (8.0, 2.0),
) -> Path:
    """``report.md`` + plots for a run folder; returns the report's path.

    ``command_response``: the rows of :func:`envs.command_response.command_response` (held
    for ``probe_seconds = (seconds, settle)``), written as a table and ``plots/command_response.png``.
    """
    rows = metrics.rows
    last = metrics.last
    plot_paths = plot_run(rows, constraints, run.plots)
    probe_lines: list[str] = []
    if command_response:
        from envs.command_response import (
            command_response_table,
            plot_command_response,
            probes_within_tolerance,
        )

        plot_paths.append(
            plot_command_response(command_response, run.plots / "command_response.png")
        )
        secs, settle = probe_seconds
        probe_lines = [
            "## Command response (held commands, from the simulator state)",
            "",
            f"Each probe command held {secs:g} s in {int(command_response[0]['envs'])} envs "
            f"(deterministic policy, no resampling); body-frame velocity of the floating base "
            f"averaged after {settle:g} s. **{probes_within_tolerance(command_response)} / "
            f"{len(command_response)} probes followed** on every axis.",
            "",
            *command_response_table(command_response),
            "",
        ]
    lines = [
        f"# {title} report — `{getattr(run, 'name', run.path.name)}`",
        "",
        f"Algorithm **{cfg.algorithm}**, robot **{cfg.robot}**, seed {cfg.seed}; "
        f"{int(last.get('env_steps', 0)):,} env steps in {last.get('wall_s', 0) / 60:.1f} min of training "
        f"({last.get('env_steps', 0) / max(last.get('wall_s', 1e-9), 1e-9):.0f} steps/s overall), "
        f"{int(last.get('iteration', 0))} iterations. Peak memory {peak_memory_gib():.2f} GiB. "
        f"Written {time.strftime('%Y-%m-%d %H:%M')}.",
        "",
        f"## Constraint satisfaction (deterministic evaluation: {cfg.eval_envs} envs × {cfg.eval_seconds:g} s)",
        "",
        "| constraint | type | limit | evaluation | last training batch | satisfied |",
        "|---|---|---|---|---|---|",
    ]
    n_ok = 0
    for c in constraints:
        name, kind, lim, unit = c.name, c.kind, c.limit, getattr(c, "unit", "") or ""
        ev = final.get(f"cost/{name}", float("nan"))
        tr = last.get(f"cost/{name}", float("nan"))
        ok = ev <= lim
        n_ok += ok
        lines.append(
            f"| {name} | {kind} | {lim:g} {unit} | {ev:.4f} | {tr:.4f} | {'✓' if ok else '✗'} |"
        )
    terrain_rows = (
        [f"| terrain: mean stage of the evaluation's tiles | {final['terrain_mean_stage']:.2f} |"]
        if "terrain_mean_stage" in final
        else []
    )
    lines += [
        "",
        f"**{n_ok} / {len(constraints)} constraints satisfied** in evaluation.",
        "",
        "## Task metrics (evaluation)",
        "",
        "| metric | value |",
        "|---|---|",
        f"| tracking error E[‖cmd_vxy − v_xy‖² + (cmd_ωz − ω_z)²] | {final['tracking_error']:.4f} (standing still ≈ 0.74) |",
        "| its parts (cmd_vx − v_x)², (cmd_vy − v_y)², (cmd_ωz − ω_z)² | "
        + " / ".join(
            f"{final.get(f'tracking_error/{k}', float('nan')):.4f}" for k in ("vx", "vy", "wz")
        )
        + " (standing still ≈ 0.33 / 0.08 / 0.33) |",
        f"| reward per step | {final['reward']:.4f} |",
        f"| reward terms: tracking / torque / smoothness | {final['reward/tracking']:.4f} / {final['reward/torque']:.4f} / {final['reward/smoothness']:.4f} |",
        f"| torque E‖τ‖² (N²m²) | {final['torque_sq']:.2f} |",
        f"| smoothness E[‖Δq_des‖² + ‖Δ²q_des‖²] (rad²) | {final['smoothness']:.5f} |",
        f"| traversability (progress along the command, 0..1) | {final['traversability']:.3f} |",
        *terrain_rows,
        f"| falls per env-minute | {final['falls_per_env_minute']:.3f} |",
        f"| simulation blow-ups (reset) | {int(final.get('instabilities', 0))} |",
        "",
        *probe_lines,
        "## Plots",
        "",
        *[f"![{p.stem}](plots/{p.name})" for p in plot_paths],
        "",
    ]
    if actor is not None:
        note = render_video(actor, env_config, run.path / "video.mp4", seconds=video_seconds,
                            constraints=constraints)  # fmt: skip
        montage = render_probe_montage(actor, env_config, run.path / "probe_montage.mp4",
                                       constraints=constraints)  # fmt: skip
        if (run.path / "probe_montage.png").is_file() and montage.startswith("probe montage"):
            montage += "\n\n![probe montage](probe_montage.png)"
        note = f"{note}\n\n{montage}"
    else:
        note = "no video: disabled for this run (`--video false`)."
    legend = ("Green arrow: the commanded planar velocity (and yaw rate, at the nose); blue: the "
              "measured one; the caption names each constraint, red while it is touched.")  # fmt: skip
    lines += ["## Video", "", note, "", legend if actor is not None else "", ""]
    path = run.path / "report.md"
    path.write_text("\n".join(lines))
    return path
