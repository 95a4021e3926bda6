"""``CostPenalty``: the reward-only route — constraints' costs folded into the reward with fixed
coefficients, ``r_t ← r_t − Σ_k w_k c_{k,t}``.

This is what a CMDP replaces: instead of a limit with a physical unit, each unwanted behaviour
gets a reward coefficient ``w_k`` that has to be searched for (the paper's engineering-scenario
comparison, Kim et al. Table "Engineering scenario comparison"). Keeping it as a transform after
:class:`~torchrl_cmdp.transforms.CostTransform` means both routes use the very same cost
functions, so their figures compare.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["CostPenalty"]


class CostPenalty(Transform):
    """Subtracts ``Σ_k w_k c_k`` from the step's reward, the costs read from ``("next", cost_key)``.

    Args:
        cost_names: the names of the cost tensor's K columns, in order (e.g. a
            :class:`~torchrl_cmdp.ConstraintSet`'s ``measured.names``).
        weights: ``{name: w ≥ 0}`` for the columns to penalise (others: 0).

    Keyword Args:
        cost_key: the cost entry (default ``"cost"``), shape ``[*batch, K]``.
        reward_key: the reward entry it changes (default ``"reward"``), shape ``[*batch, 1]``.
        penalty_key: where the subtracted amount ``Σ_k w_k c_k`` is written (default
            ``("reward_terms", "cost_penalty")``, the reward's shape, as −Σ_k w_k c_k like a
            reward term, so logs show it apart);
            ``None`` writes nothing.

    Example:
        >>> from tensordict import TensorDict
        >>> t = CostPenalty(["contact", "slip"], {"slip": 10.0})
        >>> td = TensorDict({"reward": torch.ones(2, 1),
        ...                  "cost": torch.tensor([[1.0, 0.1], [0.0, 0.3]])}, [2])
        >>> t._call(td)["reward"].squeeze(-1)
        tensor([ 0., -2.])
    """

    def __init__(
        self,
        cost_names: Sequence[str],
        weights: Mapping[str, float],
        *,
        cost_key: NestedKey = "cost",
        reward_key: NestedKey = "reward",
        penalty_key: NestedKey | None = ("reward_terms", "cost_penalty"),
    ) -> None:
        names = list(cost_names)
        unknown = [n for n in weights if n not in names]
        if unknown:
            raise ValueError(
                f"CostPenalty: weights for {unknown}, which are not among the costs {names}"
            )
        bad = {n: w for n, w in weights.items() if not (math.isfinite(w) and w >= 0)}
        if bad:
            raise ValueError(f"CostPenalty: weights must be finite and ≥ 0, got {bad}")
        out_keys = [reward_key] + ([penalty_key] if penalty_key is not None else [])
        super().__init__(in_keys=[cost_key, reward_key], out_keys=out_keys)
        self.cost_names = names
        self.weights = {n: float(weights[n]) for n in names if n in weights}
        self.cost_key, self.reward_key, self.penalty_key = cost_key, reward_key, penalty_key
        self.register_buffer(
            "_w", torch.tensor([self.weights.get(n, 0.0) for n in names], dtype=torch.float32)
        )

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        cost = next_tensordict.get(self.cost_key, None)
        if cost is None:
            raise KeyError(
                f"CostPenalty: no {self.cost_key!r} in the step's output (append it after the "
                "CostTransform)"
            )
        if cost.shape[-1] != len(self.cost_names):
            raise ValueError(
                f"CostPenalty: the cost has {cost.shape[-1]} columns, the names are "
                f"{len(self.cost_names)} ({self.cost_names})"
            )
        reward = next_tensordict.get(self.reward_key)
        penalty = (cost.to(self._w.dtype) * self._w).sum(-1)
        next_tensordict.set(self.reward_key, reward - penalty.unsqueeze(-1).to(reward.dtype))
        if self.penalty_key is not None:
            next_tensordict.set(self.penalty_key, -penalty.unsqueeze(-1).to(reward.dtype))
        return next_tensordict

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        if self.penalty_key is not None:
            reward = reward_spec[self.reward_key]
            reward_spec[self.penalty_key] = Unbounded(
                shape=reward.shape, dtype=reward.dtype, device=reward_spec.device
            )
        return reward_spec

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return tensordict_reset

    def __repr__(self) -> str:
        return f"{type(self).__name__}(weights={self.weights})"
