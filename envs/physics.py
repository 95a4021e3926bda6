"""The physics of N copies of one robot: its MuJoCo models, stepped together (dm_control's
``Physics`` role; the task — commands, histories, rewards, signals — is
:class:`envs.core.LocomotionCore`'s).

:class:`LocomotionPhysics` owns the compiled ``MjModel`` (robot, floor or terrain height field,
one contact sensor per non-foot collision geom), the per-env models the domain randomisation
makes, the ``MjData`` per thread, the ``mujoco.rollout`` object and its reused buffers, and the
named sensor / joint addresses (:class:`envs.model_index.ModelIndex`). State rows are MuJoCo's
``mjSTATE_FULLPHYSICS`` vectors ``[time, qpos, qvel, act, ...]``.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout

from envs import _task_kernel
from envs.config import LocomotionConfig
from envs.model_index import ModelIndex
from envs.robots import FLOOR_GEOM, RobotSpec, add_contact_sensors, build_mjcf, home_qpos
from envs.terrain.tiles import TerrainTiles

__all__ = ["FULL_STATE", "LocomotionPhysics", "foot_reach"]

FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def foot_reach(spec: RobotSpec, config: LocomotionConfig) -> float:
    """The farthest foot from the base at the home pose (m, horizontal), from the robot alone;
    only box terrain needs it (its window of boxes around each robot)."""
    if config.terrain_ground != "boxes":
        return 0.0
    m = build_mjcf(spec, timestep=config.sim_dt, floor=True, **config.solver).compile()
    d = mujoco.MjData(m)
    d.qpos[:] = home_qpos(m)
    mujoco.mj_kinematics(m, d)
    base = d.qpos[:2]
    feet = [d.geom_xpos[m.geom(g).id, :2] for g in spec.foot_geom_names]
    return float(max(np.linalg.norm(f - base) for f in feet))


class LocomotionPhysics:
    """N simulations of ``spec`` as configured by ``config`` (its physics fields: time step,
    substeps, solver, terrain, friction, threads).

    Example:
        >>> import envs
        >>> cfg = envs.LocomotionConfig(num_envs=2).validate()
        >>> ph = LocomotionPhysics(cfg, envs.get_robot(cfg.robot))
        >>> states, sens = ph.step(np.tile(ph.home_state, (2, 1)), ph.ctrl)
        >>> states.shape == (2, cfg.decimation, ph.nstate)
        True
    """

    def __init__(self, config: LocomotionConfig, spec: RobotSpec) -> None:
        N = config.num_envs
        self.N, self.cfg = N, config
        #: every env's terrain tile (``None`` on the flat plane)
        self.tiles = (
            TerrainTiles(config, foot_reach=foot_reach(spec, config))
            if config.terrain != "flat"
            else None
        )
        mj_spec = build_mjcf(
            spec, timestep=config.sim_dt, floor=self.tiles is None, **config.solver
        )
        if self.tiles is not None:
            from envs.terrain import sphere_contact  # numba-compiled: only where there is a field

            sphere_contact.use(config.hfield_contacts)
            # the height field takes the floor's name: friction, contact sensors and the
            # privileged state treat it as the ground
            self.tiles.add_to(mj_spec, name=FLOOR_GEOM, friction=config.ground_friction)
        pool = self.tiles.ground_geom_names if self.tiles is not None else []
        contact_geoms = add_contact_sensors(mj_spec, set(spec.foot_geom_names), ground=set(pool))
        self.model = m = mj_spec.compile()
        self.floor = floor = m.geom(FLOOR_GEOM).id
        #: every geom of the ground: the floor (plane or field) and a box pool's geoms
        self.ground_geoms = np.array([floor, *(m.geom(n).id for n in pool)], dtype=np.int64)
        #: does every env need its own model (box terrain rewrites the ground per env)?
        self.per_env_models = self.tiles is not None and bool(self.tiles.box_types)
        # Contacts take the higher-priority geom's friction: the ground decides (friction is
        # "terrain friction" in the privileged state and for randomisation).
        m.geom_priority[self.ground_geoms] = int(m.geom_priority.max()) + 1
        m.geom_friction[self.ground_geoms, 0] = config.ground_friction
        self.nstate = mujoco.mj_stateSize(m, FULL_STATE)
        #: named addresses in the compiled model (joints, actuators, sensors)
        self.index = ModelIndex.build(m, spec, contact_geoms)
        self.rollout = rollout.Rollout(nthread=config.nthread)
        self.datas = [mujoco.MjData(m) for _ in range(config.nthread)]
        #: per-env models, as rollout's unchecked fast path takes them (shared or randomised)
        self.models: list[mujoco.MjModel] = [m] * N
        self.env_models: list[mujoco.MjModel] | None = None
        # the state every env starts from: the robot at home pose, at rest
        d = mujoco.MjData(m)
        d.qpos[:] = home_qpos(m)
        mujoco.mj_forward(m, d)
        self.home_state = np.zeros(self.nstate)
        mujoco.mj_getState(m, d, self.home_state, FULL_STATE)
        # rollout's output buffers and the PD targets per substep, reused every step
        self.out_state = np.zeros((N, config.decimation, self.nstate))
        self.out_sens = np.zeros((N, config.decimation, m.nsensordata))
        self.ctrl = np.zeros((N, config.decimation, m.nu))
        self.act_identity = bool(np.array_equal(self.index.act_order, np.arange(m.nu)))

    def use_env_models(self, models: list[mujoco.MjModel] | None) -> None:
        """Steps env i with ``models[i]`` (randomised copies; ``None``: all share the nominal
        model) and writes each env's terrain tile into the model it steps."""
        self.env_models = models
        self.models = models if models is not None else [self.model] * self.N
        if self.tiles is not None:
            # MuJoCo's compiler rescales an hfield's data to [0, 1]; written after compilation it
            # keeps the asset's fixed height range (and each per-env model gets its own tile)
            self.tiles.sync(self.model, models, np.arange(self.N), self.floor)

    def step(self, state: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``decimation`` MuJoCo steps of every env from ``state`` [N, nstate] with the PD targets
        ``ctrl`` [N, decimation, nu]: the states and sensor readings after each substep (views of
        buffers reused every step). The arrays are built to ``rollout``'s layout here, so its
        per-call checks are skipped."""
        if self.per_env_models:  # box terrain: each model's window of boxes follows its robot
            self.tiles.follow(self.env_models, state[:, 1:3])
        return self.rollout.rollout(
            self.models,
            self.datas,
            np.ascontiguousarray(state),
            ctrl,
            skip_checks=True,
            nstep=self.cfg.decimation,
            state=self.out_state,
            sensordata=self.out_sens,
        )

    def reset_sensors(self, states: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Sensor readings of the freshly reset ``states`` of envs ``idx``.

        A reset state is at rest (q̇ = 0) and no contact force has acted yet, so only the
        position-stage sensors are computed (kinematics + collision, no constraint solve); the
        velocity/force sensors read 0.
        """
        d = self.datas[0]
        if self.per_env_models:
            self.tiles.follow(self.env_models, states[:, 1:3], idx)
        out = np.zeros((idx.size, self.model.nsensordata))
        for k, i in enumerate(idx):
            m = self.models[i]
            mujoco.mj_setState(m, d, states[k], FULL_STATE)
            d.sensordata[:] = 0.0
            mujoco.mj_fwdPosition(m, d)
            mujoco.mj_sensorPos(m, d)
            out[k] = d.sensordata
        return out

    def blowups(self, states, sens, t_expected, bad_before, *, compiled: bool) -> np.ndarray:
        """Envs whose step blew up (or whose state was already bad): a non-finite value, a joint
        faster than ``max_joint_velocity``, or a clock that did not advance (MuJoCo resets a data
        on a bad-QACC warning). ``compiled``: numba, else numpy (its reference)."""
        m, vmax = self.model, self.cfg.max_joint_velocity
        if compiled:
            instab = bad_before.copy()
            _task_kernel.blowups(states, sens, t_expected, 1 + m.nq, m.nv, vmax, instab)
            return instab
        qvel = states[:, -1, 1 + m.nq : 1 + m.nq + m.nv]
        return (
            bad_before
            | ~np.isfinite(states).all((1, 2))
            | ~np.isfinite(sens).all((1, 2))
            | (np.abs(qvel) > vmax).any(1)
            | (np.abs(states[:, -1, 0] - t_expected) > 1e-6)
        )

    def terrain_height(self, xy: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Terrain height (MuJoCo's own surface) at world points ``xy [n, ..., 2]`` of the envs
        ``rows`` (``None``: all N, or any points when every env shares one model)."""
        if self.tiles is None:
            return np.zeros(xy.shape[:-1])
        return self.tiles.height(xy, rows)
