"""Multi-head cost critic vs K separate critics at K = 10, on real rollout data.

Measures, for three cost critics predicting the K = 10 discounted cost-to-go values of real
rollouts (``--source legged``, the default: this package's legged task ``envs.LeggedLocomotion``
with the paper's 10 env-measured constraints; ``--source quadruped``: dm_control's quadruped with
10 constraints built from its sensors by ``CostTransform``):

* ``multi_head``        ``MultiHeadCostValue``: one [256, 256] ELU backbone, 10 linear heads;
* ``separate``          ``SeparateCostValues``: 10 independent [256, 256] ELU networks;
* ``separate_matched``  ``SeparateCostValues`` with 10 networks of width
  ``w = matched_separate_width(...)``: as many parameters as the multi-head critic (at most);

the number of parameters (``count_parameters``), the training time per iteration and the
held-out prediction loss. Goal (issue acceptance): multi-head ≤ 0.15× the parameters and ≤ 0.5×
the time per iteration of K separate, held-out loss within 1.1×. A fourth row, ``train_mean``,
predicts every held-out row by the training targets' mean (NMSE ≈ 1): a critic must beat it to
have learnt anything.

Data, ``--source legged`` (default): ``TransformedEnv(LeggedLocomotion(num_envs=64, seed=seed),
paper_cost_transform(env))`` (Go1, flat ground, 50 Hz, 1000-step time limit); ``("next", "cost")``
holds the 10 constraints of ``paper_constraints("go1")`` (symmetry, the 11th, depends on the
policy and is not an env cost). ``--frames`` env steps (N × T, default 64 × 3000) from torchrl's
``Collector`` on the batched env (batches ``[N, t]``, concatenated along time to ``[N, T]``; the
collector resets the envs that are done). Policy: ``a = s · tanh(MLP(o)) + σ ε`` with a fixed,
randomly initialised tanh MLP of ``observation`` (state feedback: actions correlated over time),
``s = --policy-scale`` (1.0) and ``σ = --noise`` (0.3) in action units (the env applies
``q_des = q_nominal + 0.4 a``). With s = 0.5 the joint-position and joint-velocity limits are
never reached, so two of the ten cost-to-go targets are identically 0; with s = 1 about 2/3 of the
envs touch them and the robot falls about once per 300 steps (falls are terminations, and
realistic for an early policy). Critic inputs: ``observation`` and ``privileged`` (the teacher's
critic sees both), concatenated. Split by env: the last ``--holdout`` (20 %) of the N envs are
held out, the others train: independent trajectories, no leakage between correlated neighbours.
The defaults (64 × 3000 frames, 60 iterations) are sized against over-fitting the fixed data
set: with 64 × 1000 frames the held-out NMSE of the critics bottoms out near iteration 10-20
(≈ 0.79) and the multi-head critic's passes the training-mean baseline (1.02) by iteration 80
(1.13 at 100), while with 64 × 3000 frames the multi-head and matched critics stay at
≈ 0.75-0.76 from iteration 20 to 60 (baseline 1.00; measured once, seed 0).

Data, ``--source quadruped``: ``DMControlEnv("quadruped", "walk")``, a fixed random tanh MLP
policy plus Gaussian noise (σ = ``--noise`` × half the action range), one env; split in time at
the episode boundary nearest ``(1 − holdout)`` of the steps (first part trains).

Targets (both sources): Monte-Carlo discounted cost-to-go ``G_t = Σ_j γ^j c_{t+j}`` per cost,
cut at episode ends (γ = 0.99), computed by ``MultiCostGAE(gamma, lmbda=1)`` on zero value
predictions along each env's time dim (then ``cost_value_target`` is exactly that return).
Terminations (falls) are true ends: their rows are kept. Truncations (time limit, a simulation
blow-up that was reset, the end of the collected data, and for the quadruped the split point)
leave the last ``--tail`` steps before them with a cut-off return that their state cannot
predict: those rows are left out of training and of the held-out set. Inputs and (per head)
targets are standardised with the training set's mean/std (a feature or target that is constant
in training is only centred): the cost-to-go of different constraints spans several orders of
magnitude, which an output layer initialised near 0 would otherwise spend the whole budget
drifting towards (``--no-target-norm`` trains on the raw targets). The normalised held-out loss
does not change under that affine map. A head whose targets are constant (training or held-out)
has no defined NMSE; it is reported as NaN and left out of the mean.

Training: Adam (``--lr``), loss ``ValueAndCostCriticLoss(None, critic)`` (per-head MSE divided by
the minibatch target variance, mean over heads: what the library trains with). One iteration =
``--steps`` minibatch steps of ``--batch-size`` rows (default 40 × 512, the paper's public code's 40
critic iterations), the same minibatches for the three critics. Iterations are interleaved
round-robin over the critics so that load from other processes hits all three alike; the time of
an iteration covers forward, backward and Adam steps (minibatch gathering is shared and not
timed); the first iteration is a warm-up, the median of the others is reported.
Held-out loss after ``--iters`` iterations: per-head MSE divided by the held-out target
variance, averaged over heads (``heldout_nmse``, the training loss's measure on unseen data),
and the raw mean MSE (``heldout_mse``).

Writes ``benchmarks/results/cost_critic.{csv,md,png}`` (``$BENCH_RESULTS_DIR`` overrides the
folder). Run it on an otherwise idle machine: with ``--threads 2`` on 2 cores, another busy
process makes every op wait for its threads and the time ratios meaningless (the load average
is recorded with the machine info).

    python benchmarks/cost_critic.py                                     # full run (≈ 3-5 min on 2 cores)
    python benchmarks/cost_critic.py --iters 3 --frames 12800 --tail 50  # smoke test (≈ 15 s)
    python benchmarks/cost_critic.py --source quadruped                  # dm_control quadruped
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")  # no display needed

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # for _common
from _common import (  # noqa: E402
    machine_info,
    markdown_table,
    save_plot,
    subplots,
    write_csv,
    write_markdown,
)
from tensordict import TensorDict, TensorDictBase  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import Binary, Composite, Unbounded  # noqa: E402
from torchrl.envs import DMControlEnv, DoubleToFloat, Transform, TransformedEnv  # noqa: E402
from tqdm import tqdm  # noqa: E402

from envs import (  # noqa: E402
    LeggedLocomotion,
    LocomotionConfig,
    paper_constraints,
    paper_cost_transform,
)
from torchrl_cmdp import AverageConstraint, ConstraintSet, ProbabilisticConstraint  # noqa: E402
from torchrl_cmdp.modules import (  # noqa: E402
    MultiHeadCostValue,
    SeparateCostValues,
    count_parameters,
    matched_separate_width,
)
from torchrl_cmdp.objectives import MultiCostGAE, ValueAndCostCriticLoss  # noqa: E402
from torchrl_cmdp.transforms import (  # noqa: E402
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
    constraints = paper_constraints(env.base_env.config.robot)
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


# ------------------------------------------------------------------------------ critics
def make_critics(
    in_keys: list[str], in_features: int, width: int, seed: int
) -> dict[str, nn.Module]:
    torch.manual_seed(seed)
    multi = MultiHeadCostValue(in_keys, K, in_features=in_features, num_cells=[width, width])
    torch.manual_seed(seed)
    separate = SeparateCostValues(in_keys, K, in_features=in_features, num_cells=[width, width])
    w = matched_separate_width(in_features, K, count_parameters(multi))
    torch.manual_seed(seed)
    matched = SeparateCostValues(in_keys, K, in_features=in_features, num_cells=[w, w])
    return {"multi_head": multi, "separate": separate, "separate_matched": matched}


def scores(
    pred: torch.Tensor, target: torch.Tensor, target_scale: torch.Tensor, active: torch.Tensor
) -> tuple[float, float, torch.Tensor]:
    """``(mean_k MSE_k / Var_k, mean_k MSE_k, [MSE_k / Var_k])`` over the rows of ``target``.

    ``MSE_k / Var_k`` does not change under the per-head standardisation of the targets; the
    raw MSE is in the constraints' units (squared), i.e. times ``target_scale²``. Heads that are
    not ``active`` (constant targets) get NaN and are left out of the first mean.
    """
    mse = (pred - target).pow(2).mean(0)
    nmse = torch.where(active, mse / target.var(0).clamp_min(1e-12), torch.nan)
    return nmse[active].mean().item(), (mse * target_scale.pow(2)).mean().item(), nmse


@torch.no_grad()
def evaluate(
    critic: nn.Module,
    held: TensorDictBase,
    in_keys: list[str],
    target_scale: torch.Tensor,
    active: torch.Tensor,
) -> tuple[float, float, torch.Tensor]:
    """Held-out :func:`scores` of ``critic``."""
    pred = critic(held.select(*in_keys).clone(False))["cost_value"]
    return scores(pred, held["cost_value_target"], target_scale, active)


def _widths(critic: nn.Module) -> str:
    net = critic.module
    if hasattr(net, "backbone"):
        cells = [m.out_features for m in net.backbone if isinstance(m, nn.Linear)]
        return f"[{', '.join(map(str, cells))}] + {K} heads"
    cells = [m.out_features for m in net.nets[0] if isinstance(m, nn.Linear)][:-1]
    return f"{K} × [{', '.join(map(str, cells))}]"


def _standardiser(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Training mean and std per column; a constant column keeps scale 1 (only centred)."""
    loc, std = x.mean(0), x.std(0)
    return loc, torch.where(std > 1e-6, std, torch.ones_like(std))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--source",
        choices=["legged", "quadruped"],
        default="legged",
        help="rollout data: this package's legged task, or dm_control's quadruped",
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=None,
        help="env steps to collect (legged: N × T, rounded up to a multiple of N; "
        "default 192 000 = 64 × 3000 legged, 50 000 quadruped)",
    )
    parser.add_argument("--num-envs", type=int, default=64, help="legged: parallel envs N")
    parser.add_argument("--iters", type=int, default=60, help="training iterations per critic")
    parser.add_argument("--steps", type=int, default=40, help="minibatch steps per iteration")
    parser.add_argument("--batch-size", type=int, default=512, help="minibatch rows")
    parser.add_argument("--width", type=int, default=256, help="hidden width (2 layers)")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount of the cost-to-go")
    parser.add_argument("--tail", type=int, default=300, help="steps before a truncation left out")
    parser.add_argument(
        "--holdout",
        type=float,
        default=0.2,
        help="held-out fraction (legged: of the envs; quadruped: in time)",
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=0.3,
        help="policy noise σ (legged: action units; quadruped: × half range)",
    )
    parser.add_argument(
        "--policy-scale", type=float, default=1.0, help="legged: s in a = s·tanh(MLP(o)) + σε"
    )
    parser.add_argument("--eval-every", type=int, default=5, help="held-out curve period (iters)")
    parser.add_argument(
        "--no-target-norm",
        dest="target_norm",
        action="store_false",
        help="train on the raw cost-to-go instead of per-head standardised targets",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.iters < 2:
        parser.error("--iters must be ≥ 2 (the first iteration is a warm-up)")
    if args.frames is None:
        args.frames = 192_000 if args.source == "legged" else 50_000
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    t_start = time.perf_counter()
    load_start = machine_info()["load_avg_1_5_15min"]

    # -- data -------------------------------------------------------------------------------
    src = load_data(args)
    data, constraints, in_keys = src["data"], src["constraints"], src["in_keys"]
    data.set("cost_value_target", src["target"])
    train = data.select(*in_keys, "cost_value_target")[src["train"]]
    held = data.select(*in_keys, "cost_value_target")[src["held"]]
    if train.shape[0] < args.batch_size or held.shape[0] < 2:
        raise SystemExit(
            f"too little data: {train.shape[0]} training / {held.shape[0]} held-out rows "
            f"(raise --frames or lower --tail / --batch-size)"
        )
    train_target_raw = train["cost_value_target"].clone()
    held_target_raw = held["cost_value_target"].clone()
    # heads with constant targets have no NMSE (e.g. a limit never reached in a short run)
    active = (train_target_raw.std(0) > 1e-6) & (held_target_raw.var(0) > 1e-12)
    if not active.all():
        off = [c for c, a in zip(constraints.names, active.tolist()) if not a]
        print(f"constant cost-to-go (no NMSE, left out of the mean): {off}")
    keys = [*in_keys, "cost_value_target"] if args.target_norm else in_keys
    scales = {}
    for key in keys:  # standardise with the training statistics
        loc, scale = _standardiser(train[key])
        train.set(key, (train[key] - loc) / scale)
        held.set(key, (held[key] - loc) / scale)
        scales[key] = scale
    target_scale = scales.get("cost_value_target", torch.ones(K))
    N, T = data.shape
    print(
        f"{N} × {T} frames ({n_episodes(data)} episodes): "
        f"{train.shape[0]} training / {held.shape[0]} held-out rows"
    )

    # -- critics ----------------------------------------------------------------------------
    in_features = sum(train[k].shape[-1] for k in in_keys)
    critics = make_critics(in_keys, in_features, args.width, args.seed)
    losses = {n: ValueAndCostCriticLoss(None, c) for n, c in critics.items()}
    optims = {n: torch.optim.Adam(c.parameters(), lr=args.lr) for n, c in critics.items()}
    names = list(critics)
    times: dict[str, list[float]] = {n: [] for n in names}
    train_loss: dict[str, list[float]] = {n: [] for n in names}

    def heldout(critic):
        return evaluate(critic, held, in_keys, target_scale, active)

    curve: dict[str, list[tuple[int, float]]] = {
        n: [(0, heldout(c)[0])] for n, c in critics.items()
    }

    gen = torch.Generator().manual_seed(args.seed)
    n_train, per_iter = train.shape[0], args.steps * args.batch_size
    stream = torch.empty(0, dtype=torch.long)
    for it in tqdm(range(args.iters), desc="train", unit="iter"):
        while stream.numel() < per_iter:  # epochs of shuffled rows, shared by the critics
            stream = torch.cat([stream, torch.randperm(n_train, generator=gen)])
        idx, stream = stream[:per_iter].view(args.steps, args.batch_size), stream[per_iter:]
        minibatches = [train[i] for i in idx]
        for name in names[it % len(names) :] + names[: it % len(names)]:  # rotate the order
            loss_fn, opt = losses[name], optims[name]
            total = 0.0
            t0 = time.perf_counter()
            for mb in minibatches:
                loss = loss_fn(mb)["loss_cost_value"]
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.detach()
            times[name].append(time.perf_counter() - t0)
            train_loss[name].append(float(total) / args.steps)
        if (it + 1) % args.eval_every == 0 or it + 1 == args.iters:
            for name, critic in critics.items():
                curve[name].append((it + 1, heldout(critic)[0]))

    # -- results ----------------------------------------------------------------------------
    rows, per_head = [], []
    for name, critic in critics.items():
        nmse, mse, heads = heldout(critic)
        timed = times[name][1:]  # the first iteration is a warm-up
        rows.append(
            {
                "critic": name,
                "layers": _widths(critic),
                "params": count_parameters(critic),
                "time_per_iter_s": statistics.median(timed),
                "time_min_s": min(timed),
                "time_max_s": max(timed),
                "train_loss": train_loss[name][-1],
                "heldout_nmse": nmse,
                "heldout_mse": mse,
                **{f"nmse/{c}": v for c, v in zip(constraints.names, heads.tolist())},
            }
        )
        per_head.append(
            {"critic": name, **{c: v for c, v in zip(constraints.names, heads.tolist())}}
        )
    ref = next(r for r in rows if r["critic"] == "separate")
    for r in rows:
        r["params_vs_separate"] = r["params"] / ref["params"]
        r["time_vs_separate"] = r["time_per_iter_s"] / ref["time_per_iter_s"]
        r["nmse_vs_separate"] = r["heldout_nmse"] / ref["heldout_nmse"]
    # the "predict the training mean" baseline (NMSE ≈ 1; a critic must beat it)
    held_target = held["cost_value_target"]
    base_pred = train["cost_value_target"].mean(0).expand_as(held_target)
    b_nmse, b_mse, b_heads = scores(base_pred, held_target, target_scale, active)
    baseline = {
        "critic": "train_mean",
        "layers": "training mean",
        "params": 0,
        "heldout_nmse": b_nmse,
        "heldout_mse": b_mse,
        "nmse_vs_separate": b_nmse / ref["heldout_nmse"],
        **{f"nmse/{c}": v for c, v in zip(constraints.names, b_heads.tolist())},
    }
    per_head.append(
        {"critic": "train_mean", **{c: v for c, v in zip(constraints.names, b_heads.tolist())}}
    )
    mh = next(r for r in rows if r["critic"] == "multi_head")
    goals = [
        ("parameters ≤ 0.15× K separate", mh["params_vs_separate"], 0.15),
        ("time per iteration ≤ 0.5× K separate", mh["time_vs_separate"], 0.5),
        ("held-out loss ≤ 1.1× K separate", mh["nmse_vs_separate"], 1.1),
    ]
    beat = [r["critic"] for r in rows if r["heldout_nmse"] < b_nmse]
    wall = time.perf_counter() - t_start

    write_csv([*rows, baseline], "cost_critic")
    table_cols = [
        "critic",
        "layers",
        "params",
        "params_vs_separate",
        "time_per_iter_s",
        "time_min_s",
        "time_vs_separate",
        "heldout_nmse",
        "nmse_vs_separate",
        "heldout_mse",
        "train_loss",
    ]
    cost = data["next", "cost"].reshape(-1, K)
    data_rows = [
        {
            "constraint": c.name,
            "kind": c.kind,
            "unit": c.unit,
            "limit": c.limit,
            "mean cost/step": cost[:, k].mean().item(),
            "steps with cost ≠ 0": (cost[:, k] != 0).float().mean().item(),
            "held-out target mean": held_target_raw[:, k].mean().item(),
            "held-out target std": held_target_raw[:, k].std().item(),
        }
        for k, c in enumerate(constraints)
    ]
    target_note = (
        "standardised per head with training statistics (value normalisation; NMSE is unchanged "
        "by it, raw MSE is in the constraints' units)"
        if args.target_norm
        else "raw (`--no-target-norm`)"
    )
    goal_lines = "\n".join(
        f"- {'✓' if v <= lim else '✗'} multi-head {text}: {v:.3f}" for text, v, lim in goals
    )
    baseline_line = (
        f"- training-mean baseline held-out NMSE {b_nmse:.3f}; critics below it: "
        f"{', '.join(beat) if beat else 'none (the critics have not learnt to generalise)'}"
    )
    inactive = [c for c, a in zip(constraints.names, active.tolist()) if not a]
    inactive_note = (
        f" Constant cost-to-go, no NMSE (NaN, left out of the mean): {', '.join(inactive)}."
        if inactive
        else ""
    )
    notes = f"""
## Goals (multi-head vs K separate)

{goal_lines}
{baseline_line}

`params`: trainable scalars (`count_parameters`). `time_per_iter_s`: median seconds of one
iteration = {args.steps} Adam steps on minibatches of {args.batch_size} (forward + backward + step;
iteration 1 of {args.iters} is a warm-up and left out; `time_min_s` the fastest, max in the CSV), the three critics
interleaved round-robin on the same minibatches, `torch.set_num_threads({args.threads})`.
`heldout_nmse`: after {args.iters} iterations, per-head held-out MSE divided by the held-out
target variance, mean over the {K} heads (the training loss's measure on unseen data; 1 = predicting
the held-out mean); `heldout_mse`: the raw mean of the per-head MSEs (unit²; dominated by the heads with
large targets). `train_loss`: `ValueAndCostCriticLoss` (per-head MSE / minibatch target variance)
averaged over the last iteration. `separate_matched`: K separate networks with the width
`matched_separate_width` gives for the multi-head critic's parameter count. `train_mean`: every
held-out row predicted by the training targets' mean (in the CSV; NMSE ≈ 1 plus the train/held-out
shift of the mean).{inactive_note}

## Data

{src["desc"]}
Targets: Monte-Carlo discounted cost-to-go (γ = {args.gamma}, `MultiCostGAE(lmbda=1)` on zero
values along each env's time dim), cut at episode ends; rows within {args.tail} steps of a
truncation are dropped (their return is cut short), rows before a termination are kept.
{src["split_text"]}: {train.shape[0]} training rows, {held.shape[0]} held-out rows. Critic
inputs: {", ".join(in_keys)} ({in_features} features, standardised with training statistics);
targets {target_note}. Adam, lr {args.lr}, seed {args.seed}.
Total wall time of the run: {wall:.0f} s; load average (1/5/15 min) at its start:
{load_start}, at its end: see the machine info.

{markdown_table(data_rows)}

## Held-out NMSE per constraint

{markdown_table(per_head)}
"""
    write_markdown(
        [*rows, baseline],
        "cost_critic",
        f"Cost critics at K = {K}: multi-head vs K separate ({src['label']})",
        notes,
        columns=table_cols,
    )
    plot(rows, curve, goals, b_nmse, src["label"])
    print(markdown_table([*rows, baseline], table_cols))
    print(goal_lines)
    print(baseline_line)
    print(f"wall time {wall:.0f} s; machine {machine_info()['torch_threads']} threads")


def plot(
    rows: list[dict],
    curve: dict[str, list[tuple[int, float]]],
    goals,
    baseline_nmse: float,
    label: str,
) -> None:
    fig, axes = subplots(1, 4, figsize=(17, 3.8))
    names = [r["critic"] for r in rows]
    colors = {"multi_head": "tab:blue", "separate": "tab:gray", "separate_matched": "tab:orange"}
    panels = [
        ("params_vs_separate", "params", "parameters", "{:,.0f}"),
        ("time_per_iter_s", "time_per_iter_s", "time / iteration", "{:.3g} s"),
        ("nmse_vs_separate", "heldout_nmse", "held-out NMSE", "{:.3g}"),
    ]
    for ax, (ratio_key, abs_key, title, fmt), (_, _, goal) in zip(axes, panels, goals):
        ratio_key = ratio_key if ratio_key != "time_per_iter_s" else "time_vs_separate"
        vals = [r[ratio_key] for r in rows]
        bars = ax.bar(names, vals, color=[colors[n] for n in names])
        for bar, r in zip(bars, rows):
            ax.annotate(
                fmt.format(r[abs_key]),
                (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                ha="center",
                va="bottom",
                fontsize=8,
            )
        ax.axhline(goal, color="tab:red", ls="--", lw=1, label=f"goal ≤ {goal}×")
        ax.set_title(f"{title} (÷ K separate)")
        ax.tick_params(axis="x", labelsize=8)
        ax.set_ylim(0, max(max(vals), goal) * 1.18)
        ax.legend(fontsize=8, loc="upper left")
    ax = axes[-1]
    for name, points in curve.items():
        ax.plot(*zip(*points), label=name, color=colors[name])
    ax.axhline(baseline_nmse, color="k", ls=":", lw=1, label="training mean")
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_title("held-out NMSE")
    ax.legend(fontsize=8)
    fig.suptitle(f"Cost critics, K = {K}, {label}", fontsize=10)
    fig.tight_layout()
    save_plot(fig, "cost_critic")


if __name__ == "__main__":
    main()
