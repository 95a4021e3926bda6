"""``LeggedLocomotion``: the batched TorchRL env over :class:`envs.core.LocomotionCore`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from envs.config import LocomotionConfig
from envs.core import LocomotionCore
from envs.rewards import reward_term_names
from envs.specs import done_spec, not_done

__all__ = ["LeggedLocomotion"]


class LeggedLocomotion(EnvBase):
    """Blind velocity-command tracking for a legged robot, N simulations in one TorchRL env.

    ``batch_size = [N]``. Per step it writes

    * ``observation`` (o_t: command, gravity in the body frame, body angular velocity, joint
      positions − nominal, joint velocities, joint-error/velocity history, action history, phase
      clock cos/sin per leg) and ``privileged`` (p_t: ground friction, body height, body linear
      velocity, body contact state, foot contact impulse, foot air time, foot clearance, height
      scans around each foot);
    * ``reward`` (sum of the 3 terms) and ``("reward_terms", name)`` for tracking/torque/smoothness;
    * ``("signals", name)``: the physical quantities the 10 env-measured constraints are computed from
      (see :func:`envs.paper_constraints`), plus ``instability``;
    * ``terminated`` (fall) and ``truncated`` (time limit, or a simulation blow-up that was reset).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from envs import LeggedLocomotion, paper_cost_transform
        >>> env = LeggedLocomotion(num_envs=8)
        >>> env = TransformedEnv(env, paper_cost_transform(env))
        >>> env.rollout(3)["next", "cost"].shape
        torch.Size([8, 3, 10])
        >>> # (the eleventh of the paper's constraints, symmetry, is the policy's: the loss costs it)
    """

    def __init__(self, config: LocomotionConfig | None = None, **overrides) -> None:
        config = replace(config or LocomotionConfig(), **overrides).validate()
        self.config = config
        self.core = LocomotionCore(config, output_dtype=np.float32)
        super().__init__(batch_size=torch.Size([config.num_envs]), device="cpu")
        self._signal_template = self._zero_signals()  # shapes and dtypes of every signal
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _zero_signals(self) -> dict[str, np.ndarray]:
        """Signal arrays of the right shapes (a probe step on a scratch core would cost a step)."""
        c, N = self.core, self.core.N
        f = lambda *s: np.zeros((N, *s))  # noqa: E731
        b = lambda *s: np.zeros((N, *s), dtype=bool)  # noqa: E731
        return {
            "joint_pos": f(c.nj),
            "joint_vel": f(c.nj),
            "joint_torque": f(c.nj),
            "body_contact": b(len(c.contact_bodies)),
            "com_frame": f(2),
            "foot_contact": b(c.nl),
            "desired_contact": b(c.nl),
            "orthogonal_velocity": f(3),
            "foot_velocity_xy": f(c.nl, 2),
            "foot_slip": f(c.nl),
            "foot_clearance": f(c.nl),
            "foot_height": f(c.nl),
            "command": f(3),
            "base_lin_vel": f(3),
            "base_ang_vel": f(3),
            "tracking_error": f(1),
            "torque_sq": f(1),
            "smoothness": f(1),
            "instability": b(1),
        }

    def _make_specs(self) -> None:
        N, c = self.core.N, self.core
        signals = Composite(
            {
                k: (
                    Categorical(2, shape=(N, *v.shape[1:]), dtype=torch.bool)
                    if v.dtype == bool
                    else Unbounded(shape=(N, *v.shape[1:]), dtype=torch.float32)
                )
                for k, v in self._signal_template.items()
            },
            shape=(N,),
        )
        self.observation_spec = Composite(
            observation=Unbounded(shape=(N, c.obs_dim), dtype=torch.float32),
            privileged=Unbounded(shape=(N, c.priv_dim), dtype=torch.float32),
            shape=(N,),
        )
        clip = self.config.action_clip
        self.action_spec = Bounded(-clip, clip, shape=(N, c.nj), dtype=torch.float32)
        # Signals and reward terms are measurements of a transition, like the reward (and like
        # the cost a CostTransform adds): they live in the reward spec, under "next" only, so a
        # reset neither produces nor merges them.
        self.reward_spec = Composite(
            reward=Unbounded(shape=(N, 1), dtype=torch.float32),
            signals=signals,
            reward_terms=Composite(
                {k: Unbounded(shape=(N, 1)) for k in reward_term_names(self.config)}, shape=(N,)
            ),
            shape=(N,),
        )
        self.done_spec = done_spec(N)

    # ------------------------------------------------------------------ conversion
    def _to_td(self, out: dict) -> TensorDict:
        """The step's TensorDict from :meth:`LocomotionCore.step`'s arrays, built in one go.

        The core writes float32 (``output_dtype``) in the specs' shapes, so torch only wraps the
        buffers: no casts and no torch kernels (nor intra-op threads competing with rollout's) on
        the hot path. Like TorchRL's own ``GymLikeEnv.step``, the TensorDicts are built without
        per-leaf validation (``_new_unsafe``); ``test_step_output_matches_the_specs`` checks
        every leaf's shape and dtype for both task kernels, through resets and blow-ups.
        """
        N = self.core.N
        terminated = _wrap(out["terminated"]).view(N, 1)
        truncated = _wrap(out["truncated"]).view(N, 1)
        batch = self.batch_size
        return _new_td(
            {
                "observation": _wrap(out["observation"]),
                "privileged": _wrap(out["privileged"]),
                "reward": _wrap(out["reward"]).view(N, 1),
                "signals": _new_td({k: _wrap(v) for k, v in out["signals"].items()}, batch),
                "reward_terms": _new_td(
                    {k: _wrap(v).view(N, 1) for k, v in out["reward_terms"].items()}, batch
                ),
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
            },
            batch,
        )

    # ------------------------------------------------------------------ EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(-1).cpu().numpy()
        obs = self.core.reset(mask)
        td = TensorDict(
            {
                "observation": torch.from_numpy(obs["observation"].astype(np.float32)),
                "privileged": torch.from_numpy(obs["privileged"].astype(np.float32)),
            },
            [self.core.N],
        )
        td.update(not_done(self.core.N))
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._to_td(self.core.step(tensordict["action"].detach().cpu().numpy()))

    def _set_seed(self, seed: int | None) -> None:
        self.core.rng = np.random.default_rng(seed)

    @property
    def randomization(self) -> TensorDict:
        """The domain-randomisation values each env uses now (``[N, ...]``; nominal where off)."""
        r = self.core.randomization
        return TensorDict(
            {
                k: torch.as_tensor(np.asarray(getattr(r, k)))
                for k in ("friction_loss", "damping", "kp", "kd", "foot_offset", "foot_radius",
                          "ground_friction", "latency")
            },
            batch_size=[self.core.N],
        )  # fmt: skip

    def state_dict(self) -> dict:
        """The simulations' dynamic state (for checkpoints: a resumed run continues exactly)."""
        return self.core.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.core.load_state_dict(state)

    @property
    def instability_count(self) -> int:
        """Number of env resets caused by simulation blow-ups since construction."""
        return self.core.instability_count


def _wrap(x: np.ndarray) -> torch.Tensor:
    """A tensor over ``x``'s buffer (a copy only where ``x`` is not float32/bool and contiguous)."""
    if x.dtype.char in "f?" and x.flags.c_contiguous:
        return torch.from_numpy(x)
    return torch.from_numpy(
        np.ascontiguousarray(x, dtype=np.bool_ if x.dtype == bool else np.float32)
    )


# TorchRL's GymLikeEnv builds its step output the same way; the constructor where it is missing
_new_td = getattr(TensorDict, "_new_unsafe", TensorDict)
