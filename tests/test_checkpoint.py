"""Atomic checkpoints, clear errors on damaged files, run metadata, run-folder helpers."""

import dataclasses
import json
import os
import typing

import pytest
import torch

from torchrl_cmdp.checkpoint import CheckpointError, load_checkpoint, run_metadata, save_checkpoint
from torchrl_cmdp.runs import MetricsLog, RunFolder, field_docs, load_config, parse_config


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
    assert meta["versions"]["torch"] == torch.__version__.split("+")[0] or meta["versions"]["torch"]
    assert meta["versions"]["torchrl"] and meta["versions"]["mujoco"]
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
    back, resume = parse_config(_Cfg, PRESETS, ["--resume", str(run.path)])
    assert back == cfg and resume == run.path
    with pytest.raises(SystemExit):
        parse_config(_Cfg, PRESETS, ["--resume", str(run.path), "--lr", "1"])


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
    assert again.column("eval/tracking_error") == [(0.1 * 3, 0.5)]
    again.truncate(2)
    assert [
        r["iteration"] for r in MetricsLog(tmp_path / "metrics.csv", torchrl_loggers=False).rows
    ] == [1, 2]


def test_budget_ends_at_the_first_limit_reached():
    from torchrl_cmdp.runs import Budget

    both = Budget(minutes=1.0, steps=100)
    assert not both.reached(59.0, 99)
    assert both.reached(60.0, 0) and both.reached(0.0, 100)
    assert Budget(0, 100).reached(1e9, 99) is False  # no time limit
    with pytest.raises(ValueError, match="budget_minutes"):
        Budget(0, 0)
