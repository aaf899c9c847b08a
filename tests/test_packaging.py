"""The installed package: one `rotorloc` namespace over the repository's top-level folders."""

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOP = ("sim", "models", "companion", "firmware_params", "configs")  # the last two: data only


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_source_folder_is_an_installed_package():
    """A folder left out of `packages` would be missing from the wheel (and warned about by setuptools)."""
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    on_disk = {
        "rotorloc." + ".".join(d.relative_to(ROOT).parts)
        for top in TOP
        for d in [ROOT / top, *(ROOT / top).rglob("*")]
        if d.is_dir() and d.name != "__pycache__"
    }
    assert on_disk - listed == set(), "add these to [tool.setuptools] packages"
    assert listed - on_disk == set(), "these packages have no folder"


def test_package_dirs_map_the_namespace_onto_the_top_level_folders():
    assert _pyproject()["tool"]["setuptools"]["package-dir"] == {f"rotorloc.{t}": t for t in TOP}


def test_code_imports_only_through_the_rotorloc_namespace():
    """`import sim` would load a second copy of a module under another name (two classes, two registries)."""
    offenders = []
    for top in (*TOP, "tests", "benchmarks", "tools"):
        for path in (ROOT / top).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                offenders += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names if n.split(".")[0] in TOP]
    assert offenders == []


def test_the_namespace_imports_and_reads_its_package_data():
    from importlib import resources

    import rotorloc.companion.cli  # noqa: F401

    assert (resources.files("rotorloc.sim") / "data" / "default_source.npz").is_file()
    assert (resources.files("rotorloc.companion") / "data" / "companion.toml").is_file()
