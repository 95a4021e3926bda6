"""The shared loss machinery and the baselines in detail: what the hand tests of
``test_objectives.py`` leave open (found by mutation testing, ``make mutation``).

References: torch.distributions' Gaussian KL and entropy, torchrl's own GAE (per cost, then the
batch statistics by hand), hand values on crafted batches, and exact error messages.
"""

import math
import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from test_objectives import ADV, CADV, CS, GAMMA, RATIO, _batch, _batch_with_ratios
from torch import distributions as D
from torch import nn
from torchrl.modules import ProbabilisticActor
from torchrl.objectives.value import GAE

from torchrl_cmdp import AverageConstraint, ConstraintSet, PolicyConstraint
from torchrl_cmdp.modules import make_gaussian_actor
from torchrl_cmdp.objectives import CPOLoss, IPOLoss, MultiCostGAE, P3OLoss, PPOLagLoss
from torchrl_cmdp.objectives.common import ConstrainedPolicyLoss, gaussian_kl

F64 = torch.float64


@pytest.fixture
def actor():
    torch.manual_seed(0)
    return make_gaussian_actor(["observation"], 3, 2, num_cells=[8]).double()


def _moved(actor):
    """A copy of ``actor`` with every parameter shifted, so that KL(π_old ‖ π_θ) > 0."""
    import copy

    new = copy.deepcopy(actor)
    with torch.no_grad():
        for i, p in enumerate(new.parameters()):
            p.add_(0.05 * torch.sin(torch.arange(p.numel(), dtype=F64) + i).reshape(p.shape))
    return new


def _reference_kl(td, actor):
    """Mean KL from the batch's stored Gaussians to ``actor``'s, by torch.distributions."""
    new = actor(td.select("observation").clone())
    old = D.Independent(D.Normal(td["loc"], td["scale"]), 1)
    return D.kl_divergence(old, D.Independent(D.Normal(new["loc"], new["scale"]), 1)).mean()


# ------------------------------------------------------------------ gaussian_kl and the KL


def test_gaussian_kl_equals_torch_distributions_kl_per_sample():
    g = torch.Generator().manual_seed(1)
    loc_old, loc = (
        torch.randn(5, 3, generator=g, dtype=F64),
        torch.randn(5, 3, generator=g, dtype=F64),
    )
    s_old = torch.rand(5, 3, generator=g, dtype=F64) + 0.3
    s = torch.rand(5, 3, generator=g, dtype=F64) + 0.3
    ref = D.kl_divergence(D.Normal(loc_old, s_old), D.Normal(loc, s)).sum(-1)
    torch.testing.assert_close(gaussian_kl(loc_old, s_old, loc, s), ref)
    # a leading batch dim of 2: the sum runs over the action dim only
    both = gaussian_kl(loc_old.expand(2, 5, 3), s_old.expand(2, 5, 3), loc, s)
    torch.testing.assert_close(both, ref.expand(2, 5))


@pytest.mark.parametrize("loss_cls", [P3OLoss, PPOLagLoss, CPOLoss])
def test_every_loss_reports_the_kl_to_the_stored_policy(actor, loss_cls):
    td = _batch(actor, n=16)
    moved = _moved(actor)
    loss = loss_cls(moved, CS, gamma=GAMMA)
    ref = _reference_kl(td, moved)
    assert float(ref.detach()) > 1e-4
    torch.testing.assert_close(loss(td)["kl"].double(), ref)
    torch.testing.assert_close(loss.kl(td).double(), ref)  # without a distribution given


class _DiagNormal(D.Normal):
    """A Gaussian whose log-prob and entropy sum over the action dim, with no ``base_dist``."""

    def log_prob(self, value):
        return super().log_prob(value).sum(-1)

    def entropy(self):
        return super().entropy().sum(-1)

    @property
    def deterministic_sample(self):
        return self.mean


def test_kl_of_a_distribution_without_base_dist(actor):
    moved = _moved(actor)
    flat = ProbabilisticActor(
        moved.module[0], in_keys=["loc", "scale"], distribution_class=_DiagNormal,
        return_log_prob=True,
    )  # fmt: skip
    td = _batch(actor, n=8)
    loss = P3OLoss(flat, CS, gamma=GAMMA)
    assert not hasattr(loss.dist(td), "base_dist")
    torch.testing.assert_close(loss(td)["kl"].double(), _reference_kl(td, moved))


# ------------------------------------------------------------------ the clipped surrogates


def _exact_clip_batch(actor):
    """The hand batch of test_objectives, with ε equal to |ρ_0 − 1| as the loss computes ρ_0."""
    td = _batch_with_ratios(actor, [0.7, 0.9, 1.1, 1.5], ADV, CADV, [0.05, 0.7])
    probe = P3OLoss(actor, CS, gamma=GAMMA, normalize_advantage=False)
    ratio = probe.log_ratio(td)[0].detach().exp()
    return td, float((ratio[0] - 1).abs())


def test_clip_fraction_counts_ratios_strictly_outside_the_clip_range(actor):
    td, eps = _exact_clip_batch(actor)  # ρ_0 sits exactly on the boundary 1 − ε
    out = P3OLoss(actor, CS, gamma=GAMMA, clip_epsilon=eps, normalize_advantage=False)(td)
    assert float(out["clip_fraction"]) == 0.25  # only ρ = 1.5 lies outside [1 − ε, 1 + ε], ε ≈ 0.3
    out = P3OLoss(actor, CS, gamma=GAMMA, clip_epsilon=0.2, normalize_advantage=False)(td)
    assert float(out["clip_fraction"]) == 0.5


@pytest.mark.parametrize("loss_cls", [P3OLoss, PPOLagLoss])
def test_clipped_losses_report_their_diagnostics(actor, loss_cls):
    td = _batch_with_ratios(actor, RATIO, ADV, CADV, [0.05, 0.7])
    out = loss_cls(actor, CS, gamma=GAMMA, normalize_advantage=False)(td)
    if loss_cls is P3OLoss:  # min(ρA, clip(ρ)A) = (0.5, −0.9, −1.1, 1.2)
        assert float(out["surrogate_reward"]) == pytest.approx(-0.075)
    dist = actor.get_dist(td.select("observation"))
    scale = dist.base_dist.scale
    entropy = (0.5 * math.log(2 * math.pi * math.e) + scale.log()).sum(-1).mean()
    torch.testing.assert_close(out["entropy"].double(), entropy)
    assert "loss_entropy" not in out.keys()  # entropy_coef defaults to 0
    J = torch.tensor([0.05, 0.7], dtype=F64) / (1 - GAMMA)
    torch.testing.assert_close(out["cost_return"].double(), J)
    assert {"kl", "clip_fraction", "surrogate_reward"} <= set(out.keys())
    out = loss_cls(actor, CS, gamma=GAMMA, entropy_coef=0.01, normalize_advantage=False)(td)
    torch.testing.assert_close(out["loss_entropy"].double(), -0.01 * entropy)
    assert out["loss_entropy"].requires_grad


@pytest.mark.parametrize("eps", [0.0, 1.0, 1.5, -0.1])
def test_clip_epsilon_outside_the_open_unit_interval_is_refused(actor, eps):
    msg = f"P3OLoss: 'clip_epsilon' must lie in (0, 1), got {eps}."
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        P3OLoss(actor, CS, clip_epsilon=eps)


def test_lagrangian_advantage_on_a_batch_of_trajectories(actor):
    """[2, 4] batch: the multipliers weigh the K cost advantages of each sample (last dim)."""
    flat = _batch_with_ratios(actor, RATIO, ADV, CADV, [0.05, 0.7])
    lag = PPOLagLoss(actor, CS, gamma=GAMMA, initial_multiplier=[0.0, 0.5],
                     normalize_advantage=False)  # fmt: skip
    two = torch.stack([flat, flat]).contiguous()  # batch [2, 4]
    assert two.batch_size == (2, 4)
    # the hand value of test_objectives (λ = (0, 0.5)): −0.06375 on each row
    assert float(lag(two)["loss_objective"].detach()) == pytest.approx(0.06375)
    cpo = CPOLoss(actor, CS, gamma=GAMMA, normalize_advantage=False)
    torch.testing.assert_close(cpo(two)["surrogate_cost"], cpo(flat)["surrogate_cost"])
    p3o = P3OLoss(actor, CS, gamma=GAMMA, normalize_advantage=False)
    torch.testing.assert_close(p3o(two)["penalty_arg"], p3o(flat)["penalty_arg"])


# ------------------------------------------------------------------ P3O and PPO-Lagrangian


def test_penalty_and_multiplier_arguments_and_their_defaults(actor):
    p3o = P3OLoss(actor, CS)
    assert p3o.kappa.tolist() == [20.0, 20.0] and p3o.kappa.dtype == torch.float32
    assert P3OLoss(actor, CS, kappa=torch.tensor([1, 2])).kappa.dtype == torch.float32
    assert (
        P3OLoss(actor, CS, kappa=torch.tensor([1.0, 2.0], dtype=F64)).kappa.dtype == torch.float32
    )
    for kw, msg in [
        ({"kappa": [-1.0, 2.0]}, "P3OLoss: 'kappa' must be ≥ 0, got [-1.0, 2.0]."),
        ({"kappa": [1.0, 2.0, 3.0]}, "P3OLoss: 'kappa' has 3 values for 2 constraints."),
    ]:
        with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
            P3OLoss(actor, CS, **kw)
    lag = PPOLagLoss(actor, CS)
    assert lag.multiplier_lr == 0.05 and lag.multiplier_kp == 0.0
    assert lag.multipliers.tolist() == [0.0, 0.0] and lag.multipliers.dtype == torch.float32
    for kw, msg in [
        ({"multiplier_lr": 0.0}, "PPOLagLoss: 'multiplier_lr' must be > 0, got 0.0."),
        ({"multiplier_kp": -1.0}, "PPOLagLoss: 'multiplier_kp' must be ≥ 0, got -1.0."),
        ({"initial_multiplier": -1.0},
         "PPOLagLoss: 'initial_multiplier' must be ≥ 0, got [-1.0, -1.0]."),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
            PPOLagLoss(actor, CS, **kw)


def test_lagrangian_output_is_a_copy_of_the_multipliers(actor):
    td = _batch(actor, n=8)
    lag = PPOLagLoss(actor, CS, gamma=GAMMA, initial_multiplier=[0.25, 1.0])
    out = lag(td)
    assert out["multipliers"].tolist() == [0.25, 1.0]
    out["multipliers"].zero_()
    assert lag.multipliers.tolist() == [0.25, 1.0]
    J = td["next", "cost"].mean(0) / (1 - GAMMA)
    torch.testing.assert_close(out["cost_return"].double(), J, rtol=1e-6, atol=1e-6)
    assert {"kl", "entropy", "clip_fraction", "surrogate_reward"} <= set(out.keys())


# ------------------------------------------------------------------ CPO surrogates


def test_cpo_surrogates_by_hand_away_from_ratio_one(actor):
    td = _batch_with_ratios(actor, RATIO, [2.0, -1.0, -0.5, 0.5], CADV, [0.05, 0.3])
    out = CPOLoss(actor, CS, gamma=GAMMA, normalize_advantage=False)(td)
    # E[ρA] = (1.0 − 0.9 − 0.55 + 0.75)/4 = 0.075
    assert float(out["surrogate_reward"]) == pytest.approx(0.075)
    assert float(out["loss_objective"].detach()) == pytest.approx(-0.075)
    assert out["loss_objective"].requires_grad
    # E[ρA_C] = ((0.5 + 0.9 − 1.1 − 1.5)/4, (−0.1 + 0.045 + 0.22 + 0)/4) = (−0.3, 0.04125)
    J = torch.tensor([0.05, 0.3], dtype=F64) / (1 - GAMMA)
    torch.testing.assert_close(out["cost_return"].double(), J)
    expected = J + torch.tensor([-0.3, 0.04125], dtype=F64) / (1 - GAMMA)
    torch.testing.assert_close(out["surrogate_cost"].detach(), expected)
    torch.testing.assert_close(
        out["constraint_gap"].double(), J - CS.discounted_limits(GAMMA).double()
    )
    assert float(out["kl"].detach()) == pytest.approx(0.0, abs=1e-12)  # at π_old
    assert out["kl"].requires_grad  # the Fisher-vector product differentiates it


# ------------------------------------------------------------------ ConstrainedPolicyLoss


def test_constructor_errors_are_exact(actor):
    with pytest.raises(ValueError, match=re.escape(
        "P3OLoss: 'constraints' must be a ConstraintSet, got list.")):  # fmt: skip
        P3OLoss(actor, [])
    for gamma in (1.0, 1.5, -0.1):
        with pytest.raises(ValueError, match=re.escape(
            f"CPOLoss: 'gamma' must lie in [0, 1), got {gamma}.")):  # fmt: skip
            CPOLoss(actor, CS, gamma=gamma)
    assert float(CPOLoss(actor, CS, gamma=0.0).discounted_limits[0]) == pytest.approx(0.1)
    cs = ConstraintSet([*CS, PolicyConstraint("sym", 0.1)])
    msg = ("P3OLoss: policy constraints ['sym'] are not supported (IPOLoss bounds them); "
           "pass constraints.measured.")  # fmt: skip
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        P3OLoss(actor, cs)
    # a cost critic that does not say its number of heads is taken as it is
    plain = TensorDictModule(nn.Linear(3, 2), ["observation"], ["cost_value"])
    assert P3OLoss(actor, CS, cost_critic_network=plain).cost_critic_network is plain
    from torchrl_cmdp.modules import MultiHeadCostValue

    msg = "CPOLoss: K mismatch — 2 constraints but the cost critic has 3 heads."
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        CPOLoss(
            actor, CS, cost_critic_network=MultiHeadCostValue(["observation"], 3, in_features=3)
        )
    with pytest.raises(ValueError, match=re.escape(
        "CPOLoss: only GAE value estimation is supported, got td0.")):  # fmt: skip
        CPOLoss(actor, CS).make_value_estimator("td0")


@pytest.mark.parametrize(
    "key, what",
    [
        ("advantage", "advantage"),
        ("cost_advantage", "cost_advantage"),
        ("action", "action"),
        ("action_log_prob", "sample_log_prob"),
        ("loc", "loc"),
        ("scale", "scale"),
        (("next", "cost"), "cost"),
    ],
)
def test_a_missing_key_is_named_with_its_set_keys_field(actor, key, what):
    td = _batch(actor, n=8).exclude(key)
    msg = (f"P3OLoss: the {what} key {key!r} is missing from the tensordict "
           f"(set it with loss.set_keys({what}=...)).")  # fmt: skip
    with pytest.raises(KeyError, match=re.escape(msg)):
        P3OLoss(actor, CS, gamma=GAMMA)(td)


def test_bad_advantages_and_costs_are_named_exactly(actor):
    td = _batch(actor, n=8)
    bad = td.clone()
    bad["advantage"][3] = float("inf")
    with pytest.raises(ValueError, match=re.escape("PPOLagLoss: 'advantage' contains NaN/inf.")):
        PPOLagLoss(actor, CS)(bad)
    bad = td.clone()
    bad["cost_advantage"][0, 1] = float("nan")
    with pytest.raises(
        ValueError, match=re.escape("PPOLagLoss: 'cost_advantage' contains NaN/inf.")
    ):
        PPOLagLoss(actor, CS)(bad)
    # a [2, 4, 3] cost: the last dim is checked, whatever the batch dims are
    seq = torch.stack([td[:4], td[4:]]).contiguous()
    seq["next", "cost"] = torch.rand(2, 4, 3, dtype=F64)
    msg = "PPOLagLoss: K mismatch — 'cost' has last dim 3 but there are 2 constraints (['p', 'a'])."
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        PPOLagLoss(actor, CS).cost_returns(seq)
    seq["next", "cost"] = torch.rand(2, 4, 2, dtype=F64)  # right K, batch dims [2, 4]
    torch.testing.assert_close(
        PPOLagLoss(actor, CS, gamma=GAMMA).cost_returns(seq).double(),
        seq["next", "cost"].reshape(-1, 2).mean(0) / (1 - GAMMA),
    )


def test_cost_returns_stored_by_begin_update_hold_for_every_slice(actor):
    td = _batch(actor, n=8)
    loss = P3OLoss(actor, CS, gamma=GAMMA)
    whole = td["next", "cost"].mean(0) / (1 - GAMMA)
    loss.begin_update(td)
    torch.testing.assert_close(loss.cost_returns(td[:3]).double(), whole)
    one = _batch(actor, n=1)
    loss.begin_update(one)
    torch.testing.assert_close(
        loss.cost_returns(one).double(), one["next", "cost"][0] / (1 - GAMMA)
    )


def test_reward_only_loss_estimates_and_returns_empty_cost_terms(actor):
    loss = P3OLoss(actor, ConstraintSet([], allow_empty=True), gamma=GAMMA)
    td = _batch(actor, n=6).exclude("cost_advantage")
    adv, cadv = loss.advantages(td)
    assert adv.shape == (6,) and cadv.shape == (6, 0)
    ratio = torch.ones(6, dtype=F64)
    assert loss.mean_cost_term(ratio, cadv).shape == (0,)
    assert loss.pessimistic_cost_term(ratio, ratio, cadv).shape == (0,)
    assert loss.cost_returns(td).shape == (0,)
    seq = _sequence(actor).exclude("cost_advantage")
    loss.estimate_advantages(seq)  # the reward GAE only
    assert seq["advantage"].shape == (1, 10, 1) and "cost_advantage" not in seq.keys()


def test_a_single_constraint_keeps_its_cost_terms(actor):
    cs = ConstraintSet([AverageConstraint("a", 0.5, unit="m/s")])
    td = _batch_with_ratios(actor, RATIO, ADV, [[c[0]] for c in CADV], [0.05])
    td["next", "cost"] = td["next", "cost"][:, :1].clone()
    loss = P3OLoss(actor, cs, gamma=GAMMA, normalize_advantage=False)
    ratio = loss.log_ratio(td)[0].exp()
    clipped = ratio.clamp(0.8, 1.2)
    # column 0 of the hand batch: max(ρA_C, clip(ρ)A_C) → −0.15
    torch.testing.assert_close(
        loss.pessimistic_cost_term(ratio, clipped, td["cost_advantage"]),
        torch.tensor([-0.15], dtype=F64),
    )


def test_standardize_by_hand():
    s = ConstrainedPolicyLoss.standardize
    torch.testing.assert_close(s(torch.tensor([3.0])), torch.tensor([0.0]))
    r = 1 / math.sqrt(2)
    torch.testing.assert_close(s(torch.tensor([1.0, 3.0])), torch.tensor([-r, r]))
    torch.testing.assert_close(
        s(torch.tensor([0.0, 1e-3], dtype=F64)), torch.tensor([-r, r], dtype=F64)
    )
    torch.testing.assert_close(s(torch.full((4,), 2.0)), torch.zeros(4))  # std 0: no NaN


# ------------------------------------------------------------------ value estimation


def _sequence(actor, n=10, seed=3):
    """One trajectory ``[1, n]``: rewards, costs, values, a truncation (step 3), a termination (6)."""
    g = torch.Generator().manual_seed(seed)
    seq = _batch(actor, n=n, seed=seed).exclude("advantage").unsqueeze(0)
    seq["state_value"] = torch.randn(1, n, 1, generator=g, dtype=F64)
    seq["cost_value"] = torch.randn(1, n, 2, generator=g, dtype=F64)
    seq["next", "state_value"] = torch.randn(1, n, 1, generator=g, dtype=F64)
    seq["next", "cost_value"] = torch.randn(1, n, 2, generator=g, dtype=F64)
    seq["next", "reward"] = torch.randn(1, n, 1, generator=g, dtype=F64)
    done = torch.zeros(1, n, 1, dtype=torch.bool)
    done[0, 3] = done[0, 6] = True  # a truncation at step 3, a termination at step 6
    terminated = done.clone()
    terminated[0, 3] = False
    seq["next", "done"], seq["next", "terminated"] = done, terminated
    return seq.exclude("cost_advantage")


def _torchrl_reference(seq, gamma, lmbda, time_dim=None):
    """torchrl's GAE on the reward, and on each cost separately (then centred per cost)."""
    kw = {} if time_dim is None else {"time_dim": time_dim}
    ref = GAE(gamma=gamma, lmbda=lmbda, value_network=None, average_gae=False, **kw)
    r = ref(seq.clone())
    adv_c = []
    for k in range(2):
        one = seq.clone()
        one["state_value"] = seq["cost_value"][..., k : k + 1]
        one["next", "state_value"] = seq["next", "cost_value"][..., k : k + 1]
        one["next", "reward"] = seq["next", "cost"][..., k : k + 1]
        adv_c.append(ref(one)["advantage"])
    adv_c = torch.cat(adv_c, -1)
    return r["advantage"], r["value_target"], adv_c - adv_c.reshape(-1, 2).mean(0)


def test_estimate_advantages_defaults_are_torchrls_gae_with_lambda_095(actor):
    seq = _sequence(actor)
    loss = P3OLoss(actor, CS, gamma=GAMMA)
    loss.estimate_advantages(seq)  # builds the default estimators
    adv, target, cadv = _torchrl_reference(seq, GAMMA, 0.95)
    torch.testing.assert_close(seq["advantage"], adv)  # not averaged by the estimator
    torch.testing.assert_close(seq["value_target"], target)
    torch.testing.assert_close(seq["cost_advantage"], cadv)


def test_make_value_estimator_arguments_are_used_and_kept(actor):
    seq = _sequence(actor)
    loss = P3OLoss(actor, CS, gamma=GAMMA).make_value_estimator(gamma=0.5, lmbda=0.7)
    loss.estimate_advantages(seq)  # must not rebuild the estimators with the defaults
    adv, _, cadv = _torchrl_reference(seq, 0.5, 0.7)
    torch.testing.assert_close(seq["advantage"], adv)
    torch.testing.assert_close(seq["cost_advantage"], cadv)
    # time-major data [T, 1] with time_dim=0: forwarded to both estimators
    tmaj = _sequence(actor).transpose(0, 1).contiguous()
    loss = P3OLoss(actor, CS, gamma=GAMMA).make_value_estimator(lmbda=0.7, time_dim=0)
    loss.estimate_advantages(tmaj)
    adv, _, cadv = _torchrl_reference(_sequence(actor), GAMMA, 0.7)
    torch.testing.assert_close(tmaj["advantage"], adv.transpose(0, 1))
    torch.testing.assert_close(tmaj["cost_advantage"], cadv.transpose(0, 1))


def test_set_keys_routes_every_estimator_key_and_keeps_the_arguments(actor):
    names = {
        "advantage": "A", "value_target": "VT", "value": "V", "reward": "R", "done": "DN",
        "terminated": "TM", "cost": "C", "cost_advantage": "CA", "cost_value_target": "CVT",
        "cost_value": "CV",
    }  # fmt: skip
    seq = _sequence(actor)
    adv, target, cadv = _torchrl_reference(seq, GAMMA, 0.7)
    renamed = seq.clone()
    for field, new in names.items():
        for prefix in ((), ("next",)):
            old_key = (*prefix, field if field not in ("value", "cost_value") else
                       {"value": "state_value", "cost_value": "cost_value"}[field])  # fmt: skip
            if old_key in renamed.keys(True):
                renamed.rename_key_(old_key, (*prefix, new))
    loss = P3OLoss(actor, CS, gamma=GAMMA).make_value_estimator(lmbda=0.7)
    loss.set_keys(**names)  # rebuilds both estimators with λ = 0.7 and the new keys
    loss.estimate_advantages(renamed)
    torch.testing.assert_close(renamed["A"], adv)
    torch.testing.assert_close(renamed["VT"], target)
    torch.testing.assert_close(renamed["CA"], cadv)
    assert "CVT" in renamed.keys()


# ------------------------------------------------------------------ MultiCostGAE


def test_multicost_gae_argument_and_shape_errors_are_exact():
    with pytest.raises(ValueError, match=re.escape(
        "MultiCostGAE: use 'normalization' instead of 'average_gae'.") + "$"):  # fmt: skip
        MultiCostGAE(gamma=0.9, lmbda=0.9, average_gae=True)
    gae = MultiCostGAE(gamma=0.9, lmbda=0.9)
    td = TensorDict({"cost_value": torch.zeros(5, 3),
                     "next": {"cost": torch.ones(5, 3), "cost_value": torch.zeros(5, 3),
                              "done": torch.zeros(5, 2, dtype=torch.bool),
                              "terminated": torch.zeros(5, 2, dtype=torch.bool)}}, [5])  # fmt: skip
    msg = ("MultiCostGAE: done/terminated shape (5, 2) cannot be broadcast to the cost shape "
           "(5, 3); expected [..., 1].")  # fmt: skip
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        gae(td)


@pytest.mark.parametrize("normalization", ["center", "standardize"])
def test_multicost_gae_normalises_over_the_valid_entries_only(normalization):
    """A right-padded batch (torchrl's ``valid`` key): per-cost statistics of the valid steps."""
    T, K = 6, 2
    g = torch.Generator().manual_seed(2)
    td = TensorDict({
        "cost_value": torch.randn(2, T, K, generator=g, dtype=F64) * 1e-3,
        "valid": torch.tensor([[True] * 6, [True, True, False, False, False, False]])[..., None],
        "next": {"cost": torch.randn(2, T, K, generator=g, dtype=F64) * 1e-3,
                 "cost_value": torch.randn(2, T, K, generator=g, dtype=F64) * 1e-3,
                 "done": torch.zeros(2, T, 1, dtype=torch.bool),
                 "terminated": torch.zeros(2, T, 1, dtype=torch.bool)},
    }, [2, T])  # fmt: skip
    raw = MultiCostGAE(gamma=0.9, lmbda=0.8)
    raw.set_keys(valid="valid")
    raw_adv = raw(td.clone())["cost_advantage"]
    gae = MultiCostGAE(gamma=0.9, lmbda=0.8, normalization=normalization)
    gae.set_keys(valid="valid")
    out = gae(td.clone())["cost_advantage"]
    mask = td["valid"].expand(2, T, K)
    for k in range(K):
        v = raw_adv[..., k][mask[..., k]]  # the 8 valid steps of cost k
        ref = v - v.mean()
        if normalization == "standardize":
            ref = ref / v.std().clamp_min(1e-4)  # std ≈ 1e-3 · O(1): below 1, above the floor
        torch.testing.assert_close(out[..., k][mask[..., k]], ref)
    assert (out[~mask] == 0).all()  # torchrl writes invalid entries as zero


def test_multicost_gae_single_and_pair_of_valid_steps():
    """Batch statistics from one valid step (mean = itself) and two (unbiased std over 2)."""
    td = TensorDict({
        "cost_value": torch.zeros(1, 3, 1, dtype=F64),
        "valid": torch.tensor([[True, False, False]])[..., None],
        "next": {"cost": torch.tensor([[[2.0], [5.0], [7.0]]], dtype=F64),
                 "cost_value": torch.zeros(1, 3, 1, dtype=F64),
                 "done": torch.zeros(1, 3, 1, dtype=torch.bool),
                 "terminated": torch.zeros(1, 3, 1, dtype=torch.bool)},
    }, [1, 3])  # fmt: skip
    gae = MultiCostGAE(gamma=0.5, lmbda=1.0, normalization="center")
    gae.set_keys(valid="valid")
    assert gae(td.clone())["cost_advantage"][0, 0, 0] == 0.0
    td["valid"] = torch.tensor([[True, True, False]])[..., None]
    gae = MultiCostGAE(gamma=0.5, lmbda=1.0, normalization="standardize")
    gae.set_keys(valid="valid")
    # valid prefix (2, 5) with zero values after: A = (2 + 0.5·5, 5) = (4.5, 5)
    out = gae(td.clone())["cost_advantage"][0, :2, 0]
    torch.testing.assert_close(out, torch.tensor([-1.0, 1.0], dtype=F64) / math.sqrt(2))


def test_ipo_and_baselines_share_one_validation(actor):
    """The base class's checks hold in IPOLoss too (it inherits them, not copies)."""
    td = _batch(actor, n=8).exclude("loc")
    with pytest.raises(KeyError, match=re.escape("IPOLoss: the loc key 'loc' is missing")):
        IPOLoss(actor, CS, gamma=GAMMA)(td)


class _OptionalInputGaussian(nn.Module):
    def forward(self, obs, bias=None):
        loc = obs[..., :2] + (0.0 if bias is None else bias)
        return loc, torch.full_like(loc, 0.5)


def test_the_actor_gets_the_inputs_the_batch_has(actor):
    """An actor with an optional input (a recurrent state, say) absent from the batch."""
    from tensordict.nn import TensorDictModuleBase

    class Net(TensorDictModuleBase):
        in_keys, out_keys = ["observation", "bias"], ["loc", "scale"]

        def __init__(self):
            super().__init__()
            self.net = _OptionalInputGaussian()

        def forward(self, td):
            td["loc"], td["scale"] = self.net(td["observation"], td.get("bias", None))
            return td

    pol = ProbabilisticActor(Net(), in_keys=["loc", "scale"], return_log_prob=True,
                             distribution_class=_DiagNormal)  # fmt: skip
    td = _batch(actor, n=6)
    with torch.no_grad():
        td.update(pol(td.select("observation").clone()))
    out = P3OLoss(pol, CS, gamma=GAMMA)(td)
    assert float(out["kl"]) == pytest.approx(0.0, abs=1e-12)


def test_small_public_members_the_coverage_report_found_unrun():
    from torchrl_cmdp.thresholds import AdaptiveThreshold
    from torchrl_cmdp.transforms import CostTerm

    assert CS.num_constraints == len(CS) == 2
    th = AdaptiveThreshold(torch.tensor([0.1, 0.5]), alpha=0.05, enabled=False)
    assert repr(th) == "AdaptiveThreshold(K=2, alpha=0.05, enabled=False)"
    with pytest.raises(NotImplementedError):  # the base term has no cost of its own
        CostTerm()(TensorDict({}, [3]))
