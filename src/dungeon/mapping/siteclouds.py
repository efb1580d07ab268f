"""Where the clouds (and trajectories) of a site's surveys come from, and where they are kept.

Decision: clouds live **in the site store as assets** (binary PLY, float32), so a site file is
self-contained and ``dungeon align`` needs nothing but the data dir:

- ``cloud.ply``: the site cloud, site frame (z up);
- ``cloud-<survey_id>.ply``: one survey's cloud in its own frame (z up: its ARKit frame through
  :func:`dungeon.types.arkit_to_site`), ``meta.frame = "own"``.

A survey without a cloud asset gets one from, in order: ``meta["map_dir"]/cloud.ply`` (a
``dungeon map`` output, ARKit frame), else its LiDAR recording folder (any app, ``lidar_source``),
mapped with :func:`dungeon.mapping.pipeline.map_recording` (``builder="map"``, drift-corrected)
or back-projected with the recorded poses by :func:`dungeon.mapping.quickcloud.cloud_from_recording`
(``builder="quick"``). The site cloud is the reference survey's cloud (the first survey in the
site frame with a cloud) through that survey's transform.

Every aligned survey's camera trajectory is kept too, in the site frame: ``trajectory-<id>.json``
(its drift-corrected map trajectory, else its recorded poses), so the map page can replay it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from dungeon.errors import ConfigError, NotFoundError
from dungeon.mapping import quickcloud as qc
from dungeon.types import arkit_to_site

if TYPE_CHECKING:  # pragma: no cover
    from dungeon.fingerprints.store import SiteStore

SITE_CLOUD = "cloud.ply"
BUILDERS = ("quick", "map")


def survey_cloud_name(survey_id: int) -> str:
    """Asset name of a survey's own-frame cloud."""
    return f"cloud-{int(survey_id)}.ply"


def _asset_points(store: "SiteStore", name: str) -> np.ndarray | None:
    try:
        data, _, _ = store.get_asset(name)
    except NotFoundError:
        return None
    return qc.read_ply(data)


def lidar_source(survey: dict) -> Path | None:
    """The LiDAR recording folder (any app) among a survey's sources, if any still exists."""
    from dungeon.recordings.lidar import guess_lidar_format

    paths = [s["path"] for s in survey.get("sources", [])]
    if (survey.get("meta") or {}).get("multiscan"):
        paths.insert(0, survey["meta"]["multiscan"])
    for path in paths:
        p = Path(path)
        if p.exists() and (p.is_dir() or p.suffix == ".jsonl"):
            try:
                guess_lidar_format(p)
                return p
            except Exception:  # noqa: BLE001 - a source that is not a recording
                continue
    return None


def survey_cloud(
    store: "SiteStore", survey_id: int, *, builder: str = "quick", map_root: Path | None = None,
    voxel: float = 0.05, stride: int = 5, progress: Callable[[str], None] | None = None,
    map_progress: Any = None,
) -> np.ndarray:
    """A survey's cloud (M, 3) in its own frame (z up), built and cached as an asset if missing."""
    if builder not in BUILDERS:
        raise ConfigError(f"unknown cloud builder {builder!r}: expected one of {', '.join(BUILDERS)}", field="builder")
    name = survey_cloud_name(survey_id)
    pts = _asset_points(store, name)
    if pts is not None:
        return pts
    s = store.survey(survey_id)
    meta = dict(s.get("meta") or {})
    source: dict[str, Any]
    map_dir = meta.get("map_dir")
    if map_dir and (Path(map_dir) / "cloud.ply").is_file():
        pts = arkit_to_site(qc.read_ply(Path(map_dir) / "cloud.ply"))
        source = {"from": "map_dir", "map_dir": str(map_dir)}
    else:
        folder = lidar_source(s)
        if folder is None:
            raise NotFoundError(
                f"survey {survey_id} has no point cloud: no {name} asset, no meta.map_dir with cloud.ply and no "
                "LiDAR recording among its sources (run `dungeon map` and record its folder)", field="survey")
        if builder == "map":
            from dungeon.mapping.pipeline import map_recording

            out = (map_root or store.path.parent / "maps") / store.site / f"survey-{survey_id}"
            if progress:
                progress(f"mapping survey {survey_id} ({folder.name})")
            res = map_recording(folder, out, progress=map_progress)
            pts = arkit_to_site(qc.read_ply(out / "cloud.ply"))
            meta["map_dir"] = str(res.out)
            store.update_survey(survey_id, meta=meta)
            source = {"from": "map_recording", "map_dir": str(res.out)}
        else:
            from dungeon.recordings.lidar import read_lidar

            if progress:
                progress(f"back-projecting survey {survey_id} depth ({folder.name})")
            rec = read_lidar(folder)
            pts = arkit_to_site(qc.cloud_from_recording(rec, stride=stride, voxel=voxel))
            source = {"from": "quickcloud", "recording": str(folder), "stride": stride}
    store.put_asset(name, qc.ply_bytes(pts), "application/x-ply",
                    meta={"frame": "own", "survey": int(survey_id), "voxel": voxel, **source})
    return pts


def reference_survey(store: "SiteStore") -> dict:
    """The survey that defines the site frame: the first one in the site frame with a cloud source."""
    for s in store.surveys():
        if s["frame"] != "site":
            continue
        has_asset = True
        try:
            store.get_asset(survey_cloud_name(s["id"]))
        except NotFoundError:
            has_asset = False
        md = (s.get("meta") or {}).get("map_dir")
        if has_asset or (md and (Path(md) / "cloud.ply").is_file()) or lidar_source(s) is not None:
            return s
    raise NotFoundError(
        f"site {store.site!r} has no cloud: no {SITE_CLOUD} asset and no site-frame survey with a recording",
        field="site")


def site_cloud(store: "SiteStore", **kw: Any) -> np.ndarray:
    """The site cloud (M, 3), site frame; built from the reference survey and cached if missing."""
    pts = _asset_points(store, SITE_CLOUD)
    if pts is not None:
        return pts
    ref = reference_survey(store)
    own = survey_cloud(store, ref["id"], **kw)
    t = np.asarray(ref["transform"], float) if ref.get("transform") else np.eye(4)
    pts = own @ t[:3, :3].T + t[:3, 3]
    store.put_asset(SITE_CLOUD, qc.ply_bytes(pts), "application/x-ply",
                    meta={"frame": "site", "from_survey": int(ref["id"])})
    return pts


def extend_site_cloud(store: "SiteStore", points_site: np.ndarray, *, voxel: float = 0.05,
                      from_survey: int | None = None) -> np.ndarray:
    """Add aligned points (site frame) to the site cloud (voxel-averaged); the new cloud."""
    acc = qc.VoxelAccumulator(voxel)
    acc.add(site_cloud(store))
    acc.add(np.asarray(points_site, float))
    pts = acc.points()
    _, _, meta = store.get_asset(SITE_CLOUD)
    merged = sorted(set(meta.get("merged_surveys", [])) | ({int(from_survey)} if from_survey is not None else set()))
    store.put_asset(SITE_CLOUD, qc.ply_bytes(pts), "application/x-ply", meta={**meta, "merged_surveys": merged})
    return pts


def refresh_floorplans(store: "SiteStore", points_site: np.ndarray | None = None, px_per_m: float = 10.0) -> list[str]:
    """Rebuild the site's floor plans from its cloud; the asset names written."""
    from dungeon.mapping.floorplan import floorplan_from_cloud, save_to_site

    pts = site_cloud(store) if points_site is None else points_site
    return save_to_site(store, floorplan_from_cloud(pts, px_per_m=px_per_m, frame="site"))


# ---------------------------------------------------------------------------------- trajectories
def trajectory_asset_name(survey_id: int) -> str:
    """Asset name of a survey's trajectory in the site frame."""
    return f"trajectory-{int(survey_id)}.json"


def survey_trajectory(store: "SiteStore", survey_id: int) -> tuple[Any, str] | None:
    """A survey's camera trajectory in its own ARKit frame: (Trajectory, where from), or None.

    The drift-corrected one of its `dungeon map` folder when it has one, else the reported poses
    of its MultiScan recording.
    """
    from dungeon.mapping.pipeline import corrected_trajectory

    s = store.survey(int(survey_id))
    map_dir = (s.get("meta") or {}).get("map_dir")
    if map_dir:
        try:
            return on_survey_clock(corrected_trajectory(map_dir), s), "map_dir"
        except NotFoundError:
            pass
    folder = lidar_source(s)
    if folder is None:
        return None
    from dungeon.recordings.lidar import read_lidar

    return on_survey_clock(read_lidar(folder).trajectory, s), "recording"


#: camera times before this (1973) count from the recording's first frame: an app that records no date
UNANCHORED_BEFORE_NS = 10**17


def on_survey_clock(traj: Any, survey: dict) -> Any:
    """A date-less recording's trajectory (times from its first frame) on the UTC clock its survey was
    ingested with (``meta.lidar_clock``: the ``--lidar-start``); any other trajectory unchanged."""
    import dataclasses

    clock = (survey.get("meta") or {}).get("lidar_clock") or {}
    t = np.asarray(traj.times_ns, np.int64)
    if clock.get("method") != "given_start" or not len(t) or t[0] >= UNANCHORED_BEFORE_NS:
        return traj
    return dataclasses.replace(traj, times_ns=t + int(round(float(clock["first_frame_utc"]) * 1e9)))


def store_trajectory(store: "SiteStore", survey_id: int, transform: np.ndarray, every_s: float = 0.2) -> str | None:
    """Store a survey's trajectory in the site frame (``trajectory-<id>.json``, one pose every ``every_s``).

    JSON: ``{"frame": "site", "survey": id, "times_ns": [...], "positions": [[x, y, z], ...],
    "source": "map_dir" | "recording"}``. Returns the asset name, or None when the survey has no
    trajectory to store.
    """
    import json

    from dungeon.mapping.align import trajectory_to_site

    got = survey_trajectory(store, survey_id)
    if got is None:
        return None
    traj, source = got
    t = np.asarray(traj.times_ns, np.int64)
    keep, last = [], None
    for i, ti in enumerate(t):
        if last is None or ti - last >= every_s * 1e9:
            keep.append(i)
            last = ti
    site = trajectory_to_site(traj, transform)
    doc = {"frame": "site", "survey": int(survey_id), "source": source,
           "times_ns": [int(x) for x in t[keep]],
           "positions": np.round(site.positions[keep], 3).tolist()}
    name = trajectory_asset_name(survey_id)
    store.put_asset(name, json.dumps(doc).encode(), "application/json",
                    meta={"frame": "site", "survey": int(survey_id), "source": source, "poses": len(keep)})
    return name
