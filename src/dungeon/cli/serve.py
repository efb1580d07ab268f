"""CLI commands: `dungeon serve` (the HTTP service and map page) and `dungeon token` (bearer tokens)."""

from __future__ import annotations

from typing import List, Optional

import typer
from rich.table import Table

from dungeon.cli.common import DataDirOpt, JsonOpt, console, out, print_json


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""
    app.command("serve")(serve)
    tokens = typer.Typer(help="Bearer tokens for the service's maintainer (and protected user) endpoints.",
                         no_args_is_help=True)
    tokens.command("create")(token_create)
    tokens.command("list")(token_list)
    tokens.command("revoke")(token_revoke)
    app.add_typer(tokens, name="token")


def serve(
    data_dir: Optional[str] = DataDirOpt,
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on."),
    port: int = typer.Option(8765, "--port", min=0, max=65535, help="TCP port."),
    require_token: bool = typer.Option(False, "--require-token", help="User endpoints need a token unless a site says otherwise."),
    max_body: int = typer.Option(1_000_000, "--max-body", min=1, help="Largest JSON body (bytes)."),
    log_level: str = typer.Option("warning", "--log-level", help="Uvicorn log level."),
    access_log: bool = typer.Option(False, "--access-log/--no-access-log", help="Log every request."),
) -> None:
    """Run the localization service and the map page (http://HOST:PORT/map/)."""
    import uvicorn

    from dungeon.config import data_dir as resolve
    from dungeon.service.app import create_app
    from dungeon.service.settings import ServiceSettings

    settings = ServiceSettings.from_env(data_dir=resolve(data_dir), require_token_default=require_token or None,
                                        max_body_bytes=max_body)
    if not settings.data_dir.is_dir():
        from dungeon.errors import NotFoundError

        raise NotFoundError("data directory does not exist", path=settings.data_dir)
    app = create_app(settings)
    console.print(f"serving {settings.data_dir} on http://{host}:{port}/map/ (API at /api/v1, docs /api/v1/docs)")
    uvicorn.run(app, host=host, port=port, log_level=log_level, access_log=access_log)


def token_create(
    name: str = typer.Option(..., "--name", help="Who or what uses the token."),
    role: str = typer.Option("maintainer", "--role", help="maintainer or user."),
    site: List[str] = typer.Option([], "--site", help="Limit to these sites (repeat; default all)."),
    data_dir: Optional[str] = DataDirOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Create a token; it is printed once (only its hash is stored)."""
    from dungeon.config import data_dir as resolve
    from dungeon.service.tokens import TokenStore

    secret, info = TokenStore(resolve(data_dir)).create(name, role, site)
    if as_json:
        print_json({"token": secret, **info.as_dict()})
        return
    console.print(f"token {info.id} ({info.role}) created; store it now, it is not shown again:")
    out.print(secret, highlight=False)


def token_list(data_dir: Optional[str] = DataDirOpt, as_json: bool = JsonOpt) -> None:
    """List tokens (never their secrets)."""
    import datetime as dt

    from dungeon.config import data_dir as resolve
    from dungeon.service.tokens import TokenStore

    infos = TokenStore(resolve(data_dir)).list()
    if as_json:
        print_json({"tokens": [i.as_dict() for i in infos]})
        return
    t = Table("id", "name", "role", "sites", "hint", "created (UTC)", "revoked")
    fmt = lambda ts: "" if ts is None else dt.datetime.fromtimestamp(ts, dt.timezone.utc).strftime("%Y-%m-%d %H:%M")  # noqa: E731
    for i in infos:
        t.add_row(str(i.id), i.name, i.role, ",".join(i.sites) or "all", i.hint, fmt(i.created_at), fmt(i.revoked_at))
    out.print(t)


def token_revoke(
    token_id: int = typer.Argument(..., help="Token id (see `dungeon token list`)."),
    data_dir: Optional[str] = DataDirOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Revoke a token (it stays listed as revoked)."""
    from dungeon.config import data_dir as resolve
    from dungeon.service.tokens import TokenStore

    info = TokenStore(resolve(data_dir)).revoke(token_id)
    if as_json:
        print_json(info.as_dict())
    else:
        console.print(f"token {info.id} ({info.name}) revoked")
