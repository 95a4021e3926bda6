"""TensorDict cost transforms: env signals -> ``("next", "cost")`` of shape ``[*batch, K]``, and
``CostPenalty`` (costs folded into the reward with fixed weights: the reward-only route)."""

from torchrl_cmdp.transforms.cost import (
    SAFETY_VELOCITY_THRESHOLDS,
    CostTransform,
    SafetyVelocityCost,
)
from torchrl_cmdp.transforms.penalty import CostPenalty
from torchrl_cmdp.transforms.terms import (
    CostKeyError,
    CostTerm,
    Indicator,
    MaskedMean,
    MaxOver,
    MeanOver,
    MismatchFraction,
    Negate,
    OutOfRangeFraction,
    Signal,
    ThresholdExceedance,
    VectorNorm,
)

__all__ = [
    "SAFETY_VELOCITY_THRESHOLDS",
    "CostKeyError",
    "CostPenalty",
    "CostTerm",
    "CostTransform",
    "Indicator",
    "MaskedMean",
    "MaxOver",
    "MeanOver",
    "MismatchFraction",
    "Negate",
    "OutOfRangeFraction",
    "SafetyVelocityCost",
    "Signal",
    "ThresholdExceedance",
    "VectorNorm",
]
