"""The `dungeon` command: a thin Typer shell over the library.

Each command group lives in its own module with a ``register(app)`` function. The root group lists
the commands from :func:`listing` (read from the modules' source) and imports a command's module
only when that command is run (or asked for ``--help``), so ``dungeon --help`` does not load SciPy,
Open3D or the service. Errors
raised by the library (:class:`dungeon.errors.DungeonError`) become one red line on stderr and the
error's exit code, never a traceback.
"""

from __future__ import annotations

import ast
import functools
import importlib
import sys
from pathlib import Path
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup

from dungeon.cli import common

#: the command modules, in the order ``dungeon --help`` lists their commands
MODULES = ("ingest", "evaluate", "simulate", "demo", "mapping", "align", "serve", "freshness", "replay", "report", "scan")


@functools.lru_cache(maxsize=1)
def listing() -> dict[str, tuple[str, str]]:
    """command -> (the module that registers it, its help), read from the modules' source (none is imported).

    A module registers its commands in ``register(app)`` as ``@app.command("name")`` on a function,
    ``app.command("name")(function)``, or ``app.add_typer(group, name="name")`` of a ``typer.Typer(help=...)``.
    """
    found: dict[str, tuple[str, str]] = {}
    groups_found: dict[str, tuple[str, str]] = {}  # listed after the commands, as Typer does
    for module in MODULES:
        tree = ast.parse((Path(__file__).parent / f"{module}.py").read_text(encoding="utf-8"))
        register = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "register")
        docs = {n.name: ast.get_docstring(n) or "" for n in (*tree.body, *register.body) if isinstance(n, ast.FunctionDef)}
        groups = {n.targets[0].id: kw.value.value for n in register.body
                  if isinstance(n, ast.Assign) and isinstance(n.value, ast.Call) and isinstance(n.targets[0], ast.Name)
                  for kw in n.value.keywords if kw.arg == "help"}
        for node in register.body:
            call = node.value if isinstance(node, ast.Expr) else None
            if isinstance(node, ast.FunctionDef):
                for dec in node.decorator_list:
                    if _is_app_call(dec, "command"):
                        found[dec.args[0].value] = (module, docs[node.name])
            elif _is_app_call(call, "add_typer"):
                name = next(kw.value.value for kw in call.keywords if kw.arg == "name")
                groups_found[name] = (module, groups[call.args[0].id])
            elif isinstance(call, ast.Call) and _is_app_call(call.func, "command"):
                found[call.func.args[0].value] = (module, docs[call.args[0].id])
    return found | groups_found


def _is_app_call(node: ast.AST | None, method: str) -> bool:
    """``app.<method>(...)``."""
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == method
            and isinstance(node.func.value, ast.Name) and node.func.value.id == "app")


#: module name -> the click commands its ``register`` made (built once per process)
_LOADED: dict[str, dict[str, Any]] = {}


def load_module(module: str) -> dict[str, Any]:
    """The click commands (and groups) that ``dungeon.cli.<module>.register`` adds, by name."""
    if module not in _LOADED:
        sub = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
        importlib.import_module(f"dungeon.cli.{module}").register(sub)
        _LOADED[module] = dict(typer.main.get_group(sub).commands)
    return _LOADED[module]


class _Listed(TyperCommand):
    """A command as ``dungeon --help`` lists it (name and help), before its module is imported."""


class LazyGroup(TyperGroup):
    """The root group: every command of :func:`listing` is listed; its module is imported on use."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for name, (_module, doc) in listing().items():
            self.commands.setdefault(name, _Listed(name=name, callback=None, help=doc))

    def resolve_command(self, ctx: Any, args: list[str]) -> tuple[str | None, Any, list[str]]:
        name, cmd, rest = super().resolve_command(ctx, args)
        if isinstance(cmd, _Listed) and name is not None:
            cmd = self.commands[name] = load_module(listing()[name][0])[name]
        return name, cmd, rest

    def load_all(self) -> "LazyGroup":
        """Import every command module (for tests and tools that walk the whole tree); returns self."""
        for name, (module, _short) in listing().items():
            if isinstance(self.commands.get(name), _Listed):
                self.commands[name] = load_module(module)[name]
        return self


app = typer.Typer(name="dungeon", cls=LazyGroup, no_args_is_help=True, add_completion=False,
                  pretty_exceptions_enable=False)


@app.callback()
def _root() -> None:
    """DungeonAssistant: WiFi fingerprint indoor localization with LiDAR ground truth."""


def command_tree() -> LazyGroup:
    """The root click group with every command loaded."""
    group = typer.main.get_command(app)
    assert isinstance(group, LazyGroup)
    return group.load_all()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    try:
        app(args=argv, prog_name="dungeon", standalone_mode=False)
    except common.USAGE_ERRORS as exc:  # unknown command or option, bad value: usage line + hint, exit 2
        exc.show()
        code = int(getattr(exc, "exit_code", 2) or 2)
        if argv is None:
            sys.exit(code)
        return code
    except SystemExit as exc:  # typer/click exits
        return int(exc.code or 0)
    except Exception as exc:  # noqa: BLE001 - the one place errors become exit codes
        code = common.report_error(exc)
        if argv is None:
            sys.exit(code)
        return code
    return 0
