"""Regression of the value and cost critics on a batch's targets (minibatch epochs of Adam)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn

__all__ = ["CriticFitter"]


class CriticFitter:
    """``epochs`` passes over the batch in random minibatches of ``minibatch`` samples, one
    optimiser step each on :meth:`ValueAndCostCriticLoss.total` with the gradient norm clipped.

    The batch must hold the targets (``loss.estimate_advantages(batch)`` writes them); only the
    critic loss's ``in_keys`` are read, so the minibatch copies stay small.

    Args:
        critic_loss: a :class:`~torchrl_cmdp.objectives.ValueAndCostCriticLoss`.
        optimizer: over the critics' parameters (default: Adam over ``critic_loss``'s, ``lr``).

    Keyword Args:
        lr: the default optimiser's learning rate.
        epochs: passes per :meth:`fit`.
        minibatch: samples per step.
        max_grad_norm: clip of the gradient norm (``None``: no clip).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.modules import MLP, ValueOperator
        >>> from torchrl_cmdp.objectives import ValueAndCostCriticLoss
        >>> _ = torch.manual_seed(0)
        >>> value = ValueOperator(MLP(in_features=3, out_features=1, num_cells=[8]), ["observation"])
        >>> loss = ValueAndCostCriticLoss(value)
        >>> fitter = CriticFitter(loss, lr=1e-2, epochs=20, minibatch=16)
        >>> td = TensorDict({"observation": torch.randn(64, 3), "value_target": torch.ones(64, 1)}, [64])
        >>> before = float(loss.total(loss(td)))
        >>> _ = fitter.fit(td)
        >>> float(loss.total(loss(td))) < 0.1 * before
        True
    """

    def __init__(
        self,
        critic_loss,
        optimizer: torch.optim.Optimizer | None = None,
        *,
        lr: float = 1e-3,
        epochs: int = 5,
        minibatch: int = 4096,
        max_grad_norm: float | None = 1.0,
    ) -> None:
        if int(epochs) < 1 or int(minibatch) < 1:
            raise ValueError(
                f"CriticFitter: 'epochs' and 'minibatch' must be ≥ 1, got {epochs}, {minibatch}."
            )
        self.critic_loss = critic_loss
        self.params = [p for p in critic_loss.parameters() if p.requires_grad]
        self.optimizer = optimizer or torch.optim.Adam(self.params, lr=lr)
        self.epochs, self.minibatch, self.max_grad_norm = int(epochs), int(minibatch), max_grad_norm

    def fit(self, batch: TensorDictBase) -> float:
        """Fit the critics to ``batch``'s targets; the last minibatch's total loss."""
        loss = self.critic_loss
        flat = batch.reshape(-1).select(*loss.in_keys)
        last = 0.0
        for _ in range(self.epochs):
            for idx in torch.randperm(flat.numel()).split(self.minibatch):
                self.optimizer.zero_grad()
                total = loss.total(loss(flat[idx]))
                total.backward()
                if self.max_grad_norm is not None:
                    nn.utils.clip_grad_norm_(self.optimizer.param_groups[0]["params"],
                                             self.max_grad_norm)  # fmt: skip
                self.optimizer.step()
                last = float(total.detach())
        return last
