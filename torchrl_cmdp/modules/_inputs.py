"""Shared input handling of the networks that read several tensordict keys."""

from __future__ import annotations

import torch


def cat_inputs(*xs: torch.Tensor) -> torch.Tensor:
    """The inputs concatenated on the last dim (one input is returned as is)."""
    return xs[0] if len(xs) == 1 else torch.cat(xs, dim=-1)
