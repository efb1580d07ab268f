"""Bridges: the scene just before a break registered onto the scene just after it.

Where the odometry chain breaks (:mod:`dungeon.mapping.breaks`) the surveyor has not moved far:
the last seconds before and the first seconds after the break see the same walls. Their depth,
back-projected with the poses of each side (the jump removed), is registered like a loop
(:func:`dungeon.mapping.registration.register_clouds`); the result is the world correction that
joins the piece after the break onto the piece before it.

Measured limit (issue 22, simulated 5-8 minute surveys): lost tracking mostly happens in a fast
turn, and then the two scenes need not overlap at all. On seeds 3, 7, 13 and 21 every refused
lost-tracking bridge had an ICP fitness of 0.00 at the true correction (0.15 m), so the refusals
(tilted or too-far corrections, no overlap) are right and a better-constrained registration of
the same two clouds cannot help; such breaks are left to the loops. Only the depth recorded
while the pose was frozen sees the turn.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dataclasses import dataclass, replace

from dungeon.mapping.breaks import Break, BreakConfig
from dungeon.mapping.loopcheck import loop_covariance
from dungeon.mapping.quickcloud import VoxelAccumulator, backproject
from dungeon.mapping.registration import PairResult, RegistrationConfig, register_clouds


@dataclass(frozen=True)
class Bridge:
    """A registered break: the correction joining the piece after it onto the piece before it."""

    pair: PairResult  # registration in a frame centred on ``pivot`` (source: after, target: before)
    pivot: np.ndarray  # (3,) world position of the break

    def correction(self) -> np.ndarray:
        """World transform moving the after-side poses onto the before side (directions it measures only)."""
        if not self.pair.verified:
            return np.eye(4)
        x = np.asarray(self.pair.transformation, float).copy()
        info = np.asarray(self.pair.information, float)[3:, 3:]
        w, v = np.linalg.eigh(info)
        for u in v[:, w <= 1e-9 * max(w.max(), 1e-30)].T:  # a slide along a corridor is not measured
            x[:3, 3] -= np.dot(x[:3, 3], u) * u
        t = np.eye(4)
        t[:3, 3] = self.pivot
        return t @ x @ np.linalg.inv(t)

    def covariance(self, loop_sigma_m: float, loop_sigma_deg: float, unmeasured_m: float) -> np.ndarray:
        """6x6 covariance of :meth:`correction`; unmeasured directions get ``unmeasured_m``."""
        if not self.pair.verified:
            return np.diag([0.0, 0.0, 0.0, unmeasured_m ** 2, unmeasured_m ** 2, unmeasured_m ** 2])
        cov = loop_covariance(self.pair, loop_sigma_m, loop_sigma_deg)
        w, v = np.linalg.eigh(cov[3:, 3:])
        cov[3:, 3:] = (v * np.minimum(w, unmeasured_m ** 2 + loop_sigma_m ** 2)) @ v.T
        return cov


def _cloud(cache: Any, poses: np.ndarray, rows: np.ndarray, voxel: float, origin: np.ndarray):
    import open3d as o3d

    acc = VoxelAccumulator(voxel)
    with cache.depth() as depth:
        for r in rows:
            acc.add(backproject(np.asarray(depth[r], np.float32), cache.intrinsics[r], poses[r], pixel_step=4)
                    - origin)
    pts = acc.points()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    return pc


def bridge(cache: Any, poses: np.ndarray, trusted: np.ndarray, br: Break, index: int, cfg: BreakConfig,
           reg: RegistrationConfig) -> Bridge:
    """Register the trusted frames after ``br`` onto those before it (cache rows).

    ``poses`` are the cache rows' poses with the jumps removed; the registration maps the
    after-side cloud onto the before-side cloud in a frame centred on the break
    (``source`` / ``target`` are -1 - index: not fragments).
    """
    t = np.asarray(cache.times_ns, np.int64)
    idx = np.asarray(cache.indices)
    a = int(np.searchsorted(idx, br.start))  # first row at or after the break
    b = int(np.searchsorted(idx, br.end))
    span = int(cfg.bridge_s * 1e9)
    before = np.flatnonzero(trusted[:a] & (t[:a] >= t[max(a - 1, 0)] - span - int(cfg.guard_s * 1e9)))
    after = b + np.flatnonzero(trusted[b:] & (t[b:] <= t[min(b, len(t) - 1)] + span + int(cfg.guard_s * 1e9)))
    pivot = poses[max(a - 1, 0), :3, 3].copy()
    if len(before) < 3 or len(after) < 3:
        return Bridge(PairResult(-1 - index, -1 - index, False, reason="too few trusted frames around the break",
                                 kind="bridge"), pivot)
    tgt = _cloud(cache, poses, before, reg.reg_voxel_m, pivot)
    src = _cloud(cache, poses, after, reg.reg_voxel_m, pivot)
    bridge_reg = replace(reg, min_fitness=cfg.bridge_min_fitness, search_m=cfg.bridge_search_m)
    res = register_clouds(src, tgt, -1 - index, -1 - index, np.eye(4), np.zeros(3), bridge_reg, cfg.bridge_sigma_m,
                          kind="bridge")
    return Bridge(res, pivot)
