"""The packages form one order, dzenv <- extractors <- agents <- benchmarks: no module imports
a package to its right, at the top of a file or inside a function."""

import ast
import sys
from pathlib import Path

import pytest

ORDER = ("dzenv", "extractors", "agents", "benchmarks")
ROOT = Path(__file__).resolve().parents[1]


def imports_of(path: Path) -> list[tuple[int, str]]:
    """Every absolute import in a module, with its line."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def arrows_back(package: str) -> list[str]:
    rank = {name: i for i, name in enumerate(ORDER)}
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, module in imports_of(path):
            top = module.split(".")[0]
            if top in rank and rank[top] > rank[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    return bad


@pytest.mark.parametrize("package", ORDER)
def test_no_package_imports_one_above_it(package):
    assert arrows_back(package) == []


def test_the_walk_sees_function_local_imports(tmp_path, monkeypatch):
    # The check must not pass merely because it looks at the top of files only.
    pkg = tmp_path / "dzenv"
    pkg.mkdir()
    (pkg / "m.py").write_text("def f():\n    from agents.base import Agent\n    return Agent\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert arrows_back("dzenv") == ["dzenv/m.py:2 imports agents.base"]
