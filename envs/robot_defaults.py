"""The per-robot values of the paper's recipe, in one table: everything not here is the same
for every robot (rewards k_c / k_s, the other constraint limits, t, α, the networks).

Source: Kim et al., the reward-coefficient table (k̂_τ per robot) and the constraint-satisfaction
table (limits in brackets where a robot's differ from the default: Go1 and Mini-cheetah have
smaller foot clearance / height limits, Atlas larger ones and a larger contact-velocity limit for
its box feet). The generic 35-kg biped takes Atlas's limits and k̂_τ 0.002 (Atlas's scaled to
its mass class: an estimate). ``--robot NAME`` is all a user types; ``--k-torque`` and
``--limit NAME=VALUE`` still override.

Mass compensation: the paper sets k_τ = s_τ·k̂_τ·m̄/m with m̄ its reference robot's mass (Raibo).
By default this suite takes m̄ = the robot's own mass (k_τ = s_τ·k̂_τ), so each k̂_τ of the table
acts on its robot as tuned; ``--torque-reference-mass 27`` (:data:`PAPER_REFERENCE_MASS`) gives
the paper's compensation (Go1 × 2.25, Mini-cheetah × 3.0, Atlas × 0.2 of the default's k_τ).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PAPER_REFERENCE_MASS", "ROBOT_DEFAULTS", "RobotDefaults", "robot_defaults"]

#: m̄ of the paper's torque-coefficient compensation k_τ = s_τ·k̂_τ·m̄/m: the mass of its
#: reference robot, Raibo (kg; our Raibo-class model weighs this). The suite's default
#: (``LocomotionConfig.torque_reference_mass`` None) uses each robot's own mass instead.
PAPER_REFERENCE_MASS = 27.0


@dataclass(frozen=True)
class RobotDefaults:
    """One robot's row of the paper's per-robot values."""

    k_torque: float
    """k̂_τ, the torque reward coefficient before mass compensation."""
    contact_velocity: float
    """Limit of the average contact-velocity constraint (m/s)."""
    foot_clearance: float
    """Limit of the average foot-clearance constraint (m; the negated swing-peak height)."""
    foot_height: float
    """Limit of the average foot-height constraint (m)."""


_DEFAULT_LIMITS = dict(contact_velocity=0.2, foot_clearance=-0.07, foot_height=0.11)
_SMALL_LIMITS = dict(contact_velocity=0.2, foot_clearance=-0.05, foot_height=0.09)
_BIPED_LIMITS = dict(contact_velocity=0.5, foot_clearance=-0.15, foot_height=0.2)

#: Built-in robot name → its row (paper's tables; ``biped``: see the module docstring).
ROBOT_DEFAULTS: dict[str, RobotDefaults] = {
    "raibo": RobotDefaults(0.005, **_DEFAULT_LIMITS),
    "hound": RobotDefaults(0.0025, **_DEFAULT_LIMITS),
    "go1": RobotDefaults(0.025, **_SMALL_LIMITS),
    "mini_cheetah": RobotDefaults(0.03, **_SMALL_LIMITS),
    "anymal_b": RobotDefaults(0.005, **_DEFAULT_LIMITS),
    "anymal_c": RobotDefaults(0.003, **_DEFAULT_LIMITS),
    "atlas": RobotDefaults(0.001, **_BIPED_LIMITS),
    "biped": RobotDefaults(0.002, **_BIPED_LIMITS),
}


def robot_defaults(robot: str) -> RobotDefaults:
    """``robot``'s row; a robot not in the table gets the reference robot's (Raibo's)."""
    return ROBOT_DEFAULTS.get(robot, ROBOT_DEFAULTS["raibo"])
