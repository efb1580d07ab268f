"""Fake WiFi scanner executables that print recorded outputs (tests/recordings/scanners/): `dungeon scan`
runs them as real subprocesses found on PATH. Helpers only; no tests here."""

from __future__ import annotations

import os
import stat
from pathlib import Path

RECORDED = Path(__file__).resolve().parents[1] / "recordings" / "scanners"


def _write(bin_dir: Path, name: str, script: str) -> None:
    exe = bin_dir / name
    exe.write_text("#!/bin/sh\n" + script, encoding="utf-8")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)


def fake_bin(tmp: Path, tool: str, recording: str | None = None, *, iw_root: bool = False) -> str:
    """A folder holding one fake scanner (``nmcli``, ``iw`` or ``termux-wifi-scaninfo``) printing a recorded
    output; returns a PATH of only that folder. ``iw`` answers ``iw dev`` from iw_dev.txt and, unless
    ``iw_root``, refuses ``scan`` as the kernel does for a user (exit 255) and answers ``scan dump``."""
    bin_dir = tmp / f"bin-{tool}-{recording or 'default'}"
    bin_dir.mkdir(parents=True, exist_ok=True)
    if tool == "iw":
        scan = RECORDED / (recording or "iw_scan.txt")
        trigger = (f'/bin/cat "{scan}"' if iw_root
                   else 'echo "command failed: Operation not permitted (-1)" >&2; exit 255')
        _write(bin_dir, "iw", f"""case "$*" in
  "dev") /bin/cat "{RECORDED / 'iw_dev.txt'}" ;;
  *" scan dump") /bin/cat "{scan}" ;;
  *" scan") {trigger} ;;
  *) echo "Usage: iw [options] command" >&2; exit 1 ;;
esac
""")
    else:
        default = {"nmcli": "nmcli.txt", "termux-wifi-scaninfo": "termux.json"}[tool]
        _write(bin_dir, tool, f'/bin/cat "{RECORDED / (recording or default)}"\n')
    return str(bin_dir)


def env_with(path: str) -> dict[str, str]:
    """This process's environment with PATH replaced (the interpreter is run by absolute path)."""
    return {**os.environ, "PATH": path}
