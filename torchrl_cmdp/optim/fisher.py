r"""Fisher-vector products by double backprop.

For a policy ``π_θ`` and the mean KL divergence

.. math::
    \bar{D}(θ) = \mathbb{E}_s\,\mathrm{KL}\big(π_{θ_{old}}(\cdot|s)\,\|\,π_θ(\cdot|s)\big),

with ``π_old`` *detached* (a constant), ``D̄(θ_old) = 0`` and ``∇D̄(θ_old) = 0``, and the Hessian
at ``θ_old`` is the Fisher information matrix ``F = E_s E_a[∇log π ∇log πᵀ]``. Hence

.. math::
    F v = ∇_θ\big( (∇_θ \bar{D})ᵀ v \big)\Big|_{θ_{old}},

which costs two backward passes and never forms ``F``. The first gradient ``∇D̄`` (with
``create_graph=True``) is computed once per :class:`FisherVectorProduct` and reused by every
conjugate-gradient iteration; only the second backward runs per product.

Damping ``(F + β I) v`` keeps the CG system well conditioned (the public IPO code uses
``β = 0.01``).

Sub-sampling: TRPO commonly estimates ``F`` on a random fraction of the batch (the Fisher is a
curvature estimate; the gradient ``g`` still uses the whole batch). Pass ``subsample < 1`` with
``batch_size`` and a closure ``kl_fn(indices)`` that evaluates the mean KL on
``batch[indices]``; the subset is drawn once, so every product uses the *same* matrix, as CG
requires.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from torchrl_cmdp.optim.flat import flat_grad, num_params

__all__ = ["FisherVectorProduct", "fisher_vector_product"]

KLFn = Callable[..., Tensor]


def _accepts_positional(fn: Callable) -> bool:
    """Whether ``fn`` can be called with one positional argument."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # builtins / C callables: assume they take the indices
        return True
    kinds = (
        inspect.Parameter.POSITIONAL_ONLY,
        inspect.Parameter.POSITIONAL_OR_KEYWORD,
        inspect.Parameter.VAR_POSITIONAL,
    )
    return any(p.kind in kinds for p in sig.parameters.values())


class FisherVectorProduct:
    r"""The map ``v ↦ (∇²D̄(θ_old) + β I) v`` for a fixed batch (or sub-batch).

    Args:
        kl_fn: closure returning the scalar mean ``KL(π_old ‖ π_θ)`` at the *current* parameters,
            with ``π_old`` detached. Either ``kl_fn()`` or ``kl_fn(indices)`` where ``indices``
            is a 1-D ``LongTensor`` of batch rows or ``None`` for the whole batch.
        params: the policy parameters ``θ`` (same order as the flat vectors).
        damping: ``β ≥ 0``.
        subsample: fraction ``∈ (0, 1]`` of the batch used to estimate ``F``.
        batch_size: number of rows in the batch; required when ``subsample < 1``.
        generator: optional ``torch.Generator`` for the sub-sample (reproducibility).

    Attributes:
        indices: the sub-sampled rows (``None`` for the whole batch).
        n_products: number of products computed so far.
    """

    def __init__(
        self,
        kl_fn: KLFn,
        params: Sequence[Tensor],
        *,
        damping: float = 0.0,
        subsample: float = 1.0,
        batch_size: int | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        self.params = list(params)
        damping = float(damping)
        if not math.isfinite(damping) or damping < 0:
            raise ValueError(f"damping must be a finite number >= 0, got {damping}.")
        subsample = float(subsample)
        if not (0.0 < subsample <= 1.0):
            raise ValueError(f"subsample must lie in (0, 1], got {subsample}.")
        self.damping = damping
        self.subsample = subsample
        self.indices: Tensor | None = None
        if subsample < 1.0:
            if batch_size is None or int(batch_size) < 1:
                raise ValueError(
                    f"subsample={subsample} < 1 needs batch_size >= 1 (got {batch_size})."
                )
            if not _accepts_positional(kl_fn):
                raise ValueError("subsample < 1 needs a kl_fn(indices) that accepts the rows.")
            batch_size = int(batch_size)
            m = max(1, math.ceil(subsample * batch_size))
            device = generator.device if generator is not None else torch.device("cpu")
            perm = torch.randperm(batch_size, generator=generator, device=device)
            # Sorted rows keep the caller's gather contiguous-ish; the set is what matters.
            self.indices = perm[:m].sort().values
            kl = kl_fn(self.indices)
        else:
            kl = kl_fn(None) if _accepts_positional(kl_fn) else kl_fn()
        if kl.numel() != 1:
            raise ValueError(f"kl_fn must return a scalar, got shape {tuple(kl.shape)}.")
        # First backward once, with a graph, reused by every product (second backward only).
        self._grad_kl = flat_grad(kl.reshape(()), self.params, create_graph=True)
        self.n_products = 0

    @property
    def dim(self) -> int:
        """Number of flat parameters ``n``."""
        return num_params(self.params)

    def __call__(self, v: Tensor) -> Tensor:
        """Returns ``(F + β I) v`` as a detached flat tensor."""
        if v.shape != self._grad_kl.shape:
            raise ValueError(
                f"v must have shape {tuple(self._grad_kl.shape)}, got {tuple(v.shape)}."
            )
        v = v.detach().to(self._grad_kl.dtype)
        gv = torch.dot(self._grad_kl, v)
        # retain_graph: the first-gradient graph is reused by the next product.
        hv = flat_grad(gv, self.params, retain_graph=True)
        self.n_products += 1
        return hv.detach() + self.damping * v


def fisher_vector_product(
    kl_fn: KLFn,
    params: Sequence[Tensor],
    v: Tensor,
    *,
    damping: float = 0.0,
) -> Tensor:
    """One-shot ``(∇²D̄ + β I) v`` on the whole batch (builds a :class:`FisherVectorProduct`;
    use the class directly to reuse the first gradient across many products)."""
    return FisherVectorProduct(kl_fn, params, damping=damping)(v)
