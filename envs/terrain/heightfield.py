"""Height-field container, vectorised height queries, and the MuJoCo ``hfield`` that matches it.

Conventions (read these before integrating):

* **Map layout is x-major**: ``heights[i, j]`` is the ground height (m) at the grid *node*
  ``x = origin[0] + i * resolution``, ``y = origin[1] + j * resolution``. A map of shape
  ``[nx, ny]`` therefore covers ``[origin_x, origin_x + (nx-1)·res] × [origin_y, origin_y +
  (ny-1)·res]`` (nodes, not cells: ``nx`` nodes span ``nx-1`` cells).
* **Queries outside the map clamp** to the nearest edge node/segment (the terrain continues flat
  at the edge height).
* Two interpolations, both exact at the nodes:

  - ``interp="mujoco"`` (default): piecewise linear over the *same two triangles per cell that
    MuJoCo uses* (diagonal from node ``(i, j)`` to ``(i+1, j+1)``), i.e. exactly the surface
    that ``mj_ray`` and the hfield collision see (to MuJoCo's float32 storage, ~1e-7 m). This is
    the one for physics-consistent quantities (foot clearance, base height, height scan).
  - ``interp="bilinear"``: bilinear in each cell (smoother, but not what MuJoCo collides with).

  They differ only inside a cell whose four corners are not coplanar, by at most
  ``|h00 - h10 - h01 + h11| / 4`` (at the cell centre): up to ~1 cm near the block corners of
  ``steps``/``discrete_hills`` at the top stages, a few mm on hills, and zero on terrain that
  varies along one axis only (stairs along a side, inclining steps) and on flat ground.

MuJoCo mapping (done by :func:`add_hfield`; this is where hfield bugs usually come from):

* MuJoCo's hfield data are row-major ``[nrow, ncol]`` with **row = y, column = x** (row 0 at
  ``y = -ry``, column 0 at ``x = -rx``), i.e. the *transpose* of our x-major map.
* ``size = (rx, ry, z_top, z_bottom)``: half-extents ``rx = (nx-1)·res/2``, ``ry = (ny-1)·res/2``;
  the geom is centred, so its ``pos`` is the map's centre ``origin + (rx, ry)``.
* MuJoCo **normalises** the elevation data to ``[0, 1]`` (min → 0, max → 1) and multiplies by
  ``z_top``; so we pass ``(h - h_min) / (h_max - h_min)``, set ``z_top = h_max - h_min`` and put
  the geom at ``z = h_min``. A flat map gets all-zero data, a tiny ``z_top`` and ``z = h``.
* ``z_bottom`` is the thickness of the solid base below ``h_min`` (collision-only).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

__all__ = ["HeightField", "Tiles", "add_hfield", "tile_maps", "write_tile"]

_FLAT_Z_TOP = 1e-6  # MuJoCo needs z_top > 0; with all-zero data it does not change the surface


class HeightField:
    """A height map on a regular grid with vectorised height queries.

    Args:
        heights: ``[nx, ny]`` float heights (m) at the grid nodes, x-major (see module docstring).
        resolution: node spacing (m), the same in x and y.
        origin: world ``(x, y)`` of node ``[0, 0]``.
    """

    def __init__(
        self,
        heights: np.ndarray,
        resolution: float,
        origin: Sequence[float] = (0.0, 0.0),
    ) -> None:
        heights = np.asarray(heights, dtype=np.float64)
        if heights.ndim != 2 or min(heights.shape) < 2:
            raise ValueError(f"heights must be [nx>=2, ny>=2], got shape {heights.shape}")
        if not np.all(np.isfinite(heights)):
            raise ValueError("heights must be finite")
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0, got {resolution}")
        self.heights = heights
        self.resolution = float(resolution)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(2)

    # ----------------------------------------------------------------- geometry
    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape  # type: ignore[return-value]

    @property
    def extent(self) -> np.ndarray:
        """Side lengths ``(Lx, Ly)`` (m) covered by the nodes: ``(n - 1) · resolution``."""
        return (np.asarray(self.shape, dtype=np.float64) - 1.0) * self.resolution

    @property
    def center(self) -> np.ndarray:
        """World ``(x, y)`` of the map's centre."""
        return self.origin + self.extent / 2

    def node_xy(self) -> np.ndarray:
        """World coordinates of all nodes, ``[nx, ny, 2]`` (``node_xy()[i, j]`` ↔ ``heights[i, j]``)."""
        nx, ny = self.shape
        x = self.origin[0] + np.arange(nx) * self.resolution
        y = self.origin[1] + np.arange(ny) * self.resolution
        return np.stack(np.meshgrid(x, y, indexing="ij"), -1)

    # ------------------------------------------------------------------ queries
    def height(self, xy: np.ndarray, interp: str = "mujoco") -> np.ndarray:
        """Ground height at world points ``xy [..., 2]`` → ``[...]`` (no Python loops).

        Args:
            xy: world ``(x, y)`` points, any leading shape.
            interp: ``"mujoco"`` (MuJoCo's triangles, the default), ``"bilinear"`` (see the
                module docstring) or ``"nearest"`` (the nearest node's height: the surface of
                the map built from boxes, ``envs.terrain.boxes``).
        """
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape[-1] != 2:
            raise ValueError(f"xy must have a trailing dimension of 2, got {xy.shape}")
        nx, ny = self.shape
        u = np.clip((xy[..., 0] - self.origin[0]) / self.resolution, 0.0, nx - 1.0)
        v = np.clip((xy[..., 1] - self.origin[1]) / self.resolution, 0.0, ny - 1.0)
        if interp == "nearest":
            return self.heights[np.rint(u).astype(np.intp), np.rint(v).astype(np.intp)]
        i = np.minimum(np.floor(u).astype(np.intp), nx - 2)
        j = np.minimum(np.floor(v).astype(np.intp), ny - 2)
        fx = u - i
        fy = v - j
        h = self.heights
        h00 = h[i, j]
        h10 = h[i + 1, j]
        h01 = h[i, j + 1]
        h11 = h[i + 1, j + 1]
        if interp == "bilinear":
            return (h00 * (1 - fx) + h10 * fx) * (1 - fy) + (h01 * (1 - fx) + h11 * fx) * fy
        if interp == "mujoco":
            lower = h00 + fx * (h10 - h00) + fy * (h11 - h10)  # triangle (00, 10, 11): fx >= fy
            upper = h00 + fy * (h01 - h00) + fx * (h11 - h01)  # triangle (00, 01, 11): fy > fx
            return np.where(fx >= fy, lower, upper)
        raise ValueError(f"interp must be 'bilinear', 'mujoco' or 'nearest', got {interp!r}")

    __call__ = height

    # ------------------------------------------------------------------- MuJoCo
    def mujoco_size(self, base_thickness: float = 1.0) -> tuple[float, float, float, float]:
        """The hfield ``size = (rx, ry, z_top, z_bottom)`` that :func:`add_hfield` uses."""
        rx, ry = self.extent / 2
        z_range = float(self.heights.max() - self.heights.min())
        return (float(rx), float(ry), z_range if z_range > 0 else _FLAT_Z_TOP, base_thickness)

    def to_mjspec(self, spec: mujoco.MjSpec, name: str = "terrain", **kwargs) -> mujoco.MjsGeom:
        """Adds this map as an ``hfield`` asset + geom to ``spec``; see :func:`add_hfield`."""
        return add_hfield(spec, self, name=name, **kwargs)


def add_hfield(
    spec: mujoco.MjSpec,
    field: HeightField,
    *,
    name: str = "terrain",
    friction: float = 1.0,
    base_thickness: float = 1.0,
    rgba: Sequence[float] = (0.55, 0.6, 0.65, 1.0),
    z_range: tuple[float, float] | None = None,
    material: str = "",
) -> mujoco.MjsGeom:
    """Adds an ``hfield`` asset named ``name`` and a world geom named ``name`` that reproduce
    ``field`` exactly (the surface equals ``field.height(xy, interp="mujoco")``).

    The geom has ``contype = conaffinity = 1`` and ``condim = 3``, like ``builder.add_floor``.

    Args:
        spec: the model being built.
        field: the height map.
        name: asset and geom name (they live in different namespaces).
        friction: sliding friction (torsional/rolling as ``add_floor``).
        base_thickness: ``z_bottom``, the solid depth below the lowest point (m), > 0.
        rgba: geom colour (multiplies the material's texture).
        material: a material of ``spec`` (the builder's checker ``"ground"``: relief and speed
            are readable in a video); empty: plain ``rgba``.
        z_range: fixed ``(lowest, highest)`` height the asset can represent (default: the map's
            own range). Tiles rewritten later (curriculum) must stay inside it; see
            :func:`write_tile`.
    """
    if not base_thickness > 0:
        raise ValueError(f"base_thickness must be > 0, got {base_thickness}")
    h = field.heights
    if z_range is None:
        h_min = float(h.min())
        span = float(h.max()) - h_min
        size = field.mujoco_size(base_thickness)
    else:
        h_min, span = float(z_range[0]), float(z_range[1] - z_range[0])
        if not span > 0 or h.min() < h_min - 1e-9 or h.max() > z_range[1] + 1e-9:
            raise ValueError(
                f"add_hfield: z_range {z_range} must be increasing and contain the map"
            )
        size = (*(field.extent / 2), span, base_thickness)
    data = (h - h_min) / span if span > 0 else np.zeros_like(h)
    nx, ny = field.shape
    spec.add_hfield(
        name=name,
        nrow=ny,  # MuJoCo rows run along y
        ncol=nx,  # MuJoCo columns run along x
        size=list(size),
        userdata=np.ascontiguousarray(data.T, dtype=np.float32).ravel(),  # [ny, nx] row-major
    )
    cx, cy = field.center
    geom = spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname=name,
        pos=[float(cx), float(cy), h_min],
        friction=[friction, 0.005, 0.0001],
        condim=3,
        rgba=list(rgba),
    )
    if material:
        geom.material = material
    geom.contype = 1
    geom.conaffinity = 1
    return geom


class Tiles(NamedTuple):
    """Result of :func:`tile_maps`."""

    field: HeightField
    """The combined map."""
    origins: np.ndarray
    """``[n, 2]`` world ``(x, y)`` of each tile's node ``[0, 0]``."""
    centers: np.ndarray
    """``[n, 2]`` world ``(x, y)`` of each tile's centre (the natural spawn point)."""


def write_tile(
    model: mujoco.MjModel,
    hfield_id: int,
    heights: np.ndarray,
    col: int,
    row: int,
    z_range: tuple[float, float],
) -> None:
    """Writes an ``[nx, ny]`` tile into the compiled model's ``hfield_data`` at tile position
    ``(col, row)`` (collision reads it directly; no recompilation). ``heights`` is clipped into
    ``z_range``, the range the asset was built with (:func:`add_hfield`)."""
    nx, ny = heights.shape
    NX, NY = int(model.hfield_ncol[hfield_id]), int(model.hfield_nrow[hfield_id])
    adr = int(model.hfield_adr[hfield_id])
    data = model.hfield_data[adr : adr + NX * NY].reshape(NY, NX)  # a view: rows along y
    h = np.clip(heights, *z_range)
    data[row * ny : (row + 1) * ny, col * nx : (col + 1) * nx] = (
        (h - z_range[0]) / (z_range[1] - z_range[0])
    ).T


def tile_maps(
    maps: Sequence[np.ndarray],
    resolution: float,
    n_cols: int | None = None,
    origin: Sequence[float] | None = None,
) -> Tiles:
    """Places equally shaped maps side by side in one big :class:`HeightField` (one tile per env).

    Tile ``k`` sits at grid row ``k // n_cols`` (along y) and column ``k % n_cols`` (along x);
    each tile keeps its own nodes, so inside a tile ``field.height`` equals the tile's own
    interpolation exactly; between two tiles there is one cell of linear blend (edge node to edge
    node). Unused grid slots (when ``n`` is not a multiple of ``n_cols``) are flat at 0.

    Args:
        maps: ``n`` maps of one shape ``[nx, ny]`` (x-major).
        resolution: node spacing (m).
        n_cols: tiles per row along x (default ``ceil(sqrt(n))``).
        origin: world ``(x, y)`` of the big map's node ``[0, 0]``; default centres the big map on
            the world origin.
    """
    maps = [np.asarray(m, dtype=np.float64) for m in maps]
    if not maps:
        raise ValueError("need at least one map")
    shape = maps[0].shape
    if any(m.shape != shape for m in maps):
        raise ValueError("all tiles must have the same shape")
    n = len(maps)
    n_cols = int(np.ceil(np.sqrt(n))) if n_cols is None else int(n_cols)
    n_rows = int(np.ceil(n / n_cols))
    nx, ny = shape
    big = np.zeros((n_cols * nx, n_rows * ny))
    k = np.arange(n)
    col, row = k % n_cols, k // n_cols
    for m, c, r in zip(maps, col, row):  # one copy per tile, not per node
        big[c * nx : (c + 1) * nx, r * ny : (r + 1) * ny] = m
    if origin is None:
        origin = -(np.asarray(big.shape, dtype=np.float64) - 1) * resolution / 2
    field = HeightField(big, resolution, origin)
    origins = field.origin + np.stack([col * nx, row * ny], -1) * resolution
    centers = origins + (np.asarray(shape, dtype=np.float64) - 1) * resolution / 2
    return Tiles(field, origins, centers)
