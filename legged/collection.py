"""The teacher's training env where it runs — in the learner's process or in a collector's worker
(``torchrl_cmdp.training.collect``): the env factory, the one-off episode staggering as a
transform, and the env's training figures read from its state (a worker's env lives elsewhere).
"""

from __future__ import annotations

import numpy as np
from torchrl.envs import Transform, TransformedEnv

import envs
from legged.teacher import TeacherConfig, import_plugins, make_env
from torchrl_cmdp import ConstraintSet

__all__ = ["StaggerEpisodes", "env_diagnostics", "load_diagnostic_state", "train_env"]


class StaggerEpisodes(Transform):
    """Spreads the envs over their episodes once, right after the env's first reset
    (:meth:`envs.LocomotionCore.stagger_episodes`, legged_gym's ``init_at_random_ep_len``).

    A transform, so that it happens wherever the env is reset first — in this process or in a
    collector's worker. ``enabled=False`` keeps the transform chain the same (a resumed run's
    env state dict has the same keys) without staggering.
    """

    def __init__(self, enabled: bool = True) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.enabled, self._pending = enabled, enabled

    def _call(self, next_tensordict):
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        if self._pending:
            self.parent.base_env.core.stagger_episodes()
            self._pending = False
        return tensordict_reset


def train_env(
    cfg: TeacherConfig,
    num_envs: int,
    seed: int,
    constraints: ConstraintSet | None = None,
    stagger: bool = False,
) -> TransformedEnv:
    """:func:`make_env` for training, built where it runs (a collector's worker too: the
    plugins are imported first), with :class:`StaggerEpisodes`. Picklable as
    ``functools.partial(train_env, cfg, constraints=cs, stagger=...)``."""
    import_plugins(cfg.plugins)
    env = make_env(cfg, num_envs, seed, constraints)
    env.append_transform(StaggerEpisodes(stagger))
    return env


def load_diagnostic_state(core: envs.LocomotionCore, state: dict) -> None:
    """Loads into ``core`` only what :func:`env_diagnostics` reads from an env state (the terrain
    curriculum, the tiles' stages, the command curriculum): a never-stepped copy of a worker's
    env reads the worker's figures without rebuilding terrain or randomisation."""
    if core.command_focus is not None and state.get("command_focus") is not None:
        core.command_focus.load_state_dict(state["command_focus"])
    tiles = state.get("tiles")
    if core.tiles is not None and tiles is not None:
        core.tiles.tile_stage = np.array(tiles["tile_stage"])
        if core.curriculum is not None:
            core.curriculum.load_state_dict(tiles["curriculum"])


def env_diagnostics(core: envs.LocomotionCore) -> dict[str, float]:
    """The env's own training state as metrics: the terrain curriculum's caps and mean stage,
    the command curriculum's per-axis lag and the tracking weight (empty where off)."""
    row: dict[str, float] = {}
    if core.curriculum is not None:
        row.update(
            {
                f"curriculum/{t}": float(c)
                for t, c in zip(core.curriculum.types, core.curriculum.caps)
            }
        )
        row["curriculum/mean_stage"] = float(core.tiles.tile_stage.mean())
    if core.command_focus is not None:
        row.update({f"command_lag/{a}": float(v)
                    for a, v in zip(core.command_focus.AXES, core.command_focus.lag)})  # fmt: skip
        row["k_tracking"] = core.k_tracking
    return row
