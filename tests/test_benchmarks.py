"""The benchmark scripts run (tiny settings, results to a temporary folder) and write CSV + PNG + MD.

Their figures are not asserted here: speed belongs in the benchmarks themselves.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "update_time": ["--quick"],
    "env_throughput": ["--steps", "3", "--rounds", "1"],
    "cost_critic": ["--iters", "2", "--frames", "12800", "--tail", "50"],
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
