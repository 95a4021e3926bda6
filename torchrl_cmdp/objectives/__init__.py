"""Objectives for constrained policy optimisation."""

from torchrl_cmdp.objectives.gae import MultiCostGAE

__all__ = ["MultiCostGAE"]
