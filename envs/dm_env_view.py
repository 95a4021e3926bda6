"""A dm_env (dm_control-style) single-environment view of the locomotion task.

``envs.load("go1", "walk")`` returns a :class:`dm_env.Environment` over a one-env
:class:`~envs.core.LocomotionCore` — the same task code as the TorchRL env — whose observation
dict holds the policy observation, the privileged state, the reward terms and the 10
env-measured costs of the paper (computed by the same :class:`CostTransform` terms).
"""

from __future__ import annotations

from dataclasses import replace

import dm_env
import numpy as np
import torch
from dm_env import specs
from tensordict import TensorDict

from envs.config import LocomotionConfig
from envs.constraints import paper_constraints, paper_cost_terms
from envs.core import LocomotionCore
from envs.rewards import reward_term_names
from torchrl_cmdp.transforms import CostTransform

__all__ = ["TASKS", "load", "LocomotionDMEnv"]

#: task name → config overrides
TASKS: dict[str, dict] = {
    "walk": {},  # the paper's command distribution
    "forward": {"command_vx": (0.5, 1.0), "command_vy": (0.0, 0.0), "command_wz": (0.0, 0.0)},
}


class LocomotionDMEnv(dm_env.Environment):
    """One simulation of the locomotion task behind the ``dm_env`` interface."""

    def __init__(self, config: LocomotionConfig) -> None:
        self.core = LocomotionCore(replace(config, num_envs=1))
        self.constraints = paper_constraints(config.robot).measured  # the 10 with a cost
        self._costs = CostTransform(self.constraints, paper_cost_terms(self.core))
        self._reset_next = True
        self._zero_costs = np.zeros(len(self.constraints), np.float32)

    def _observation(
        self, obs: dict, reward_terms: dict, costs: np.ndarray
    ) -> dict[str, np.ndarray]:
        out = {
            "observation": obs["observation"][0].astype(np.float32),
            "privileged": obs["privileged"][0].astype(np.float32),
            "costs": costs.astype(np.float32),
        }
        for k, v in reward_terms.items():
            out[f"reward_{k}"] = np.asarray(v[0], np.float32)
        return out

    def reset(self) -> dm_env.TimeStep:
        self._reset_next = False
        obs = self.core.reset()
        terms = {k: np.zeros(1) for k in reward_term_names(self.core.cfg)}
        return dm_env.restart(self._observation(obs, terms, self._zero_costs))

    def step(self, action) -> dm_env.TimeStep:
        if self._reset_next:
            return self.reset()
        out = self.core.step(np.asarray(action, dtype=np.float64)[None])
        sig = {k: torch.as_tensor(np.ascontiguousarray(v)) for k, v in out["signals"].items()}
        costs = self._costs.compute_cost(TensorDict({"signals": TensorDict(sig, [1])}, [1]))[
            0
        ].numpy()
        obs = self._observation(out, out["reward_terms"], costs)
        reward = float(out["reward"][0])
        if out["terminated"][0]:
            self._reset_next = True
            return dm_env.termination(reward, obs)
        if out["truncated"][0]:
            self._reset_next = True
            return dm_env.truncation(reward, obs)
        return dm_env.transition(reward, obs)

    def observation_spec(self) -> dict[str, specs.Array]:
        c = self.core
        out = {
            "observation": specs.Array((c.obs_dim,), np.float32, "observation"),
            "privileged": specs.Array((c.priv_dim,), np.float32, "privileged"),
            "costs": specs.Array((len(self.constraints),), np.float32, "costs"),
        }
        for k in reward_term_names(c.cfg):
            out[f"reward_{k}"] = specs.Array((), np.float32, f"reward_{k}")
        return out

    def action_spec(self) -> specs.BoundedArray:
        clip = self.core.cfg.action_clip
        return specs.BoundedArray((self.core.nj,), np.float64, -clip, clip, "action")

    def reward_spec(self) -> specs.Array:
        return specs.Array((), np.float64, "reward")

    def discount_spec(self) -> specs.BoundedArray:
        return specs.BoundedArray((), np.float64, 0.0, 1.0, "discount")


def load(robot: str = "go1", task: str = "walk", **overrides) -> LocomotionDMEnv:
    """A ``dm_env.Environment`` for ``robot`` on ``task`` (``TASKS``); overrides go to the config."""
    if task not in TASKS:
        raise ValueError(f"load: unknown task {task!r}; tasks are {sorted(TASKS)}")
    cfg = replace(
        LocomotionConfig(robot=robot, num_envs=1), **{**TASKS[task], **overrides}
    ).validate()
    return LocomotionDMEnv(cfg)
