"""Cross-survey alignment: a later survey's cloud registered into the site frame.

Both clouds are gravity aligned (ARKit's y axis, our z after :func:`dungeon.types.arkit_to_site`),
so the unknown is 4-DoF: a yaw about z and a translation. The search:

1. hypotheses from the **2-D correlative search** (:mod:`dungeon.mapping.correlative`) over every
   yaw and shift, on the walls of a height band above *every* floor of each cloud; each placement
   gets the height offset (between a floor of the survey and a floor of the site) that fits best,
   so a survey of the upper floor, or of both, lands on the right storeys; plus the classic
   **FPFH + Fast Global Registration** result projected to 4-DoF;
   when the survey has fingerprints, the WiFi field adds candidates the walls alone may rank too
   low (:mod:`dungeon.mapping.placement`): the placement that fits the survey's positions to their
   WiFi estimates (a robust rigid fit, on the storey its height says) with the peaks of a local
   search around it, and the further correlative peaks the still-stable access points agree with;
2. each hypothesis refined by **point-to-plane ICP** (projected back to yaw + translation) and
   scored by fitness / inlier RMSE;
3. the choice (:func:`dungeon.mapping.placement.choose`): unambiguous geometry decides alone;
   when several distinct hypotheses fit about equally (a symmetric building) the **WiFi field**
   breaks the tie (the placement nearest the localizer's estimates, else the one the stable APs
   agree with); a rival whose fit is merely plausible replaces the geometry winner only when both
   WiFi measures clearly prefer it. An aged field (APs gone or moved after ten days) inflates every
   placement's residual alike, so it is compared, never used as an absolute veto;
4. a fitness / RMSE check (and an ambiguity check when no WiFi can decide) refuses a bad
   alignment with :class:`dungeon.errors.AlignmentError`; the fitness of every floor is reported.

Transforms are 4x4 matrices mapping the survey's own frame (z up: its ARKit frame through
``arkit_to_site``) to the site frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dungeon.errors import AlignmentError, InputError
from dungeon.mapping import correlative
from dungeon.mapping.alignparams import AlignParams
from dungeon.mapping.floorplan import floor_levels
from dungeon.mapping.placement import (Hypothesis, WifiEvidence, choose, distinct, pick_by_wifi, refusal,
                                       wifi_agreement, wifi_estimates, wifi_residual)
from dungeon.mapping.rigid import apply, transform_error, yaw_transform
from dungeon.types import ARKIT_TO_SITE, FingerprintTable, Trajectory, arkit_to_site

__all__ = ["AlignParams", "AlignmentResult", "FloorFit", "Hypothesis", "align_clouds", "apply", "check",
           "project_to_4dof", "refusal", "trajectory_to_site", "transform_error", "wifi_agreement", "wifi_estimates",
           "wifi_residual", "yaw_transform"]


@dataclass(frozen=True)
class FloorFit:
    """How one floor of the survey fits the site under the chosen transform."""

    own_z: float  # the floor's height in the survey's own frame
    site_z: float  # ... and in the site frame
    points: int
    fitness: float
    aligned: bool

    def as_dict(self) -> dict:
        """JSON form."""
        return {"own_z": round(self.own_z, 3), "site_z": round(self.site_z, 3), "points": self.points,
                "fitness": round(self.fitness, 4), "aligned": self.aligned}


@dataclass
class AlignmentResult:
    """The chosen transform (own -> site), its quality and every hypothesis considered."""

    transform: np.ndarray
    fitness: float
    rmse: float
    decided_by: str  # 'geometry' | 'wifi'
    wifi_residual_m: float | None
    hypotheses: list[Hypothesis] = field(default_factory=list)
    floors: list[FloorFit] = field(default_factory=list)

    @property
    def yaw_deg(self) -> float:
        """Rotation about z in degrees."""
        return math.degrees(math.atan2(self.transform[1, 0], self.transform[0, 0]))

    def as_dict(self) -> dict:
        """JSON-friendly summary (stored with the survey)."""
        return {
            "transform": self.transform.tolist(), "fitness": self.fitness, "rmse": self.rmse,
            "yaw_deg": self.yaw_deg, "decided_by": self.decided_by, "wifi_residual_m": self.wifi_residual_m,
            "hypotheses": [h.as_dict() for h in self.hypotheses], "floors": [f.as_dict() for f in self.floors],
        }


# -- small geometry helpers -------------------------------------------------------------------
def project_to_4dof(t: np.ndarray) -> np.ndarray:
    """The nearest yaw-only transform (gravity known): keep yaw and translation."""
    t = np.asarray(t, float)
    return yaw_transform(math.atan2(t[1, 0] - t[0, 1], t[0, 0] + t[1, 1]), t[:3, 3])


def trajectory_to_site(traj: Trajectory, transform: np.ndarray) -> Trajectory:
    """A trajectory (frame 'arkit', or 'own' z up) expressed in the site frame through ``transform``."""
    pos = np.asarray(traj.positions, float)
    rot = traj.rotations
    if traj.frame == "arkit":
        pos = arkit_to_site(pos)
        rot = None if rot is None else ARKIT_TO_SITE @ np.asarray(rot, float)
    t = np.asarray(transform, float)
    rot = None if rot is None else t[:3, :3] @ np.asarray(rot, float)
    return Trajectory(np.asarray(traj.times_ns).copy(), apply(t, pos), rot, "site")


def _o3d():
    import open3d as o3d  # lazy: heavy import

    return o3d


def _pcd(pts: np.ndarray, voxel: float, normals: bool = True, max_points: int | None = None):
    o3d = _o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, float)))
    pc = pc.voxel_down_sample(voxel)
    if max_points is not None and len(pc.points) > max_points:
        keep = np.random.default_rng(0).choice(len(pc.points), max_points, replace=False)
        pc = pc.select_by_index(np.sort(keep).tolist())
    if normals:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    return pc


# -- coarse correlative search ------------------------------------------------------------------
def _levels(pts: np.ndarray, band: tuple[float, float]) -> list[float]:
    levels = floor_levels(pts[:, 2], band=band)
    return levels or [float(np.min(pts[:, 2]))]


def _bands(pts: np.ndarray, levels: list[float], band: tuple[float, float]) -> np.ndarray:
    """Points (K, 3) in the wall band above every floor level (everything when the bands are empty)."""
    sel = np.zeros(len(pts), bool)
    for lvl in levels:
        sel |= (pts[:, 2] >= lvl + band[0]) & (pts[:, 2] <= lvl + band[1])
    return pts[sel] if np.count_nonzero(sel) >= 50 else pts


def _height_offset(m: np.ndarray, src_band: np.ndarray, tgt_band: np.ndarray, offsets: list[float],
                   tol: float) -> tuple[float, float]:
    """(best z offset among ``offsets``, its score) for a placement of the source's wall band.

    The score is two-sided: the share of source points near the target times the share of the
    target's points, where the placed source is, that the source explains (a storey with fewer
    walls also fits inside one with more, but not the other way round).
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(tgt_band)
    moved = apply(m, src_band)
    best = (offsets[0], -1.0)
    for dz in offsets:
        placed = moved + [0.0, 0.0, dz]
        d, _ = tree.query(placed, distance_upper_bound=tol)
        forward = float(np.isfinite(d).mean())
        lo, hi = placed[:, 2].min() - tol, placed[:, 2].max() + tol
        near_xy = cKDTree(placed[:, :2]).query(tgt_band[:, :2], distance_upper_bound=1.0)[0]
        there = tgt_band[np.isfinite(near_xy) & (tgt_band[:, 2] >= lo) & (tgt_band[:, 2] <= hi)]
        if len(there):
            back = float(np.isfinite(cKDTree(placed).query(there, distance_upper_bound=tol)[0]).mean())
        else:
            back = 0.0
        if forward * back > best[1]:
            best = (dz, forward * back)
    return best


def correlative_hypotheses(src: np.ndarray, tgt: np.ndarray, p: AlignParams, top: int | None = None,
                           around: np.ndarray | None = None) -> list[Hypothesis]:
    """The ``top`` (default ``hypotheses``) best yaw + translation peaks of the wall-raster correlation,
    best first; z from the best-fitting pair of floors.

    ``around`` (4x4): search only near that placement (yaw within ``seed_yaw_deg``, shift within
    ``seed_shift_m``) and on the storey its height says; the placement itself comes first, then
    the peaks, all labelled ``'wifi-seed'``.
    """
    s_lv, t_lv = _levels(src, p.band), _levels(tgt, p.band)
    s_band, t_band = _bands(src, s_lv, p.band), _bands(tgt, t_lv, p.band)
    pre = np.eye(4) if around is None else project_to_4dof(around)
    placed = apply(pre, s_band)[:, :2]
    if around is None:
        yaws, limit = np.radians(np.arange(0.0, 360.0, p.yaw_step_deg)), {}
    else:
        yaws = np.radians(np.arange(-p.seed_yaw_deg, p.seed_yaw_deg + 1e-9, p.yaw_step_deg))
        limit = {"max_shift": p.seed_shift_m}
    peaks = correlative.search(
        placed, t_band[:, :2], yaws=yaws, cell=p.grid, sigma=p.grid, top=top or p.hypotheses,
        per_yaw=p.peaks_per_yaw, min_sep_m=p.peak_separation_m, min_sep_deg=p.peak_separation_deg, **limit)
    offsets = sorted({round(b - a, 2) for a in s_lv for b in t_lv})
    rng = np.random.default_rng(0)
    sample = s_band[rng.choice(len(s_band), min(len(s_band), 8000), replace=False)]
    t_sample = t_band[rng.choice(len(t_band), min(len(t_band), 20000), replace=False)]
    out = []
    for pk in ([] if around is None else [None]) + peaks:
        m2 = np.eye(3) if pk is None else pk.matrix()
        m = np.eye(4)
        m[:2, :2] = m2[:2, :2]
        m[:2, 3] = m2[:2, 2]
        m = m @ pre
        if around is None:
            m[2, 3] = 0.0
            m[2, 3] = _height_offset(m, sample, t_sample, offsets, 2 * p.grid)[0]
        else:  # the storey the WiFi field says: the pair of floors nearest its height difference
            m[2, 3] = min(offsets, key=lambda dz: abs(dz - pre[2, 3]))
        out.append(Hypothesis(m, "correlative" if around is None else "wifi-seed",
                              coarse_score=0.0 if pk is None else pk.score))
    return out


# -- FGR -----------------------------------------------------------------------------------------
def fgr_hypothesis(src: np.ndarray, tgt: np.ndarray, p: AlignParams) -> Hypothesis:
    """FPFH + Fast Global Registration (the original's recipe: features 5 voxels, 0.5 voxel matches) in 4-DoF."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    v = p.fgr_voxel
    s, t = _pcd(src, v), _pcd(tgt, v)
    kp = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100)
    fs, ft = reg.compute_fpfh_feature(s, kp), reg.compute_fpfh_feature(t, kp)
    res = reg.registration_fgr_based_on_feature_matching(
        s, t, fs, ft, reg.FastGlobalRegistrationOption(maximum_correspondence_distance=0.5 * v)
    )
    return Hypothesis(project_to_4dof(np.asarray(res.transformation)), "fgr")


# -- ICP refinement and scoring -------------------------------------------------------------------
def refine(h: Hypothesis, s_pcd: Any, t_pcd: Any, voxel: float, eval_dist: float,
           stages: tuple[float, ...] = (4.0, 2.0), iters: int = 12) -> Hypothesis:
    """Point-to-plane ICP from the hypothesis (radius ``stages`` x voxel), projected to 4-DoF, scored."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    m = h.transform
    for dist in (k * voxel for k in stages):
        r = reg.registration_icp(
            s_pcd, t_pcd, dist, m, reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(max_iteration=iters, relative_fitness=1e-5, relative_rmse=1e-5),
        )
        m = project_to_4dof(np.asarray(r.transformation))
    ev = reg.evaluate_registration(s_pcd, t_pcd, eval_dist, m)
    return Hypothesis(m, h.source, h.coarse_score, float(ev.fitness),
                      float(ev.inlier_rmse) if ev.fitness > 0 else float("inf"))


def _unique(hyps: list[Hypothesis], p: AlignParams) -> list[Hypothesis]:
    hyps = sorted(hyps, key=lambda h: (-h.fitness, h.rmse))
    uniq: list[Hypothesis] = []
    for h in hyps:
        if all(distinct(h.transform, u.transform, p.same_yaw_deg, p.same_shift_m) for u in uniq):
            uniq.append(h)
    return uniq


def floor_fits(src: np.ndarray, t_pcd: Any, t: np.ndarray, p: AlignParams) -> list[FloorFit]:
    """The fitness of each floor of the survey under ``t`` (points within ``eval_dist`` of the site)."""
    from scipy.spatial import cKDTree

    levels = _levels(src, p.band)
    tree = cKDTree(np.asarray(t_pcd.points))
    edges = [-np.inf] + [0.5 * (a + b) for a, b in zip(levels[:-1], levels[1:])] + [np.inf]
    out = []
    moved = apply(t, src)
    for k, lvl in enumerate(levels):
        sel = (src[:, 2] > edges[k]) & (src[:, 2] <= edges[k + 1])
        if not sel.any():
            continue
        pts = moved[sel][:: max(1, int(sel.sum()) // 20000)]
        d, _ = tree.query(pts, distance_upper_bound=p.eval_dist)
        fit = float(np.isfinite(d).mean())
        out.append(FloorFit(lvl, float(lvl + t[2, 3]), int(sel.sum()), fit, fit >= p.min_floor_fitness))
    return out


# -- the whole search ------------------------------------------------------------------------------
def align_clouds(
    source: np.ndarray,
    target: np.ndarray,
    *,
    params: AlignParams | None = None,
    survey_fps: FingerprintTable | None = None,
    site_fps: FingerprintTable | None = None,
    progress: Any = None,
) -> AlignmentResult:
    """Register ``source`` (survey's own frame, z up) onto ``target`` (site frame, z up)."""
    p = params or AlignParams()
    src = _finite(source, "source")
    tgt = _finite(target, "target")
    step = progress or (lambda msg: None)
    wifi = WifiEvidence.of(survey_fps, site_fps, p)
    step("correlative search")
    peaks = correlative_hypotheses(src, tgt, p, top=max(p.hypotheses, p.wifi_peaks if wifi else 0))
    hyps = peaks[: p.hypotheses]
    picked = pick_by_wifi(peaks[p.hypotheses:], peaks[0].coarse_score, wifi, p) if wifi and peaks else []
    seed = wifi.seed() if wifi is not None else None
    if seed is not None:  # where the WiFi field puts the walk, snapped to the walls nearby
        step("WiFi-seeded search")
        picked += correlative_hypotheses(src, tgt, p, top=p.seed_hypotheses, around=seed)
    if p.use_fgr:
        step("FPFH + FGR")
        hyps.append(fgr_hypothesis(src, tgt, p))
    step("ICP")
    sc, tc = _pcd(src, p.coarse_voxel, max_points=p.max_source_points // 2), _pcd(tgt, p.coarse_voxel)
    geo = _unique([refine(h, sc, tc, p.coarse_voxel, 2 * p.coarse_voxel, iters=p.icp_iterations) for h in hyps], p)
    extra = [h for h in _unique([refine(h, sc, tc, p.coarse_voxel, 2 * p.coarse_voxel, iters=p.icp_iterations)
                                 for h in picked], p)
             if all(distinct(h.transform, g.transform, p.same_yaw_deg, p.same_shift_m) for g in geo)]
    best = max(geo + extra, key=lambda h: h.fitness)
    if best.fitness < p.min_fitness:  # coarse fitness (wider inlier radius) bounds the fine one
        raise refusal(
            f"alignment refused: no hypothesis fits (best fitness {best.fitness:.2f} at "
            f"{2 * p.coarse_voxel:g} m, need >= {p.min_fitness}) - is the survey of this site?", best)
    # only hypotheses that can still compete get the (costly) fine refinement; the WiFi's own
    # candidates whose fit is plausible too, in places of their own (they never displace geometry's)
    fine = [h for h in geo if h.fitness >= p.fine_share * geo[0].fitness][: p.fine_hypotheses]
    for kind, n in (("wifi-picked", p.wifi_picks), ("wifi-seed", p.seed_hypotheses + 1)):
        fine += [h for h in extra if h.source == kind and h.fitness >= p.plausible_share * best.fitness][:n]
    s_pcd, t_pcd = _pcd(src, p.voxel, max_points=p.max_source_points), _pcd(tgt, p.voxel)
    uniq = _unique([refine(h, s_pcd, t_pcd, p.voxel, p.eval_dist, stages=(2.0, 1.0), iters=p.icp_iterations)
                    for h in fine], p)
    best, decided_by = choose(uniq, wifi, p, step)
    result = AlignmentResult(best.transform, best.fitness, best.rmse, decided_by, best.wifi_residual_m, uniq,
                             floor_fits(src, t_pcd, best.transform, p))
    check(result, p)
    return result


def check(result: AlignmentResult, p: AlignParams) -> None:
    """Refuse an alignment whose fitness or RMSE fails, or a WiFi tie-break whose field disagrees everywhere."""
    best = Hypothesis(result.transform, result.decided_by, fitness=result.fitness, rmse=result.rmse,
                      wifi_residual_m=result.wifi_residual_m)
    if result.fitness < p.min_fitness or not result.rmse <= p.max_rmse:
        raise refusal(
            f"alignment refused: fitness {result.fitness:.2f} (need >= {p.min_fitness}), inlier RMSE "
            f"{result.rmse:.3f} m (need <= {p.max_rmse}) - is the survey of this site?", best)
    if (result.decided_by == "wifi" and result.wifi_residual_m is not None
            and result.wifi_residual_m > p.max_wifi_residual_m):
        raise refusal(
            f"alignment refused: the geometry is ambiguous and the WiFi field that broke the tie places the "
            f"survey's fingerprints {result.wifi_residual_m:.1f} m (median) from where the site's database has "
            f"them (need <= {p.max_wifi_residual_m} m)", best)


def _finite(pts: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(pts, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name} cloud must be (N, 3), got {p.shape}", field=name)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 100:
        raise AlignmentError(f"{name} cloud has only {len(p)} points: nothing to align", field=name)
    return p
