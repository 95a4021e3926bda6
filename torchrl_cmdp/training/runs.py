"""Run folders for recipes: ``config.json`` with metadata, a metrics table, budgets, signals.

* Typed configs ↔ command lines and ``config.json`` are :mod:`torchrl_cmdp.training.configs`'s.
* :class:`RunFolder` creates ``<output_dir>/<name>_<date>/`` with ``config.json`` (the config,
  the seed, package versions, git commit, command line) or reopens one for a resume.
* :class:`MetricsLog` keeps one row per iteration in ``metrics.csv`` (rewritten atomically, so a
  kill never leaves half a row; columns may appear later, e.g. periodic evaluations), truncates
  it to a checkpoint's iteration on resume, and forwards every scalar to torchrl's loggers
  (``CSVLogger``; ``TensorboardLogger`` too when ``tensorboard`` is installed). Those append, so
  after a resume they repeat the iterations redone since the checkpoint; ``metrics.csv`` is the
  record (truncated to the checkpoint, then continued).

Example:
    >>> import tempfile
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Cfg:
    ...     seed: int = 0
    ...     output_dir: str = tempfile.mkdtemp()
    ...     run_name: str = "demo"
    >>> run = RunFolder.open(Cfg(), None, default_name="demo")
    >>> log = MetricsLog(run.path / "metrics.csv", torchrl_loggers=False)
    >>> log.append({"iteration": 1, "env_steps": 512, "reward": -3.5})
    >>> (run.path / "metrics.csv").read_text().splitlines()
    ['iteration,env_steps,reward', '1.0,512.0,-3.5']
    >>> sorted(json.loads((run.path / "config.json").read_text()))[:3]
    ['command', 'config', 'cpu_count']
    >>> run.unlock()
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_cmdp.training.checkpoint import run_metadata

__all__ = [
    "finish_run",
    "Budget",
    "GracefulStop",
    "MetricsLog",
    "NonFiniteGuard",
    "RunFolder",
    "RunLockedError",
]


class Budget:
    """A training budget in wall-clock minutes and/or env steps (0 = no limit; the first reached
    ends training) with its progress bar: steps when a step budget is set (reproducible to the
    bit), else seconds."""

    def __init__(self, minutes: float, steps: int) -> None:
        if minutes <= 0 and steps <= 0:
            raise ValueError("Budget: give 'budget_minutes' > 0 and/or 'budget_steps' > 0.")
        self.minutes, self.steps = float(minutes), int(steps)

    def reached(self, elapsed_s: float, steps: int) -> bool:
        return (self.steps > 0 and steps >= self.steps) or (
            self.minutes > 0 and elapsed_s >= 60 * self.minutes
        )

    def progress_bar(self, elapsed_s: float, steps: int):
        from tqdm import tqdm

        if self.steps > 0:
            return tqdm(
                total=self.steps, initial=steps, unit="step", unit_scale=True, dynamic_ncols=True
            )
        return tqdm(
            total=round(60 * self.minutes), initial=round(elapsed_s), unit="s", dynamic_ncols=True
        )

    def advance(self, bar, elapsed_s: float, steps: int) -> None:
        bar.update((steps if self.steps > 0 else round(elapsed_s)) - bar.n)


class RunFolder:
    """One folder per run: ``config.json``, ``metrics.csv``, ``checkpoints/``, ``plots/``."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.checkpoint = self.path / "checkpoints" / "latest.pt"
        self.plots = self.path / "plots"
        self._lock_fd: int | None = None

    def lock(self) -> None:
        """Takes the folder's writer lock (``.lock``, an ``flock`` the OS drops when the process
        ends, however it ends); raises :class:`RunLockedError` while another process holds it."""
        if self._lock_fd is not None:
            return
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock
            return
        fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunLockedError(
                f"{self.path} is being written by another process (pid {holder}); stop it "
                "first, or give this run another --run-name."
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._lock_fd = fd

    def unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    @classmethod
    def open(cls, config, resume: Path | None, *, default_name: str) -> RunFolder:
        if resume is not None:
            run = cls(resume)
            if not (run.path / "config.json").is_file():
                raise FileNotFoundError(
                    f"--resume {resume}: no config.json there (not a run folder)."
                )
            if not run.checkpoint.is_file():
                raise FileNotFoundError(
                    f"--resume {resume}: no checkpoint at {run.checkpoint} (the run was killed before its "
                    "first checkpoint; start it again)."
                )
            run.lock()
            run.plots.mkdir(exist_ok=True)  # git keeps no empty folder: a committed run lacks it
            return run
        name = getattr(config, "run_name", "") or f"{default_name}_{time.strftime('%Y%m%d-%H%M%S')}"
        run = cls(Path(getattr(config, "output_dir", "runs")) / name)
        if run.checkpoint.exists():
            raise FileExistsError(
                f"{run.path} already holds a run; use --resume {run.path} or another name."
            )
        (run.path / "checkpoints").mkdir(parents=True, exist_ok=True)
        run.lock()
        run.plots.mkdir(exist_ok=True)
        meta = run_metadata()
        meta["seed"] = getattr(config, "seed", None)
        meta["started"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        _atomic_write(
            run.path / "config.json",
            json.dumps({"config": dataclasses.asdict(config), **meta}, indent=2),
        )
        return run

    def record(self, **entries: Any) -> None:
        """Adds top-level ``entries`` to ``config.json`` (atomically), e.g. a continued run's
        ``lineage``."""
        path = self.path / "config.json"
        saved = json.loads(path.read_text())
        saved.update(entries)
        _atomic_write(path, json.dumps(saved, indent=2))


class RunLockedError(FileExistsError):
    """Another process holds the run folder's writer lock."""


class GracefulStop:
    """SIGINT / SIGTERM as a request the training loop polls between iterations.

    The first signal sets :attr:`signum` (the loop then checkpoints, says how to resume and exits
    with ``128 + signum``: 130 for Ctrl-C, 143 for a scheduler's SIGTERM); a second one exits at
    once with that code. Outside the main thread (where handlers cannot be installed) it does
    nothing.

    Example:
        >>> with GracefulStop() as stop:
        ...     while not stop.requested:
        ...         break  # one training iteration per pass
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        return 128 + int(self.signum or 0)

    def exit(self, resume_command: str) -> typing.NoReturn:
        """Says how to resume and exits with :attr:`exit_code` (call after the checkpoint)."""
        name = signal.Signals(self.signum).name if self.signum else "stop"
        print(f"stopped by {name}; the checkpoint is written. Resume: {resume_command}",
              file=sys.stderr, flush=True)  # fmt: skip
        raise SystemExit(self.exit_code)

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise SystemExit(128 + signum)
        self.signum = signum
        print(
            f"\n{signal.Signals(signum).name}: stopping after this iteration and writing a "
            "checkpoint (send it again to exit at once).",
            file=sys.stderr,
            flush=True,
        )

    def install(self) -> GracefulStop:
        """Installs the handlers (the previous ones come back with :meth:`uninstall`)."""
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def uninstall(self) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()

    def __enter__(self) -> GracefulStop:
        return self.install()

    def __exit__(self, *exc) -> None:
        self.uninstall()


class NonFiniteGuard:
    """Rolls an update back when it leaves a non-finite parameter (or loss) behind.

    :meth:`snapshot` copies the ``state_dict`` of every module and optimiser before an update;
    :meth:`check` after it returns ``True`` if all is finite, else restores the copies, counts the
    event and returns ``False``; after ``max_in_a_row`` rolled-back updates in a row it raises
    ``FloatingPointError`` naming what went non-finite (training never continues on NaN).

    Example:
        >>> import torch
        >>> net = torch.nn.Linear(2, 1)
        >>> guard = NonFiniteGuard({"net": net}, max_in_a_row=3)
        >>> guard.snapshot()
        >>> with torch.no_grad():
        ...     _ = net.weight.fill_(float("nan"))
        >>> guard.check(), bool(torch.isfinite(net.weight).all()), guard.total
        (False, True, 1)
    """

    def __init__(self, objects: Mapping[str, Any], *, max_in_a_row: int = 3) -> None:
        if max_in_a_row < 1:
            raise ValueError(f"NonFiniteGuard: max_in_a_row must be ≥ 1, got {max_in_a_row}")
        self.objects = {k: v for k, v in objects.items() if v is not None}
        self.max_in_a_row = max_in_a_row
        self.total = 0
        self.in_a_row = 0
        self.last_reason = ""
        self._saved: dict[str, Any] = {}

    def snapshot(self) -> None:
        import copy

        self._saved = {k: copy.deepcopy(o.state_dict()) for k, o in self.objects.items()}

    def _non_finite(self, losses: Mapping[str, float]) -> list[str]:
        import torch

        bad = [f"loss {k}" for k, v in losses.items() if not math.isfinite(float(v))]
        for k, o in self.objects.items():
            if isinstance(o, torch.nn.Module):
                bad += [
                    f"{k}.{n}" for n, p in o.named_parameters() if not bool(torch.isfinite(p).all())
                ]
        return bad

    def check(self, **losses: float) -> bool:
        bad = self._non_finite(losses)
        if not bad:
            self.in_a_row = 0
            return True
        for k, o in self.objects.items():
            o.load_state_dict(self._saved[k])
        self.total += 1
        self.in_a_row += 1
        self.last_reason = ", ".join(bad[:4]) + (f" (+{len(bad) - 4} more)" if len(bad) > 4 else "")
        if self.in_a_row >= self.max_in_a_row:
            raise FloatingPointError(
                f"{self.in_a_row} updates in a row left non-finite values ({self.last_reason}); "
                "each was rolled back, the run stops here."
            )
        return False


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


class MetricsLog:
    """Rows of scalars → ``metrics.csv`` (+ torchrl loggers), resumable."""

    def __init__(self, path: Path, *, torchrl_loggers: bool = True) -> None:
        self.path = Path(path)
        self.rows: list[dict[str, float]] = []
        if self.path.is_file():
            with open(self.path, newline="") as f:
                self.rows = [
                    {k: float(v) for k, v in r.items() if v not in ("", None)}
                    for r in csv.DictReader(f)
                ]
        self._loggers = []
        if torchrl_loggers:
            from torchrl.record.loggers import CSVLogger

            log_dir = str(self.path.parent / "torchrl_logs")
            self._loggers.append(CSVLogger(exp_name="scalars", log_dir=log_dir))
            if importlib.util.find_spec("tensorboard") is not None:
                from torchrl.record.loggers import TensorboardLogger

                self._loggers.append(TensorboardLogger(exp_name="tb", log_dir=log_dir))

    def truncate(self, iteration: int) -> None:
        """Drops rows after ``iteration`` (written after the checkpoint a resume starts from)."""
        self.rows = [r for r in self.rows if r.get("iteration", 0) <= iteration]
        self._write()

    def append(self, row: Mapping[str, float]) -> None:
        row = {k: float(v) for k, v in row.items() if v is not None}
        self.rows.append(row)
        step = int(row.get("env_steps", len(self.rows)))
        for logger in self._loggers:
            for k, v in row.items():
                if math.isfinite(v):
                    logger.log_scalar(k, v, step=step)
        self._write()

    @property
    def last(self) -> dict[str, float]:
        return self.rows[-1] if self.rows else {}

    def _write(self) -> None:
        cols: list[str] = []
        for r in self.rows:
            cols.extend(k for k in r if k not in cols)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols)
        w.writeheader()
        w.writerows(self.rows)
        _atomic_write(self.path, buf.getvalue())


def finish_run(
    recipe: str | Path, folder: str | Path, flags: Sequence[str], log: str | Path
) -> bool:
    """Brings the run in ``folder`` to its end by running ``recipe`` in a subprocess: nothing
    when it has ended (``eval.json`` is there), ``--resume`` when it has a checkpoint, else (never
    started, or killed before its first checkpoint) a fresh start with ``flags`` plus
    ``--output-dir``/``--run-name`` of ``folder``; output appended to ``log``. Returns whether it
    trained.
    A grid of runs built on this is resumable: run it again and finished runs are reused.

    Raises ``SystemExit`` naming the log when the recipe fails.
    """
    folder = Path(folder)
    if (folder / "eval.json").is_file():
        return False
    if (folder / "checkpoints" / "latest.pt").is_file():
        cmd = [sys.executable, str(recipe), "--resume", str(folder)]
    else:
        shutil.rmtree(folder, ignore_errors=True)
        cmd = [sys.executable, str(recipe), *flags, "--output-dir", str(folder.parent),
               "--run-name", folder.name]  # fmt: skip
    with open(log, "a") as out:  # a resumed run adds to its log, never wipes it
        res = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT)
    if res.returncode != 0:
        raise SystemExit(f"{folder.name}: training failed (exit {res.returncode}); see {log}, "
                         "then run this command again to resume.")  # fmt: skip
    return True
