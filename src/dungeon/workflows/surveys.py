"""A site's surveys: ingest -> (LiDAR map) -> align -> merge, the one implementation the CLI and the service run.

- :func:`ingest_survey`: a WiFi capture + a LiDAR recording (any app) -> a stored survey
  (:mod:`dungeon.survey.ingest`). A site's first survey defines its frame and is published; when it
  carries a `dungeon map` folder, the site's LiDAR cloud and floor plan come from that map.
- :func:`align_and_merge`: a later survey registered into the site frame
  (:func:`dungeon.mapping.sitealign.align_survey`), then merged into a new published version
  (:func:`dungeon.fingerprints.merge.merge_survey`), in the alignment's one transaction.
- :func:`publish_surveys`: a new version from whole site-frame surveys, or one survey merged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from dungeon.errors import ConflictError, InputError, NotFoundError
from dungeon.fingerprints.store import SiteStore
from dungeon.survey.assemble import SurveyOptions
from dungeon.survey.ingest import IngestPlan, SurveyIngest, prepare_survey, store_survey
from dungeon.workflows.progress import Counter, StageBars

if TYPE_CHECKING:
    from dungeon.mapping.sitealign import AlignOutcome


def ingest_survey(
    wifi: str | Path, lidar: str | Path, data_dir: str | Path | None, site: str, *, tz: str,
    options: SurveyOptions | None = None, check_depth: bool = True, trajectory: str | Path | None = None,
    name: str | None = None, allow_duplicate: bool = False, progress: Counter | None = None,
    lidar_start: float | None = None, lidar_format: str | None = None,
) -> SurveyIngest:
    """Read, check and pair both recordings, then store the survey (nothing is written on a bad input).

    ``lidar``: the recording folder of any LiDAR app (``lidar_format`` detected when None);
    ``lidar_start``: UTC seconds of its first frame, for an app that records no date.
    ``trajectory``: a `dungeon map` folder (or a trajectory.jsonl) of this recording whose
    drift-corrected positions replace the reported ARKit poses.
    """
    plan = prepare_survey(wifi, lidar, tz=tz, options=options, check_depth=check_depth, progress=progress,
                          trajectory=trajectory, lidar_start=lidar_start, lidar_format=lidar_format)
    return store_prepared(plan, data_dir, site, name=name, allow_duplicate=allow_duplicate)


def store_prepared(plan: IngestPlan, data_dir: str | Path | None, site: str, *, name: str | None = None,
                   allow_duplicate: bool = False) -> SurveyIngest:
    """Store a prepared survey; a site's first survey from a map folder also gets the site's floor plan."""
    res = store_survey(plan, data_dir, site, allow_duplicate=allow_duplicate, name=name)
    map_dir = (plan.trajectory or {}).get("map_dir")
    if res.version is not None and map_dir:  # the first survey: its map is the site's LiDAR cloud
        with SiteStore.open(data_dir, site) as store:
            res.warnings.extend(floorplan_from_map(store))
    return res


def floorplan_from_map(store: SiteStore) -> list[str]:
    """Give a new site its LiDAR cloud and floor plan from the first survey's map folder; warnings."""
    from dungeon.mapping.siteclouds import refresh_floorplans, site_cloud

    try:
        refresh_floorplans(store, site_cloud(store))
    except Exception as exc:  # noqa: BLE001 - the fingerprints are stored; the plan is optional
        return [f"floor plan not drawn from the map folder: {exc}"]
    return []


def merge_into_site(store: SiteStore, survey_id: int, ids: np.ndarray) -> int:
    """Publish an aligned survey's fingerprints: merged into the site (newer supersede older nearby)."""
    from dungeon.fingerprints.merge import merge_survey

    return int(merge_survey(store, int(survey_id)))


def align_and_merge(
    data_dir: str | Path | None, site: str, survey_id: int, *, params: Any = None, builder: str = "quick",
    use_wifi: bool = True, publish: bool = True, extend_site: bool = True,
    progress: Callable[[str], None] | None = None, map_progress: StageBars | None = None, who: str = "",
) -> "AlignOutcome":
    """Register a later survey into the site frame, move its fingerprints, merge and publish.

    A refused alignment (:class:`dungeon.errors.AlignmentError`) is only recorded in the survey:
    who asked (``who``), when, the placement refused and why; nothing else is written.
    ``progress`` gets a short text per phase; ``map_progress`` drives `dungeon map` when a cloud is built.
    """
    from dungeon.mapping.sitealign import align_survey

    with SiteStore.open(data_dir, site) as store:
        return align_survey(store, int(survey_id), params=params, builder=builder, use_wifi=use_wifi,
                            publish=publish, merge=merge_into_site, extend_site=extend_site, progress=progress,
                            map_progress=map_progress, who=who)


@dataclass(frozen=True)
class PublishOutcome:
    """A version published from whole surveys, or by merging one survey."""

    version: int
    fingerprints: int
    surveys: list[int] | None = None  # the surveys published whole
    merged: int | None = None  # the survey merged

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (only the keys that apply)."""
        return {k: v for k, v in asdict(self).items() if v is not None}


def publish_surveys(data_dir: str | Path | None, site: str, surveys: Sequence[int] | None = None, note: str = "",
                    merge: int | None = None) -> PublishOutcome:
    """Publish a new version from whole surveys (default: every survey in the site frame), or merge one."""
    with SiteStore.open(data_dir, site) as st:
        if merge is not None:
            if surveys is not None:
                raise InputError("give 'surveys' or 'merge', not both", field="merge")
            from dungeon.fingerprints.merge import merge_survey

            v = merge_survey(st, int(merge))
            return PublishOutcome(version=v, fingerprints=int(len(st.members(v))), merged=int(merge))
        known = {s["id"]: s for s in st.surveys()}
        if surveys is None:
            chosen = [i for i, s in known.items() if s["frame"] == "site"]
        else:
            chosen = []
            for i in surveys:
                if i not in known:
                    raise NotFoundError(f"no survey {i} in site {site!r}", field="surveys")
                if known[i]["frame"] != "site":
                    raise ConflictError(f"survey {i} is not in the site frame yet: run `dungeon align` first",
                                        field="surveys")
                chosen.append(i)
        if not chosen:
            raise ConflictError(f"site {site!r} has no survey in the site frame to publish", field="surveys")
        ids = np.concatenate([st.load_table(survey_id=i).ids for i in chosen])
        if len(ids) == 0:
            raise ConflictError("the chosen surveys hold no fingerprints", field="surveys")
        v = st.publish(ids, note or f"rebuild from surveys {chosen}", meta={"surveys": chosen})
        return PublishOutcome(version=v, fingerprints=int(len(ids)), surveys=chosen)
