"""legged.teacher: the 11th constraint's limit is configured like the other ten."""

import pytest

import envs
from legged.teacher import TeacherConfig, make_agent, make_env, make_optimiser
from torchrl_cmdp.runs import parse_config


def _parse(*argv):
    from legged.teacher import PRESETS

    cfg, _ = parse_config(TeacherConfig, PRESETS, list(argv))
    return cfg


def test_a_symmetry_limit_reaches_the_loss_and_stays_out_of_the_env_costs():
    cfg = _parse("--limit", "symmetry=0.05", "--limit", "gait_pattern=0.3", "--num-envs", "2")
    assert cfg.symmetry_limit() == 0.05
    assert cfg.env_limits() == {"gait_pattern": 0.3}
    env = make_env(cfg, 2, 0)
    assert env.transform.constraints[env.transform.constraints.index("gait_pattern")].limit == 0.3
    assert "symmetry" not in env.transform.constraints.names
    core = env.base_env.core
    actor, value, cost_value = make_agent(cfg, core)
    cs = envs.paper_constraints(cfg.robot, **cfg.env_limits())
    loss, _, symmetry = make_optimiser(cfg, actor, value, cost_value, core, cs)
    assert symmetry.limit == 0.05 and loss.symmetry is symmetry


def test_the_symmetry_limit_defaults_to_the_papers_and_is_absent_when_off():
    assert TeacherConfig().symmetry_limit() == 0.1  # the paper's table
    assert TeacherConfig(symmetry=False).symmetry_limit() is None


@pytest.mark.parametrize(
    "argv, says",
    [
        (("--limit", "symmetry=0"), "symmetry=0.0 must be > 0"),
        (("--limit", "symmetry=0.1", "--symmetry", "false"), "the constraint is off"),
        (("--limit", "symetry=0.1"), "unknown constraint(s) ['symetry']"),
    ],
)
def test_bad_symmetry_limits_are_refused_naming_the_field(argv, says):
    with pytest.raises(SystemExit) as exit_:
        _parse(*argv)
    message = str(exit_.value.code)
    assert message.startswith("error: TeacherConfig.limits") and says in message, message
