"""legged.teacher: the 11th constraint's limit is configured like the other ten."""

import pytest

import envs
from legged.teacher import TeacherConfig, make_agent, make_constraints, make_env, make_optimiser
from torchrl_cmdp.training.configs import parse_config


def _parse(*argv):
    from legged.teacher import PRESETS

    cfg, _ = parse_config(TeacherConfig, PRESETS, list(argv))
    return cfg


def test_a_symmetry_limit_reaches_the_loss_and_stays_out_of_the_env_costs():
    cfg = _parse("--limit", "symmetry=0.05", "--limit", "gait_pattern=0.3", "--num-envs", "2")
    cs = make_constraints(cfg)
    assert len(cs) == 11 and cs["symmetry"].limit == 0.05 and cs["gait_pattern"].limit == 0.3
    assert cs.policy.names == ["symmetry"] and cs.measured.names == list(envs.ENV_CONSTRAINTS)
    env = make_env(cfg, 2, 0, cs)
    assert env.transform.constraints == cs.measured  # the env costs the ten it measures
    core = env.base_env.core
    actor, value, cost_value = make_agent(cfg, core.layout, cs)
    assert cost_value.num_costs == 10
    loss, _, policy_costs = make_optimiser(cfg, actor, value, cost_value, core.layout, cs)
    assert loss.policy_constraints == cs.policy and list(policy_costs) == ["symmetry"]
    assert loss.policy_costs == [policy_costs["symmetry"]]
    assert policy_costs["symmetry"].max_samples == cfg.symmetry_samples


def test_the_symmetry_limit_defaults_to_the_papers_and_is_absent_when_off():
    assert make_constraints(TeacherConfig())["symmetry"].limit == 0.1  # the paper's table
    off = make_constraints(TeacherConfig(symmetry=False))
    assert "symmetry" not in off.names and len(off) == 10


@pytest.mark.parametrize("algorithm", ["cpo", "p3o", "ppo"])
def test_baselines_optimise_the_measured_constraints_and_still_measure_symmetry(algorithm):
    cfg = TeacherConfig(num_envs=2, algorithm=algorithm)
    cs = make_constraints(cfg)
    env = make_env(cfg, 2, 0, cs)
    core = env.base_env.core
    actor, value, cost_value = make_agent(cfg, core.layout, cs)
    loss, _, policy_costs = make_optimiser(cfg, actor, value, cost_value, core.layout, cs)
    assert loss.num_constraints == (0 if algorithm == "ppo" else 10)
    assert len(loss.policy_constraints) == 0 and list(policy_costs) == ["symmetry"]


@pytest.mark.parametrize(
    "argv, says",
    [
        (("--limit", "symmetry=0"), "'limit' must be > 0, got 0.0"),
        (("--limit", "symmetry=0.1", "--symmetry", "false"), "the constraint is off"),
        (("--limit", "symetry=0.1"), "unknown constraint(s) ['symetry']"),
    ],
)
def test_bad_symmetry_limits_are_refused_naming_the_field(argv, says):
    with pytest.raises(SystemExit) as exit_:
        _parse(*argv)
    message = str(exit_.value.code)
    assert message.startswith("error: TeacherConfig.limits") and says in message, message
