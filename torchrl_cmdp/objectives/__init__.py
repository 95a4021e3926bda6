"""Objectives for constrained policy optimisation (torchrl ``LossModule`` style)."""

from torchrl_cmdp.objectives.baselines import CPOLoss, P3OLoss, PPOLagLoss
from torchrl_cmdp.objectives.common import ConstrainedPolicyLoss, gaussian_kl
from torchrl_cmdp.objectives.critic import ValueAndCostCriticLoss
from torchrl_cmdp.objectives.gae import MultiCostGAE
from torchrl_cmdp.objectives.ipo import IPOLoss, extended_log

__all__ = [
    "CPOLoss",
    "ConstrainedPolicyLoss",
    "IPOLoss",
    "MultiCostGAE",
    "P3OLoss",
    "PPOLagLoss",
    "ValueAndCostCriticLoss",
    "extended_log",
    "gaussian_kl",
]
