"""A one-step CMDP whose constrained optimum is known in closed form.

Gaussian policy over a ∈ R² with a fixed std σ (only the mean is learned), reward
r = −‖a − a_r‖², cost c = wᵀa, constraint E[c] ≤ D. E[r] = −‖μ − a_r‖² − 2σ² and E[c] = wᵀμ,
so the optimal mean is the projection of a_r onto the half-plane {wᵀμ ≤ D}:
μ* = a_r − max(0, (wᵀa_r − D)/‖w‖²) w.

Why σ is fixed: with the adaptive threshold, IPO's cost can only fall when the barrier's
gradient at the margin α|d| beats the (standardised) reward gradient, which grows like 1/σ
(paper, "large α → constraints violated"); a shrinking σ would make the toy test that
sensitivity instead of convergence.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_cmdp import AverageConstraint, ConstraintSet
from torchrl_cmdp.modules import make_gaussian_actor

A_R = torch.tensor([1.0, 0.5])
W = torch.tensor([1.0, 1.0]) / 2**0.5
LIMIT = 0.1
STD = 0.3
GAMMA = 0.99  # one-step episodes: J and d scale alike; 0.99 gives the paper's cost-gradient scale


def optimum() -> torch.Tensor:
    excess = (W @ A_R - LIMIT).clamp_min(0)
    return A_R - excess / (W @ W) * W


def constraints() -> ConstraintSet:
    return ConstraintSet([AverageConstraint("linear_cost", LIMIT)])


def make_actor():
    torch.manual_seed(0)
    actor = make_gaussian_actor(["observation"], 1, 2, num_cells=[], init_std=STD)
    for name, p in actor.named_parameters():
        if "scale" in name:
            p.requires_grad_(False)
    return actor


def policy_mean(actor) -> torch.Tensor:
    with torch.no_grad():
        td = actor(TensorDict({"observation": torch.ones(1, 1)}, [1]))
    return td["loc"][0]


def sample_batch(
    actor, n: int, generator: torch.Generator, *, with_costs: bool = True
) -> TensorDict:
    """A batch with advantages: r − mean(r) and c − mean(c) (exact baselines for one step)."""
    with torch.no_grad():
        td = TensorDict({"observation": torch.ones(n, 1)}, [n])
        dist = actor.get_dist(td)
        loc, scale = dist.base_dist.loc, dist.base_dist.scale
        action = loc + scale * torch.randn(loc.shape, generator=generator)
        td["loc"], td["scale"], td["action"] = loc, scale, action
        td["action_log_prob"] = dist.log_prob(action)
        r = -(action - A_R).pow(2).sum(-1, keepdim=True)
        c = action @ W.unsqueeze(-1)
        td["next", "reward"] = r
        td["advantage"] = r - r.mean()
        if with_costs:
            td["next", "cost"] = c
            td["cost_advantage"] = c - c.mean()
        td["true_cost"] = c
    return td
