"""The reward terms by name: the paper's three, computed in the task step, and terms a user
registers in a few lines (legged_gym's ``_reward_<name>`` idea, without its god class).

r_t = Σ_terms term_t. The built-in terms (:data:`BUILTIN_REWARDS`) are computed inside the task
step, in both implementations (``envs._task_numpy`` and the compiled ``envs._task_kernel``) with
their coefficients from :class:`envs.LocomotionConfig` (``k_tracking``, ``k_torque`` ×
``torque_scale``, ``k_smoothness``). A registered term is a numpy function of the step's
physical signals (``("signals", name)``: base velocities, joint positions, foot heights, …) that
returns one value per env; ``LocomotionConfig.extra_rewards`` turns it on with its scale, and it
is added to r_t after the task step and reported under ``("reward_terms", name)`` like the
built-in ones.

Example:
    >>> import numpy as np
    >>> import envs
    >>> register_reward("base_height_error",
    ...                 lambda s, cfg: (s["com_frame"][:, 0] - 1.0) ** 2, replace=True)
    >>> core = envs.LocomotionCore(envs.LocomotionConfig(num_envs=2,
    ...                            extra_rewards={"base_height_error": -2.0}))
    >>> _ = core.reset()
    >>> out = core.step(np.zeros((2, core.nj)))
    >>> sorted(out["reward_terms"])
    ['base_height_error', 'smoothness', 'torque', 'tracking']
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

__all__ = ["BUILTIN_REWARDS", "add_extra_rewards", "register_reward", "reward_term_names"]

#: The paper's reward terms, in the order the task step writes them.
BUILTIN_REWARDS = ("tracking", "torque", "smoothness")

RewardFn = Callable[[Mapping[str, np.ndarray], Any], np.ndarray]
_REGISTRY: dict[str, RewardFn] = {}


def register_reward(name: str, fn: RewardFn, *, replace: bool = False) -> None:
    """Makes ``fn(signals, config) -> [N]`` available as reward term ``name`` (its sign and scale
    come from ``LocomotionConfig.extra_rewards[name]``). ``signals`` are the step's
    ``("signals", ·)`` arrays, ``config`` the env's :class:`envs.LocomotionConfig`."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"register_reward: name must be an identifier, got {name!r}")
    if name in BUILTIN_REWARDS:
        raise ValueError(f"register_reward: {name!r} is a built-in term {BUILTIN_REWARDS}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"register_reward: {name!r} is registered already (replace=True)")
    if not callable(fn):
        raise TypeError(f"register_reward: fn for {name!r} must be callable")
    _REGISTRY[name] = fn


def registered_rewards() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def reward_term_names(config) -> tuple[str, ...]:
    """The names under ``("reward_terms", ·)`` of an env with ``config``: the built-in three,
    then its ``extra_rewards`` in their order."""
    return BUILTIN_REWARDS + tuple(getattr(config, "extra_rewards", {}) or {})


def add_extra_rewards(out: dict, config) -> None:
    """Adds each of ``config.extra_rewards``'s terms (scale × registered function of
    ``out["signals"]``) to ``out["reward"]`` and ``out["reward_terms"]``, in place."""
    for name, scale in (config.extra_rewards or {}).items():
        value = np.asarray(_REGISTRY[name](out["signals"], config), dtype=np.float64)
        n = out["reward"].shape[0]
        if value.shape != (n,) or not np.isfinite(value).all():
            raise ValueError(
                f"reward term {name!r}: must return {n} finite values (one per env), got shape "
                f"{value.shape}" + ("" if np.isfinite(value).all() else " with non-finite values")
            )
        term = (scale * value).astype(out["reward"].dtype)
        out["reward_terms"][name] = term
        out["reward"] = out["reward"] + term
