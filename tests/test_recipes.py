"""The README's main job runs end to end (a tiny setting)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_cmdp_demo_runs_end_to_end():
    out = subprocess.run(
        [
            sys.executable,
            "recipes/cmdp_demo.py",
            "--iterations",
            "2",
            "--num-envs",
            "8",
            "--steps-per-iteration",
            "16",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [line for line in out.stdout.splitlines() if line.strip()]
    assert lines[-1].startswith("2 iterations, 256 env steps")
    # header + limits + one row per iteration with 11 constraint columns (10 measured + symmetry)
    rows = [line.split() for line in lines if line.split()[0] in ("0", "1")]
    assert len(rows) == 2 and all(len(r) == 4 + 11 for r in rows)
    assert all(0 <= float(r[-1]) < 10 for r in rows)  # the symmetry cost, rad


def test_every_recipe_help_lists_its_flags():
    # argparse %-formats help text: a docstring with "17% more" once broke --help
    for script, flag in (
        ("recipes/ipo_teacher.py", "--critic-epochs"),
        ("recipes/student.py", "--budget-minutes"),
        ("recipes/evaluate.py", "--probe-seconds"),
        ("recipes/export.py", "run_dir"),
    ):
        out = subprocess.run([sys.executable, script, "--help"], cwd=ROOT, capture_output=True,
                             text=True, timeout=120)  # fmt: skip
        assert out.returncode == 0, (script, out.stderr[-1000:])
        assert flag in out.stdout, script


def test_teacher_config_errors_are_one_line_naming_the_field(tmp_path):
    cases = {
        ("--budget-minutes", "-3"): "TeacherConfig.budget_minutes: must be ≥ 0",
        ("--probe-envs", "0"): "TeacherConfig.probe_envs: must be an integer ≥ 1",
        ("--probe-seconds", "2", "--probe-settle-s", "2"): "TeacherConfig.probe_settle_s",
        ("--probe-seconds", "nan"): "TeacherConfig.probe_seconds: must be > 0",
        ("--gamma", "1.0"): "TeacherConfig.gamma: must lie in (0, 1)",
        ("--algorithm", "sac"): "TeacherConfig.algorithm: must be one of",
    }
    for args, message in cases.items():
        out = subprocess.run([sys.executable, "recipes/ipo_teacher.py", *args, "--output-dir",
                              str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                             timeout=120)  # fmt: skip
        assert out.returncode != 0, args
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, out.stderr[-500:])
    assert not any(tmp_path.iterdir())  # refused before a run folder was made
