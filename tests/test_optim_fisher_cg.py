"""Flat-parameter helpers, Fisher-vector products and conjugate gradient.

References are independent of the code under test: the full Hessian of the mean KL
(``torch.autograd.functional.hessian``), the analytic Gaussian Fisher ``Jᵀ diag(1/σ²) J`` (plus
``2`` per log-std), and ``torch.linalg.solve``.
"""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn
from torch.func import functional_call

from torchrl_cmdp.optim import (
    FisherVectorProduct,
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    flat_params,
    num_params,
    set_flat_params_,
)

DT = torch.float64
N_OBS, OBS, ACT, HID = 16, 3, 2, 4


class TinyGaussianPolicy(nn.Module):
    """MLP mean + state-independent log-std (a module's own parameters come before its
    children's, so ``log_std`` is first in ``parameters()``)."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(OBS, HID), nn.Tanh(), nn.Linear(HID, ACT))
        self.log_std = nn.Parameter(0.3 * torch.randn(ACT))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(obs), self.log_std.exp().expand(obs.shape[0], ACT)


def gaussian_kl(mu0, std0, mu, std):
    """KL(N(μ0, σ0²) ‖ N(μ, σ²)) summed over action dims."""
    return (torch.log(std / std0) + (std0**2 + (mu0 - mu) ** 2) / (2 * std**2) - 0.5).sum(-1)


@pytest.fixture()
def setup():
    torch.manual_seed(1)
    policy = TinyGaussianPolicy().to(DT)
    obs = torch.randn(N_OBS, OBS, dtype=DT)
    with torch.no_grad():
        mu0, std0 = policy(obs)
    params = list(policy.parameters())
    names = [n for n, _ in policy.named_parameters()]
    calls = {"n": 0}

    def kl_fn(idx=None):
        calls["n"] += 1
        o = obs if idx is None else obs[idx]
        m0, s0 = (mu0, std0) if idx is None else (mu0[idx], std0[idx])
        mu, std = policy(o)
        return gaussian_kl(m0, s0, mu, std).mean()

    def kl_of_flat(flat, idx=None):
        """Mean KL as a function of the flat parameter vector (for the reference Hessian)."""
        pdict, off = {}, 0
        for n, p in zip(names, params):
            pdict[n] = flat[off : off + p.numel()].view_as(p)
            off += p.numel()
        o = obs if idx is None else obs[idx]
        m0, s0 = (mu0, std0) if idx is None else (mu0[idx], std0[idx])
        mu, std = functional_call(policy, pdict, (o,))
        return gaussian_kl(m0, s0, mu, std).mean()

    return policy, obs, params, kl_fn, kl_of_flat, calls


def analytic_fisher(policy: TinyGaussianPolicy, obs: torch.Tensor) -> torch.Tensor:
    """Gaussian policy Fisher: mean block E_s[Jᵀ diag(1/σ²) J], log-std block 2·I, no cross."""
    mean_params = list(policy.net.parameters())
    names = [n for n, _ in policy.net.named_parameters()]
    sizes = [p.numel() for p in mean_params]
    flat0 = torch.cat([p.detach().reshape(-1) for p in mean_params])

    def mean_of_flat(flat):
        pdict, off = {}, 0
        for n, p, k in zip(names, mean_params, sizes):
            pdict[n] = flat[off : off + k].view_as(p)
            off += k
        return functional_call(policy.net, pdict, (obs,))  # [N, ACT]

    J = torch.autograd.functional.jacobian(mean_of_flat, flat0)  # [N, ACT, P]
    inv_var = torch.exp(-2 * policy.log_std.detach())
    F_mean = torch.einsum("nap,a,naq->pq", J, inv_var, J) / obs.shape[0]
    assert next(iter(policy.named_parameters()))[0] == "log_std"
    P = flat0.numel()
    F = torch.zeros(ACT + P, ACT + P, dtype=DT)
    F[:ACT, :ACT] = 2.0 * torch.eye(ACT, dtype=DT)
    F[ACT:, ACT:] = F_mean
    return F


# ------------------------------------------------------------------ flat helpers


def test_flat_round_trip_and_copy_semantics():
    policy = TinyGaussianPolicy().to(DT)
    params = list(policy.parameters())
    flat = flat_params(params)
    assert flat.shape == (num_params(params),)
    new = torch.randn_like(flat)
    set_flat_params_(params, new)
    assert torch.equal(flat_params(params), new)
    # flat_params is a copy: modifying params later does not change it.
    assert not torch.equal(flat, new)
    set_flat_params_(params, flat)
    assert torch.equal(flat_params(params), flat)
    with pytest.raises(ValueError, match="entries"):
        set_flat_params_(params, torch.zeros(flat.numel() + 1, dtype=DT))


def test_flat_grad_matches_autograd_and_zero_fills_unused():
    a = torch.randn(3, 2, dtype=DT, requires_grad=True)
    b = torch.randn(4, dtype=DT, requires_grad=True)
    unused = torch.randn(5, dtype=DT, requires_grad=True)
    out = (a**2).sum() + (b * 3).sum()
    fg = flat_grad(out, [a, unused, b])
    expected = torch.cat([(2 * a).reshape(-1), torch.zeros(5, dtype=DT), torch.full((4,), 3.0)])
    torch.testing.assert_close(fg, expected.to(DT))
    # Constant output: all zeros, no error.
    assert torch.equal(flat_grad(torch.tensor(1.0), [a, b]), torch.zeros(10, dtype=DT))


# ------------------------------------------------------------------ Fisher


def test_fvp_equals_full_kl_hessian_and_analytic_fisher(setup):
    policy, obs, params, kl_fn, kl_of_flat, calls = setup
    flat0 = flat_params(params)
    H = torch.autograd.functional.hessian(kl_of_flat, flat0)
    F = analytic_fisher(policy, obs)
    # The Hessian of KL(π_old‖π_θ) at θ_old is the Fisher: the two references agree.
    torch.testing.assert_close(H, F, rtol=1e-8, atol=1e-10)

    fvp = FisherVectorProduct(kl_fn, params)
    assert fvp.dim == flat0.numel()
    gen = torch.Generator().manual_seed(5)
    for _ in range(5):
        v = torch.randn(flat0.numel(), dtype=DT, generator=gen)
        torch.testing.assert_close(fvp(v), H @ v, rtol=1e-4, atol=1e-10)
    # First gradient computed once, reused by every product.
    assert calls["n"] == 1 and fvp.n_products == 5
    # The functional form agrees.
    torch.testing.assert_close(fisher_vector_product(kl_fn, params, v), F @ v, rtol=1e-4, atol=0)


def test_fvp_damping_adds_damping_times_v(setup):
    _, _, params, kl_fn, _, _ = setup
    v = torch.randn(num_params(params), dtype=DT)
    plain = FisherVectorProduct(kl_fn, params)(v)
    damped = FisherVectorProduct(kl_fn, params, damping=0.01)(v)
    torch.testing.assert_close(damped - plain, 0.01 * v, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="damping"):
        FisherVectorProduct(kl_fn, params, damping=-1.0)


def test_fvp_subsample(setup):
    _, _, params, kl_fn, kl_of_flat, _ = setup
    flat0 = flat_params(params)
    v = torch.randn(flat0.numel(), dtype=DT)
    full = FisherVectorProduct(kl_fn, params)(v)
    one = FisherVectorProduct(kl_fn, params, subsample=1.0, batch_size=N_OBS)
    assert one.indices is None
    torch.testing.assert_close(one(v), full, rtol=1e-12, atol=0)

    half = FisherVectorProduct(
        kl_fn, params, subsample=0.5, batch_size=N_OBS, generator=torch.Generator().manual_seed(3)
    )
    idx = half.indices
    assert idx is not None and idx.numel() == N_OBS // 2 and idx.unique().numel() == idx.numel()
    H_sub = torch.autograd.functional.hessian(lambda f: kl_of_flat(f, idx), flat0)
    torch.testing.assert_close(half(v), H_sub @ v, rtol=1e-4, atol=1e-10)
    assert not torch.allclose(half(v), full)  # it really is a different (sub-batch) matrix
    again = FisherVectorProduct(
        kl_fn, params, subsample=0.5, batch_size=N_OBS, generator=torch.Generator().manual_seed(3)
    )
    assert torch.equal(again.indices, idx)  # reproducible with the generator
    subsets = {
        tuple(
            FisherVectorProduct(
                kl_fn,
                params,
                subsample=0.5,
                batch_size=N_OBS,
                generator=torch.Generator().manual_seed(seed),
            ).indices.tolist()
        )
        for seed in range(5)
    }
    assert len(subsets) > 1  # a random subset, not a fixed slice


@pytest.mark.parametrize("bad", [0.0, 1.5, -0.1, math.nan])
def test_fvp_bad_subsample_raises(setup, bad):
    _, _, params, kl_fn, _, _ = setup
    with pytest.raises(ValueError, match="subsample"):
        FisherVectorProduct(kl_fn, params, subsample=bad, batch_size=N_OBS)


def test_fvp_subsample_needs_batch_size_and_indexable_closure(setup):
    _, _, params, kl_fn, _, _ = setup
    with pytest.raises(ValueError, match="batch_size"):
        FisherVectorProduct(kl_fn, params, subsample=0.5)
    with pytest.raises(ValueError, match="subsample"):
        FisherVectorProduct(lambda: kl_fn(None), params, subsample=0.5, batch_size=N_OBS)
    # A zero-argument closure is fine for the full batch.
    v = torch.randn(num_params(params), dtype=DT)
    torch.testing.assert_close(
        FisherVectorProduct(lambda: kl_fn(None), params)(v), FisherVectorProduct(kl_fn, params)(v)
    )


# ------------------------------------------------------------------ conjugate gradient


def random_spd(n: int, cond: float, gen: torch.Generator) -> torch.Tensor:
    Q, _ = torch.linalg.qr(torch.randn(n, n, dtype=DT, generator=gen))
    eig = torch.logspace(0, math.log10(cond), n, dtype=DT)
    return Q @ torch.diag(eig) @ Q.T


@pytest.mark.parametrize("n", [5, 12, 25, 50])
def test_cg_solves_random_spd(n):
    gen = torch.Generator().manual_seed(100 + n)
    for _ in range(3):
        A = random_spd(n, cond=50.0, gen=gen)
        b = torch.randn(n, dtype=DT, generator=gen)
        calls = {"n": 0}

        def Avp(v, A=A, calls=calls):
            calls["n"] += 1
            return A @ v

        x = conjugate_gradient(Avp, b, iters=2 * n, residual_tol=1e-24)
        x_ref = torch.linalg.solve(A, b)
        assert torch.linalg.norm(x - x_ref) <= 1e-6 * torch.linalg.norm(x_ref)
        assert calls["n"] <= 2 * n


def test_cg_iteration_cap_and_residual_tol():
    gen = torch.Generator().manual_seed(7)
    A = random_spd(20, cond=100.0, gen=gen)
    b = torch.randn(20, dtype=DT, generator=gen)
    calls = {"n": 0}

    def Avp(v):
        calls["n"] += 1
        return A @ v

    conjugate_gradient(Avp, b, iters=3)
    assert calls["n"] == 3
    # residual_tol is on ‖r‖²: above ‖b‖² nothing is done.
    calls["n"] = 0
    x = conjugate_gradient(Avp, b, iters=10, residual_tol=float(b @ b) * 1.01)
    assert calls["n"] == 0 and torch.equal(x, torch.zeros_like(b))
    assert torch.equal(
        conjugate_gradient(Avp, torch.zeros(20, dtype=DT)), torch.zeros(20, dtype=DT)
    )
    # A = I: one step is exact.
    torch.testing.assert_close(conjugate_gradient(lambda v: v, b, iters=1), b)


def test_cg_with_fvp_solves_damped_fisher(setup):
    policy, obs, params, kl_fn, _, _ = setup
    F = analytic_fisher(policy, obs) + 0.1 * torch.eye(num_params(params), dtype=DT)
    fvp = FisherVectorProduct(kl_fn, params, damping=0.1)
    b = torch.randn(num_params(params), dtype=DT)
    x = conjugate_gradient(fvp, b, iters=200, residual_tol=1e-26)
    x_ref = torch.linalg.solve(F, b)
    assert torch.linalg.norm(x - x_ref) <= 1e-6 * torch.linalg.norm(x_ref)
