"""Cost critics: one backbone with K heads, or K separate networks (the baseline)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

from torchrl_cmdp.modules._inputs import cat_inputs
from torchrl_cmdp.modules.normalization import NormalizedInputs

__all__ = [
    "MultiHeadCostNet",
    "SeparateCostNets",
    "MultiHeadCostValue",
    "SeparateCostValues",
    "count_parameters",
    "matched_separate_width",
]


def count_parameters(module: nn.Module) -> int:
    """Number of trainable scalars of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


class MultiHeadCostNet(nn.Module):
    """``x ↦ [V_1(x), ..., V_K(x)]``: one MLP backbone shared by K linear heads.

    The K heads are stored as one ``Linear(hidden, K)`` — row k is head k — which is the same
    function as K separate ``Linear(hidden, 1)`` layers at a fraction of the kernel launches.
    """

    def __init__(
        self,
        in_features: int,
        num_costs: int,
        num_cells: Sequence[int] = (256, 256),
        activation_class: type[nn.Module] = nn.ELU,
    ) -> None:
        super().__init__()
        if num_costs < 1:
            raise ValueError(f"MultiHeadCostNet: 'num_costs' must be ≥ 1, got {num_costs}.")
        num_cells = list(num_cells)
        self.backbone = MLP(
            in_features=in_features,
            out_features=num_cells[-1],
            num_cells=num_cells[:-1],
            activation_class=activation_class,
            activate_last_layer=True,
        )
        self.heads = nn.Linear(num_cells[-1], num_costs)
        self.num_costs = num_costs

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        return self.heads(self.backbone(cat_inputs(*xs)))


class SeparateCostNets(nn.Module):
    """``x ↦ [V_1(x), ..., V_K(x)]`` with K independent MLPs (the multi-head baseline)."""

    def __init__(
        self,
        in_features: int,
        num_costs: int,
        num_cells: Sequence[int] = (256, 256),
        activation_class: type[nn.Module] = nn.ELU,
    ) -> None:
        super().__init__()
        if num_costs < 1:
            raise ValueError(f"SeparateCostNets: 'num_costs' must be ≥ 1, got {num_costs}.")
        self.nets = nn.ModuleList(
            MLP(
                in_features=in_features,
                out_features=1,
                num_cells=list(num_cells),
                activation_class=activation_class,
            )
            for _ in range(num_costs)
        )
        self.num_costs = num_costs

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        x = cat_inputs(*xs)
        return torch.cat([net(x) for net in self.nets], dim=-1)


def _in_features(in_features: int | None, in_keys: Sequence[NestedKey]) -> int:
    if in_features is None:
        raise ValueError(f"'in_features' is required (total size of in_keys {list(in_keys)}).")
    return int(in_features)


class MultiHeadCostValue(TensorDictModule):
    """A K-output cost critic, usable wherever torchrl expects a ``ValueOperator``.

    Reads ``in_keys`` (concatenated), writes ``cost_value`` of shape ``[*batch, K]`` — the
    value of each constraint's cost, in :class:`~torchrl_cmdp.ConstraintSet` order.

    Args:
        in_keys: observation keys (e.g. ``["observation", "privileged"]``).
        num_costs: K.
        in_features: total size of the concatenated inputs.
        num_cells: backbone widths; the heads sit on the last one.
        activation_class: backbone activation.
        out_key: output key (default ``"cost_value"``).
        normalize_inputs: put a :class:`~torchrl_cmdp.modules.RunningNormalizer` in front
            (update it with :func:`~torchrl_cmdp.modules.update_running_normalizers`).

    Examples:
        >>> from tensordict import TensorDict
        >>> critic = MultiHeadCostValue(["observation"], num_costs=3, in_features=5, num_cells=[32, 32])
        >>> critic(TensorDict({"observation": torch.randn(4, 5)}, [4]))["cost_value"].shape
        torch.Size([4, 3])
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        num_costs: int,
        *,
        in_features: int | None = None,
        num_cells: Sequence[int] = (256, 256),
        activation_class: type[nn.Module] = nn.ELU,
        out_key: NestedKey = "cost_value",
        normalize_inputs: bool = False,
    ) -> None:
        in_keys = [in_keys] if isinstance(in_keys, str) else list(in_keys)
        width = _in_features(in_features, in_keys)
        net = MultiHeadCostNet(width, num_costs, num_cells, activation_class)
        if normalize_inputs:
            net = NormalizedInputs(net, width)
        super().__init__(net, in_keys=in_keys, out_keys=[out_key])
        self.num_costs = num_costs

    def load_state_dict_by_name(
        self,
        state_dict: Mapping[str, torch.Tensor],
        saved_names: Sequence[str],
        names: Sequence[str],
    ) -> list[str]:
        """Loads a critic saved for the constraints ``saved_names`` into this one, whose K heads
        are for ``names`` (a changed constraint set: added, removed or reordered constraints).

        The backbone (and input normaliser) load as saved; head k takes the saved row of
        ``names[k]`` where the saved critic had that constraint, else keeps this critic's own
        (fresh) row; saved heads of constraints not in ``names`` are dropped. Returns the names
        whose heads are fresh — they predict nothing yet and should be fitted before their
        advantages are used.

        Example:
            >>> from tensordict import TensorDict
            >>> old = MultiHeadCostValue(["x"], num_costs=2, in_features=3, num_cells=[8])
            >>> new = MultiHeadCostValue(["x"], num_costs=3, in_features=3, num_cells=[8])
            >>> new.load_state_dict_by_name(old.state_dict(), ["gait", "slip"],
            ...                             ["slip", "height", "gait"])
            ['height']
            >>> td = TensorDict({"x": torch.randn(4, 3)}, [4])
            >>> bool((new(td.clone())["cost_value"][:, [2, 0]] == old(td)["cost_value"]).all())
            True
        """
        names, saved_names = list(names), list(saved_names)
        if len(names) != self.num_costs:
            raise ValueError(
                f"MultiHeadCostValue.load_state_dict_by_name: {len(names)} names for "
                f"{self.num_costs} heads"
            )
        for which, ns in (("names", names), ("saved_names", saved_names)):
            if len(set(ns)) != len(ns):
                raise ValueError(
                    f"MultiHeadCostValue.load_state_dict_by_name: repeated entries in {which} {ns}"
                )
        own = self.state_dict()
        if set(state_dict) != set(own):
            raise KeyError(
                "MultiHeadCostValue.load_state_dict_by_name: the saved critic has parameters "
                f"{sorted(set(state_dict) ^ set(own))} that this one lacks or the other way round"
            )
        out = {}
        for key, saved in state_dict.items():
            if key.rsplit(".", 2)[-2:] in (["heads", "weight"], ["heads", "bias"]):
                if saved.shape[0] != len(saved_names):
                    raise ValueError(
                        f"MultiHeadCostValue.load_state_dict_by_name: the saved critic has "
                        f"{saved.shape[0]} heads, saved_names has {len(saved_names)}"
                    )
                rows = own[key].clone()
                for k, name in enumerate(names):
                    if name in saved_names:
                        rows[k] = saved[saved_names.index(name)]
                out[key] = rows
            else:
                out[key] = saved
        self.load_state_dict(out)
        return [n for n in names if n not in saved_names]


class SeparateCostValues(TensorDictModule):
    """K independent cost critics behind the interface of :class:`MultiHeadCostValue`.

    ``num_cells`` sets each network's width; :func:`matched_separate_width` finds the width that
    matches a multi-head critic's parameter count (the paper's "reduced single-head" baseline).
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        num_costs: int,
        *,
        in_features: int | None = None,
        num_cells: Sequence[int] = (256, 256),
        activation_class: type[nn.Module] = nn.ELU,
        out_key: NestedKey = "cost_value",
        normalize_inputs: bool = False,
    ) -> None:
        in_keys = [in_keys] if isinstance(in_keys, str) else list(in_keys)
        width = _in_features(in_features, in_keys)
        net = SeparateCostNets(width, num_costs, num_cells, activation_class)
        if normalize_inputs:
            net = NormalizedInputs(net, width)
        super().__init__(net, in_keys=in_keys, out_keys=[out_key])
        self.num_costs = num_costs


def _separate_params(in_features: int, num_costs: int, width: int, depth: int) -> int:
    # depth hidden layers of equal width + a scalar output, per network
    per_net = (in_features + 1) * width + (depth - 1) * (width + 1) * width + (width + 1)
    return num_costs * per_net


def matched_separate_width(
    in_features: int, num_costs: int, target_params: int, depth: int = 2
) -> int:
    """Largest equal width of K separate depth-``depth`` MLPs with at most ``target_params`` in total."""
    lo, hi = 1, max(2, int(math.sqrt(target_params)) + in_features + 2)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if _separate_params(in_features, num_costs, mid, depth) <= target_params:
            lo = mid
        else:
            hi = mid - 1
    return lo
