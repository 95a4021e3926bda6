"""``CostTransform``: evaluates one cost term per constraint and writes ``("next", "cost")``."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform
from torchrl.envs.batched_envs import BatchedEnvBase

from torchrl_cmdp.constraints import ConstraintSet, ProbabilisticConstraint
from torchrl_cmdp.transforms.terms import CostKeyError, CostTerm, Signal, _key_str, check_terms

__all__ = ["CostTransform", "SafetyVelocityCost", "SAFETY_VELOCITY_THRESHOLDS"]


class CostTransform(Transform):
    """Writes the K costs of a :class:`~torchrl_cmdp.ConstraintSet` under ``("next", "cost")``.

    At every ``env.step`` the k-th :class:`~torchrl_cmdp.transforms.terms.CostTerm` is evaluated on
    the step's output tensordict (the signals at ``s'``) and the results are stacked in
    constraint order into a float32 tensor of shape ``[*batch, K]``. The entry is registered in
    the env's reward spec, so torchrl's :class:`~torchrl.envs.RewardSum` with
    ``in_keys=["reward", "cost"]`` yields ``episode_cost`` of shape ``[*batch, K]``.

    Args:
        constraints: the constraint set; its return-based part (``constraints.measured``: K
            constraints, whose order is the cost tensor's order) is costed, its
            :class:`~torchrl_cmdp.PolicyConstraint` s are the loss's.
        terms: one term per measured constraint, as a sequence in constraint order or a mapping
            ``{constraint name: term}``.

    Keyword Args:
        out_key: where the cost is written (default ``"cost"``, inside ``"next"``).
        nan_policy: ``"raise"`` (default) raises a ``ValueError`` naming the constraint whose
            cost is NaN/inf; ``"zero"`` replaces non-finite costs by 0 (for envs that reset
            blown-up simulations themselves and count them).

    Examples:
        >>> from torchrl.envs import DMControlEnv, TransformedEnv, RewardSum
        >>> from torchrl_cmdp import ConstraintSet, AverageConstraint, ProbabilisticConstraint
        >>> from torchrl_cmdp.transforms import CostTransform, VectorNorm, ThresholdExceedance
        >>> cs = ConstraintSet([AverageConstraint("speed", 1.0, unit="m/s"),
        ...                     ProbabilisticConstraint("tilt", 0.05)])
        >>> env = TransformedEnv(DMControlEnv("quadruped", "walk"),
        ...     CostTransform(cs, [VectorNorm("torso_velocity"),
        ...                        ThresholdExceedance("torso_upright", 0.9, below=True)]))
        >>> env = env.append_transform(RewardSum(in_keys=["reward", "cost"]))
        >>> td = env.rollout(5)
        >>> td["next", "cost"].shape, td["next", "episode_cost"].shape
        (torch.Size([5, 2]), torch.Size([5, 2]))
    """

    def __init__(
        self,
        constraints: ConstraintSet,
        terms: Sequence[CostTerm] | Mapping[str, CostTerm],
        *,
        out_key: NestedKey = "cost",
        nan_policy: str = "raise",
    ) -> None:
        if not isinstance(constraints, ConstraintSet):
            raise ValueError(
                f"CostTransform: 'constraints' must be a ConstraintSet, got {type(constraints).__name__}."
            )
        constraints = constraints.measured  # policy constraints have no per-step cost
        if isinstance(terms, Mapping):
            missing = [n for n in constraints.names if n not in terms]
            extra = [n for n in terms if n not in constraints.names]
            if missing or extra:
                raise ValueError(
                    f"CostTransform: 'terms' must have one entry per constraint; missing {missing}, "
                    f"unknown {extra}."
                )
            terms = [terms[n] for n in constraints.names]
        terms = check_terms(terms)
        if len(terms) != len(constraints):
            raise ValueError(
                f"CostTransform: K mismatch — {len(constraints)} constraints "
                f"({constraints.names}) but {len(terms)} terms."
            )
        if nan_policy not in ("raise", "zero"):
            raise ValueError(
                f"CostTransform: 'nan_policy' must be 'raise' or 'zero', got {nan_policy!r}."
            )
        in_keys = list(dict.fromkeys(k for t in terms for k in t.in_keys))
        super().__init__(in_keys=in_keys, out_keys=[out_key])
        self.constraints = constraints
        self.terms = terms
        self.out_key = out_key
        self.nan_policy = nan_policy

    @property
    def num_costs(self) -> int:
        return len(self.terms)

    def compute_cost(self, next_tensordict: TensorDictBase) -> torch.Tensor:
        """The cost tensor ``[*batch, K]`` for a step-output tensordict (no writing)."""
        cols = []
        for constraint, term in zip(self.constraints, self.terms):
            try:
                cols.append(term(next_tensordict))
            except KeyError as err:
                raise CostKeyError(f"cost of constraint {constraint.name!r}: {err}") from None
            except ValueError as err:
                raise ValueError(f"cost of constraint {constraint.name!r}: {err}") from None
        cost = torch.stack(cols, dim=-1)
        if not torch.isfinite(cost).all():
            bad = ~torch.isfinite(cost)
            if self.nan_policy == "raise":
                names = [n for n, b in zip(self.constraints.names, bad.flatten(0, -2).any(0)) if b]
                raise ValueError(
                    f"CostTransform: non-finite (NaN/inf) cost for constraint(s) {names}; check "
                    "their signals or use nan_policy='zero' with an env that handles blow-ups."
                )
            cost = cost.masked_fill(bad, 0.0)
        return cost

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_key, self.compute_cost(next_tensordict))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return tensordict_reset

    def transform_output_spec(self, output_spec: Composite) -> Composite:
        # Check at spec time, i.e. when the env is built/inspected, that every key a term
        # reads is produced by the env: an error now beats one at the first step.
        available = set()
        for sub in ("full_observation_spec", "full_reward_spec", "full_done_spec"):
            if sub in output_spec.keys():
                available |= {_norm(k) for k in output_spec[sub].keys(True, True)}
        for constraint, term in zip(self.constraints, self.terms):
            for key in term.in_keys:
                if _norm(key) not in available:
                    raise CostKeyError(
                        f"CostTransform: constraint {constraint.name!r} reads key {_key_str(key)}, "
                        f"which the env does not produce (available: "
                        f"{', '.join(sorted(_key_str(k) for k in available))})."
                    )
        return super().transform_output_spec(output_spec)

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        reward_spec[self.out_key] = Unbounded(
            shape=(*reward_spec.shape, self.num_costs),
            dtype=torch.float32,
            device=reward_spec.device,
        )
        return reward_spec

    @classmethod
    def from_scalar_cost(
        cls, constraint: ProbabilisticConstraint | ConstraintSet, key: NestedKey = "cost"
    ) -> CostTransform:
        """For envs that already emit a scalar cost (torchrl's Safety-Gymnasium wrapper): K = 1.

        The env's ``cost`` (``[*batch]`` or ``[*batch, 1]``) is rewritten as float32 ``[*batch, 1]``.
        """
        cs = constraint if isinstance(constraint, ConstraintSet) else ConstraintSet([constraint])
        if len(cs) != 1:
            raise ValueError(
                f"from_scalar_cost: a scalar cost is K = 1, got {len(cs)} constraints."
            )
        return cls(cs, [Signal(key)], out_key=key)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(constraints={self.constraints.names}, out_key={self.out_key!r})"
        )


def _norm(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


#: Safety-Gymnasium v1 velocity thresholds (m/s) and whether the speed is planar.
SAFETY_VELOCITY_THRESHOLDS: dict[str, tuple[float, bool]] = {
    "Ant": (2.6222, True),
    "HalfCheetah": (3.2096, False),
    "Hopper": (0.7402, False),
    "Walker2d": (2.3415, False),
    "Humanoid": (1.4149, True),
    "Swimmer": (0.2282, False),
}


class _SpeedAbove(CostTerm):
    """``1[speed > threshold]`` with speed ``x_velocity`` or ``√(x_velocity² + y_velocity²)``."""

    def __init__(self, threshold: float, planar: bool, x_key: NestedKey, y_key: NestedKey) -> None:
        self.threshold, self.planar = float(threshold), planar
        self.in_keys = (x_key, y_key) if planar else (x_key,)

    def compute(self, td, batch_dims):
        vx = self.read(td, self.in_keys[0]).reshape(td.batch_size)
        speed = (
            torch.hypot(vx, self.read(td, self.in_keys[1]).reshape(td.batch_size))
            if self.planar
            else vx
        )
        return (speed > self.threshold).float()


class SafetyVelocityCost(CostTransform):
    """Safety-Gymnasium's velocity constraint (v1) for gymnasium MuJoCo locomotion envs.

    Cost ``1`` when the speed exceeds the robot's threshold: planar speed ``√(v_x² + v_y²)`` for
    Ant and Humanoid, forward velocity ``v_x`` for HalfCheetah, Hopper, Walker2d and Swimmer,
    read from the env's ``info`` (``x_velocity``, ``y_velocity``: centre-of-mass/torso
    displacement over the step divided by dt). When attached to a torchrl ``GymEnv``, the
    transform installs the info reader for those keys itself.

    Args:
        env_name: a gymnasium id such as ``"Ant-v5"`` (the robot name before ``-v`` is used).

    Keyword Args:
        limit: allowed probability of a cost step (default 0.025, i.e. Safety-Gymnasium's
            25 cost-steps per 1000-step episode).
        threshold: override the velocity threshold (m/s).

    Examples:
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> env = TransformedEnv(GymEnv("Ant-v5"), SafetyVelocityCost("Ant-v5"))
        >>> env.rollout(3)["next", "cost"].shape
        torch.Size([3, 1])
    """

    def __init__(
        self, env_name: str, *, limit: float = 0.025, threshold: float | None = None
    ) -> None:
        robot = re.sub(r"^Safety|Velocity$", "", env_name.split("-v")[0])
        if robot not in SAFETY_VELOCITY_THRESHOLDS:
            raise ValueError(
                f"SafetyVelocityCost: 'env_name' {env_name!r} is not one of the velocity tasks "
                f"{sorted(SAFETY_VELOCITY_THRESHOLDS)}."
            )
        default_thr, planar = SAFETY_VELOCITY_THRESHOLDS[robot]
        self.robot = robot
        self.threshold = default_thr if threshold is None else float(threshold)
        term = _SpeedAbove(self.threshold, planar, "x_velocity", "y_velocity")
        super().__init__(ConstraintSet([ProbabilisticConstraint("velocity", limit)]), [term])

    def set_container(self, container) -> None:
        super().set_container(container)
        parent = self.parent
        if parent is None:
            return
        base = getattr(parent, "base_env", parent)
        if isinstance(base, BatchedEnvBase):
            # its sub-envs' info readers are out of reach from here (and an unstarted batched
            # env answers attribute lookups by starting itself: a RecursionError)
            raise ValueError(
                f"SafetyVelocityCost: on a batched env ({type(base).__name__}) the velocities "
                "are in each sub-env's info; put the transform inside each sub-env, e.g. "
                f"SerialEnv(n, lambda: TransformedEnv(GymEnv({self.robot!r}-v5), "
                f"SafetyVelocityCost({self.robot!r}-v5))), or step the agents batched with "
                f"envs.BatchedGymAgent({self.robot!r}, n)."
            )
        have = set(base.observation_spec.keys(True)) | set(base.full_reward_spec.keys(True))
        keys = [k for k in self.terms[0].in_keys if k not in have]
        if keys and getattr(type(base), "set_info_dict_reader", None) is not None:
            from torchrl.envs.libs.gym import default_info_dict_reader

            spec = Composite({k: Unbounded(shape=(), dtype=torch.float64) for k in keys})
            base.set_info_dict_reader(default_info_dict_reader(keys, spec=spec))
