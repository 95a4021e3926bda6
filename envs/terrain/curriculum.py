"""Stage curriculum over terrain types (paper: "Student, terrain, randomisation").

Rules, exactly:

* Each type ``t`` has a cap ``N_max[t]``, starting at ``initial_cap`` (default 0).
* :meth:`TerrainCurriculum.sample` draws the type uniformly over ``types`` and, given the type,
  the stage uniformly in ``[0, N_max[t]]`` (inclusive). With ``uniform=True`` (the student) the
  stage is uniform over ``[0, n_stages − 1]`` instead.
* :meth:`TerrainCurriculum.update` reports one finished episode ``(type, stage, score)`` with a
  traversability score in ``[0, 1]``. Only episodes played **at the cap** (``stage ==
  N_max[t]``) count; they go into a per-type window holding the last ``window`` such scores.
  When the window is full (``window`` scores since the cap last changed) and its mean is
  **strictly greater** than ``threshold``, the cap rises by one (never past ``n_stages − 1``)
  and the window is emptied, so the next stage needs ``window`` fresh episodes. Otherwise the
  window slides (the oldest score drops out). Caps never fall. Episodes at other stages, at the
  last stage's cap, in ``uniform`` mode or with ``frozen=True`` change nothing.
* :meth:`state_dict` / :meth:`load_state_dict` round-trip the caps and windows through plain
  JSON types. A student "uniform over the teacher's final range" is
  ``TerrainCurriculum(..., frozen=True)`` + ``load_state_dict(teacher_state)`` (the teacher's
  caps, no further updates); ``uniform=True`` is uniform over all stages.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from envs.terrain.generators import DEFAULT_N_STAGES, TERRAINS

__all__ = ["TerrainCurriculum"]


class TerrainCurriculum:
    """Per-type stage caps raised by traversability at the cap.

    Args:
        types: terrain type names (default: all of ``TERRAINS``, in its order).
        n_stages: number of stages per type (stage ``n_stages − 1`` is the hardest).
        threshold: a cap rises when the mean score of the window exceeds this.
        window: number of episodes at the cap averaged for a decision.
        uniform: sample stages uniformly over all stages (student); no updates.
        frozen: keep the caps as they are (``update`` changes nothing).
        initial_cap: starting cap for every type.
    """

    def __init__(
        self,
        types: Sequence[str] | None = None,
        n_stages: int = DEFAULT_N_STAGES,
        threshold: float = 0.8,
        window: int = 20,
        uniform: bool = False,
        frozen: bool = False,
        initial_cap: int = 0,
    ) -> None:
        self.types = list(TERRAINS) if types is None else list(types)
        if not self.types or len(set(self.types)) != len(self.types):
            raise ValueError(f"types must be non-empty and unique, got {self.types}")
        if n_stages < 1:
            raise ValueError(f"n_stages must be >= 1, got {n_stages}")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if not 0 <= initial_cap < n_stages:
            raise ValueError(f"initial_cap must be in [0, {n_stages - 1}], got {initial_cap}")
        self.n_stages = int(n_stages)
        self.threshold = float(threshold)
        self.window = int(window)
        self.uniform = bool(uniform)
        self.frozen = bool(frozen)
        self._index = {t: k for k, t in enumerate(self.types)}
        self.caps = np.full(len(self.types), int(initial_cap), dtype=np.int64)
        self._scores: list[deque[float]] = [deque(maxlen=self.window) for _ in self.types]

    # ------------------------------------------------------------------ helpers
    def type_index(self, terrain: str | int) -> int:
        """Index of a type given by name or index."""
        if isinstance(terrain, str):
            return self._index[terrain]
        k = int(terrain)
        if not 0 <= k < len(self.types):
            raise IndexError(f"type index {k} out of range")
        return k

    def cap(self, terrain: str | int) -> int:
        """Current cap ``N_max`` of a type."""
        return int(self.caps[self.type_index(terrain)])

    def window_scores(self, terrain: str | int) -> list[float]:
        """The scores currently in a type's window (oldest first)."""
        return list(self._scores[self.type_index(terrain)])

    # ------------------------------------------------------------------- sample
    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draws ``n`` (type index, stage) pairs; names are ``self.types[type_index]``."""
        kind = rng.integers(0, len(self.types), n)
        top = np.full(n, self.n_stages - 1) if self.uniform else self.caps[kind]
        return kind, rng.integers(0, top + 1).astype(np.int64)  # uniform in [0, top]

    # ------------------------------------------------------------------- update
    def update(
        self,
        terrain: str | int | Sequence[str | int] | np.ndarray,
        stage: int | Sequence[int] | np.ndarray,
        traversability: float | Sequence[float] | np.ndarray,
    ) -> bool:
        """Reports finished episodes (scalars or equally long sequences, in order).

        Returns whether any cap rose.
        """
        terrains = [terrain] if isinstance(terrain, (str, int, np.integer)) else list(terrain)
        stages = np.atleast_1d(np.asarray(stage, dtype=np.int64))
        scores = np.atleast_1d(np.asarray(traversability, dtype=np.float64))
        if not len(terrains) == len(stages) == len(scores):
            raise ValueError("terrain, stage and traversability must have the same length")
        if np.any((scores < 0) | (scores > 1)) or not np.all(np.isfinite(scores)):
            raise ValueError("traversability must be in [0, 1]")
        raised = False
        if self.uniform or self.frozen:
            return raised
        for t, s, score in zip(terrains, stages, scores):
            k = self.type_index(t)
            cap = self.caps[k]
            if s != cap or cap >= self.n_stages - 1:
                continue
            buf = self._scores[k]
            buf.append(float(score))
            if len(buf) == self.window and float(np.mean(buf)) > self.threshold:
                self.caps[k] = cap + 1
                buf.clear()
                raised = True
        return raised

    # -------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """Caps, windows and settings as JSON-serialisable types."""
        return {
            "types": list(self.types),
            "n_stages": self.n_stages,
            "threshold": self.threshold,
            "window": self.window,
            "uniform": self.uniform,
            "caps": {t: int(c) for t, c in zip(self.types, self.caps)},
            "scores": {t: list(b) for t, b in zip(self.types, self._scores)},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores caps and windows saved by :meth:`state_dict` (types and stages must match).

        ``threshold``, ``window``, ``uniform`` and ``frozen`` stay as constructed.
        """
        if list(state["types"]) != self.types or int(state["n_stages"]) != self.n_stages:
            raise ValueError(
                f"state is for types {state['types']} with {state['n_stages']} stages, "
                f"this curriculum has {self.types} with {self.n_stages}"
            )
        caps = np.array([int(state["caps"][t]) for t in self.types], dtype=np.int64)
        if np.any((caps < 0) | (caps >= self.n_stages)):
            raise ValueError(f"caps out of range: {caps}")
        self.caps = caps
        self._scores = [
            deque((float(x) for x in state["scores"][t]), maxlen=self.window) for t in self.types
        ]

    def __repr__(self) -> str:
        caps = ", ".join(f"{t}={c}" for t, c in zip(self.types, self.caps))
        mode = " uniform" if self.uniform else (" frozen" if self.frozen else "")
        return f"TerrainCurriculum({caps}; n_stages={self.n_stages}{mode})"
