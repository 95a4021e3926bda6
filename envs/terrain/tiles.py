"""One terrain tile per env, optionally driven by a curriculum.

:class:`TerrainTiles` owns the tiles of a :class:`~envs.core.LocomotionCore`. Env ``k`` lives on
tile ``k`` (8 m × 8 m) of one big :class:`HeightField` that answers every vectorised height
query (privileged scans, foot clearance, base height). In MuJoCo the tiles are either

* one height field holding all tiles, each env spawning at its tile's centre (one shared model:
  the default), or
* with per-env models (domain randomisation of model properties), one tile-sized height field
  per model centred at the origin — N copies of a field holding all N tiles would need
  N² tiles of memory (28 GB at N = 512). Env ``k``'s world point ``xy`` is then point
  ``xy + offset[k]`` of the big query field.

With ``terrain_ground="boxes"`` the stepped types are box geoms instead
(:mod:`envs.terrain.boxes`): every model holds the tile-sized field and a pool of boxes; a tile
of a stepped type goes into the pool (the field sunk out of the way, its collision off) — the
boxes within a window around the robot, rewritten as the robot moves (:meth:`follow`) — and a
hills tile into the field (the pool parked). This needs per-env models, made even without
randomisation. The query field keeps every tile's node map; a box tile's heights are its nearest
node's.

Without a curriculum every tile is generated at the config's stage. With one, every reset of env
``k`` reports its finished episode's traversability to the :class:`TerrainCurriculum`, draws a
new (type, stage) and rewrites tile ``k`` in place (``write_tile``; MuJoCo's collision reads
``hfield_data`` directly). A tile is a pure function of ``(seed, k, type, stage, episode)``, so
checkpoints keep three integers per env.
"""

from __future__ import annotations

import contextlib

import mujoco
import numpy as np

from envs.terrain.boxes import BoxPool, tile_boxes
from envs.terrain.curriculum import TerrainCurriculum
from envs.terrain.generators import TERRAINS, generate, grid_shape
from envs.terrain.heightfield import HeightField, add_hfield, tile_maps, write_tile

__all__ = ["STEPPED", "TerrainTiles"]

#: the piecewise-flat types, which ``terrain_ground="boxes"`` builds from box geoms
STEPPED = ("discrete_hills", "steps", "inclining_steps", "stairs")
_GROUND_RGBA = (0.85, 0.88, 0.92, 1.0)  # the field's and the boxes' colour (times the checker)


class TerrainTiles:
    """The tiles of N envs (see the module docstring); ``config`` is a ``LocomotionConfig``."""

    SIZE = 8.0
    #: the box window follows the robot once it is this far (m, per axis) from its centre
    RECENTRE = 0.5
    #: room (m) between the farthest foot at the home pose and the window's edge, on top of
    #: RECENTRE: a stride's reach beyond the home pose
    STRIDE = 0.35

    def __init__(self, config, *, foot_reach: float = 0.4) -> None:
        """``foot_reach``: the robot's farthest foot from its base at the home pose (m,
        horizontal); it sizes the window of boxes each model holds (``terrain_ground="boxes"``:
        a model's cost per step grows with its geoms, ≈ 40 ns per box, so the pool holds the
        boxes within ``window_half = RECENTRE + foot_reach + STRIDE`` of the robot, per axis)."""
        self.cfg, N = config, config.num_envs
        self.resolution = float(config.terrain_resolution)
        self.types = sorted(TERRAINS) if config.terrain == "mixed" else [config.terrain]
        self.shape = grid_shape((self.SIZE, self.SIZE), self.resolution)
        #: the types this env builds from boxes (``terrain_ground="boxes"``)
        self.box_types = (
            {t for t in self.types if t in STEPPED} if config.terrain_ground == "boxes" else set()
        )
        self.per_env = config.randomization.model_level or bool(self.box_types)
        self.tile_type = np.arange(N) % len(self.types)
        self.tile_stage = np.full(N, config.terrain_stage, dtype=np.int64)
        self.tile_episode = np.zeros(N, dtype=np.int64)
        self.curriculum: TerrainCurriculum | None = None
        if config.terrain_curriculum == "off":
            rng = np.random.default_rng(config.seed + 7919)  # terrain has its own stream
            maps = [self._generate(k, rng) for k in range(N)]
            lo, hi = min(float(m.min()) for m in maps), max(float(m.max()) for m in maps)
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
            # the hardest stage of each type bounds what a tile may need later
            last = config.terrain_n_stages - 1
            probe = [
                generate(t, last, config.terrain_n_stages, shape=self.shape,
                         resolution=self.resolution, rng=np.random.default_rng(s))
                for t in self.types for s in range(3)
            ]  # fmt: skip
            lo, hi = min(float(m.min()) for m in probe), max(float(m.max()) for m in probe)
        self._is_box_type = np.array([t in self.box_types for t in self.types])
        #: windows that held more boxes than the pool (the nearest were kept; the pool is sized
        #: from probes with 30 % room)
        self.box_fallbacks = 0
        self.pool: BoxPool | None = None
        self.window_half = self.RECENTRE + float(foot_reach) + self.STRIDE
        if self.box_types:
            if self.curriculum is None:  # three tiles of each type (all at one stage)
                first = [
                    k for k in range(N) if list(self.tile_type[:k]).count(self.tile_type[k]) < 3
                ]
                sized, kinds = (
                    [maps[k] for k in first],
                    [self.types[self.tile_type[k]] for k in first],
                )
            else:
                sized, kinds = probe, [t for t in self.types for _ in range(3)]
            extent = (np.asarray(self.shape) - 1) * self.resolution
            need = max((self._most_in_a_window(tile_boxes(m, self.resolution, -extent / 2))
                        for m, t in zip(sized, kinds) if t in self.box_types), default=1)  # fmt: skip
            # random draws vary the count (discrete hills): room for 30 % more
            self.pool = BoxPool(int(1.3 * need) + 16, np.full(2, 2 * self.window_half),
                                rgba=_GROUND_RGBA)  # fmt: skip
            self._pool_ids: np.ndarray | None = None
            #: every box of each env's tile (model frame), and the centre of its window
            self._boxes: list[np.ndarray] = [np.zeros((0, 6)) for _ in range(N)]
            self.window = np.zeros((N, 2))
        # the asset's fixed height range (tiles rewritten later must fit), with 25 % room
        pad = 0.25 * max(hi - lo, 0.1)
        self.z_range = (lo - pad, hi + pad)
        tiles = tile_maps(maps, self.resolution)
        self.field: HeightField = tiles.field
        self.cols = int(np.ceil(np.sqrt(N)))
        centers = np.asarray(tiles.centers, dtype=np.float64)
        # per-env models: every env at its own origin, queries shifted onto its tile
        self.offsets = centers if self.per_env else np.zeros_like(centers)
        self.spawn_xy = np.zeros_like(centers) if self.per_env else centers

    def _generate(self, k: int, rng: np.random.Generator) -> np.ndarray:
        return generate(self.types[self.tile_type[k]], int(self.tile_stage[k]),
                        self.cfg.terrain_n_stages, shape=self.shape, resolution=self.resolution,
                        rng=rng)  # fmt: skip

    def _tile_slice(self, k: int):
        nx, ny = self.shape
        c, r = k % self.cols, k // self.cols
        return slice(c * nx, (c + 1) * nx), slice(r * ny, (r + 1) * ny)

    def add_to(self, spec: mujoco.MjSpec, *, name: str, friction: float) -> None:
        """Adds the ground height field (all tiles, or one tile-sized field) as geom ``name``."""
        if self.per_env:
            extent = (np.asarray(self.shape, dtype=np.float64) - 1) * self.resolution
            asset = HeightField(np.zeros(self.shape), self.resolution, -extent / 2)
        else:
            asset = self.field
        from envs.robots.builder import GROUND_MATERIAL, add_scene_visuals

        add_scene_visuals(spec)  # lights, sky and the ground's checker (built with the robot)
        add_hfield(spec, asset, name=name, friction=friction, z_range=self.z_range,
                   rgba=_GROUND_RGBA, material=GROUND_MATERIAL)  # fmt: skip
        if self.pool is not None:
            self.pool.add_to(spec, friction=friction, material=GROUND_MATERIAL)

    @property
    def boxed(self) -> np.ndarray:
        """Which envs' tiles are boxes ``[N]`` (their type is one of ``box_types``)."""
        return self._is_box_type[self.tile_type]

    @property
    def ground_geom_names(self) -> list[str]:
        """The box pool's geoms (the field's geom is the one ``add_to`` was given)."""
        return list(self.pool.names) if self.pool is not None else []

    def height(self, xy: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Heights at world ``xy [n, ..., 2]`` of the envs ``rows`` (all N when ``None``)."""
        off = self.offsets if rows is None else self.offsets[rows]
        if self.per_env:
            xy = xy + off.reshape(off.shape[0], *([1] * (xy.ndim - 2)), 2)
        boxed = self.boxed if rows is None else self.boxed[rows]
        if not boxed.any():
            return self.field.height(xy)
        # each row queried once, by its own surface (hot path: feet, base and scans every step)
        out = np.empty(xy.shape[:-1])
        out[boxed] = self.field.height(xy[boxed], interp="nearest")
        out[~boxed] = self.field.height(xy[~boxed])
        return out

    def sync(self, model: mujoco.MjModel, models, idx, ground_geom: int) -> None:
        """Copies tiles ``idx`` of the query field into the model(s) MuJoCo collides with."""
        hid = int(model.geom_dataid[ground_geom])
        for k in np.asarray(idx, dtype=np.int64):
            h = self.field.heights[self._tile_slice(int(k))]
            if models is not None and self.per_env:
                write_tile(models[k], hid, h, 0, 0, self.z_range)
                if self.pool is not None:
                    self._sync_boxes(models[k], int(k), h, ground_geom)
            else:
                target = model if models is None else models[k]
                write_tile(target, hid, h, int(k) % self.cols, int(k) // self.cols, self.z_range)

    def _most_in_a_window(self, boxes: np.ndarray) -> int:
        """The most boxes any window position on the tile's inner 7 m × 7 m holds."""
        c = np.stack(np.meshgrid(*[np.arange(-3.5, 3.51, 0.25)] * 2, indexing="ij"), -1)
        return max(int(self._in_window(boxes, p).sum()) for p in c.reshape(-1, 2))

    def _in_window(self, boxes: np.ndarray, centre: np.ndarray) -> np.ndarray:
        lo, hi = boxes[:, :2] - boxes[:, 3:5], boxes[:, :2] + boxes[:, 3:5]
        w = self.window_half
        return ((hi >= centre - w) & (lo <= centre + w)).all(1)

    def _sync_boxes(self, m: mujoco.MjModel, k: int, h: np.ndarray, ground_geom: int) -> None:
        """Tile ``k`` into the pool (the field sunk 10 m and its collision off) or, for hills,
        the field back in place and the pool parked."""
        if self._pool_ids is None:
            self._pool_ids = self.pool.geom_ids(m)
            self._field_z = float(m.geom_pos[ground_geom, 2])
        boxed = bool(self.boxed[k])
        origin = -(np.asarray(h.shape) - 1) * self.resolution / 2
        self._boxes[k] = tile_boxes(h, self.resolution, origin) if boxed else np.zeros((0, 6))
        m.geom_contype[ground_geom] = m.geom_conaffinity[ground_geom] = 0 if boxed else 1
        m.geom_pos[ground_geom, 2] = self._field_z - (10.0 if boxed else 0.0)  # out of sight
        self._write_window(m, k, np.zeros(2))  # refits the world's BVH (the field moved too)

    def _write_window(self, m: mujoco.MjModel, k: int, centre: np.ndarray) -> None:
        boxes = self._boxes[k]
        boxes = boxes[self._in_window(boxes, centre)]  # keeps the Z-order
        if len(boxes) > self.pool.size:  # keep the nearest (never seen in the probes)
            self.box_fallbacks += 1
            d = np.abs(boxes[:, :2] - centre).max(1) - boxes[:, 3:5].min(1)
            boxes = boxes[np.sort(np.argsort(d, kind="stable")[: self.pool.size])]
        self.pool.write(m, self._pool_ids, boxes)
        self.window[k] = centre

    @contextlib.contextmanager
    def field_view(self, m: mujoco.MjModel, k: int, ground_geom: int):
        """While open, env ``k``'s model ``m`` shows its tile on the field (in place, boxes
        hidden), for rendering: the boxes hold only the window around the robot. Nothing may
        step ``m`` meanwhile."""
        if self.pool is None or not self.boxed[k]:
            yield
            return
        ids, alpha = self._pool_ids, m.geom_rgba[self._pool_ids, 3].copy()
        m.geom_pos[ground_geom, 2] = self._field_z
        m.geom_rgba[ids, 3] = 0.0
        try:
            yield
        finally:
            m.geom_pos[ground_geom, 2] = self._field_z - 10.0
            m.geom_rgba[ids, 3] = alpha

    def follow(self, models, xy: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Moves the box window of every boxed env (of ``rows``; all when ``None``) whose robot
        (base ``xy`` [n, 2], model frame) is more than ``RECENTRE`` from its window's centre."""
        if self.pool is None or models is None:
            return
        rows = np.arange(len(self.boxed)) if rows is None else np.asarray(rows)
        far = self.boxed[rows] & (np.abs(xy - self.window[rows]) > self.RECENTRE).any(1)
        for i in np.flatnonzero(far):
            k = int(rows[i])
            self._write_window(models[k], k, np.array(xy[i], dtype=np.float64))

    def regenerate(self, model, models, idx, ground_geom: int) -> None:
        """Rebuilds tiles ``idx`` from their (type, stage, episode), in the field and the model(s)."""
        for k in np.asarray(idx, dtype=np.int64):
            rng = np.random.default_rng([self.cfg.seed, 7919, int(k), int(self.tile_episode[k])])
            self.field.heights[self._tile_slice(int(k))] = np.clip(
                self._generate(int(k), rng), *self.z_range
            )
        self.sync(model, models, idx, ground_geom)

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
        self.regenerate(model, models, idx, ground_geom)

    def state_dict(self) -> dict:
        return {
            "tile_type": self.tile_type.copy(),
            "tile_stage": self.tile_stage.copy(),
            "tile_episode": self.tile_episode.copy(),
            "curriculum": self.curriculum.state_dict() if self.curriculum is not None else None,
            # where each box window is: which boxes a model holds (and in which slots) decides
            # the contact order, so a resumed run must hold the same ones to continue bit for bit
            "window": self.window.copy() if self.pool is not None else None,
        }

    def load_state_dict(self, state: dict, model, models, ground_geom: int) -> None:
        for k in ("tile_type", "tile_stage", "tile_episode"):
            setattr(self, k, np.array(state[k]))
        if self.curriculum is not None:
            self.curriculum.load_state_dict(state["curriculum"])
            self.regenerate(model, models, np.arange(len(self.tile_type)), ground_geom)
        if self.pool is not None and state.get("window") is not None and models is not None:
            for k, centre in enumerate(np.asarray(state["window"], dtype=np.float64)):
                self._write_window(models[k], k, centre)
