r"""Backtracking line search along a trust-region step, with a pluggable acceptance test.

Given the current parameters ``θ_old`` and a proposed full step ``Δ`` (a natural-gradient or
CPO step), try

.. math::
    θ_k = θ_{old} + β^k Δ,\qquad k = 0, 1, \dots, K_{max} − 1

(``β = decay``, ``K_max = max_backtracks``) and keep the first candidate that every acceptance
criterion accepts. The number of candidates is capped; when none is accepted the parameters are
restored to ``θ_old`` exactly (the step is *rejected*), unlike the uncapped loop of the public
IPO code.

``evaluate()`` is the caller's closure: it reads the parameters as they currently are and
returns a dict such as ``{"objective": ..., "kl": ..., "barrier_args": ...}``. A criterion is a
callable ``(candidate: dict, reference: dict) -> bool``, where ``reference`` is ``evaluate()`` at
``θ_old``; the candidate dict additionally carries ``"step_fraction"`` (``β^k``). Ready-made
criteria:

* :class:`KLWithin` — ``KL ≤ max_kl`` (IPO code: ``max_kl = 2δ``).
* :class:`ObjectiveImproved` — objective did not decrease, or improved by at least
  ``min_ratio`` times the first-order expected improvement (classic TRPO).
* :class:`AllPositive` — every barrier argument ``d_k − Ĵ_Ck > 0`` (IPO: ``log`` stays defined).
* :class:`ConstraintsSatisfied` — every constraint value ``≤ 0``, or, for a constraint that was
  already violated at ``θ_old``, not increased (CPO).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from torchrl_cmdp.optim.flat import flat_params, num_params, set_flat_params_

__all__ = [
    "LineSearchResult",
    "backtracking_line_search",
    "KLWithin",
    "ObjectiveImproved",
    "AllPositive",
    "ConstraintsSatisfied",
    "AllOf",
]

Info = Mapping[str, Any]
Criterion = Callable[[Info, Info], bool]


def _as_tensor(x: float | Tensor) -> Tensor:
    # Python floats go straight to float64 (as_tensor would round them to float32 first).
    if isinstance(x, Tensor):
        return x.detach().to(torch.float64)
    return torch.as_tensor(x, dtype=torch.float64)


def _scalar(x: float | Tensor) -> float:
    t = _as_tensor(x)
    if t.numel() != 1:
        raise ValueError(f"expected a scalar, got shape {tuple(t.shape)}.")
    return float(t.reshape(()))


def _name(criterion: Callable) -> str:
    return getattr(criterion, "name", None) or repr(criterion)


@dataclass
class LineSearchResult:
    """Outcome of :func:`backtracking_line_search`.

    Attributes:
        accepted: whether a candidate was accepted (else params were restored to ``θ_old``).
        step_fraction: ``β^k`` of the accepted candidate, ``0.0`` when rejected.
        n_evals: number of ``evaluate()`` calls, the reference evaluation included.
        info: ``evaluate()`` at the accepted candidate (with ``"step_fraction"``), or at
            ``θ_old`` when rejected; plus ``"reference"`` (the ``θ_old`` evaluation) and
            ``"history"``: one ``(step_fraction, [names of failed criteria])`` per candidate.
    """

    accepted: bool
    step_fraction: float
    n_evals: int
    info: dict[str, Any] = field(default_factory=dict)


def backtracking_line_search(
    params: Sequence[Tensor],
    full_step: Tensor,
    evaluate: Callable[[], Mapping[str, float | Tensor]],
    accept: Criterion | Sequence[Criterion],
    *,
    max_backtracks: int = 10,
    decay: float = 0.8,
    reference: Mapping[str, float | Tensor] | None = None,
    no_grad: bool = True,
) -> LineSearchResult:
    """Tries ``θ_old + decay^k · full_step`` for ``k = 0..max_backtracks-1``.

    Args:
        params: the parameters, modified in place.
        full_step: flat step ``Δ`` (``num_params(params)`` entries).
        evaluate: closure evaluating the current parameters, returns a dict.
        accept: a criterion ``(candidate, reference) -> bool`` or a sequence of them (all must
            accept).
        max_backtracks: maximum number of candidates (``≥ 1``), i.e. of ``evaluate()`` calls
            besides the reference one.
        decay: shrink factor ``β ∈ (0, 1)``.
        reference: ``evaluate()`` at ``θ_old`` if the caller already has it; otherwise it is
            computed first (one extra call, counted in ``n_evals``).
        no_grad: run ``evaluate`` under ``torch.no_grad()`` (candidates need no gradients).

    Returns:
        :class:`LineSearchResult`. On rejection the parameters equal ``θ_old`` bit for bit.
    """
    params = list(params)
    if int(max_backtracks) != max_backtracks or max_backtracks < 1:
        raise ValueError(f"max_backtracks must be an integer >= 1, got {max_backtracks}.")
    decay = float(decay)
    if not (0.0 < decay < 1.0):
        raise ValueError(f"decay must lie in (0, 1), got {decay}.")
    if full_step.dim() != 1 or full_step.numel() != num_params(params):
        raise ValueError(
            f"full_step must be 1-D with {num_params(params)} entries, got {tuple(full_step.shape)}."
        )
    criteria: list[Criterion] = [accept] if callable(accept) else list(accept)
    if not criteria:
        raise ValueError("accept needs at least one criterion.")

    theta_old = flat_params(params)
    step = full_step.detach().to(theta_old.dtype)
    ctx = torch.no_grad() if no_grad else torch.enable_grad()

    n_evals = 0
    if reference is None:
        with ctx:
            reference = dict(evaluate())
        n_evals += 1
    reference = dict(reference)

    history: list[tuple[float, list[str]]] = []
    for k in range(int(max_backtracks)):
        frac = decay**k
        set_flat_params_(params, theta_old + frac * step)
        with ctx:
            candidate = dict(evaluate())
        n_evals += 1
        candidate["step_fraction"] = frac
        failed = [_name(c) for c in criteria if not c(candidate, reference)]
        history.append((frac, failed))
        if not failed:
            candidate["reference"] = reference
            candidate["history"] = history
            return LineSearchResult(True, frac, n_evals, candidate)

    # No candidate accepted: reject the step, restoring θ_old exactly (a saved copy, not
    # θ_old + 0·Δ, so no round-off).
    set_flat_params_(params, theta_old)
    info = dict(reference)
    info["reference"] = reference
    info["history"] = history
    return LineSearchResult(False, 0.0, n_evals, info)


class KLWithin:
    """Accepts when ``candidate[key] ≤ max_kl`` (and is finite)."""

    def __init__(self, max_kl: float, key: str = "kl") -> None:
        if not (float(max_kl) >= 0.0):
            raise ValueError(f"max_kl must be >= 0, got {max_kl}.")
        self.max_kl = float(max_kl)
        self.key = key
        self.name = f"KLWithin({self.max_kl:g})"

    def __call__(self, candidate: Info, reference: Info) -> bool:
        kl = _scalar(candidate[self.key])
        return math.isfinite(kl) and kl <= self.max_kl


class ObjectiveImproved:
    r"""Accepts when the objective (to be *maximised*, ``maximize=True``) improved enough.

    With ``Δf = f(θ_k) − f(θ_old)`` (sign flipped when ``maximize=False``):

    * ``expected_improvement=None``: accept iff ``Δf ≥ 0`` (``> 0`` with ``strict``) — the IPO
      code's "barrier objective did not decrease".
    * otherwise (``E`` = first-order improvement of the *full* step, e.g. ``∇fᵀΔ``): accept iff
      ``Δf ≥ min_ratio · E · β^k`` (and ``Δf > 0`` with ``strict``) — classic TRPO's
      ``actual / expected > accept_ratio``.
    """

    def __init__(
        self,
        min_ratio: float = 0.0,
        expected_improvement: float | None = None,
        *,
        key: str = "objective",
        maximize: bool = True,
        strict: bool = False,
    ) -> None:
        if not (float(min_ratio) >= 0.0):
            raise ValueError(f"min_ratio must be >= 0, got {min_ratio}.")
        self.min_ratio = float(min_ratio)
        self.expected_improvement = (
            None if expected_improvement is None else float(expected_improvement)
        )
        self.key = key
        self.maximize = maximize
        self.strict = strict
        self.name = f"ObjectiveImproved(min_ratio={self.min_ratio:g})"

    def __call__(self, candidate: Info, reference: Info) -> bool:
        new, old = _scalar(candidate[self.key]), _scalar(reference[self.key])
        improvement = new - old if self.maximize else old - new
        if not math.isfinite(improvement):
            return False
        if self.strict and not improvement > 0.0:
            return False
        if self.expected_improvement is None:
            return improvement >= 0.0
        frac = float(candidate.get("step_fraction", 1.0))
        return improvement >= self.min_ratio * self.expected_improvement * frac


class AllPositive:
    """Accepts when every entry of ``candidate[key]`` is finite and ``> 0`` (IPO: every
    barrier argument ``d_k^i − (J_Ck + E[ratio·A_Ck]/(1−γ))`` stays positive, so the log
    barrier is defined)."""

    def __init__(self, key: str = "barrier_args") -> None:
        self.key = key
        self.name = f"AllPositive({key!r})"

    def __call__(self, candidate: Info, reference: Info) -> bool:
        v = _as_tensor(candidate[self.key])
        return bool(torch.isfinite(v).all() and (v > 0).all())


class ConstraintsSatisfied:
    r"""Accepts when every constraint value ``h_k = candidate[key][k]`` (convention
    ``h_k ≤ 0`` is satisfied, e.g. ``Ĵ_Ck − d_k``) satisfies

    .. math::
        h_k(θ_k) ≤ \max\big(h_k(θ_{old}), 0\big) + \mathrm{tol}

    when ``allow_infeasible_decrease`` (a constraint violated at ``θ_old`` may stay violated
    but must not get worse — CPO's recovery line search), else ``h_k(θ_k) ≤ tol``.
    """

    def __init__(
        self,
        key: str = "constraint_values",
        *,
        tol: float = 0.0,
        allow_infeasible_decrease: bool = True,
    ) -> None:
        self.key = key
        self.tol = float(tol)
        self.allow_infeasible_decrease = allow_infeasible_decrease
        self.name = f"ConstraintsSatisfied({key!r})"

    def __call__(self, candidate: Info, reference: Info) -> bool:
        h = _as_tensor(candidate[self.key]).reshape(-1)
        bound = torch.zeros_like(h)
        if self.allow_infeasible_decrease and self.key in reference:
            h_old = _as_tensor(reference[self.key]).reshape(-1)
            if h_old.shape != h.shape:
                raise ValueError(
                    f"{self.key}: candidate has {h.numel()} values, reference {h_old.numel()}."
                )
            bound = torch.clamp(h_old, min=0.0)
        return bool(torch.isfinite(h).all() and (h <= bound + self.tol).all())


class AllOf:
    """Conjunction of criteria (what a sequence passed as ``accept`` means)."""

    def __init__(self, *criteria: Criterion) -> None:
        if not criteria:
            raise ValueError("AllOf needs at least one criterion.")
        self.criteria = criteria
        self.name = "AllOf(" + ", ".join(_name(c) for c in criteria) + ")"

    def __call__(self, candidate: Info, reference: Info) -> bool:
        return all(c(candidate, reference) for c in self.criteria)
