"""One regression step for the value critic and the K-head cost critic together."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_cmdp.modules.normalization import PopArtOutput

__all__ = ["ValueAndCostCriticLoss"]


class ValueAndCostCriticLoss(LossModule):
    """``loss_value = E[(V(s) − V^targ)²]`` and ``loss_cost_value = Σ_k w_k E[(V_k(s) − V_k^targ)²]``.

    The cost targets of different constraints have different units and scales (probabilities
    vs metres), so each head's squared error is divided by its target's batch variance when
    ``normalize_cost_heads`` is on (default): every head then weighs the same in the shared
    backbone, whatever its unit. ``cost_value_error`` [K] reports the raw per-head MSE. When
    the value critic holds a :class:`~torchrl_cmdp.modules.PopArtOutput`, ``loss_value`` is
    the squared error in its network's units, ``E[((V(s) − V^targ) / σ)²]``.

    Args:
        value_network: reward critic writing ``state_value`` (or ``None``).
        cost_value_network: cost critic writing ``cost_value`` ``[*, K]`` (or ``None``).
    """

    @dataclass
    class _AcceptedKeys:
        value: NestedKey = "state_value"
        value_target: NestedKey = "value_target"
        cost_value: NestedKey = "cost_value"
        cost_value_target: NestedKey = "cost_value_target"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self, value_network=None, cost_value_network=None, *, normalize_cost_heads: bool = True
    ) -> None:
        super().__init__()
        if value_network is None and cost_value_network is None:
            raise ValueError(
                "ValueAndCostCriticLoss: give 'value_network' and/or 'cost_value_network'."
            )
        self.value_network = value_network
        self.cost_value_network = cost_value_network
        self.normalize_cost_heads = normalize_cost_heads
        # a PopArt output inside the value critic: regress in its network's units
        self._value_popart = next(
            (m for m in (value_network.modules() if value_network is not None else ())
             if isinstance(m, PopArtOutput)),
            None,
        )  # fmt: skip

    @property
    def in_keys(self) -> list[NestedKey]:
        """Every key :meth:`forward` reads: select these before minibatching a rollout (the
        other entries of a collected batch would be gathered for nothing)."""
        keys: list[NestedKey] = []
        for net, target in (
            (self.value_network, self.tensor_keys.value_target),
            (self.cost_value_network, self.tensor_keys.cost_value_target),
        ):
            if net is not None:
                keys += [k for k in (*net.in_keys, target) if k not in keys]
        return keys

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        out = {}
        if self.value_network is not None:
            target = tensordict.get(self.tensor_keys.value_target)
            pred = self.value_network(
                tensordict.select(*self.value_network.in_keys).clone(False)
            ).get(self.tensor_keys.value)
            err = pred - target.detach()
            if self._value_popart is not None:  # (pred − target) / σ = net(s) − normalised target
                err = err / self._value_popart.std
            out["loss_value"] = err.pow(2).mean()
        if self.cost_value_network is not None:
            target = tensordict.get(self.tensor_keys.cost_value_target).detach()
            pred = self.cost_value_network(
                tensordict.select(*self.cost_value_network.in_keys).clone(False)
            ).get(self.tensor_keys.cost_value)
            if pred.shape != target.shape:
                raise ValueError(
                    f"ValueAndCostCriticLoss: K mismatch — cost critic output {tuple(pred.shape)} vs "
                    f"target {tuple(target.shape)}."
                )
            K = target.shape[-1]
            err = (pred - target).pow(2).reshape(-1, K).mean(0)
            if self.normalize_cost_heads:
                scale = (
                    target.reshape(-1, K).var(0, unbiased=False).clamp_min(1e-6)
                )  # finite for one row
                out["loss_cost_value"] = (err / scale).mean()
            else:
                out["loss_cost_value"] = err.mean()
            out["cost_value_error"] = err.detach()
        return TensorDict(out, [])

    @staticmethod
    def total(out: TensorDict) -> torch.Tensor:
        return sum(v for k, v in out.items() if k.startswith("loss_"))
