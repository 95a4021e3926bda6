"""Stepped terrain as box geoms: fewer contacts than a height field, rewritten in place.

A foot sphere on a 5 cm height field touches several of its triangular prisms at once (11 foot
contacts per step on stage-9 steps vs 2.2 on the plane, ``benchmarks/ground_representation.md``);
on a box it makes one. The stepped types (discrete hills, steps, inclining steps, stairs) are
piecewise flat, so boxes hold them exactly — with vertical risers where the field ramps over one
cell. Smooth hills have no box form and stay on the field.

* :func:`box_cover` — rectangles of the node map whose boxes' union has the map as its top.
* :func:`tile_boxes` — those rectangles as boxes ``[n, 6]`` (centre, half sizes), world frame.
* :class:`BoxPool` — ``size`` box geoms compiled into the model once; :meth:`BoxPool.write` puts a
  tile's boxes into them at run time (each env's model its own) and parks the rest.

MuJoCo's midphase keeps a bounding-volume hierarchy per body, built at compile time from the
geoms' poses: a world geom moved later is invisible to collision until that tree is refitted
(:func:`refit_body_bvh`). The tree's shape stays the compiled one, so the pool is laid out — and
every tile's boxes assigned to it — in the same Z-order (Morton) over the tile: neighbouring boxes
share subtrees and the refitted tree stays tight. Parked slots repeat the last box, collision off
(``contype = conaffinity = 0``; geoms compiled that way are left out of the tree, so the pool is
compiled collidable) and invisible.

A node ``(i, j)`` of the map owns the ``resolution`` square around it: the surface is the height
of the nearest node (``HeightField.height(..., interp="nearest")``).
"""

from __future__ import annotations

import mujoco
import numba
import numpy as np

__all__ = ["BOX_PREFIX", "BoxPool", "box_cover", "refit_body_bvh", "tile_boxes"]

BOX_PREFIX = "ground_box"
_DEPTH_BELOW = 0.2  # m of box below the map's lowest point (a solid base, like the field's)


def _box_cover(h: np.ndarray, order: np.ndarray, out: np.ndarray) -> int:
    # the loop of box_cover, compiled (numba): ~ 1 ms per 161 × 161 tile instead of ~ 100 ms
    nx, ny = h.shape
    done = np.zeros((nx, ny), dtype=np.bool_)
    n = 0
    for flat in order:
        i, j = flat // ny, flat % ny
        if done[i, j]:
            continue
        v = h[i, j]
        j0 = j
        while j0 > 0 and h[i, j0 - 1] >= v:
            j0 -= 1
        j1 = j
        while j1 + 1 < ny and h[i, j1 + 1] >= v:
            j1 += 1
        i0 = i
        while i0 > 0 and (h[i0 - 1, j0 : j1 + 1] >= v).all():
            i0 -= 1
        i1 = i
        while i1 + 1 < nx and (h[i1 + 1, j0 : j1 + 1] >= v).all():
            i1 += 1
        for a in range(i0, i1 + 1):
            for b in range(j0, j1 + 1):
                if h[a, b] == v:
                    done[a, b] = True
        out[n, 0], out[n, 1], out[n, 2], out[n, 3], out[n, 4] = i0, j0, i1, j1, flat
        n += 1
    return n


_box_cover_compiled = numba.njit(cache=True, nogil=True)(_box_cover)


def box_cover(h: np.ndarray, *, compiled: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Rectangles ``[n, 4]`` of ``(i0, j0, i1, j1)`` (inclusive node ranges) and their tops
    ``[n]`` (the lowest node each spans) whose boxes, each from below the map to its top, have ``h`` [nx, ny] as the upper surface of
    their union.

    Lowest levels first: a box may reach over nodes higher than its own (their boxes rise above
    it), never over lower ones; it grows along y, then x, from the first node of its height not
    yet covered. That takes fewer boxes than an exact partition (≈ 870 vs ≈ 1070 on stage-9
    discrete hills; 729 on stage-9 steps, one per platform; 49 on stairs). ``compiled=False``
    runs the same loop in Python (the reference of the compiled one)."""
    h = np.ascontiguousarray(h, dtype=np.float64)
    order = np.argsort(h, axis=None, kind="stable").astype(np.int64)
    out = np.zeros((h.size, 5), dtype=np.int64)
    n = (_box_cover_compiled if compiled else _box_cover)(h, order, out)
    return out[:n, :4].copy(), h.ravel()[out[:n, 4]]


def _morton(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    z = np.zeros(np.shape(ix), dtype=np.int64)
    for b in range(16):
        z |= ((ix >> b) & 1) << (2 * b) | ((iy >> b) & 1) << (2 * b + 1)
    return z


def _zorder(xy: np.ndarray, lo: np.ndarray, cell: float) -> np.ndarray:
    idx = np.clip(((xy - lo) / cell).astype(np.int64), 0, (1 << 16) - 1)
    return np.argsort(_morton(idx[:, 0], idx[:, 1]), kind="stable")


def tile_boxes(h: np.ndarray, resolution: float, origin, bottom: float | None = None) -> np.ndarray:
    """The boxes of map ``h`` (node ``[0, 0]`` at world ``origin``): ``[n, 6]`` rows of centre
    ``(x, y, z)`` and half sizes, in Z-order of their centres; they reach down to ``bottom``
    (default: 0.2 m below the map's lowest node)."""
    h = np.asarray(h, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    bottom = float(h.min()) - _DEPTH_BELOW if bottom is None else float(bottom)
    r, top = box_cover(h)
    lo = origin + (r[:, :2] - 0.5) * resolution
    hi = origin + (r[:, 2:] + 0.5) * resolution
    boxes = np.column_stack([(lo + hi) / 2, (top + bottom) / 2, (hi - lo) / 2, (top - bottom) / 2])
    return boxes[_zorder(boxes[:, :2], origin - resolution, resolution)]


def refit_body_bvh(model: mujoco.MjModel, body: int = 0) -> None:
    """Recomputes the bounding boxes of ``body``'s BVH from its geoms' current poses (leaves: the
    geom's local AABB in the body frame; inner nodes: the union of their two children)."""
    a, n = int(model.body_bvhadr[body]), int(model.body_bvhnum[body])
    if n == 0:
        return
    nodes = np.arange(a, a + n)
    geom = model.bvh_nodeid[nodes]
    leaf = geom >= 0
    lo, hi = np.empty((n, 3)), np.empty((n, 3))
    g = geom[leaf]
    w, x, y, z = model.geom_quat[g].T  # unit quaternions → rotation matrices, all leaves at once
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(-1, 3, 3)  # fmt: skip
    centre = model.geom_pos[g] + np.einsum("kij,kj->ki", R, model.geom_aabb[g, :3])
    half = np.einsum("kij,kj->ki", np.abs(R), model.geom_aabb[g, 3:])
    lo[leaf], hi[leaf] = centre - half, centre + half
    depth = model.bvh_depth[nodes]
    for d in range(int(depth.max()), -1, -1):
        inner = np.flatnonzero(~leaf & (depth == d))
        if inner.size:
            c = model.bvh_child[nodes[inner]] - a
            lo[inner] = np.minimum(lo[c[:, 0]], lo[c[:, 1]])
            hi[inner] = np.maximum(hi[c[:, 0]], hi[c[:, 1]])
    model.bvh_aabb[nodes, :3] = (lo + hi) / 2
    model.bvh_aabb[nodes, 3:] = (hi - lo) / 2


class BoxPool:
    """``size`` box geoms of the world body that a tile's boxes are written into.

    Args:
        size: the most boxes a tile may need.
        extent: ``(Lx, Ly)`` of the tile, centred at the origin (the pool's compile-time layout).
        rgba: colour of a written box (parked ones are transparent).
    """

    def __init__(self, size: int, extent, rgba=(0.5, 0.5, 0.5, 1.0)) -> None:
        if size < 1:
            raise ValueError(f"BoxPool: 'size' must be ≥ 1, got {size}")
        self.size, self.rgba = int(size), np.asarray(rgba, dtype=np.float64)
        self.extent = np.asarray(extent, dtype=np.float64)
        self.names = [f"{BOX_PREFIX}{k}" for k in range(self.size)]

    def add_to(self, spec: mujoco.MjSpec, *, friction: float, material: str = "") -> None:
        """Adds the pool, collidable (so that it is in the BVH), on a Z-ordered grid below z = 0."""
        side = int(np.ceil(np.sqrt(self.size)))
        cell = self.extent / side
        ij = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), -1)
        xy = -self.extent / 2 + (ij.reshape(-1, 2) + 0.5) * cell
        xy = xy[_zorder(xy, -self.extent / 2, float(cell.min()))][: self.size]
        for name, (x, y) in zip(self.names, xy):
            g = spec.worldbody.add_geom(
                name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=[x, y, -1.0],
                size=[cell[0] / 2, cell[1] / 2, 0.1], friction=[friction, 0.005, 0.0001],
                rgba=self.rgba,
            )  # fmt: skip
            g.contype = g.conaffinity = 1
            if material:
                g.material = material

    def geom_ids(self, model: mujoco.MjModel) -> np.ndarray:
        return np.array([model.geom(n).id for n in self.names], dtype=np.int64)

    def write(self, model: mujoco.MjModel, ids: np.ndarray, boxes: np.ndarray) -> None:
        """Writes ``boxes`` [n, 6] (``n ≤ size``; none: every slot parked) into ``model``'s pool
        geoms ``ids`` and refits the world body's BVH."""
        n = len(boxes)
        if n > self.size:
            raise ValueError(f"BoxPool: a tile needs {n} boxes, the pool holds {self.size}")
        if n == 0:  # park everything as one tiny box below the ground
            boxes = np.array([[0.0, 0.0, -1.0, 1e-3, 1e-3, 1e-3]])
        full = np.concatenate([boxes, np.repeat(boxes[-1:], self.size - len(boxes), 0)])
        on = np.arange(self.size) < n
        model.geom_pos[ids] = full[:, :3]
        model.geom_size[ids] = full[:, 3:]
        model.geom_aabb[ids, :3] = 0.0
        model.geom_aabb[ids, 3:] = full[:, 3:]
        model.geom_rbound[ids] = np.linalg.norm(full[:, 3:], axis=1)
        model.geom_contype[ids] = on
        model.geom_conaffinity[ids] = on
        model.geom_rgba[ids] = np.where(on[:, None], self.rgba, 0.0)
        refit_body_bvh(model, 0)
