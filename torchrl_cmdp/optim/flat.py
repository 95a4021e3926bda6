"""Flat-vector views of a list of parameters.

Trust-region methods (TRPO, IPO-TRPO, CPO) work in the space ``θ ∈ R^n`` of *all* policy
parameters concatenated: gradients, Fisher-vector products, conjugate-gradient solves and line
search steps are flat vectors. These helpers convert between a parameter list and that space.
The order is the order of ``params``; callers must pass the same sequence everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = ["flat_params", "set_flat_params_", "flat_grad", "num_params"]


def num_params(params: Sequence[Tensor]) -> int:
    """Total number of scalar entries in ``params``."""
    return sum(p.numel() for p in params)


def flat_params(params: Sequence[Tensor]) -> Tensor:
    """Concatenates ``params`` into one detached 1-D tensor (a copy: later in-place updates of
    the parameters do not change it, which is what a line search needs to restore ``θ_old``)."""
    params = list(params)
    if not params:
        return torch.zeros(0)
    return torch.cat([p.detach().reshape(-1) for p in params]).clone()


def set_flat_params_(params: Sequence[Tensor], flat: Tensor) -> None:
    """Writes the 1-D tensor ``flat`` into ``params`` in place (inverse of :func:`flat_params`).

    Raises ``ValueError`` if ``flat`` does not have exactly ``num_params(params)`` entries.
    """
    params = list(params)
    if flat.dim() != 1:
        raise ValueError(f"flat must be 1-D, got shape {tuple(flat.shape)}.")
    n = num_params(params)
    if flat.numel() != n:
        raise ValueError(f"flat has {flat.numel()} entries but params have {n}.")
    offset = 0
    with torch.no_grad():
        for p in params:
            k = p.numel()
            p.copy_(flat[offset : offset + k].view_as(p))
            offset += k


def flat_grad(
    output: Tensor,
    params: Sequence[Tensor],
    *,
    retain_graph: bool | None = None,
    create_graph: bool = False,
    allow_unused: bool = True,
) -> Tensor:
    """Gradient ``∂ output / ∂ θ`` of a scalar as one flat vector.

    Parameters that ``output`` does not depend on get zeros (when ``allow_unused``), so the
    result always has ``num_params(params)`` entries and lines up with :func:`flat_params`.
    With ``create_graph=True`` the result is differentiable (needed for double backprop in
    Fisher-vector products). ``retain_graph=None`` follows torch: it defaults to
    ``create_graph``.
    """
    params = list(params)
    if output.numel() != 1:
        raise ValueError(f"output must be a scalar, got shape {tuple(output.shape)}.")
    if not output.requires_grad:
        if not allow_unused:
            raise RuntimeError("output does not require grad and allow_unused=False.")
        # Constant output: its gradient is identically zero.
        return torch.cat([torch.zeros_like(p).reshape(-1) for p in params])
    grads = torch.autograd.grad(
        output,
        params,
        retain_graph=retain_graph,
        create_graph=create_graph,
        allow_unused=allow_unused,
    )
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for g, p in zip(grads, params, strict=True)
        ]
    )
