"""A constraint beyond the paper's eleven (``envs.register_constraint``), defined in a few lines
and used like the paper's: by name in ``--constraints``, costed beside the fused kernel's
columns, one critic head, its limit on the command line, and registered from a plugin file the
run saves."""

import textwrap

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv

import envs
from legged.teacher import PRESETS, TeacherConfig, make_agent, make_constraints, task_layout
from torchrl_cmdp import ConstraintSet, ProbabilisticConstraint
from torchrl_cmdp.training.configs import parse_config
from torchrl_cmdp.transforms import OutOfRangeFraction

PLUGIN = """
import torch
import envs
from torchrl_cmdp import ProbabilisticConstraint
from torchrl_cmdp.transforms import OutOfRangeFraction


def abduction_range(core):  # every leg's first joint within ±0.2 rad of its nominal angle
    lim = torch.full((core.nj,), float("inf"))
    lim[0::3] = 0.2
    q0 = torch.as_tensor(core.q_nominal, dtype=torch.float32)
    return OutOfRangeFraction(("signals", "joint_pos"), q0 - lim, q0 + lim, reduce="any")


envs.register_constraint(ProbabilisticConstraint("abduction_range", 0.05), abduction_range,
                         replace=True)
"""


@pytest.fixture(scope="module")
def plugin(tmp_path_factory):
    path = tmp_path_factory.mktemp("plugin") / "my_constraints.py"
    path.write_text(textwrap.dedent(PLUGIN))
    return str(path)


@pytest.mark.parametrize("fused", [True, False])
def test_a_registered_constraint_is_costed_beside_the_papers(plugin, fused):
    TeacherConfig(plugins=(plugin,)).validate()  # registers abduction_range
    cs = envs.available_constraints("go1", abduction_range=0.1)
    assert cs.names[-2:] == ["abduction_range", "symmetry"] and cs["abduction_range"].limit == 0.1
    base = envs.LeggedLocomotion(num_envs=6, seed=2, episode_length_s=0.6)
    sub = ConstraintSet([cs["gait_pattern"], cs["abduction_range"]])
    env = TransformedEnv(base, envs.paper_cost_transform(base, sub, fused=fused))
    full = TransformedEnv(base, envs.paper_cost_transform(base))
    gen = torch.Generator().manual_seed(0)
    td, seen = env.reset(), []
    for i in range(25):
        td["action"] = torch.randn(6, base.action_spec.shape[-1], generator=gen) * (0.2 + 0.2 * i)
        step, td = env.step_and_maybe_reset(td)
        nxt = step["next"]
        q = nxt["signals", "joint_pos"].double().numpy()
        q0 = base.core.q_nominal
        by_hand = (np.abs(q[:, 0::3] - q0[0::3]) > 0.2 + 1e-6).any(1)
        cost = nxt["cost"]
        assert cost.shape == (6, 2)
        np.testing.assert_array_equal(cost[:, 1].numpy(), by_hand.astype(np.float32))
        ref = full.transform.compute_cost(nxt)  # the paper's 10 on the same signals
        torch.testing.assert_close(cost[:, 0], ref[:, 5], rtol=0, atol=2e-6)
        seen.append(by_hand)
    assert np.concatenate(seen).any() and not np.concatenate(seen).all()  # both outcomes


def test_the_teacher_names_it_and_its_limit_on_the_command_line(plugin):
    argv = ["--plugins", plugin, "--constraints", "gait_pattern", "abduction_range",
            "--limit", "abduction_range=0.1"]  # fmt: skip
    cfg, _ = parse_config(TeacherConfig, PRESETS, argv)
    cs = make_constraints(cfg)
    assert cs.names == ["gait_pattern", "abduction_range"] and cs["abduction_range"].limit == 0.1
    _, _, critic = make_agent(cfg, task_layout(cfg), cs)
    assert critic.num_costs == 2
    # not named: the default set stays the paper's 11
    assert "abduction_range" not in make_constraints(TeacherConfig(plugins=(plugin,))).names
    with pytest.raises(SystemExit, match=r"^error: TeacherConfig\.plugins: cannot import"):
        parse_config(TeacherConfig, PRESETS, ["--plugins", "no_such_module_xyz"])


def test_register_constraint_refuses_what_it_cannot_use():
    term = OutOfRangeFraction(("signals", "joint_pos"), -1.0, 1.0)
    with pytest.raises(ValueError, match=r"^register_constraint: 'gait_pattern' is one of the"):
        envs.register_constraint(ProbabilisticConstraint("gait_pattern", 0.1), term)
    with pytest.raises(TypeError, match=r"^register_constraint: constraint must be a probab"):
        envs.register_constraint(envs.paper_constraints("go1")["symmetry"], term)
    with pytest.raises(TypeError, match=r"^register_constraint: term for 'x' must be a CostTerm"):
        envs.register_constraint(ProbabilisticConstraint("x", 0.1), 3.0)
    from envs.constraints import _REGISTERED

    envs.register_constraint(ProbabilisticConstraint("twice", 0.1), term, replace=True)
    try:
        with pytest.raises(ValueError, match=r"^register_constraint: 'twice' is registered"):
            envs.register_constraint(ProbabilisticConstraint("twice", 0.1), term)
    finally:
        del _REGISTERED["twice"]  # the registry is global: leave it as found
