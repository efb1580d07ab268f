"""The layer rules, read from every module's imports with `ast` (imports inside functions count too).

- ``dungeon.simulate`` imports only dungeon.types, dungeon.errors, dungeon.config and itself (the
  simulator writes the apps' formats independently of the readers, so reader tests mean something);
- ``dungeon.localize``, ``dungeon.tracking`` and ``dungeon.service`` never import ``dungeon.mapping``
  or open3d (the service must start without the LiDAR stack);
- no library module (everything but ``dungeon.cli``) imports ``dungeon.cli``, rich or typer, and none
  but the service itself imports ``dungeon.service`` (workflows included: the service calls them);
- no import cycle between modules, type-only ones included (an ``if TYPE_CHECKING:`` import does not
  run, but it still ties the two modules together: what both need belongs in a third module);
- no module over 600 lines.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"
PKG = SRC / "dungeon"
MAX_LINES = 600


@dataclass(frozen=True)
class Import:
    """One import statement's target, resolved to a module name where it is one of ours."""

    source: str  # importing module, e.g. dungeon.survey.ingest
    target: str  # dotted name imported (a module, or a package/module whose attribute was taken)
    line: int
    type_only: bool  # under `if TYPE_CHECKING:`

    def where(self) -> str:
        return f"{self.source.replace('.', '/')}.py:{self.line} imports {self.target}"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES: dict[str, Path] = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _is_package(name: str) -> bool:
    return MODULES.get(name, Path()).name == "__init__.py"


def _resolve(source: str, node: ast.ImportFrom) -> str:
    """The absolute base of a ``from X import ...`` (relative imports resolved against ``source``)."""
    if not node.level:
        return node.module or ""
    base = source.split(".") if _is_package(source) else source.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(name: str, path: Path) -> list[Import]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: list[Import] = []

    def visit(node: ast.AST, type_only: bool) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                visit(child, True)
            for child in node.orelse:
                visit(child, type_only)
            return
        if isinstance(node, ast.Import):
            found.extend(Import(name, a.name, node.lineno, type_only) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(name, node)
            for a in node.names:
                sub = f"{base}.{a.name}"
                # `from dungeon.mapping import siteclouds` imports the module dungeon.mapping.siteclouds
                found.append(Import(name, sub if sub in MODULES else base, node.lineno, type_only))
        for child in ast.iter_child_nodes(node):
            visit(child, type_only)

    visit(tree, False)
    return found


IMPORTS: list[Import] = [imp for name, path in MODULES.items() for imp in _imports(name, path)]


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _offenders(sources: tuple[str, ...], allowed, forbidden) -> list[str]:
    """Imports from modules under ``sources`` whose target is forbidden (or not allowed)."""
    bad = []
    for imp in IMPORTS:
        if not any(_within(imp.source, s) for s in sources):
            continue
        if forbidden(imp.target) or (allowed is not None and not allowed(imp.target)):
            bad.append(imp.where())
    return bad


def test_the_package_was_read():
    assert len(MODULES) > 50 and "dungeon.simulate.scenario" in MODULES and len(IMPORTS) > 300


def test_simulate_imports_only_types_errors_config_and_itself():
    ok = ("dungeon.types", "dungeon.errors", "dungeon.config", "dungeon.simulate")
    bad = _offenders(("dungeon.simulate",), allowed=None,
                     forbidden=lambda t: _within(t, "dungeon") and t != "dungeon"
                     and not any(_within(t, a) for a in ok))
    assert not bad, "the simulator must not import the pipeline:\n" + "\n".join(bad)


def test_localize_tracking_service_never_import_mapping_or_open3d():
    bad = _offenders(("dungeon.localize", "dungeon.tracking", "dungeon.service"), allowed=None,
                     forbidden=lambda t: _within(t, "dungeon.mapping") or _within(t, "open3d"))
    assert not bad, "no LiDAR stack in localization, tracking or the service:\n" + "\n".join(bad)


@pytest.mark.parametrize("forbidden", ["dungeon.cli", "dungeon.service", "rich", "typer"])
def test_library_never_imports_the_shells(forbidden: str):
    # dungeon/__main__.py is the console entry point: part of the shell
    library = tuple(sorted({n.split(".")[1] for n in MODULES if n.count(".") >= 1} - {"cli", "__main__"}))
    sources = tuple(f"dungeon.{p}" for p in library if not (forbidden == "dungeon.service" and p == "service"))
    bad = _offenders(sources, allowed=None, forbidden=lambda t: _within(t, forbidden))
    assert not bad, f"only the CLI may import {forbidden}:\n" + "\n".join(bad)


def _cycles() -> list[list[str]]:
    """Strongly connected components (size > 1, or a self-import) of the module import graph."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for imp in IMPORTS:
        if imp.target in MODULES and imp.target != imp.source:
            graph[imp.source].add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    comps: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:  # Tarjan, iterative over an explicit work stack
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        comps.append(sorted(comp))

    for m in sorted(graph):
        if m not in index:
            strong(m)
    return comps


def test_no_import_cycles():
    cycles = _cycles()
    detail = []
    for comp in cycles:
        members = set(comp)
        edges = sorted({imp.where() + (" (type-only)" if imp.type_only else "") for imp in IMPORTS
                        if imp.source in members and imp.target in members and imp.target != imp.source})
        detail.append(" <-> ".join(comp) + "\n    " + "\n    ".join(edges))
    assert not cycles, "import cycles:\n" + "\n".join(detail)


def test_the_cycle_finder_finds_a_cycle(monkeypatch):
    """The checker itself: a cycle built by hand is reported, its type-only edge (c -> a) included."""
    fake = {"dungeon.a": Path("a.py"), "dungeon.b": Path("b.py"), "dungeon.c": Path("c.py")}
    monkeypatch.setattr(__import__(__name__, fromlist=["x"]), "MODULES", fake)
    monkeypatch.setattr(__import__(__name__, fromlist=["x"]), "IMPORTS", [
        Import("dungeon.a", "dungeon.b", 1, False), Import("dungeon.b", "dungeon.a", 5, False),
        Import("dungeon.b", "dungeon.c", 6, False), Import("dungeon.c", "dungeon.a", 2, True)])
    assert _cycles() == [["dungeon.a", "dungeon.b", "dungeon.c"]]


def test_no_module_over_600_lines():
    long = {name: n for name, path in MODULES.items()
            if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, "split by responsibility: " + ", ".join(f"{k} ({v} lines)" for k, v in sorted(long.items()))
