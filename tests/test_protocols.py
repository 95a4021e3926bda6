"""The updaters' contract with the loss modules (``torchrl_cmdp.optim.protocols``): every loss
the library ships satisfies the protocol its updater needs, and an updater refuses anything else
with an error that names what is missing."""

import pytest
import torch

from tests import toy_cmdp as toy
from torchrl_cmdp.objectives import CPOLoss, IPOLoss, P3OLoss, PPOLagLoss
from torchrl_cmdp.optim import (
    BarrierLoss,
    ConstrainedSurrogateLoss,
    CPOUpdater,
    FirstOrderUpdater,
    PolicyLoss,
    TrustRegionUpdater,
)


def test_the_shipped_losses_satisfy_their_protocols():
    a = toy.make_actor()
    ipo = IPOLoss(a, toy.constraints(), gamma=toy.GAMMA)
    cpo = CPOLoss(a, toy.constraints(), gamma=toy.GAMMA)
    assert isinstance(ipo, BarrierLoss) and isinstance(cpo, ConstrainedSurrogateLoss)
    for loss in (P3OLoss(a, toy.constraints(), gamma=toy.GAMMA),
                 PPOLagLoss(a, toy.constraints(), gamma=toy.GAMMA)):  # fmt: skip
        assert isinstance(loss, PolicyLoss)
    assert not isinstance(cpo, BarrierLoss), "CPO has no barrier: the IPO check must not apply"


class _NoKL(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.actor_network = torch.nn.Linear(1, 1)

    def begin_update(self, td):
        pass


@pytest.mark.parametrize("updater", [TrustRegionUpdater, CPOUpdater, FirstOrderUpdater])
def test_an_updater_refuses_a_loss_without_the_contract(updater):
    with pytest.raises(TypeError, match=r"lacks \[.*'kl'.*\]"):
        updater(_NoKL())


class _NoLimits(_NoKL):
    num_constraints = 2

    def kl(self, td):
        return torch.zeros(())


def test_cpo_updater_refuses_a_policy_loss_without_per_constraint_limits():
    assert isinstance(_NoLimits(), PolicyLoss)
    TrustRegionUpdater(_NoLimits())  # enough for a TRPO step
    with pytest.raises(
        TypeError, match=r"not a ConstrainedSurrogateLoss \(lacks \['discounted_limits'\]"
    ):
        CPOUpdater(_NoLimits())
