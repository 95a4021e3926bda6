"""recipes/ipo_teacher.py --preset smoke: every run-folder artefact; SIGKILL + --resume equals an
uninterrupted run (same seed) to 1e-6; a damaged checkpoint gives a one-line error."""

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from envs.command_response import PROBE_COMMANDS

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ipo_teacher.py"
TIMING = {"wall_s", "steps_per_s", "collect_s", "update_s", "gae_s", "policy_step_s", "critic_fit_s",
          "normalizer_s", "log_s", "eval_s"}  # fmt: skip


def _cmd(*args):
    return [sys.executable, str(RECIPE), "--preset", "smoke", *args]


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def _rows(run: Path):
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _assert_same_metrics(a: Path, b: Path):
    ra, rb = _rows(a), _rows(b)
    assert [r["iteration"] for r in ra] == [r["iteration"] for r in rb]
    for x, y in zip(ra, rb):
        for k in x:
            if k in TIMING or k.startswith("opt/fvp") or x[k] == "":
                continue
            # bit-identical, as the README promises: the same float64 prints the same digits
            assert x[k] == y[k], (x["iteration"], k, x[k], y[k])
    ea = json.loads((a / "eval.json").read_text())
    eb = json.loads((b / "eval.json").read_text())
    assert ea == eb


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    proc = subprocess.run(_cmd("--output-dir", str(out), "--run-name", "ref"), env=_env(),
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out / "ref"


def test_smoke_run_writes_every_artefact(reference_run):
    run = reference_run
    for name in ("config.json", "metrics.csv", "eval.json", "report.md", "checkpoints/latest.pt",
                 "plots/learning_curves.png", "plots/constraints.png", "plots/reward_terms.png",
                 "command_response.json", "plots/command_response.png"):  # fmt: skip
        assert (run / name).is_file() and (run / name).stat().st_size > 0, name
    cfg = json.loads((run / "config.json").read_text())
    assert (
        cfg["seed"] == 0 and cfg["config"]["algorithm"] == "ipo-trpo" and cfg["versions"]["torchrl"]
    )
    assert "git_commit" in cfg
    rows = _rows(run)
    assert len(rows) == 6 and float(rows[-1]["env_steps"]) == 64 * 16 * 6
    report = (run / "report.md").read_text()
    for needle in (
        "| joint_position |",
        "| foot_height |",
        "| symmetry |",
        "tracking error",
        "traversability",
        "## Command response",
    ):
        assert needle in report, needle
    # every probe in the report and the per-iteration log has the tracking error's three parts
    assert sum(line.startswith("| (") for line in report.splitlines()) == len(PROBE_COMMANDS)
    for r in rows:
        parts = [float(r[f"tracking_error/{k}"]) for k in ("vx", "vy", "wz")]
        assert math.isclose(sum(parts), float(r["tracking_error"]), rel_tol=1e-4)
    assert ("video.mp4" in report and (run / "video.mp4").is_file()) or "no video" in report


def test_sigkill_then_resume_equals_the_uninterrupted_run(reference_run, tmp_path):
    cmd = _cmd("--output-dir", str(tmp_path), "--run-name", "killed")
    run = tmp_path / "killed"
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    # kill after the iteration-2 checkpoint, while iteration 3 or later runs
    while time.time() < deadline and proc.poll() is None:
        if (
            (run / "checkpoints" / "latest.pt").exists()
            and (run / "metrics.csv").exists()
            and len(_rows(run)) >= 3
        ):
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the smoke run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(_rows(run)) < 6 and not (run / "eval.json").exists()
    from torchrl_cmdp.training.checkpoint import load_checkpoint

    at = load_checkpoint(run / "checkpoints" / "latest.pt")["iteration"]
    assert at >= 2
    res = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run)], env=_env(),
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    # it continued from the checkpoint: a silent restart from iteration 0 would end with the same
    # metrics (the run is deterministic), so count what this process trained
    assert f"at iteration {at} " in res.stdout, res.stdout[-2000:]
    trained = re.findall(r"^\s*(\d+) err vx/vy/wz", res.stdout, flags=re.M)
    assert [int(i) for i in trained] == list(range(at + 1, 7)), trained
    _assert_same_metrics(reference_run, run)


def test_corrupt_checkpoint_gives_a_clear_error(reference_run, tmp_path):
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(reference_run, run)
    ck = run / "checkpoints" / "latest.pt"
    ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 3])
    res = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run)], env=_env(),
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert res.returncode != 0
    assert "corrupt or truncated" in res.stderr and "Traceback" not in res.stderr, res.stderr[
        -2000:
    ]


def test_init_from_starts_from_the_given_runs_networks(reference_run, tmp_path):
    import torch

    from torchrl_cmdp.training.checkpoint import load_checkpoint

    def actor_state(run):
        return load_checkpoint(run / "checkpoints" / "latest.pt")["actor"]

    std_key = "net.head.scale.state_independent_scale"  # the smoke preset schedules the std
    std_suffix = "head.scale.state_independent_scale"  # (the state dict has it twice)

    def actor_weights(run):  # learned parameters; normaliser statistics and std checked below
        sd = actor_state(run)
        keep = [k for k in sorted(sd) if "normalizer" not in k and not k.endswith(std_suffix)]
        return torch.cat([sd[k].flatten() for k in keep])

    common = ["--budget-steps", "1024", "--eval-envs", "2", "--video", "false"]
    for name, extra in (("tuned", ["--init-from", str(reference_run)]), ("fresh", [])):
        res = subprocess.run(_cmd("--output-dir", str(tmp_path), "--run-name", name, "--seed", "5",
                                  *common, *extra), env=_env(), capture_output=True, text=True,
                             timeout=300)  # fmt: skip
        assert res.returncode == 0, res.stderr[-2000:]
    ref = actor_weights(reference_run)
    # one KL-bounded step away from the reference's weights, vs. a fresh init far from them
    near = (actor_weights(tmp_path / "tuned") - ref).norm() / ref.norm()
    far = (actor_weights(tmp_path / "fresh") - ref).norm() / ref.norm()
    assert near < 0.05 < far, (float(near), float(far))
    # the reference ended its schedule at min_std; a run from it starts the schedule again
    torch.testing.assert_close(actor_state(reference_run)[std_key].exp(), torch.full((12,), 0.05))
    torch.testing.assert_close(
        actor_state(tmp_path / "tuned")[std_key].exp(), torch.full((12,), 0.1)
    )
    # The normaliser continues from the reference's statistics: one more 1024-step batch merged.
    key = "net.normalizer.count"
    ref_n, tuned_n = (float(actor_state(r)[key]) for r in (reference_run, tmp_path / "tuned"))
    assert ref_n > 0 and tuned_n == ref_n + 1024
    assert float(actor_state(tmp_path / "fresh")[key]) == 1024
    bad = subprocess.run(_cmd("--output-dir", str(tmp_path), "--run-name", "bad", "--latent-dim",
                              "8", "--init-from", str(reference_run), *common), env=_env(),
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert bad.returncode != 0 and "do not fit" in bad.stderr and "Traceback" not in bad.stderr
    raw = subprocess.run(_cmd("--output-dir", str(tmp_path), "--run-name", "raw", "--init-from",
                              str(reference_run), "--normalize-inputs", "false", *common),
                         env=_env(), capture_output=True, text=True, timeout=300)  # fmt: skip
    assert raw.returncode != 0 and "add --normalize-inputs True" in raw.stderr, raw.stderr[-500:]


def test_student_evaluate_and_export_on_the_smoke_teacher(reference_run, tmp_path):
    recipes = ROOT / "recipes"
    res = subprocess.run([sys.executable, str(recipes / "student.py"), str(reference_run), "--preset", "smoke",
                          "--output-dir", str(tmp_path), "--run-name", "student"], env=_env(),
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    student = tmp_path / "student"
    report = (student / "report.md").read_text()
    assert "| joint_position |" in report and "Student vs teacher" in report
    ev = json.loads((student / "eval.json").read_text())
    assert ev["student"]["tracking_error"] > 0 and "tracking_error_ratio" in ev["student"]
    rows = _rows(student)
    assert (
        float(rows[0]["beta"]) == 1.0 and float(rows[-1]["beta"]) == 0.0
    )  # DAgger schedule ran out
    for run, kind in ((reference_run, "teacher"), (student, "student")):
        res = subprocess.run([sys.executable, str(recipes / "evaluate.py"), str(run), "--num-envs", "4",
                              "--seconds", "0.5", "--no-video", "--probe-seconds", "0.6",
                              "--probe-envs", "2"], env=_env(),
                             capture_output=True, text=True, timeout=600)  # fmt: skip
        assert res.returncode == 0, res.stderr[-3000:]
        assert json.loads((run / "evaluation" / "eval.json").read_text())["kind"] == kind
        # the held-command probes, for the teacher and the recurrent student: one row each
        probes = json.loads((run / "evaluation" / "command_response.json").read_text())
        assert [(r["cmd_vx"], r["cmd_vy"], r["cmd_wz"]) for r in probes] == list(PROBE_COMMANDS)
        report = (run / "evaluation" / "report.md").read_text().splitlines()
        assert sum(line.startswith("| (") for line in report) == len(PROBE_COMMANDS)
        assert (run / "evaluation" / "plots" / "command_response.png").stat().st_size > 10_000
        res = subprocess.run([sys.executable, str(recipes / "export.py"), str(run)], env=_env(),
                             capture_output=True, text=True, timeout=600)  # fmt: skip
        assert res.returncode == 0, res.stderr[-3000:]  # export_policy checks both files to 1e-5
        assert (run / "export" / f"{kind}.pt").is_file() and (
            run / "export" / f"{kind}.onnx"
        ).is_file()


def test_std_schedule_and_trust_region_follow_the_env_steps(reference_run):
    # smoke: 6 iterations of 64 × 16 = 1024 steps, std 0.1 → 0.05 over 4096 steps, δ = 0.02:
    # iteration k collects after 1024·(k − 1) steps, so std = 0.1 − 0.05·min(1, (k − 1) / 4)
    # and δ = 0.02·(0.1 / std)² (hand values)
    std = [0.1, 0.0875, 0.075, 0.0625, 0.05, 0.05]
    kl = [0.02, 0.0261224, 0.0355556, 0.0512, 0.08, 0.08]
    rows = _rows(reference_run)
    assert [float(r["action_std"]) for r in rows] == pytest.approx(std, rel=1e-5)
    assert [float(r["max_kl"]) for r in rows] == pytest.approx(kl, rel=1e-5)


def _wait_for_rows(proc, run: Path, n: int, timeout: float = 300) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if (run / "metrics.csv").exists() and len(_rows(run)) >= n:
            return
        time.sleep(0.02)
    assert proc.poll() is None, "the smoke run finished before the signal"


def test_sigterm_checkpoints_and_resume_equals_the_uninterrupted_run(reference_run, tmp_path):
    from torchrl_cmdp.training.checkpoint import load_checkpoint
    from torchrl_cmdp.training.runs import RunFolder

    run = tmp_path / "stopped"
    proc = subprocess.Popen(_cmd("--output-dir", str(tmp_path), "--run-name", "stopped"),
                            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    _wait_for_rows(proc, run, 3)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert f"--resume {run}" in err and "SIGTERM" in err
    done = len(_rows(run))
    assert 3 <= done < 6 and not (run / "eval.json").exists()
    # the iteration that was running finished and is in the checkpoint (not the every-2 one)
    assert load_checkpoint(run / "checkpoints" / "latest.pt")["iteration"] == done
    # while another process writes the run, a resume is refused in one line
    holder = RunFolder(run)
    holder.lock()
    res = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run)], env=_env(),
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    holder.unlock()
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "being written by another process" in lines[0], res.stderr[-1000:]
    res = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run)], env=_env(),
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    _assert_same_metrics(reference_run, run)


def _corrupting_optimiser(monkeypatch, corrupt_calls):
    """Patches the recipe's make_optimiser: after the policy step of the given calls (1-based),
    one actor weight becomes NaN. Returns (module, record of actor states before each call)."""
    import copy

    import torch

    sys.path.insert(0, str(ROOT / "recipes"))
    import ipo_teacher

    real, seen = ipo_teacher.make_optimiser, []

    def patched(cfg, actor, *rest):
        loss, updater, policy_costs = real(cfg, actor, *rest)
        step = updater.step

        def corrupted(batch):
            seen.append(copy.deepcopy(actor.state_dict()))
            info = step(batch)
            if len(seen) in corrupt_calls:
                with torch.no_grad():
                    next(actor.parameters()).view(-1)[0] = float("nan")
            return info

        updater.step = corrupted
        return loss, updater, policy_costs

    monkeypatch.setattr(ipo_teacher, "make_optimiser", patched)
    return ipo_teacher, seen


def test_a_nan_injected_into_the_actor_is_rolled_back_and_counted(tmp_path, monkeypatch):
    import torch

    recipe, seen = _corrupting_optimiser(monkeypatch, {3})
    run = recipe.main(["--preset", "smoke", "--video", "false", "--output-dir", str(tmp_path),
                       "--run-name", "nan"])  # fmt: skip
    counts = [float(r["nonfinite_updates"]) for r in _rows(run)]
    assert counts == [0, 0, 1, 1, 1, 1]
    # the 4th update started from exactly the parameters the 3rd started from (but the std,
    # which the smoke preset's schedule sets before each collection)
    for k, v in seen[2].items():
        assert "state_independent_scale" in k or torch.equal(seen[3][k], v), k
    from torchrl_cmdp.training.checkpoint import load_checkpoint

    actor = load_checkpoint(run / "checkpoints" / "latest.pt")["actor"]
    assert all(torch.isfinite(v).all() for v in actor.values() if v.is_floating_point())


def test_non_finite_updates_in_a_row_stop_the_run_with_the_last_finite_checkpoint(
    tmp_path, monkeypatch
):
    import torch

    recipe, _ = _corrupting_optimiser(monkeypatch, {2, 3, 4, 5, 6})
    with pytest.raises(SystemExit, match="iteration 3: 2 updates in a row left non-finite"):
        recipe.main(["--preset", "smoke", "--video", "false", "--output-dir", str(tmp_path),
                     "--run-name", "nan", "--max-nonfinite-updates", "2"])  # fmt: skip
    from torchrl_cmdp.training.checkpoint import load_checkpoint

    ck = load_checkpoint(tmp_path / "nan" / "checkpoints" / "latest.pt")
    assert all(torch.isfinite(v).all() for v in ck["actor"].values() if v.is_floating_point())


def test_student_sigterm_and_resume_equals_the_uninterrupted_distillation(reference_run, tmp_path):
    student = ROOT / "recipes" / "student.py"

    def cmd(name, *extra):
        return [sys.executable, str(student), str(reference_run), "--preset", "smoke",
                "--output-dir", str(tmp_path), "--run-name", name, *extra]  # fmt: skip

    ref = subprocess.run(cmd("whole"), env=_env(), capture_output=True, text=True, timeout=600)
    assert ref.returncode == 0, ref.stderr[-3000:]
    run = tmp_path / "stopped"
    proc = subprocess.Popen(cmd("stopped"), env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    _wait_for_rows(proc, run, 1)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    done = len(_rows(run))
    assert 1 <= done < 4 and not (run / "eval.json").exists()
    res = subprocess.run([sys.executable, str(student), "--resume", str(run)], env=_env(),
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"at iteration {done} " in res.stdout, res.stdout[-2000:]
    assert len(_rows(run)) == 4
    _assert_same_metrics(tmp_path / "whole", run)


def test_init_from_with_a_changed_constraint_set_records_the_lineage(reference_run, tmp_path):
    """Continue the reference run (all 11) with 2 of its constraints and a tighter limit, then
    continue that with a third constraint whose limit the policy already violates: the critic
    gets one head per constraint, the new head is fitted before the first update, nothing turns
    NaN, and each run's config.json says what changed."""
    from torchrl_cmdp.training.checkpoint import load_checkpoint

    common = ["--budget-steps", "1024", "--eval-envs", "2", "--video", "false"]
    runs = {
        "fewer": (reference_run, ["--constraints", "body_contact", "gait_pattern",
                                  "--limit", "gait_pattern=0.2"]),
        "more": (tmp_path / "fewer", ["--constraints", "body_contact", "gait_pattern",
                                      "contact_velocity", "--limit", "gait_pattern=0.2",
                                      "--limit", "contact_velocity=0.001"]),
    }  # fmt: skip
    out = {}
    for name, (parent, extra) in runs.items():
        res = subprocess.run(_cmd("--output-dir", str(tmp_path), "--run-name", name,
                                  "--init-from", str(parent), *common, *extra), env=_env(),
                             capture_output=True, text=True, timeout=300)  # fmt: skip
        assert res.returncode == 0, res.stderr[-2000:]
        out[name] = res.stdout
    fewer = json.loads((tmp_path / "fewer" / "config.json").read_text())["lineage"]
    assert fewer["parent"] == str(reference_run) and fewer["constraints_added"] == []
    assert set(fewer["constraints_removed"]) == {
        "joint_position", "joint_velocity", "joint_torque", "com_frame", "orthogonal_velocity",
        "contact_velocity", "foot_clearance", "foot_height", "symmetry",
    }  # fmt: skip
    assert fewer["limits_changed"] == {"gait_pattern": [0.25, 0.2]}
    more = json.loads((tmp_path / "more" / "config.json").read_text())["lineage"]
    assert more["constraints_added"] == ["contact_velocity"] and more["constraints_removed"] == []
    assert more["limits_changed"] == {} and more["parent_iteration"] >= 1
    assert "fitted the new cost-critic heads ['contact_velocity']" in out["more"]
    assert "fitted the new cost-critic heads" not in out["fewer"]
    for name, k in (("fewer", 2), ("more", 3)):
        heads = load_checkpoint(tmp_path / name / "checkpoints" / "latest.pt")["cost_value"]
        w = next(v for key, v in heads.items() if key.endswith("heads.weight"))
        assert w.shape[0] == k
        rows = _rows(tmp_path / name)
        assert rows and all(float(r["nonfinite_updates"]) == 0 for r in rows)
        assert all(c in rows[-1] for c in ("cost/body_contact", "cost/gait_pattern"))
    assert float(_rows(tmp_path / "more")[-1]["cost/contact_velocity"]) > 0.001  # violated


def test_a_reward_only_run_continues_under_constraints_and_the_continued_run_resumes(
    reference_run, tmp_path
):
    """The engineering loop's two routes: a reward-only run with costs as weighted rewards
    (``--cost-rewards``), then an IPO run continuing it with a constraint — every head fresh (the
    reward-only parent never fitted its cost critic) and fitted before the first update; that
    continued run, killed after a checkpoint and resumed, ends where the uninterrupted one does."""
    from torchrl_cmdp.training.checkpoint import load_checkpoint

    small = ["--eval-envs", "2", "--video", "false", "--probe-envs", "1"]
    res = subprocess.run(_cmd("--output-dir", str(tmp_path), "--run-name", "ro", "--init-from",
                              str(reference_run), "--algorithm", "trpo", "--budget-steps", "2048",
                              "--cost-rewards", "gait_pattern=2", *small), env=_env(),
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    ro = _rows(tmp_path / "ro")
    for r in ro:  # the penalty is −2 × the gait cost, logged as a reward term
        assert math.isclose(float(r["reward/cost_penalty"]), -2 * float(r["cost/gait_pattern"]),
                            rel_tol=1e-4, abs_tol=1e-6)  # fmt: skip
    assert float(ro[-1]["cost/gait_pattern"]) > 0
    child = ["--init-from", str(tmp_path / "ro"), "--constraints", "gait_pattern",
             "--symmetry", "false", "--budget-steps", str(64 * 16 * 4), *small]  # fmt: skip
    res = subprocess.run(_cmd("--output-dir", str(tmp_path), "--run-name", "ipo", *child),
                         env=_env(), capture_output=True, text=True, timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert "fitted the new cost-critic heads ['gait_pattern']" in res.stdout
    lineage = json.loads((tmp_path / "ipo" / "config.json").read_text())["lineage"]
    assert (
        lineage["parent"] == str(tmp_path / "ro")
        and "body_contact" in lineage["constraints_removed"]
    )
    parent_heads = load_checkpoint(tmp_path / "ro" / "checkpoints" / "latest.pt")["cost_value"]
    heads = load_checkpoint(tmp_path / "ipo" / "checkpoints" / "latest.pt")["cost_value"]
    w = next(k for k in heads if k.endswith("heads.weight"))
    assert heads[w].shape[0] == 1 and parent_heads[w].shape[0] == 10
    assert all(float(r["nonfinite_updates"]) == 0 for r in _rows(tmp_path / "ipo"))

    run = tmp_path / "killed"
    proc = subprocess.Popen(_cmd("--output-dir", str(tmp_path), "--run-name", "killed", *child),
                            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if (run / "checkpoints" / "latest.pt").exists() and len(_rows(run)) >= 2:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the continued run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    at = load_checkpoint(run / "checkpoints" / "latest.pt")["iteration"]
    res = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run)], env=_env(),
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"at iteration {at} " in res.stdout and "fitted the new" not in res.stdout
    _assert_same_metrics(tmp_path / "ipo", run)
