"""Terrain height-map generators and the per-type stage ranges of the terrain curriculum.

Every generator returns a float64 map ``[nx, ny]`` of heights (m) at the nodes of a grid with
``resolution`` m between nodes, **x-major** (``h[i, j]`` at ``x = i·res``, ``y = j·res`` from
the map's origin, see :mod:`envs.terrain.heightfield`). A *block/tread of s nodes* is flat over
``s`` consecutive nodes; between two different levels the surface ramps over one cell (a grid
cannot hold a vertical face), so a riser is exact in height and one cell wide.

Each type has two parameters; the first is a height and is 0 at stage 0, where the map is exactly
flat (all zeros). Randomness comes only from the ``rng`` argument (``np.random.Generator``).

Generators (all keyword-only ``shape=(nx, ny)``, ``resolution``, ``rng``):

* :func:`hills` ``(amplitude, roughness)`` — smooth random hills plus fine roughness:
  ``h = hills_part + rough_part``. ``hills_part`` is Gaussian-filtered white noise (length scale
  ``length_scale``, default 1 m) rescaled so that its **minimum is exactly −amplitude and its
  maximum exactly +amplitude** (peak-to-peak ``2·amplitude``). ``rough_part`` is i.i.d.
  ``U(−roughness, roughness)`` on a lattice of spacing ``rough_spacing`` (default 0.1 m),
  bilinearly interpolated to the nodes, so ``|rough_part| ≤ roughness``. The two parts use
  separate draws in a fixed order, so the same seed gives the same ``hills_part`` for any
  ``roughness``.
* :func:`discrete_hills` ``(height, block_size)`` — the map is cut into square cells of
  ``B = round(block_size/res)`` nodes; each cell holds one rectangular block with sides of
  ``ceil(B/2) … B`` nodes (uniform integers), at a random offset inside the cell, with a height
  ``U(−height, height)``; the rest of the cell is at 0. Blocks never overlap.
* :func:`steps` ``(height, width)`` — a field of square platforms of ``W = round(width/res)``
  nodes per side, each at a height ``U(0, height)`` (so neighbours differ by at most
  ``height``); the centre node lies in the middle of a platform.
* :func:`inclining_steps` ``(step_height, step_width)`` — a straight staircase rising
  monotonically along +x: treads of ``T = round(step_width/res)`` nodes, every riser exactly
  ``step_height``; the centre node is in the middle of the tread at height 0.
* :func:`stairs` ``(step_height, step_width)`` — pyramid stairs: a central square landing of
  about ``platform`` m (default 1 m) at height 0, surrounded by square rings of tread ``T`` nodes,
  each ring ``step_height`` higher (``direction="up"``: the robot spawned at the centre climbs
  outwards) or lower (``"down"``) than the one inside it.

Stage ranges (``TERRAINS``; linear from stage 0 to stage ``n_stages − 1``), chosen for a ~12 kg
quadruped (Go1-like: ~0.3 m standing height, ~0.2 m shank, ~0.38 m body length):

=================  =====================  ==============================
type               parameter 1 (0 → max)  parameter 2 (stage 0 → max)
=================  =====================  ==============================
hills              amplitude 0 → 0.10 m   roughness 0 → 0.03 m
discrete_hills     height 0 → 0.10 m      block_size 1.00 → 0.40 m
steps              height 0 → 0.12 m      width 0.80 → 0.30 m
inclining_steps    step_height 0 → 0.10 m step_width 0.60 → 0.30 m
stairs             step_height 0 → 0.15 m step_width 0.40 → 0.30 m
=================  =====================  ==============================

``stage_params(type, stage, n_stages)`` gives ``p = low + (high − low) · stage / (n_stages − 1)``
for both parameters; stage 0 is flat for every type because parameter 1 is 0 there.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from envs.terrain.heightfield import HeightField

__all__ = [
    "DEFAULT_N_STAGES",
    "DEFAULT_RESOLUTION",
    "DEFAULT_SHAPE",
    "TERRAINS",
    "TerrainType",
    "discrete_hills",
    "generate",
    "grid_shape",
    "hills",
    "inclining_steps",
    "stage_params",
    "stairs",
    "steps",
]

DEFAULT_RESOLUTION = 0.05
"""Default node spacing (m)."""
DEFAULT_SHAPE = (161, 161)
"""Default tile: 161 × 161 nodes = 8 m × 8 m at 0.05 m."""
DEFAULT_N_STAGES = 10


def grid_shape(
    size: tuple[float, float], resolution: float = DEFAULT_RESOLUTION
) -> tuple[int, int]:
    """Node counts ``(nx, ny)`` of a map covering ``size`` metres: ``round(size/res) + 1``."""
    return tuple(int(round(s / resolution)) + 1 for s in size)  # type: ignore[return-value]


def _rng(rng: np.random.Generator | None) -> np.random.Generator:
    return np.random.default_rng() if rng is None else rng


def _cells(length: float, resolution: float, minimum: int = 1) -> int:
    return max(minimum, int(round(length / resolution)))


def _check_nonneg(**kw: float) -> None:
    for k, v in kw.items():
        if not v >= 0:
            raise ValueError(f"{k} must be >= 0, got {v}")


def _centred_index(n: int, period: int) -> np.ndarray:
    """Index of the period each node 0..n-1 falls in, with the centre node mid-period (index 0)."""
    return np.floor_divide(np.arange(n) - n // 2 + period // 2, period)


# ----------------------------------------------------------------------------- generators
def hills(
    amplitude: float,
    roughness: float,
    *,
    shape: tuple[int, int] = DEFAULT_SHAPE,
    resolution: float = DEFAULT_RESOLUTION,
    rng: np.random.Generator | None = None,
    length_scale: float = 1.0,
    rough_spacing: float = 0.1,
) -> np.ndarray:
    """Smooth random hills (min −amplitude, max +amplitude exactly) + roughness in ±roughness.

    Args:
        amplitude: half the peak-to-peak height of the smooth part (m).
        roughness: bound of the fine uniform noise (m).
        shape: ``(nx, ny)`` nodes.
        resolution: node spacing (m).
        rng: random generator.
        length_scale: standard deviation (m) of the Gaussian low-pass filter of the hills.
        rough_spacing: lattice spacing (m) of the roughness noise.
    """
    _check_nonneg(amplitude=amplitude, roughness=roughness)
    rng = _rng(rng)
    nx, ny = shape
    noise = rng.standard_normal(shape)
    sigma = length_scale / resolution  # in nodes
    kx = np.fft.fftfreq(nx)[:, None]
    ky = np.fft.rfftfreq(ny)[None, :]
    kernel = np.exp(-2.0 * (np.pi * sigma) ** 2 * (kx**2 + ky**2))  # FFT of a Gaussian
    smooth = np.fft.irfft2(np.fft.rfft2(noise) * kernel, s=shape)
    lo, hi = smooth.min(), smooth.max()
    hills_part = amplitude * (2.0 * (smooth - lo) / (hi - lo) - 1.0)
    # roughness lattice covering the map, then bilinear to the nodes
    extent = (np.asarray(shape) - 1) * resolution
    lattice_shape = tuple(int(np.ceil(e / rough_spacing)) + 1 for e in extent)
    lattice = rng.uniform(-1.0, 1.0, lattice_shape)
    nodes = HeightField(np.zeros(shape), resolution).node_xy()
    rough_part = roughness * HeightField(lattice, rough_spacing).height(nodes, "bilinear")
    return hills_part + rough_part


def discrete_hills(
    height: float,
    block_size: float,
    *,
    shape: tuple[int, int] = DEFAULT_SHAPE,
    resolution: float = DEFAULT_RESOLUTION,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Non-overlapping rectangular blocks (one per ``block_size`` cell) at heights ``U(±height)``.

    Args:
        height: bound of the block heights (m).
        block_size: cell side (m); block sides are ``ceil(B/2) … B`` nodes, ``B = round(size/res)``.
        shape: ``(nx, ny)`` nodes.
        resolution: node spacing (m).
        rng: random generator.
    """
    _check_nonneg(height=height, block_size=block_size)
    rng = _rng(rng)
    nx, ny = shape
    b = _cells(block_size, resolution, minimum=2)
    cx, cy = -(-nx // b), -(-ny // b)  # cells per axis (edge cells cropped)
    lo = -(-b // 2)
    sx = rng.integers(lo, b + 1, (cx, cy))
    sy = rng.integers(lo, b + 1, (cx, cy))
    ox = rng.integers(0, b - sx + 1)  # offsets inside the cell
    oy = rng.integers(0, b - sy + 1)
    hz = rng.uniform(-height, height, (cx, cy))
    i = np.arange(nx)[:, None]
    j = np.arange(ny)[None, :]
    ci, cj = i // b, j // b
    li, lj = i - ci * b, j - cj * b
    inside = (
        (li >= ox[ci, cj])
        & (li < ox[ci, cj] + sx[ci, cj])
        & (lj >= oy[ci, cj])
        & (lj < oy[ci, cj] + sy[ci, cj])
    )
    return np.where(inside, hz[ci, cj], 0.0)


def steps(
    height: float,
    width: float,
    *,
    shape: tuple[int, int] = DEFAULT_SHAPE,
    resolution: float = DEFAULT_RESOLUTION,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Random step field: square platforms of ``round(width/res)`` nodes at heights ``U(0, height)``.

    Args:
        height: maximum platform height (m).
        width: platform side (m).
        shape: ``(nx, ny)`` nodes.
        resolution: node spacing (m).
        rng: random generator.
    """
    _check_nonneg(height=height, width=width)
    rng = _rng(rng)
    w = _cells(width, resolution)
    pi = _centred_index(shape[0], w)
    pj = _centred_index(shape[1], w)
    pi, pj = pi - pi.min(), pj - pj.min()
    levels = rng.uniform(0.0, height, (pi.max() + 1, pj.max() + 1))
    return levels[pi[:, None], pj[None, :]]


def inclining_steps(
    step_height: float,
    step_width: float,
    *,
    shape: tuple[int, int] = DEFAULT_SHAPE,
    resolution: float = DEFAULT_RESOLUTION,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """A straight staircase rising along +x: risers ``step_height``, treads ``round(w/res)`` nodes.

    Deterministic (``rng`` is accepted for a uniform signature). Height 0 on the centre tread.

    Args:
        step_height: riser (m).
        step_width: tread (m).
        shape: ``(nx, ny)`` nodes.
        resolution: node spacing (m).
        rng: unused.
    """
    _check_nonneg(step_height=step_height, step_width=step_width)
    k = _centred_index(shape[0], _cells(step_width, resolution))
    return np.broadcast_to((k * step_height)[:, None], shape).astype(np.float64)


def stairs(
    step_height: float,
    step_width: float,
    *,
    shape: tuple[int, int] = DEFAULT_SHAPE,
    resolution: float = DEFAULT_RESOLUTION,
    rng: np.random.Generator | None = None,
    platform: float = 1.0,
    direction: str = "up",
) -> np.ndarray:
    """Pyramid stairs around a central landing: rings of tread ``round(w/res)`` nodes, riser ``h``.

    Deterministic (``rng`` is accepted for a uniform signature).

    Args:
        step_height: riser (m).
        step_width: tread (m).
        shape: ``(nx, ny)`` nodes.
        resolution: node spacing (m).
        rng: unused.
        platform: side of the central landing (m); it spans ``2·round(platform/2/res) + 1`` nodes.
        direction: ``"up"`` (heights rise outwards from the landing) or ``"down"``.
    """
    _check_nonneg(step_height=step_height, step_width=step_width, platform=platform)
    if direction not in ("up", "down"):
        raise ValueError(f"direction must be 'up' or 'down', got {direction!r}")
    t = _cells(step_width, resolution)
    half = int(round(platform / 2 / resolution))
    nx, ny = shape
    di = np.abs(np.arange(nx) - nx // 2)[:, None]
    dj = np.abs(np.arange(ny) - ny // 2)[None, :]
    d = np.maximum(di, dj)  # Chebyshev distance (nodes) to the centre node
    ring = np.where(d <= half, 0, 1 + (d - half - 1) // t)
    sign = 1.0 if direction == "up" else -1.0
    return (sign * step_height) * ring.astype(np.float64)


# ----------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class TerrainType:
    """One terrain type of the curriculum: its generator and its two parameter ranges."""

    name: str
    generator: Callable[..., np.ndarray]
    params: tuple[str, str]
    """Parameter names, in the generator's positional order."""
    low: tuple[float, float]
    """Parameters at stage 0 (the first is 0: flat)."""
    high: tuple[float, float]
    """Parameters at the last stage."""

    def params_at(self, stage: int, n_stages: int) -> tuple[float, float]:
        """The two parameters at ``stage`` of ``n_stages`` (linear from ``low`` to ``high``)."""
        if n_stages < 2:
            raise ValueError(f"n_stages must be >= 2, got {n_stages}")
        if not 0 <= stage < n_stages:
            raise ValueError(f"stage must be in [0, {n_stages - 1}], got {stage}")
        f = stage / (n_stages - 1)
        return tuple(float(lo + (hi - lo) * f) for lo, hi in zip(self.low, self.high))  # type: ignore[return-value]


TERRAINS: dict[str, TerrainType] = {
    t.name: t
    for t in (
        TerrainType("hills", hills, ("amplitude", "roughness"), (0.0, 0.0), (0.10, 0.03)),
        TerrainType(
            "discrete_hills", discrete_hills, ("height", "block_size"), (0.0, 1.0), (0.10, 0.40)
        ),
        TerrainType("steps", steps, ("height", "width"), (0.0, 0.8), (0.12, 0.30)),
        TerrainType(
            "inclining_steps",
            inclining_steps,
            ("step_height", "step_width"),
            (0.0, 0.6),
            (0.10, 0.30),
        ),
        TerrainType("stairs", stairs, ("step_height", "step_width"), (0.0, 0.4), (0.15, 0.30)),
    )
}
"""The five terrain types of the paper, in a fixed order (the curriculum's default order)."""


def stage_params(terrain: str, stage: int, n_stages: int = DEFAULT_N_STAGES) -> tuple[float, float]:
    """The two generator parameters of ``terrain`` at ``stage`` (0 = flat) of ``n_stages``."""
    return TERRAINS[terrain].params_at(stage, n_stages)


def generate(
    terrain: str,
    stage: int,
    n_stages: int = DEFAULT_N_STAGES,
    *,
    shape: tuple[int, int] = DEFAULT_SHAPE,
    resolution: float = DEFAULT_RESOLUTION,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """The map of ``terrain`` at ``stage``: ``TERRAINS[terrain].generator(*stage_params(...))``."""
    p1, p2 = stage_params(terrain, stage, n_stages)
    return TERRAINS[terrain].generator(p1, p2, shape=shape, resolution=resolution, rng=rng)
