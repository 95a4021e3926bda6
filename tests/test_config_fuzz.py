"""Fuzzed configs (hypothesis): every value either is refused with one line naming the field, or
is accepted and then builds what it configures — never a traceback, never silent acceptance of a
value that breaks later."""

import dataclasses
import os
import sys
import typing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import envs
from envs.randomization import DomainRandomization
from legged import student, teacher
from torchrl_cmdp.training.configs import config_flags, parse_config

ROOT = Path(__file__).resolve().parents[1]

# What a user might type: numbers of every kind (incl. nan, inf, negatives, huge), words, empties.
_WORDS = st.sampled_from(["", "x", "nan", "inf", "-inf", "-1", "0", "1e400", "true", "None",
                          "go1", "flat", "l2", "ipo-trpo", "..", "a/b", "1,2", "0x10"])  # fmt: skip
_TEXT = st.one_of(
    st.integers(-(10**4), 10**4).map(str),
    st.floats(allow_nan=True, allow_infinity=True, width=32).map(repr),
    _WORDS,
    st.text(alphabet="ab-_.0123456789", max_size=6),
)
_SETTINGS = settings(max_examples=int(os.environ.get("FUZZ_EXAMPLES", 80)), deadline=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])  # fmt: skip
# fields whose accepted values name files or sizes (built below with small sizes instead)
_SIZES = {"num_envs", "eval_envs", "probe_envs", "actor_cells", "critic_cells", "latent_dim",
          "hidden_size", "symmetry_samples", "critic_minibatch"}  # fmt: skip


def _argv(cls, data) -> tuple[str, list[str]]:
    flags = config_flags(cls)  # a nested config's fields too (the teacher's task)
    hints = {name: hint for name, (_, hint, _) in flags.items()}
    names = list(flags)
    name = data.draw(st.sampled_from(names), label="field")
    flag = "--" + name.replace("_", "-")
    if name == "limits":
        key = data.draw(st.sampled_from(["joint_position", "foot_height", "nope", ""]))
        return name, ["--limit", f"{key}={data.draw(_TEXT)}"]
    n = data.draw(st.integers(1, 3)) if typing.get_origin(hints[name]) is tuple else 1
    return name, [flag, *[data.draw(_TEXT) for _ in range(n)]]


def _run_parse(cls, presets, argv):
    """``(config, None)`` or ``(None, message)``; anything but SystemExit propagates (a bug)."""
    try:
        cfg, _ = parse_config(cls, presets, argv)
        return cfg, None
    except SystemExit as exit_:
        return None, exit_.code


def _assert_one_line_naming(message, cls_name: str, field: str, argv: list[str]):
    assert isinstance(message, str), f"exit without a message: {message!r}"
    assert "\n" not in message.strip() and message.startswith("error: "), message
    # argparse reads a value like "-inf" or "-x" as an unknown flag and names that token
    dashed = [a for a in argv[1:] if a.startswith("-")]
    if any(f"unrecognized arguments: {a}" in message for a in dashed) or (
        dashed and "expected" in message and "argument" in message
    ):
        return
    # the field itself, or a field whose allowed range depends on it ("…: must lie in [1,
    # num_envs]")
    named = f"{cls_name}.{field}" in message or (f"{cls_name}." in message and field in message)
    assert (
        named
        or f"--{field.replace('_', '-')}" in message
        or (field == "limits" and "--limit" in message)
    ), (field, message)


@_SETTINGS
@given(data=st.data())
def test_teacher_cli_values_are_refused_in_one_line_or_build(data, tmp_path_factory):
    field, argv = _argv(teacher.TeacherConfig, data)
    if field in ("output_dir", "init_from", "run_name"):
        argv = [a.replace("/", "") if i else a for i, a in enumerate(argv)]
    cfg, message = _run_parse(teacher.TeacherConfig, teacher.PRESETS, argv)
    if cfg is None:
        _assert_one_line_naming(message, "TeacherConfig", field, argv)
        return
    # accepted: what it configures must build (2 envs; the fuzz is about values, not RAM)
    env = teacher.make_env(cfg, 2, cfg.seed)
    core = env.base_env.core
    if field in _SIZES and max(np.atleast_1d(getattr(cfg, field)), default=0) > 1024:
        return
    actor, value, cost_value = teacher.make_agent(cfg, core.layout)
    teacher.make_optimiser(
        cfg, actor, value, cost_value, core.layout, teacher.make_constraints(cfg)
    )
    td = env.reset()
    env.step(actor(td))


TEACHER_RUN = ROOT / "benchmarks" / "results" / "teacher_default" / "ts05_small_seed0"


@_SETTINGS
@given(data=st.data())
def test_student_cli_values_are_refused_in_one_line_or_build(data):
    field, argv = _argv(student.StudentConfig, data)
    argv = ["--teacher-run", str(TEACHER_RUN), *argv]
    cfg, message = _run_parse(student.StudentConfig, student.PRESETS, argv)
    if cfg is None:
        _assert_one_line_naming(message, "StudentConfig", field, argv)
        return
    if field in _SIZES and getattr(cfg, field) > 1024:
        return
    tcfg, _ = _teacher()
    student.make_student(tcfg, teacher.task_layout(tcfg), cfg)


_CACHE: dict = {}


def _teacher():
    if "t" not in _CACHE:
        _CACHE["t"] = student.load_teacher(TEACHER_RUN)
    return _CACHE["t"]


def _values_of(hint):
    """Values of the wrong kind and of the right kind but out of range, for one field."""
    scalars = st.one_of(
        st.none(), st.booleans(), st.integers(-(10**6), 10**6),
        st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4),
    )  # fmt: skip
    if typing.get_origin(hint) is tuple:
        return st.one_of(scalars, st.lists(scalars, max_size=4).map(tuple))
    return scalars


_LOCO_SKIP = {"randomization", "solver", "phase_offsets", "held_commands", "num_envs", "nthread",
              "task_kernel"}  # fmt: skip


@_SETTINGS
@given(data=st.data())
def test_locomotion_config_values_are_refused_naming_the_field_or_simulate(data):
    hints = typing.get_type_hints(envs.LocomotionConfig)
    names = [f.name for f in dataclasses.fields(envs.LocomotionConfig) if f.name not in _LOCO_SKIP]
    name = data.draw(st.sampled_from(names), label="field")
    value = data.draw(_values_of(hints[name]), label="value")
    cfg = dataclasses.replace(envs.LocomotionConfig(num_envs=2), **{name: value})
    try:
        cfg.validate()
    except ValueError as err:
        assert str(err).startswith(f"LocomotionConfig.{name}: ") and "\n" not in str(err), err
        return
    core = envs.LocomotionCore(cfg)
    core.reset()
    out = core.step(np.zeros((2, core.nj)))
    assert all(np.isfinite(v).all() for v in out.values() if isinstance(v, np.ndarray)), name


@_SETTINGS
@given(data=st.data())
def test_domain_randomization_values_are_refused_naming_the_field(data):
    names = [f.name for f in dataclasses.fields(DomainRandomization)]
    name = data.draw(st.sampled_from(names), label="field")
    value = data.draw(
        st.one_of(_values_of(tuple), st.tuples(st.floats(-10, 10), st.floats(-10, 10))),
        label="value",
    )
    dr = dataclasses.replace(DomainRandomization(), **{name: value})
    try:
        dr.validate()
    except ValueError as err:
        assert str(err).startswith(f"LocomotionConfig.randomization.{name}: "), err
        return
    core = envs.LocomotionCore(envs.LocomotionConfig(num_envs=2, randomization=dr))
    core.reset()
    out = core.step(np.zeros((2, core.nj)))
    assert all(np.isfinite(v).all() for v in out.values() if isinstance(v, np.ndarray)), name


@pytest.mark.parametrize("argv", [["--num-envs", "x"], ["--budget-minutes"], ["--bogus", "1"]])
def test_argparse_errors_are_one_line_too(argv):
    cfg, message = _run_parse(teacher.TeacherConfig, teacher.PRESETS, argv)
    assert cfg is None and isinstance(message, str) and message.startswith("error: ")
    assert "\n" not in message.strip()


_BAD = (None, "x", "", "a/b", -1, -1.5, float("nan"), 10**12, (), (-1,), ("x", "y"),
        {"bogus": 1.0})  # fmt: skip


@pytest.mark.parametrize(
    "cls,base",
    [
        (teacher.TeacherConfig, teacher.TeacherConfig()),
        (student.StudentConfig, student.StudentConfig(teacher_run=str(TEACHER_RUN))),
        (envs.LocomotionConfig, envs.LocomotionConfig(num_envs=2)),
    ],
)
def test_every_field_refuses_some_bad_value_by_name(cls, base):
    # a field added without a check would be accepted whatever it holds: no silent fields
    base.validate()
    unchecked = []
    for f in dataclasses.fields(cls):
        named = False
        for bad in _BAD:
            try:
                dataclasses.replace(base, **{f.name: bad}).validate()
            except ValueError as err:
                named |= str(err).startswith(f"{cls.__name__}.{f.name}")
            if named:
                break
        if not named:
            unchecked.append(f.name)
    assert not unchecked, f"{cls.__name__}: no bad value refused for {unchecked}"


@_SETTINGS
@given(flag=st.sampled_from(["--num-envs", "--seconds", "--seed", "--probe-seconds",
                             "--probe-envs"]), value=_TEXT)  # fmt: skip
def test_evaluate_cli_refuses_bad_values_in_one_line(flag, value, tmp_path_factory):
    sys.path.insert(0, str(ROOT / "recipes"))
    import evaluate

    # a folder that is not a run: every value is refused, by its flag or by the folder check
    folder = tmp_path_factory.mktemp("not_a_run")
    try:
        evaluate.main([str(folder), flag, value])
    except SystemExit as exit_:
        message = exit_.code
    else:
        raise AssertionError("evaluate.py accepted a folder without a run")
    assert isinstance(message, str) and message.startswith("error: ") and "\n" not in message
    assert flag in message or "not a run folder" in message or "argument" in message, message


def test_export_cli_refuses_a_folder_that_is_not_a_run(tmp_path):
    import export

    with pytest.raises(SystemExit, match="is not a run folder"):
        export.main([str(tmp_path)])
