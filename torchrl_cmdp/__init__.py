"""torchrl_cmdp: constrained RL (CMDPs) for TorchRL."""

from torchrl_cmdp.constraints import (
    AverageConstraint,
    Constraint,
    ConstraintSet,
    ProbabilisticConstraint,
    discounted_limit,
)

__version__ = "0.1.0"

__all__ = [
    "AverageConstraint",
    "Constraint",
    "ConstraintSet",
    "ProbabilisticConstraint",
    "discounted_limit",
]
