"""Shared helpers for the scripts in ``benchmarks/``: result files and machine info.

Every benchmark writes three files named after it into :func:`results_dir`
(``benchmarks/results/``, or ``$BENCH_RESULTS_DIR`` when that is set)::

    <name>.csv   one row per measurement          (write_csv)
    <name>.md    table + notes + command + machine (write_markdown)
    <name>.png   a matplotlib figure (Agg backend) (subplots + save_plot)

API (kept small on purpose):

* ``results_dir() -> Path`` — the output folder, created if needed.
* ``machine_info() -> dict`` — torch/torchrl/tensordict/python versions, torch threads, CPU
  count, load average (other processes skew timings), platform, UTC date and
  ``git rev-parse HEAD`` (``"unknown"`` outside a git checkout).
* ``command_line() -> str`` — the exact command that is running (``python benchmarks/x.py ...``).
* ``markdown_table(rows, columns=None) -> str`` — a GitHub markdown table of ``rows``.
* ``write_csv(rows, name) -> Path`` — ``rows`` (a list of dicts) as ``<name>.csv``.
* ``write_markdown(rows, name, title, notes="", columns=None) -> Path`` — ``<name>.md``: the
  title, the table, the notes (markdown), the exact command and the machine info.
* ``subplots(*args, **kwargs) -> (fig, axes)`` — ``matplotlib.pyplot.subplots`` on Agg.
* ``save_plot(fig, name) -> Path`` — ``<name>.png``; closes the figure.

Rows are plain dicts; columns appear in the order of first appearance over all rows (missing
values are left empty). In markdown, floats print with 4 significant digits, booleans as ✓/✗.

Usage from a benchmark script (``benchmarks/`` is on ``sys.path`` when a script in it runs)::

    from _common import machine_info, save_plot, subplots, write_csv, write_markdown
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display; must precede any pyplot import

import matplotlib.pyplot as plt  # noqa: E402

__all__ = [
    "results_dir",
    "machine_info",
    "command_line",
    "markdown_table",
    "write_csv",
    "write_markdown",
    "subplots",
    "save_plot",
]

_BENCH_DIR = Path(__file__).resolve().parent
_REPO_ROOT = _BENCH_DIR.parent


def results_dir() -> Path:
    """``benchmarks/results/`` (or ``$BENCH_RESULTS_DIR``), created if missing."""
    path = Path(os.environ.get("BENCH_RESULTS_DIR", _BENCH_DIR / "results"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=_REPO_ROOT,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _version(module: str) -> str:
    try:
        return __import__(module).__version__
    except Exception:  # not installed, or no __version__
        return "n/a"


def machine_info() -> dict[str, Any]:
    """What a reader needs to compare numbers across machines (call it after set_num_threads)."""
    import torch

    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        affinity = os.cpu_count()
    try:
        load = "{:.2f} / {:.2f} / {:.2f}".format(*os.getloadavg())
    except OSError:  # not available on this platform
        load = "n/a"
    return {
        "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
        "git_commit": _git_commit(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": _version("torchrl"),
        "tensordict": _version("tensordict"),
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "cpu_count": os.cpu_count(),
        "cpus_available": affinity,
        "load_avg_1_5_15min": load,
        "processor": platform.processor() or platform.machine(),
        "platform": platform.platform(),
    }


def command_line() -> str:
    """The running command, e.g. ``python benchmarks/cost_critic.py --iters 3``."""
    script = Path(sys.argv[0])
    with contextlib.suppress(ValueError):  # outside the working directory: keep it as given
        script = script.resolve().relative_to(Path.cwd())
    return shlex.join(["python", str(script), *sys.argv[1:]])


def _columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    return list(dict.fromkeys(k for row in rows for k in row))


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "✓" if value else "✗"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value).replace("|", "\\|").replace("\n", " ")


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Iterable[str] | None = None) -> str:
    """A GitHub markdown table; ``columns`` picks and orders the columns (default: all)."""
    cols = list(columns) if columns is not None else _columns(rows)
    lines = [
        "| " + " | ".join(cols) + " |",
        "|" + "|".join("---" for _ in cols) + "|",
    ]
    lines += ["| " + " | ".join(_fmt(row.get(c)) for c in cols) + " |" for row in rows]
    return "\n".join(lines)


def write_csv(rows: Sequence[Mapping[str, Any]], name: str) -> Path:
    """Writes ``rows`` to ``<results_dir>/<name>.csv`` (full precision) and returns the path."""
    import csv

    path = results_dir() / f"{name}.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=_columns(rows))
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_markdown(
    rows: Sequence[Mapping[str, Any]],
    name: str,
    title: str,
    notes: str = "",
    columns: Iterable[str] | None = None,
) -> Path:
    """Writes ``<results_dir>/<name>.md``: title, table, notes, the exact command, machine info."""
    info = machine_info()
    parts = [f"# {title}", "", markdown_table(rows, columns), ""]
    if notes:
        parts += [notes.strip(), ""]
    parts += ["## Command", "", "```bash", command_line(), "```", ""]
    parts += ["## Machine", "", markdown_table([{"key": k, "value": v} for k, v in info.items()])]
    path = results_dir() / f"{name}.md"
    path.write_text("\n".join(parts) + "\n")
    return path


def subplots(*args, **kwargs):
    """``matplotlib.pyplot.subplots`` on the Agg backend; returns ``(fig, axes)``."""
    return plt.subplots(*args, **kwargs)


def save_plot(fig, name: str) -> Path:
    """Saves ``fig`` as ``<results_dir>/<name>.png`` (dpi 120), closes it, returns the path."""
    path = results_dir() / f"{name}.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
