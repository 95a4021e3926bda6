"""On-policy collection through torchrl's collectors, from this process to a Ray cluster.

:func:`make_collector` builds, from one picklable env factory ``make_env(num_envs, seed)``, the
torchrl collector a :class:`CollectorConfig` names:

* ``direct`` — :class:`torchrl.collectors.Collector` over one batched env in this process
  (the default; the policy is the learner's own module, so an update is seen at once);
* ``multisync`` — torchrl's process backend, synchronous: ``W`` worker processes, each with a
  batched env of ``num_envs / W`` copies; their batches are concatenated along the env dim;
* ``ray`` — :class:`torchrl.collectors.distributed.RayCollector` with ``W`` remote workers
  (``ray_address="auto"`` joins a running cluster; none: a local Ray with ``W`` CPUs).

Every mode yields batches of the same shape, ``[num_envs, steps]``, and the same keys (the
worker modes add torchrl's ``("collector", ·)`` entries), so a recipe's update is one code path.
Right before each batch the recipe calls :meth:`PolicyCollector.sync_weights` (a no-op for
``direct``): parameters *and buffers* travel, so whatever changed the policy since the last
batch — the update, the running input normaliser's statistics, a resume's loaded weights, a std
schedule — is what the workers collect with. Workers ignore SIGINT: a Ctrl-C, which reaches the
whole process group, stops the learner, which checkpoints and then shuts the workers down.

:meth:`PolicyCollector.state_dict` holds what a checkpoint needs to continue: every worker's env
state (through :class:`BaseEnvState`: curriculum, randomisation, RNG, simulator state) and, for
``direct``, the carrier (the tensordict the next step continues from), so a resumed direct run
continues bit for bit. A resumed ``multisync``/``ray`` run restores every worker's env state;
its workers' first policy step sees the observation of the worker's start-up reset (the carrier
lives inside the worker, which torchrl does not checkpoint), and the workers' action-sampling
RNG restarts from their seeds.

Example (a direct collector over 4 batched Hoppers; the batch is ``[num_envs, steps]``):
    >>> import torch
    >>> from tensordict.nn import TensorDictModule
    >>> from envs import BatchedGymAgent
    >>> from torchrl_cmdp.training.collect import make_collector
    >>> def hoppers(num_envs: int, seed: int):  # picklable: the workers of multisync/ray call it
    ...     return BatchedGymAgent("Hopper", num_envs, seed=seed)
    >>> policy = TensorDictModule(torch.nn.Linear(11, 3), ["observation"], ["action"])
    >>> col = make_collector(hoppers, policy, num_envs=4, steps=10, seed=0)
    >>> col.next().batch_size
    torch.Size([4, 10])
    >>> col.shutdown()
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
from collections.abc import Callable, Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, Transform, TransformedEnv

from torchrl_cmdp.training.checkpoint import state_from_tensor, state_to_tensor

__all__ = [
    "COLLECTORS",
    "BaseEnvState",
    "CollectorConfig",
    "CollectorWorkerError",
    "PolicyCollector",
    "exit_on_worker_failure",
    "make_collector",
]

COLLECTORS = ("direct", "multisync", "ray")
#: seeds of worker w's env and action sampler: seed + w * WORKER_SEED_STRIDE
WORKER_SEED_STRIDE = 1_000_003


@dataclasses.dataclass
class CollectorConfig:
    """How a recipe collects experience (flags ``--collector``, ``--collector-workers``,
    ``--ray-address``)."""

    collector: str = "direct"
    """``direct``: torchrl's Collector over one batched env in this process; ``multisync``:
    ``collector_workers`` processes, each with a batched env of num_envs / W copies (torchrl's
    process backend, synchronous); ``ray``: ``collector_workers`` RayCollector workers (needs
    ``pip install -e .[distributed]``)."""
    collector_workers: int = 1
    """W, the number of collector workers (``direct``: must be 1); num_envs must divide by it."""
    ray_address: str | None = None
    """``ray`` only: the cluster to join (``auto``: the cluster this machine belongs to, as
    ``ray start`` made it; an ``ip:port``); None starts a local Ray with W CPUs for the run."""

    def validate(
        self, num_envs: int | None = None, owner: str = "CollectorConfig"
    ) -> CollectorConfig:
        """Refuses a value outside its range with a ``ValueError`` naming the field (as
        ``owner.field``: the recipe config holding this one)."""
        if self.collector not in COLLECTORS:
            raise ValueError(
                f"{owner}.collector: must be one of {COLLECTORS}, got {self.collector!r}"
            )
        W = self.collector_workers
        if not isinstance(W, int) or isinstance(W, bool) or W < 1:
            raise ValueError(f"{owner}.collector_workers: must be an integer ≥ 1, got {W!r}")
        if self.collector == "direct" and W != 1:
            raise ValueError(
                f"{owner}.collector_workers: must be 1 with collector 'direct' (one process), "
                f"got {W}; use --collector multisync or ray for several workers"
            )
        if num_envs is not None and num_envs % W:
            raise ValueError(
                f"{owner}.collector_workers: num_envs = {num_envs} must divide by it, got {W}"
            )
        if self.ray_address is not None and self.collector != "ray":
            raise ValueError(
                f"{owner}.ray_address: only for collector 'ray', got {self.ray_address!r} "
                f"with collector {self.collector!r}"
            )
        return self


class BaseEnvState(Transform):
    """Carries the base env's own ``state_dict()`` through a transformed env's ``state_dict``.

    torchrl's collectors checkpoint a :class:`~torchrl.envs.TransformedEnv` by its transforms'
    state only, so a simulator's state (curriculum, randomisation, RNG, physics) would stay
    behind in a worker process. Appended last, this transform puts the base env's state under
    its own key and restores it on ``load_state_dict``. A no-op on data.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from envs import BatchedGymAgent
        >>> env = TransformedEnv(BatchedGymAgent("Hopper", 2, seed=0), BaseEnvState())
        >>> list(env.transform.state_dict())
        ['base_env_state']
    """

    KEY = "base_env_state"

    def __init__(self) -> None:
        super().__init__(in_keys=[], out_keys=[])

    def _base(self) -> EnvBase:
        parent = self.parent
        if parent is None:
            raise RuntimeError("BaseEnvState: not inside a TransformedEnv")
        return parent.base_env

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return tensordict_reset

    def state_dict(self, *args, destination=None, prefix: str = "", keep_vars: bool = False):
        destination = {} if destination is None else destination
        base = self._base()
        if type(base).state_dict is EnvBase.state_dict:  # an env without a state of its own
            return destination
        # one tensor: torchrl's workers send state dicts as tensordicts
        destination[prefix + self.KEY] = state_to_tensor(base.state_dict())
        return destination

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs) -> None:  # fmt: skip
        key = prefix + self.KEY
        if key in state_dict:
            self._base().load_state_dict(state_from_tensor(state_dict[key]))
        elif strict and type(self._base()).state_dict is not EnvBase.state_dict:
            missing_keys.append(key)


class CollectorWorkerError(RuntimeError):
    """A collector's worker died or failed (the message names the mode and torchrl's or Ray's
    reason); the recipes exit on it with the command that resumes from the last checkpoint."""


@contextlib.contextmanager
def exit_on_worker_failure(resume_command: str):
    """A recipe's guard around :meth:`PolicyCollector.next`: a dead worker ends the run with one
    line naming the command that resumes it (the last checkpoint is intact)."""
    try:
        yield
    except CollectorWorkerError as err:
        raise SystemExit(f"error: {err}; resume: {resume_command}") from None


def _worker_failures() -> tuple[type[BaseException], ...]:
    failures: list[type[BaseException]] = [RuntimeError, EOFError, OSError]
    try:
        from ray.exceptions import RayError

        failures.append(RayError)
    except ImportError:
        pass
    return tuple(failures)


class PolicyCollector:
    """One of torchrl's collectors behind the three calls a recipe makes: :meth:`next` (a batch
    ``[num_envs, steps]``), :meth:`sync_weights` (after each update) and :meth:`state_dict` /
    :meth:`load_state_dict` (checkpoints). Build it with :func:`make_collector`.

    ``collector`` is the torchrl object itself, for anything else.
    """

    def __init__(self, collector, config: CollectorConfig, num_envs: int, steps: int) -> None:
        self.collector = collector
        self.config = config
        self.num_envs, self.steps = num_envs, steps
        self._iterator = iter(collector)

    @property
    def mode(self) -> str:
        return self.config.collector

    def next(self) -> TensorDictBase:
        """The next batch, ``[num_envs, steps]`` (worker w's envs are rows w·n … (w+1)·n − 1)."""
        if self.mode == "direct":
            batch = next(self._iterator)
        else:
            try:
                batch = next(self._iterator)
            except _worker_failures() as err:  # torchrl: "At least one process failed"; Ray
                first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
                raise CollectorWorkerError(
                    f"{self.mode} collector: a worker failed ({first})"
                ) from err
        W = self.config.collector_workers
        if tuple(batch.batch_size) == (W, self.num_envs // W, self.steps):  # ray stacks them
            batch = batch.reshape(self.num_envs, self.steps)
        if tuple(batch.batch_size) != (self.num_envs, self.steps):
            raise RuntimeError(
                f"{self.mode} collector gave a batch of shape {tuple(batch.batch_size)}, "
                f"expected (num_envs, steps) = {(self.num_envs, self.steps)}"
            )
        return batch

    def worker_pids(self) -> list[int]:
        """The process id of each worker (``direct``: this process's)."""
        if self.mode == "direct":
            return [os.getpid()]
        if self.mode == "multisync":
            return [p.pid for p in self.collector.procs]
        import ray

        calls = [
            c.__ray_call__.remote(lambda actor: os.getpid())
            for c in self.collector.remote_collectors
        ]
        return list(ray.get(calls))

    def sync_weights(self) -> None:
        """Sends the learner's policy (parameters and buffers) to every worker."""
        if self.mode != "direct":
            self.collector.update_policy_weights_()

    @property
    def carrier(self) -> TensorDictBase | None:
        """``direct`` only: the tensordict the next step continues from (None otherwise)."""
        return self.collector._carrier if self.mode == "direct" else None

    def state_dict(self) -> dict[str, Any]:
        """Every worker's env state (+ the carrier for ``direct``), for a checkpoint."""
        state = self.collector.state_dict()
        if self.mode == "direct":
            envs = [state["env_state_dict"]]
        elif self.mode == "multisync":
            envs = [
                state[f"worker{w}"]["env_state_dict"] for w in range(self.config.collector_workers)
            ]
        else:
            envs = [s["env_state_dict"] for s in state]
        return {"mode": self.mode, "workers": len(envs), "envs": envs, "carrier": self.carrier}

    @staticmethod
    def env_states(state: dict[str, Any]) -> list[Any]:
        """The base envs' own states (one per worker) inside a :meth:`state_dict` output."""
        out = []
        for env_state in state["envs"]:
            blob = next((v for k, v in env_state.items() if k.endswith(BaseEnvState.KEY)), None)
            out.append(None if blob is None else state_from_tensor(blob))
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s output (same mode and number of workers)."""
        if (state.get("mode"), state.get("workers")) != (self.mode, self.config.collector_workers):
            raise ValueError(
                f"collector state is for collector={state.get('mode')!r} with "
                f"{state.get('workers')} workers, this run has collector={self.mode!r} with "
                f"{self.config.collector_workers}: resume with the run's own --collector flags"
            )
        envs = state["envs"]
        if self.mode == "direct":
            self.collector.env.transform.load_state_dict(envs[0])
            self.collector._carrier = state["carrier"]
            return
        current = self.collector.state_dict()  # the workers' other entries (frame counts) stay
        workers = (
            [current[f"worker{w}"] for w in range(len(envs))]
            if self.mode == "multisync"
            else current
        )
        for worker, env_state in zip(workers, envs):
            worker["env_state_dict"] = env_state
        self.collector.load_state_dict(current)

    def restore(self, checkpoint: Mapping[str, Any]) -> None:
        """Restores the collection state of a run's checkpoint: its ``"collector"`` entry
        (:meth:`state_dict`), or the ``"env"`` + ``"carrier"`` entries that checkpoints written
        before the collectors hold (one env in this process: ``direct`` only)."""
        if "collector" in checkpoint:
            self.load_state_dict(checkpoint["collector"])
            return
        if "env" not in checkpoint or "carrier" not in checkpoint:
            raise KeyError(
                "collector: the checkpoint has no 'collector' entry (nor the 'env' and 'carrier' "
                f"of a run from before the collectors); it has {sorted(checkpoint)}"
            )
        if self.mode != "direct" or self.config.collector_workers != 1:
            raise ValueError(
                "collector: this checkpoint is from before the collectors (one env in the "
                f"learner's process); resume it with --collector direct, not {self.mode!r} with "
                f"{self.config.collector_workers} workers"
            )
        self.collector.env.base_env.load_state_dict(checkpoint["env"])
        self.collector._carrier = checkpoint["carrier"]

    def shutdown(self) -> None:
        self.collector.shutdown()


def _one_torch_thread() -> None:
    # MuJoCo's rollout threads own the cores while the env steps
    torch.set_num_threads(1)


class _WorkerEnv:
    """Worker w's env factory: seeds the worker's torch RNG (its action noise), then builds a
    batched env of ``num_envs`` copies with its own seed and :class:`BaseEnvState` appended."""

    def __init__(self, make_env: Callable[[int, int], EnvBase], num_envs: int, seed: int,
                 seed_torch: bool) -> None:  # fmt: skip
        self.make_env, self.num_envs, self.seed, self.seed_torch = (
            make_env,
            num_envs,
            seed,
            seed_torch,
        )

    def __call__(self) -> TransformedEnv:
        if self.seed_torch:  # in a worker process
            torch.manual_seed(self.seed)
            # Ctrl-C reaches the whole process group: the learner finishes its iteration,
            # checkpoints and shuts the workers down, which must still be there to answer
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        env = self.make_env(self.num_envs, self.seed)
        if not isinstance(env, TransformedEnv):
            env = TransformedEnv(env)
        env.append_transform(BaseEnvState())
        return env


def _atomic_weights() -> dict[str, Any]:
    # workers keep their own copy, replaced only by sync_weights(): never a half-updated policy
    from torchrl.weight_update import SharedMemWeightSyncScheme

    return {"policy": SharedMemWeightSyncScheme(atomic=True)}


def _ray_init_config(config: CollectorConfig) -> dict[str, Any]:
    if config.ray_address is not None:
        return {"address": config.ray_address}
    return {"num_cpus": config.collector_workers, "include_dashboard": False}


def make_collector(
    make_env: Callable[[int, int], EnvBase],
    policy: Callable[[TensorDictBase], TensorDictBase],
    *,
    num_envs: int,
    steps: int,
    seed: int,
    config: CollectorConfig | None = None,
    policy_factory: Callable[[], Callable] | None = None,
    exploration_type=None,
) -> PolicyCollector:
    """A collector yielding ``[num_envs, steps]`` batches of ``policy`` in ``make_env``'s envs.

    Args:
        make_env: ``make_env(num_envs, seed) -> EnvBase``, a batched env of ``num_envs`` copies.
            Picklable (a module-level function or a :func:`functools.partial` of one) for
            ``multisync`` and ``ray``, which call it inside each worker with
            ``num_envs / W`` copies and seed ``seed + w · WORKER_SEED_STRIDE``.
        policy: the learner's policy module (``direct`` steps it in place; the others copy it
            to each worker and :meth:`PolicyCollector.sync_weights` refreshes the copies).
        num_envs, steps: the batch is ``[num_envs, steps]``.
        seed: worker 0's env seed (``direct``: the env's seed, as a hand-built env would have).
        config: the mode and workers (default: ``direct``).
        policy_factory: builds the policy inside each worker instead of pickling ``policy``.
        exploration_type: torchrl's exploration type while collecting (default: random).

    Raises:
        ValueError: ``num_envs`` does not divide by the number of workers.
        ImportError: ``ray`` without Ray installed (the message says what to install).
    """
    config = (config or CollectorConfig()).validate(num_envs)
    W = config.collector_workers
    n = num_envs // W
    common: dict[str, Any] = {
        "frames_per_batch": num_envs * steps,
        "total_frames": -1,
        "split_trajs": False,
        "trust_policy": True,
        "pre_collect_hook": _one_torch_thread,
    }
    if exploration_type is not None:
        common["exploration_type"] = exploration_type
    if policy_factory is not None:
        policy_kw = {"policy_factory": policy_factory}
    else:
        policy_kw = {"policy": policy}
    if config.collector == "direct":
        # the learner's own torch RNG samples the actions, as the hand loop did
        env = _WorkerEnv(make_env, n, seed, seed_torch=False)()
        # return_same_td=False: each batch is a copy, so the keys a recipe writes into it
        # (advantages, targets) never carry over into the next one
        col = Collector(env, **policy_kw, return_same_td=False, track_traj_ids=False,
                        auto_register_policy_transforms=False, **common)  # fmt: skip
        return PolicyCollector(col, config, num_envs, steps)
    factories = [
        _WorkerEnv(make_env, n, seed + w * WORKER_SEED_STRIDE, seed_torch=True) for w in range(W)
    ]
    if config.collector == "multisync":
        col = Collector(factories, **policy_kw, backend="process", sync=True, num_collectors=W,
                        backend_options={"cat_results": 0, "weight_sync_schemes": _atomic_weights()}, auto_register_policy_transforms=False,
                        **common)  # fmt: skip
        return PolicyCollector(col, config, num_envs, steps)
    try:
        import ray  # noqa: F401
    except ImportError as err:
        raise ImportError("collector 'ray' needs Ray: pip install -e '.[distributed]'") from err
    frames = common.pop("frames_per_batch")
    common.pop("total_frames")
    col = Collector(
        factories,
        **policy_kw,
        backend="ray",
        sync=True,
        num_collectors=W,
        frames_per_batch=frames,
        # RayCollector's iterator stops at once on torchrl's "endless" -1: a bound never reached
        total_frames=2**62,
        backend_options={
            "ray_init_config": _ray_init_config(config),
            # a CPU worker: RayCollector's default asks for a fraction of a GPU
            "remote_configs": {"num_cpus": 1, "num_gpus": 0},
            "collector_kwargs": {"track_traj_ids": False, "auto_register_policy_transforms": False},
        },
        **common,
    )
    return PolicyCollector(col, config, num_envs, steps)
