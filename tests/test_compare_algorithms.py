"""benchmarks/compare_algorithms.py: its statistics against hand-computed values, and a smoke
comparison that writes every output and, run again, reuses its finished runs."""

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import compare_algorithms as ca  # noqa: E402


def test_iqm_cuts_a_quarter_from_each_end():
    assert ca.iqm([1, 2, 3, 100]) == 2.5  # the middle two
    assert ca.iqm([5, 1, 3, 2, 4, 1000, -1000, 0]) == 2.5  # sorted middle four: 1, 2, 3, 4
    assert ca.iqm([1.0, 2.0, 6.0]) == 3.0  # 25 % of 3 rounds down to none cut: the mean


def test_bootstrap_interval_by_hand():
    # two values: a resample's IQM (= its mean, nothing cut from 2) is 0, 0.5 or 1 with
    # probabilities 1/4, 1/2, 1/4, so the 2.5 % and 97.5 % percentiles are 0 and 1
    assert ca.iqm_interval([0.0, 1.0], resamples=4000) == (0.0, 1.0)
    assert ca.iqm_interval([0.3, 0.3, 0.3]) == (0.3, 0.3)
    lo, hi = ca.iqm_interval(np.arange(20.0))
    assert lo < ca.iqm(np.arange(20.0)) < hi and hi - lo < 10
    assert ca.summary([0.25]) == "0.25"


def test_plan_gives_every_algorithm_its_first_seed_first():
    names = [r.name for r in ca.plan(False, list(ca.SEEDS), sensitivity=True)]
    assert names[:6] == [f"{a}_s0" for a in ca.SEEDS]
    assert sum(n.startswith("cpo_s") for n in names) == 3 and "trpo_s1" not in names
    assert "ipo-trpo_alpha0_s0" in names and "ipo-trpo_torque_x2_s0" in names


def test_smoke_comparison_writes_every_output_and_reuses_finished_runs(tmp_path, monkeypatch,
                                                                       capsys):  # fmt: skip
    monkeypatch.setenv("BENCH_RESULTS_DIR", str(tmp_path))
    ca.main(["--smoke"])
    out = tmp_path / "compare"
    for f in ("runs.csv", "algorithms.md", "curves.png"):
        assert (out / f).is_file(), f
    text = (out / "algorithms.md").read_text()
    assert "| ipo-trpo | 1 |" in text and "| p3o | 1 |" in text and "## Time" in text
    started = {r: json.loads((out / "runs" / r / "config.json").read_text())["started"]
               for r in ("ipo-trpo_s0", "p3o_s0")}  # fmt: skip
    capsys.readouterr()
    ca.main(["--smoke"])  # again: nothing retrained
    assert "ipo-trpo_s0: reused" in capsys.readouterr().out
    for r, t in started.items():
        assert json.loads((out / "runs" / r / "config.json").read_text())["started"] == t
