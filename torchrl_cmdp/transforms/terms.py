"""Cost terms: small, reusable functions from a step tensordict to one cost per batch element.

A :class:`CostTerm` reads tensors from the tensordict returned by ``env.step`` (the ``"next"``
sub-tensordict, i.e. signals measured at ``s'``) and returns a float32 tensor of shape
``td.batch_size``: every dimension beyond the tensordict's batch dimensions is reduced by the
term. :class:`~torchrl_cmdp.transforms.CostTransform` stacks K terms into ``("next", "cost")``.

The terms cover the shapes of cost that the paper's 11 constraints need:

=========================  ====================================================  ==============
term                       cost                                                  example
=========================  ====================================================  ==============
:class:`OutOfRangeFraction` ``(1/n) Σ_i 1[x_i ∉ [low_i, high_i]]``               joint limits
:class:`Indicator`          ``1[any(x)]`` for a boolean signal                   body contact
:class:`ThresholdExceedance` ``1[x > thr]`` (or ``<``), reduced by any/fraction  COM height
:class:`MismatchFraction`   ``(1/n) Σ_i 1[a_i ≠ b_i]``                          gait pattern
:class:`VectorNorm`         ``scale · ‖x‖_p``                                    orth. velocity
:class:`MaskedMean`         mean over masked elements of ``‖x_i‖_p``             contact velocity
:class:`MaxOver`            ``max_i x_i``                                        foot height
:class:`MeanOver`           ``(1/n) Σ_i x_i``                                    foot clearance
:class:`Negate`             ``−term``                                            foot clearance
:class:`Signal`             the (scalar) signal itself                           safety-gym cost
=========================  ====================================================  ==============
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = [
    "CostKeyError",
    "CostTerm",
    "Signal",
    "OutOfRangeFraction",
    "Indicator",
    "ThresholdExceedance",
    "MismatchFraction",
    "VectorNorm",
    "MaskedMean",
    "MaxOver",
    "MeanOver",
    "Negate",
]


def _key_str(key: NestedKey) -> str:
    if isinstance(key, tuple):
        return repr(key) if len(key) > 1 else f"'{key[0]}'"
    return f"'{key}'"


def _available(td: TensorDictBase) -> str:
    return ", ".join(sorted(_key_str(k) for k in td.keys(True, True)))


def _vector_norm(x: torch.Tensor, ord: float, dim: int = -1) -> torch.Tensor:
    # the same number; on CPU torch's ord-1 vector_norm is ~10× slower than |x|.sum() on the
    # small per-step signals (≈ 100 µs vs 9 µs for [256, 4, 2])
    if ord == 1.0:
        return x.abs().sum(dim)
    return torch.linalg.vector_norm(x, ord=ord, dim=dim)


def _as_tuple(key: NestedKey) -> NestedKey:
    return key if isinstance(key, str) else tuple(key)


class CostKeyError(KeyError):
    """A key a cost needs is missing (prints its message without KeyError's quoting)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class CostTerm:
    """Base class of cost terms. Subclasses implement :meth:`compute` on tensors.

    Attributes:
        in_keys: the tensordict keys the term reads (checked before use).
    """

    in_keys: tuple[NestedKey, ...] = ()
    #: dtypes accepted for each input; ``None`` accepts any floating or boolean dtype.
    _bool_inputs: bool = False

    def read(self, td: TensorDictBase, key: NestedKey) -> torch.Tensor:
        value = td.get(key, None)
        if value is None:
            raise CostKeyError(
                f"{type(self).__name__}: key {_key_str(key)} is missing from the tensordict "
                f"(available: {_available(td)})."
            )
        if self._bool_inputs:
            if value.dtype is not torch.bool:
                raise ValueError(
                    f"{type(self).__name__}: key {_key_str(key)} must be torch.bool, got {value.dtype}."
                )
        elif not (value.is_floating_point() or value.dtype is torch.bool):
            raise ValueError(
                f"{type(self).__name__}: key {_key_str(key)} must be a floating-point tensor, "
                f"got {value.dtype}."
            )
        return value

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        out = self.compute(td, td.batch_dims)
        if out.shape != td.batch_size:
            raise ValueError(
                f"{type(self).__name__}: produced shape {tuple(out.shape)}, expected the "
                f"tensordict batch size {tuple(td.batch_size)}."
            )
        return out if out.dtype is torch.float32 else out.to(torch.float32)

    def compute(self, td: TensorDictBase, batch_dims: int) -> torch.Tensor:
        raise NotImplementedError

    @staticmethod
    def _event_dims(x: torch.Tensor, batch_dims: int) -> tuple[int, ...]:
        return tuple(range(batch_dims, x.ndim))

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_"))
        return f"{type(self).__name__}({fields})"


class _SingleKeyTerm(CostTerm):
    """A term over one signal key (the common case)."""

    def __init__(self, key: NestedKey) -> None:
        self.key = _as_tuple(key)
        self.in_keys = (self.key,)


class Signal(_SingleKeyTerm):
    """The signal itself (a per-step scalar, optionally with a trailing singleton dim).

    Examples:
        >>> from tensordict import TensorDict
        >>> Signal("cost")(TensorDict({"cost": torch.tensor([[1.0], [0.0]])}, [2]))
        tensor([1., 0.])
    """

    def compute(self, td, batch_dims):
        x = self.read(td, self.key).float()
        if x.ndim > batch_dims and math.prod(x.shape[batch_dims:]) != 1:
            raise ValueError(
                f"Signal: key {_key_str(self.key)} must hold one value per step, got trailing "
                f"shape {tuple(x.shape[batch_dims:])}."
            )
        return x.reshape(x.shape[:batch_dims])


class OutOfRangeFraction(_SingleKeyTerm):
    """Fraction of elements outside ``[low, high]``: ``(1/n) Σ_i 1[x_i < low_i or x_i > high_i]``.

    ``low``/``high`` are scalars or tensors broadcastable to the signal's element shape (e.g.
    per-joint ranges ``[n_joints]``). Each element out of range adds ``1/n``; with
    ``reduce="any"`` the cost is instead the indicator that any element is out of range.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"q": torch.tensor([[0.0, 2.0, -2.0, 0.5]])}, [1])
        >>> OutOfRangeFraction("q", -1.0, 1.0)(td)
        tensor([0.5000])
    """

    def __init__(
        self,
        key: NestedKey,
        low: float | torch.Tensor,
        high: float | torch.Tensor,
        *,
        reduce: str = "fraction",
    ) -> None:
        if reduce not in ("fraction", "any"):
            raise ValueError(
                f"OutOfRangeFraction: 'reduce' must be 'fraction' or 'any', got {reduce!r}."
            )
        self.reduce = reduce
        super().__init__(key)
        self.low = torch.as_tensor(low, dtype=torch.float32)
        self.high = torch.as_tensor(high, dtype=torch.float32)
        if (self.low > self.high).any():
            raise ValueError(f"OutOfRangeFraction({_key_str(self.key)}): 'low' exceeds 'high'.")

    def compute(self, td, batch_dims):
        x = self.read(td, self.key)
        if self.low.device != x.device:  # follow the data's device once, not every step
            self.low, self.high = self.low.to(x.device), self.high.to(x.device)
        outside = (x < self.low) | (x > self.high)
        if x.ndim == batch_dims:
            return outside.float()
        outside = outside.flatten(batch_dims)
        return outside.any(-1).float() if self.reduce == "any" else outside.float().mean(-1)


class Indicator(_SingleKeyTerm):
    """``1`` if any element of a boolean signal is ``True`` (e.g. any body part in contact)."""

    _bool_inputs = True

    def compute(self, td, batch_dims):
        x = self.read(td, self.key)
        if x.ndim > batch_dims:
            x = x.flatten(batch_dims).any(-1)
        return x.float()


class ThresholdExceedance(_SingleKeyTerm):
    """``1[x > threshold]`` (``below=True``: ``1[x < threshold]``) reduced over elements.

    Args:
        key: signal key.
        threshold: scalar or tensor broadcastable to the element shape.
        below: count values *below* the threshold instead of above.
        reduce: ``"any"`` (indicator, 1 if any element exceeds) or ``"fraction"`` (1/n each).
    """

    def __init__(
        self,
        key: NestedKey,
        threshold: float | torch.Tensor,
        *,
        below: bool = False,
        reduce: str = "any",
    ) -> None:
        if reduce not in ("any", "fraction"):
            raise ValueError(
                f"ThresholdExceedance: 'reduce' must be 'any' or 'fraction', got {reduce!r}."
            )
        super().__init__(key)
        self.threshold = torch.as_tensor(threshold, dtype=torch.float32)
        self.below = below
        self.reduce = reduce

    def compute(self, td, batch_dims):
        x = self.read(td, self.key)
        thr = self.threshold.to(x.device)
        hit = (x < thr) if self.below else (x > thr)
        if x.ndim == batch_dims:
            return hit.float()
        hit = hit.flatten(batch_dims)
        return hit.any(-1).float() if self.reduce == "any" else hit.float().mean(-1)


class MismatchFraction(CostTerm):
    """Fraction of elements where two boolean signals differ, ``(1/n) Σ_i 1[a_i ≠ b_i]``.

    Used for the gait pattern: ``a`` = measured foot contact, ``b`` = desired contact.
    """

    _bool_inputs = True

    def __init__(self, key_a: NestedKey, key_b: NestedKey) -> None:
        self.key_a, self.key_b = _as_tuple(key_a), _as_tuple(key_b)
        self.in_keys = (self.key_a, self.key_b)

    def compute(self, td, batch_dims):
        a, b = self.read(td, self.key_a), self.read(td, self.key_b)
        if a.shape != b.shape:
            raise ValueError(
                f"MismatchFraction: {_key_str(self.key_a)} has shape {tuple(a.shape)} but "
                f"{_key_str(self.key_b)} has shape {tuple(b.shape)}."
            )
        diff = a != b
        return diff.flatten(batch_dims).float().mean(-1) if a.ndim > batch_dims else diff.float()


class VectorNorm(_SingleKeyTerm):
    """``scale · ‖x‖_ord`` over the signal's elements.

    Examples:
        The paper's orthogonal velocity ``‖(v_z, ω_x, ω_y)‖₁ / 3``:

        >>> from tensordict import TensorDict
        >>> td = TensorDict({"v": torch.tensor([[0.3, -0.3, 0.6]])}, [1])
        >>> VectorNorm("v", ord=1, scale=1 / 3)(td)
        tensor([0.4000])
    """

    def __init__(self, key: NestedKey, *, ord: float = 2.0, scale: float = 1.0) -> None:
        super().__init__(key)
        self.ord = float(ord)
        self.scale = float(scale)

    def compute(self, td, batch_dims):
        x = self.read(td, self.key).float()
        if x.ndim == batch_dims:
            return x.abs() * self.scale
        return _vector_norm(x.flatten(batch_dims), self.ord) * self.scale


class MaskedMean(CostTerm):
    """Mean over the masked elements of ``‖x_i‖_ord`` (0 where nothing is masked in).

    ``x`` has shape ``[*batch, n, *component]`` and ``mask`` (bool) ``[*batch, n]``; the norm is
    taken over the component dims (none: absolute value). The paper's contact velocity is the
    mean over feet *in contact* of the planar foot speed ``‖(v_x, v_y)‖₂``.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"v": torch.tensor([[[0.3, 0.4], [5.0, 0.0]]]),
        ...                  "c": torch.tensor([[True, False]])}, [1])
        >>> MaskedMean("v", "c")(td)
        tensor([0.5000])
    """

    def __init__(self, key: NestedKey, mask_key: NestedKey, *, ord: float = 2.0) -> None:
        self.key, self.mask_key = _as_tuple(key), _as_tuple(mask_key)
        self.in_keys = (self.key, self.mask_key)
        self.ord = float(ord)

    def compute(self, td, batch_dims):
        x = self.read(td, self.key).float()
        mask = td.get(self.mask_key, None)
        if mask is None:
            raise CostKeyError(
                f"MaskedMean: mask key {_key_str(self.mask_key)} is missing from the tensordict."
            )
        if mask.dtype is not torch.bool:
            raise ValueError(
                f"MaskedMean: mask key {_key_str(self.mask_key)} must be torch.bool, got {mask.dtype}."
            )
        if mask.ndim <= batch_dims or x.shape[: mask.ndim] != mask.shape:
            raise ValueError(
                f"MaskedMean: mask {_key_str(self.mask_key)} shape {tuple(mask.shape)} must be a "
                f"leading part of {_key_str(self.key)} shape {tuple(x.shape)} with element dims."
            )
        mag = _vector_norm(x.flatten(mask.ndim), self.ord) if x.ndim > mask.ndim else x.abs()
        mag, m = mag.flatten(batch_dims), mask.flatten(batch_dims).float()
        return (mag * m).sum(-1) / m.sum(-1).clamp_min(1.0)


class MeanOver(_SingleKeyTerm):
    """``(1/n) Σ_i x_i`` over the signal's elements (e.g. the mean swing-peak foot height)."""

    def compute(self, td, batch_dims):
        x = self.read(td, self.key).float()
        return x.flatten(batch_dims).mean(-1) if x.ndim > batch_dims else x


class MaxOver(_SingleKeyTerm):
    """``max_i x_i`` over the signal's elements (e.g. the highest foot above local terrain)."""

    def compute(self, td, batch_dims):
        x = self.read(td, self.key).float()
        return x.flatten(batch_dims).amax(-1) if x.ndim > batch_dims else x


class Negate(CostTerm):
    """``−term``: turns a lower bound ``E[f] ≥ b`` into the constraint ``E[−f] ≤ −b``."""

    def __init__(self, term: CostTerm) -> None:
        if not isinstance(term, CostTerm):
            raise ValueError(f"Negate: 'term' must be a CostTerm, got {type(term).__name__}.")
        self.term = term
        self.in_keys = term.in_keys

    def compute(self, td, batch_dims):
        return -self.term.compute(td, batch_dims).float()


def check_terms(terms: Sequence[CostTerm]) -> list[CostTerm]:
    terms = list(terms)
    for i, t in enumerate(terms):
        if not isinstance(t, CostTerm):
            raise ValueError(f"terms[{i}] must be a CostTerm, got {type(t).__name__}.")
    return terms
