"""`dungeon demo`: the whole pipeline on a fresh simulated scenario, one function per stage.

Stages: simulate -> ingest day 0 into a site -> (map, align: hooks for the LiDAR stages) ->
localize every later day against the site -> Table 1 per day + a report folder. A stage whose
library piece is not available yet is reported as such and the demo goes on where it can.
Until alignment exists, a test walk's true positions are put into the site frame with the
simulator's truth (day-N ARKit -> building -> day-0 ARKit -> site axes).
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dungeon.types import arkit_to_site

SITE = "demo"
TZ = "America/New_York"


class StageUnavailable(Exception):
    """A pipeline stage whose library piece has not landed yet."""


@dataclass
class DemoState:
    """What the stages pass along."""

    work: Path
    data_dir: Path
    seed: int
    days: list[int]
    scenario: Any = None
    survey_id: int | None = None
    mapped: dict = field(default_factory=dict)  # day -> mapping result (LiDAR hook)
    aligned: dict = field(default_factory=dict)  # day -> 4x4 own-frame -> site transform (hook)
    results: dict = field(default_factory=dict)  # day -> {"config": {...stats}}
    stages: list[dict] = field(default_factory=list)


def _stage(state: DemoState, name: str, fn: Callable[[], Any], say: Callable[[str], None]) -> Any:
    t0 = time.perf_counter()
    try:
        res = fn()
    except (ImportError, AttributeError, StageUnavailable) as exc:
        state.stages.append({"stage": name, "status": "not available yet", "detail": str(exc)})
        say(f"[yellow]stage {name}: not available yet[/] ({exc})")
        return None
    state.stages.append({"stage": name, "status": "ok", "seconds": round(time.perf_counter() - t0, 2)})
    return res


# --------------------------------------------------------------------------- stages
def stage_simulate(state: DemoState, minutes: float, test_minutes: float, fps: float, progress=None,
                   building: dict | None = None):
    """Write the scenario (day-0 survey + test walks)."""
    from dungeon.simulate.scenario import simulate_scenario

    state.scenario = simulate_scenario(
        state.work / "scenario", seed=state.seed, days=state.days, minutes=minutes, test_minutes=test_minutes,
        building=building, walk={"fps": fps}, tz=TZ, progress=progress,
    )
    return state.scenario


def stage_ingest(state: DemoState, progress=None) -> int:
    """`dungeon ingest` of day 0: the site's first survey defines its frame and is published."""
    from dungeon.survey.ingest import prepare_survey, store_survey

    d0 = state.scenario.day(0)
    plan = prepare_survey(d0.wifi_csv, d0.recording, tz=TZ, check_depth=False, progress=progress)
    res = store_survey(plan, state.data_dir, SITE)
    state.survey_id = int(res.survey_ids[0])
    return state.survey_id


def stage_map(state: DemoState, day: int) -> None:
    """Hook for the LiDAR mapping (drift-corrected trajectory, cloud, floor plan)."""
    try:
        from dungeon.mapping import pipeline  # noqa: F401  (the lead wires the real call here)
    except ImportError as exc:
        raise StageUnavailable("dungeon.mapping has no pipeline yet; fingerprints use raw ARKit poses") from exc
    raise StageUnavailable("mapping not wired into the demo yet")


def stage_align(state: DemoState, day: int) -> None:
    """Hook for cross-survey alignment of day ``day`` into the site frame."""
    raise StageUnavailable("alignment not wired into the demo yet; the simulator's truth transform is used")


def truth_in_site(state: DemoState, day: int, times_phone: np.ndarray) -> np.ndarray:
    """True positions (site frame) of a day's scans given their phone-clock times."""
    sc = state.scenario
    dd = sc.day(day)
    clock = json.loads((dd.truth / "clock.json").read_text())
    poses = np.load(dd.truth / "poses.npz")
    t = poses["times_ns"] / 1e9
    tt = np.clip(np.asarray(times_phone) - clock["phone_clock_minus_true_s"], t[0], t[-1])
    pb = np.stack([np.interp(tt, t, poses["pos_building"][:, k]) for k in range(3)], 1)
    T0 = np.array(json.loads((sc.day(0).truth / "transform.json").read_text())["arkit_to_building"])
    p_ar0 = (pb - T0[:3, 3]) @ T0[:3, :3]  # building -> day-0 ARKit frame
    return arkit_to_site(p_ar0)


def stage_localize(state: DemoState, day: int) -> dict:
    """Localize a day's fresh scans against the published site; Table 1 statistics per localizer."""
    from dungeon.evaluation.metrics import summarize
    from dungeon.fingerprints.store import SiteStore
    from dungeon.localize.knn import best_localizer, paper_localizer
    from dungeon.recordings.base import get_reader

    with SiteStore.open(state.data_dir, SITE, readonly=True) as store:
        table = store.load_table()
    cap = get_reader("wifi-csv").read(state.scenario.day(day).wifi_csv, tz=TZ)
    scans = [s.as_dict() for s in cap.scans if s.readings]
    times = np.array([s.time for s in cap.scans if s.readings])
    truth = truth_in_site(state, day, times)
    out = {}
    for name, loc in (("paper 1-NN", paper_localizer()), ("best", best_localizer())):
        est = loc.fit(table).predict(scans)
        pos = np.array([e.position if e.known else (np.nan, np.nan, np.nan) for e in est], float)
        s = summarize(pos, truth)
        s["errors_3d"] = np.linalg.norm(pos - truth, axis=1)
        s["times"] = times
        out[name] = s
    state.results[day] = out
    return out


def stage_report(state: DemoState, folder: Path) -> Path:
    """Write the report folder (dungeon.evaluation.report) with one row per (day, localizer)."""
    from dungeon.evaluation.report import write_report

    rows, errors = [], {}
    for day, res in sorted(state.results.items()):
        for name, s in res.items():
            cfg = f"day {day} {name}"
            rows.append({k: v for k, v in s.items() if k not in ("errors_3d", "times")} | {"config": cfg})
            errors[cfg] = s["errors_3d"]
    return write_report(folder, rows, errors, title="Simulated DungeonAssistant scenario: error by day",
                        extra={"stages": state.stages, "seed": state.seed})


# --------------------------------------------------------------------------- driver
def run_demo(
    out: str | Path | None = None,
    seed: int = 7,
    days: list[int] | tuple[int, ...] = (0, 1, 2, 10),
    minutes: float = 8.0,
    test_minutes: float = 2.0,
    fps: float = 3.0,
    building: dict | None = None,
    console=None,
    quiet: bool = False,
) -> dict:
    """Run every stage; returns a JSON-ready summary (per-day Table 1, stage status, paths).

    Default: an Equad-like 100 m x 80 m floor, an 8-minute survey and 2-minute test walks with
    camera records at 3 fps (enough for the WiFi stages; the LiDAR stages may want more).
    """
    from dungeon.simulate.realism import EQUAD_LIKE

    building = dict(EQUAD_LIKE) if building is None else building
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    work = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="dungeon-demo-"))
    work.mkdir(parents=True, exist_ok=True)
    days = sorted({0, *[int(d) for d in days]})
    state = DemoState(work=work, data_dir=work / "data", seed=seed, days=days)
    state.data_dir.mkdir(exist_ok=True)

    def say(msg: str) -> None:
        if console is not None and not quiet:
            console.print(msg)

    t0 = time.perf_counter()
    prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=console, transient=True, disable=console is None or quiet)
    tasks: dict[str, int] = {}

    def bar(what: str, done: int, total: int) -> None:
        if what not in tasks:
            tasks[what] = prog.add_task(f"simulate {what}", total=total)
        else:
            prog.advance(tasks[what], done)

    def ingest_bar(what: str, done: int, total: int) -> None:
        if what not in tasks:
            tasks[what] = prog.add_task(what, total=total)
        prog.update(tasks[what], completed=done, total=total)

    with prog:
        sim = _stage(state, "simulate", lambda: stage_simulate(state, minutes, test_minutes, fps, bar, building), say)
        if sim is None:
            return _summary(state, t0, None)
        ok = _stage(state, "ingest day 0", lambda: stage_ingest(state, ingest_bar), say)
        _stage(state, "map (LiDAR)", lambda: stage_map(state, 0), say)
        if ok is not None:
            for d in days[1:]:
                _stage(state, f"align day {d}", lambda d=d: stage_align(state, d), say)
                t = prog.add_task(f"localize day {d}", total=1)
                _stage(state, f"localize day {d}", lambda d=d: stage_localize(state, d), say)
                prog.update(t, completed=1)
    report = None
    if state.results:
        report = _stage(state, "report", lambda: stage_report(state, work / "report"), say)
    return _summary(state, t0, report)


def _summary(state: DemoState, t0: float, report: Path | None) -> dict:
    table = {}
    for day, res in sorted(state.results.items()):
        table[day] = {name: {k: v for k, v in s.items() if k not in ("errors_3d", "times")} for name, s in res.items()}
    return {
        "work": str(state.work), "data_dir": str(state.data_dir), "site": SITE,
        "report": None if report is None else str(report),
        "seconds": round(time.perf_counter() - t0, 1), "stages": state.stages, "table1": table,
        "paper_median_m": {"1": 3.48, "2": 3.24, "10": 11.02},
    }


def print_result(res: dict, out) -> None:
    """Print the paper's Table 1 per day (Rich tables) and the stage status."""
    from rich.table import Table

    st = Table(title="demo stages")
    st.add_column("stage")
    st.add_column("status")
    st.add_column("seconds / detail")
    for s in res["stages"]:
        st.add_row(s["stage"], s["status"], str(s.get("seconds", s.get("detail", ""))))
    out.print(st)
    for day, cfgs in res["table1"].items():
        t = Table(title=f"Table 1, day {day}: 3-D error against the day-0 survey (m)")
        t.add_column("localizer")
        t.add_column("n", justify="right")
        for c in ("Mean", "Std", "Median", "Max", "Min", "25th", "75th"):
            t.add_column(c, justify="right")
        for name, s in cfgs.items():
            t.add_row(name, str(s["n"]), *[f"{s[k + '_3d']:.2f}" for k in ("mean", "std", "median", "max", "min", "p25", "p75")])
        out.print(t)
    if res["report"]:
        out.print(f"report: {res['report']}")
    out.print(f"work folder: {res['work']} ({res['seconds']} s)")
