"""Data for ``cost_critic.py``: the two rollout sources, their policies, collection, targets, split.

``--source legged`` (``LeggedLocomotion`` + ``paper_cost_transform``) and ``--source quadruped``
(dm_control's quadruped with :class:`QuadrupedSignals` and the :func:`make_constraints` cost
terms), a fixed random state-feedback policy per source, ``Collector``-based collection into
``[N, T]`` time series, the Monte-Carlo cost-to-go targets (:func:`cost_to_go`) and the
train/held-out split; :func:`load_data` puts it together. See ``cost_critic.py``'s docstring.
Imported like ``_common`` (the benchmarks folder is on ``sys.path``).
"""

from __future__ import annotations

import time

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import DMControlEnv, DoubleToFloat, Transform, TransformedEnv
from tqdm import tqdm

from envs import (
    LeggedLocomotion,
    LocomotionConfig,
    paper_constraints,
    paper_cost_transform,
)
from torchrl_cmdp import AverageConstraint, ConstraintSet, ProbabilisticConstraint
from torchrl_cmdp.objectives import MultiCostGAE
from torchrl_cmdp.transforms import (
    CostTransform,
    Indicator,
    MaskedMean,
    MaxOver,
    Negate,
    OutOfRangeFraction,
    Signal,
    ThresholdExceedance,
    VectorNorm,
)

K = 10
#: critic inputs of the quadruped: the env's observations (78 features).
OBS_KEYS = ["egocentric_state", "torso_velocity", "torso_upright", "imu", "force_torque"]
#: critic inputs of the legged task: o_t and the privileged p_t (the teacher's critic sees both).
LEGGED_KEYS = ["observation", "privileged"]
#: hinge ranges (rad) of each leg's yaw, pitch, knee, ankle in dm_control's quadruped.xml;
#: the 16 hinges are ordered front-left, front-right, back-right, back-left.
_LEG_RANGE = torch.tensor(
    [[-0.8727, 0.8727], [-0.3491, 1.0472], [-1.0472, 0.8727], [-0.7854, 0.9599]]
)
JOINT_RANGE = _LEG_RANGE.repeat(4, 1)  # [16, 2]


class QuadrupedSignals(Transform):
    """Derived, named signals of dm_control's quadruped for the cost terms (not critic inputs).

    From ``egocentric_state`` = [hinge qpos (16), hinge qvel (16), actuator activations (12)],
    ``imu`` = [accelerometer (3, m/s²), gyro (3, rad/s)], ``force_torque`` = asinh of
    [toe forces (4 × 3, N), toe torques (4 × 3, N·m)] and ``torso_velocity`` (m/s, torso frame):

    ``joint_pos`` [16] rad, ``joint_speed`` [16] rad/s (|q̇|), ``ankle_speed`` [4] rad/s,
    ``toe_force`` [4] N (‖f‖ per toe), ``foot_contact`` [4] bool (‖f‖ > ``contact_force``,
    150 N: the sensor also reads the leg's own inertial/actuation load, 10-120 N with the robot
    on its back), ``airborne`` [1] bool (no toe in contact), ``orth_velocity`` [3] (v_z m/s, ω_x, ω_y rad/s),
    ``actuation`` [1] (mean |activation|, control units).
    """

    SHAPES = {
        "joint_pos": (16,),
        "joint_speed": (16,),
        "ankle_speed": (4,),
        "toe_force": (4,),
        "orth_velocity": (3,),
        "actuation": (1,),
    }
    BOOLS = {"foot_contact": (4,), "airborne": (1,)}

    def __init__(self, contact_force: float = 150.0) -> None:
        super().__init__(
            in_keys=["egocentric_state", "imu", "force_torque", "torso_velocity"],
            out_keys=[*self.SHAPES, *self.BOOLS],
        )
        self.contact_force = float(contact_force)

    def _signals(self, td: TensorDictBase) -> TensorDictBase:
        ego, imu = td["egocentric_state"], td["imu"]
        qpos, qvel, act = ego[..., :16], ego[..., 16:32], ego[..., 32:44]
        force = torch.sinh(td["force_torque"][..., :12]).unflatten(-1, (4, 3)).norm(dim=-1)
        contact = force > self.contact_force
        td.set("joint_pos", qpos)
        td.set("joint_speed", qvel.abs())
        td.set("ankle_speed", qvel[..., 3::4].abs())
        td.set("toe_force", force)
        td.set("foot_contact", contact)
        td.set("airborne", ~contact.any(-1, keepdim=True))
        td.set("orth_velocity", torch.cat([td["torso_velocity"][..., 2:3], imu[..., 3:5]], -1))
        td.set("actuation", act.abs().mean(-1, keepdim=True))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._signals(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        return self._signals(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        ref = observation_spec["egocentric_state"]
        for key, shape in self.SHAPES.items():
            observation_spec[key] = Unbounded(shape=shape, dtype=ref.dtype, device=ref.device)
        for key, shape in self.BOOLS.items():
            observation_spec[key] = Binary(
                n=shape[-1], shape=shape, dtype=torch.bool, device=ref.device
            )
        return observation_spec


def make_constraints() -> tuple[ConstraintSet, list]:
    """The 10 constraints (4 probabilistic, 6 average, with units) and their cost terms."""
    mid, half = JOINT_RANGE.mean(-1), (JOINT_RANGE[:, 1] - JOINT_RANGE[:, 0]) / 2
    spec = [
        # (constraint, term)
        (  # fraction of hinges in the outer 10 % of their range
            ProbabilisticConstraint("joint_position", 0.025),
            OutOfRangeFraction("joint_pos", mid - 0.9 * half, mid + 0.9 * half),
        ),
        (  # fraction of hinges faster than 5 rad/s
            ProbabilisticConstraint("joint_velocity", 0.025),
            ThresholdExceedance("joint_speed", 5.0, reduce="fraction"),
        ),
        (  # torso tilted more than ~25° (upright = cos tilt < 0.9)
            ProbabilisticConstraint("body_tilt", 0.05),
            ThresholdExceedance("torso_upright", 0.9, below=True),
        ),
        (  # no toe touches the ground
            ProbabilisticConstraint("airborne", 0.05),
            Indicator("airborne"),
        ),
        (  # the paper's orthogonal velocity ‖(v_z, ω_x, ω_y)‖₁ / 3
            AverageConstraint("orthogonal_velocity", 0.3, unit="m/s, rad/s"),
            VectorNorm("orth_velocity", ord=1, scale=1 / 3),
        ),
        (
            AverageConstraint("torso_speed", 1.0, unit="m/s"),
            VectorNorm("torso_velocity"),
        ),
        (  # the largest toe force (impacts)
            AverageConstraint("peak_toe_force", 500.0, unit="N"),
            MaxOver("toe_force"),
        ),
        (  # ankle speed of the feet in contact (a slip proxy; 0 when none is)
            AverageConstraint("stance_ankle_speed", 1.0, unit="rad/s"),
            MaskedMean("ankle_speed", "foot_contact"),
        ),
        (  # lower bound E[upright] ≥ 0.7 as E[−upright] ≤ −0.7
            AverageConstraint("uprightness", -0.7, unit="cos(tilt)"),
            Negate(Signal("torso_upright")),
        ),
        (
            AverageConstraint("actuation", 0.5, unit="control"),
            Signal("actuation"),
        ),
    ]
    constraints = ConstraintSet([c for c, _ in spec])
    assert len(constraints) == K
    return constraints, [t for _, t in spec]


class NoisyRandomPolicy(nn.Module):
    """``a = clip(mid + half · tanh(MLP(o)) + σ · half · ε)``, ``ε ~ N(0, I)``.

    A fixed, randomly initialised state-feedback MLP (so consecutive actions are correlated
    through the state) plus i.i.d. Gaussian noise; ``mid``/``half`` are the action box's centre
    and half-width.
    """

    def __init__(self, in_features: int, low: torch.Tensor, high: torch.Tensor, noise: float):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_features, 64), nn.Tanh(), nn.Linear(64, low.numel()), nn.Tanh()
        )
        with torch.no_grad():  # a gain of 2 in the first layer: varied, often saturated actions
            self.net[0].weight.mul_(2.0)
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.noise = noise

    @torch.no_grad()
    def forward(self, *obs: torch.Tensor) -> torch.Tensor:
        x = torch.cat([o.clamp(-10, 10) for o in obs], -1)
        mid, half = (self.high + self.low) / 2, (self.high - self.low) / 2
        a = (
            mid
            + half * self.net(x)
            + self.noise * half * torch.randn_like(mid.expand(*x.shape[:-1], -1))
        )
        return torch.maximum(torch.minimum(a, self.high), self.low)


class LeggedNoisyPolicy(nn.Module):
    """``a = scale · tanh(MLP(o)) + noise · ε``, ``ε ~ N(0, I)``, clipped to ``±clip``.

    A fixed, randomly initialised tanh MLP of the observation (state feedback: consecutive
    actions are correlated through the state) plus i.i.d. Gaussian noise, in the legged env's
    action units (``q_des = q_nominal + action_scale · a``).
    """

    def __init__(self, in_features: int, n_actions: int, scale: float, noise: float, clip: float):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_features, 64), nn.Tanh(), nn.Linear(64, n_actions), nn.Tanh()
        )
        self.scale, self.noise, self.clip = float(scale), float(noise), float(clip)

    @torch.no_grad()
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        a = self.scale * self.net(obs.clamp(-10, 10))
        a = a + self.noise * torch.randn_like(a)
        return a.clamp(-self.clip, self.clip)


# ------------------------------------------------------------------------------ data sources
def make_quadruped_env(seed: int):
    constraints, terms = make_constraints()
    env = TransformedEnv(DMControlEnv("quadruped", "walk"), DoubleToFloat())
    env.append_transform(QuadrupedSignals())
    env.append_transform(CostTransform(constraints, terms))
    env.set_seed(seed)
    return env, constraints


def make_legged_env(num_envs: int, seed: int):
    env = LeggedLocomotion(LocomotionConfig(num_envs=num_envs, seed=seed))
    env = TransformedEnv(env, paper_cost_transform(env))
    constraints = paper_constraints(env.base_env.config.robot).measured  # the 10 with a cost
    assert len(constraints) == K and list(constraints.names) == list(
        env.transform.constraints.names
    )
    return env, constraints


_DONE_KEYS = [("next", "cost"), ("next", "done"), ("next", "terminated"), ("next", "truncated")]


def collect_quadruped(env, frames: int, noise: float, seed: int) -> TensorDictBase:
    """``frames`` contiguous steps from one env (episodes follow each other), as ``[1, T]``."""
    torch.manual_seed(seed)
    keys = ["egocentric_state", "torso_velocity", "torso_upright"]
    spec = env.action_spec
    net = NoisyRandomPolicy(
        sum(env.observation_spec[k].shape[-1] for k in keys),
        spec.space.low.float(),
        spec.space.high.float(),
        noise,
    )
    policy = TensorDictModule(net, in_keys=keys, out_keys=["action"])
    per_batch = min(1000, frames)
    collector = Collector(
        env,
        policy=policy,
        frames_per_batch=per_batch,
        total_frames=frames,
        trust_policy=True,
        auto_register_policy_transforms=False,
    )
    batches = []
    with tqdm(total=frames, desc="collect", unit="frame") as bar:
        for batch in collector:
            batches.append(batch.select(*OBS_KEYS, "next").clone())
            bar.update(batch.numel())
    collector.shutdown()
    data = torch.cat(batches, 0)[:frames]
    return data.select(*OBS_KEYS, *_DONE_KEYS).unsqueeze(0)


def collect_legged(
    env, steps: int, scale: float, noise: float, seed: int, chunk: int = 100
) -> TensorDictBase:
    """``steps`` contiguous steps of each of the env's N simulations, as ``[N, T]``.

    The collector yields ``[N, t]`` batches of the batched env (``frames_per_batch = N t``); it
    carries the env state over from one batch to the next and resets the envs that are done, so
    concatenating along the time dim gives each env's own time series.
    """
    torch.manual_seed(seed)
    N = env.batch_size[0]
    net = LeggedNoisyPolicy(
        env.observation_spec["observation"].shape[-1],
        env.action_spec.shape[-1],
        scale,
        noise,
        float(env.action_spec.space.high.max()),
    )
    policy = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    t = min(chunk, steps)
    n_batches = -(-steps // t)
    collector = Collector(
        env,
        policy=policy,
        frames_per_batch=N * t,
        total_frames=N * t * n_batches,
        trust_policy=True,
        auto_register_policy_transforms=False,
    )
    batches = []
    with tqdm(total=N * steps, desc="collect", unit="frame") as bar:
        for batch in collector:
            assert batch.batch_size == torch.Size([N, t]), batch.batch_size
            batches.append(batch.select(*LEGGED_KEYS, *_DONE_KEYS).clone())
            bar.update(min(batch.numel(), bar.total - bar.n))
    collector.shutdown()
    return torch.cat(batches, 1)[:, :steps]


def cost_to_go(data: TensorDictBase, gamma: float, tail: int, cuts: tuple[int, ...] = ()):
    """Monte-Carlo discounted cost-to-go ``[N, T, K]`` and the rows whose return is not cut short.

    ``data`` is ``[N, T]``: N independent time series. The return is cut at every ``done``, at
    the last collected step and at the time indices ``cuts`` (the quadruped's split point, so
    that no target crosses from training into held-out data); the last two count as
    truncations unless the episode terminates right there.
    ``MultiCostGAE(gamma, lmbda=1)`` on zero values, along the time dim (the last batch dim),
    gives ``A_t = Σ_l γ^l c_{t+l}`` up to the cut, i.e. ``cost_value_target`` = that Monte-Carlo
    return. A row is valid when its trajectory ends by termination, or by truncation at least
    ``tail`` steps later (the missing remainder then weighs ≤ γ^tail of the return).
    """
    N, T = data.shape
    nxt = data["next"]
    terminated = nxt["terminated"].reshape(N, T)
    done = nxt["done"].reshape(N, T).clone()
    truncated = (nxt["truncated"].reshape(N, T) & ~terminated).clone()
    for t in {*cuts, T - 1}:  # a cut, unless the episode terminates right there
        done[:, t] = True
        truncated[:, t] = ~terminated[:, t]
    cost = nxt["cost"]
    zeros = torch.zeros_like(cost)
    td = TensorDict(
        {
            "cost_value": zeros,
            "next": {
                "cost": cost,
                "cost_value": zeros,
                "done": done.unsqueeze(-1),
                "terminated": terminated.unsqueeze(-1),
            },
        },
        [N, T],
    )
    target = MultiCostGAE(gamma=gamma, lmbda=1.0, time_dim=1)(td)["cost_value_target"]
    valid = torch.zeros(N, T, dtype=torch.bool)
    to_end = torch.zeros(N, dtype=torch.long)
    cut = torch.zeros(N, dtype=torch.bool)
    for t in range(T - 1, -1, -1):  # steps to the end of the trajectory, and how it ends
        to_end = torch.where(done[:, t], 0, to_end + 1)
        cut = torch.where(done[:, t], truncated[:, t], cut)
        valid[:, t] = ~cut | (to_end >= tail)
    return target, valid


def split_index(data: TensorDictBase, holdout: float) -> int:
    """The episode boundary closest to ``(1 − holdout) T`` of a ``[1, T]`` series (or that point)."""
    T = data.shape[-1]
    goal = round((1 - holdout) * T)
    ends = (data["next", "done"].reshape(T)[:-1].nonzero().flatten() + 1).tolist()
    return min(ends, key=lambda b: abs(b - goal)) if ends else goal


def n_episodes(data: TensorDictBase) -> int:
    """Episodes started in ``[N, T]`` data: one per env plus one after every non-final ``done``."""
    return data.shape[0] + int(data["next", "done"][:, :-1].sum())


def load_data(args) -> dict:
    """Collects ``--source``'s data: ``[N, T]`` with targets, the train/held-out row masks and
    what the report says about it."""
    if args.source == "legged":
        env, constraints = make_legged_env(args.num_envs, args.seed)
        N = env.batch_size[0]
        steps = -(-args.frames // N)
        cfg = env.base_env.config
        t0 = time.perf_counter()
        data = collect_legged(env, steps, args.policy_scale, args.noise, args.seed)
        collect_s = time.perf_counter() - t0
        blowups = env.base_env.instability_count
        env.close()
        target, valid = cost_to_go(data, args.gamma, args.tail)
        n_held = min(N - 1, max(1, round(args.holdout * N)))
        T = data.shape[1]
        held_env = torch.zeros(N, T, dtype=torch.bool)
        held_env[N - n_held :] = True
        split_text = (
            f"Split by env: envs 0-{N - n_held - 1} train, envs {N - n_held}-{N - 1} "
            f"({n_held} of {N}) are held out (independent trajectories)"
        )
        desc = (
            f"`TransformedEnv(LeggedLocomotion(num_envs={N}, seed={args.seed}), "
            f"paper_cost_transform(env))` (robot `{cfg.robot}`, {1 / cfg.policy_dt:.0f} Hz, "
            f"time limit {cfg.max_episode_steps} steps): the {K} env-measured constraints of "
            f'`paper_constraints("{cfg.robot}")` below. {N} × {T} = {N * T} frames from '
            f"`Collector` on the batched env ({N * T / collect_s:.0f} frames/s incl. the policy) "
            f"with a fixed random tanh-MLP state-feedback policy of `observation`, "
            f"a = {args.policy_scale} · tanh(MLP(o)) + {args.noise} · ε (action units; "
            f"q_des = q_nominal + {cfg.action_scale} a). {n_episodes(data)} episodes: "
            f"{int(data['next', 'terminated'].sum())} falls (terminations: true ends, their rows "
            f"kept), {int((data['next', 'truncated'] & ~data['next', 'terminated']).sum())} "
            f"truncations by the env ({blowups} of them simulation blow-ups), plus the end of "
            f"the data (treated as a truncation)."
        )
        return {
            "data": data,
            "target": target,
            "train": valid & ~held_env,
            "held": valid & held_env,
            "constraints": constraints,
            "in_keys": LEGGED_KEYS,
            "desc": desc,
            "split_text": split_text,
            "label": "legged rollouts",
        }
    env, constraints = make_quadruped_env(args.seed)
    data = collect_quadruped(env, args.frames, args.noise, args.seed)
    env.close()
    T = data.shape[1]
    split = split_index(data, args.holdout)
    target, valid = cost_to_go(data, args.gamma, args.tail, cuts=(split - 1,))
    before = torch.zeros(1, T, dtype=torch.bool)
    before[:, :split] = True
    desc = (
        f'`DMControlEnv("quadruped", "walk")` + `DoubleToFloat` + derived signals + '
        f"`CostTransform` ({K} constraints below); {T} frames ({n_episodes(data)} episodes of ≤ 1000 "
        f"steps) from `Collector` with a fixed random tanh-MLP state-feedback policy plus Gaussian "
        f"noise (σ = {args.noise} × half range)."
    )
    return {
        "data": data,
        "target": target,
        "train": valid & before,
        "held": valid & ~before,
        "constraints": constraints,
        "in_keys": OBS_KEYS,
        "desc": desc,
        "split_text": f"Split in time at step {split} (training rows before it, held-out after)",
        "label": "quadruped rollouts",
    }
