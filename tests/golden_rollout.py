"""A fixed-seed, fixed-action rollout of the TorchRL env (with partial resets), reduced to what a
refactor must not change: the bytes of every observation, reward, signal, cost and done flag.

``python tests/golden_rollout.py`` records ``tests/data/golden_rollouts.json`` (run it only when a
behaviour change is intended, and say so in the commit); ``tests/test_golden_rollout.py`` compares.
Per setting it stores a SHA-256 of all the step outputs' bytes (a bit-identity check, valid for the
numpy / MuJoCo versions recorded with it) and, per output key, the float64 sum and sum of squares
over the rollout (compared with a tolerance on any versions).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import torch
from torchrl.envs import TransformedEnv

import envs

PATH = Path(__file__).parent / "data" / "golden_rollouts.json"
STEPS, NUM_ENVS = 200, 8

#: name → LocomotionConfig overrides: the default flat task, and rough ground with the terrain
#: curriculum, every domain randomisation and control latency on.
SETTINGS: dict[str, dict] = {
    "flat_default": {},
    "mixed_terrain_dr": {
        "terrain": "mixed",
        "terrain_curriculum": "curriculum",
        "randomization": envs.DomainRandomization.paper(),
    },
}


def rollout_digest(name: str) -> dict:
    cfg = envs.LocomotionConfig(num_envs=NUM_ENVS, seed=7, **SETTINGS[name])
    base = envs.LeggedLocomotion(cfg)
    env = TransformedEnv(base, envs.paper_cost_transform(base))
    base.core.stagger_episodes()  # time limits fall inside the rollout: resets of both kinds
    gen = torch.Generator().manual_seed(11)
    td = env.reset()
    h = hashlib.sha256()
    sums: dict[str, list[float]] = {}
    resets = 0
    for _ in range(STEPS):
        # large actions: the robots fall too (terminations), not only time out
        td["action"] = 1.5 * torch.randn(NUM_ENVS, base.core.nj, generator=gen)
        step_td, td = env.step_and_maybe_reset(td)
        resets += int(step_td["next", "done"].sum())
        flat = step_td.exclude("action").flatten_keys("/")
        for key in sorted(flat.keys()):
            v = flat[key].detach().cpu().numpy()
            h.update(key.encode())
            h.update(np.ascontiguousarray(v).tobytes())
            v64 = v.astype(np.float64)
            s = sums.setdefault(key, [0.0, 0.0])
            s[0] += float(v64.sum())
            s[1] += float((v64**2).sum())
    return {
        "sha256": h.hexdigest(),
        "resets": resets,
        "sums": sums,
        "versions": {"numpy": np.__version__, "mujoco": mujoco.__version__},
    }


def main() -> None:
    PATH.parent.mkdir(exist_ok=True)
    out = {name: rollout_digest(name) for name in SETTINGS}
    PATH.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    for name, d in out.items():
        print(f"{name}: {d['sha256']} ({d['resets']} resets, {len(d['sums'])} keys)")


if __name__ == "__main__":
    sys.exit(main())
