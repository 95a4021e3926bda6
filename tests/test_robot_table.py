"""The paper's robot table: the per-robot values against the paper's tables, the size-scaled
probe tolerance by hand, and ``benchmarks/robot_table.py --smoke`` writing its table."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import envs
from envs.command_response import PROBE_TOLERANCE, probe_follows, size_scaled_tolerance

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import robot_table as rt  # noqa: E402

# Kim et al.: the reward table's k̂_τ and the constraint table's bracketed limits
# (contact velocity, foot clearance, foot height), copied by hand; "-" = the default limits.
PAPER = {
    "raibo": (0.005, 0.2, -0.07, 0.11),
    "hound": (0.0025, 0.2, -0.07, 0.11),
    "go1": (0.025, 0.2, -0.05, 0.09),
    "mini_cheetah": (0.03, 0.2, -0.05, 0.09),
    "anymal_b": (0.005, 0.2, -0.07, 0.11),
    "anymal_c": (0.003, 0.2, -0.07, 0.11),
    "atlas": (0.001, 0.5, -0.15, 0.2),
}


@pytest.mark.parametrize("robot", sorted(PAPER))
def test_each_paper_robot_gets_the_papers_coefficient_and_limits(robot):
    k, cv, fc, fh = PAPER[robot]
    d = envs.robot_defaults(robot)
    assert (d.k_torque, d.contact_velocity, d.foot_clearance, d.foot_height) == (k, cv, fc, fh)
    cs = envs.paper_constraints(robot)
    assert (cs["contact_velocity"].limit, cs["foot_clearance"].limit) == (cv, fc)
    assert cs["foot_height"].limit == fh and cs["gait_pattern"].limit == 0.25  # shared
    core = envs.LocomotionCore(envs.LocomotionConfig(robot=robot, num_envs=1))
    # the table's k̂_τ reaches the env (mass compensation moves it by the model's ≤ 7 % error)
    assert core.k_torque == pytest.approx(k, rel=0.07)
    assert envs.LocomotionCore(envs.LocomotionConfig(robot=robot, num_envs=1, k_torque=2 * k)
                               ).k_torque == pytest.approx(2 * core.k_torque)  # fmt: skip
    # the paper's compensation: k_τ = s_τ k̂_τ m̄ / m with m̄ Raibo's 27 kg, m the model's mass
    m = float(envs.build_model(envs.get_robot(robot)).body_mass.sum())
    paper = envs.LocomotionCore(
        envs.LocomotionConfig(
            robot=robot,
            num_envs=1,
            torque_scale=0.5,
            torque_reference_mass=envs.PAPER_REFERENCE_MASS,
        )
    )
    assert paper.k_torque == pytest.approx(0.5 * k * 27.0 / m, rel=1e-12)  # fmt: skip


def test_the_papers_reference_robot_weighs_the_reference_mass():
    # so Raibo's k_τ is the same under either reading, and the table's Raibo row is the paper's
    assert float(envs.build_model(envs.get_robot("raibo")).body_mass.sum()) == pytest.approx(
        envs.PAPER_REFERENCE_MASS, abs=1e-9
    )
    with pytest.raises(ValueError, match=r"torque_reference_mass"):
        envs.LocomotionConfig(torque_reference_mass=-1.0).validate()


def test_every_built_in_robot_has_a_row_and_the_paper_has_seven():
    assert set(envs.ROBOT_DEFAULTS) == set(envs.ROBOTS)
    assert set(PAPER) == set(rt.BUDGETS) and len(PAPER) == 7
    assert rt.BUDGETS["atlas"] == 90 and max(v for k, v in rt.BUDGETS.items() if k != "atlas") == 45


def test_size_scaled_tolerance_by_hand():
    assert size_scaled_tolerance(0.3, 0.3) == pytest.approx(PROBE_TOLERANCE)
    # 4× the height: √4 = 2× the velocity tolerances, the yaw-rate tolerance kept
    assert size_scaled_tolerance(1.2, 0.3) == pytest.approx((0.3, 0.2, 0.15))
    assert size_scaled_tolerance(0.075, 0.3, (0.2, 0.4, 0.1)) == pytest.approx((0.1, 0.2, 0.1))
    with pytest.raises(ValueError, match="heights must be > 0"):
        size_scaled_tolerance(0.0, 0.3)


def test_probe_follows_needs_every_axis_within_and_no_fall():
    row = {"err_v_x": 0.1, "err_v_y": 0.05, "err_w_z": 0.15, "falls": 0.0}
    assert probe_follows(row, (0.1, 0.05, 0.15))  # at the tolerance counts
    assert not probe_follows({**row, "err_v_y": 0.0501}, (0.1, 0.05, 0.15))
    assert not probe_follows({**row, "falls": 1.0}, (1.0, 1.0, 1.0))


def test_smoke_table_reads_its_run_and_reuses_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("BENCH_RESULTS_DIR", str(tmp_path))
    rt.main(["--smoke"])
    out = tmp_path / "robot_table_smoke"  # never the real table's folder
    for f in ("robot_table.md", "robot_table.csv", "robot_table.png"):
        assert (out / f).is_file(), f
    run = out / "runs" / "atlas"
    ev = json.loads((run / "eval.json").read_text())
    probes = json.loads((run / "command_response.json").read_text())
    fig = rt.robot_figures(run)
    # the row's counts, recomputed here from the run's own files
    limits = {c.name: c.limit for c in envs.paper_constraints("atlas")}
    assert fig["satisfied"] == sum(ev[f"cost/{n}"] <= lim for n, lim in limits.items())
    h = envs.get_robot("atlas").nominal_base_height / envs.get_robot("go1").nominal_base_height
    tol = np.array(PROBE_TOLERANCE) * [h**0.5, h**0.5, 1.0]
    followed = sum(
        all(p[f"err_{a}"] <= t for a, t in zip(("v_x", "v_y", "w_z"), tol)) and p["falls"] == 0
        for p in probes
    )
    assert fig["probes_followed"] == followed and fig["probes"] == len(probes) == 8
    assert fig["rms_torque_per_kg"] == pytest.approx(
        (ev["torque_sq"] / 12) ** 0.5 / 135.0, rel=1e-3
    )
    text = (out / "robot_table.md").read_text()
    assert "| atlas | 135 |" in text
    assert "[0.5]" in text and "[-0.15]" in text and "[0.2]" in text  # Atlas's own limits
    with pytest.raises(SystemExit, match="not this table's"):  # a smoke run is no table row
        rt.check_protocol(run, "atlas", smoke=False)
    started = json.loads((run / "config.json").read_text())["started"]
    capsys.readouterr()
    rt.main(["--smoke"])  # again: nothing retrained
    assert "atlas: reused" in capsys.readouterr().out
    assert json.loads((run / "config.json").read_text())["started"] == started


def test_report_only_lists_every_robot_of_the_protocol(tmp_path, monkeypatch):
    monkeypatch.setenv("BENCH_RESULTS_DIR", str(tmp_path))
    text = rt.main(["--report-only", "--robots", "hound", "--no-pictures"]).read_text()
    assert "(0 of 7 finished)" in text
    for robot in rt.BUDGETS:  # every robot has its row, saying where it stands
        assert f"| {robot} | not started | — |" in text


def _saved_run(folder, argv):
    """A run folder holding only the ``config.json`` the recipe would write for ``argv``."""
    import dataclasses

    from legged.teacher import PRESETS, TeacherConfig
    from torchrl_cmdp.training.configs import parse_config

    cfg, _ = parse_config(TeacherConfig, PRESETS, argv)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"config": dataclasses.asdict(cfg)}))
    return folder


def test_protocol_refuses_any_hand_changed_field_but_where_the_run_lives(tmp_path):
    ok = _saved_run(tmp_path / "ok", rt.flags("hound", False) + ["--output-dir", "x",
                                                                 "--run-name", "y"])  # fmt: skip
    rt.check_protocol(ok, "hound", smoke=False)  # the protocol's own run, wherever it was written
    rt.check_protocol(tmp_path / "absent", "hound", smoke=False)  # nothing there yet: fine
    for extra, field in ((["--limit", "body_contact=0.05"], "limits"),
                         (["--k-torque", "0.01"], "k_torque"),
                         (["--seed", "1"], "seed")):  # fmt: skip
        bad = _saved_run(tmp_path / field, rt.flags("hound", False) + extra)
        with pytest.raises(SystemExit, match=rf"started with {field} .*not this table's"):
            rt.check_protocol(bad, "hound", smoke=False)
    with pytest.raises(SystemExit, match=r"budget_minutes 45.0 \(protocol: 90.0\), robot .hound."):
        rt.check_protocol(ok, "atlas", smoke=False)


def test_an_unfinished_run_is_a_row_that_says_how_far_it_got(tmp_path):
    run = tmp_path / "atlas"
    run.mkdir()
    (run / "metrics.csv").write_text("wall_s,env_steps\n600,1000000\n1620,11500000\n")
    assert rt.progress(run, "atlas") == "in progress: 27 of 90 min, 11.5 M steps"
    assert rt.progress(tmp_path / "go1", "go1") == "not started"
