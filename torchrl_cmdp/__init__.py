"""torchrl_cmdp: constrained RL (CMDPs) for TorchRL."""

from torchrl_cmdp.constraints import (
    AverageConstraint,
    Constraint,
    ConstraintSet,
    PolicyConstraint,
    ProbabilisticConstraint,
    discounted_limit,
)
from torchrl_cmdp.policy_costs import SymmetryCost

__version__ = "0.1.0"

__all__ = [
    "AverageConstraint",
    "Constraint",
    "ConstraintSet",
    "PolicyConstraint",
    "ProbabilisticConstraint",
    "SymmetryCost",
    "discounted_limit",
]
