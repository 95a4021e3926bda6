"""Trust-region machinery for TRPO / IPO-TRPO / CPO (pure torch; no tensordicts or envs).

* :mod:`~torchrl_cmdp.optim.flat` — flat parameter / gradient vectors.
* :mod:`~torchrl_cmdp.optim.fisher` — Fisher-vector products by double backprop.
* :mod:`~torchrl_cmdp.optim.cg` — conjugate gradient.
* :mod:`~torchrl_cmdp.optim.line_search` — capped backtracking line search with pluggable
  acceptance criteria.
* :mod:`~torchrl_cmdp.optim.cpo` — exact CPO step for ``K`` constraints.
* :mod:`~torchrl_cmdp.optim.protocols` — what an updater requires of a loss module.
* :mod:`~torchrl_cmdp.optim.critic_fit` — ``CriticFitter``: the value / cost critics' regression.
* :mod:`~torchrl_cmdp.optim.updaters` — the policy updaters that drive the loss modules:
  ``TrustRegionUpdater`` (TRPO, IPO-TRPO), ``CPOUpdater``, ``FirstOrderUpdater`` (PPO family).
"""

from torchrl_cmdp.optim.cg import conjugate_gradient
from torchrl_cmdp.optim.cpo import (
    FEASIBLE,
    INFEASIBLE,
    CPODualSolution,
    CPOStepResult,
    cpo_step,
    solve_cpo_dual,
)
from torchrl_cmdp.optim.critic_fit import CriticFitter
from torchrl_cmdp.optim.fisher import FisherVectorProduct, fisher_vector_product
from torchrl_cmdp.optim.flat import flat_grad, flat_params, num_params, set_flat_params_
from torchrl_cmdp.optim.line_search import (
    AllOf,
    AllPositive,
    ConstraintsSatisfied,
    KLWithin,
    LineSearchResult,
    ObjectiveImproved,
    backtracking_line_search,
)
from torchrl_cmdp.optim.protocols import BarrierLoss, ConstrainedSurrogateLoss, PolicyLoss
from torchrl_cmdp.optim.updaters import (
    UPDATE_DIAGNOSTICS,
    CPOUpdater,
    FirstOrderUpdater,
    TrustRegionUpdater,
)

__all__ = [
    "CriticFitter",
    "UPDATE_DIAGNOSTICS",
    "PolicyLoss",
    "BarrierLoss",
    "ConstrainedSurrogateLoss",
    "TrustRegionUpdater",
    "CPOUpdater",
    "FirstOrderUpdater",
    "flat_params",
    "set_flat_params_",
    "flat_grad",
    "num_params",
    "FisherVectorProduct",
    "fisher_vector_product",
    "conjugate_gradient",
    "LineSearchResult",
    "backtracking_line_search",
    "KLWithin",
    "ObjectiveImproved",
    "AllPositive",
    "ConstraintsSatisfied",
    "AllOf",
    "FEASIBLE",
    "INFEASIBLE",
    "CPODualSolution",
    "CPOStepResult",
    "solve_cpo_dual",
    "cpo_step",
]
