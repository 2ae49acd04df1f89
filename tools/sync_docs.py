"""Copy the docstrings of ``python/quadnmpc/_core.pyi`` into the Rust bindings (rust/py/src).

The stub is the one source of the Python documentation of ``quadnmpc._core``. pyo3 turns the
``///`` comments of a ``#[pyclass]`` struct, a ``#[pymethods]`` method or getter, a
``#[pyfunction]`` and the ``#[pymodule]`` function into the ``__doc__`` that ``help()`` shows, so
this script rewrites each of those ``///`` blocks to the stub's docstring (``inspect.cleandoc``'d,
as ``ast.get_docstring`` returns it). The exception classes are made at run time with
``type(name, bases, ns)``: their docstrings are the string literals of ``Kind::doc`` in
``errors.rs``, regenerated here too.

Usage::

    python tools/sync_docs.py           # rewrite the Rust sources
    python tools/sync_docs.py --check   # exit 1 (and list them) if any doc differs

Idempotent: a second run changes nothing. Every class, method, property and function of the stub
that has a docstring must have a Rust item to carry it (else this script fails), except the
module-level constants and type aliases, which have no ``__doc__`` of their own at run time.
``tests/test_runtime_docs.py`` checks the built module against the stub and runs ``--check``.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUB = ROOT / "python" / "quadnmpc" / "_core.pyi"
SRC = ROOT / "rust" / "py" / "src"
ERRORS_RS = SRC / "errors.rs"

MAX_WIDTH = 100  # rustfmt's max_width


@dataclass
class StubDocs:
    """The docstrings of the stub, by runtime item."""

    module: str | None = None
    functions: dict[str, str] = field(default_factory=dict)
    classes: dict[str, str] = field(default_factory=dict)
    # class -> member (method, static method or property) -> docstring
    members: dict[str, dict[str, str]] = field(default_factory=dict)


def _is_setter(node: ast.FunctionDef) -> bool:
    return any(
        isinstance(d, ast.Attribute) and d.attr in ("setter", "deleter")
        for d in node.decorator_list
    )


def read_stub(path: Path = STUB) -> StubDocs:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docs = StubDocs(module=ast.get_docstring(tree))
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            doc = ast.get_docstring(node)
            if doc is not None:
                docs.functions[node.name] = doc
        elif isinstance(node, ast.ClassDef):
            doc = ast.get_docstring(node)
            if doc is not None:
                docs.classes[node.name] = doc
            members: dict[str, str] = {}
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and not _is_setter(item):
                    doc = ast.get_docstring(item)
                    if doc is not None:
                        members[item.name] = doc
            docs.members[node.name] = members
    return docs


# --- Rust sources -------------------------------------------------------------------------------

FN_RE = re.compile(r"^(?P<indent>\s*)(?:pub(?:\([^)]*\))?\s+)?fn\s+(?P<name>\w+)\s*[<(]")
STRUCT_RE = re.compile(r"^(?P<indent>\s*)(?:pub(?:\([^)]*\))?\s+)?struct\s+(?P<name>\w+)\b")
PYCLASS_NAME_RE = re.compile(r'#\[pyclass\b.*\bname\s*=\s*"(?P<name>\w+)"')
# `name = "..."` among the top-level options (not a default inside `signature = (...)`)
PYO3_NAME_RE = re.compile(r'#\[pyo3\((?:[^()]*,)?\s*name\s*=\s*"(?P<name>\w+)"')
GETTER_RE = re.compile(r"#\[getter(?:\((?P<name>\w+)\))?\]")
IMPL_RE = re.compile(r"^impl\s+(?P<name>\w+)\s*\{")


def _attribute_lines(lines: list[str]) -> set[int]:
    """Indices of the lines of outer attributes ``#[...]`` (multi-line ones included)."""
    marked: set[int] = set()
    i = 0
    while i < len(lines):
        if lines[i].lstrip().startswith("#["):
            depth = 0
            j = i
            while True:
                marked.add(j)
                depth += lines[j].count("[") - lines[j].count("]")
                if depth <= 0 or j + 1 >= len(lines):
                    break
                j += 1
            i = j + 1
        else:
            i += 1
    return marked


def _is_doc(line: str) -> bool:
    s = line.lstrip()
    return s.startswith("///") and not s.startswith("////")


def _is_comment(line: str) -> bool:
    """A plain `//` comment: Rust-only notes may sit among the attributes, kept as they are."""
    s = line.lstrip()
    return s.startswith("//") and not _is_doc(line) and not s.startswith("//!")


@dataclass
class Item:
    """A Rust item (``fn`` or ``struct``) and the attribute/doc lines above it."""

    path: Path
    line: int  # index of the `fn` / `struct` line
    start: int  # index of the first attribute or doc line above it
    indent: str

    def attrs(self, lines: list[str]) -> list[str]:
        return [
            ln.strip()
            for ln in lines[self.start : self.line]
            if not _is_doc(ln) and not _is_comment(ln)
        ]


def _item_at(path: Path, lines: list[str], attr_lines: set[int], line: int, indent: str) -> Item:
    start = line
    while start > 0 and (
        start - 1 in attr_lines or _is_doc(lines[start - 1]) or _is_comment(lines[start - 1])
    ):
        start -= 1
    # a comment above the whole group (before any doc or attribute) stays above it
    while start < line and _is_comment(lines[start]):
        start += 1
    return Item(path, line, start, indent)


@dataclass
class RustFile:
    path: Path
    lines: list[str]
    edits: dict[int, tuple[int, list[str]]] = field(default_factory=dict)
    stale: list[str] = field(default_factory=list)  # the items whose doc changes, "file:line name"

    def set_doc(self, item: Item, doc: str, label: str) -> None:
        """Replace the `///` lines of `item`'s attribute group by `doc` (at the group's top)."""
        block = [f"{item.indent}///" + (f" {ln}" if ln else "") for ln in doc.split("\n")]
        kept = [ln for ln in self.lines[item.start : item.line] if not _is_doc(ln)]
        new = block + kept
        if new != self.lines[item.start : item.line]:
            self.stale.append(f"{self.path.relative_to(ROOT)}:{item.line + 1}: {label}")
        self.edits[item.start] = (item.line, new)

    def replace(self, start: int, end: int, new: list[str]) -> None:
        self.edits[start] = (end, new)

    def rendered(self) -> str:
        out: list[str] = []
        i = 0
        while i < len(self.lines):
            if i in self.edits:
                end, new = self.edits[i]
                out.extend(new)
                i = end
            else:
                out.append(self.lines[i])
                i += 1
        return "\n".join(out) + "\n"


@dataclass
class Bindings:
    """Where each Python-facing item lives in the Rust sources."""

    files: dict[Path, RustFile]
    module: Item | None = None
    functions: dict[str, Item] = field(default_factory=dict)
    classes: dict[str, Item] = field(default_factory=dict)
    members: dict[str, dict[str, Item]] = field(default_factory=dict)


def scan(src: Path = SRC) -> Bindings:
    files = {
        p: RustFile(p, p.read_text(encoding="utf-8").split("\n")[:-1])
        for p in sorted(src.rglob("*.rs"))
    }
    b = Bindings(files)
    struct_to_class: dict[str, str] = {}
    impls: list[tuple[RustFile, set[int], int, str]] = []
    for rf in files.values():
        lines = rf.lines
        attr_lines = _attribute_lines(lines)
        for i, ln in enumerate(lines):
            m_fn = FN_RE.match(ln)
            m_struct = STRUCT_RE.match(ln)
            if m_fn or m_struct:
                m = m_fn or m_struct
                assert m is not None
                item = _item_at(rf.path, lines, attr_lines, i, m["indent"])
                attrs = item.attrs(lines)
                if m_struct:
                    for a in attrs:
                        mc = PYCLASS_NAME_RE.search(a)
                        if mc:
                            b.classes[mc["name"]] = item
                            struct_to_class[m["name"]] = mc["name"]
                elif "#[pyfunction]" in attrs:
                    b.functions[_python_name(attrs, m["name"])] = item
                elif "#[pymodule]" in attrs:
                    b.module = item
            m_impl = IMPL_RE.match(ln)
            if m_impl and i > 0 and lines[i - 1].strip() == "#[pymethods]":
                impls.append((rf, attr_lines, i, m_impl["name"]))
    for rf, attr_lines, i, struct in impls:
        cls = struct_to_class.get(struct)
        if cls is None:
            raise SystemExit(f"{rf.path}:{i + 1}: #[pymethods] impl of {struct}, not a #[pyclass]")
        members = b.members.setdefault(cls, {})
        j = i + 1
        while j < len(rf.lines) and rf.lines[j] != "}":
            m = FN_RE.match(rf.lines[j])
            if m and m["indent"] == "    ":
                item = _item_at(rf.path, rf.lines, attr_lines, j, m["indent"])
                attrs = item.attrs(rf.lines)
                if not any(a.startswith("#[setter") for a in attrs):
                    name = _python_name(attrs, m["name"])
                    if name in members:
                        raise SystemExit(f"{rf.path}:{j + 1}: {cls}.{name} defined twice")
                    members[name] = item
            j += 1
    return b


def _python_name(attrs: list[str], rust_name: str) -> str:
    for a in attrs:
        m = PYO3_NAME_RE.search(a)
        if m:
            return m["name"]
    for a in attrs:
        m = GETTER_RE.fullmatch(a)
        if m:
            if m["name"]:
                return m["name"]
            return rust_name.removeprefix("get_")
    return rust_name


# --- exceptions (errors.rs) ---------------------------------------------------------------------


def _rust_literal_lines(doc: str) -> list[str]:
    """`doc` as the lines of one Rust string literal, a source line per docstring line."""
    out = []
    parts = doc.split("\n")
    for k, part in enumerate(parts):
        s = part.replace("\\", "\\\\").replace('"', '\\"')
        if k > 0 and s.startswith(" "):
            # the whitespace after a `\` line continuation is skipped: escape the first space
            s = "\\x20" + s[1:]
        out.append(s + ("\\n\\" if k + 1 < len(parts) else ""))
    return out


def _doc_arms(kinds: list[tuple[str, str]], docs: dict[str, str], indent: str) -> list[str]:
    """The arms of `match self` in `Kind::doc`, formatted as rustfmt leaves them."""
    out = []
    for variant, name in kinds:
        doc = docs[name]
        lit = _rust_literal_lines(doc)
        one_line = f'{indent}Kind::{variant} => "{lit[0]}",'
        if len(lit) == 1 and len(one_line) <= MAX_WIDTH:
            out.append(one_line)
            continue
        out.append(f"{indent}Kind::{variant} => {{")
        for k, s in enumerate(lit):
            # continuation lines align one column right of the opening quote
            out.append(f'{indent}    "{s}' if k == 0 else f"{indent}     {s}")
        out[-1] += '"'
        out.append(f"{indent}}}")
    return out


def sync_exceptions(rf: RustFile, stub: StubDocs) -> list[str]:
    """Regenerate `Kind::doc`; returns the exception class names it covers."""
    text = rf.lines
    kinds = []
    name_fn = next(i for i, ln in enumerate(text) if re.match(r"\s*pub fn name\(self\)", ln))
    for ln in text[name_fn:]:
        m = re.match(r'\s*Kind::(\w+) => "(\w+)",', ln)
        if m:
            kinds.append((m[1], m[2]))
        elif ln.strip() == "}" and kinds:
            break
    doc_fn = next(i for i, ln in enumerate(text) if re.match(r"\s*fn doc\(self\)", ln))
    match_line = doc_fn + 1
    if text[match_line].strip() != "match self {":
        raise SystemExit(f"{rf.path}:{match_line + 1}: expected `match self {{` in Kind::doc")
    indent = text[match_line][: len(text[match_line]) - len(text[match_line].lstrip())]
    end = match_line + 1
    while text[end] != f"{indent}}}":
        end += 1
    missing = [name for _, name in kinds if name not in stub.classes]
    if missing:
        raise SystemExit(f"exception classes without a docstring in the stub: {missing}")
    rf.replace(match_line + 1, end, _doc_arms(kinds, stub.classes, indent + "    "))
    return [name for _, name in kinds]


# --- driver -------------------------------------------------------------------------------------


def sync(stub: StubDocs, b: Bindings) -> list[str]:
    """Stage every edit; returns the problems (stub docstrings with no Rust item)."""
    problems = []
    if stub.module is not None:
        if b.module is None:
            problems.append("module docstring: no #[pymodule] function")
        else:
            b.files[b.module.path].set_doc(b.module, stub.module, "the module")
    for name, doc in stub.functions.items():
        if name not in b.functions:
            problems.append(f"function {name}: no #[pyfunction]")
        else:
            item = b.functions[name]
            b.files[item.path].set_doc(item, doc, name)
    exceptions = set(sync_exceptions(b.files[ERRORS_RS], stub))
    for cls, doc in stub.classes.items():
        if cls in exceptions:
            continue
        if cls not in b.classes:
            problems.append(f"class {cls}: no #[pyclass(name = {cls!r})]")
            continue
        item = b.classes[cls]
        b.files[item.path].set_doc(item, doc, cls)
    for cls, members in stub.members.items():
        for name, doc in members.items():
            item = b.members.get(cls, {}).get(name)
            if item is None:
                problems.append(f"{cls}.{name}: no method or getter in a #[pymethods] impl")
            else:
                b.files[item.path].set_doc(item, doc, f"{cls}.{name}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only report out-of-date docs")
    args = parser.parse_args(argv)
    stub = read_stub()
    b = scan()
    problems = sync(stub, b)
    for p in problems:
        print(f"sync_docs: {p}", file=sys.stderr)
    stale = []
    for rf in b.files.values():
        new = rf.rendered()
        if new != rf.path.read_text(encoding="utf-8"):
            stale.append(rf.path.relative_to(ROOT))
            for s in rf.stale:
                print(f"sync_docs: {s}", file=sys.stderr)
            if not args.check:
                rf.path.write_text(new, encoding="utf-8")
    verb = "out of date" if args.check else "rewritten"
    for p in stale:
        print(f"sync_docs: {p} {verb}", file=sys.stderr)
    if args.check and stale:
        print(
            "sync_docs: run `python tools/sync_docs.py` to copy the stub's docstrings",
            file=sys.stderr,
        )
    return 1 if problems or (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
