"""Typed config dataclasses as command lines and ``config.json`` files.

* :func:`parse_config` builds an ``argparse`` CLI from a config dataclass (one flag per field,
  its docstring as help; a nested config dataclass's fields flat, :func:`config_flags`), applies
  a named preset, then the flags given; ``--resume RUN_DIR`` reloads the run's own
  ``config.json`` instead (:func:`load_config`).
* :func:`check_fields` / :func:`run_field_rules`: validation whose errors name the field and the
  allowed range in one line.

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
import dataclasses
import json
import math
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "OneLineArgumentParser",
    "check_fields",
    "config_flags",
    "field_docs",
    "load_config",
    "parse_config",
    "replace_fields",
    "run_field_rules",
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


_SCALARS = (int, float, str, bool)


def _flag_type(hint) -> bool:
    """Whether a field of this type gets a flag: a scalar, ``X | None`` of a scalar, a tuple of
    scalars (``nargs``) or a ``dict[str, float]`` (repeated ``--name KEY=VALUE``)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint in _SCALARS or (origin is dict and typing.get_args(hint)[1:] == (float,)):
        return True
    if origin in (typing.Union, types.UnionType):
        return all(a in _SCALARS or a is type(None) for a in args)
    return origin is tuple and bool(args) and args[0] in _SCALARS


def _nested(cls) -> dict[str, type]:
    """Fields of ``cls`` that are themselves config dataclasses (e.g. a teacher's ``task``)."""
    hints = typing.get_type_hints(cls)
    return {
        f.name: hints[f.name]
        for f in dataclasses.fields(cls)
        if isinstance(hints[f.name], type) and dataclasses.is_dataclass(hints[f.name])
    }


def config_flags(cls) -> dict[str, tuple[str | None, Any, str]]:
    """Every flag of ``cls``'s CLI: ``field name → (nested field or None, type hint, help)``.

    A field whose type is a dataclass (e.g. ``task: LocomotionConfig``) is *nested*: its own
    fields of a flag type become flags of the same flat name (``--k-tracking`` sets
    ``task.k_tracking``), except names the outer class has itself (they win: ``num_envs``,
    ``seed``) and fields of other types (a nested dataclass, a list of triples).
    """
    hints, docs, nested = typing.get_type_hints(cls), field_docs(cls), _nested(cls)
    top = {f.name for f in dataclasses.fields(cls)}
    flags: dict[str, tuple[str | None, Any, str]] = {}
    for f in dataclasses.fields(cls):
        if f.name in nested:
            sub_hints, sub_docs = typing.get_type_hints(nested[f.name]), field_docs(nested[f.name])
            for g in dataclasses.fields(nested[f.name]):
                if g.name not in top and g.name not in flags and _flag_type(sub_hints[g.name]):
                    flags[g.name] = (f.name, sub_hints[g.name], sub_docs.get(g.name, ""))
        else:
            flags[f.name] = (None, hints[f.name], docs.get(f.name, ""))
    return flags


def _coerce(hint, value):
    """A JSON value back to its field's type: lists to tuples, dicts to (nested) dataclasses."""
    if isinstance(value, list) and typing.get_origin(hint) is tuple:
        return tuple(value)
    if isinstance(value, dict) and isinstance(hint, type) and dataclasses.is_dataclass(hint):
        sub = typing.get_type_hints(hint)
        known = {f.name for f in dataclasses.fields(hint)}
        return hint(**{k: _coerce(sub[k], v) for k, v in value.items() if k in known})
    return value


def _build(cls, values: Mapping[str, Any], base=None):
    """``cls`` from flat ``values`` (flag names) over ``base`` (default: ``cls()``): a nested
    field's flags replace fields of that field's default object."""
    flags, nested = config_flags(cls), _nested(cls)
    base = cls() if base is None else base
    top = {k: v for k, v in values.items() if flags[k][0] is None}
    for name in nested:
        sub = {k: v for k, v in values.items() if flags[k][0] == name}
        if sub:
            top[name] = dataclasses.replace(top.get(name, getattr(base, name)), **sub)
    return dataclasses.replace(base, **top)


def replace_fields(config, **values):
    """``dataclasses.replace`` by flag name: a nested config's fields by their own flat names
    (``replace_fields(teacher_cfg, k_tracking=30, seed=1)`` sets ``task.k_tracking`` and
    ``seed``); unknown names raise ``TypeError`` naming them."""
    flags = config_flags(type(config))
    unknown = sorted(set(values) - set(flags))
    if unknown:
        raise TypeError(f"{type(config).__name__}: no field(s) {unknown}")
    return _build(type(config), values, config)


def parse_config(
    cls,
    presets: Mapping[str, Mapping[str, Any]],
    argv: Sequence[str] | None = None,
    *,
    description: str | None = None,
):
    """``(config, resume_dir | None)`` from the command line.

    Precedence: dataclass defaults < ``--preset`` < explicit flags. A ``dict[str, float]`` field
    named ``limits`` is set with repeated ``--limit NAME=VALUE`` (any other ``dict[str, float]``
    field ``--field-name KEY=VALUE``); tuple fields take several values;
    a nested config dataclass's fields are flags of their own flat names (:func:`config_flags`).
    With ``--resume RUN_DIR`` the run's saved config is used and other flags are refused (a
    resumed run must be the same run). A config class with a ``validate()`` method is validated;
    a ``ValueError`` it raises exits with that one line.
    """

    flags = config_flags(cls)
    parser = OneLineArgumentParser(
        description=(description or "").split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--resume", metavar="RUN_DIR", default=None, help="continue a killed run")
    defaults = cls()
    for name, (owner, hint, doc) in flags.items():
        flag = "--" + name.replace("_", "-")
        origin = typing.get_origin(hint)
        default = getattr(getattr(defaults, owner) if owner else defaults, name)
        text = f"{doc} (default: {default})"
        # argparse %-formats help strings: a literal "%" in a docstring would break --help
        kw: dict[str, Any] = dict(default=argparse.SUPPRESS, help=text.replace("%", "%%"))
        if name == "preset":
            kw["choices"] = list(presets)
        if origin is dict:
            parser.add_argument(
                "--limit" if name == "limits" else flag,
                dest=name,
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
    for k, v in list(values.items()):  # repeated KEY=VALUE flags
        if typing.get_origin(flags[k][1]) is dict and isinstance(v, list):
            values[k] = dict(v)
    for k, v in list(values.items()):
        if typing.get_origin(flags[k][1]) is tuple:
            values[k] = tuple(v)
    config = _build(cls, values, defaults)
    if hasattr(config, "validate"):  # one line naming the field, no traceback
        try:
            config.validate()
        except ValueError as err:
            raise SystemExit(f"error: {err}") from None
    return config, None


def load_config(cls, run_dir: str | Path) -> Any:
    """The ``cls`` config saved in ``run_dir/config.json`` (JSON lists back to tuples, dicts back
    to nested dataclasses).

    A field the run's config lacks (added after the run was made) takes the value in
    ``cls.LEGACY_DEFAULTS`` when the class names one — the value that reproduces how older runs
    behaved — else the current default; keys the class no longer has are ignored. A nested
    field (:func:`config_flags`) saved *flat* — by a version whose class restated the nested
    fields at the top — is read from those top-level keys.
    """
    saved = json.loads((Path(run_dir) / "config.json").read_text())["config"]
    flags, nested = config_flags(cls), _nested(cls)
    hints = typing.get_type_hints(cls)
    legacy = getattr(cls, "LEGACY_DEFAULTS", {})
    base = cls()
    values: dict[str, Any] = {}
    for name, sub_cls in nested.items():
        sub_hints = typing.get_type_hints(sub_cls)
        if isinstance(saved.get(name), dict):  # saved nested
            sub = dict(saved[name])
        else:  # saved flat: the nested fields were top-level keys
            sub = {k: v for k, v in saved.items() if flags.get(k, (None,))[0] == name}
        sub.update(
            {k: v for k, v in legacy.items() if flags.get(k, (None,))[0] == name and k not in sub}
        )
        known = {f.name for f in dataclasses.fields(sub_cls)}
        sub = {k: _coerce(sub_hints[k], v) for k, v in sub.items() if k in known}
        values[name] = dataclasses.replace(getattr(base, name), **sub)
    top = {f.name for f in dataclasses.fields(cls)} - set(nested)
    values.update({k: v for k, v in legacy.items() if k in top and k not in saved})
    values.update({k: _coerce(hints[k], v) for k, v in saved.items() if k in top})
    return cls(**values)
