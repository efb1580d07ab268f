"""`dungeon demo`: the whole pipeline on a fresh simulated scenario, one function per stage.

Stages: simulate -> map day 0 (LiDAR: drift-corrected trajectory, cloud, floor plan) -> ingest
day 0 with the corrected trajectory (it defines the site frame) -> the site's floor plan -> for
every later day: ingest it in its own frame, align it into the site frame (FGR/correlative search
+ ICP), localize its fingerprints against the day-0 site -> Table 1 per day + the report folder.

The reference positions of a later day's scans are, as in the paper, that day's own LiDAR survey
expressed in the site frame through the *estimated* alignment; the same scans are also scored
against their true positions (where the simulator generated their RSSI, ``truth/scans.npz``,
through the true day-0 transform). A LiDAR stage that fails is reported with its reason and
the demo falls back: no map -> day 0 keeps the raw ARKit poses; no alignment of day N -> day N
is scored against the true positions only. Only a failure of the core WiFi evaluation (simulate,
ingest day 0, localize) makes the demo fail.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dungeon.types import ARKIT_TO_SITE, arkit_to_site

SITE = "demo"
TZ = "America/New_York"
#: 4x4 form of :func:`dungeon.types.arkit_to_site`
S4 = np.eye(4)
S4[:3, :3] = ARKIT_TO_SITE
#: stages whose failure fails the demo (the WiFi evaluation); the LiDAR ones only fall back
CORE = ("simulate", "ingest day 0")
REF_ALIGNED = "day's LiDAR survey, estimated alignment"
REF_TRUTH = "simulator's true positions"


class StageUnavailable(Exception):
    """A pipeline stage that is switched off or whose library piece is missing."""


@dataclass
class DemoState:
    """What the stages pass along."""

    work: Path
    data_dir: Path
    seed: int
    days: list[int]
    scenario: Any = None
    survey_id: int | None = None
    survey_ids: dict = field(default_factory=dict)  # day -> survey id in the site
    map_dir: Path | None = None
    mapped: dict = field(default_factory=dict)  # day -> mapping figures
    aligned: dict = field(default_factory=dict)  # day -> alignment figures
    reference: dict = field(default_factory=dict)  # day -> what Table 1's reference positions are
    results: dict = field(default_factory=dict)  # day -> {"config": {...stats}}
    stages: list[dict] = field(default_factory=list)


def _why(exc: BaseException) -> str:
    from dungeon.errors import DungeonError

    return str(exc) if isinstance(exc, DungeonError) else f"{type(exc).__name__}: {exc}"


def _stage(state: DemoState, name: str, fn: Callable[[], Any], say: Callable[[str], None]) -> tuple[bool, Any]:
    """Run one stage, recording ok / skipped / failed (with the reason); (ok, result)."""
    t0 = time.perf_counter()
    try:
        res = fn()
    except StageUnavailable as exc:
        state.stages.append({"stage": name, "status": "skipped", "detail": str(exc)})
        say(f"[yellow]stage {name}: skipped[/] ({exc})")
        return False, None
    except Exception as exc:  # noqa: BLE001 - a failed stage is reported, the demo goes on where it can
        state.stages.append({"stage": name, "status": "failed", "detail": _why(exc),
                             "seconds": round(time.perf_counter() - t0, 2), "trace": traceback.format_exc()})
        say(f"[red]stage {name} failed:[/] {_why(exc)}")
        return False, None
    state.stages.append({"stage": name, "status": "ok", "seconds": round(time.perf_counter() - t0, 2)})
    return True, res


# --------------------------------------------------------------------------- truth helpers
def _arkit_to_building(state: DemoState, day: int) -> np.ndarray:
    return np.asarray(json.loads((state.scenario.day(day).truth / "transform.json").read_text())["arkit_to_building"])


def true_own_to_site(state: DemoState, day: int) -> np.ndarray:
    """True 4x4 from day ``day``'s own frame (its ARKit frame, z up) to the site frame (day 0's)."""
    return S4 @ np.linalg.inv(_arkit_to_building(state, 0)) @ _arkit_to_building(state, day) @ np.linalg.inv(S4)


def ate_m(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Absolute trajectory error: RMSE after the best rigid (rotation + translation) alignment."""
    a = np.asarray(estimate, float) - np.mean(estimate, axis=0)
    b = np.asarray(truth, float) - np.mean(truth, axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return float(np.sqrt(((a @ r.T - b) ** 2).sum(axis=1).mean()))


def truth_in_site(state: DemoState, day: int, times_phone: np.ndarray) -> np.ndarray:
    """True positions (site frame) of a day's scans given their phone-clock times."""
    sc = state.scenario
    dd = sc.day(day)
    clock = json.loads((dd.truth / "clock.json").read_text())
    poses = np.load(dd.truth / "poses.npz")
    t = poses["times_ns"] / 1e9
    tt = np.clip(np.asarray(times_phone) - clock["phone_clock_minus_true_s"], t[0], t[-1])
    pb = np.stack([np.interp(tt, t, poses["pos_building"][:, k]) for k in range(3)], 1)
    T0 = _arkit_to_building(state, 0)
    p_ar0 = (pb - T0[:3, 3]) @ T0[:3, :3]  # building -> day-0 ARKit frame
    return arkit_to_site(p_ar0)


def _building_to_site(state: DemoState, pos_building: np.ndarray) -> np.ndarray:
    T0 = _arkit_to_building(state, 0)
    return arkit_to_site((np.asarray(pos_building, float) - T0[:3, 3]) @ T0[:3, :3])


def true_scan_positions(state: DemoState, day: int, scans: list[dict], approx_true_s: np.ndarray,
                        window_s: float = 15.0) -> np.ndarray:
    """Site-frame positions where the simulator generated each scan's RSSI (``truth/scans.npz``).

    Each query is matched to the simulated fresh scan within ``window_s`` of its approximate
    true time whose readings are nearest (exact for a one-scan fingerprint); NaN when none.
    This is the truth that includes the pairing error of the ingest (clock offset, scan timing).
    """
    z = np.load(state.scenario.day(day).truth / "scans.npz")
    col = {str(b): j for j, b in enumerate(z["bssids"])}
    sim = np.nan_to_num(np.asarray(z["rssi"], float), nan=-100.0)
    t_sim = np.asarray(z["times"], float)
    site = _building_to_site(state, z["pos_building"])
    out = np.full((len(scans), 3), np.nan)
    for i, (scan, t) in enumerate(zip(scans, np.asarray(approx_true_s, float))):
        cand = np.flatnonzero(np.abs(t_sim - t) < window_s)
        if not len(cand):
            continue
        v = np.full(sim.shape[1], -100.0)
        for b, r in scan.items():
            if b in col:
                v[col[b]] = r
        out[i] = site[cand[np.argmin(np.abs(sim[cand] - v).mean(axis=1))]]
    return out


def _as_scans(table) -> list[dict]:
    return [{b: float(v) for b, v in zip(table.bssids, row) if not math.isnan(v)} for row in table.rssi]


def _phone_minus_true(state: DemoState, day: int) -> float:
    return float(json.loads((state.scenario.day(day).truth / "clock.json").read_text())["phone_clock_minus_true_s"])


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


def stage_map(state: DemoState, config: Any = None, progress=None) -> dict:
    """`dungeon map` of day 0: drift-corrected trajectory, cloud and floor plan; ATE against the truth."""
    from dungeon.mapping.pipeline import map_recording

    d0 = state.scenario.day(0)
    out = state.work / "maps" / "day00"
    res = map_recording(d0.recording, out, config, progress=progress)
    truth = [json.loads(line)["location"] for line in (d0.truth / "trajectory.jsonl").read_text().splitlines() if line]
    truth = np.asarray(truth, float)
    state.map_dir = out
    s = res.stats
    state.mapped[0] = {
        "map_dir": str(out), "ate_raw_m": ate_m(res.raw.positions, truth),
        "ate_corrected_m": ate_m(res.trajectory.positions, truth), "frames": s["frames"],
        "frames_used": s["frames_used"], "fragments": s["fragments"], "loop_candidates": s["loop_candidates"],
        "loops_accepted": s["loops_accepted"], "cloud_points": s["cloud_points"],
        "seconds": round(res.timings.get("total_s", float("nan")), 1),
    }
    return state.mapped[0]


def stage_ingest(state: DemoState, progress=None, day: int = 0, trajectory: str | Path | None = None) -> int:
    """`dungeon ingest` of a day: the site's first survey defines its frame and is published,
    a later one is stored in its own frame until aligned. ``trajectory``: a map folder."""
    from dungeon.survey.ingest import prepare_survey, store_survey

    dd = state.scenario.day(day)
    plan = prepare_survey(dd.wifi_csv, dd.recording, tz=TZ, check_depth=False, progress=progress,
                          trajectory=trajectory)
    if day == 0 and trajectory is not None and 0 in state.mapped:
        # what the corrected trajectory buys the fingerprint map: its positions against the truth
        raw = prepare_survey(dd.wifi_csv, dd.recording, tz=TZ, check_depth=False).survey
        for key, surv in (("fingerprint_error_raw_m", raw), ("fingerprint_error_corrected_m", plan.survey)):
            t = surv.table
            truth = true_scan_positions(state, 0, _as_scans(t), t.times - surv.clock.offset_s - _phone_minus_true(state, 0))
            state.mapped[0][key] = float(np.nanmedian(np.linalg.norm(t.positions - truth, axis=1)))
    res = store_survey(plan, state.data_dir, SITE)
    sid = int(res.survey_ids[0])
    state.survey_ids[day] = sid
    if day == 0:
        state.survey_id = sid
    return sid


def stage_floorplan(state: DemoState) -> list[str]:
    """The site cloud (from the day-0 map, else back-projected) and its floor plan, stored in the site."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.mapping.siteclouds import refresh_floorplans

    with SiteStore.open(state.data_dir, SITE) as store:
        return refresh_floorplans(store)


def stage_align(state: DemoState, day: int, params: Any = None, builder: str = "quick",
                progress: Callable[[str], None] | None = None, map_progress: Any = None) -> dict:
    """`dungeon align` of day ``day`` (not published: Table 1 scores it against day 0 alone); its error."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.mapping.align import align_survey, transform_error

    sid = state.survey_ids.get(day)
    if sid is None:
        raise StageUnavailable(f"day {day} was not ingested")
    with SiteStore.open(state.data_dir, SITE) as store:
        res = align_survey(store, sid, params=params, builder=builder, use_wifi=True, publish=False,
                           extend_site=False, progress=progress, map_progress=map_progress)
    est = np.asarray(res["transform"], float)
    rot, trans = transform_error(est, true_own_to_site(state, day))
    state.aligned[day] = {
        "survey": sid, "rotation_error_deg": rot, "translation_error_m": trans, "yaw_deg": res["yaw_deg"],
        "fitness": res["fitness"], "rmse_m": res["rmse"], "decided_by": res["decided_by"],
        "wifi_residual_m": res["wifi_residual_m"], "builder": builder, "transform": est.tolist(),
    }
    return state.aligned[day]


def _localize(table, scans: list[dict], refs: dict[str, np.ndarray], times: np.ndarray) -> dict:
    from dungeon.evaluation.metrics import summarize
    from dungeon.localize.knn import best_localizer, paper_localizer

    out = {}
    for name, loc in (("paper 1-NN", paper_localizer()), ("best", best_localizer())):
        est = loc.fit(table).predict(scans)
        pos = np.array([e.position if e.known else (np.nan, np.nan, np.nan) for e in est], float)
        for ref_name, ref in refs.items():
            s = summarize(pos, ref)
            s["errors_3d"] = np.linalg.norm(pos - ref, axis=1)
            s["times"] = times
            out[name if ref_name == "main" else f"{name} vs true pos."] = s
    return out


def stage_localize(state: DemoState, day: int) -> dict:
    """Localize a day's scans against the published (day-0) site; Table 1 statistics per localizer.

    With the day ingested, its fingerprints are the queries; their reference positions are the
    day's own survey in the site frame when aligned, else the simulator's truth. Without it, the
    day's fresh CSV scans are scored against the truth.
    """
    from dungeon.fingerprints.store import SiteStore
    from dungeon.recordings.base import get_reader

    sid = state.survey_ids.get(day)
    with SiteStore.open(state.data_dir, SITE, readonly=True) as store:
        table = store.load_table()
        queries = store.load_table(survey_id=sid) if sid is not None else None
        survey = store.survey(sid) if sid is not None else None
    if queries is not None and len(queries):
        heard = ~np.all(np.isnan(queries.rssi), axis=1)
        q = queries.subset(np.flatnonzero(heard))
        scans = _as_scans(q)
        approx = q.times - float(survey["clock_offset_s"] or 0.0) - _phone_minus_true(state, day)
        truth = true_scan_positions(state, day, scans, approx)
        if survey["frame"] == "site":
            refs = {"main": q.positions, "truth": truth}
            state.reference[day] = REF_ALIGNED
        else:
            refs = {"main": truth}
            state.reference[day] = REF_TRUTH
        if day in state.aligned:
            state.aligned[day]["fingerprint_error_m"] = float(np.nanmedian(np.linalg.norm(q.positions - truth, axis=1)))
        times = q.times
    else:
        cap = get_reader("wifi-csv").read(state.scenario.day(day).wifi_csv, tz=TZ)
        scans = [s.as_dict() for s in cap.scans if s.readings]
        times = np.array([s.time for s in cap.scans if s.readings])
        refs = {"main": true_scan_positions(state, day, scans, times - _phone_minus_true(state, day))}
        state.reference[day] = REF_TRUTH + " (CSV scans)"
    state.results[day] = _localize(table, scans, refs, times)
    return state.results[day]


def stage_report(state: DemoState, folder: Path) -> Path:
    """Write the report folder (dungeon.evaluation.report) with one row per (day, localizer)."""
    from dungeon.evaluation.report import write_report

    rows, errors = [], {}
    for day, res in sorted(state.results.items()):
        for name, s in res.items():
            cfg = f"day {day} {name}"
            rows.append({k: v for k, v in s.items() if k not in ("errors_3d", "times")} | {"config": cfg})
            errors[cfg] = s["errors_3d"]
    stages = [{k: v for k, v in s.items() if k != "trace"} for s in state.stages]
    path = write_report(folder, rows, errors, title="Simulated DungeonAssistant scenario: error by day",
                        extra={"stages": stages, "seed": state.seed, "reference": state.reference,
                               "mapping": state.mapped, "alignment": state.aligned})
    if state.map_dir is not None and (state.map_dir / "floorplan.png").is_file():
        shutil.copyfile(state.map_dir / "floorplan.png", Path(path) / "floorplan.png")
    return path


# --------------------------------------------------------------------------- driver
def default_map_config(workers: int | None = None) -> Any:
    """Demo mapping settings: the pipeline's defaults with 0.1 m voxels (a few times faster)."""
    from dungeon.mapping.pipeline import MapConfig, with_overrides

    return with_overrides(MapConfig(), voxel_m=0.1, cloud_voxel_m=0.1, site_voxel_m=0.1, workers=workers)


def default_align_params(min_fitness: float = 0.3) -> Any:
    """Demo alignment settings: the library's, but accepting ICP fitness >= 0.3.

    A 2-minute test walk in the 100 m x 80 m floor leaves parts of its cloud outside the 8-minute
    survey's, so a right alignment scores fitness 0.3-0.5 (measured: 1 deg / 0.9 m off at 0.46).
    The WiFi-residual limit stays at 10 m: by day 10 the radio has changed so much that the WiFi
    vote is unreliable (with a 20 m limit it picked a corridor-shifted alignment, 12.6 m off), so
    day 10 is refused and scored against the true positions instead.
    """
    from dungeon.mapping.align import AlignParams

    return AlignParams(min_fitness=min_fitness)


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
    lidar: bool = True,
    map_config: Any = None,
    align_params: Any = None,
    cloud: str = "quick",
) -> dict:
    """Run every stage; returns a JSON-ready summary (per-day Table 1, mapping, alignment, stages).

    Default: an Equad-like 100 m x 80 m floor, an 8-minute survey and 2-minute test walks with
    camera records at 3 fps; day 0 mapped with 0.1 m voxels, later days aligned with clouds
    back-projected from their recorded poses (``cloud="quick"``; ``"map"`` maps them too).
    ``lidar=False`` skips mapping and alignment (the WiFi-only path).
    """
    if align_params is None and lidar:
        align_params = default_align_params()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from dungeon.simulate.realism import EQUAD_LIKE

    building = dict(EQUAD_LIKE) if building is None else building
    work = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="dungeon-demo-"))
    work.mkdir(parents=True, exist_ok=True)
    days = sorted({0, *[int(d) for d in days]})
    state = DemoState(work=work, data_dir=work / "data", seed=seed, days=days)
    state.data_dir.mkdir(exist_ok=True)

    def say(msg: str) -> None:
        if console is not None and not quiet:
            console.print(msg)

    t0 = time.perf_counter()
    prog = Progress(SpinnerColumn(), TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=console, transient=True, disable=console is None or quiet)
    tasks: dict[str, int] = {}

    def bar(what: str, done: int, total: int) -> None:
        if what not in tasks:
            tasks[what] = prog.add_task(f"simulate {what}", total=total)
        else:
            prog.advance(tasks[what], done)

    def ingest_bar(prefix: str) -> Callable[[str, int, int], None]:
        def cb(what: str, done: int, total: int) -> None:
            key = f"{prefix} {what}"
            if key not in tasks:
                tasks[key] = prog.add_task(key, total=total)
            prog.update(tasks[key], completed=done, total=total)
        return cb

    def map_bars(prefix: str) -> Callable[[str, int], Callable[[int], None]]:
        def start(stage: str, total: int) -> Callable[[int], None]:
            task = prog.add_task(f"{prefix}: {stage}", total=max(int(total), 1))
            return lambda n=1: prog.advance(task, n)
        return start

    def lidar_off() -> None:
        raise StageUnavailable("--no-lidar")

    with prog:
        ok, _ = _stage(state, "simulate", lambda: stage_simulate(state, minutes, test_minutes, fps, bar, building), say)
        if not ok:
            return _summary(state, t0, None)
        cfg = map_config if map_config is not None else (default_map_config() if lidar else None)
        mapped, _ = _stage(state, "map day 0 (LiDAR)",
                           (lambda: stage_map(state, cfg, map_bars("map day 0"))) if lidar else lidar_off, say)
        traj = state.map_dir if mapped else None
        ok, _ = _stage(state, "ingest day 0", lambda: stage_ingest(state, ingest_bar("ingest day 0"), 0, traj), say)
        if not ok and traj is not None:  # the corrected trajectory was refused: fall back to the raw poses
            say("[yellow]ingest day 0 again with the raw ARKit poses[/]")
            state.stages[-1]["stage"] = "ingest day 0 (corrected trajectory)"
            ok, _ = _stage(state, "ingest day 0", lambda: stage_ingest(state, ingest_bar("ingest day 0 (raw)"), 0), say)
        if ok:
            if lidar:
                fp = prog.add_task("site floor plan", total=None)
                _stage(state, "floor plan", lambda: stage_floorplan(state), say)
                prog.update(fp, total=1, completed=1)
            for d in days[1:]:
                _stage(state, f"ingest day {d}", lambda d=d: stage_ingest(state, ingest_bar(f"ingest day {d}"), d), say)
                if lidar:
                    at = prog.add_task(f"align day {d}", total=None)

                    def step(msg: str, at=at, d=d) -> None:
                        prog.update(at, description=f"align day {d}: {msg}")

                    _stage(state, f"align day {d} (LiDAR)",
                           lambda d=d, step=step: stage_align(state, d, align_params, cloud, step,
                                                              map_bars(f"map day {d}")), say)
                    prog.update(at, total=1, completed=1, description=f"align day {d}")
                t = prog.add_task(f"localize day {d}", total=1)
                _stage(state, f"localize day {d}", lambda d=d: stage_localize(state, d), say)
                prog.update(t, completed=1)
    report = None
    if state.results:
        _, report = _stage(state, "report", lambda: stage_report(state, work / "report"), say)
    return _summary(state, t0, report)


def core_failures(res: dict) -> list[dict]:
    """The failed stages that the WiFi evaluation needs (simulate, ingest day 0, localize)."""
    return [s for s in res["stages"] if s["status"] == "failed"
            and (s["stage"] in CORE or s["stage"].startswith("localize"))]


def _summary(state: DemoState, t0: float, report: Path | None) -> dict:
    table = {}
    for day, res in sorted(state.results.items()):
        table[day] = {name: {k: v for k, v in s.items() if k not in ("errors_3d", "times")} for name, s in res.items()}
    stages = [{k: v for k, v in s.items() if k != "trace"} for s in state.stages]
    res = {
        "work": str(state.work), "data_dir": str(state.data_dir), "site": SITE,
        "report": None if report is None else str(report),
        "seconds": round(time.perf_counter() - t0, 1), "stages": stages, "table1": table,
        "reference": dict(state.reference), "mapping": state.mapped, "alignment": state.aligned,
        "paper_median_m": {"1": 3.48, "2": 3.24, "10": 11.02},
    }
    missing = [d for d in state.days[1:] if d not in state.results]
    res["ok"] = not core_failures(res) and not missing and any(s["stage"] == "simulate" and s["status"] == "ok"
                                                                for s in stages)
    return res


def _f(v: Any, nd: int = 2) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def print_result(res: dict, out) -> None:
    """Print the stage status, the mapping and alignment errors and the paper's Table 1 per day."""
    from rich.table import Table

    st = Table(title="demo stages")
    st.add_column("stage")
    st.add_column("status")
    st.add_column("seconds / detail")
    colour = {"ok": "green", "skipped": "yellow", "failed": "red"}
    for s in res["stages"]:
        detail = str(s.get("seconds", "")) if s["status"] == "ok" else s.get("detail", "")
        st.add_row(s["stage"], f"[{colour.get(s['status'], 'white')}]{s['status']}[/]", detail)
    out.print(st)
    m = res["mapping"].get(0) or res["mapping"].get("0")
    if m:
        t = Table(title="LiDAR mapping of day 0 (against the simulator's true trajectory)")
        t.add_column("")
        t.add_column("raw ARKit poses", justify="right")
        t.add_column("corrected (dungeon map)", justify="right")
        t.add_row("trajectory ATE (m, RMSE after rigid fit)", _f(m["ate_raw_m"], 3), _f(m["ate_corrected_m"], 3))
        if "fingerprint_error_raw_m" in m:
            t.add_row("fingerprint position error (m, median)", _f(m["fingerprint_error_raw_m"], 3),
                      _f(m["fingerprint_error_corrected_m"], 3))
        t.caption = (f"{m['frames_used']} of {m['frames']} frames, {m['fragments']} fragments, "
                     f"{m['loops_accepted']}/{m['loop_candidates']} loops kept, {m['seconds']} s")
        out.print(t)
    if res["alignment"]:
        t = Table(title="alignment of later days into the site frame (against truth/transform.json)")
        for c in ("day", "rotation err (deg)", "translation err (m)", "fitness", "RMSE (m)", "decided by",
                  "fingerprints vs truth (m, median)"):
            t.add_column(c, justify="right")
        for day, a in res["alignment"].items():
            t.add_row(str(day), _f(a["rotation_error_deg"]), _f(a["translation_error_m"]), _f(a["fitness"], 3),
                      _f(a["rmse_m"], 3), a["decided_by"], _f(a.get("fingerprint_error_m")))
        out.print(t)
    for day, cfgs in res["table1"].items():
        ref = res["reference"].get(day, res["reference"].get(str(day), ""))
        t = Table(title=f"Table 1, day {day}: 3-D error against the day-0 survey (m)",
                  caption=f"reference positions: {ref}")
        t.add_column("localizer")
        t.add_column("n", justify="right")
        for c in ("Mean", "Std", "Median", "Max", "Min", "25th", "75th"):
            t.add_column(c, justify="right")
        for name, s in cfgs.items():
            t.add_row(name, str(s["n"]), *[_f(s[k + "_3d"]) for k in ("mean", "std", "median", "max", "min", "p25", "p75")])
        out.print(t)
    if res["report"]:
        out.print(f"report: {res['report']}")
    out.print(f"work folder: {res['work']} ({res['seconds']} s)")
