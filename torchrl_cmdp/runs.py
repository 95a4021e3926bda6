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

import ast
import csv
import dataclasses
import importlib.util
import io
import json
import math
import os
import time
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_cmdp.checkpoint import run_metadata

__all__ = ["Budget", "MetricsLog", "RunFolder", "field_docs", "load_config", "parse_config"]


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
    import argparse

    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    parser = argparse.ArgumentParser(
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
        if origin is tuple:
            args = typing.get_args(hint)
            kw.update(type=args[0], nargs="+")
        elif hint is bool:
            kw.update(type=lambda s: s.lower() in ("1", "true", "yes", "on"), metavar="BOOL")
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
            return run
        name = getattr(config, "run_name", "") or f"{default_name}_{time.strftime('%Y%m%d-%H%M%S')}"
        run = cls(Path(getattr(config, "output_dir", "runs")) / name)
        if run.checkpoint.exists():
            raise FileExistsError(
                f"{run.path} already holds a run; use --resume {run.path} or another name."
            )
        (run.path / "checkpoints").mkdir(parents=True, exist_ok=True)
        run.plots.mkdir(exist_ok=True)
        meta = run_metadata()
        meta["seed"] = getattr(config, "seed", None)
        meta["started"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        _atomic_write(
            run.path / "config.json",
            json.dumps({"config": dataclasses.asdict(config), **meta}, indent=2),
        )
        return run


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

    def column(self, name: str) -> list[tuple[float, float]]:
        """``(wall_s, value)`` pairs of the rows that have ``name``."""
        return [(r["wall_s"], r[name]) for r in self.rows if name in r]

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
