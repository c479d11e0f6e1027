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


def module_graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports (anywhere in the file): ``from a
    import b`` counts ``a.b`` where that is a module, else ``a``."""
    modules = {}
    for package in ORDER:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            modules[name] = path
    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name in modules}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = {f"{node.module}.{a.name}" for a in node.names} & modules.keys()
                deps |= subs or ({node.module} & modules.keys())
        graph[name] = deps - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles: strongly connected components of more than one module."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circle_anywhere():
    # A package's __init__ re-exporting its modules is not a circle of code: leave those edges
    # out (the modules themselves must not import each other in a ring).
    graph = {m: {d for d in deps if not (m.count(".") == 0 and d.startswith(m + "."))}
             for m, deps in module_graph().items()}
    assert cycles(graph) == []


def test_the_circle_check_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_environment_loads_no_rl_library_and_no_torch():
    """Every module under dzenv, imported in a fresh interpreter, leaves these unloaded."""
    import subprocess

    names = sorted(m for m in module_graph() if m.split(".")[0] == "dzenv")
    code = ("import importlib, sys\n"
            f"for m in {names!r}: importlib.import_module(m)\n"
            "bad = ('stable_baselines3', 'torch', 'torchrl', 'tensordict', 'ray')\n"
            "print(sorted({k.split('.')[0] for k in sys.modules} & set(bad)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert len(names) > 10
    assert out.stdout.strip() == "[]", out.stdout
