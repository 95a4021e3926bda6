"""Export a run's policy (teacher actor or GRU student) to TorchScript and ONNX for deployment.

    python recipes/export.py RUN_DIR            # → RUN_DIR/export/{teacher|student}.{pt,onnx}

Both files are checked against the PyTorch module (max |Δ| ≤ 1e-5) before this returns; see
:mod:`torchrl_cmdp.export` for the input/output layout (the student carries its GRU state).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")

from evaluate import load_run  # noqa: E402
from ipo_teacher import make_env  # noqa: E402

from torchrl_cmdp.export import StudentPolicy, TeacherPolicy, export_policy  # noqa: E402


def main(argv: list[str] | None = None) -> dict[str, Path]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    args = p.parse_args(argv)
    kind, tcfg, actor, *_ = load_run(args.run_dir)
    core = make_env(tcfg, 1, 0).base_env.core
    policy = TeacherPolicy(actor) if kind == "teacher" else StudentPolicy(actor)
    paths = export_policy(
        policy, args.run_dir / "export" / kind, obs_dim=core.obs_dim, privileged_dim=core.priv_dim
    )
    for k, v in paths.items():
        print(f"{k}: {v}")
    return paths


if __name__ == "__main__":
    main()
