"""A later survey aligned into its site: clouds from the store, :func:`align_clouds`, then one transaction.

The transaction moves the survey's fingerprints into the site frame, merges and publishes them,
extends the site cloud and redraws the floor plans, and stores the survey's trajectory (and the
reference survey's, once) in the site frame for the map page's replay.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from dungeon.errors import AlignmentError
from dungeon.mapping.align import AlignParams, FloorFit, align_clouds, apply


@dataclass(frozen=True)
class AlignOutcome:
    """A survey aligned into the site frame (and merged when published)."""

    survey: int
    reference_survey: int
    transform: list[list[float]]  # 4x4, the survey's own frame -> the site frame
    yaw_deg: float
    translation: list[float]
    fitness: float
    rmse: float
    decided_by: str  # which evidence chose among the hypotheses (e.g. 'icp', 'wifi')
    wifi_residual_m: float | None
    hypotheses: int
    fingerprints_moved: int
    version: int | None  # the version published by the merge (None: not published)
    site_cloud_points: int
    floorplans: list[str]
    floors: list[FloorFit] = field(default_factory=list)  # how each survey floor fits the site
    trajectories: list[str] = field(default_factory=list)  # trajectory assets written (site frame)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (the keys of `dungeon align --json`)."""
        return asdict(self)


def record_refusal(store: Any, survey_id: int, exc: AlignmentError, *, who: str, builder: str) -> dict:
    """Keep a refused alignment in the survey's meta (``refused_alignments``): who, when, the placement, why."""
    cand = getattr(exc, "candidate", None)
    entry = {"at_utc": time.time(), "by": who or "unknown", "reason": exc.message, "builder": builder,
             "placement": None if cand is None else cand.as_dict()}
    with store.transaction():
        meta = dict(store.survey(int(survey_id)).get("meta") or {})
        meta["refused_alignments"] = [*meta.get("refused_alignments", []), entry]
        store.update_survey(int(survey_id), meta=meta)
    return entry


def align_survey(
    store: Any,
    survey_id: int,
    *,
    params: AlignParams | None = None,
    builder: str = "quick",
    use_wifi: bool = True,
    publish: bool = True,
    extend_site: bool = True,
    progress: Any = None,
    map_progress: Any = None,
    merge: Any = None,
    who: str = "",
) -> AlignOutcome:
    """Align a survey (frame 'own') into the site frame, move its fingerprints, merge and publish.

    With ``extend_site`` the aligned cloud joins the site cloud and the floor plans are redrawn.
    ``merge(store, survey_id, ids) -> version`` publishes (``dungeon.workflows.surveys.merge_into_site``).

    When the alignment is refused (:class:`AlignmentError`, ambiguous included) only the refusal is
    written (:func:`record_refusal`: ``who`` asked, when, which placement, why) and the error re-raised.
    """
    from dungeon.errors import ConflictError
    from dungeon.mapping import siteclouds as sc

    step = progress or (lambda msg: None)
    survey = store.survey(int(survey_id))
    if survey["frame"] == "site":
        raise ConflictError(
            f"survey {survey_id} is already in the site frame (transform {'set' if survey['transform'] else 'identity'});"
            " nothing to align", field="survey")
    ref = sc.reference_survey(store)
    step("survey cloud")
    src = sc.survey_cloud(store, int(survey_id), builder=builder, progress=step, map_progress=map_progress)
    step("site cloud")
    tgt = sc.site_cloud(store, builder=builder, progress=step, map_progress=map_progress)
    survey_fps = store.load_table(survey_id=int(survey_id)) if use_wifi else None
    site_fps = store.load_table() if use_wifi else None
    try:
        result = align_clouds(src, tgt, params=params, survey_fps=survey_fps, site_fps=site_fps, progress=step)
    except AlignmentError as exc:
        record_refusal(store, int(survey_id), exc, who=who, builder=builder)
        raise
    t = result.transform
    own = store.load_table(survey_id=int(survey_id))
    version = None
    with store.transaction():
        meta = dict(survey.get("meta") or {})
        meta["alignment"] = {**result.as_dict(), "reference_survey": int(ref["id"]), "builder": builder}
        store.update_survey(int(survey_id), frame="site", transform=t, meta=meta)
        if len(own):
            store.set_fingerprint_positions(own.ids, apply(t, own.positions))
        if publish and len(own):
            version = (merge or _merge_or_publish)(store, int(survey_id), own.ids)
        if extend_site:
            step("site cloud and floor plan")
            merged = sc.extend_site_cloud(store, apply(t, src), from_survey=int(survey_id))
        else:
            merged = tgt
        plans = sc.refresh_floorplans(store, merged)
        step("trajectories")
        trajectories = [n for n in (sc.store_trajectory(store, int(survey_id), t),
                                    _reference_trajectory(store, ref)) if n]
    return AlignOutcome(
        survey=int(survey_id), reference_survey=int(ref["id"]), transform=t.tolist(), yaw_deg=float(result.yaw_deg),
        translation=[float(v) for v in t[:3, 3]], fitness=float(result.fitness), rmse=float(result.rmse),
        decided_by=str(result.decided_by),
        wifi_residual_m=None if result.wifi_residual_m is None else float(result.wifi_residual_m),
        hypotheses=len(result.hypotheses), fingerprints_moved=int(len(own)),
        version=None if version is None else int(version), site_cloud_points=int(len(merged)),
        floorplans=[str(p) for p in plans], floors=[FloorFit(**f.as_dict()) for f in result.floors],
        trajectories=[str(n) for n in trajectories])


def _reference_trajectory(store: Any, ref: dict) -> str | None:
    """The reference survey's own trajectory in the site (stored once; it defines the site frame)."""
    from dungeon.errors import NotFoundError
    from dungeon.mapping import siteclouds as sc

    try:
        store.get_asset(sc.trajectory_asset_name(ref["id"]))
        return None
    except NotFoundError:
        t = np.asarray(ref["transform"], float) if ref.get("transform") else np.eye(4)
        return sc.store_trajectory(store, int(ref["id"]), t)


def _merge_or_publish(store: Any, survey_id: int, ids: np.ndarray) -> int:
    try:
        from dungeon.fingerprints.merge import merge_survey
    except ImportError:
        merge_survey = None
    if merge_survey is not None:
        return int(merge_survey(store, survey_id))
    members = np.union1d(store.members(), ids)
    return int(store.publish(members, note=f"survey {survey_id} aligned", meta={"survey": survey_id}))
