"""One batch of on-policy experience from a batched env (the recipes' collection step)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["collect"]


def collect(env, policy, td: TensorDictBase, steps: int) -> tuple[TensorDictBase, TensorDictBase]:
    """``steps`` policy steps of every env of ``env`` (stochastic actions) from the carrier
    ``td``, finished envs reset as torchrl's ``step_and_maybe_reset`` does.

    Returns ``(batch [*env.batch_size, steps], carrier)``: the carrier is the tensordict the
    next call continues from (a checkpoint saves it, so a resumed run continues the same
    episodes). Torch runs on one thread meanwhile: MuJoCo's rollout threads own the cores while
    the env steps.
    """
    out = []
    torch.set_num_threads(1)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(steps):
            td = policy(td)
            step_td, td = env.step_and_maybe_reset(td)
            out.append(step_td)
    return torch.stack(out, dim=1).contiguous(), td
