"""Mutation testing of the paper's math: run mutmut, then count killed / survived / equivalent
mutants per module.

The mutated modules and the tests each mutant is run against are configured in
``pyproject.toml`` (``[tool.mutmut]``); mutmut traces which tests reach which function in a clean
first run and runs only those per mutant. Survivors that cannot change behaviour are listed with
a one-line reason in ``benchmarks/results/mutation/equivalent.txt`` (``<mutant name>  <reason>``)
and counted as equivalent. Writes ``mutation.csv``, ``mutation.md`` and ``mutation.png`` there,
and ``survivors.txt`` (each surviving non-equivalent mutant's diff).

Usage (``make mutation`` installs mutmut and runs this):
    python benchmarks/mutation_report.py            # mutmut run, then the report
    python benchmarks/mutation_report.py --no-run   # the report of the last run
    python benchmarks/mutation_report.py --modules torchrl_cmdp.optim.cpo   # re-measure these
        # modules only; the other modules keep their rows of the committed mutation.csv

Each module's row records the commit it was measured at (``-dirty`` with uncommitted edits).
"""

from __future__ import annotations

import argparse
import csv
import re
import shutil
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "mutation"
MUTMUT = [sys.executable, "-m", "mutmut"]
#: mutmut's statuses, grouped as the report counts them
KILLED = {"killed", "timeout", "segfault"}
SURVIVED = {"survived", "no tests", "suspicious"}


def module_of(mutant: str) -> str:
    """``torchrl_cmdp.thresholds.xǁAdaptiveThresholdǁforward__mutmut_7`` → ``torchrl_cmdp.thresholds``."""
    head = mutant.split("__mutmut_")[0]
    parts = head.split(".")
    while parts and (parts[-1].startswith("x_") or "ǁ" in parts[-1]):
        parts.pop()
    return ".".join(parts)


def read_results() -> dict[str, str]:
    out = subprocess.run([*MUTMUT, "results", "--all", "true"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout  # fmt: skip
    found = re.findall(r"^\s*(\S+__mutmut_\d+): (.+?)\s*$", out, flags=re.M)
    return dict(found)


def read_equivalent() -> dict[str, str]:
    path = OUT / "equivalent.txt"
    if not path.is_file():
        return {}
    rows = [
        ln.split(None, 1) for ln in path.read_text().splitlines() if ln.strip() and ln[0] != "#"
    ]
    return {r[0]: (r[1] if len(r) > 1 else "") for r in rows}


def git_commit() -> str:
    """The tree's commit, ``-dirty`` when it has uncommitted edits (the report itself aside)."""
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                         text=True).stdout.strip()  # fmt: skip
    dirty = subprocess.run(["git", "status", "--porcelain", "--", ".", ":!benchmarks/results"],
                           cwd=ROOT, capture_output=True, text=True).stdout.strip()  # fmt: skip
    return rev + ("-dirty" if dirty else "")


def read_rows() -> list[dict]:
    """The committed ``mutation.csv`` (modules measured earlier)."""
    path = OUT / "mutation.csv"
    if not path.is_file():
        return []
    with open(path) as f:
        return [{**r, **{k: int(r[k]) for k in ("killed", "survived", "equivalent", "total")},
                 "score": float(r["score"]), "commit": r.get("commit") or "?"}
                for r in csv.DictReader(f)]  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--no-run", action="store_true", help="report the last run only")
    p.add_argument("--modules", nargs="+", metavar="MODULE",
                   help="run only these modules' mutants (e.g. envs.constraints); keep the rest")  # fmt: skip
    args = p.parse_args(argv)
    if not args.no_run:
        # a clean start: mutmut keeps a module it copied unmutated (not in only_mutate then) as
        # "unmodified" after it is added, and its cached test map misses the new modules' tests
        shutil.rmtree(ROOT / "mutants", ignore_errors=True)
        names = [f"{m}.*" for m in args.modules or ()]  # mutmut matches mutant names by pattern
        (ROOT / "mutants").mkdir()
        (ROOT / "mutants" / "measured_commit.txt").write_text(git_commit())
        subprocess.run([*MUTMUT, "run", *names], cwd=ROOT, check=True)
    results, equivalent = read_results(), read_equivalent()
    # mutants this run did not check (another module's, with --modules) keep their last rows
    results = {n: s for n, s in results.items() if s != "not checked"}
    if args.modules:
        results = {n: s for n, s in results.items() if module_of(n) in args.modules}
    counts: dict[str, Counter] = defaultdict(Counter)
    survivors = []
    for name, status in sorted(results.items()):
        kind = ("killed" if status in KILLED else "equivalent" if name in equivalent
                else "survived" if status in SURVIVED else status)  # fmt: skip
        counts[module_of(name)][kind] += 1
        if kind == "survived":
            survivors.append(name)
    OUT.mkdir(parents=True, exist_ok=True)
    kinds = ["killed", "survived", "equivalent"]
    stamp = ROOT / "mutants" / "measured_commit.txt"  # the tree the mutants were made from
    commit = stamp.read_text() if stamp.is_file() else git_commit()
    rows = [{"module": m, **{k: c[k] for k in kinds}, "total": sum(c.values()),
             "score": c["killed"] / max(1, c["killed"] + c["survived"]), "commit": commit}
            for m, c in sorted(counts.items())]  # fmt: skip
    kept = [r for r in read_rows() if r["module"] not in counts]  # as last measured
    if kept:
        old_survivors = (
            (OUT / "survivors.txt").read_text() if (OUT / "survivors.txt").is_file() else ""
        )
        survivors_kept = [b for b in old_survivors.split("\n\n") if b.strip()
                          and not any(f" {m}." in b or b.startswith(m) for m in counts)]  # fmt: skip
        rows = sorted(rows + kept, key=lambda r: r["module"])
    else:
        survivors_kept = []
    with open(OUT / "mutation.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["module", *kinds, "total", "score", "commit"])
        w.writeheader()
        w.writerows(rows)
    lines = ["# Mutation testing", "", "Command: `make mutation` (= `python benchmarks/mutation_report.py`"
             " after installing mutmut); modules and tests: `[tool.mutmut]` in pyproject.toml. Score ="
             " killed / (killed + survived); equivalent mutants (`equivalent.txt`, one reason each)"
             " are left out of it.", "", "| module | killed | survived | equivalent | score | commit |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| `{r['module']}` | {r['killed']} | {r['survived']} | {r['equivalent']} | "
              f"{r['score']:.2f} | {r['commit']} |" for r in rows]  # fmt: skip
    n_surv = sum(int(r["survived"]) for r in rows)
    lines += ["", f"Surviving non-equivalent mutants: {n_surv} (diffs in `survivors.txt`). Each "
              "module's row was measured at the commit in `mutation.csv`."]  # fmt: skip
    (OUT / "mutation.md").write_text("\n".join(lines) + "\n")
    diffs = [subprocess.run([*MUTMUT, "show", s], cwd=ROOT, capture_output=True, text=True).stdout
             for s in survivors]  # fmt: skip
    (OUT / "survivors.txt").write_text("\n\n".join([*survivors_kept, *diffs]))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 0.45 * len(rows) + 1.2))
    left = [0] * len(rows)
    for kind, color in zip(kinds, ("tab:green", "tab:red", "tab:gray")):
        vals = [r[kind] for r in rows]
        ax.barh([r["module"] for r in rows], vals, left=left, color=color, label=kind)
        left = [a + b for a, b in zip(left, vals)]
    ax.set_xlabel("mutants")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(OUT / "mutation.png", dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
