"""A multi-day scenario: the survey on day 0 and test walks on later days, with ground truth.

``simulate_scenario(out, seed, days, minutes)`` writes ``out/dayNN/`` per day, each with one
``WiFiCapture_*.csv``, one MultiScan recording folder and ``truth/``:

* ``trajectory.jsonl``: true camera positions, original layout (epoch ns, location in the
  recording's own ARKit frame, y up), one row per camera record in order; ``timestamp`` is the
  frame's time on the iPad's wall clock (what the recording states and `dungeon map` writes, so a
  map pairs with it by time), ``utc_timestamp`` the true UTC (off by ``clock.json``'s iPad offset);
* ``poses.npz``: ``times_ns`` (true UTC), ``uptime_ns``, ``true_c2w`` and ``reported_c2w``
  (N, 4, 4) in the ARKit frame, ``pos_building`` (N, 3);
* ``transform.json``: ``arkit_to_building`` 4x4 (row-major) from the recording's ARKit frame to
  the building frame (z up);
* ``clock.json``: the phone and iPad clock offsets (and boot times);
* ``aps.json``: every radio that day; ``walls.json``: the wall map; ``building.json``: parameters;
* ``lidar_start.txt`` (beside the recording, only for 3D Scanner App and Stray Scanner, which record
  no date): what the surveyor notes when starting the LiDAR recording, the WiFi phone's clock to
  the whole second with its UTC offset (ISO 8601), as ``dungeon ingest --lidar-start`` takes it;
* ``scans.npz`` (extra): each fresh WiFi scan's true time, building-frame position (at the scan's
  end, ``pos_building``; where its heard RSSI was generated, the 2.4 GHz sweep 1.65 s and 5 GHz
  0.7 s earlier, averaged over its readings: ``pos_building_rssi``) and RSSI.

Deterministic for a seed: every random draw comes from generators seeded by (seed, day, purpose).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable, Iterable
from zoneinfo import ZoneInfo

import numpy as np

from dungeon.config import DEFAULT_TZ
from dungeon.config import Config, setting
from dungeon.errors import ConfigError, NotFoundError
from dungeon.simulate.building import Building, BuildingParams, make_building
from dungeon.simulate.phone import PhoneDay, write_phone_day, write_walk_log
from dungeon.simulate.radio import RadioMap, RadioParams, make_radio_map, radio_params_json
from dungeon.simulate.walker import Walk, WalkParams, simulate_walk, surveyed_edges
from dungeon.simulate.writers import recording_id, scan_times, write_multiscan, write_wifi_csv

DEFAULT_START = "2023-12-06 22:25:14"


@dataclass
class DayOutput:
    """What one simulated day wrote."""

    day: int
    folder: Path
    wifi_csv: Path
    recording: Path
    truth: Path
    frames: int
    scans: int
    path_xy: np.ndarray | None = None  # (N, 2) the true walk, building frame
    lidar_start: str | None = None  # the surveyor's note of the LiDAR start (apps without a date), ISO 8601


@dataclass
class Scenario:
    """A written scenario: its building, day-0 radio map and per-day outputs."""

    out: Path
    seed: int
    building: Building
    radio: RadioMap
    days: list[DayOutput] = field(default_factory=list)
    phone_days: list[PhoneDay] = field(default_factory=list)  # phone-only walks (dungeon.simulate.phone)

    def phone_day(self, d: int) -> PhoneDay:
        """The phone-only walk of day ``d``."""
        for x in self.phone_days:
            if x.day == d:
                return x
        raise NotFoundError(f"the scenario has no phone walk on day {d} (phone days: "
                            f"{[x.day for x in self.phone_days]})", field="phone_days")

    def day(self, d: int) -> DayOutput:
        """The output of day ``d``."""
        for x in self.days:
            if x.day == d:
                return x
        raise NotFoundError(f"the scenario has no day {d} (days: {[x.day for x in self.days]})", field="day")


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=1)
    os.replace(tmp, path)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text)
    os.replace(tmp, path)


@dataclass
class WifiWalk:
    """One day's walk and WiFi scans in memory (what the writers turn into files)."""

    walk: Walk
    frame_times: np.ndarray  # true UTC s of each camera frame
    scan_times: np.ndarray  # true UTC s of each fresh scan
    scan_pos: np.ndarray  # (S, 3) building frame
    radio: RadioMap
    rssi: np.ndarray  # (S, R) dBm, NaN = not heard
    ipad_off: float
    phone_off: float
    ipad_boot: float
    phone_boot: float
    w0: float
    w1: float
    dwell: np.ndarray  # (R,) seconds before the scan's end at which each radio was heard
    rssi_pos: np.ndarray | None = None  # (S, 3) building frame: mean of where each scan's heard RSSI was generated


def wifi_walk(
    building: Building, radio0: RadioMap, seed: int, day: int, minutes: float, walk_params: WalkParams,
    start_epoch: float, device_offset_db: float = 0.0, rng: np.random.Generator | None = None,
    allowed: frozenset[tuple[int, int]] | None = None,
) -> WifiWalk:
    """Simulate one day's walk, clocks and WiFi scans without writing anything.

    ``allowed``: corridor edges the route keeps to where it can (:func:`walker.plan_route`)."""
    rng = rng if rng is not None else np.random.default_rng([seed, day, 1])
    walk: Walk = simulate_walk(building, minutes, np.random.default_rng([seed, day, 2]), walk_params,
                               allowed=allowed)
    T = start_epoch + walk.t
    # clocks: the iPad's and the phone's wall clocks are off the true time by known amounts
    ipad_off = float(rng.normal(0.0, 0.3))
    phone_off = float(rng.normal(0.0, 1.0))
    ipad_boot = start_epoch - float(rng.uniform(2e4, 8e5))
    phone_boot = start_epoch - float(rng.uniform(2e4, 8e5))
    # WiFi: the phone starts a few seconds before the iPad and stops after it
    w0 = start_epoch - float(rng.uniform(2.0, 8.0))
    w1 = T[-1] + float(rng.uniform(2.0, 5.0))
    st = scan_times(w0, w1, rng)
    radio = radio0.on_day(day, building, seed)
    # a scan sweeps the 2.4 GHz channels first, then 5 GHz: each radio is heard at its own moment
    is5 = radio.freqs >= 5000
    drng = np.random.default_rng([seed, day, 6])
    dwell = np.where(is5, drng.uniform(0.0, 1.4, len(is5)), drng.uniform(1.5, 1.8, len(is5)))

    def at(times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tt = np.clip(times, T[0], T[-1])
        pos = np.stack([np.interp(tt, T, walk.pos_b[:, k]) for k in range(3)], 1)
        ahead = np.stack([np.interp(np.clip(tt + 0.5, T[0], T[-1]), T, walk.pos_b[:, k]) for k in range(2)], 1)
        d = ahead - pos[:, :2]
        return pos, np.arctan2(d[:, 1], d[:, 0])

    spos, _ = at(st)
    p24, h24 = at(st - 1.65)
    p5, h5 = at(st - 0.7)
    mean = np.where(is5[None], radio.mean_rssi(p5, building, heading=h5), radio.mean_rssi(p24, building, heading=h24))
    mean = mean + radio.slow_change(st, np.random.default_rng([seed, day, 8]))
    rssi = radio.scan(mean, np.random.default_rng([seed, day, 3]), device_offset_db)
    heard5 = (~np.isnan(rssi) & is5[None]).sum(1)[:, None]
    heard24 = (~np.isnan(rssi) & ~is5[None]).sum(1)[:, None]
    rssi_pos = np.where(heard5 + heard24 > 0, (heard24 * p24 + heard5 * p5) / np.maximum(heard5 + heard24, 1), spos)
    return WifiWalk(walk, T, st, spos, radio, rssi, ipad_off, phone_off, ipad_boot, phone_boot, w0, w1, dwell, rssi_pos)


def simulate_day(
    out: Path,
    day: int,
    building: Building,
    radio0: RadioMap,
    seed: int,
    minutes: float,
    walk_params: WalkParams,
    start_epoch: float,
    tz: str = DEFAULT_TZ,
    full_width: bool = True,
    device_offset_db: float = 0.0,
    progress: Callable[[int], None] | None = None,
    allowed: frozenset[tuple[int, int]] | None = None,
    phone_log: bool = False,
    lidar_app: str = "multiscan",
) -> DayOutput:
    """Simulate and write one day's walk (WiFi CSV, the LiDAR app's recording folder, truth/; with
    ``phone_log`` also the phone's WiFi + IMU as a GetSensorData ``logfile_*.txt``).

    ``lidar_app``: the recording's format (:data:`dungeon.simulate.lidar_apps.LIDAR_APPS`); the
    walk, clocks and WiFi are the same whichever app is written."""
    rng = np.random.default_rng([seed, day, 1])
    folder = out / f"day{day:02d}"
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    truth = folder / "truth"
    truth.mkdir()
    w = wifi_walk(building, radio0, seed, day, minutes, walk_params, start_epoch, device_offset_db, rng, allowed)
    walk, T, st, spos, radio, rssi = w.walk, w.frame_times, w.scan_times, w.scan_pos, w.radio, w.rssi
    ipad_off, phone_off, ipad_boot, phone_boot, w0, w1 = w.ipad_off, w.phone_off, w.ipad_boot, w.phone_boot, w.w0, w.w1
    uptime_ns = np.round((T - ipad_boot) * 1e9).astype(np.int64)
    unix_s = np.floor(T + ipad_off + 0.002).astype(np.int64)
    csv_path, ticks = write_wifi_csv(
        folder, w0, w1, st, rssi, radio.bssids, radio.ssids, radio.freqs, rng, tz=tz,
        phone_clock_offset_s=phone_off, phone_boot_epoch=phone_boot, full_width=full_width,
        tick_rng=np.random.default_rng([seed, day, 5]), dwell=w.dwell,
    )
    if day > 0 or phone_log:  # the walker's phone IMU (dungeon.simulate.imu)
        from dungeon.simulate.imu import imu_path, phone_imu, write_ms_imu

        north = float(np.random.default_rng([seed, 8]).uniform(0.0, 360.0))
        imu = phone_imu(T, walk.pos_b, np.random.default_rng([seed, day, 7]), north_deg=north)
        if day > 0:  # test walks: beside the capture, MS trace rows
            write_ms_imu(imu_path(csv_path), imu, clock_offset_s=phone_off)
        if phone_log:  # the same phone's WiFi + IMU as a GetSensorData log (a survey with two store apps)
            write_walk_log(folder, day, w, imu, seed, north, np.ones(len(st), dtype=bool), tz=tz)
    arkit = {"rates": walk_params.arkit.rates(), "counts": _event_counts(walk.events),
             "events": "truth/arkit_events.json (beside the recording, not part of the app's format)"}
    depth_rng = np.random.default_rng([seed, day, 4])
    if lidar_app == "multiscan":
        rid = recording_id(start_epoch + ipad_off, tz, rng)
        import uuid

        device_id = str(uuid.UUID(bytes=np.random.default_rng([seed, 99]).bytes(16), version=4)).upper()
        rec = write_multiscan(
            folder, rid, uptime_ns, unix_s, walk.reported_c2w, walk.pos_b, walk.rot_b, building,
            depth_rng, walk_params.fps, device_id, progress=progress, arkit=arkit)
    else:
        rec = _write_lidar_app(lidar_app, folder, seed, day, uptime_ns, walk, building, depth_rng, walk_params.fps,
                               progress, arkit)
        rid = rec.name
        # the app records no date: the surveyor reads the WiFi phone's clock on pressing record
        noted = datetime.fromtimestamp(np.floor(T[0] + phone_off), tz=ZoneInfo(tz)).isoformat()
        _write_text(folder / "lidar_start.txt", noted + "\n")
    # --- truth ---
    times_ns = np.round(T * 1e9).astype(np.int64)
    ipad_ns = np.round((T + ipad_off) * 1e9).astype(np.int64)
    with open(truth / "trajectory.jsonl", "w") as fh:
        for tn, un, p in zip(ipad_ns, times_ns, walk.true_c2w[:, :3, 3]):
            fh.write(json.dumps({"timestamp": int(tn), "utc_timestamp": int(un), "location": [float(v) for v in p]}) + "\n")
    np.savez_compressed(
        truth / "poses.npz", times_ns=times_ns, uptime_ns=uptime_ns, true_c2w=walk.true_c2w,
        reported_c2w=walk.reported_c2w, pos_building=walk.pos_b,
    )
    np.savez_compressed(
        truth / "scans.npz", times=st, pos_building=spos, pos_building_rssi=w.rssi_pos, rssi=rssi, bssids=np.array(radio.bssids),
        tick_times=ticks.tick_times, tick_scan=ticks.scan_index,
    )
    _write_json(truth / "transform.json", {
        "arkit_to_building": walk.arkit_to_building.tolist(),
        "from": "the recording's ARKit world frame (metres, y up)",
        "to": "building frame (metres, z up); walls.json and aps.json are in it",
        "recording": rid,
    })
    _write_json(truth / "clock.json", {
        "ipad_clock_minus_true_s": ipad_off,
        "phone_clock_minus_true_s": phone_off,
        "phone_minus_ipad_s": phone_off - ipad_off,
        "ipad_boot_epoch_s": ipad_boot,
        "phone_boot_epoch_s": phone_boot,
        "recording_start_true_epoch_s": float(T[0]),
        **({} if lidar_app == "multiscan" else {"lidar_app": lidar_app}),
        "timezone": tz,
        "note": "uptime_ns = (true - ipad_boot) * 1e9; timestamp_unix = floor(true + ipad offset); "
        "write_time = local(true + phone offset); csv time = (last seen true + phone offset - phone_boot) us",
    })
    _write_json(truth / "arkit_events.json", {
        "note": "what the simulated ARKit did: times in seconds from the first true frame (t_s) and true UTC "
        "(utc_s); 'frame' indexes the true frames before drops, 'record' the camera records (-1 if dropped)",
        "rates": walk_params.arkit.rates(), "counts": _event_counts(walk.events), "drift": walk.drift,
        "events": _events_with_records(walk.events, walk.t, start_epoch),
    })
    _write_json(truth / "aps.json", {"day": day, "radios": radio.aps_json(building)})
    _write_json(truth / "walls.json", building.wall_map())
    _write_json(truth / "building.json", {**building.to_json(), "radio": radio_params_json(radio.params),
                                          "walk": walk_params.as_dict(), "seed": seed, "day": day})
    return DayOutput(day, folder, csv_path, rec, truth, len(T), len(st), walk.pos_b[:, :2],
                     lidar_start=None if lidar_app == "multiscan" else noted)


def simulate_phone_walk(out: Path, day: int, building: Building, radio0: RadioMap, seed: int, minutes: float,
                        walk_params: WalkParams, start_epoch: float, *, fmt: str = "getsensordata",
                        tz: str = DEFAULT_TZ, allowed: frozenset[tuple[int, int]] | None = None) -> PhoneDay:
    """Simulate and write one phone-only walk of day ``day`` (:mod:`dungeon.simulate.phone`: no LiDAR)."""
    w = wifi_walk(building, radio0, seed, day, minutes, walk_params, start_epoch, 0.0,
                  np.random.default_rng([seed, day, 21]), allowed)
    return write_phone_day(out, day, building, w, seed, fmt=fmt, tz=tz)


def _write_lidar_app(app: str, folder: Path, seed: int, day: int, uptime_ns: np.ndarray, walk: Walk, building: Building,
                     depth_rng: np.random.Generator, fps: float, progress: Callable[[int], None] | None,
                     arkit: dict) -> Path:
    """An App Store LiDAR app's export of the walk (no wall clock): 3D Scanner App or Stray Scanner."""
    from dungeon.simulate.lidar_apps import LIDAR_APPS, write_3dscannerapp, write_strayscanner

    if app == "3dscannerapp":
        return write_3dscannerapp(folder, f"scan_day{day:02d}", uptime_ns, walk.reported_c2w, walk.pos_b, walk.rot_b,
                                  building, depth_rng, fps, progress=progress, arkit=arkit)
    if app == "strayscanner":  # the app names a dataset by 5 random bytes in hex
        name = np.random.default_rng([seed, day, 9]).bytes(5).hex()
        return write_strayscanner(folder, name, uptime_ns, walk.reported_c2w, walk.pos_b, walk.rot_b, building,
                                  depth_rng, fps, progress=progress, imu_rng=np.random.default_rng([seed, day, 10]))
    raise ConfigError(f"unknown LiDAR app {app!r}: expected one of {', '.join(LIDAR_APPS)}", field="lidar_app")


def _event_counts(events: list[dict]) -> dict:
    out: dict[str, int] = {}
    for e in events:
        out[e["kind"]] = out.get(e["kind"], 0) + 1
    return out


def _events_with_records(events: list[dict], record_t: np.ndarray, start_epoch: float) -> list[dict]:
    """Events with their true UTC time and the camera record they fall on (-1: that frame was dropped)."""
    out = []
    for e in events:
        k = int(np.searchsorted(record_t, e["t_s"]))
        hit = k < len(record_t) and abs(record_t[k] - e["t_s"]) < 1e-9
        out.append({**e, "utc_s": start_epoch + e["t_s"], "record": k if hit else -1})
    return out


def day_start(t0: float, seed: int, day: int) -> float:
    """True UTC start of day ``day``'s walk: day 0 at ``t0``, later days +-3 h around the same time."""
    if day == 0:
        return t0
    rng = np.random.default_rng([seed, day, 0])
    return t0 + day * 86400.0 + float(rng.uniform(-3 * 3600, 3 * 3600))


@dataclass(frozen=True)
class ScenarioParams(Config):
    """What a scenario covers: seed, days, walk lengths, clocks and row format."""

    seed: int = setting(7, help="random seed (same seed, same files)")
    days: tuple[int, ...] = setting((0, 1, 2, 10), help="days to simulate; day 0 is the survey")
    minutes: float = setting(5.0, help="length of the day-0 survey walk (minutes)", gt=0, le=120)
    test_minutes: float | None = setting(None, help="length of later test walks (minutes; default: minutes)",
                                         gt=0, le=120, optional=True)
    tz: str = setting(DEFAULT_TZ, help="time zone of the phone's write_time and of the recording id")
    start: str = setting(DEFAULT_START, help="local start time of day 0 (YYYY-MM-DD HH:MM:SS)")
    full_width: bool = setting(True, help="17-value WiFi rows (Android SDK >= 33); False writes 12")
    later_walks: str = setting("anywhere", choices=("anywhere", "surveyed"),
                               help="where later walks go: any corridor, or those the day-0 survey walked "
                               "(a re-survey or test walk of the mapped part)")
    phone_days: tuple[int, ...] = setting((), help="days with a phone-only walk (WiFi + IMU, no LiDAR; "
                                          "out/phoneNN/, dungeon.simulate.phone)")
    phone_format: str = setting("getsensordata", choices=("getsensordata", "ms-trace"),
                                help="the phone-only walks' log format")
    phone_log: bool = setting(False, help="also write each LiDAR day's phone WiFi + IMU as a GetSensorData log "
                              "beside the CSV (the WiFi side of a survey with two store apps)")
    lidar_app: str = setting("multiscan", choices=("multiscan", "3dscannerapp", "strayscanner"),
                             help="the LiDAR app whose export format the recordings are written in (MultiScan "
                             "folders; 3D Scanner App and Stray Scanner exports carry no wall-clock date)")

    def validate(self) -> None:
        """Bounds, whole non-negative days, a known time zone and a parseable start."""
        super().validate()
        if not self.days or any(int(d) != d or d < 0 for d in self.days):
            raise ConfigError(f"days must be non-negative whole days, got {list(self.days)}", field="days")
        if any(int(d) != d or d < 1 for d in self.phone_days):
            raise ConfigError(f"phone_days must be whole days after the survey, got {list(self.phone_days)}",
                              field="phone_days")
        self.start_epoch()

    def start_epoch(self) -> float:
        """True UTC seconds of day 0's start."""
        try:
            zone = ZoneInfo(self.tz)
        except Exception as exc:  # noqa: BLE001
            raise ConfigError(f"unknown timezone {self.tz!r}", field="tz") from exc
        try:
            return datetime.strptime(self.start, "%Y-%m-%d %H:%M:%S").replace(tzinfo=zone).timestamp()
        except ValueError as exc:
            raise ConfigError(f"start must be 'YYYY-MM-DD HH:MM:SS', got {self.start!r}", field="start") from exc


def simulate_scenario(
    out: str | Path,
    seed: int = 7,
    days: Iterable[int] = (0, 1, 2, 10),
    minutes: float = 5.0,
    test_minutes: float | None = None,
    building: BuildingParams | dict | None = None,
    radio: RadioParams | dict | None = None,
    walk: WalkParams | dict | None = None,
    tz: str = DEFAULT_TZ,
    start: str = DEFAULT_START,
    full_width: bool = True,
    progress: Callable[[str, int, int], None] | None = None,
    later_walks: str = "anywhere",
    phone_days: Iterable[int] = (),
    phone_format: str = "getsensordata",
    phone_minutes: float | None = None,
    phone_log: bool = False,
    lidar_app: str = "multiscan",
) -> Scenario:
    """Write the day-0 survey and later test walks under ``out/dayNN/`` and phone-only walks under
    ``out/phoneNN/`` (``phone_minutes`` long, default ``test_minutes``); deterministic for seed."""
    out = Path(out)
    try:
        days = sorted({int(d) for d in days})
    except (TypeError, ValueError):
        raise ConfigError(f"days must be whole days, got {days!r}", field="days") from None
    sp = ScenarioParams(seed=seed, days=tuple(days), minutes=minutes, test_minutes=test_minutes, tz=tz,
                        start=start, full_width=full_width, later_walks=later_walks,
                        phone_days=tuple(sorted({int(d) for d in phone_days})), phone_format=phone_format,
                        phone_log=phone_log, lidar_app=lidar_app)
    bp = building if isinstance(building, BuildingParams) else BuildingParams.from_overrides({"seed": seed, **(building or {})})
    rp = radio if isinstance(radio, RadioParams) else RadioParams.from_overrides(radio)
    wp = walk if isinstance(walk, WalkParams) else WalkParams.from_overrides(walk)
    t0 = sp.start_epoch()
    b = make_building(bp)
    rm = make_radio_map(b, rp, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    sc = Scenario(out=out, seed=seed, building=b, radio=rm)
    tm = minutes if test_minutes is None else test_minutes
    for d in days:
        start_d = day_start(t0, seed, d)
        mins = minutes if d == 0 else tm
        n_frames = int(mins * 60 * wp.fps)
        cb = None
        if progress is not None:
            progress(f"day {d:02d}", 0, n_frames)
            cb = lambda k, _d=d, _n=n_frames: progress(f"day {_d:02d}", k, _n)  # noqa: E731
        allowed = None
        if d > 0 and sp.later_walks == "surveyed" and sc.days and sc.days[0].day == 0:
            allowed = surveyed_edges(b, sc.days[0].path_xy) or None
        sc.days.append(simulate_day(out, d, b, rm, seed, mins, wp, start_d, tz=tz, full_width=full_width, progress=cb,
                                    allowed=allowed, phone_log=sp.phone_log, lidar_app=sp.lidar_app))
    for d in sp.phone_days:  # phone-only walks: the same corridors as the later LiDAR walks
        allowed = None
        if sp.later_walks == "surveyed" and sc.days and sc.days[0].day == 0:
            allowed = surveyed_edges(b, sc.days[0].path_xy) or None
        if progress is not None:
            progress(f"phone walk day {d:02d}", 0, 1)
        pm = tm if phone_minutes is None else phone_minutes
        sc.phone_days.append(simulate_phone_walk(out, d, b, rm, seed, pm, wp, day_start(t0, seed, d),
                                                 fmt=sp.phone_format, tz=tz, allowed=allowed))
    _write_json(out / "scenario.json", {
        "seed": seed, "days": days, "minutes": minutes, "test_minutes": tm, "timezone": tz, "start": start,
        "later_walks": sp.later_walks, **({} if sp.lidar_app == "multiscan" else {"lidar_app": sp.lidar_app}),
        "folders": [str(x.folder.name) for x in sc.days],
        "phone_days": list(sp.phone_days), "phone_format": sp.phone_format,
        "phone_folders": [str(x.folder.name) for x in sc.phone_days],
    })
    return sc
