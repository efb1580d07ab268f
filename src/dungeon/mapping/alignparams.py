"""The settings of a cross-survey alignment (:class:`AlignParams`), apart from the code using them:
:mod:`dungeon.mapping.align` (the search and ICP) and :mod:`dungeon.mapping.placement` (the decision
between placements) both import them from here."""

from __future__ import annotations

from dataclasses import dataclass

from dungeon.config import Config, setting


@dataclass(frozen=True)
class AlignParams(Config):
    """Settings of :func:`align_clouds` (metres, degrees)."""

    voxel: float = setting(0.1, help="fine ICP / evaluation voxel (m)", gt=0)
    coarse_voxel: float = setting(0.25, help="every hypothesis is first refined at this voxel (m)", gt=0)
    fgr_voxel: float = setting(0.5, help="FPFH + FGR voxel (m; the original's 0.5 m)", gt=0)
    grid: float = setting(0.2, help="raster cell of the correlative search (m)", gt=0)
    yaw_step_deg: float = setting(2.0, help="yaw step of the correlative search (deg)", gt=0, le=30)
    band: tuple[float, float] = setting((0.3, 1.8), help="height band above each floor whose walls are matched (m)")
    hypotheses: int = setting(8, help="best correlative peaks refined by ICP", ge=1)
    peaks_per_yaw: int = setting(5, help="peaks kept per yaw (a mirror can share a yaw)", ge=1)
    peak_separation_m: float = setting(1.5, help="peaks closer than this ...", gt=0)
    peak_separation_deg: float = setting(10.0, help="... and this to a better one are the same peak", gt=0)
    fine_hypotheses: int = setting(4, help="best coarse results refined at the fine voxel", ge=1)
    fine_share: float = setting(0.7, help="coarse results below this share of the best fitness are dropped",
                                gt=0, le=1)
    max_source_points: int = setting(20000, help="source points of the fine ICP (half for the coarse one)", ge=100)
    icp_iterations: int = setting(12, help="ICP iterations per stage", ge=1)
    eval_dist: float = setting(0.25, help="inlier distance for fitness / RMSE (m)", gt=0)
    min_fitness: float = setting(0.3, help="refuse below this ICP fitness (another building scores ~0.16; "
                                 "partial-overlap later walks 0.33-0.47)", gt=0, le=1)
    max_rmse: float = setting(0.2, help="refuse above this inlier RMSE (m; a loose sanity check)", gt=0)
    ambiguity_ratio: float = setting(0.85, help="hypotheses with fitness >= ratio * best compete ...", gt=0, le=1)
    rival_yaw_deg: float = setting(15.0, help="... when they differ from the best by more than this yaw (deg)", gt=0)
    rival_shift_m: float = setting(2.0, help="... or this shift (m)", gt=0)
    same_yaw_deg: float = setting(3.0, help="refined hypotheses closer than this yaw ...", gt=0)
    same_shift_m: float = setting(0.5, help="... and this shift are one (m)", gt=0)
    wifi_k: int = setting(3, help="neighbours of the localizer placing the survey's fingerprints", ge=1)
    wifi_margin: float = setting(0.8, help="a tie is broken when the winner's WiFi residual is below this share "
                                 "of the runner-up's", gt=0, le=1)
    max_wifi_residual_m: float = setting(10.0, help="a tie broken by WiFi is refused when even the winner lands this "
                                         "far from the database (m) ...", gt=0)
    wifi_clear_margin: float = setting(0.4, help="... unless its residual is below this share of the runner-up's "
                                       "(ageing inflates every placement's residual alike; validated: right winners "
                                       "0.10-0.34, wrong ones >= 0.55)", gt=0, le=1)
    min_common_aps: int = setting(3, help="WiFi takes part only with this many access points in common", ge=1)
    agree_radius_m: float = setting(3.0, help="stable-AP check: site fingerprints this close to a placed survey one ...",
                                    gt=0)
    agree_db: float = setting(8.0, help="... whose reading of a common AP is within this (dB) agree", gt=0)
    agree_margin: float = setting(0.05, help="a tie the residual cannot break is broken when one placement's share "
                                  "of agreeing readings beats the runner-up's by this", gt=0, lt=1)
    min_floor_fitness: float = setting(0.2, help="a survey floor fitting below this is reported as not aligned",
                                       ge=0, le=1)
    wifi_peaks: int = setting(40, help="correlative peaks the WiFi field may pick further hypotheses from", ge=1)
    wifi_picks: int = setting(2, help="... this many with the best stable-AP agreement (plus the lowest WiFi residual)",
                              ge=0)
    plausible_share: float = setting(0.6, help="... among those scoring >= this share of the best; a refined rival "
                                     "fitting >= this share of the best fitness is plausible", gt=0, le=1)
    overrule_agreement: float = setting(0.15, help="a plausible rival replaces the placements that fit best when its "
                                        "share of agreeing readings beats each of theirs by this and its WiFi residual "
                                        "is lower", gt=0, le=1)
    seed_hypotheses: int = setting(2, help="the WiFi-seeded placement (a rigid fit of the survey's positions to their "
                                   "WiFi estimates) and this many peaks of a search around it are refined too", ge=0)
    seed_yaw_deg: float = setting(10.0, help="... that search's yaw range (+-deg)", gt=0, le=180)
    seed_shift_m: float = setting(5.0, help="... and shift range (m)", gt=0)
    use_fgr: bool = setting(True, help="add the FPFH + FGR hypothesis")
    refuse_ambiguous: bool = setting(True, help="refuse when the geometry is ambiguous and WiFi cannot decide")
