"""Export a run's policy (teacher actor or GRU student) to TorchScript and ONNX for deployment.

    python recipes/export.py RUN_DIR            # → RUN_DIR/export/{teacher|student}.{pt,onnx}

Both files are checked against the PyTorch module (max |Δ| ≤ 1e-5) before this returns; see
:mod:`torchrl_cmdp.training.export` for the input/output layout (the student carries its GRU state).
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")

from legged.runs import load_run  # noqa: E402
from legged.teacher import task_layout  # noqa: E402
from torchrl_cmdp.training.checkpoint import CheckpointError  # noqa: E402
from torchrl_cmdp.training.configs import OneLineArgumentParser  # noqa: E402
from torchrl_cmdp.training.export import StudentPolicy, TeacherPolicy, export_policy  # noqa: E402


def main(argv: list[str] | None = None) -> dict[str, Path]:
    p = OneLineArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    args = p.parse_args(argv)
    if not (args.run_dir / "config.json").is_file():
        raise SystemExit(f"error: {args.run_dir} is not a run folder (no config.json)")
    kind, tcfg, actor, *_ = load_run(args.run_dir)
    layout = task_layout(tcfg)
    policy = TeacherPolicy(actor) if kind == "teacher" else StudentPolicy(actor)
    paths = export_policy(
        policy,
        args.run_dir / "export" / kind,
        obs_dim=layout.obs_dim,
        privileged_dim=layout.priv_dim,
    )
    for k, v in paths.items():
        print(f"{k}: {v}")
    return paths


if __name__ == "__main__":
    try:
        main()
    except (CheckpointError, FileNotFoundError) as err:
        raise SystemExit(f"error: {err}") from None
