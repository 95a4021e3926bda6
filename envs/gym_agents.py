"""Gymnasium's MuJoCo agents (v5: Ant, HalfCheetah, Hopper, Walker2d), N copies stepped in one
``mujoco.rollout`` call: the Safety-Gymnasium velocity tasks at the speed of the legged suite.

:class:`BatchedGymAgent` loads the agent's own MJCF from the installed gymnasium package and
reproduces its v5 env — frame skip, observation, reward terms, healthy-state termination, reset
noise, the 1000-step time limit and the ``x_velocity`` / ``y_velocity`` that
:class:`torchrl_cmdp.transforms.SafetyVelocityCost` reads — as a batched TorchRL env. Gymnasium's
env is the reference: ``tests/test_gym_agents.py`` holds observation, reward, termination and the
velocity cost equal to it (to 1e-6) from the same states and actions. Ant is configured as
Safety-Gymnasium's ``SafetyAntVelocity-v1`` (and OmniSafe's table) has it: the 27-dim observation
without contact forces and no contact cost (gymnasium: ``include_cfrc_ext_in_observation=False,
contact_cost_weight=0``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch
from mujoco import rollout
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from envs.specs import done_spec, not_done

__all__ = ["GYM_AGENTS", "GymAgent", "BatchedGymAgent", "gym_reference_kwargs"]

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def _always_healthy(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    return np.ones(qpos.shape[0], dtype=bool)


def _ant_healthy(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    finite = np.isfinite(qpos).all(1) & np.isfinite(qvel).all(1)
    return finite & (qpos[:, 2] >= 0.2) & (qpos[:, 2] <= 1.0)  # inclusive, as gymnasium's


def _hopper_healthy(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    state = np.concatenate([qpos, qvel], 1)[:, 2:]
    in_range = ((state > -100.0) & (state < 100.0)).all(1)
    return in_range & (qpos[:, 1] > 0.7) & (qpos[:, 2] > -0.2) & (qpos[:, 2] < 0.2)


def _walker_healthy(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    z, angle = qpos[:, 1], qpos[:, 2]
    return (z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0)


@dataclass(frozen=True)
class GymAgent:
    """One gymnasium v5 MuJoCo agent as its env defines it (the defaults of its ``__init__``)."""

    gym_id: str
    """The gymnasium id this reproduces (``"Ant-v5"``)."""
    xml: str
    """Its MJCF file in ``gymnasium/envs/mujoco/assets``."""
    frame_skip: int
    """MuJoCo steps per env step."""
    ctrl_cost_weight: float
    """Weight of ‖a‖² in the reward."""
    healthy_reward: float
    """Reward per step while healthy (0: none)."""
    excluded_qpos: int
    """Leading generalised positions left out of the observation (the root's x, or x and y)."""
    reset_noise: float
    """Half-width of the uniform noise on q at reset (and the scale of the q̇ noise)."""
    normal_qvel_noise: bool
    """q̇ noise at reset ``reset_noise · N(0, 1)`` (Ant, HalfCheetah), else uniform."""
    healthy: Callable[[np.ndarray, np.ndarray], np.ndarray] = _always_healthy
    """``(qpos [N, nq], qvel [N, nv]) → healthy [N]``; an unhealthy state terminates."""
    clip_qvel: float | None = None
    """Bound of q̇ in the observation (Hopper, Walker2d: 10)."""
    planar: bool = False
    """The x / y velocity of the torso's position (Ant); else x from the root's q[0]."""
    gym_kwargs: dict = field(default_factory=dict)
    """Keyword arguments of ``gymnasium.make`` that configure the reference env like this one."""

    @property
    def name(self) -> str:
        return self.gym_id.split("-v")[0]


GYM_AGENTS: dict[str, GymAgent] = {
    a.name: a
    for a in (
        GymAgent("Ant-v5", "ant.xml", 5, 0.5, 1.0, 2, 0.1, True, _ant_healthy, planar=True,
                 gym_kwargs=dict(include_cfrc_ext_in_observation=False, contact_cost_weight=0.0)),
        GymAgent("HalfCheetah-v5", "half_cheetah.xml", 5, 0.1, 0.0, 1, 0.1, True),
        GymAgent("Hopper-v5", "hopper.xml", 4, 1e-3, 1.0, 1, 5e-3, False, _hopper_healthy,
                 clip_qvel=10.0),
        GymAgent("Walker2d-v5", "walker2d_v5.xml", 4, 1e-3, 1.0, 1, 5e-3, False,
                 _walker_healthy, clip_qvel=10.0),
    )
}  # fmt: skip


def _agent(name: str) -> GymAgent:
    key = name.removeprefix("Safety").split("-v")[0].removesuffix("Velocity")
    if key not in GYM_AGENTS:
        raise ValueError(f"BatchedGymAgent: 'agent' {name!r} is not one of {sorted(GYM_AGENTS)}.")
    return GYM_AGENTS[key]


def gym_reference_kwargs(name: str) -> tuple[str, dict]:
    """``(gym_id, kwargs)`` of the gymnasium env that :class:`BatchedGymAgent` ``name`` equals."""
    a = _agent(name)
    return a.gym_id, dict(a.gym_kwargs)


def _assets() -> Path:
    import gymnasium.envs.mujoco as gm  # the agents' MJCF ship with gymnasium

    return Path(gm.__file__).parent / "assets"


class BatchedGymAgent(EnvBase):
    """N copies of a gymnasium v5 MuJoCo agent as one TorchRL env (``batch_size=[N]``).

    Per step: the action is the control (MuJoCo clamps it to the actuators' range; the control
    cost uses it as given, as gymnasium does), held for ``frame_skip`` MuJoCo steps of every copy
    in one ``mujoco.rollout`` call on ``nthread`` threads. The step writes ``observation``,
    ``reward``, ``x_velocity`` (and ``y_velocity`` for Ant) — the velocities Safety-Gymnasium's
    cost thresholds — and ``terminated`` (unhealthy) / ``truncated`` (``max_episode_steps``).

    Args:
        agent: ``"Ant"``, ``"HalfCheetah"``, ``"Hopper"``, ``"Walker2d"`` (a gymnasium id such
            as ``"Ant-v5"`` or ``"SafetyAntVelocity-v1"`` names the same agent).
        num_envs: copies N.

    Keyword Args:
        max_episode_steps: time limit (gymnasium's: 1000).
        nthread: rollout threads (default: the CPUs this process may use, at most N).
        dtype: of observation, reward and velocities (float64 to compare with gymnasium).
        seed: of the reset noise.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_cmdp.transforms import SafetyVelocityCost
        >>> env = TransformedEnv(BatchedGymAgent("Ant", 4, seed=0), SafetyVelocityCost("Ant-v5"))
        >>> td = env.rollout(3)
        >>> td["observation"].shape, td["next", "cost"].shape
        (torch.Size([4, 3, 27]), torch.Size([4, 3, 1]))
    """

    def __init__(
        self,
        agent: str,
        num_envs: int,
        *,
        max_episode_steps: int = 1000,
        nthread: int | None = None,
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"BatchedGymAgent: 'num_envs' must be ≥ 1, got {num_envs}.")
        if int(max_episode_steps) < 1:
            raise ValueError(
                f"BatchedGymAgent: 'max_episode_steps' must be ≥ 1, got {max_episode_steps}."
            )
        self.agent = _agent(agent)
        N = int(num_envs)
        super().__init__(batch_size=torch.Size([N]), device="cpu")
        self.model = m = mujoco.MjModel.from_xml_path(str(_assets() / self.agent.xml))
        self.max_episode_steps, self.out_dtype = int(max_episode_steps), dtype
        threads = nthread or len(os.sched_getaffinity(0))
        threads = min(threads, N)
        self._sim = rollout.Rollout(nthread=threads)
        self.datas = [mujoco.MjData(m) for _ in range(threads)]
        # Ant's velocity is gymnasium's torso xpos difference, and mj_step leaves xpos at the
        # kinematics of its integrator's last evaluation (RK4's last stage, not the final q),
        # which rollout does not return: its last substep runs in per-env MjData (GIL released)
        self._last = [mujoco.MjData(m) for _ in range(N)] if self.agent.planar else []
        self._chunks = np.array_split(np.arange(N), threads)
        self._pool = ThreadPoolExecutor(threads) if self.agent.planar and threads > 1 else None
        self.nstate = mujoco.mj_stateSize(m, _FULL)
        self.dt = m.opt.timestep * self.agent.frame_skip
        d = mujoco.MjData(m)
        self.init_state = np.zeros(self.nstate)
        mujoco.mj_getState(m, d, self.init_state, _FULL)
        self.state = np.tile(self.init_state, (N, 1))
        self.xy = np.zeros((N, 2))  # the torso position an Ant velocity is measured from
        self.elapsed = np.zeros(N, dtype=np.int64)
        substeps = self.agent.frame_skip - (1 if self.agent.planar else 0)
        self.out_state = np.zeros((N, substeps, self.nstate))
        self.out_sens = np.zeros((N, substeps, m.nsensordata))
        self.rng = np.random.default_rng(seed)
        self._make_specs()

    # ------------------------------------------------------------------ layout
    @property
    def obs_dim(self) -> int:
        return self.model.nq - self.agent.excluded_qpos + self.model.nv

    def _qpos(self, state: np.ndarray) -> np.ndarray:
        return state[..., 1 : 1 + self.model.nq]

    def _qvel(self, state: np.ndarray) -> np.ndarray:
        nq = self.model.nq
        return state[..., 1 + nq : 1 + nq + self.model.nv]

    def _velocity_keys(self) -> tuple[str, ...]:
        return ("x_velocity", "y_velocity") if self.agent.planar else ("x_velocity",)

    def _make_specs(self) -> None:
        N, m, dt = self.batch_size[0], self.model, self.out_dtype
        lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
        self.action_spec = Bounded(
            torch.as_tensor(np.tile(lo, (N, 1)), dtype=torch.float32),
            torch.as_tensor(np.tile(hi, (N, 1)), dtype=torch.float32),
            shape=(N, m.nu),
            dtype=torch.float32,
        )
        self.observation_spec = Composite(
            observation=Unbounded(shape=(N, self.obs_dim), dtype=dt), shape=(N,)
        )
        # the velocities are measurements of a transition, like the reward: in the reward spec
        self.reward_spec = Composite(
            reward=Unbounded(shape=(N, 1), dtype=dt),
            **{k: Unbounded(shape=(N,), dtype=dt) for k in self._velocity_keys()},
            shape=(N,),
        )
        self.done_spec = done_spec(N)

    def observe(self, state: np.ndarray) -> np.ndarray:
        """The gymnasium observation of full-physics states ``[..., nstate]``."""
        qvel = self._qvel(state)
        if self.agent.clip_qvel is not None:
            qvel = np.clip(qvel, -self.agent.clip_qvel, self.agent.clip_qvel)
        return np.concatenate([self._qpos(state)[..., self.agent.excluded_qpos :], qvel], -1)

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=self.out_dtype)

    # ------------------------------------------------------------------ state access
    def set_state(self, qpos: np.ndarray, qvel: np.ndarray, idx: np.ndarray | None = None) -> None:
        """Put envs ``idx`` (all: None) at ``(qpos, qvel)``, at rest otherwise (gymnasium's
        ``set_state``): the next step starts from there, its episode clock unchanged."""
        idx = np.arange(self.batch_size[0]) if idx is None else np.asarray(idx)
        s = np.tile(self.init_state, (idx.size, 1))
        s[:, 1 : 1 + self.model.nq] = qpos
        s[:, 1 + self.model.nq : 1 + self.model.nq + self.model.nv] = qvel
        self.state[idx] = s
        self.xy[idx] = self._qpos(s)[:, :2]

    # ------------------------------------------------------------------ EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        N = self.batch_size[0]
        idx = np.arange(N)
        if tensordict is not None and "_reset" in tensordict.keys():
            idx = np.flatnonzero(tensordict["_reset"].reshape(-1).cpu().numpy())
        a, m, n = self.agent, self.model, idx.size
        qpos = self.init_state[1 : 1 + m.nq] + self.rng.uniform(
            -a.reset_noise, a.reset_noise, (n, m.nq)
        )
        if a.normal_qvel_noise:
            qvel = a.reset_noise * self.rng.standard_normal((n, m.nv))
        else:
            qvel = self.rng.uniform(-a.reset_noise, a.reset_noise, (n, m.nv))
        self.set_state(qpos, qvel, idx)
        self.elapsed[idx] = 0
        return TensorDict(
            {"observation": self._tensor(self.observe(self.state)), **not_done(N)}, [N]
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a, m, N = self.agent, self.model, self.batch_size[0]
        action = tensordict["action"].detach().cpu().numpy().astype(np.float64)
        substeps = self.out_state.shape[1]
        if substeps:
            ctrl = np.repeat(action[:, None, :], substeps, axis=1)
            self._sim.rollout(
                [m] * N, self.datas, self.state, ctrl, skip_checks=True, nstep=substeps,
                state=self.out_state, sensordata=self.out_sens,
            )  # fmt: skip
            after = self.out_state[:, -1].copy()
        else:
            after = self.state.copy()
        if a.planar:
            xy = self._last_substep(after, action)
            vel = (xy - self.xy) / self.dt
            self.xy = xy
        qpos, qvel = self._qpos(after), self._qvel(after)
        if not a.planar:
            vel = ((qpos[:, 0] - self._qpos(self.state)[:, 0]) / self.dt)[:, None]
        healthy = a.healthy(qpos, qvel)
        finite = np.isfinite(after).all(1)
        reward = vel[:, 0] + a.healthy_reward * healthy - a.ctrl_cost_weight * (action**2).sum(1)
        self.state = after
        self.elapsed += 1
        terminated = ~healthy | ~finite  # a blown-up simulation ends its episode
        truncated = (self.elapsed >= self.max_episode_steps) & ~terminated
        terminated_t = torch.as_tensor(terminated).view(N, 1)
        truncated_t = torch.as_tensor(truncated).view(N, 1)
        out = {
            "observation": self._tensor(self.observe(after)),
            "reward": self._tensor(np.nan_to_num(reward)).view(N, 1),
            "terminated": terminated_t,
            "truncated": truncated_t,
            "done": terminated_t | truncated_t,
        }
        for k, v in zip(self._velocity_keys(), vel.T):
            out[k] = self._tensor(v)
        return TensorDict(out, [N])

    def _last_substep(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """One MuJoCo step of every env from ``state`` (written over with the result): the
        torso's xy as gymnasium reads it after the step, ``[N, 2]``."""
        m, xy = self.model, np.empty((state.shape[0], 2))

        def run(idx: np.ndarray) -> None:
            for i in idx:
                d = self._last[i]
                mujoco.mj_setState(m, d, state[i], _FULL)
                # the solver starts from 0, not from this data's last step: a step depends on
                # the state alone (a resumed run continues exactly), as rollout's substeps do
                d.qacc_warmstart[:] = 0.0
                d.ctrl[:] = action[i]
                mujoco.mj_step(m, d)
                mujoco.mj_getState(m, d, state[i], _FULL)
                xy[i] = d.xpos[1, :2]

        if self._pool is None:
            run(np.arange(state.shape[0]))
        else:
            list(self._pool.map(run, self._chunks))
        return xy

    def _set_seed(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def state_dict(self) -> dict:
        """The simulations' dynamic state and the reset noise's generator (for checkpoints)."""
        return {"state": self.state.copy(), "xy": self.xy.copy(), "elapsed": self.elapsed.copy(),
                "rng": self.rng.bit_generator.state}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        self.state = np.array(state["state"], dtype=np.float64)
        self.xy = np.array(state["xy"], dtype=np.float64)
        self.elapsed = np.array(state["elapsed"], dtype=np.int64)
        self.rng.bit_generator.state = state["rng"]
