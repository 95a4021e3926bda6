"""A command curriculum that trains the command axis the policy follows least.

Measured on the Go1 teacher (``benchmarks/results/teacher_default/diagnostics/README.md``): with
(v_x, v_y, ω_z) drawn together from their ranges, a policy learns the yaw rate by ~15 min, forward
walking by ~30 min and lateral walking never — the lateral part of the tracking error stays at its
standing value while the policy earns from the other two axes. A walker *does* learn to step
sideways when lateral commands are most of what it is asked (a lateral-only stage), and keeps that
gait when all commands return. :class:`CommandFocus` makes that staging automatic:

* it measures, per axis a, the **lag** — the share of the commanded motion not followed,

  .. math:: \\ell_a = \\frac{\\sum (c_a - v_a)^2}{\\sum c_a^2} \\in [0, 1]

  (clipped), summed over envs and policy steps with an exponential forgetting of half-life
  ``halflife_steps`` policy steps; 1 = standing still, 0 = perfect tracking (with
  ``commanded_only`` the sums skip the steps where axis a's command is exactly 0: an exploring
  policy's drift on an axis nobody commands is not a lag on it);
* at each command (re)sample, with probability ``focus · min(1, gain · (max_b ℓ_b − min_b ℓ_b))``
  the new command is a *single-axis* command on axis a (the others 0), a drawn with probability
  ∝ ``(ℓ_a − min_b ℓ_b)^p``; otherwise the command is drawn as without the curriculum.

The focus engages only when one axis is left behind the others: while every axis lags alike (the
start) the commands are the paper's; once the yaw rate is learned the focused commands are forward
and lateral ones, once forward walking is learned mostly lateral ones, and when the three axes are
followed alike the curriculum falls silent — the walker → lateral → all-axes chain of the
diagnostics, driven by what the policy does instead of by wall time. (Single-axis commands from the
start halve each axis's share of the batch: ``--command-keep-prob 0.5 1 0.5`` learned the yaw rate
and forward walking later per env step than the paper's draws.)
"""

from __future__ import annotations

import numpy as np

__all__ = ["CommandFocus"]


class CommandFocus:
    """Per-axis tracking lag (exponentially forgotten) and the focused command draw.

    Args:
        focus: the largest probability that a resampled command is single-axis (reached when one
            axis is followed perfectly and another not at all), in [0, 1].
        halflife_steps: half-life of the lag's sums, in policy steps (of all envs at once), ≥ 1.
        power: p in the axis weights (ℓ_a − min ℓ)^p (larger: the most lagging axis takes more of
            the focus).
        gain: g in ``focus · min(1, g · (max ℓ − min ℓ))``, > 0: 1 makes the share proportional to
            the gap, g > 1 reaches the full ``focus`` once the gap is 1/g (a lagging axis then gets
            single-axis commands only, as in a staged curriculum).
        commanded_only: measure each axis's lag only where that axis is commanded (≠ 0). Without
            it, single-axis commands on the other axes add the policy's noise on this axis to its
            error and nothing to its command sum, so a learned axis that is rarely commanded
            looks as if it lagged.

    Example:
        >>> import numpy as np
        >>> focus = CommandFocus(focus=0.5, halflife_steps=10)
        >>> cmd = np.array([[1.0, 0.5, 1.0]])
        >>> for _ in range(100):  # follows v_x and ω_z, ignores v_y
        ...     focus.update(cmd, np.array([[1.0, 0.0, 1.0]]))
        >>> focus.lag.round(3).tolist()
        [0.0, 1.0, 0.0]
        >>> focus.axis_weights().round(3).tolist()
        [0.0, 1.0, 0.0]
        >>> round(focus.focus_probability, 3)
        0.5
    """

    AXES = ("vx", "vy", "wz")

    def __init__(
        self,
        focus: float,
        halflife_steps: float,
        power: float = 2.0,
        gain: float = 1.0,
        commanded_only: bool = False,
    ) -> None:
        if not 0.0 <= focus <= 1.0:
            raise ValueError(f"CommandFocus.focus: must lie in [0, 1], got {focus!r}")
        if not halflife_steps >= 1:
            raise ValueError(f"CommandFocus.halflife_steps: must be ≥ 1, got {halflife_steps!r}")
        if not power > 0:
            raise ValueError(f"CommandFocus.power: must be > 0, got {power!r}")
        if not gain > 0:
            raise ValueError(f"CommandFocus.gain: must be > 0, got {gain!r}")
        self.focus, self.power, self.gain = float(focus), float(power), float(gain)
        self.commanded_only = bool(commanded_only)
        self._decay = 0.5 ** (1.0 / halflife_steps)
        # sums of (c − v)² and c² per axis; equal at the start: every axis lags fully
        self.err_sq = np.ones(3)
        self.cmd_sq = np.ones(3)

    @classmethod
    def from_config(cls, config) -> CommandFocus | None:
        """The curriculum a ``LocomotionConfig`` asks for; None when it is off (``command_focus``
        0) or commands are held (nothing is sampled)."""
        if config.command_focus <= 0 or config.held_commands:
            return None
        return cls(
            config.command_focus,
            config.command_focus_halflife_steps,
            gain=config.command_focus_gain,
            commanded_only=config.command_focus_commanded_only,
        )

    @property
    def lag(self) -> np.ndarray:
        """ℓ = Σ(c − v)² / Σc² per axis (v_x, v_y, ω_z), clipped to [0, 1]; 1 where no command
        on that axis has been seen."""
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(self.cmd_sq > 1e-12, self.err_sq / self.cmd_sq, 1.0)
        return np.clip(ratio, 0.0, 1.0)

    @property
    def focus_probability(self) -> float:
        """``focus · min(1, gain · (max ℓ − min ℓ))``: 0 while the axes lag alike, ``focus`` once
        the gap reaches 1/gain."""
        lag = self.lag
        return self.focus * min(1.0, self.gain * float(lag.max() - lag.min()))

    def axis_weights(self) -> np.ndarray:
        """Probability of each axis being the focused one: ``(ℓ − min ℓ)^p`` normalised (uniform
        when the axes lag alike, where nothing is focused anyway)."""
        lag = self.lag
        w = (lag - lag.min()) ** self.power
        total = w.sum()
        return w / total if total > 0 else np.full(3, 1.0 / 3.0)

    def update(self, command: np.ndarray, velocity: np.ndarray) -> None:
        """One policy step of every env: ``command`` and the tracked ``velocity`` (v_x, v_y, ω_z)
        in the body frame, both ``[N, 3]``."""
        err = (command - velocity) ** 2
        if self.commanded_only:
            err = np.where(command != 0, err, 0.0)
        self.err_sq = self._decay * self.err_sq + err.sum(0)
        self.cmd_sq = self._decay * self.cmd_sq + (command**2).sum(0)

    def sample(
        self, rng: np.random.Generator, command: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> np.ndarray:
        """Replaces a random :attr:`focus_probability` share of the drawn ``command`` rows
        ``[n, 3]`` by single-axis commands (axis ∝ :meth:`axis_weights`, value uniform in that
        axis's ``[lo, hi]``)."""
        n = command.shape[0]
        focused = rng.random(n) < self.focus_probability
        axis = rng.choice(3, size=n, p=self.axis_weights())
        value = rng.uniform(lo[axis], hi[axis])
        out = command.copy()
        rows = np.flatnonzero(focused)
        out[rows] = 0.0
        out[rows, axis[rows]] = value[rows]
        return out

    def state_dict(self) -> dict:
        return {"err_sq": self.err_sq.copy(), "cmd_sq": self.cmd_sq.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.err_sq = np.asarray(state["err_sq"], dtype=np.float64).copy()
        self.cmd_sq = np.asarray(state["cmd_sq"], dtype=np.float64).copy()
