"""One terrain tile per env in one MuJoCo height field, optionally driven by a curriculum.

:class:`TerrainTiles` owns the tiles of a :class:`~envs.core.LocomotionCore`: env ``k`` lives on
tile ``k`` (8 m × 8 m, 5 cm nodes) of one big :class:`HeightField`, exported once as the model's
ground. Without a curriculum every tile is generated at the config's stage. With one, every
reset of env ``k`` reports its finished episode's traversability to the
:class:`TerrainCurriculum`, draws a new (type, stage) and rewrites tile ``k`` in the compiled
model(s) (``write_tile``; MuJoCo's collision reads ``hfield_data`` directly). A tile is a pure
function of ``(seed, k, type, stage, episode)``, so checkpoints keep three integers per env.
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs.terrain.curriculum import TerrainCurriculum
from envs.terrain.generators import TERRAINS, generate, grid_shape
from envs.terrain.heightfield import HeightField, add_hfield, tile_maps, write_tile

__all__ = ["TerrainTiles"]


class TerrainTiles:
    """The tiles of N envs (see the module docstring); ``config`` is a ``LocomotionConfig``."""

    RESOLUTION, SIZE = 0.05, 8.0

    def __init__(self, config) -> None:
        self.cfg, N = config, config.num_envs
        self.types = sorted(TERRAINS) if config.terrain == "mixed" else [config.terrain]
        self.shape = grid_shape((self.SIZE, self.SIZE), self.RESOLUTION)
        self.tile_type = np.arange(N) % len(self.types)
        self.tile_stage = np.full(N, config.terrain_stage, dtype=np.int64)
        self.tile_episode = np.zeros(N, dtype=np.int64)
        self.curriculum: TerrainCurriculum | None = None
        self.z_range: tuple[float, float] | None = None
        if config.terrain_curriculum == "off":
            rng = np.random.default_rng(config.seed + 7919)  # terrain has its own stream
            maps = [self._generate(k, rng) for k in range(N)]
        else:
            self.curriculum = TerrainCurriculum(
                self.types,
                n_stages=config.terrain_n_stages,
                threshold=config.curriculum_threshold,
                window=config.curriculum_window,
                uniform=config.terrain_curriculum == "uniform",
            )
            self.tile_stage[:] = 0
            maps = [np.zeros(self.shape) for _ in range(N)]  # stage 0 is flat; drawn at each reset
            # the asset's fixed height range: the hardest stage of each type, with 25 % room
            last = config.terrain_n_stages - 1
            probe = [
                generate(t, last, config.terrain_n_stages, shape=self.shape,
                         resolution=self.RESOLUTION, rng=np.random.default_rng(s))
                for t in self.types for s in range(3)
            ]  # fmt: skip
            lo, hi = min(float(m.min()) for m in probe), max(float(m.max()) for m in probe)
            pad = 0.25 * max(hi - lo, 0.1)
            self.z_range = (lo - pad, hi + pad)
        tiles = tile_maps(maps, self.RESOLUTION)
        self.field: HeightField = tiles.field
        self.spawn_xy = np.asarray(tiles.centers, dtype=np.float64)
        self.cols = int(np.ceil(np.sqrt(N)))
        self._hfield_id: int | None = None

    def _generate(self, k: int, rng: np.random.Generator) -> np.ndarray:
        return generate(self.types[self.tile_type[k]], int(self.tile_stage[k]),
                        self.cfg.terrain_n_stages, shape=self.shape, resolution=self.RESOLUTION,
                        rng=rng)  # fmt: skip

    def add_to(self, spec: mujoco.MjSpec, *, name: str, friction: float) -> None:
        """Adds the height field as the model's ground geom ``name``."""
        add_hfield(spec, self.field, name=name, friction=friction, z_range=self.z_range)
        spec.worldbody.add_light(pos=[0, 0, 5], dir=[0, 0, -1])

    def height(self, xy: np.ndarray) -> np.ndarray:
        return self.field.height(xy)

    def write(self, model: mujoco.MjModel, models, idx: np.ndarray, ground_geom: int) -> None:
        """Regenerates tiles ``idx`` from their (type, stage, episode) into the model(s)."""
        hid = int(model.geom_dataid[ground_geom])
        for k in idx:
            k = int(k)
            rng = np.random.default_rng([self.cfg.seed, 7919, k, int(self.tile_episode[k])])
            write_tile(model if models is None else models[k], hid, self.field,
                       self._generate(k, rng), k % self.cols, k // self.cols, self.z_range)  # fmt: skip

    def new_episodes(self, idx, scores, finished, rng, model, models, ground_geom: int) -> None:
        """Reports the ``finished`` envs' traversability ``scores`` (aligned with ``idx``), then
        draws and builds the next tiles of ``idx`` (curriculum mode only)."""
        if self.curriculum is None:
            return
        if finished.any():
            done = idx[finished]
            self.curriculum.update(self.tile_type[done], self.tile_stage[done], scores[finished])
        self.tile_type[idx], self.tile_stage[idx] = self.curriculum.sample(idx.size, rng)
        self.tile_episode[idx] += 1
        self.write(model, models, idx, ground_geom)

    def state_dict(self) -> dict:
        return {
            "tile_type": self.tile_type.copy(),
            "tile_stage": self.tile_stage.copy(),
            "tile_episode": self.tile_episode.copy(),
            "curriculum": self.curriculum.state_dict() if self.curriculum is not None else None,
        }

    def load_state_dict(self, state: dict, model, models, ground_geom: int) -> None:
        for k in ("tile_type", "tile_stage", "tile_episode"):
            setattr(self, k, np.array(state[k]))
        if self.curriculum is not None:
            self.curriculum.load_state_dict(state["curriculum"])
            self.write(model, models, np.arange(len(self.tile_type)), ground_geom)
