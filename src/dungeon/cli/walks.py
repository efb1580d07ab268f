"""``dungeon ingest --walk``: phone-only walks placed on a site and stored as a phone survey (its output)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional, Sequence

from rich.table import Table

from dungeon.cli.common import ProgressCallback, out, print_json, progress_bars


def ingest_walks_command(walks: Sequence[Path], fmt: Optional[str], data_dir: Optional[Path], site: str,
                         name: Optional[str], allow_duplicate: bool, json_out: bool) -> None:
    """Place and store the walks (:func:`dungeon.workflows.phonewalks.ingest_walks`); print what was stored."""
    from dungeon.workflows.phonewalks import ingest_walks

    t0 = time.perf_counter()
    with progress_bars() as p:
        if json_out:
            p.stop()
        res = ingest_walks(list(walks), data_dir, site, fmt=fmt, name=name, allow_duplicate=allow_duplicate,
                           progress=None if json_out else ProgressCallback(p))
    d = res.as_dict() | {"seconds": time.perf_counter() - t0}
    if json_out:
        print_json(d)
        return
    t = Table(title=f"phone-only walks placed on site {site!r} ({res.format}): estimated positions, not published")
    for c in ("survey", "walk", "fingerprints / scans", "floor", "fixes", "steps", "68 % radius median (m)", "p90 (m)"):
        t.add_column(c, justify="left" if c == "walk" else "right")
    for w in res.walks:
        t.add_row(str(w.survey_id), w.name, f"{w.fingerprints} / {w.scans}", str(w.floor), str(w.fixes), str(w.steps),
                  f"{w.sigma_median_m:.2f}", f"{w.sigma_p90_m:.2f}")
    out.print(t)
    out.print(f"refresh the site from them with `dungeon merge --site {site} --survey N`")
