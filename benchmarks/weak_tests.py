"""Issue 27's named weak tests, each run against the bug it is named for: every mutation is
applied alone to a scratch copy of the tree, then the test named for it must fail. Writes
benchmarks/results/mutation/weak_tests.md. Usage: python benchmarks/weak_tests.py
"""

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SRC = Path(__file__).resolve().parents[1]
CASES = [
    (
        "envs/physics.py",
        "self.models = models if models is not None else [self.model] * self.N",
        "self.models = [self.model] * self.N",
        "tests/test_randomization.py::test_the_simulation_steps_each_env_with_its_own_model",
        "every env steps the nominal MjModel (randomisation never reaches the physics)",
    ),
    (
        "torchrl_cmdp/transforms/terms.py",
        "diff = a != b",
        "diff = a == b",
        "tests/test_locomotion.py::test_gait_cost_follows_swing_iff_sin_phase_negative",
        "MismatchFraction's comparison inverted",
    ),
    (
        "torchrl_cmdp/training/checkpoint.py",
        "versions[name] = metadata.version(name)",
        'versions[name] = "0.0"',
        "tests/test_checkpoint.py::test_run_metadata_names_versions_and_commit",
        "run metadata records a wrong version",
    ),
    (
        "envs/evaluation.py",
        'zip(("vx", "vy", "wz"), part)',
        'zip(("vy", "vx", "wz"), part)',
        "tests/test_evaluation.py::test_tracking_error_parts_tell_the_three_axes_apart",
        "tracking-error parts with v_x and v_y swapped",
    ),
    (
        "envs/physics.py",
        "return self.tiles.height(xy, rows)",
        "return self.tiles.height(xy, rows) + 0.003",
        "tests/test_terrain_env.py::test_terrain_height_equals_mujoco_ray_under_each_env",
        "terrain height biased by 3 mm",
    ),
    (
        "recipes/ipo_teacher.py",
        'print(f"resumed {run.path} at iteration {it} ({steps} env steps, {elapsed / 60:.1f} min)")',
        'print(f"resumed {run.path} at iteration {it} ({steps} env steps, {elapsed / 60:.1f} min)")'
        "; it, steps, elapsed = 0, 0, 0.0",
        "tests/test_recipe_teacher.py::test_sigkill_then_resume_equals_the_uninterrupted_run",
        "a resume that says it continues but silently restarts from iteration 0",
    ),
    (
        "envs/_task_numpy.py",
        "tau = np.clip(tau_demand, -core.torque_limits, core.torque_limits)",
        "tau = tau_demand",
        "tests/test_evaluation.py::test_torque_reward_equals_mujocos_own_actuator_forces",
        "torque term (and torque_sq) from the unclipped PD demand, not the torque the robot gets",
    ),
    # the height field's closest-point contacts (numba, so mutmut cannot reach them)
    (
        "envs/terrain/sphere_contact.py",
        "if _dot(g, g) > eps * eps or j < k:",
        "if False:",
        "tests/test_sphere_contact.py::test_on_a_planar_patch_the_one_contact_is_the_planes",
        "sphere contacts: every edge and vertex point reported, local minimum or not",
    ),
    (
        "envs/terrain/sphere_contact.py",
        "b = (x0 + dx, y0, data[r * ncol + cc + 1] * sz)",
        "b = (x0, y0 + dy, data[(r + 1) * ncol + cc] * sz)",
        "tests/test_sphere_contact.py::test_the_nearest_contact_is_mujocos_nearest_on_rough_ground",
        "sphere contacts: one triangle of each cell replaced by the other (wrong triangulation)",
    ),
    (
        "envs/terrain/sphere_contact.py",
        "out[k, 1 + i] = q[i] + gap[i] * inv * (0.5 * dist)",
        "out[k, 1 + i] = q[i]",
        "tests/test_sphere_contact.py::test_on_a_planar_patch_the_one_contact_is_the_planes",
        "sphere contacts: contact point on the surface, not midway between the surfaces",
    ),
    (
        "envs/terrain/sphere_contact.py",
        "p = (R[0] * x + R[3] * y + R[6] * z, R[1] * x + R[4] * y + R[7] * z,",
        "p = (R[0] * x + R[1] * y + R[2] * z, R[3] * x + R[4] * y + R[5] * z,",
        "tests/test_sphere_contact.py::test_on_a_planar_patch_the_one_contact_is_the_planes",
        "sphere contacts: the sphere taken into the field's frame by R instead of Rᵀ",
    ),
    (
        "envs/terrain/sphere_contact.py",
        "if p[2] <= under:",
        "if p[2] <= under - 1.0:",
        "tests/test_sphere_contact.py::test_deep_penetration_and_the_field_edge_are_mujocos",
        "sphere contacts: a centre below the surface answered by the closest-point search",
    ),
    (
        "envs/terrain/sphere_contact.py",
        "bottom = c[2] - half[2]",
        "bottom = c[2]",
        "tests/test_sphere_contact.py::test_other_geoms_get_exactly_mujocos_contacts_and_skip_its_search_above_the_ground",
        "height-field guard: a geom's centre taken for its lowest point (contacts dropped)",
    ),
]
rows = []
for path, old, new, test, what in CASES:
    dst = Path(tempfile.gettempdir()) / "weak_tests"
    shutil.rmtree(dst, ignore_errors=True)
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=SRC, capture_output=True, text=True
    ).stdout.split()
    for f in files:
        if f.startswith("benchmarks/results/"):
            continue
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        if (SRC / f).is_file():
            shutil.copy2(SRC / f, dst / f)
    text = (dst / path).read_text()
    assert text.count(old) == 1, (path, old)
    (dst / path).write_text(text.replace(old, new))
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test],
        cwd=dst,
        capture_output=True,
        text=True,
    )
    res = "fails" if r.returncode == 1 else f"rc={r.returncode}"
    rows.append(f"| {what} | `{path}`: `{old}` → `{new}` | `{test.split('::')[1]}` | {res} |")
    print(rows[-1], flush=True)
out = [
    "# Issue 27's weak tests against their bugs",
    "",
    "Command: `python benchmarks/weak_tests.py` (each mutation applied alone to a scratch copy, then the named test).",
    "",
    "| bug | mutation | test | result |",
    "|---|---|---|---|",
    *rows,
]
(SRC / "benchmarks" / "results" / "mutation" / "weak_tests.md").write_text("\n".join(out) + "\n")
