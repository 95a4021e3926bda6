"""Pick MuJoCo's offscreen GL backend before ``mujoco`` is first imported.

``MUJOCO_GL`` is read when ``mujoco`` is imported, and a backend whose library is missing breaks
the import itself (not just rendering). :func:`choose_mujoco_gl` keeps a value the user set,
else chooses OSMesa where its library exists (Debian: ``libosmesa6``) and otherwise turns
rendering off, so videos degrade to a note instead of a crash. Call it before importing
``mujoco``, ``torchrl.envs`` or ``envs``.
"""

from __future__ import annotations

import ctypes.util
import os

__all__ = ["choose_mujoco_gl"]


def choose_mujoco_gl() -> str:
    """Sets ``MUJOCO_GL`` if unset (``osmesa`` when available, else ``disable``); returns it."""
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "osmesa" if ctypes.util.find_library("OSMesa") else "disable"
    return os.environ["MUJOCO_GL"]
