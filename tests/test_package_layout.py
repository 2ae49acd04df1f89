"""The Python package's structure: no import cycle between its modules (top-level or lazy
imports alike), the learning code in ``quadnmpc.learn`` with the old paths kept one release as
deprecated aliases of the same modules."""

from __future__ import annotations

import ast
import importlib
import sys
import warnings
from pathlib import Path

import pytest

import quadnmpc

PACKAGE = Path(quadnmpc.__file__).parent
#: The deprecated aliases (each imports the module it names, by design).
ALIASES = {"quadnmpc.train", "quadnmpc.imitate", "quadnmpc.data", "quadnmpc.leaderboard"}


def _module(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """module -> the package's modules it imports (anywhere in its body)."""
    modules = {_module(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        if name in ALIASES:
            continue
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                targets.add(base)
                targets.update(f"{base}.{a.name}" for a in node.names)
        graph[name] = {t for t in targets if t in modules and t != name and t not in ALIASES}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            # A package's __init__ importing its own submodules is no cycle.
            if n.startswith(m + ".") or m.startswith(n + "."):
                continue
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    assert "quadnmpc.cli" in graph and "quadnmpc.learn.leaderboard" in graph
    assert _cycle(graph) is None, " -> ".join(_cycle(graph) or [])


def test_the_cycle_finder_finds_a_planted_cycle():
    graph = import_graph()
    graph["quadnmpc.benchmark"] = graph["quadnmpc.benchmark"] | {"quadnmpc.cli"}
    assert _cycle(graph) is not None


@pytest.mark.parametrize("name", sorted(ALIASES))
def test_an_old_import_path_warns_and_is_the_moved_module(name):
    moved = importlib.import_module("quadnmpc.learn." + name.rpartition(".")[2])
    sys.modules.pop(name, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = importlib.import_module(name)
    assert old is moved
    assert any(issubclass(w.category, DeprecationWarning) and "quadnmpc.learn" in str(w.message)
               for w in caught)  # fmt: skip


def test_the_test_oracles_live_outside_the_shipped_package():
    import oracles.casadi_ocp  # noqa: F401  (imports without CasADi's solvers being run)
    import oracles.numpy_env
    import oracles.numpy_model

    for module in (oracles.numpy_model, oracles.numpy_env):
        assert PACKAGE not in Path(module.__file__).resolve().parents
    shipped = {p.stem for p in PACKAGE.rglob("*.py")}
    assert not shipped & {"_numpy_model", "_numpy_env", "casadi_ocp"}
