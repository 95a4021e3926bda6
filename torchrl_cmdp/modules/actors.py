"""Gaussian actors with a state-independent std: plain, teacher (privileged encoder), student (GRU)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP, GRUModule, IndependentNormal, ProbabilisticActor

from torchrl_cmdp.modules._inputs import cat_inputs
from torchrl_cmdp.modules.normalization import NormalizedInputs, RunningNormalizer

__all__ = [
    "ConcatInputs",
    "GaussianHead",
    "TeacherActorNet",
    "make_gaussian_actor",
    "TeacherActor",
    "StudentActor",
]


def _check_positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"'{name}' must be > 0, got {value}.")


class GaussianHead(nn.Module):
    """``x ↦ (loc, scale)`` with ``loc = MLP(x)`` and a learned, state-independent ``scale``.

    The std is ``max(exp(log_std), min_std)`` with ``log_std`` initialised to ``log(init_std)``
    (tensordict's :class:`~tensordict.nn.AddStateIndependentNormalScale`), as in the paper's
    Gaussian policy. ``min_std`` is an exploration floor: under a KL trust region the mean's step
    scales with the std (KL = Δμ²/2σ² per dimension), so a collapsed std also stalls the mean;
    at the floor the std gets no gradient and the whole KL budget goes to the mean.
    """

    def __init__(
        self,
        in_features: int,
        action_dim: int,
        num_cells: Sequence[int] = (256, 128, 64),
        activation_class: type[nn.Module] = nn.ELU,
        init_std: float = 0.3,
        min_std: float = 1e-4,
    ) -> None:
        super().__init__()
        _check_positive("init_std", init_std)
        _check_positive("min_std", min_std)
        if init_std < min_std:
            raise ValueError(f"'init_std' ({init_std}) must be >= 'min_std' ({min_std}).")
        self.mean = MLP(
            in_features=in_features,
            out_features=action_dim,
            num_cells=list(num_cells),
            activation_class=activation_class,
        )
        # Small last layer: the initial policy is close to the nominal pose (action 0).
        with torch.no_grad():
            self.mean[-1].weight.mul_(0.01)
            self.mean[-1].bias.zero_()
        self.scale = AddStateIndependentNormalScale(
            action_dim,
            scale_mapping="exp",
            scale_lb=min_std,
            init_value=float(torch.tensor(init_std).log()),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.scale(self.mean(x))

    @property
    def std_parameter(self) -> nn.Parameter:
        """The learned ``log_std`` (one per action dimension)."""
        return self.scale.state_independent_scale

    @torch.no_grad()
    def set_std(self, std: float) -> None:
        """Sets the std of every action dimension to ``std`` (≥ ``min_std``): a std schedule.
        Freeze :attr:`std_parameter` (``requires_grad_(False)``) so no optimiser moves it."""
        if not std >= self.scale.scale_lb:
            raise ValueError(
                f"GaussianHead.set_std: 'std' must be >= min_std ({self.scale.scale_lb}), got {std}."
            )
        self.std_parameter.fill_(math.log(std))


class TeacherActorNet(nn.Module):
    """``(o, p) ↦ (loc, scale, l)``: MLP encoder of the privileged state ``p`` into a latent ``l``,
    then a Gaussian head on ``[o, l]``.

    With ``normalize_inputs`` the raw ``[o, p]`` first pass through a :class:`RunningNormalizer`
    (update it with ``update_running_normalizers(net, x=torch.cat([o, p], -1))``)."""

    def __init__(
        self,
        obs_dim: int,
        privileged_dim: int,
        action_dim: int,
        *,
        latent_dim: int = 16,
        encoder_cells: Sequence[int] = (64,),
        actor_cells: Sequence[int] = (256, 128, 64),
        activation_class: type[nn.Module] = nn.ELU,
        init_std: float = 0.3,
        min_std: float = 1e-4,
        normalize_inputs: bool = False,
    ) -> None:
        super().__init__()
        self.obs_dim, self.normalize_inputs = obs_dim, normalize_inputs
        self.normalizer = (
            RunningNormalizer(obs_dim + privileged_dim) if normalize_inputs else nn.Identity()
        )
        self.encoder = MLP(
            in_features=privileged_dim,
            out_features=latent_dim,
            num_cells=list(encoder_cells),
            activation_class=activation_class,
        )
        self.head = GaussianHead(
            obs_dim + latent_dim, action_dim, actor_cells, activation_class, init_std, min_std
        )

    def forward(self, obs: torch.Tensor, privileged: torch.Tensor):
        if self.normalize_inputs:  # one normaliser over [o, p], then split again
            x = self.normalizer(torch.cat([obs, privileged], dim=-1))
            obs, privileged = x[..., : self.obs_dim], x[..., self.obs_dim :]
        latent = self.encoder(privileged)
        loc, scale = self.head(torch.cat([obs, latent], dim=-1))
        return loc, scale, latent


class ConcatInputs(nn.Module):
    """Calls ``module`` on the concatenation (last dim) of its inputs."""

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = module

    def forward(self, *xs: torch.Tensor):
        return self.module(cat_inputs(*xs))


def _probabilistic(module: TensorDictModule | TensorDictSequential, spec=None) -> dict:
    return dict(
        module=module,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=IndependentNormal,
        return_log_prob=True,
        spec=spec,
    )


def make_gaussian_actor(
    in_keys: Sequence[NestedKey],
    in_features: int,
    action_dim: int,
    *,
    num_cells: Sequence[int] = (256, 128, 64),
    activation_class: type[nn.Module] = nn.ELU,
    init_std: float = 0.3,
    min_std: float = 1e-4,
    normalize_inputs: bool = False,
    spec=None,
) -> ProbabilisticActor:
    """A torchrl ``ProbabilisticActor``: Normal(MLP(in_keys), exp(log_std)) with log-prob output.

    With ``normalize_inputs`` the concatenated inputs pass through a :class:`RunningNormalizer`
    first; update it (and any critic's on the same inputs) after each policy update with
    ``update_running_normalizers(actor, critic, x=torch.cat([td[k] for k in in_keys], -1))``.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_gaussian_actor(["observation"], 5, 2, num_cells=[16])
        >>> actor(TensorDict({"observation": torch.randn(3, 5)}, [3]))["action"].shape
        torch.Size([3, 2])
        >>> from torchrl_cmdp.modules import update_running_normalizers
        >>> actor = make_gaussian_actor("observation", 5, 2, num_cells=[16], normalize_inputs=True)
        >>> update_running_normalizers(actor, x=torch.randn(100, 5) * 3 + 1)
        1
    """
    in_keys = [in_keys] if isinstance(in_keys, str) else list(in_keys)
    head = GaussianHead(in_features, action_dim, num_cells, activation_class, init_std, min_std)
    net = NormalizedInputs(head, in_features) if normalize_inputs else ConcatInputs(head)
    module = TensorDictModule(net, in_keys=in_keys, out_keys=["loc", "scale"])
    return ProbabilisticActor(**_probabilistic(module, spec))


class TeacherActor(ProbabilisticActor):
    """The paper's teacher: privileged MLP encoder → latent, MLP actor on ``[o, latent]``.

    Reads ``observation_key`` and ``privileged_key``, writes ``loc``, ``scale``, ``latent_key``
    (for distillation), ``action`` and its log-probability.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = TeacherActor(obs_dim=10, privileged_dim=6, action_dim=3, latent_dim=4)
        >>> td = actor(TensorDict({"observation": torch.randn(2, 10), "privileged": torch.randn(2, 6)}, [2]))
        >>> td["latent"].shape, td["action"].shape
        (torch.Size([2, 4]), torch.Size([2, 3]))
    """

    def __init__(
        self,
        obs_dim: int,
        privileged_dim: int,
        action_dim: int,
        *,
        latent_dim: int = 16,
        encoder_cells: Sequence[int] = (64,),
        actor_cells: Sequence[int] = (256, 128, 64),
        activation_class: type[nn.Module] = nn.ELU,
        init_std: float = 0.3,
        min_std: float = 1e-4,
        normalize_inputs: bool = False,
        observation_key: NestedKey = "observation",
        privileged_key: NestedKey = "privileged",
        latent_key: NestedKey = "latent",
        spec=None,
    ) -> None:
        net = TeacherActorNet(
            obs_dim,
            privileged_dim,
            action_dim,
            latent_dim=latent_dim,
            encoder_cells=encoder_cells,
            actor_cells=actor_cells,
            activation_class=activation_class,
            init_std=init_std,
            min_std=min_std,
            normalize_inputs=normalize_inputs,
        )
        module = TensorDictModule(
            net, in_keys=[observation_key, privileged_key], out_keys=["loc", "scale", latent_key]
        )
        super().__init__(**_probabilistic(module, spec))
        self.net = net


class StudentActor(ProbabilisticActor):
    """The paper's student: a GRU over observations predicts the teacher's latent, then the same
    kind of MLP actor on ``[o, predicted latent]``.

    The GRU is torchrl's :class:`~torchrl.modules.GRUModule` (its hidden state travels in the
    tensordict under ``hidden_key``; add :meth:`make_tensordict_primer` to the env
    for rollouts, and use ``torchrl.modules.set_recurrent_mode(True)`` to train on sequences).

    Writes ``latent_key`` (the predicted latent ``l̄``) so that distillation can match it to the
    teacher's ``l``: loss ``‖ā − a‖² + ‖l̄ − l‖²``.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        *,
        latent_dim: int = 16,
        hidden_size: int = 128,
        actor_cells: Sequence[int] = (256, 128, 64),
        activation_class: type[nn.Module] = nn.ELU,
        init_std: float = 0.3,
        observation_key: NestedKey = "observation",
        latent_key: NestedKey = "student_latent",
        hidden_key: str = "student_hidden_state",
        spec=None,
    ) -> None:
        _check_positive("hidden_size", hidden_size)
        gru = GRUModule(
            input_size=obs_dim,
            hidden_size=hidden_size,
            in_keys=[observation_key, hidden_key],
            out_keys=["_student_hidden", ("next", hidden_key)],
        )
        to_latent = TensorDictModule(
            nn.Linear(hidden_size, latent_dim), in_keys=["_student_hidden"], out_keys=[latent_key]
        )
        head = GaussianHead(
            obs_dim + latent_dim, action_dim, actor_cells, activation_class, init_std
        )
        actor = TensorDictModule(
            ConcatInputs(head), in_keys=[observation_key, latent_key], out_keys=["loc", "scale"]
        )
        module = TensorDictSequential(gru, to_latent, actor)
        super().__init__(**_probabilistic(module, spec))

    def make_tensordict_primer(self):
        """The env transform that initialises the GRU's hidden state at reset."""
        return self.module[0].module[0].make_tensordict_primer()
