"""Where the recorded ARKit poses cannot be trusted: relocalization jumps and lost tracking.

ARKit's poses are continuous while it tracks; they are not when it relocalizes (the whole world
shifts in one frame) or when tracking is limited (the pose freezes, then catches up). Such a
place is a *break*: the odometry chain is cut there and the pieces are joined again by
registration and loop closures (:mod:`dungeon.mapping.pipeline`).

Detection, from the poses first:

* a **jump**: a step that departs from the constant-velocity prediction of its neighbours by more
  than ``jump_m`` / ``jump_deg`` (plus what acceleration can explain over the step's duration,
  plus ``noise_sigmas`` robust sigmas of the walk's own residuals); real ARKit at 60 fps has a
  residual of 0.2 mm median, 10 mm at most (the 354-frame MultiScan sample);
* **lost tracking**: the pose frozen (steps below ``freeze_m``) for at least ``min_freeze_s``,
  up to the end of the catch-up that follows;

then from the depth: a jump the scene does not show. The frames on either side are compared
under the reported relative pose and under the pose with the jump removed; a jump is confirmed
when the scene agrees with the smooth motion (``depth_margin``), rejected when it agrees with the
jump (then the camera really moved). A frozen pose is confirmed when the depth changed while the
pose did not (a surveyor standing still is not a break).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dungeon.config import Config, setting
from dungeon.mapping.rigid import invert, rotation_angle_deg, rotvec


@dataclass(frozen=True)
class BreakConfig(Config):
    """Detection of relocalization jumps and lost tracking in the recorded poses and depth."""

    detect: bool = setting(True, help="look for jumps and lost tracking and cut the odometry chain there")
    jump_m: float = setting(0.05, help="a step this far (m) from the constant-velocity prediction is a jump", gt=0)
    jump_deg: float = setting(1.0, help="... or turned this much (deg) beyond the prediction", gt=0)
    max_accel: float = setting(3.0, help="walking acceleration that explains a departure (m/s^2)", ge=0)
    max_angular_accel_deg: float = setting(200.0, help="angular acceleration that explains a turn (deg/s^2)", ge=0)
    noise_sigmas: float = setting(8.0, help="a departure must also exceed this many robust sigmas of the walk's", gt=0)
    freeze_m: float = setting(0.0005, help="steps shorter than this (m) and ...", ge=0)
    freeze_deg: float = setting(0.02, help="... turning less than this (deg) are a frozen pose", ge=0)
    min_freeze_s: float = setting(0.25, help="a frozen stretch this long (s) is lost tracking", gt=0)
    settle_s: float = setting(1.0, help="departures this soon (s) after a catch-up belong to it, not a new jump",
                              ge=0)
    guard_s: float = setting(0.3, help="frames this close (s) to a break are not used for fragments", ge=0)
    depth_check: bool = setting(True, help="confirm or reject each break with the depth frames around it")
    depth_margin: float = setting(0.15, help="inlier-share margin by which one motion must explain the depth better",
                                  gt=0, lt=1)
    depth_tolerance_m: float = setting(0.05, help="a projected depth pixel agrees within this (+2 % of range)", gt=0)
    bridge: bool = setting(True, help="register the scene just before a break onto the scene just after it")
    bridge_s: float = setting(4.0, help="seconds of depth on each side of a break used to bridge it", gt=0)
    bridge_sigma_m: float = setting(0.5, help="how far (m, 1 sigma) the repaired pose may still be off at a break",
                                    gt=0)
    bridge_search_m: float = setting(1.5, help="the bridge's correlative search looks this far (m)", gt=0)
    bridge_min_fitness: float = setting(0.15, help="a bridge registration below this fitness is refused "
                                        "(the two sides overlap only in part)", ge=0, le=1)
    jump_sigma_m: float = setting(0.05, help="error (m) left across a jump once the depth confirmed its removal", gt=0)
    jump_sigma_deg: float = setting(0.3, help="... and its yaw error (deg)", gt=0)


@dataclass(frozen=True)
class Break:
    """One place where the recorded poses jump or tracking was lost (recording frame indices)."""

    kind: str  # 'jump' | 'tracking_lost'
    start: int  # first frame whose pose is not trusted
    end: int  # first frame trusted again (exclusive end of the break)
    t_ns: int  # time of ``start``
    size_m: float  # position jump (for lost tracking: the catch-up's departure)
    size_deg: float
    correction: np.ndarray  # (4, 4) world correction that removes the jump (identity for lost tracking)
    depth: dict = field(default_factory=dict)  # inlier shares under the reported and the smooth motion
    verdict: str = "poses"  # 'poses' (no depth to tell), 'confirmed by depth', 'rejected by depth'

    @property
    def kept(self) -> bool:
        """Whether the break cuts the odometry chain."""
        return self.verdict != "rejected by depth"

    def as_dict(self) -> dict:
        """JSON form for ``map_run.json``."""
        return {"kind": self.kind, "start_frame": self.start, "end_frame": self.end, "t_ns": self.t_ns,
                "size_m": self.size_m, "size_deg": self.size_deg, "verdict": self.verdict, "kept": self.kept,
                "depth": self.depth}


def _mad(x: np.ndarray) -> float:
    x = np.asarray(x, float)
    if len(x) == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _predict(v: np.ndarray, k: int, skip: set[int] | None = None) -> np.ndarray:
    """Rate of step ``k`` predicted from its neighbours (their mean: constant acceleration through k)."""
    idx = [i for i in (k - 1, k + 1) if 0 <= i < len(v) and not (skip and i in skip)]
    if len(idx) < 2:
        idx = [i for i in range(max(0, k - 2), min(len(v), k + 3)) if i != k and not (skip and i in skip)]
    return np.mean(v[idx], axis=0) if idx else np.zeros(v.shape[1:])


def pose_breaks(times_ns: np.ndarray, poses: np.ndarray, cfg: BreakConfig) -> list[Break]:
    """Jumps and frozen stretches found in the recorded poses alone (recording frame indices)."""
    t = np.asarray(times_ns, np.int64)
    T = np.asarray(poses, float)
    n = len(t)
    if n < 8 or not cfg.detect:
        return []
    dt = np.maximum(np.diff(t) / 1e9, 1e-6)  # step k goes from frame k to k + 1
    step = np.diff(T[:, :3, 3], axis=0)
    rel = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])  # R_k^T R_{k+1}
    w = rotvec(rel)
    vel, omega = step / dt[:, None], w / dt[:, None]
    moving = np.linalg.norm(step, axis=1)
    frozen = (moving < cfg.freeze_m) & (np.degrees(np.linalg.norm(w, axis=1)) < cfg.freeze_deg)
    # frozen stretches (runs of frozen steps lasting min_freeze_s)
    runs: list[tuple[int, int]] = []
    k = 0
    while k < len(frozen):
        if frozen[k]:
            j = k
            while j < len(frozen) and frozen[j]:
                j += 1
            if (t[j] - t[k]) / 1e9 >= cfg.min_freeze_s:
                runs.append((k, j))  # steps k..j-1 frozen: frames k..j share a pose
            k = j
        else:
            k += 1
    in_run = np.zeros(len(step), bool)
    for a, b in runs:
        in_run[a:b] = True
    skip = set(np.flatnonzero(in_run).tolist())
    res_m = np.zeros(len(step))
    res_deg = np.zeros(len(step))
    for k in range(len(step)):
        if in_run[k]:
            continue
        res_m[k] = np.linalg.norm(step[k] - _predict(vel, k, skip=skip) * dt[k])
        res_deg[k] = np.degrees(np.linalg.norm(w[k] - _predict(omega, k, skip=skip) * dt[k]))
    ok = ~in_run
    lim_m = cfg.jump_m + 0.5 * cfg.max_accel * dt ** 2
    lim_deg = cfg.jump_deg + 0.5 * cfg.max_angular_accel_deg * dt ** 2
    lim_m = np.maximum(lim_m, cfg.noise_sigmas * _mad(res_m[ok]))
    lim_deg = np.maximum(lim_deg, cfg.noise_sigmas * _mad(res_deg[ok]))
    out: list[Break] = []
    # lost tracking: the frozen run plus the catch-up after it (steps unlike the walk that follows)
    for a, b in runs:
        c = b
        while c < len(step) - 1 and (t[c] - t[b]) / 1e9 < 3.0:
            after = vel[c + 1:c + 4]
            if np.linalg.norm(vel[c] - after.mean(axis=0)) * dt[c] <= lim_m[c] and \
                    np.linalg.norm(omega[c] - omega[c + 1:c + 4].mean(axis=0)) * dt[c] <= np.radians(lim_deg[c]):
                break
            c += 1
        end = min(n - 1, c + 1)  # first frame after the catch-up
        size = float(np.linalg.norm(T[end, :3, 3] - T[a, :3, 3]))
        out.append(Break("tracking_lost", int(a + 1), int(end), int(t[a + 1]), size,
                         rotation_angle_deg(T[a, :3, :3].T @ T[end, :3, :3]), np.eye(4)))
    caught = np.zeros(len(step), bool)
    for br in out:  # a departure shortly after a catch-up is the catch-up still settling
        caught[max(0, br.start - 1):min(len(step), br.end + int(np.searchsorted(t[br.end:], t[br.end] + cfg.settle_s * 1e9)))] = True
    # jumps: local maxima of the departure beyond the limit, outside the lost stretches
    bad = ok & ~caught & ((res_m > lim_m) | (res_deg > lim_deg))
    for k in np.flatnonzero(bad):
        lo, hi = max(0, k - 1), min(len(step), k + 2)
        score = res_m / lim_m + res_deg / lim_deg
        if score[k] < score[lo:hi].max():
            continue
        pred = np.eye(4)
        v_pred = _predict(vel, k, skip=skip) * dt[k]
        w_pred = _predict(omega, k, skip=skip) * dt[k]
        from scipy.spatial.transform import Rotation

        pred[:3, :3] = T[k, :3, :3] @ Rotation.from_rotvec(w_pred).as_matrix()
        pred[:3, 3] = T[k, :3, 3] + v_pred
        corr = pred @ invert(T[k + 1])  # maps the jumped pose (and all after it) back onto the smooth path
        out.append(Break("jump", int(k + 1), int(k + 1), int(t[k + 1]), float(res_m[k]), float(res_deg[k]), corr))
    return sorted(out, key=lambda b: b.start)


# ----------------------------------------------------------------------------------------- depth
def depth_agreement(depth_a: np.ndarray, k_a: np.ndarray, depth_b: np.ndarray, k_b: np.ndarray,
                    rel_cv: np.ndarray, tol_m: float, pixel_step: int = 4) -> float | None:
    """Share of frame a's depth pixels that land on frame b's depth under ``rel_cv`` (b_from_a, OpenCV axes).

    None when too few pixels can be compared (blank or out-of-view frames).
    """
    d = np.asarray(depth_a, np.float32)[::pixel_step, ::pixel_step]
    v, u = np.mgrid[0:depth_a.shape[0]:pixel_step, 0:depth_a.shape[1]:pixel_step]
    ok = np.isfinite(d) & (d > 0)
    if ok.sum() < 100:
        return None
    z = d[ok].astype(float)
    pts = np.stack([(u[ok] - k_a[0, 2]) / k_a[0, 0] * z, (v[ok] - k_a[1, 2]) / k_a[1, 1] * z, z], 1)
    q = pts @ rel_cv[:3, :3].T + rel_cv[:3, 3]
    front = q[:, 2] > 0.1
    q = q[front]
    ub = np.round(q[:, 0] / q[:, 2] * k_b[0, 0] + k_b[0, 2]).astype(int)
    vb = np.round(q[:, 1] / q[:, 2] * k_b[1, 1] + k_b[1, 2]).astype(int)
    h, w = depth_b.shape
    inside = (ub >= 0) & (ub < w) & (vb >= 0) & (vb < h)
    if inside.sum() < 100:
        return None
    db = np.asarray(depth_b, np.float32)[vb[inside], ub[inside]]
    zb = q[inside, 2]
    valid = np.isfinite(db) & (db > 0)
    if valid.sum() < 100:
        return None
    return float(np.mean(np.abs(db[valid] - zb[valid]) < tol_m + 0.02 * zb[valid]))


def _cv(t: np.ndarray) -> np.ndarray:
    from dungeon.mapping.camera import arkit_to_open3d

    return arkit_to_open3d(t)


def check_with_depth(breaks: list[Break], cache: Any, cfg: BreakConfig) -> list[Break]:
    """Each break with the depth's verdict (frames from the frame cache around it)."""
    if not cfg.depth_check or not breaks:
        return breaks
    depth = cache.depth()
    idx = np.asarray(cache.indices)
    out = []
    for br in breaks:
        a = int(np.searchsorted(idx, br.start)) - 1  # last cached row before the break
        b = int(np.searchsorted(idx, br.end))  # first cached row at or after its end
        if br.kind == "tracking_lost":  # compare the frames inside the frozen stretch
            rows = np.flatnonzero((idx >= br.start) & (idx < br.end))
            a, b = (int(rows[0]), int(rows[-1])) if len(rows) >= 2 else (a, b)
        if a < 0 or b >= len(idx) or a == b:
            out.append(br)
            continue
        pa, pb = cache.poses[a], cache.poses[b]
        rep = invert(_cv(pb)) @ _cv(pa)
        inl_rep = depth_agreement(depth[a], cache.intrinsics[a], depth[b], cache.intrinsics[b], rep,
                                  cfg.depth_tolerance_m)
        if br.kind == "jump":
            smooth = invert(_cv(br.correction @ pb)) @ _cv(pa)
            inl_alt = depth_agreement(depth[a], cache.intrinsics[a], depth[b], cache.intrinsics[b], smooth,
                                      cfg.depth_tolerance_m)
            info = {"rows": [a, b], "inliers_reported": inl_rep, "inliers_without_jump": inl_alt}
            if inl_rep is None and inl_alt is None:
                verdict = "poses"
            elif inl_rep is None or inl_alt is None:  # one motion throws the scene out of view: the other wins
                verdict = "confirmed by depth" if inl_rep is None and inl_alt >= 0.5 else (
                    "rejected by depth" if inl_alt is None and inl_rep >= 0.5 else "poses")
            elif inl_alt >= inl_rep + cfg.depth_margin:
                verdict = "confirmed by depth"
            elif inl_rep >= inl_alt + cfg.depth_margin:
                verdict = "rejected by depth"
            else:
                verdict = "poses"
        else:
            # frozen pose: if the scene stayed put too, the surveyor stood still
            info = {"rows": [a, b], "inliers_frozen_pose": inl_rep}
            if inl_rep is None:
                verdict = "poses"
            elif inl_rep < 1.0 - cfg.depth_margin * 2:
                verdict = "confirmed by depth"
            else:
                verdict = "rejected by depth"
        out.append(Break(br.kind, br.start, br.end, br.t_ns, br.size_m, br.size_deg, br.correction, info, verdict))
    depth.close()
    return out


# ----------------------------------------------------------------------------------------- repair
def smooth_poses(times_ns: np.ndarray, poses: np.ndarray, breaks: list[Break]) -> np.ndarray:
    """The poses with every confirmed jump removed and every lost stretch bridged (for odometry and fragments).

    After a jump the depth confirmed, all later poses are moved by its correction (so the walk is
    continuous; a jump the depth could not check stays: it may be motion); frames of a lost
    stretch are interpolated between the last good frame before and the first good one after.
    """
    from scipy.spatial.transform import Rotation, Slerp

    out = np.array(poses, dtype=float, copy=True)
    t = np.asarray(times_ns, np.int64)
    for br in sorted((b for b in breaks if b.kept), key=lambda b: b.start):
        if br.kind == "jump":  # removed only where the depth shows the scene did not move
            if br.verdict == "confirmed by depth":
                out[br.start:] = br.correction @ out[br.start:]
            continue
        a, b = br.start - 1, min(br.end, len(out) - 1)
        if b <= a + 1:
            continue
        u = (t[a + 1:b] - t[a]) / max(t[b] - t[a], 1)
        out[a + 1:b, :3, 3] = (1 - u)[:, None] * out[a, :3, 3] + u[:, None] * out[b, :3, 3]
        out[a + 1:b, :3, :3] = Slerp([0, 1], Rotation.from_matrix([out[a, :3, :3], out[b, :3, :3]]))(u).as_matrix()
    return out


def trusted_frames(times_ns: np.ndarray, breaks: list[Break], guard_s: float) -> np.ndarray:
    """(N,) bool: frames far enough from every kept break to be integrated into fragments."""
    t = np.asarray(times_ns, np.int64)
    ok = np.ones(len(t), bool)
    g = int(guard_s * 1e9)
    for br in breaks:
        if not br.kept:
            continue
        t0 = t[max(br.start - 1, 0)] - g
        t1 = t[min(br.end, len(t) - 1)] + g
        ok &= ~((t > t0) & (t < t1))
    return ok


def segments(n: int, breaks: list[Break]) -> list[tuple[int, int]]:
    """Frame ranges [a, b) between kept breaks (a break's frames belong to the range after it)."""
    cuts = sorted({b.start for b in breaks if b.kept})
    edges = [0] + [c for c in cuts if 0 < c < n] + [n]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]
