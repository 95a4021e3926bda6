"""Pictures of the five terrain types at stage 1, a middle stage and the last stage.

Writes ``terrain_types.png`` (a grid of height maps, one row per type, one column per stage,
each with its own colour scale), plus ``terrain_types.csv`` / ``terrain_types.md`` (the
parameters and measured min/max of each pictured map) into ``benchmarks/results/``.

    python benchmarks/terrain_pictures.py              # ≈ 3 s
    python benchmarks/terrain_pictures.py --n-stages 5 --seed 1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import save_plot, subplots, write_csv, write_markdown  # noqa: E402

from envs.terrain import (  # noqa: E402
    DEFAULT_RESOLUTION,
    DEFAULT_SHAPE,
    TERRAINS,
    HeightField,
    generate,
    stage_params,
)

NAME = "terrain_types"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-stages", type=int, default=10, help="stages per type")
    parser.add_argument("--seed", type=int, default=0, help="generator seed")
    args = parser.parse_args()

    n = args.n_stages
    stages = sorted({1, n // 2, n - 1})
    rng = np.random.default_rng(args.seed)
    extent_m = (np.asarray(DEFAULT_SHAPE) - 1) * DEFAULT_RESOLUTION
    fig, axes = subplots(
        len(TERRAINS), len(stages), figsize=(3.2 * len(stages), 2.9 * len(TERRAINS)), squeeze=False
    )
    rows = []
    for r, (name, kind) in enumerate(TERRAINS.items()):
        for c, stage in enumerate(stages):
            p = stage_params(name, stage, n)
            h = generate(name, stage, n, rng=rng)
            field = HeightField(h, DEFAULT_RESOLUTION)
            ax = axes[r, c]
            # x-major map → transpose so x runs left→right and y bottom→top
            im = ax.imshow(
                h.T, origin="lower", extent=(0, extent_m[0], 0, extent_m[1]), cmap="terrain"
            )
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="height (m)")
            label = ", ".join(f"{k}={v:.3g}" for k, v in zip(kind.params, p))
            ax.set_title(f"{name}  stage {stage}/{n - 1}\n{label}", fontsize=8)
            ax.set_xlabel("x (m)", fontsize=7)
            ax.set_ylabel("y (m)", fontsize=7)
            ax.tick_params(labelsize=6)
            rows.append(
                {
                    "type": name,
                    "stage": stage,
                    "param 1": kind.params[0],
                    "value 1": p[0],
                    "param 2": kind.params[1],
                    "value 2": p[1],
                    "min (m)": float(h.min()),
                    "max (m)": float(h.max()),
                    "centre height (m)": float(field.height(field.center)),
                }
            )
    fig.tight_layout()
    save_plot(fig, NAME)
    write_csv(rows, NAME)
    write_markdown(
        rows,
        NAME,
        "Terrain types at stage 1, middle and last",
        notes=(
            f"{n} stages; maps of {DEFAULT_SHAPE[0]}×{DEFAULT_SHAPE[1]} nodes at "
            f"{DEFAULT_RESOLUTION} m; seed {args.seed}. Picture: `{NAME}.png`."
        ),
    )


if __name__ == "__main__":
    main()
