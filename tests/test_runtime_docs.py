"""The run-time docstrings of ``quadnmpc._core`` (what ``help()`` shows) are the stub's.

The stub ``_core.pyi`` is the one source: ``tools/sync_docs.py`` copies its docstrings into the
Rust bindings' ``///`` comments, which pyo3 turns into ``__doc__`` (the signature goes to
``__text_signature__``, not into ``__doc__``). Checked here for the module and for every class,
method, static method, property and function of the stub that has a docstring, after
``inspect.cleandoc``. Not checked: the docstrings of module constants and type aliases (an ``int``
or a ``Literal`` has no ``__doc__`` of its own), and ``__call__``, a type slot whose ``__doc__``
CPython fixes ("Call self as a function.").
"""

from __future__ import annotations

import ast
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import quadnmpc
from quadnmpc import _core

STUB = Path(quadnmpc.__file__).with_name("_core.pyi")
SYNC_SCRIPT = Path(__file__).resolve().parents[1] / "tools" / "sync_docs.py"

# Methods backed by a type slot: their __doc__ is CPython's slot-wrapper text.
SLOTS = {"__call__"}


def _is_setter(node: ast.FunctionDef) -> bool:
    return any(
        isinstance(d, ast.Attribute) and d.attr in ("setter", "deleter")
        for d in node.decorator_list
    )


def _stub_docs() -> list[tuple[str, str]]:
    """``(dotted name in _core, docstring)`` of every documented item of the stub."""
    tree = ast.parse(STUB.read_text(encoding="utf-8"))
    out = []
    module_doc = ast.get_docstring(tree)
    if module_doc is not None:
        out.append(("", module_doc))
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            doc = ast.get_docstring(node)
            if doc is not None:
                out.append((node.name, doc))
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if (
                    isinstance(item, ast.FunctionDef)
                    and not _is_setter(item)
                    and item.name not in SLOTS
                ):
                    doc = ast.get_docstring(item)
                    if doc is not None:
                        out.append((f"{node.name}.{item.name}", doc))
    return out


STUB_DOCS = _stub_docs()


def _runtime(name: str) -> object:
    obj: object = _core
    for part in name.split(".") if name else []:
        obj = getattr(obj, part)  # a property's getattr on the class is its descriptor
    return obj


def test_every_kind_of_item_is_checked():
    names = [n for n, _ in STUB_DOCS]
    assert len(names) == len(set(names))
    assert len(names) >= 200, len(names)
    for expected in ("", "Nmpc", "Nmpc.solve", "Nmpc.horizon", "Reference.spiral", "simulate"):
        assert expected in names
    assert "StateError" in names  # the exception classes, made at run time by errors.rs


@pytest.mark.parametrize(
    ("name", "stub_doc"), STUB_DOCS, ids=[n or "<module>" for n, _ in STUB_DOCS]
)
def test_runtime_docstring_is_the_stubs(name, stub_doc):
    runtime_doc = _runtime(name).__doc__
    assert runtime_doc is not None, f"_core.{name} has no __doc__"
    assert inspect.cleandoc(runtime_doc) == stub_doc


def test_help_shows_the_docs():
    assert _core.Nmpc.__doc__.startswith("The NMPC expert: SQP")
    assert "Arguments:" in _core.simulate.__doc__ and "Raises:" in _core.simulate.__doc__
    # the signature is pyo3's __text_signature__, not a line of __doc__
    assert _core.simulate.__text_signature__.startswith("(controller, task")
    assert not _core.simulate.__doc__.startswith("simulate(")


def test_rust_docs_are_in_sync_with_the_stub():
    """The Rust sources hold the stub's docstrings (what the next build will show)."""
    out = subprocess.run(
        [sys.executable, str(SYNC_SCRIPT), "--check"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
