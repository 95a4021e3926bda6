"""Spec pieces every batched env of the suite shares."""

from __future__ import annotations

import torch
from torchrl.data import Categorical, Composite

__all__ = ["done_spec", "not_done"]


def done_spec(n: int) -> Composite:
    """``done`` / ``terminated`` / ``truncated`` booleans ``[n, 1]`` of a batch of ``n`` envs."""
    flag = dict(shape=(n, 1), dtype=torch.bool)
    return Composite(done=Categorical(2, **flag), terminated=Categorical(2, **flag),
                     truncated=Categorical(2, **flag), shape=(n,))  # fmt: skip


def not_done(n: int) -> dict[str, torch.Tensor]:
    """The three flags all false, as a reset returns them (separate tensors)."""
    return {k: torch.zeros(n, 1, dtype=torch.bool) for k in ("done", "terminated", "truncated")}
