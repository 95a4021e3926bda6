"""Each cost term against values computed by hand on crafted tensordicts."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_cmdp.transforms import (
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


def td(**kw):
    batch = next(iter(kw.values())).shape[:1]
    return TensorDict(kw, batch)


def test_out_of_range_fraction_per_joint_ranges():
    low = torch.tensor([-1.0, -1.0, 0.0, 0.0])
    high = torch.tensor([1.0, 1.0, 2.0, 2.0])
    q = torch.tensor(
        [
            [0.0, 0.0, 1.0, 1.0],  # all inside -> 0
            [1.5, 0.0, 1.0, 1.0],  # one out -> 1/4
            [1.5, -1.5, -0.1, 2.1],  # all out -> 1
            [1.0, -1.0, 0.0, 2.0],  # on the bounds is inside -> 0
        ]
    )
    out = OutOfRangeFraction("q", low, high)(td(q=q))
    torch.testing.assert_close(out, torch.tensor([0.0, 0.25, 1.0, 0.0]))
    assert out.dtype == torch.float32


def test_out_of_range_any_reduction():
    # [height ratio, tilt] against [0.6, 1.4] × [-1, 0.4]: any element out -> 1
    x = torch.tensor([[1.0, 0.1], [0.5, 0.1], [1.0, 0.9], [0.5, 0.9]])
    low, high = torch.tensor([0.6, -1.0]), torch.tensor([1.4, 0.4])
    torch.testing.assert_close(
        OutOfRangeFraction("x", low, high, reduce="any")(td(x=x)),
        torch.tensor([0.0, 1.0, 1.0, 1.0]),
    )
    torch.testing.assert_close(
        OutOfRangeFraction("x", low, high)(td(x=x)), torch.tensor([0.0, 0.5, 0.5, 1.0])
    )
    with pytest.raises(ValueError, match="reduce"):
        OutOfRangeFraction("x", low, high, reduce="all")


def test_mean_over_foot_clearance():
    h = torch.tensor([[0.04, 0.08, 0.06, 0.02]])
    torch.testing.assert_close(MeanOver("h")(td(h=h)), torch.tensor([0.05]))
    torch.testing.assert_close(Negate(MeanOver("h"))(td(h=h)), torch.tensor([-0.05]))


def test_out_of_range_fraction_2d_batch_and_nested_key():
    q = torch.tensor([[[2.0, 0.0, 0.0]], [[2.0, 2.0, 0.0]]])  # [2, 1, 3]
    t = TensorDict({"signals": {"q": q}}, [2, 1])
    out = OutOfRangeFraction(("signals", "q"), -1.0, 1.0)(t)
    torch.testing.assert_close(out, torch.tensor([[1 / 3], [2 / 3]]))


def test_indicator():
    contact = torch.tensor([[False, False, False], [False, True, False], [True, True, True]])
    torch.testing.assert_close(Indicator("c")(td(c=contact)), torch.tensor([0.0, 1.0, 1.0]))


def test_threshold_exceedance_above_below_fraction():
    h = torch.tensor([[0.30], [0.10], [0.25]])
    torch.testing.assert_close(
        ThresholdExceedance("h", 0.2, below=True)(td(h=h)), torch.tensor([0.0, 1.0, 0.0])
    )
    x = torch.tensor([[0.0, 3.0, 5.0, 1.0]])
    torch.testing.assert_close(ThresholdExceedance("x", 2.0)(td(x=x)), torch.tensor([1.0]))
    torch.testing.assert_close(
        ThresholdExceedance("x", 2.0, reduce="fraction")(td(x=x)), torch.tensor([0.5])
    )
    with pytest.raises(ValueError, match="reduce"):
        ThresholdExceedance("x", 2.0, reduce="sum")


def test_mismatch_fraction_gait():
    contact = torch.tensor([[True, False, False, True], [True, True, True, True]])
    desired = torch.tensor([[True, False, False, True], [False, True, True, False]])
    torch.testing.assert_close(
        MismatchFraction("c", "d")(td(c=contact, d=desired)), torch.tensor([0.0, 0.5])
    )
    with pytest.raises(ValueError, match="shape"):
        MismatchFraction("c", "d")(td(c=contact, d=desired[:, :3]))


def test_vector_norm_orthogonal_velocity():
    v = torch.tensor([[0.3, -0.3, 0.6], [3.0, 4.0, 0.0]])
    torch.testing.assert_close(
        VectorNorm("v", ord=1, scale=1 / 3)(td(v=v)), torch.tensor([0.4, 7 / 3])
    )
    torch.testing.assert_close(VectorNorm("v")(td(v=v)), torch.tensor([(0.54) ** 0.5, 5.0]))


@pytest.mark.parametrize("ord", [1, 2, 3, float("inf")])
def test_vector_norms_equal_torch_linalg_for_every_order(ord):
    """Whatever route a term takes for an order (ord 1 avoids torch's slow CPU kernel), the
    value is torch.linalg.vector_norm's, for VectorNorm and for MaskedMean's per-element norm."""
    g = torch.Generator().manual_seed(0)
    v = torch.randn(5, 4, 3, generator=g)
    mask = torch.tensor([[1, 0, 1, 1]] * 5, dtype=torch.bool)
    ref = torch.linalg.vector_norm(v.flatten(1), ord=ord, dim=-1) * 0.5
    torch.testing.assert_close(VectorNorm("v", ord=ord, scale=0.5)(td(v=v)), ref)
    per = torch.linalg.vector_norm(v, ord=ord, dim=-1)
    ref_masked = (per * mask).sum(-1) / mask.sum(-1)
    torch.testing.assert_close(MaskedMean("v", "m", ord=ord)(td(v=v, m=mask)), ref_masked)


def test_masked_mean_contact_velocity():
    v = torch.tensor(
        [
            [[0.3, 0.4], [6.0, 8.0], [0.0, 0.0], [1.0, 0.0]],
            [[0.3, 0.4], [6.0, 8.0], [0.0, 0.0], [1.0, 0.0]],
            [[0.3, 0.4], [6.0, 8.0], [0.0, 0.0], [1.0, 0.0]],
        ]
    )
    c = torch.tensor(
        [[True, False, False, False], [True, True, False, True], [False, False, False, False]]
    )
    # row 0: only foot 0 (0.5); row 1: (0.5 + 10 + 1)/3; row 2: nothing in contact -> 0
    torch.testing.assert_close(
        MaskedMean("v", "c")(td(v=v, c=c)), torch.tensor([0.5, 11.5 / 3, 0.0])
    )
    with pytest.raises(ValueError, match="mask"):
        MaskedMean("v", "c")(td(v=v, c=c[:, :3]))
    with pytest.raises(ValueError, match="torch.bool"):
        MaskedMean("v", "c")(td(v=v, c=c.float()))


def test_max_over_and_negate():
    h = torch.tensor([[0.01, 0.12, 0.05, 0.0], [-0.01, -0.02, -0.03, -0.04]])
    torch.testing.assert_close(MaxOver("h")(td(h=h)), torch.tensor([0.12, -0.01]))
    torch.testing.assert_close(Negate(MaxOver("h"))(td(h=h)), torch.tensor([-0.12, 0.01]))
    with pytest.raises(ValueError, match="CostTerm"):
        Negate(lambda t: t)


def test_signal_scalar():
    torch.testing.assert_close(
        Signal("cost")(td(cost=torch.tensor([[1.0], [0.0]]))), torch.tensor([1.0, 0.0])
    )
    torch.testing.assert_close(
        Signal("cost")(td(cost=torch.tensor([2.0, 0.5]))), torch.tensor([2.0, 0.5])
    )
    with pytest.raises(ValueError, match="one value per step"):
        Signal("cost")(td(cost=torch.zeros(2, 3)))


def test_missing_key_and_wrong_dtype():
    with pytest.raises(KeyError, match="'q'.*missing"):
        OutOfRangeFraction("q", -1, 1)(td(x=torch.zeros(2, 3)))
    with pytest.raises(ValueError, match="'c'.*torch.bool"):
        Indicator("c")(td(c=torch.zeros(2, 3)))
    with pytest.raises(ValueError, match="floating-point"):
        VectorNorm("v")(td(v=torch.zeros(2, 3, dtype=torch.int64)))
    with pytest.raises(ValueError, match="low"):
        OutOfRangeFraction("q", 1.0, -1.0)
