"""CLI command: `dungeon scan`, the WiFi around this machine: shown, placed by a service, or stored as
labelled fingerprints. The scanner backends are parsed in :mod:`dungeon.recordings.wifiscan`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Optional

import typer
from rich.table import Table

from dungeon.cli.common import DataDirOpt, JsonOpt, console, fmt_value, out, print_json

BACKEND_HELP = ("Scanner: auto (the first found), nmcli (NetworkManager), iw (Linux; root to trigger a scan), "
                "termux (Android Termux:API termux-wifi-scaninfo).")


class _Service:
    """The few calls `dungeon scan` makes to a running `dungeon serve` (errors become DungeonErrors)."""

    def __init__(self, base: str, site: str, token: str | None) -> None:
        import httpx

        self.base, self.site = base.rstrip("/"), site
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=f"{self.base}/api/v1/sites/{site}", headers=headers, timeout=30)

    def call(self, method: str, path: str, body: dict | None = None) -> Any:
        import httpx

        from dungeon.errors import AuthError, DungeonError, InputError, NotFoundError, UnavailableError

        try:
            r = self.http.request(method, path, json=body)
        except httpx.HTTPError as exc:
            raise UnavailableError(f"cannot reach the service at {self.base}: {exc}", field="server") from None
        if r.status_code < 400:
            return r.json() if r.content else None
        try:
            detail = r.json().get("detail", r.text)
        except ValueError:
            detail = r.text
        cls = {401: AuthError, 403: AuthError, 404: NotFoundError, 422: InputError}.get(r.status_code, DungeonError)
        raise cls(f"{self.base}: {method} {path or '/'} -> HTTP {r.status_code}: {detail}", field="server")

    def close(self) -> None:
        self.http.close()


def _position_row(answer: dict) -> dict:
    """What a locate answer or a session's smoothed point says, flat."""
    p = answer.get("position") or {}
    return {"status": answer.get("status"), "x": p.get("x"), "y": p.get("y"), "z": p.get("z"),
            "floor": answer.get("floor"), "uncertainty_m": answer.get("uncertainty_m"),
            "reason": answer.get("reason")}


def _print_scan(sc: Any, limit: int = 25) -> None:
    t = Table(title=f"{len(sc.readings)} access points heard ({sc.backend})")
    for c in ("bssid", "ssid", "MHz", "dBm"):
        t.add_column(c, justify="right" if c in ("MHz", "dBm") else "left")
    for r in sc.readings[:limit]:
        t.add_row(r.bssid, r.ssid, str(r.freq_mhz or ""), f"{r.rssi:.0f}")
    out.print(t)


def _place_text(row: dict) -> str:
    if row["x"] is None:
        return f"not placed ({row['status']}{': ' + row['reason'] if row.get('reason') else ''})"
    return (f"x {row['x']:.2f}, y {row['y']:.2f}, z {row['z']:.2f} m, floor {row['floor']}, "
            f"uncertainty {fmt_value(row['uncertainty_m'], 1)} m ({row['status']})")


def scan(
    backend: str = typer.Option("auto", "--backend", help=BACKEND_HELP),
    server: Optional[str] = typer.Option(None, "--server", help="A running `dungeon serve` (http://host:port): print where it places this machine."),
    site: Optional[str] = typer.Option(None, "--site", help="The site (with --server, or where --label stores its fingerprints)."),
    token: Optional[str] = typer.Option(None, "--token", envvar="DUNGEON_TOKEN", help="Bearer token for the service (env DUNGEON_TOKEN)."),
    follow: bool = typer.Option(False, "--follow", help="With --server: keep scanning as a tracking session (the map page can follow it) until Ctrl-C or --count."),
    interval: float = typer.Option(3.0, "--interval", min=0.0, help="Seconds between scans (--follow, --label)."),
    count: Optional[int] = typer.Option(None, "--count", min=1, help="Scans to take (default: 1, --label 3, --follow until Ctrl-C)."),
    label: Optional[str] = typer.Option(None, "--label", help="Store the scans as labelled fingerprints of --site under this survey name (needs --at)."),
    at: Optional[str] = typer.Option(None, "--at", help="Where this machine is, X,Y,FLOOR in the site frame (metres, integer floor)."),
    data_dir: Optional[Path] = DataDirOpt,
    json_out: bool = JsonOpt,
) -> None:
    """Scan the WiFi around this machine (nmcli, iw, Termux): show it, locate it with a service, or store labelled fingerprints."""
    from dungeon.errors import ConfigError
    from dungeon.recordings.wifiscan import scan as wifi_scan

    if (label is None) != (at is None):
        raise ConfigError("--label and --at go together: a name for the survey and where the scans are taken", field="label")
    if label is not None and server is not None:
        raise ConfigError("either --server (locate) or --label/--at (store fingerprints), not both", field="server")
    if (server is not None or label is not None) and not site:
        raise ConfigError("--site is required with --server and with --label", field="site")
    if follow and server is None:
        raise ConfigError("--follow tracks this machine through a service: give --server and --site", field="follow")

    def take(n: int) -> list[Any]:
        scans = []
        for i in range(n):
            if i:
                time.sleep(interval)
            scans.append(wifi_scan(backend))
        return scans

    if label is not None:
        from dungeon.survey.labelled import add_labelled_scans, parse_at

        where = parse_at(at or "")
        with console.status(f"scanning ({count or 3} scans)"):
            scans = take(count or 3)
        res = add_labelled_scans(data_dir, site or "", scans, where, label)
        if json_out:
            print_json(res.as_dict() | {"label": label, "at": list(where), "backend": scans[0].backend})
            return
        out.print(f"stored {res.fingerprints} labelled fingerprints ({res.access_points} access points, "
                  f"{scans[0].backend}) at {where[0]:g}, {where[1]:g}, floor {where[2]} as survey {res.survey_ids[0]} "
                  f"{label!r} of site {site!r}; published version {res.version}")
        return
    if server is None:
        sc = wifi_scan(backend)
        if json_out:
            print_json({"time": sc.time, "backend": sc.backend, "readings": [vars(r) for r in sc.readings]})
            return
        _print_scan(sc)
        return
    svc = _Service(server, site or "", token)
    try:
        if not follow:
            sc = wifi_scan(backend)
            row = _position_row(svc.call("POST", "/locate", sc.as_body())) | {"backend": sc.backend,
                                                                            "readings": len(sc.readings)}
            if json_out:
                print_json(row)
            else:
                out.print(f"{site}: {_place_text(row)} from {row['readings']} access points ({sc.backend})")
            return
        _follow(svc, backend, interval, count, json_out)
    finally:
        svc.close()


def _follow(svc: _Service, backend: str, interval: float, count: Optional[int], json_out: bool) -> None:
    """Scan into a tracking session until Ctrl-C or ``count`` scans; the session is ended at the end."""
    import json as _json

    from dungeon.recordings.wifiscan import scan as wifi_scan

    sess = svc.call("POST", "/sessions", {"device": "dungeon scan"})
    sid = sess["session_id"]
    url = f"{svc.base}/map/?site={svc.site}&session={sid}"
    if not json_out:
        console.print(f"tracking session {sid}: follow it on {url} (Ctrl-C stops)", highlight=False)
    i = 0
    try:
        while count is None or i < count:
            if i:
                time.sleep(interval)
            sc = wifi_scan(backend)
            step = svc.call("POST", f"/sessions/{sid}/scans", sc.as_body())
            row = _position_row(step["smoothed"]) | {"index": step["index"], "session": sid,
                                                     "readings": len(sc.readings)}
            if json_out:  # one JSON object per scan (JSON lines)
                print(_json.dumps(row), flush=True)
            else:
                out.print(f"scan {step['index'] + 1}: {_place_text(row)}")
            i += 1
    except KeyboardInterrupt:
        pass
    finally:
        from dungeon.errors import DungeonError

        try:
            svc.call("DELETE", f"/sessions/{sid}")
        except DungeonError:  # the session expires by itself; the scans are already placed
            pass


def register(app: typer.Typer) -> None:
    """Add this module's command to `app`."""
    app.command("scan")(scan)
