"""Line coverage of the test suite per package, and the public API the tests never run.

Runs the README's test command under ``pytest-cov`` (``coverage.py``), then writes
``benchmarks/results/coverage/coverage.md`` and ``coverage.csv``: covered / statements per
package (``torchrl_cmdp`` and its sub-packages, ``envs``, ``legged``), and every public function,
method or class of the library (no leading underscore) none of whose body lines ran.

Functions compiled by numba (``envs/_cost_kernel.py``, ``envs/_task_kernel.py``) run as machine
code, so coverage.py cannot see them; they are listed apart (their numpy references are covered,
and ``tests/test_task_kernel.py`` / ``tests/test_cost_kernel.py`` compare the two).

Usage (``make coverage`` installs pytest-cov and runs this):
    python benchmarks/coverage_report.py            # the suite under coverage, then the report
    python benchmarks/coverage_report.py --no-run   # the report of the last run's coverage.json
    python benchmarks/coverage_report.py -- -x      # extra pytest arguments after --
"""

from __future__ import annotations

import argparse
import ast
import csv
import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "coverage"
PACKAGES = ("torchrl_cmdp", "envs", "legged")
#: modules whose functions numba compiles (invisible to coverage.py)
COMPILED = ("envs/_cost_kernel.py", "envs/_task_kernel.py")


def package_of(path: str) -> str:
    """``torchrl_cmdp/optim/cpo.py`` → ``torchrl_cmdp.optim``; ``envs/core.py`` → ``envs``."""
    parts = Path(path).parts
    if parts[0] == "torchrl_cmdp" and len(parts) > 2:
        return ".".join(parts[:2])
    return parts[0]


def public_defs(source: str) -> list[tuple[str, set[int]]]:
    """``(qualified name, body line numbers)`` of each public function, method and class."""
    out: list[tuple[str, set[int]]] = []

    def visit(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                if child.name.startswith("_"):
                    continue
                name = f"{prefix}{child.name}"
                body = child.body
                # a docstring is not executable code of the body
                if (
                    body
                    and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)
                ):
                    body = body[1:]
                lines = {n.lineno for stmt in body for n in ast.walk(stmt) if hasattr(n, "lineno")}
                if isinstance(child, ast.ClassDef):
                    visit(child, f"{name}.")
                    lines = set()  # a class counts through its methods
                elif lines:
                    out.append((name, lines))

    visit(ast.parse(source), "")
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--no-run", action="store_true", help="report the last run's coverage.json")
    p.add_argument("pytest_args", nargs="*", help="extra pytest arguments (after --)")
    args = p.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    data_file = OUT / "coverage.json"
    if not args.no_run:
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
               *(f"--cov={pkg}" for pkg in PACKAGES), "--cov-report", f"json:{data_file}",
               *args.pytest_args]  # fmt: skip
        rc = subprocess.run(cmd, cwd=ROOT).returncode
        if rc:  # the coverage of a red suite is still worth reading, but say so
            print(f"coverage_report: pytest exited with {rc} (failing tests); reporting anyway")
    files = json.loads(data_file.read_text())["files"]
    totals: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    unexercised: list[str] = []
    for path, info in sorted(files.items()):
        if path in COMPILED:
            continue
        s = info["summary"]
        totals[package_of(path)][0] += s["covered_lines"]
        totals[package_of(path)][1] += s["num_statements"]
        if path.startswith("torchrl_cmdp/"):
            ran = set(info["executed_lines"])
            code = set(info["executed_lines"]) | set(info["missing_lines"])
            for name, lines in public_defs((ROOT / path).read_text()):
                if (lines & code) and not (lines & ran):
                    unexercised.append(f"{path}:{name}")
    rows = [(pkg, c, n, c / n if n else 1.0) for pkg, (c, n) in sorted(totals.items())]
    with open(OUT / "coverage.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["package", "covered_lines", "statements", "coverage"])
        w.writerows([(pkg, c, n, f"{r:.3f}") for pkg, c, n, r in rows])
    md = [
        "# Test coverage",
        "",
        "Command: `make coverage` (= `python benchmarks/coverage_report.py` after installing "
        "pytest-cov): the README's test command (`pytest -q`, slow tests excluded) under "
        "coverage.py. Lines of code per package (docstrings and blank lines are not statements).",
        "",
        "| package | covered | statements | coverage |",
        "|---|---|---|---|",
        *(f"| `{pkg}` | {c} | {n} | {r:.1%} |" for pkg, c, n, r in rows),
        "",
        f"Not counted: {', '.join(f'`{c}`' for c in COMPILED)} (numba-compiled; compared with "
        "their numpy references by tests/test_task_kernel.py and tests/test_cost_kernel.py).",
        "",
        f"Public functions and methods of `torchrl_cmdp` that no test runs: {len(unexercised)}",
        "",
        *(f"- `{u}`" for u in unexercised),
    ]
    (OUT / "coverage.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
