"""The console script exists and formats errors without tracebacks."""

from __future__ import annotations

import os
import re
import subprocess
import sys


#: commands a user finds in `dungeon --help` (the README's command table)
EXPECTED = ("simulate", "demo", "ingest", "import", "info", "export", "map", "align", "merge", "versions",
            "rollback", "health", "report", "ageing", "serve", "token", "evaluate", "benchmark", "replay", "scan")


def test_help_lists_commands():
    """`dungeon --help` names every command, each on its own line with the start of its help."""
    r = subprocess.run([sys.executable, "-m", "dungeon", "--help"], capture_output=True, text=True,
                       env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0, r.stderr
    listed = {m.group(1): m.group(2) for m in re.finditer(r"^\W*([a-z][\w-]*)\s{2,}(\S.*?)\s*\W*$", r.stdout, re.M)}
    missing = [c for c in EXPECTED if c not in listed]
    assert not missing, f"`dungeon --help` does not list {missing}:\n{r.stdout}"
    from dungeon.cli import command_tree

    for name, cmd in command_tree().commands.items():  # and each with its own help text
        words = " ".join((cmd.help or "").split()[:3])
        assert name in listed and listed[name].startswith(words), (name, listed.get(name), words)


def test_map_timing_labels():
    """`dungeon map`'s summary rows: the unit suffix goes, '_scale' inside a name stays."""
    from dungeon.cli.mapping import timing_label

    assert timing_label("breaks_and_scale_s") == "breaks and scale (s)"
    assert timing_label("read_depth_s") == "read depth (s)" and timing_label("total_s") == "total (s)"
