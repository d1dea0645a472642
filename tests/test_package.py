"""Packaging and CLI: the wheel holds every subpackage; the CLI answers."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from synthetic import make_episode

from forestdata.dataset import write_dataset
from forestdata.schema import Schema

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def test_wheel_contains_every_subpackage_and_imports(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("forestdata", "simulator", "models", "conversion", "cards"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    out = tmp_path / "dist"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "build",
            "--wheel",
            "--no-isolation",
            "--outdir",
            str(out),
            str(src),
        ],
        check=True,
        capture_output=True,
    )
    wheel = next(out.glob("forestdata-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for needed in (
        "forestdata/__init__.py",
        "forestdata/schema.py",
        "forestdata/simulator/__init__.py",
        "forestdata/models/__init__.py",
        "forestdata/conversion/__init__.py",
        "forestdata/cards/dataset_card.md",
        "forestdata/cards/model_card.md",
        "forestdata/simulator/sites/maple-grove.yaml",
        "forestdata/simulator/TERRAIN_CLASSES.txt",
        "forestdata/conversion/profiles/simulator.yaml",
        "forestdata/conversion/profiles/montmorency.yaml",
    ):
        assert needed in names, needed
    top = ("simulator/", "models/", "conversion/", "cards/", "tests/")
    assert not any(n.startswith(top) for n in names)
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
        capture_output=True,
    )
    code = (
        "import forestdata, forestdata.models, forestdata.conversion, forestdata.simulator;"
        "from forestdata.card import template; template('dataset_card.md');"
        "print(forestdata.__file__, forestdata.models.__file__)"
    )
    r = subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(target)!r}); {code}"],
        cwd=tmp_path,
        check=True,
        capture_output=True,
        text=True,
    )
    assert r.stdout.count(str(target)) == 2, r.stdout


def test_editable_install_imports_subpackages():
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import forestdata.models, forestdata.conversion, forestdata.simulator, "
            "forestdata.cards",
        ],
        cwd="/",
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr


def test_cli_version_and_info(tmp_path):
    r = subprocess.run([BIN / "forestdata", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("forestdata ")
    schema = Schema()
    root = write_dataset(
        tmp_path / "ds",
        [
            make_episode(schema, 20, 0, "maple-01", site="maple-grove"),
            make_episode(schema, 10, 1, "maple-02", site="maple-grove"),
        ],
        schema,
    )
    r = subprocess.run([BIN / "forestdata", "info", str(root)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (
        "trajectories 2 (2 LeRobot episodes)" in r.stdout
        and "maple-grove" in r.stdout
        and "maple-02" in r.stdout
    )
    assert "3.0 s" not in r.stdout and "(30 frames at 10 fps)" in r.stdout
    assert "odometry_failures = 0" in r.stdout
    r = subprocess.run([BIN / "forestdata", "info", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode != 0 and "not a finished forestdata dataset" in (r.stdout + r.stderr)


def test_no_import_cycles():
    """No module of the project imports itself back, at the top or inside a function."""
    import ast

    parts = {"conversion": "forestdata.conversion", "models": "forestdata.models"}
    parts |= {"simulator": "forestdata.simulator", "forestdata": "forestdata"}
    modules = {}
    for folder, package in parts.items():
        for f in (REPO / folder).glob("*.py"):
            modules[package if f.stem == "__init__" else f"{package}.{f.stem}"] = f
    graph = {m: set() for m in modules}
    for m, f in modules.items():
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            graph[m] |= {n for n in names if n in modules and n not in parts.values()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in graph[m]:
            assert state.get(n) != 1, " -> ".join([*path[path.index(n) :], n])
            if n not in state:
                visit(n, [*path, n])
        state[m] = 2

    for m in modules:
        if m not in state:
            visit(m, [m])


#: The longest a function in conversion/, models/ or simulator/ may be (lines, decorators and
#: docstring included). Declarative tables are listed by name where one grows past it.
MAX_FUNCTION_LINES = 80
DECLARATIVE_TABLES: set[str] = set()


def test_functions_are_short():
    """No function in the three wings is longer than ``MAX_FUNCTION_LINES``: a long function is
    split into named steps (the pipeline reads like its data flow)."""
    import ast

    long = []
    for folder in ("conversion", "models", "simulator"):
        for f in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text())):
                if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    continue
                start = min([node.lineno] + [d.lineno for d in node.decorator_list])
                n = node.end_lineno - start + 1
                name = f"{f.relative_to(REPO)}:{node.name}"
                if n > MAX_FUNCTION_LINES and name not in DECLARATIVE_TABLES:
                    long.append(f"{name} ({n} lines)")
    assert not long, "functions over the limit: " + ", ".join(long)
