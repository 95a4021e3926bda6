"""The compiled paper costs (``PaperCostTransform``) against the generic cost terms they fuse."""

import pytest
import torch
from torchrl.envs import TransformedEnv

import envs
from envs import ENV_CONSTRAINTS, LeggedLocomotion, PaperCostTransform, paper_cost_transform
from torchrl_cmdp import AverageConstraint, ConstraintSet
from torchrl_cmdp.transforms import CostKeyError

pytest.importorskip("numba")


def _transitions(robot: str, steps: int = 60, **kw):
    """Step outputs ``[8, steps]`` of a rollout whose actions grow from gentle to violent, so
    that every constraint is violated somewhere (joints out of range, body contact, falls)."""
    base = LeggedLocomotion(robot=robot, num_envs=8, seed=5, episode_length_s=0.6, **kw)
    env = TransformedEnv(base, paper_cost_transform(base))
    gen = torch.Generator().manual_seed(0)
    td, nexts = env.reset(), []
    for i in range(steps):
        td["action"] = torch.randn(8, base.action_spec.shape[-1], generator=gen)
        td["action"] *= 0.3 + 6.0 * i / steps
        step, td = env.step_and_maybe_reset(td)
        nexts.append(step["next"].clone())
    return base, env.transform, torch.stack(nexts, 1)  # [8, steps]


@pytest.mark.parametrize(
    "robot, kw",
    [("go1", {}), ("anymal_c", {}), ("biped", {"terrain": "mixed", "terrain_stage": 3})],
    ids=["go1", "anymal_c", "biped-terrain"],
)
def test_fused_costs_equal_the_generic_terms(robot, kw):
    base, fused, nxt = _transitions(robot, **kw)
    assert isinstance(fused, PaperCostTransform) and fused.fused
    terms = paper_cost_transform(base, fused=False)
    assert not terms.fused
    step_costs = nxt["cost"]  # what the fused transform wrote at every step
    for t in range(nxt.shape[1]):
        ref = terms.compute_cost(nxt[:, t])
        torch.testing.assert_close(step_costs[:, t], ref, rtol=0, atol=2e-6)
    # the rollout exercises every cost (a column of zeros would test nothing)
    active = (step_costs != 0).flatten(0, 1).any(0)
    assert active.all(), [n for n, a in zip(ENV_CONSTRAINTS, active) if not a]
    # two batch dims ([envs, time]) give the same as step by step
    torch.testing.assert_close(fused.compute_cost(nxt), step_costs, rtol=0, atol=0)


def test_non_finite_signal_gets_the_terms_error():
    _, fused, nxt = _transitions("go1", steps=3)
    bad = nxt[:, -1].clone()
    bad["signals", "foot_height"][2, 1] = float("nan")
    with pytest.raises(ValueError, match="foot_height"):
        fused.compute_cost(bad)


def test_falls_back_to_the_terms_where_the_kernel_does_not_apply():
    base, fused, nxt = _transitions("go1", steps=3)
    one = nxt[:, -1].clone()
    ref = paper_cost_transform(base, fused=False).compute_cost(one)
    as64 = one.clone()
    as64["signals", "joint_pos"] = as64["signals", "joint_pos"].double()
    assert fused._fused_inputs(as64) is None
    torch.testing.assert_close(fused.compute_cost(as64), ref, rtol=0, atol=2e-6)
    missing = one.clone()
    del missing["signals", "foot_height"]
    with pytest.raises(CostKeyError, match="foot_height"):
        fused.compute_cost(missing)


def test_bounds_are_inclusive_as_in_the_terms():
    """A joint exactly at its limit is in range; the next float32 above it is out (both paths)."""
    base, fused, nxt = _transitions("go1", steps=2)
    one = nxt[:, -1].clone()
    hi = fused.terms[0].high
    terms = paper_cost_transform(base, fused=False)
    one["signals", "joint_pos"] = hi.expand_as(one["signals", "joint_pos"]).clone()
    assert (fused.compute_cost(one)[:, 0] == 0).all()
    above = torch.nextafter(hi, torch.full_like(hi, float("inf")))
    one["signals", "joint_pos"][:, 3] = above[3]
    torch.testing.assert_close(fused.compute_cost(one), terms.compute_cost(one), rtol=0, atol=2e-6)
    assert (fused.compute_cost(one)[:, 0] == 1 / hi.numel()).all()


def test_cost_transform_takes_the_runs_constraint_set_and_refuses_a_foreign_one():
    base = envs.LeggedLocomotion(envs.LocomotionConfig(num_envs=2))
    cs = envs.paper_constraints("go1", contact_velocity=0.1)
    t = envs.paper_cost_transform(base, cs)
    assert t.constraints == cs.measured and t.constraints["contact_velocity"].limit == 0.1
    with pytest.raises(ValueError, match="not both"):
        envs.paper_cost_transform(base, cs, contact_velocity=0.2)
    reordered = ConstraintSet([cs["gait_pattern"], cs["body_contact"]])
    with pytest.raises(
        ValueError, match=r"in the order of .*got \['gait_pattern', 'body_contact'\]$"
    ):
        envs.paper_cost_transform(base, reordered)
    with pytest.raises(ValueError, match="any non-empty subset"):
        envs.paper_cost_transform(base, cs.policy)  # symmetry only: nothing the env measures
    with pytest.raises(
        ValueError, match=r"^PaperCostTransform: no env-measured cost for \['slip'\]"
    ):
        PaperCostTransform(ConstraintSet([AverageConstraint("slip", 0.1)]), base.core)


@pytest.mark.parametrize("fused", [True, False])
def test_a_subset_of_the_constraints_gets_its_columns_of_the_full_costs(fused):
    base, full, nxt = _transitions("go1", steps=30)
    names = ["joint_velocity", "gait_pattern", "foot_height"]
    cs = envs.paper_constraints("go1")
    sub = envs.paper_cost_transform(base, ConstraintSet([cs[n] for n in names]), fused=fused)
    assert sub.constraints.names == names and sub.fused == fused
    cols = [ENV_CONSTRAINTS.index(n) for n in names]
    got = sub.compute_cost(nxt)
    assert got.shape == (*nxt.shape, 3)
    torch.testing.assert_close(got, nxt["cost"][..., cols], rtol=0, atol=2e-6)
    assert (got != 0).flatten(0, 1).any(0).all()  # each column exercised
