"""Run folders for recipes: typed config → CLI, ``config.json`` with metadata, a metrics table.

* :func:`parse_config` builds an ``argparse`` CLI from a config dataclass (one flag per field,
  its docstring as help), applies a named preset, then the flags given; ``--resume RUN_DIR``
  reloads the run's own ``config.json`` instead.
* :class:`RunFolder` creates ``<output_dir>/<name>_<date>/`` with ``config.json`` (the config,
  the seed, package versions, git commit, command line) or reopens one for a resume.
* :class:`MetricsLog` keeps one row per iteration in ``metrics.csv`` (rewritten atomically, so a
  kill never leaves half a row; columns may appear later, e.g. periodic evaluations), truncates
  it to a checkpoint's iteration on resume, and forwards every scalar to torchrl's loggers
  (``CSVLogger``; ``TensorboardLogger`` too when ``tensorboard`` is installed). Those append, so
  after a resume they repeat the iterations redone since the checkpoint; ``metrics.csv`` is the
  record (truncated to the checkpoint, then continued).

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Cfg:
    ...     lr: float = 1e-3
    ...     '''Learning rate.'''
    ...     preset: str = "default"
    >>> cfg, resume = parse_config(Cfg, {"default": {}, "fast": {"lr": 1e-2}}, ["--preset", "fast"])
    >>> cfg.lr, resume
    (0.01, None)
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import importlib.util
import io
import json
import math
import os
import signal
import sys
import threading
import time
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_cmdp.checkpoint import run_metadata

__all__ = [
    "Budget",
    "GracefulStop",
    "MetricsLog",
    "NonFiniteGuard",
    "OneLineArgumentParser",
    "RunFolder",
    "RunLockedError",
    "check_fields",
    "field_docs",
    "load_config",
    "parse_config",
]


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (``field: T = v`` then ``\"\"\"doc\"\"\"``)."""
    import inspect

    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body
    docs = {}
    for a, b in zip(body, body[1:]):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr)
            and isinstance(getattr(b, "value", None), ast.Constant)
            and isinstance(b.value.value, str)
        ):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs


class OneLineArgumentParser(argparse.ArgumentParser):
    """``argparse`` whose errors are one line (``error: argument --x: …``), without the usage
    block, raised as ``SystemExit`` with that line."""

    def error(self, message: str) -> typing.NoReturn:
        raise SystemExit(f"error: {message}")


def check_fields(config, rules: Mapping[str, tuple[type, Any, str]]) -> None:
    """Raises ``ValueError("<Class>.<field>: <allowed>, got <value>")`` for the first field of
    ``config`` whose value is not of its kind (``bool``, ``int``, ``float`` — finite —, ``str``,
    or a ``tuple``) or fails its predicate. ``rules``: field → ``(kind, predicate | None,
    allowed range in words)``."""
    cls = type(config).__name__
    for name, (kind, ok, allowed) in rules.items():
        v = getattr(config, name)
        if kind is bool:
            typed = isinstance(v, bool)
        elif kind is int:
            typed = isinstance(v, int) and not isinstance(v, bool)
        elif kind is float:
            typed = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        else:
            typed = isinstance(v, kind)
        if not typed or (ok is not None and not ok(v)):
            raise ValueError(f"{cls}.{name}: {allowed}, got {v!r}")


def run_field_rules(config) -> dict[str, tuple[type, Any, str]]:
    """:func:`check_fields` rules of the fields every recipe config shares (those it has): seed,
    budgets, run folder, checkpoints, threads, video."""
    one = (lambda v: v >= 1, "must be an integer ≥ 1")
    rules: dict[str, tuple[type, Any, str]] = {
        "seed": (int, lambda v: 0 <= v < 2**32, "must be an integer in [0, 2**32)"),
        "budget_minutes": (float, lambda v: v >= 0, "must be ≥ 0 (0 = no limit)"),
        "budget_steps": (int, lambda v: v >= 0, "must be an integer ≥ 0 (0 = no limit)"),
        "num_envs": (int, *one),
        "steps_per_iteration": (int, *one),
        "checkpoint_every": (int, *one),
        "update_threads": (int, *one),
        "eval_envs": (int, *one),
        "eval_seconds": (float, lambda v: v > 0, "must be > 0"),
        "video": (bool, None, "must be true or false"),
        "output_dir": (str, bool, "must be a folder name"),
        "run_name": (
            str,
            lambda v: "/" not in v and v not in (".", ".."),
            "must be a folder name without '/'",
        ),
    }
    rules = {k: r for k, r in rules.items() if hasattr(config, k)}
    check_budget = hasattr(config, "budget_minutes") and hasattr(config, "budget_steps")
    if check_budget and config.budget_minutes == 0 and config.budget_steps == 0:
        rules["budget_minutes"] = (float, lambda v: False,
                                   "and budget_steps are both 0; give one of them > 0")  # fmt: skip
    return rules


def _optional(parse):
    """An argparse type for an optional field: ``none`` (any case) → None, else ``parse``."""

    def parse_optional(text: str):
        return None if text.strip().lower() == "none" else parse(text)

    parse_optional.__name__ = getattr(parse, "__name__", "value")  # argparse's error names it
    return parse_optional


def _parse_bool(text: str) -> bool:
    low = text.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected true/false, got {text!r}")


_parse_bool.__name__ = "bool"  # argparse names the type in its error: "invalid bool value"


def _parse_limit(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise ValueError(f"expected NAME=VALUE, got {text!r}")
    return name.strip(), float(value)


def parse_config(
    cls,
    presets: Mapping[str, Mapping[str, Any]],
    argv: Sequence[str] | None = None,
    *,
    description: str | None = None,
):
    """``(config, resume_dir | None)`` from the command line.

    Precedence: dataclass defaults < ``--preset`` < explicit flags. A ``dict[str, float]`` field
    named ``limits`` is set with repeated ``--limit NAME=VALUE``; tuple fields take several values.
    With ``--resume RUN_DIR`` the run's saved config is used and other flags are refused (a
    resumed run must be the same run). A config class with a ``validate()`` method is validated;
    a ``ValueError`` it raises exits with that one line.
    """

    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)

    parser = OneLineArgumentParser(
        description=(description or "").split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--resume", metavar="RUN_DIR", default=None, help="continue a killed run")
    defaults = cls()
    for f in dataclasses.fields(cls):
        hint, flag = hints[f.name], "--" + f.name.replace("_", "-")
        origin = typing.get_origin(hint)
        default = getattr(defaults, f.name)
        text = f"{docs.get(f.name, '')} (default: {default})"
        # argparse %-formats help strings: a literal "%" in a docstring would break --help
        kw: dict[str, Any] = dict(default=argparse.SUPPRESS, help=text.replace("%", "%%"))
        if f.name == "preset":
            kw["choices"] = list(presets)
        if origin is dict:
            parser.add_argument(
                "--limit",
                dest=f.name,
                action="append",
                type=_parse_limit,
                metavar="NAME=VALUE",
                **kw,
            )
            continue
        args = typing.get_args(hint)
        if origin in (typing.Union, types.UnionType) and type(None) in args:
            # ``float | None``: a value, or "none" for None
            inner = next(a for a in args if a is not type(None))
            kw.update(type=_optional(inner), metavar=f"{inner.__name__.upper()}|none")
        elif origin is tuple:
            kw.update(type=args[0], nargs="+")
        elif hint is bool:
            kw.update(type=_parse_bool, metavar="BOOL")
        else:
            kw.update(type=hint)
        parser.add_argument(flag, **kw)
    ns = vars(parser.parse_args(argv))
    resume = ns.pop("resume")
    if resume is not None:
        if ns:
            parser.error(
                f"--resume takes no other flags (got {sorted(ns)}); the run keeps its config."
            )
        return load_config(cls, resume), Path(resume)
    preset = ns.get("preset", defaults.preset if hasattr(defaults, "preset") else "default")
    if preset not in presets:
        parser.error(f"--preset must be one of {sorted(presets)}, got {preset!r}")
    values = {**presets[preset], **ns}
    if "limits" in values and isinstance(values["limits"], list):
        values["limits"] = dict(values["limits"])
    for k, v in list(values.items()):
        if typing.get_origin(hints[k]) is tuple:
            values[k] = tuple(v)
    config = dataclasses.replace(defaults, **values)
    if hasattr(config, "validate"):  # one line naming the field, no traceback
        try:
            config.validate()
        except ValueError as err:
            raise SystemExit(f"error: {err}") from None
    return config, None


def load_config(cls, run_dir: str | Path) -> Any:
    """The ``cls`` config saved in ``run_dir/config.json`` (JSON lists back to tuples).

    A field the run's config lacks (added after the run was made) takes the value in
    ``cls.LEGACY_DEFAULTS`` when the class names one — the value that reproduces how older runs
    behaved — else the current default; keys the class no longer has are ignored.
    """
    hints = typing.get_type_hints(cls)
    saved = json.loads((Path(run_dir) / "config.json").read_text())["config"]
    known = {f.name for f in dataclasses.fields(cls)}
    values = {k: v for k, v in getattr(cls, "LEGACY_DEFAULTS", {}).items() if k not in saved}
    for k, v in saved.items():
        if k in known:
            values[k] = tuple(v) if typing.get_origin(hints[k]) is tuple else v
    return cls(**values)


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
