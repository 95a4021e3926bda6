"""What rough ground costs MuJoCo per representation: contacts per step and µs per ``mj_step``.

The terrain issue's first question (measure each option before one becomes the default): the
stage-9 tile of every terrain type as

* ``hfield``       today's 5 cm height field, every robot geom colliding with it;
* ``hfield, closest`` the same field with one foot contact per touching face, edge or vertex at
  the exact closest points (``envs.terrain.sphere_contact``, ``hfield_contacts="closest"``, the
  env's default) instead of MuJoCo's one per prism;
* ``hfield, feet`` the same field colliding with the feet only (MuJoCo Playground's Go1): the
  floor of what body proxies can reach — it no longer sees body–ground contact at all;
* ``hfield 10 cm`` the smooth type (hills) on a 10 cm grid (half the nodes per axis);
* ``boxes``        the stepped types built from box geoms (``envs.terrain.boxes``, what
  ``terrain_ground="boxes"`` does: the boxes within the window the env keeps around the robot;
  risers vertical, where the 5 cm field ramps over one cell);

beside the flat plane. Protocol as ``benchmarks/env_throughput.py``'s physics breakdown: Go1
spawned at the tile's centre in its home pose, PD targets = nominal + N(0, 0.3²) action noise
per control step, 8 tiles (seeds) × 400 physics steps each, one thread, MuJoCo's own timers.
Writes ``ground_representation.{csv,md,png}``.

    python benchmarks/ground_representation.py
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import save_plot, subplots, write_csv, write_markdown  # noqa: E402

from envs import LocomotionConfig, get_robot  # noqa: E402
from envs.physics import foot_reach  # noqa: E402
from envs.robots import FLOOR_GEOM, build_mjcf, home_qpos  # noqa: E402
from envs.terrain import sphere_contact  # noqa: E402
from envs.terrain.boxes import tile_boxes  # noqa: E402
from envs.terrain.generators import TERRAINS, generate, grid_shape  # noqa: E402
from envs.terrain.heightfield import HeightField, add_hfield  # noqa: E402
from envs.terrain.tiles import STEPPED, TerrainTiles  # noqa: E402

TILE = 8.0  # m, as envs.terrain.tiles.TerrainTiles.SIZE
GROUNDS = ["plane", "hfield", "hfield, closest", "hfield, feet", "boxes", "hfield 10 cm",
           "hfield 10 cm, closest"]  # fmt: skip


def add_boxes(
    spec: mujoco.MjSpec, h: np.ndarray, res: float, friction: float, window: float
) -> int:
    """The map as boxes (``envs.terrain.boxes.tile_boxes``, compiled in), those within
    ``window`` m (per axis) of the tile's centre as the env keeps around its robot; returns
    their count."""
    boxes = tile_boxes(h, res, -(np.asarray(h.shape) - 1) * res / 2)
    lo, hi = boxes[:, :2] - boxes[:, 3:5], boxes[:, :2] + boxes[:, 3:5]
    boxes = boxes[((hi >= -window) & (lo <= window)).all(1)]
    for k, b in enumerate(boxes):
        spec.worldbody.add_geom(name=FLOOR_GEOM if k == 0 else f"ground_box{k}",
                                type=mujoco.mjtGeom.mjGEOM_BOX, pos=b[:3], size=b[3:],
                                friction=[friction, 0.005, 0.0001])  # fmt: skip
    return len(boxes)


def build(ground: str, terrain: str, seed: int, cfg: LocomotionConfig):
    """``(model, ground height at the spawn point, ground geom ids, boxes)`` of one scene."""
    robot = get_robot(cfg.robot)
    spec = build_mjcf(robot, timestep=cfg.sim_dt, floor=ground == "plane", **cfg.solver)
    res = 0.10 if ground.startswith("hfield 10 cm") else cfg.terrain_resolution
    h = generate(terrain, 9, shape=grid_shape((TILE, TILE), res), resolution=res,
                 rng=np.random.default_rng(seed)) if ground != "plane" else None  # fmt: skip
    boxes = 0
    if ground.startswith("hfield"):
        field = HeightField(h, res, -(np.asarray(h.shape) - 1) * res / 2)
        pad = 0.25 * max(float(np.ptp(h)), 0.1)
        add_hfield(spec, field, name=FLOOR_GEOM, friction=cfg.ground_friction,
                   z_range=(float(h.min()) - pad, float(h.max()) + pad))  # fmt: skip
    elif ground == "boxes":
        # the env's window for this robot (envs.terrain.tiles.TerrainTiles.window_half)
        window = TerrainTiles.RECENTRE + foot_reach(robot, replace(cfg, terrain_ground="boxes"))
        boxes = add_boxes(spec, h, res, cfg.ground_friction, window + TerrainTiles.STRIDE)
    if ground == "hfield, feet":  # ground in collision group 2 only; the feet join it
        feet = set(robot.foot_geom_names)
        for g in spec.geoms:
            if g.name == FLOOR_GEOM:
                g.contype, g.conaffinity = 2, 2
            elif g.name in feet:
                g.contype, g.conaffinity = g.contype | 2, g.conaffinity | 2
    m = spec.compile()
    ground_ids = {i for i in range(m.ngeom) if m.geom_bodyid[i] == 0}
    z0 = 0.0 if h is None else float(h[h.shape[0] // 2, h.shape[1] // 2])
    return m, z0, ground_ids, boxes, set(robot.foot_geom_names)


def measure(ground: str, terrain: str, seeds: int, steps: int) -> dict:
    cfg = LocomotionConfig().validate()
    (sphere_contact.install if "closest" in ground else sphere_contact.uninstall)()
    con_feet, con_body, t_step, t_coll, t_con, boxes = [], [], [], [], [], []
    for seed in range(seeds):
        m, z0, ground_ids, nbox, feet = build(ground, terrain, seed, cfg)
        boxes.append(nbox)
        foot_ids = {m.geom(n).id for n in feet}
        d = mujoco.MjData(m)
        d.qpos[:] = home_qpos(m)
        d.qpos[2] += z0
        mujoco.mj_forward(m, d)
        act = [m.actuator(i).trnid[0] for i in range(m.nu)]
        q_nom = d.qpos[[m.jnt_qposadr[j] for j in act]].copy()
        rng = np.random.default_rng(seed)
        for k in range(steps):
            if k % cfg.decimation == 0:
                d.ctrl[:] = q_nom + cfg.action_scale * rng.normal(0.0, 0.3, m.nu)
            mujoco.mj_step(m, d)
            g = np.array([[c.geom1, c.geom2] for c in d.contact[: d.ncon]]).reshape(-1, 2)
            on_ground = np.isin(g, list(ground_ids)).any(1)
            robot_geom = np.where(np.isin(g[:, 0], list(ground_ids)), g[:, 1], g[:, 0])
            is_foot = np.isin(robot_geom, list(foot_ids))
            con_feet.append(int((on_ground & is_foot).sum()))
            con_body.append(int(d.ncon - (on_ground & is_foot).sum()))
        T = mujoco.mjtTimer

        def us(timer, d=d) -> float:
            return 1e6 * d.timer[timer].duration / max(d.timer[timer].number, 1)

        t_step.append(us(T.mjTIMER_STEP))
        t_coll.append(us(T.mjTIMER_POS_COLLISION))
        t_con.append(us(T.mjTIMER_CONSTRAINT))
    return {
        "terrain": terrain, "ground": ground,
        "contacts_per_step": float(np.mean(con_feet) + np.mean(con_body)),
        "foot_ground_contacts": float(np.mean(con_feet)),
        "other_contacts": float(np.mean(con_body)),
        "mj_step_us": float(np.median(t_step)), "collision_us": float(np.median(t_coll)),
        "constraint_us": float(np.median(t_con)), "ground_geoms": float(np.mean(boxes)) or 1.0,
    }  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=8, help="tiles per (terrain, ground)")
    p.add_argument("--steps", type=int, default=400, help="physics steps per tile")
    args = p.parse_args()
    cases = [("flat", "plane")]
    for terrain in sorted(TERRAINS):
        cases += [(terrain, "hfield"), (terrain, "hfield, closest"), (terrain, "hfield, feet")]
        cases += [(terrain, "boxes")] if terrain in STEPPED else [
            (terrain, "hfield 10 cm"), (terrain, "hfield 10 cm, closest")]  # fmt: skip
    rows = []
    for terrain, ground in cases:
        # the plane right before each case: the cores' speed drifts over a run, so each ratio
        # compares two measurements taken seconds apart
        plane = measure("plane", "flat", args.seeds, args.steps)["mj_step_us"]
        r = {**measure(ground, terrain, args.seeds, args.steps), "plane_us_before": plane}
        rows.append(r)
        print(f"{terrain:16s} {ground:13s} contacts {r['contacts_per_step']:6.2f} "
              f"mj_step {r['mj_step_us']:6.1f} µs", flush=True)  # fmt: skip
    for r in rows:
        r["mj_step_vs_flat"] = r["mj_step_us"] / r["plane_us_before"]
        r["flat_rate_ratio"] = r["plane_us_before"] / r["mj_step_us"]
    write_csv(rows, "ground_representation")
    notes = (
        "Stage 9 of each type (8 tiles × 400 physics steps, Go1 at home pose + N(0, 0.3²) action "
        "noise, one thread; medians of MuJoCo's timers over tiles). `flat_rate_ratio` = plane "
        "µs (measured right before the case: `plane_us_before`) / this µs: the raw physics rate relative to the flat plane (the issue's goal for the "
        "raw rollout: ≥ 0.7). `hfield, feet` sees no body–ground contact (a lower bound for "
        "body proxies, not a usable ground); `boxes` have vertical risers where the field ramps "
        "over one 5 cm cell; `closest` rows collide the feet with the same field by "
        "envs.terrain.sphere_contact (one contact per touching face, edge or vertex)."
    )
    write_markdown(rows, "ground_representation", "Rough ground per representation: contacts and "
                   "mj_step time", notes=notes)  # fmt: skip
    fig, ax = subplots(figsize=(9, 4))
    labels = [f"{r['terrain']}\n{r['ground']}" for r in rows]
    ax.bar(
        range(len(rows)),
        [r["flat_rate_ratio"] for r in rows],
        color=[f"C{GROUNDS.index(r['ground'])}" for r in rows],
    )
    ax.axhline(0.7, color="k", ls="--", lw=1)
    ax.set_xticks(range(len(rows)), labels, rotation=90, fontsize=7)
    ax.set_ylabel("raw physics rate / flat plane")
    save_plot(fig, "ground_representation")


if __name__ == "__main__":
    main()
