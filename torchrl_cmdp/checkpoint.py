"""Atomic checkpoints with clear errors, and the run metadata every run records.

A checkpoint is one ``torch.save`` file written to a temporary name in the same folder, flushed
and ``fsync``-ed, then renamed over the target (``os.replace`` is atomic on POSIX), so a run
killed mid-write leaves the previous checkpoint intact. :func:`load_checkpoint` turns torch's
internal unpickling errors on a corrupt or truncated file into a :class:`CheckpointError` that
names the file and what to do.

Example:
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> save_checkpoint(d / "latest.pt", {"iteration": 3})
    >>> load_checkpoint(d / "latest.pt", required=["iteration"])["iteration"]
    3
"""

from __future__ import annotations

import io
import os
import pickle
import platform
import subprocess
import sys
import zipfile
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import torch

FORMAT = "torchrl_cmdp.checkpoint/1"

__all__ = ["CheckpointError", "load_checkpoint", "run_metadata", "save_checkpoint"]


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, corrupt, truncated or not one of ours."""


def save_checkpoint(path: str | Path, state: Mapping[str, Any]) -> Path:
    """Writes ``state`` to ``path`` atomically (temp file + fsync + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "state": dict(state)}, buf)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(buf.getbuffer())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    # The rename itself is durable once the directory entry is flushed.
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    return path


def load_checkpoint(path: str | Path, *, required: Iterable[str] = ()) -> dict[str, Any]:
    """Reads a :func:`save_checkpoint` file; raises :class:`CheckpointError` with the reason."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist.")
    size = path.stat().st_size
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except (
        RuntimeError,
        EOFError,
        OSError,
        ValueError,
        pickle.UnpicklingError,
        zipfile.BadZipFile,
        AttributeError,
        ImportError,
        IndexError,
        KeyError,
        TypeError,
    ) as err:
        raise CheckpointError(
            f"checkpoint {path} ({size} bytes) is corrupt or truncated and cannot be read "
            f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}). "
            "Resume from an earlier checkpoint or start a new run."
        ) from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(
            f"checkpoint {path} is not a torchrl_cmdp checkpoint (expected format {FORMAT!r})."
        )
    state = blob["state"]
    missing = [k for k in required if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks the entries {missing}.")
    return state


_PACKAGES = (
    "torch",
    "torchrl",
    "tensordict",
    "mujoco",
    "dm_control",
    "numpy",
    "scipy",
    "gymnasium",
)


def _git(*args: str, cwd: Path) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def run_metadata(repo: str | Path | None = None) -> dict[str, Any]:
    """Package versions, Python, platform, command line and git commit (``dirty`` if edited)."""
    repo = Path(repo) if repo is not None else Path(__file__).resolve().parents[1]
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    commit = _git("rev-parse", "HEAD", cwd=repo)
    status = _git("status", "--porcelain", "--untracked-files=no", cwd=repo)
    return {
        "versions": versions,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "command": sys.argv,
        "git_commit": commit,
        "git_dirty": bool(status) if status is not None else None,
    }
