"""Task quantities computed from sensor readings (numpy, vectorised over envs)."""

from __future__ import annotations

import numpy as np

__all__ = ["command_progress", "gravity_in_body"]


def gravity_in_body(q: np.ndarray) -> np.ndarray:
    """World −z expressed in the body frame, ``R(q)ᵀ(0, 0, −1)``, for ``[..., 4]`` quaternions."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return -np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)


def command_progress(command_xy: np.ndarray, vel_xy: np.ndarray, min_speed: float = 0.1):
    """``(progress, has_direction)`` per step: ``clip(v·c / ‖c‖², 0, 1)``, the progress along the
    commanded direction relative to the command, and ``‖c‖ ≥ min_speed`` (turn-in-place commands
    have no direction). Traversability (Lee et al. 2020) is its mean over steps with a direction."""
    speed2 = (command_xy**2).sum(-1)
    progress = np.clip((vel_xy * command_xy).sum(-1) / np.maximum(speed2, 1e-12), 0.0, 1.0)
    return progress, speed2 >= min_speed**2
