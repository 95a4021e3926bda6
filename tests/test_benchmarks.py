"""The benchmark scripts run (tiny settings, results to a temporary folder) and write CSV + PNG + MD.

Their figures are not asserted here: speed belongs in the benchmarks themselves.
"""

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "update_time": ["--quick", "--batch", "512", "--threads", "1"],
    "env_throughput": ["--steps", "3", "--rounds", "1", "--threads", "1", "--num-envs", "16"],
    "ground_representation": ["--seeds", "1", "--steps", "20"],
    "rough_vs_flat": ["--num-envs", "4", "--steps", "2", "--rounds", "1", "--threads", "1"],
    "terrain_ceiling": [
        "--runs",
        "benchmarks/results/teacher_default/v7_seed2",
        "--num-envs",
        "4",
        "--seconds",
        "0.5",
        "--stages",
        "1",
    ],
    "cost_critic": ["--iters", "2", "--frames", "12800", "--tail", "50", "--threads", "1"],
    "iteration_profile": [
        "--iterations",
        "5",
        "--num-envs",
        "16",
        "--steps-per-iteration",
        "8",
        "--extra",
        "--critic-epochs",
        "1",
    ],  # fmt: skip
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_benchmark_script_writes_its_three_outputs(name, tmp_path):
    env = {**os.environ, "BENCH_RESULTS_DIR": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, f"benchmarks/{name}.py", *CASES[name]],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    for ext in ("csv", "png", "md"):
        path = tmp_path / f"{name}.{ext}"
        assert path.exists() and path.stat().st_size > 0, path
    assert "## Command" in (tmp_path / f"{name}.md").read_text()


def test_iteration_profile_medians_and_update_share_hand_values(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from iteration_profile import profile

    run = tmp_path / "run"
    run.mkdir()
    cols = ["iteration", "env_steps", "collect_s", "gae_s", "policy_step_s", "critic_fit_s",
            "normalizer_s", "log_s", "eval_s"]  # fmt: skip
    rows = [[i, 100 * i, 1.0 + i % 2, 0.1, 0.3, 0.5, 0.0, 0.1, ""] for i in range(1, 8)]
    rows[4][-1] = 9.0  # a periodic evaluation: reported apart, not in the iteration
    (run / "metrics.csv").write_text(
        "\n".join([",".join(cols)] + [",".join(map(str, r)) for r in rows]) + "\n"
    )
    out = profile(run, skip=2)  # iterations 3..7: collect 2, 1, 2, 1, 2 s → median 2
    assert out["iterations"] == 5 and out["collect_s"] == 2.0
    assert math.isclose(out["iteration_s"], 2.0 + 0.1 + 0.3 + 0.5 + 0.0 + 0.1)
    assert math.isclose(out["update_share"], 0.9 / 3.0)
    assert math.isclose(out["steps_per_s"], 100 / 3.0) and out["periodic_eval_s"] == 9.0
