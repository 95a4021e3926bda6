"""Atomic checkpoints, clear errors on damaged files, run metadata, run-folder helpers."""

import dataclasses
import json
import os
import typing

import pytest
import torch

from torchrl_cmdp.training.checkpoint import (
    CheckpointError,
    load_checkpoint,
    run_metadata,
    save_checkpoint,
)
from torchrl_cmdp.training.configs import field_docs, load_config, parse_config
from torchrl_cmdp.training.runs import MetricsLog, RunFolder


def test_roundtrip_keeps_tensors_and_nested_state(tmp_path):
    state = {"iteration": 7, "w": torch.arange(5.0), "opt": {"lr": 1e-3, "m": [torch.ones(2)]}}
    save_checkpoint(tmp_path / "c.pt", state)
    back = load_checkpoint(tmp_path / "c.pt", required=["iteration", "w"])
    assert back["iteration"] == 7
    torch.testing.assert_close(back["w"], state["w"])
    torch.testing.assert_close(back["opt"]["m"][0], torch.ones(2))
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")], "temporary file left behind"


@pytest.mark.parametrize("keep", [0.5, 0.1, 0.9])
def test_truncated_file_gives_a_clear_error(tmp_path, keep):
    path = save_checkpoint(tmp_path / "c.pt", {"iteration": 1, "w": torch.randn(1000)})
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(CheckpointError, match="corrupt or truncated") as err:
        load_checkpoint(path)
    assert str(path) in str(err.value)


def test_garbage_and_foreign_files_are_refused(tmp_path):
    (tmp_path / "g.pt").write_bytes(b"\x00not a checkpoint at all" * 10)
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(tmp_path / "g.pt")
    torch.save({"weights": torch.ones(1)}, tmp_path / "f.pt")
    with pytest.raises(CheckpointError, match="not a torchrl_cmdp checkpoint"):
        load_checkpoint(tmp_path / "f.pt")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    save_checkpoint(tmp_path / "c.pt", {"iteration": 1})
    with pytest.raises(CheckpointError, match=r"lacks the entries \['actor'\]"):
        load_checkpoint(tmp_path / "c.pt", required=["iteration", "actor"])


def test_a_failed_write_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    path = save_checkpoint(tmp_path / "c.pt", {"iteration": 1})

    def boom(*a, **k):
        raise KeyboardInterrupt  # killed between writing the temp file and the rename

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, {"iteration": 2})
    monkeypatch.undo()
    assert load_checkpoint(path)["iteration"] == 1


def test_run_metadata_names_versions_and_commit():
    meta = run_metadata()
    import mujoco
    import torchrl

    # the installed distributions' versions, as each package reports its own
    assert meta["versions"]["torch"] == torch.__version__
    assert meta["versions"]["torchrl"] == torchrl.__version__
    assert meta["versions"]["mujoco"] == mujoco.__version__
    assert meta["git_commit"] is None or len(meta["git_commit"]) == 40
    json.dumps(meta)  # JSON-friendly


@dataclasses.dataclass
class _Cfg:
    lr: float = 1e-3
    """Learning rate."""
    cells: tuple[int, ...] = (64, 64)
    """Hidden layers."""
    video: bool = True
    """Render."""
    limits: dict[str, float] = dataclasses.field(default_factory=dict)
    """Limit overrides."""
    seed: int = 0
    """Seed."""
    output_dir: str = "runs"
    """Parent folder."""
    run_name: str = ""
    """Name."""
    preset: str = "default"
    """Preset."""
    gain: float | None = None
    """Optional number."""


PRESETS = {"default": {}, "fast": {"lr": 1e-2, "cells": (8,)}}


def test_parse_config_precedence_and_field_types():
    cfg, resume = parse_config(_Cfg, PRESETS, [])
    assert cfg == _Cfg() and resume is None
    cfg, _ = parse_config(_Cfg, PRESETS, ["--preset", "fast"])
    assert (cfg.lr, cfg.cells) == (1e-2, (8,))
    cfg, _ = parse_config(
        _Cfg, PRESETS,
        ["--preset", "fast", "--lr", "0.5", "--cells", "3", "4", "--video", "false",
         "--limit", "contact_velocity=0.1", "--limit", "gait_pattern=0.3"],
    )  # fmt: skip
    assert cfg.lr == 0.5 and cfg.cells == (3, 4) and cfg.video is False
    assert cfg.limits == {"contact_velocity": 0.1, "gait_pattern": 0.3}
    assert field_docs(_Cfg)["cells"] == "Hidden layers."
    assert parse_config(_Cfg, PRESETS, ["--gain", "2.5"])[0].gain == 2.5
    assert parse_config(_Cfg, PRESETS, ["--gain", "2.5", "--gain", "None"])[0].gain is None
    with pytest.raises(SystemExit):
        parse_config(_Cfg, PRESETS, ["--gain", "lots"])
    with pytest.raises(SystemExit):
        parse_config(_Cfg, PRESETS, ["--preset", "nope"])
    with pytest.raises(SystemExit):
        parse_config(_Cfg, PRESETS, ["--limit", "no_equals_sign"])


def test_resume_reloads_the_saved_config_and_refuses_other_flags(tmp_path):
    cfg = _Cfg(lr=0.25, cells=(5,), output_dir=str(tmp_path), run_name="r")
    run = RunFolder.open(cfg, None, default_name="x")
    saved = json.loads((run.path / "config.json").read_text())
    assert saved["config"]["lr"] == 0.25 and saved["seed"] == 0 and "versions" in saved
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        RunFolder.open(cfg, run.path, default_name="x")
    # a run folder from a git checkout has no empty plots/ (git keeps no empty folder): resume
    # makes it, or the run's final plots fail after the whole training
    run.unlock()
    run.checkpoint.write_bytes(b"")
    run.plots.rmdir()
    RunFolder.open(cfg, run.path, default_name="x").unlock()
    assert run.plots.is_dir()
    run.checkpoint.unlink()
    back, resume = parse_config(_Cfg, PRESETS, ["--resume", str(run.path)])
    assert back == cfg and resume == run.path
    with pytest.raises(SystemExit):
        parse_config(_Cfg, PRESETS, ["--resume", str(run.path), "--lr", "1"])
    # record() adds top-level entries (a continued run's lineage) and keeps what was saved
    run.record(lineage={"parent": "A", "iteration": 7})
    after = json.loads((run.path / "config.json").read_text())
    assert after["lineage"] == {"parent": "A", "iteration": 7}
    assert {k: v for k, v in after.items() if k != "lineage"} == saved
    assert parse_config(_Cfg, PRESETS, ["--resume", str(run.path)])[0] == cfg


@dataclasses.dataclass
class _CfgV2(_Cfg):
    normalize: bool = True
    """Added after v1 runs were made; they ran without it."""
    width: int = 7
    """Added too, no legacy value: old runs get the default."""

    LEGACY_DEFAULTS: typing.ClassVar[dict] = {"normalize": False}


def test_load_config_gives_old_runs_the_legacy_value_of_fields_added_later(tmp_path):
    old = RunFolder.open(_Cfg(lr=0.25, cells=(5,), output_dir=str(tmp_path), run_name="v1"),
                         None, default_name="x")  # fmt: skip
    back = load_config(_CfgV2, old.path)
    assert (back.lr, back.cells, back.normalize, back.width) == (0.25, (5,), False, 7)
    new = RunFolder.open(_CfgV2(normalize=True, width=3, output_dir=str(tmp_path), run_name="v2"),
                         None, default_name="x")  # fmt: skip
    back = load_config(_CfgV2, new.path)
    assert (back.normalize, back.width, back.cells) == (True, 3, (64, 64))
    # parse_config's --resume goes through the same path.
    assert parse_config(_CfgV2, PRESETS, ["--resume", str(old.path)])[0].normalize is False


def test_metrics_log_grows_columns_and_truncates_for_resume(tmp_path):
    log = MetricsLog(tmp_path / "metrics.csv", torchrl_loggers=False)
    for i in range(1, 6):
        row = {"iteration": i, "wall_s": 0.1 * i, "reward": 1.0 / 3 * i}
        if i == 3:
            row["eval/tracking_error"] = 0.5
        log.append(row)
    again = MetricsLog(tmp_path / "metrics.csv", torchrl_loggers=False)
    assert [r["iteration"] for r in again.rows] == [1, 2, 3, 4, 5]
    assert again.rows[1]["reward"] == 2.0 / 3  # exact float round trip through the CSV
    assert [(r["wall_s"], r["eval/tracking_error"]) for r in again.rows if "eval/tracking_error" in r] == [(0.1 * 3, 0.5)]  # fmt: skip
    again.truncate(2)
    assert [
        r["iteration"] for r in MetricsLog(tmp_path / "metrics.csv", torchrl_loggers=False).rows
    ] == [1, 2]


def test_budget_ends_at_the_first_limit_reached():
    from torchrl_cmdp.training.runs import Budget

    both = Budget(minutes=1.0, steps=100)
    assert not both.reached(59.0, 99)
    assert both.reached(60.0, 0) and both.reached(0.0, 100)
    assert Budget(0, 100).reached(1e9, 99) is False  # no time limit
    with pytest.raises(ValueError, match="budget_minutes"):
        Budget(0, 0)


# ----------------------------------------------------------------------------- loading runs no code
class _Payload:
    """Unpickling this creates a folder: the side effect a safe loader must never cause."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


@pytest.mark.parametrize("fmt", ["torchrl_cmdp.checkpoint/2", "torchrl_cmdp.checkpoint/1"])
def test_a_pickle_payload_is_refused_and_never_runs(tmp_path, fmt):
    import numpy as np

    marker = tmp_path / "payload_ran"
    path = tmp_path / "evil.pt"
    state = {"iteration": 1, "arr": np.arange(3), "hook": _Payload(marker)}
    torch.save({"format": fmt, "state": state}, path)
    with pytest.raises(CheckpointError, match="refused.*could run code") as err:
        load_checkpoint(path)
    assert "posix.makedirs" in str(err.value) or "os.makedirs" in str(err.value)
    assert not marker.exists(), "loading ran the payload"
    # the payload is live: the unsafe loader torch warns about would have run it
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_format_2_holds_only_plain_types_and_rebuilds_numpy_tensordict_and_dataclasses(tmp_path):
    import subprocess
    import sys

    import numpy as np
    from tensordict import TensorDict

    from envs.randomization import RandomizationState

    rng = np.random.default_rng(3)
    np.random.seed(5)
    arrays = {"f64": rng.normal(size=(2, 3)), "u32": np.arange(6, dtype=np.uint32),
              "bool": np.array([True, False]), "empty": np.zeros((0, 4))}  # fmt: skip
    carrier = TensorDict(
        {"obs": torch.randn(4, 2), "next": TensorDict({"r": torch.ones(4, 3)}, [4, 3])}, [4]
    )
    dr = RandomizationState(*[rng.normal(size=(2, 1)) for _ in range(8)], extra={"k": 1})
    state = {"arrays": arrays, "scalar": np.float64(2.5), "np_rng": np.random.get_state(),
             "gen": rng.bit_generator.state, "carrier": carrier, "dr": dr}  # fmt: skip
    path = save_checkpoint(tmp_path / "c.pt", state)
    # a process that imports nothing of ours reads the file with torch's weights-only loader
    code = f"import torch; torch.load({str(path)!r}, weights_only=True); print('plain')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "plain", out.stderr[-2000:]
    back = load_checkpoint(path)
    for k, a in arrays.items():
        assert back["arrays"][k].dtype == a.dtype and np.array_equal(back["arrays"][k], a), k
    assert back["scalar"] == 2.5 and isinstance(back["scalar"], float)
    name, key, *rest = back["np_rng"]
    assert name == "MT19937" and np.array_equal(key, state["np_rng"][1])
    np.random.set_state(back["np_rng"])  # accepted as numpy's own state tuple
    g = np.random.default_rng()
    g.bit_generator.state = back["gen"]
    assert g.normal() == rng.normal()  # the generator continues where it was saved
    assert back["carrier"].batch_size == torch.Size([4])
    assert back["carrier"]["next"].batch_size == torch.Size([4, 3])
    torch.testing.assert_close(back["carrier"]["obs"], carrier["obs"])
    assert isinstance(back["dr"], RandomizationState) and back["dr"].extra == {"k": 1}
    assert np.array_equal(back["dr"].kp, dr.kp)
    # a process that imports only the library finds the env's dataclass through the entry point
    # envs declares (no "import envs first" rule for whoever reads a run's checkpoint)
    code = (f"from torchrl_cmdp.training.checkpoint import load_checkpoint; import sys; "
            f"s = load_checkpoint({str(path)!r}); "
            f"print(type(s['dr']).__name__, 'envs' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "RandomizationState True", out.stderr[-2000:]


def test_a_value_a_checkpoint_cannot_hold_is_refused_at_save_naming_the_entry(tmp_path):
    class Opaque:
        pass

    with pytest.raises(TypeError, match=r"state\['opt'\]\['hook'\] is a Opaque"):
        save_checkpoint(tmp_path / "c.pt", {"opt": {"hook": Opaque()}})
    assert not (tmp_path / "c.pt").exists()


def test_a_format_1_file_loads_with_a_notice_and_upgrade_rewrites_it(tmp_path, capsys):
    import numpy as np

    from torchrl_cmdp.training.checkpoint import FORMAT, _main

    path = tmp_path / "old.pt"
    torch.save({"format": "torchrl_cmdp.checkpoint/1", "state": {"q": np.arange(3.0)}}, path)
    back = load_checkpoint(path)
    assert back["q"].tolist() == [0.0, 1.0, 2.0]
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "checkpoint/1" in err and "upgrade" in err
    assert _main(["upgrade", str(path)]) == 0
    assert torch.load(path, weights_only=True)["format"] == FORMAT
    capsys.readouterr()
    assert load_checkpoint(path)["q"].tolist() == [0.0, 1.0, 2.0]
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("fail_at", ["fsync", "replace"])
def test_a_write_that_fails_keeps_the_previous_checkpoint_and_says_so(
    tmp_path, monkeypatch, fail_at
):
    import errno

    path = save_checkpoint(tmp_path / "c.pt", {"iteration": 1})

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, fail_at, full)
    with pytest.raises(CheckpointError, match="No space left on device.*previous checkpoint"):
        save_checkpoint(path, {"iteration": 2})
    monkeypatch.undo()
    assert load_checkpoint(path)["iteration"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"], "temporary file left behind"


# ----------------------------------------------------------------------------- runs: lock, signals, NaN
def test_the_run_folder_lock_refuses_a_second_writer(tmp_path):
    from torchrl_cmdp.training.runs import RunLockedError

    cfg = _Cfg()
    cfg.output_dir, cfg.run_name = str(tmp_path), "r"  # type: ignore[attr-defined]
    first = RunFolder.open(cfg, None, default_name="r")
    with pytest.raises(
        RunLockedError, match=rf"being written by another process \(pid {os.getpid()}\)"
    ):
        RunFolder(first.path).lock()
    first.unlock()
    second = RunFolder(first.path)
    second.lock()  # free again once the first writer let go
    second.unlock()


def test_graceful_stop_turns_the_first_signal_into_a_request_and_the_second_into_an_exit():
    import signal

    from torchrl_cmdp.training.runs import GracefulStop

    before = signal.getsignal(signal.SIGTERM)
    with GracefulStop() as stop:
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested and stop.signum == signal.SIGTERM and stop.exit_code == 143
        with pytest.raises(SystemExit) as err:
            os.kill(os.getpid(), signal.SIGINT)
        assert err.value.code == 128 + signal.SIGINT
    assert signal.getsignal(signal.SIGTERM) is before


def test_graceful_stop_exit_says_how_to_resume_and_exits_with_128_plus_the_signal(capsys):
    import signal

    from torchrl_cmdp.training.runs import GracefulStop

    with GracefulStop() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        capsys.readouterr()
        with pytest.raises(SystemExit) as err:
            stop.exit("python x.py --resume RUN")
    assert err.value.code == 143
    assert capsys.readouterr().err.strip() == (
        "stopped by SIGTERM; the checkpoint is written. Resume: python x.py --resume RUN"
    )


def test_non_finite_guard_restores_networks_and_optimiser_and_stops_after_a_streak():
    from torchrl_cmdp.training.runs import NonFiniteGuard

    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=0.1)
    net(torch.randn(5, 3)).sum().backward()
    opt.step()  # a non-empty optimiser state
    guard = NonFiniteGuard({"net": net, "opt": opt, "absent": None}, max_in_a_row=2)
    guard.snapshot()
    w, m = net.weight.detach().clone(), opt.state[net.weight]["exp_avg"].clone()
    net(torch.randn(5, 3)).sum().backward()
    opt.step()
    assert guard.check(critic_loss=1.0)  # finite: kept
    assert not torch.equal(net.weight, w)
    guard.snapshot()
    w, m = net.weight.detach().clone(), opt.state[net.weight]["exp_avg"].clone()
    with torch.no_grad():
        net.bias[1] = float("inf")
    opt.state[net.weight]["exp_avg"].add_(1.0)
    assert not guard.check(critic_loss=1.0)
    assert torch.equal(net.weight, w) and torch.isfinite(net.bias).all()
    assert torch.equal(opt.state[net.weight]["exp_avg"], m)
    assert guard.total == 1 and "net.bias" in guard.last_reason
    guard.snapshot()
    with pytest.raises(FloatingPointError, match="2 updates in a row.*loss critic_loss"):
        guard.check(critic_loss=float("nan"))
    assert guard.total == 2


def test_finish_run_reuses_resumes_or_starts_a_run(tmp_path):
    from torchrl_cmdp.training.runs import finish_run

    # a stand-in recipe that records how it was called and leaves a finished run
    recipe = tmp_path / "recipe.py"
    recipe.write_text(
        "import sys, json, pathlib\n"
        "a = sys.argv[1:]\n"
        "run = pathlib.Path(a[a.index('--resume') + 1]) if '--resume' in a else "
        "pathlib.Path(a[a.index('--output-dir') + 1]) / a[a.index('--run-name') + 1]\n"
        "run.mkdir(parents=True, exist_ok=True)\n"
        "(run / 'calls.json').write_text(json.dumps(a))\n"
        "print('called with', a)\n"
        "if '--fail' in a: sys.exit(3)\n"
        "(run / 'eval.json').write_text('{}')\n"
    )
    folder = tmp_path / "grid" / "a"
    folder.mkdir(parents=True)
    (folder / "stale.txt").write_text("killed before its first checkpoint")
    assert finish_run(recipe, folder, ["--seed", "1"], tmp_path / "a.log")
    assert json.loads((folder / "calls.json").read_text()) == [
        "--seed", "1", "--output-dir", str(folder.parent), "--run-name", "a"]  # fmt: skip
    assert not (folder / "stale.txt").exists()  # a fresh start clears the partial folder
    assert not finish_run(recipe, folder, ["--seed", "1"], tmp_path / "a.log")  # reused
    (folder / "eval.json").unlink()
    (folder / "checkpoints").mkdir()
    (folder / "checkpoints" / "latest.pt").write_text("x")
    assert finish_run(recipe, folder, ["--seed", "1"], tmp_path / "a.log")
    assert json.loads((folder / "calls.json").read_text()) == ["--resume", str(folder)]
    log = (tmp_path / "a.log").read_text()  # the resume's output follows the first start's
    assert log.index("'--seed'") < log.index("'--resume'")
    with pytest.raises(SystemExit, match="b.log"):
        finish_run(recipe, tmp_path / "grid" / "b", ["--fail"], tmp_path / "b.log")
