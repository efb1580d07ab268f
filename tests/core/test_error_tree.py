"""One error tree: every exception class lives in dungeon/errors.py (with an exit code and an HTTP
status), and the library raises no bare built-in exception (ValueError, KeyError, ...) at its callers.

Read from the source with `ast`: a built-in exception raised inside a ``try`` whose handler catches it
(internal control flow) or inside a pydantic validator (pydantic turns it into a 422) is fine.
"""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import dungeon.errors as errors

PKG = Path(__file__).resolve().parents[2] / "src" / "dungeon"
BUILTIN = {"ValueError", "TypeError", "KeyError", "IndexError", "LookupError", "RuntimeError", "Exception",
           "AssertionError", "ArithmeticError", "ZeroDivisionError", "OSError", "IOError", "AttributeError"}
#: handler names that catch each built-in (a handler for a base class catches the subclass)
CATCHES = {"Exception": BUILTIN, "LookupError": {"KeyError", "IndexError", "LookupError"},
           "ArithmeticError": {"ZeroDivisionError", "ArithmeticError"}, "OSError": {"OSError", "IOError"}}
#: methods whose protocol is a built-in exception (attribute lookup)
PROTOCOL = {"__getattr__", "__getattribute__", "__delattr__"}
#: ... and the built-ins a subscript may raise (the sequence and mapping protocols)
SUBSCRIPT = {"IndexError", "KeyError"}
LIBRARY = [p for p in sorted(PKG.rglob("*.py")) if p.relative_to(PKG).parts[0] not in ("cli", "__main__.py")]


def _name(node: ast.AST | None) -> str | None:
    if isinstance(node, ast.Call):
        node = node.func
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def _handled(handlers: list[ast.ExceptHandler], exc: str) -> bool:
    for h in handlers:
        names = [_name(e) for e in h.type.elts] if isinstance(h.type, ast.Tuple) else [_name(h.type)]
        if h.type is None or any(n == exc or exc in CATCHES.get(n or "", ()) for n in names):
            return True
    return False


def _bare_raises(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    bad: list[str] = []

    def visit(node: ast.AST, handlers: list[list[ast.ExceptHandler]], validator: bool, subscript: bool = False) -> None:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            validator = (validator or any("validator" in ast.unparse(d) for d in node.decorator_list)
                         or node.name in PROTOCOL)
            subscript = node.name == "__getitem__"
            handlers = []  # a function body runs where it is called, not inside the enclosing try
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = _name(node.exc)
            if (exc in BUILTIN and not validator and not (subscript and exc in SUBSCRIPT)
                    and not any(_handled(h, exc) for h in handlers)):
                bad.append(f"{path.relative_to(PKG.parent)}:{node.lineno} raises {exc}")
        if isinstance(node, ast.Try):
            for child in node.body:
                visit(child, handlers + [node.handlers], validator, subscript)
            for child in node.handlers + node.orelse + node.finalbody:
                visit(child, handlers, validator, subscript)
            return
        for child in ast.iter_child_nodes(node):
            visit(child, handlers, validator, subscript)

    visit(tree, [], False)
    return bad


def test_the_checker_sees_a_bare_raise(tmp_path: Path, monkeypatch):
    code = ("def f(x):\n    if x:\n        raise ValueError('bad')\n"
            "def g(s):\n    try:\n        raise ValueError(s)\n    except ValueError:\n        raise KeyError(s)\n")
    fake = tmp_path / "dungeon" / "x_probe.py"
    fake.parent.mkdir()
    fake.write_text(code)
    monkeypatch.setattr(__import__(__name__, fromlist=["x"]), "PKG", fake.parent)
    assert [b.split(" ", 1)[1] for b in _bare_raises(fake)] == ["raises ValueError", "raises KeyError"]


def test_no_bare_builtin_exception_out_of_the_library():
    bad = [b for p in LIBRARY for b in _bare_raises(p)]
    assert not bad, "raise an error of dungeon/errors.py instead:\n" + "\n".join(bad)


def test_every_exception_class_is_in_errors_py():
    bad = []
    for p in LIBRARY:
        if p.name == "errors.py" and p.parent == PKG:
            continue
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef):
                bases = {_name(b) for b in node.bases}
                if bases & (BUILTIN | {"BaseException", "DungeonError"} | set(vars(errors))):
                    bad.append(f"{p.relative_to(PKG.parent)}:{node.lineno} class {node.name}")
    assert not bad, "exception classes belong in dungeon/errors.py:\n" + "\n".join(bad)


def test_every_error_has_an_exit_code_and_a_status():
    classes = [c for _, c in inspect.getmembers(errors, inspect.isclass) if issubclass(c, errors.DungeonError)]
    assert len(classes) >= 10
    for c in classes:
        assert isinstance(c.exit_code, int) and 1 <= c.exit_code <= 125, c
        assert isinstance(c.http_status, int) and 400 <= c.http_status < 600, c
