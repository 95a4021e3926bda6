"""Atomic checkpoints that load without running code, with clear errors, and run metadata.

A checkpoint is one ``torch.save`` file written to a temporary name in the same folder, flushed
and ``fsync``-ed, then renamed over the target (``os.replace`` is atomic on POSIX), so a run
killed mid-write leaves the previous checkpoint intact; a write that fails (disk full, no
permission) removes its temporary file and raises :class:`CheckpointError`, the previous file
untouched.

**Loading never runs code.** Files are read with ``torch.load(weights_only=True)``, whose
unpickler builds only tensors and plain containers. So :func:`save_checkpoint` stores only those
(format 2): tensors, numbers, strings, ``None``, lists, tuples and dicts; NumPy arrays, NumPy
scalars, ``TensorDict`` carriers and dataclasses registered with :func:`register_dataclass` are
encoded into such containers on save and rebuilt on load. Anything else is refused at *save*
time with the path of the offending entry. Files of the older format 1 (which pickled NumPy
arrays) are read with an allowlist of NumPy's array and dtype types and the registered
dataclasses — still no arbitrary callable — with a one-line notice; ``python -m
torchrl_cmdp.training.checkpoint upgrade FILE...`` rewrites them as format 2. A file that needs any other
global (a pickle payload) is refused with a :class:`CheckpointError`; its payload never runs.

Example:
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = save_checkpoint(d / "latest.pt", {"iteration": 3, "queue": np.arange(4)})
    >>> back = load_checkpoint(d / "latest.pt", required=["iteration"])
    >>> back["iteration"], back["queue"].tolist()
    (3, [0, 1, 2, 3])
"""

from __future__ import annotations

import dataclasses
import io
import os
import pickle
import platform
import re
import subprocess
import sys
import zipfile
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

FORMAT = "torchrl_cmdp.checkpoint/2"  # (the format's name predates the training package)
#: formats :func:`load_checkpoint` reads (1: NumPy objects pickled as such)
LEGACY_FORMATS = ("torchrl_cmdp.checkpoint/1",)

__all__ = [
    "CheckpointError",
    "decode",
    "encode",
    "load_checkpoint",
    "register_dataclass",
    "rng_state",
    "run_metadata",
    "save_checkpoint",
    "state_from_tensor",
    "state_to_tensor",
    "set_rng_state",
]


def rng_state() -> dict:
    """The global torch and numpy generators' states (for a checkpoint: a resumed run draws the
    same numbers as an uninterrupted one)."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}


def set_rng_state(state: dict) -> None:
    """Restores :func:`rng_state`'s generators."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, corrupt, truncated, unsafe or not one of ours, or could not
    be written."""


# ----------------------------------------------------------------------------- plain encoding
_NDARRAY, _TENSORDICT, _DATACLASS = "__ndarray__", "__tensordict__", "__dataclass__"
_DATACLASSES: dict[str, type] = {}


#: entry-point group of the modules that register checkpointable dataclasses (a package lists
#: them in its metadata, e.g. ``[project.entry-points."torchrl_cmdp.checkpoint"]``), so the
#: library reads a package's state without knowing the package
ENTRY_POINT_GROUP = "torchrl_cmdp.checkpoint"  # (the group's name predates the training package)
_registrants_loaded = False


def _load_registrants() -> None:
    """Imports, once per process, every module listed under :data:`ENTRY_POINT_GROUP`."""
    global _registrants_loaded
    if _registrants_loaded:
        return
    _registrants_loaded = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            ep.load()
        except ImportError as err:  # a half-installed plugin must not stop unrelated loads
            print(f"notice: checkpoint types of {ep.value!r} not loaded: {err}", file=sys.stderr)


def register_dataclass(cls: type) -> type:
    """Lets instances of the dataclass ``cls`` be checkpointed (rebuilt by name on load, only
    from this registry). Usable as a class decorator."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"register_dataclass: {cls!r} is not a dataclass")
    _DATACLASSES[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return cls


def encode(obj: Any, where: str = "state") -> Any:
    """``obj`` as tensors and plain containers only (what ``weights_only`` loading accepts)."""
    from tensordict import TensorDictBase

    if isinstance(obj, np.generic):  # before the scalars: np.float64 is a float subclass
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str, torch.Tensor, torch.dtype)):
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError(f"save_checkpoint: {where} is a NumPy object array (not storable)")
        raw = np.frombuffer(np.ascontiguousarray(obj).tobytes(), dtype=np.uint8)
        return {_NDARRAY: torch.from_numpy(raw.copy()), "dtype": obj.dtype.str,
                "shape": list(obj.shape)}  # fmt: skip
    if isinstance(obj, TensorDictBase):
        return {
            _TENSORDICT: {k: encode(v, f"{where}[{k!r}]") for k, v in obj.items()},
            "batch_size": list(obj.batch_size),
        }
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        name = f"{type(obj).__module__}.{type(obj).__qualname__}"
        if name not in _DATACLASSES:
            raise TypeError(
                f"save_checkpoint: {where} is a {name}; register it with "
                "torchrl_cmdp.training.checkpoint.register_dataclass to store it"
            )
        fields = {f.name: encode(getattr(obj, f.name), f"{where}.{f.name}")
                  for f in dataclasses.fields(obj)}  # fmt: skip
        return {_DATACLASS: name, "fields": fields}
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"save_checkpoint: {where} has a key of type {type(k).__name__}")
            out[k] = encode(v, f"{where}[{k!r}]")
        return out
    if isinstance(obj, (list, tuple)):
        items = [encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return items if isinstance(obj, list) else tuple(items)
    raise TypeError(
        f"save_checkpoint: {where} is a {type(obj).__name__}, which a checkpoint cannot hold "
        "(tensors, numbers, strings, containers, NumPy arrays, TensorDicts and registered "
        "dataclasses only)"
    )


def decode(obj: Any) -> Any:
    """Inverse of :func:`encode`."""
    if isinstance(obj, dict):
        if _NDARRAY in obj and set(obj) == {_NDARRAY, "dtype", "shape"}:
            raw = obj[_NDARRAY].numpy().tobytes()
            return np.frombuffer(raw, dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
        if _TENSORDICT in obj and set(obj) == {_TENSORDICT, "batch_size"}:
            from tensordict import TensorDict

            items = {k: decode(v) for k, v in obj[_TENSORDICT].items()}
            return TensorDict(items, batch_size=obj["batch_size"])
        if _DATACLASS in obj and set(obj) == {_DATACLASS, "fields"}:
            cls = _DATACLASSES.get(obj[_DATACLASS])
            if cls is None:
                raise CheckpointError(
                    f"checkpoint holds a {obj[_DATACLASS]}, which is not a registered dataclass "
                    f"(import the module that registers it, or list it under the entry-point "
                    f"group {ENTRY_POINT_GROUP!r}, before loading)"
                )
            return cls(**{k: decode(v) for k, v in obj["fields"].items()})
        return {k: decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(decode(v) for v in obj)
    return obj


def _legacy_globals() -> list:
    """NumPy's array/dtype types (what format-1 files pickled) and the registered dataclasses."""
    core = getattr(np, "_core", None) or np.core  # NumPy 2 / 1
    dtypes = [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")]
    dtypes = [d for d in dtypes if d is not np.dtypes.ObjectDType]
    return [core.multiarray._reconstruct, np.ndarray, np.dtype, *dtypes, *_DATACLASSES.values()]


# ----------------------------------------------------------------------------- save / load
def state_to_tensor(state: Any) -> torch.Tensor:
    """``state`` (anything :func:`encode` takes) as one uint8 tensor: a value every tensordict,
    pipe and Ray object store carries (a NumPy RNG's 128-bit integers are not), read back by
    :func:`state_from_tensor` without running code."""
    buf = io.BytesIO()
    torch.save(encode(state), buf)
    return torch.frombuffer(bytearray(buf.getbuffer()), dtype=torch.uint8)


def state_from_tensor(blob: torch.Tensor) -> Any:
    """Inverse of :func:`state_to_tensor` (``weights_only`` loading: no code runs)."""
    _load_registrants()
    raw = io.BytesIO(blob.contiguous().numpy().tobytes())
    return decode(torch.load(raw, map_location="cpu", weights_only=True))


def save_checkpoint(path: str | Path, state: Mapping[str, Any]) -> Path:
    """Writes ``state`` to ``path`` atomically (temp file + fsync + rename).

    Raises ``TypeError`` (naming the entry) for a value a checkpoint cannot hold, and
    :class:`CheckpointError` when the file cannot be written; the previous file is then intact.
    """
    path = Path(path)
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "state": encode(dict(state))}, buf)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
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
    except OSError as err:
        tmp.unlink(missing_ok=True)
        kept = f"the previous checkpoint {path} is intact" if path.exists() else "no file written"
        raise CheckpointError(
            f"could not write checkpoint {path} ({err.strerror or err}); {kept}. "
            "Free space or fix permissions, then resume."
        ) from None
    return path


_UNREADABLE = (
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
)


def _first_line(err: BaseException) -> str:
    text = str(err)
    return text.splitlines()[0] if text else ""


def load_checkpoint(path: str | Path, *, required: Iterable[str] = ()) -> dict[str, Any]:
    """Reads a :func:`save_checkpoint` file without running code; raises
    :class:`CheckpointError` with the reason."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist.")
    size = path.stat().st_size
    legacy = False
    try:
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError as err:
            if "GLOBAL" not in str(err):
                raise
            # maybe format 1 (pickled NumPy objects): retry with exactly those types allowed
            _load_registrants()
            with torch.serialization.safe_globals(_legacy_globals()):
                blob = torch.load(path, map_location="cpu", weights_only=True)
            legacy = True
    except pickle.UnpicklingError as err:
        found = re.search(r"GLOBAL (\S+)", str(err))
        if found:
            raise CheckpointError(
                f"checkpoint {path} refused: it holds objects a checkpoint never holds (needs "
                f"the global {found.group(1)}); unpickling them could run code, so it was not "
                "loaded."
            ) from None
        raise CheckpointError(_corrupt(path, size, err)) from None
    except _UNREADABLE as err:
        raise CheckpointError(_corrupt(path, size, err)) from None
    fmt = blob.get("format") if isinstance(blob, dict) else None
    if fmt not in (FORMAT, *LEGACY_FORMATS):
        raise CheckpointError(
            f"checkpoint {path} is not a torchrl_cmdp checkpoint (expected format {FORMAT!r})."
        )
    if fmt != FORMAT or legacy:
        print(
            f"notice: {path} is a {fmt} checkpoint, read with NumPy types allowlisted (no code "
            f"runs); `python -m torchrl_cmdp.training.checkpoint upgrade {path}` rewrites it as {FORMAT}.",
            file=sys.stderr,
        )
    _load_registrants()
    state = decode(blob["state"])
    missing = [k for k in required if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks the entries {missing}.")
    return state


def _corrupt(path: Path, size: int, err: BaseException) -> str:
    return (
        f"checkpoint {path} ({size} bytes) is corrupt or truncated and cannot be read "
        f"({type(err).__name__}: {_first_line(err)}). "
        "Resume from an earlier checkpoint or start a new run."
    )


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


def _main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m torchrl_cmdp.training.checkpoint",
        description="Rewrite older checkpoints in the current format (reading never runs code).",
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    up = sub.add_parser("upgrade", help="rewrite FILE... as " + FORMAT)
    up.add_argument("files", nargs="+", type=Path)
    args = p.parse_args(argv)
    _load_registrants()
    for f in args.files:
        try:
            save_checkpoint(f, load_checkpoint(f))
        except CheckpointError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
        print(f"{f}: {FORMAT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
