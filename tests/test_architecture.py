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


PACKAGES = ("torchrl_cmdp", "envs", "legged", "recipes", "benchmarks")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_imports_across_packages(path: Path, own: str) -> list[str]:
    """``from pkg._mod import x`` / ``from pkg.mod import _x`` / ``import pkg._mod`` in ``path``
    where ``pkg`` is another project package than ``own``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            parts = node.module.split(".")
            names = [a.name for a in node.names if _private(a.name)]
            if parts[0] in PACKAGES and parts[0] != own and (any(map(_private, parts)) or names):
                out.append(f"{node.lineno}: from {node.module} import {', '.join(names) or '…'}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] in PACKAGES and parts[0] != own and any(map(_private, parts)):
                    out.append(f"{node.lineno}: import {a.name}")
    return out


def test_the_private_import_scanner_sees_each_form(tmp_path):
    f = tmp_path / "m.py"
    f.write_text(
        "from envs._task_kernel import step\nfrom envs.core import _x, y\nimport envs._m\n"
        "from envs.core import y\nfrom legged._a import b\nfrom envs.core import __all__\n"
    )
    assert [s.split(":")[0] for s in private_imports_across_packages(f, "legged")] == [
        "1",
        "2",
        "3",
    ]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_package_imports_another_packages_private_names(package):
    bad = {
        str(p.relative_to(ROOT)): private_imports_across_packages(p, package)
        for p in (ROOT / package).rglob("*.py")
    }
    assert not {k: v for k, v in bad.items() if v}


def test_no_source_file_is_over_600_lines():
    files = [p for pkg in (*PACKAGES, "tests") for p in (ROOT / pkg).rglob("*.py")]
    assert len(files) > 50, len(files)
    long = {
        str(p.relative_to(ROOT)): n for p in files if (n := len(p.read_text().splitlines())) > 600
    }
    assert not long
