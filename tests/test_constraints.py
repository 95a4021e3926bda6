import math

import pytest
import torch

from torchrl_cmdp import AverageConstraint, ConstraintSet, ProbabilisticConstraint, discounted_limit
from torchrl_cmdp.constraints import Constraint


def _paper_like():
    return ConstraintSet(
        [
            ProbabilisticConstraint("joint_position", 0.025),
            ProbabilisticConstraint("gait_pattern", 0.25),
            AverageConstraint("contact_velocity", 0.2, unit="m/s"),
            AverageConstraint("foot_clearance", -0.07, unit="m"),
        ]
    )


def test_names_limits_and_discounting_hand_values():
    cs = _paper_like()
    assert cs.names == ["joint_position", "gait_pattern", "contact_velocity", "foot_clearance"]
    assert cs.limits.dtype == torch.float32
    torch.testing.assert_close(cs.limits, torch.tensor([0.025, 0.25, 0.2, -0.07]))
    # d = D / (1 - γ): γ = 0.99 -> ×100, γ = 0.9 -> ×10
    torch.testing.assert_close(cs.discounted_limits(0.99), torch.tensor([2.5, 25.0, 20.0, -7.0]))
    torch.testing.assert_close(cs.discounted_limits(0.9), torch.tensor([0.25, 2.5, 2.0, -0.7]))
    assert math.isclose(discounted_limit(0.5, 0.0), 0.5)
    assert cs["contact_velocity"].unit == "m/s"
    assert cs.index("gait_pattern") == 1
    assert cs[0].kind == "probabilistic" and cs[2].kind == "average"


def test_dict_round_trip_and_overrides():
    cs = _paper_like()
    d = cs.to_dict()
    assert d["constraints"][3] == {
        "name": "foot_clearance",
        "kind": "average",
        "limit": -0.07,
        "unit": "m",
    }
    assert ConstraintSet.from_dict(d) == cs
    cs2 = cs.with_limits({"gait_pattern": 0.3})
    assert cs2.limits[1].item() == pytest.approx(0.3) and cs2.limits[0].item() == pytest.approx(
        0.025
    )
    with pytest.raises(KeyError, match="nope"):
        cs.with_limits({"nope": 1.0})
    with pytest.raises(ValueError, match="limit"):
        cs.with_limits({"gait_pattern": 1.5})


def test_limits_at_probability_bounds_are_valid():
    assert ProbabilisticConstraint("a", 0.0).limit == 0.0
    assert ProbabilisticConstraint("b", 1).limit == 1.0


@pytest.mark.parametrize(
    "build, exc, match",
    [
        (lambda: ProbabilisticConstraint("jp", 1.5), ValueError, r"'jp'.*limit.*\[0, 1\].*1.5"),
        (lambda: ProbabilisticConstraint("jp", -0.1), ValueError, r"'jp'.*limit"),
        (lambda: AverageConstraint("cv", float("nan")), ValueError, r"'cv'.*limit.*finite"),
        (lambda: AverageConstraint("cv", float("inf")), ValueError, r"'cv'.*limit.*finite"),
        (lambda: AverageConstraint("cv", "0.2"), ValueError, r"'cv'.*limit.*real number"),
        (lambda: AverageConstraint("", 0.2), ValueError, r"name"),
        (
            lambda: ConstraintSet([AverageConstraint("a", 1.0), ProbabilisticConstraint("a", 0.1)]),
            ValueError,
            r"duplicate constraint name 'a'",
        ),
        (lambda: ConstraintSet([]), ValueError, r"'constraints' is empty"),
        (lambda: ConstraintSet([0.1]), ValueError, r"element 0"),
        (
            lambda: ConstraintSet.from_dict(
                {"constraints": [{"name": "x", "kind": "max", "limit": 1}]}
            ),
            ValueError,
            r"'kind'",
        ),
        (
            lambda: ConstraintSet.from_dict(
                {"constraints": [{"name": "x", "kind": "average", "limit": 1, "lmt": 2}]}
            ),
            ValueError,
            r"unknown field.*lmt",
        ),
    ],
)
def test_bad_input_names_the_field(build, exc, match):
    with pytest.raises(exc, match=match):
        build()


def test_empty_set_allowed_for_reward_only():
    cs = ConstraintSet([], allow_empty=True)
    assert len(cs) == 0 and cs.limits.shape == (0,)


@pytest.mark.parametrize("gamma", [1.0, -0.1, float("nan")])
def test_bad_gamma(gamma):
    with pytest.raises(ValueError, match="gamma"):
        _paper_like().discounted_limits(gamma)


def test_set_protocol_equality_hash_slices_and_repr():
    jp, cv = ProbabilisticConstraint("jp", 0.025), AverageConstraint("cv", 0.2, unit="m/s")
    cs = ConstraintSet([jp, cv])
    assert cs == ConstraintSet([jp, cv]) and hash(cs) == hash(ConstraintSet([jp, cv]))
    assert cs != ConstraintSet([cv, jp]) and cs != [jp, cv]  # order matters; a list is not a set
    assert len({cs, ConstraintSet([jp, cv]), ConstraintSet([cv])}) == 2
    tail = cs[1:]
    assert isinstance(tail, ConstraintSet) and tail.names == ["cv"] and tail[0] is cv
    assert cs[5:].names == []  # an empty slice is a (reward-only) empty set, not an error
    assert cs["cv"] is cv and cs[0] is jp and cs.index("cv") == 1
    assert (
        repr(cs) == "ConstraintSet([jp(probabilistic, ≤0.025 probability), cv(average, ≤0.2 m/s)])"
    )
    assert (
        repr(ConstraintSet([AverageConstraint("h", -0.07)]))
        == "ConstraintSet([h(average, ≤-0.07)])"
    )
    with pytest.raises(KeyError, match=r"no constraint named 'x'; names are \['jp', 'cv'\]"):
        cs.index("x")


def test_overrides_keep_kind_and_unit_and_may_empty_nothing():
    cs = ConstraintSet(
        [ProbabilisticConstraint("jp", 0.025), AverageConstraint("cv", 0.2, unit="m/s")]
    )
    new = cs.with_limits({"cv": 0.1})
    assert [type(c) for c in new] == [ProbabilisticConstraint, AverageConstraint]
    assert new["cv"].unit == "m/s" and new["cv"].limit == 0.1 and new["jp"].limit == 0.025
    assert ConstraintSet([], allow_empty=True).with_limits({}).names == []
    # an integer limit is stored as a float (JSON and torch both see 1.0)
    assert isinstance(AverageConstraint("a", 1).limit, float)


def test_from_dict_edge_cases_and_messages():
    data = {
        "constraints": [{"name": "p", "kind": "probabilistic", "limit": 0.1, "unit": "probability"}]
    }
    assert ConstraintSet.from_dict(data)["p"].unit == "probability"
    # a probabilistic constraint's unit is always "probability", whatever a hand-edited file says
    data["constraints"][0]["unit"] = "m"
    assert ConstraintSet.from_dict(data)["p"].unit == "probability"
    del data["constraints"][0]["unit"]  # and a file without the field is fine
    assert ConstraintSet.from_dict(data)["p"].unit == "probability"
    assert ConstraintSet.from_dict({"constraints": []}, allow_empty=True).names == []
    with pytest.raises(
        ValueError,
        match=r"^ConstraintSet: field 'constraints' is empty; give at "
        r"least one constraint \(or allow_empty=True for reward-only training\)\.$",
    ):
        ConstraintSet.from_dict({"constraints": []})
    with pytest.raises(
        ValueError, match=r"^ConstraintSet\.from_dict: missing field 'constraints'\.$"
    ):
        ConstraintSet.from_dict({})
    with pytest.raises(
        ValueError,
        match=r"constraint 0 field 'kind' must be one of \['average', "
        r"'policy', 'probabilistic'\], got None",
    ):
        ConstraintSet.from_dict({"constraints": [{"name": "p", "limit": 0.1}]})
    with pytest.raises(
        ValueError, match=r"element 1 of 'constraints' must be a Constraint, got str"
    ):
        ConstraintSet([AverageConstraint("a", 1.0), "b"])
    with pytest.raises(TypeError, match=r"^Use ProbabilisticConstraint or AverageConstraint\.$"):
        Constraint("c", 0.1)
    with pytest.raises(ValueError, match=r"field 'limit' must be a real number, got str '0\.1'"):
        AverageConstraint("c", "0.1")
