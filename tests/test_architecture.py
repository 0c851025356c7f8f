"""The house's rules (docs/architecture.md), checked on every run: the layers (import-linter contracts in
pyproject.toml), the lint (ruff, with RUF100: no `# noqa` for a rule that is not enabled), the types (mypy over
the library packages), imports at the top of library modules (inside a function only for an optional extra, or
behind a platform guard), and tests that import helpers (tests/_support), never each other."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
LIBRARY = ("kemp_data", "kemp_metrics", "kemp_model", "kemp_viz")
# Optional extras (pyproject [project.optional-dependencies]): imported where used, so the core installs and
# imports without them.
OPTIONAL = {"torch", "matplotlib", "ray", "fsspec", "gcsfs", "h5py", "duckdb", "pandas", "polars", "datasets"}


def _tool(name: str) -> str:
    path = BIN / name
    if not path.is_file():
        pytest.fail(f"{name} is not installed beside {sys.executable}: pip install -e '.[test]'")
    return str(path)


def test_layers_hold():
    run = subprocess.run([_tool("lint-imports"), "--no-cache"], cwd=REPO, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    assert "0 broken" in run.stdout


@pytest.mark.slow  # a minute on 2 cores
def test_types_check():
    """mypy over the library packages ([tool.mypy] in pyproject.toml)."""
    run = subprocess.run([_tool("mypy"), "--no-incremental", "--cache-dir", os.devnull], cwd=REPO,  # no cache left
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]


def test_ruff_is_clean():
    run = subprocess.run([_tool("ruff"), "check", "--no-cache", "."], cwd=REPO, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]


def _guarded(node: ast.AST, tries: list[ast.Try]) -> bool:
    """Inside the body of a try whose handlers catch ImportError (an optional module or a platform guard)."""
    for t in tries:
        names = {h.type.id for h in t.handlers if isinstance(h.type, ast.Name)}
        if names & {"ImportError", "ModuleNotFoundError"} and any(node is n for b in t.body for n in ast.walk(b)):
            return True
    return False


def function_level_imports(path: Path, root: Path = REPO) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        tries = [t for t in ast.walk(fn) if isinstance(t, ast.Try)]
        for node in ast.walk(fn):
            if isinstance(node, ast.Import | ast.ImportFrom):
                module = node.module if isinstance(node, ast.ImportFrom) else node.names[0].name
                if (module or "").split(".")[0] in OPTIONAL or _guarded(node, tries):
                    continue
                found.append(f"{path.relative_to(root)}:{node.lineno} {module}")
    return found


def test_library_imports_at_the_top():
    found = [hit for pkg in LIBRARY for f in sorted((REPO / pkg).rglob("*.py")) for hit in function_level_imports(f)]
    assert not found, "imports inside functions (move them to the top of the module):\n" + "\n".join(found)


def test_the_checker_finds_a_function_level_import(tmp_path):
    f = tmp_path / "probe.py"
    f.write_text("import os\n\ndef f():\n    import json\n    try:\n        import fcntl\n    except ImportError:\n"
                 "        pass\n    import torch\n")
    assert function_level_imports(f, tmp_path) == ["probe.py:4 json"]


def test_every_package_is_in_the_wheel():
    """pyproject finds packages by pattern: every folder of library code is a package (has __init__.py)."""
    folders = [d for pkg in (*LIBRARY, "kemp_cli") for d in [REPO / pkg, *(REPO / pkg).rglob("*")] if d.is_dir()]
    missing = [str(d.relative_to(REPO)) for d in folders
               if any(d.glob("*.py")) and not (d / "__init__.py").is_file()]
    assert not missing, f"folders of modules without __init__.py (left out of the wheel): {missing}"


def test_tests_import_helpers_not_other_tests():
    """Tests mirror the packages (tests/data, tests/metrics, tests/model, tests/viz, tests/cli); what they share
    lives in tests/_support, so no test module imports another test module or a conftest."""
    tests = REPO / "tests"
    found = []
    for f in sorted(tests.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            for name in names:
                last = name.split(".")[-1]
                if last.startswith("test_") or last == "conftest":
                    found.append(f"{f.relative_to(REPO)}:{node.lineno} imports {name}")
    assert not found, "\n".join(found)
