"""Running input normalisation that travels with the network (export, distillation, symmetry),
and PopArt output scaling for critics whose targets are far from unit scale."""

from __future__ import annotations

import torch
from torch import nn

from torchrl_cmdp.modules._inputs import cat_inputs

__all__ = [
    "NormalizedInputs",
    "PopArtOutput",
    "RunningNormalizer",
    "batch_moments",
    "update_running_normalizers",
]


class RunningNormalizer(nn.Module):
    """``x ↦ clip((x − μ) / (σ + ε), −c, c)`` per feature, with ``μ`` and ``σ²`` the mean and
    (population) variance of every sample passed to :meth:`update`.

    Locomotion inputs span three orders of magnitude (joint velocities ~2 rad/s, base velocity and
    height-scan deviations ~0.02–0.05), and an MLP's first layer sees the large ones first; this
    is rsl_rl's empirical normalisation. It lives inside the network (buffers in its
    ``state_dict``, so checkpoints, exports and a student distilled from the teacher's labels
    see the teacher's mapping) and raw inputs go in, so a mirror map on the raw state stays
    valid. The statistics are not mirror-symmetric, so an update moves a mirror-symmetry cost
    a little outside any trust region; all samples weigh equally, so after a long run a
    fine-tune on other inputs moves them slowly. ``forward`` never changes the
    statistics: call :meth:`update` between policy updates so that the policy that collected a
    batch is the one its trust region is measured from.

    Statistics merge batches exactly (Chan et al.'s parallel update), so after updates with
    ``x_1 … x_n`` they equal the mean/variance of their concatenation.

    Examples:
        >>> norm = RunningNormalizer(2)
        >>> norm.update(torch.tensor([[0.0, 10.0], [2.0, 30.0]]))
        >>> norm.mean, norm.var
        (tensor([ 1., 20.]), tensor([  1., 100.]))
    """

    def __init__(self, num_features: int, *, eps: float = 1e-2, clip: float = 10.0) -> None:
        super().__init__()
        if num_features < 1:
            raise ValueError(f"RunningNormalizer: 'num_features' must be >= 1, got {num_features}.")
        if not eps > 0:
            raise ValueError(f"RunningNormalizer: 'eps' must be > 0, got {eps}.")
        if not clip > 0:
            raise ValueError(f"RunningNormalizer: 'clip' must be > 0, got {clip}.")
        self.eps, self.clip = float(eps), float(clip)
        self.register_buffer("mean", torch.zeros(num_features))
        self.register_buffer("var", torch.ones(num_features))
        # int64: exact at any count, and untouched by a module-wide ``.to(dtype)``/``.half()``
        self.register_buffer("count", torch.zeros((), dtype=torch.int64))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / (self.var.sqrt() + self.eps)).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the samples ``x`` (``[..., num_features]``) into the statistics."""
        self.merge(*batch_moments(x, self.mean.numel()))

    @torch.no_grad()
    def merge(self, n: int, batch_mean: torch.Tensor, batch_var: torch.Tensor) -> None:
        """Merge the moments of ``n`` samples (:func:`batch_moments`) into the statistics."""
        if n == 0:
            return
        m = int(self.count)
        mean, var = self.mean.to(torch.float64), self.var.to(torch.float64)
        if m == 0:
            mean, var = batch_mean, batch_var
        else:
            delta = batch_mean - mean
            total = m + n
            mean = mean + delta * (n / total)
            var = (var * m + batch_var * n + delta.square() * (m * n / total)) / total
        self.mean.copy_(mean)
        self.var.copy_(var)
        self.count.fill_(m + n)


class NormalizedInputs(nn.Module):
    """``(x_1, …, x_n) ↦ module(normalizer([x_1, …, x_n]))``: a :class:`RunningNormalizer` in
    front of a network that reads the concatenation of its inputs (a critic's ``in_keys``).

    Examples:
        >>> from torchrl.modules import MLP
        >>> critic = NormalizedInputs(MLP(in_features=5, out_features=1, num_cells=[8]), 5)
        >>> critic(torch.randn(3, 2), torch.randn(3, 3)).shape
        torch.Size([3, 1])
    """

    def __init__(self, module: nn.Module, in_features: int, **normalizer_kwargs) -> None:
        super().__init__()
        self.normalizer = RunningNormalizer(in_features, **normalizer_kwargs)
        self.module = module

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        return self.module(self.normalizer(cat_inputs(*xs)))


def batch_moments(x: torch.Tensor, num_features: int) -> tuple[int, torch.Tensor, torch.Tensor]:
    """``(n, mean, population variance)`` of the rows of ``x`` (``[..., num_features]``), float64."""
    if x.shape[-1] != num_features:
        raise ValueError(
            f"RunningNormalizer.update: last dim must be {num_features}, got {x.shape[-1]}."
        )
    x = x.reshape(-1, num_features).to(torch.float64)
    if not torch.isfinite(x).all():
        raise ValueError("RunningNormalizer.update: inputs contain NaN or inf.")
    if x.shape[0] == 0:
        return 0, x.new_zeros(num_features), x.new_zeros(num_features)
    return x.shape[0], x.mean(0), x.var(0, unbiased=False)


def update_running_normalizers(*modules: nn.Module, x: torch.Tensor) -> int:
    """:meth:`RunningNormalizer.update` with ``x`` on every normaliser inside ``modules``
    (networks whose normaliser reads the same concatenated input; the moments of ``x`` are
    computed once); returns how many were updated."""
    norms = [m for mod in modules for m in mod.modules() if isinstance(m, RunningNormalizer)]
    if norms:
        moments = batch_moments(x, norms[0].mean.numel())
        for norm in norms:
            norm.merge(*moments)
    return len(norms)


class PopArtOutput(nn.Module):
    """``x ↦ μ + σ ⊙ module(x)``: a critic whose outputs live on the scale of its targets while
    its network regresses unit-scale numbers (van Hasselt et al. 2016, "PopArt").

    With per-step rewards of order 10 and γ = 0.99 the returns a value critic must output are
    of order 10³, far from where an MLP initialised around 0 starts; here the network's last
    linear layer only has to produce ``(V − μ) / σ``. (On the legged teacher this was not what
    limited learning — scaling every reward by 0.02 learned no faster:
    ``benchmarks/results/teacher_default/diagnostics/README.md`` — so it is off there.) :meth:`update` moves
    ``(μ, σ)`` towards a batch of targets (exponential moving average of the first two
    moments, ``momentum``; the first update takes the batch's moments and leaves the network
    alone, so an untrained critic starts at V ≈ μ) and from then on rescales that last layer so
    that every output is *preserved exactly* across an update:
    ``W' = W σ / σ'``, ``b' = (σ b + μ − μ') / σ'``. Regress in the network's units, i.e. on
    ``(V − target) / σ`` (``ValueAndCostCriticLoss`` does when it finds one; :meth:`normalize`
    gives the targets in those units).

    Args:
        module: the network; its last ``nn.Linear`` (with ``num_outputs`` outputs) is rescaled.
        num_outputs: output width (1 for a value critic, K for a cost critic).
        momentum: weight of a new batch in the moving moments.
        min_std: floor of σ (targets that are constant so far).

    Examples:
        >>> from torchrl.modules import MLP
        >>> critic = PopArtOutput(MLP(in_features=3, out_features=1, num_cells=[8]), 1)
        >>> x = torch.randn(5, 3)
        >>> critic.update(torch.full((100, 1), -1000.0) + torch.randn(100, 1))  # sets (μ, σ)
        >>> float(critic.mean) < -999
        True
        >>> before = critic(x)
        >>> critic.update(torch.full((100, 1), -500.0) + 5 * torch.randn(100, 1))
        >>> torch.allclose(critic(x), before, atol=1e-3)  # outputs preserved
        True
    """

    def __init__(
        self, module: nn.Module, num_outputs: int, *, momentum: float = 0.1, min_std: float = 1e-2
    ) -> None:
        super().__init__()
        if not 0 < momentum <= 1:
            raise ValueError(f"PopArtOutput: 'momentum' must lie in (0, 1], got {momentum}.")
        if not min_std > 0:
            raise ValueError(f"PopArtOutput: 'min_std' must be > 0, got {min_std}.")
        linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
        if not linears or linears[-1].out_features != num_outputs:
            raise ValueError(
                f"PopArtOutput: the module's last nn.Linear must have {num_outputs} outputs "
                f"(got {linears[-1].out_features if linears else 'no nn.Linear'})."
            )
        self.module = module
        self.last = linears[-1]
        self.momentum, self.min_std = float(momentum), float(min_std)
        self.register_buffer("mean", torch.zeros(num_outputs))
        self.register_buffer("second_moment", torch.ones(num_outputs))
        self.register_buffer("count", torch.zeros((), dtype=torch.int64))

    @property
    def std(self) -> torch.Tensor:
        return (self.second_moment - self.mean.square()).clamp_min(0).sqrt().clamp_min(self.min_std)

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        return self.mean + self.std * self.module(*xs)

    def normalize(self, target: torch.Tensor) -> torch.Tensor:
        """Targets in the network's units, ``(target − μ) / σ``."""
        return (target - self.mean) / self.std

    @torch.no_grad()
    def update(self, targets: torch.Tensor) -> None:
        """Move ``(μ, σ)`` towards the moments of ``targets`` (``[..., num_outputs]``), keeping
        every output of the critic unchanged."""
        k = self.mean.numel()
        t = targets.reshape(-1, k).to(torch.float64)
        if t.shape[0] == 0:
            return
        if not torch.isfinite(t).all():
            raise ValueError("PopArtOutput.update: targets contain NaN or inf.")
        old_mean, old_std = self.mean.clone(), self.std.clone()
        m1, m2 = t.mean(0), t.square().mean(0)
        first = int(self.count) == 0
        beta = 1.0 if first else self.momentum
        self.mean.copy_((1 - beta) * self.mean.double() + beta * m1)
        self.second_moment.copy_((1 - beta) * self.second_moment.double() + beta * m2)
        self.count.add_(t.shape[0])
        if first:  # an untrained critic's outputs are not worth preserving: start at V ≈ μ
            return
        new_std = self.std
        self.last.weight.mul_((old_std / new_std)[:, None])
        self.last.bias.copy_((old_std * self.last.bias + old_mean - self.mean) / new_std)
