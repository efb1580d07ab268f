"""Offline placement of a whole walk: a two-filter particle smoother over PDR steps, fixes and walls.

Once a walk is finished its past and its future are both known. :func:`smooth_walk` runs the
particle filter of :mod:`dungeon.tracking.particles` (the same settings, walls and calibration as the
causal tracker) twice over the walk's steps and fixes:

- **forward**, in time order: at each scan the particles hold p(x_i | fixes 1..i);
- **backward**, on the time-reversed walk (steps in reverse order, each turned by 180 deg, at
  mirrored times): the particles hold p(x_i | fixes i..n).

At each scan the two clouds are joined by the two-filter formula p(x_i | all fixes) ~
p(x_i | 1..i) p(x_i | i..n) / p(fix_i | x_i): every forward particle is weighted by a Gaussian kernel
density (bandwidth ``bandwidth_m``) of the backward cloud at its position, and every backward
particle by the forward cloud's, each divided by the fix's likelihood (counted once, not twice),
and the two weighted clouds are pooled half and half (:func:`dungeon.tracking.kernels.two_filter_weights`).
Where one pass has no particles yet (before its first fix), or its particles were just drawn
around this scan's fix (its first fix, or a restart after a lost track), the other answers alone.

The answer per scan is the pooled cloud's weighted mean, and its uncertainty the radius of the
``uncertainty_quantile`` circle of the cloud's covariance (as the tracker's), times
``radius_scale`` (chosen on database walks so that the 68 % radius covers ~68 % of the scans;
:class:`SmootherConfig`), and at least ``consistency`` x the walk's median distance between its
fixes and its smoothed positions (a walk whose fixes disagree with its motion and walls, e.g. one
walked where the map has no fingerprints, is less sure as a whole).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dungeon.config import Config, setting
from dungeon.localize.base import Estimate
from dungeon.tracking.fused import FusedConfig
from dungeon.tracking.kernels import two_filter_weights
from dungeon.tracking.motion import SensorBatch, Steps, wrap
from dungeon.tracking.particles import ParticleFilter
from dungeon.tracking.pdr import Pdr
from dungeon.tracking.walls import WallMap


@dataclass(frozen=True)
class SmootherConfig(Config):
    """The whole-walk smoother (offline placement of a walk)."""

    bandwidth_m: float = setting(1.0, help="kernel bandwidth (m) with which one pass's particles weight the "
                                 "other's", gt=0)
    bandwidth_offset_deg: float = setting(3.0, help="kernel bandwidth (deg) on the particles' heading offsets "
                                          "(0: positions only)", ge=0)
    bandwidth_scale: float = setting(0.03, help="kernel bandwidth on the particles' step scales (0: positions only)",
                                     ge=0)
    radius_scale: float = setting(1.0, help="factor on the smoothed cloud's radius so that the 68 % radius "
                                  "covers ~68 % of the scans (chosen on database walks)", gt=0)
    min_radius_m: float = setting(0.5, help="smallest uncertainty radius (m) reported", ge=0)
    consistency: float = setting(1.0, help="the radius is at least this x the walk's median distance between "
                                 "its fixes and its smoothed positions (fixes that disagree with the motion and "
                                 "walls make the whole walk less sure)", ge=0)
    wall_pass_prob: float = setting(0.001, help="weight kept by a particle whose move crosses a wall, in the "
                                    "smoother's passes (the tracker's own setting is for causal tracking)", ge=0, le=1)


@dataclass(frozen=True)
class SmoothedTrack:
    """Per scan: the smoothed (x, y), its calibrated radius (m), and which passes answered
    (``both``, ``forward``, ``backward`` or ``none``: NaN position)."""

    positions: np.ndarray  # (n, 2)
    radius_m: np.ndarray  # (n,)
    sources: list[str]

    @property
    def answered(self) -> np.ndarray:
        """Scans with a position."""
        return np.isfinite(self.positions[:, 0])


@dataclass(frozen=True)
class WalkSteps:
    """A whole walk's PDR steps, and whether the motion was usable and its heading absolute."""

    steps: Steps
    usable: bool
    absolute: bool
    reason: str = ""


def walk_steps(motions: Sequence[SensorBatch | None], config: FusedConfig) -> WalkSteps:
    """PDR over a walk's motion batches in order (the same steps however the samples are cut)."""
    pdr = Pdr(config.pdr)
    steps, usable, absolute, reason, seen = Steps.empty(), False, True, "no motion samples", False
    for m in motions:
        if m is None or m.is_empty:
            continue
        out = pdr.process(m)
        seen = True
        if len(out.steps):
            steps = steps.concat(out.steps)
        if out.usable:
            usable, absolute, reason = True, out.absolute, ""
        elif not usable:
            reason = out.reason
    if not seen:
        reason = "no motion samples"
    return WalkSteps(steps, usable, absolute, reason)


def smooth_walk(times: np.ndarray, estimates: Sequence[Estimate], steps: WalkSteps,
                walls: WallMap | None, tracker: FusedConfig | None = None,
                config: SmootherConfig | None = None) -> SmoothedTrack:
    """The two-filter smoothed positions of one walk's scans (see the module docstring); ``tracker``:
    the (calibrated) tracker settings whose particle filter runs both ways."""
    cfg = config or SmootherConfig()
    tracker = (tracker or FusedConfig()).replace(**{"particles.wall_pass_prob": cfg.wall_pass_prob})
    times = np.asarray(times, dtype=float)
    n = len(times)
    fwd = _run_pass(times, estimates, steps.steps, walls, tracker, steps.absolute)
    if n:
        t_end = float(times[-1])
        st = steps.steps
        rev_steps = Steps(t_end - st.times[::-1], wrap(st.headings[::-1] + math.pi), st.lengths[::-1].copy())
        bwd = _run_pass(t_end - times[::-1], list(estimates)[::-1], rev_steps, walls, tracker,
                        steps.absolute)[::-1]
    else:
        bwd = []
    quantile = tracker.kalman.uncertainty_quantile
    sigma_per_radius = 1.0 / math.sqrt(-2.0 * math.log(1.0 - quantile))
    pc = tracker.particles
    out_xy = np.full((n, 2), np.nan)
    out_r = np.full(n, np.nan)
    sources = []
    for i in range(n):
        f, b = fwd[i], bwd[i]
        if f is None and b is None:
            sources.append("none")
            continue
        if f is not None and b is not None and (f[2] or b[2]):  # a cloud drawn from this fix: the other alone
            f, b = (None, b) if f[2] and not b[2] else (f, None)
        if f is not None and b is not None:
            fix = _fix_of(estimates[i], tracker)
            fx, fy, fsig = fix if fix is not None else (0.0, 0.0, 0.0)
            wf, wb = two_filter_weights(f[0], f[1], b[0], b[1], cfg.bandwidth_m,
                                        math.radians(cfg.bandwidth_offset_deg), cfg.bandwidth_scale, fx, fy,
                                        fsig * sigma_per_radius * pc.fix_inflation, pc.outlier_prob,
                                        pc.outlier_radius_m)
            xy = np.concatenate([f[0][:2], b[0][:2]], axis=1)
            w = np.concatenate([wf, wb])
            sources.append("both")
        else:
            xy, w = (f if f is not None else b)[:2]
            xy = xy[:2]
            sources.append("forward" if f is not None else "backward")
        w = w / w.sum()
        mean = xy @ w
        d = xy - mean[:, None]
        cov = (d * w) @ d.T
        (a, c2), (_, c) = cov.tolist()
        lam = 0.5 * (a + c) + math.hypot(0.5 * (a - c), c2)
        out_xy[i] = mean
        out_r[i] = max(math.sqrt(max(lam, 0.0)) / sigma_per_radius * cfg.radius_scale, cfg.min_radius_m)
    fixes = [_fix_of(e, tracker) for e in estimates]
    has = np.array([f is not None for f in fixes], dtype=bool) & np.isfinite(out_xy[:, 0])
    if has.any() and cfg.consistency > 0:
        fxy = np.array([f[:2] for f, h in zip(fixes, has) if h])
        spread = float(np.median(np.linalg.norm(fxy - out_xy[has], axis=1)))
        out_r = np.where(np.isfinite(out_r), np.maximum(out_r, cfg.consistency * spread), out_r)
    return SmoothedTrack(out_xy, out_r, sources)


def _fix_of(est: Estimate, config: FusedConfig) -> tuple[float, float, float] | None:
    """A fix's (x, y, radius) as the tracker takes it (None: no fix)."""
    if not est.known:
        return None
    x, y = (float(v) for v in est.position[:2])
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    k = config.kalman
    u = float(est.uncertainty_m)
    if not math.isfinite(u) or u <= 0:
        u = k.default_uncertainty_m
    return x, y, max(u, k.min_uncertainty_m)


def _run_pass(times: np.ndarray, estimates: Sequence[Estimate], steps: Steps, walls: WallMap | None,
              config: FusedConfig, absolute: bool) -> list[tuple[np.ndarray, np.ndarray, bool] | None]:
    """One particle-filter pass: per scan the particles (4, N: x, y, offset, scale) and weights after
    its fix, and whether they were just drawn from that fix (a start or a restart); None before the
    first fix."""
    pf = ParticleFilter(config.particles, walls, seed=config.seed,
                        uncertainty_quantile=config.kalman.uncertainty_quantile, absolute_heading=absolute)
    pending = steps
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    for t, est in zip(times.tolist(), estimates):
        apply, pending = pending.split(t)
        if pf.initialised:
            pf.predict(apply, t)
        fix = _fix_of(est, config)
        fresh = False
        if fix is not None:
            x, y, r = fix
            if pf.initialised:
                fresh = pf.update(t, np.array([x, y]), r) == "reset"
            else:
                pf.initialise(t, np.array([x, y]), r * pf.sigma_per_radius)
                fresh = True
        out.append((pf.p.copy(), pf.w.copy(), fresh) if pf.initialised else None)
    return out
