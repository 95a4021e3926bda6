"""The layering of ARCHITECTURE.md, read from the source: torchrl_cmdp → envs → legged → recipes /
benchmarks, each importing only the layers before it, and no recipe importing another."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: package → the project packages it must not import
FORBIDDEN = {
    "torchrl_cmdp": {"envs", "legged", "recipes"},
    "envs": {"legged", "recipes"},
    "legged": {"recipes"},
}
RECIPES = {p.stem for p in (ROOT / "recipes").glob("*.py")}


def imported_modules(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports (at any depth of its code)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_the_scanner_sees_nested_and_from_imports(tmp_path):
    # the check below is only as good as this reading of a file's imports
    f = tmp_path / "m.py"
    f.write_text("import a.b\nfrom c.d import e\ndef f():\n    import g\n    from h import i\n")
    assert imported_modules(f) == {"a", "c", "g", "h"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_each_layer_imports_only_the_layers_before_it(package):
    bad = {
        str(p.relative_to(ROOT)): sorted(imported_modules(p) & FORBIDDEN[package])
        for p in (ROOT / package).rglob("*.py")
    }
    assert not {k: v for k, v in bad.items() if v}


def test_no_recipe_or_benchmark_imports_a_recipe():
    assert len(RECIPES) >= 4, RECIPES  # the glob found the recipes
    files = [*(ROOT / "recipes").glob("*.py"), *(ROOT / "benchmarks").glob("*.py")]
    bad = {str(p.relative_to(ROOT)): sorted(imported_modules(p) & RECIPES) for p in files}
    assert not {k: v for k, v in bad.items() if v}


def _full_imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
    return out


def test_robot_descriptions_do_not_import_the_builders():
    """envs/robots in one direction: data classes (parts, spec, templates, library) below, the
    MJCF readers and builders (_mjcf_io, external, builder) above."""
    data = ("parts", "spec", "templates", "library")
    builders = {f"envs.robots.{m}" for m in ("_mjcf_io", "external", "builder")}
    bad = {m: sorted(_full_imports(ROOT / "envs" / "robots" / f"{m}.py") & builders) for m in data}
    assert not {k: v for k, v in bad.items() if v}
