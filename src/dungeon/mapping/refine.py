"""Frame-to-model refinement: each depth frame's pose nudged onto the surfaces its neighbours see.

After the pose graph has fixed the drift, single frames still sit a few millimetres to a
centimetre off the surfaces the frames around them agree on (tracking jitter), which thickens the
walls. For every frame of the map's frame cache, the model is the frames within
``neighbours_s`` seconds (not the frame itself) at their current poses; the frame's confident
pixels are matched to it by projective association (a point is looked up where it falls in each
neighbour's depth map) and the pose is solved by robust point-to-plane Gauss-Newton.

The solve only moves the frame along directions the surfaces constrain: the eigen-directions of
the normal equations that fewer than ``min_constraint`` of the points pin down (along an empty
corridor, the corridor's own direction) are left as they were, so a frame cannot slide along
the corridor. Corrections larger than ``max_shift_m`` / ``max_turn_deg`` are refused (a wrong
match, not jitter), and their slow part (a moving mean over ``highpass_s``) is removed, so the
refinement only takes out what varies from frame to frame: the drift correction stays the pose
graph's. Corrections at the cache frames are interpolated in time to every frame (camera-local,
so they follow the camera).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dungeon.config import Config, setting
from dungeon.mapping.camera import ARKIT_TO_CV
from dungeon.mapping.rigid import invert, rotvec, rotvec_matrix

#: cache rows refined by one worker task
CHUNK = 48
#: half-width (model pixels) of the differences a model normal is taken from
NORMAL_SPAN = 2


@dataclass(frozen=True)
class RefineConfig(Config):
    """Frame-to-model refinement of every cached frame's pose (after the pose graph)."""

    enabled: bool = setting(True, help="refine each frame's pose against its neighbours' depth")
    neighbours_s: float = setting(1.0, help="the model of a frame: frames within this many seconds (s)", gt=0)
    max_neighbours: int = setting(6, help="at most this many model frames (nearest in time)", ge=1)
    pixel_step: int = setting(6, help="use every n-th depth pixel of the frame being refined", ge=1)
    model_step: int = setting(2, help="model depth maps at every n-th pixel", ge=1)
    iterations: int = setting(4, help="Gauss-Newton iterations a pass", ge=1)
    passes: int = setting(2, help="refinement passes over all frames", ge=1)
    max_dist_m: float = setting(0.05, help="a match farther than this is not used (m)", gt=0)
    huber_m: float = setting(0.01, help="robust (Huber) scale of point-to-plane residuals (m)", gt=0)
    min_constraint: float = setting(0.2, help="a direction is solved only if this share of the points "
                                    "constrains it (root of the normal-equation eigenvalue)", gt=0, le=1)
    max_shift_m: float = setting(0.05, help="corrections moving a frame more than this are refused (m)", gt=0)
    max_turn_deg: float = setting(1.0, help="corrections turning a frame more than this are refused (deg)", gt=0)
    max_frames: int = setting(400, help="refine at most this many frames (evenly spaced; the others "
                              "get their neighbours' corrections, interpolated in time)", ge=2)
    highpass_s: float = setting(2.0, help="the moving mean of the corrections over this many seconds is "
                                "removed (0: keep it)", ge=0)


@dataclass(frozen=True)
class RefineStats:
    """What the refinement did."""

    frames: int  # cache frames
    refined: int  # solved and kept
    refused: int  # solved, but moved too far (or too few matches)
    interpolated: int  # not solved (beyond ``max_frames``): their neighbours' corrections
    median_shift_m: float
    median_turn_deg: float


class _Frames:
    """Camera-space point and normal maps of the cache rows a chunk needs (OpenCV camera axes)."""

    def __init__(self, cache: Any, rows: np.ndarray, cfg: RefineConfig) -> None:
        self.cfg = cfg
        self.k = np.asarray(cache.intrinsics, float)
        self.pts: dict[int, np.ndarray] = {}
        self.nrm: dict[int, np.ndarray] = {}
        self.ok: dict[int, np.ndarray] = {}
        self.src: dict[int, np.ndarray] = {}
        self.world: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        with cache.depth() as depth:
            for r in rows:
                self._add(int(r), np.asarray(depth[int(r)], np.float32))

    def _add(self, r: int, d: np.ndarray) -> None:
        s = self.cfg.model_step
        k = self.k[r]
        v, u = np.mgrid[0:d.shape[0]:s, 0:d.shape[1]:s]
        z = d[::s, ::s]
        p = np.stack([(u - k[0, 2]) / k[0, 0] * z, (v - k[1, 2]) / k[1, 1] * z, z], -1).astype(np.float32)
        ok = z > 0
        g = NORMAL_SPAN  # central differences over +-g model pixels: normals not ruled by depth noise
        a = np.zeros_like(p)
        b = np.zeros_like(p)
        a[:, g:-g] = p[:, 2 * g:] - p[:, :-2 * g]
        b[g:-g] = p[2 * g:] - p[:-2 * g]
        okn = np.zeros_like(ok)
        okn[g:-g, g:-g] = (ok[g:-g, g:-g] & ok[g:-g, 2 * g:] & ok[g:-g, :-2 * g]
                           & ok[2 * g:, g:-g] & ok[:-2 * g, g:-g])
        reach = 0.05 * 2 * g * s * np.maximum(z, 0.3)  # no normal across a depth edge
        okn &= (np.linalg.norm(a, axis=-1) < reach) & (np.linalg.norm(b, axis=-1) < reach)
        n = np.cross(a, b)
        ln = np.linalg.norm(n, axis=-1)
        okn &= ln > 0
        self.pts[r], self.nrm[r], self.ok[r] = p, n / np.maximum(ln, 1e-12)[..., None], okn
        step = max(1, self.cfg.pixel_step // s)
        self.src[r] = p[::step, ::step][okn[::step, ::step]].astype(float)

    def place(self, cv: dict[int, np.ndarray]) -> None:
        """World-frame point and normal maps (flat) of every frame at its pose ``cv[r]`` (OpenCV axes)."""
        for r, t in cv.items():
            rot = t[:3, :3].astype(np.float32)
            self.world[r] = (self.pts[r].reshape(-1, 3) @ rot.T + t[:3, 3].astype(np.float32),
                             self.nrm[r].reshape(-1, 3) @ rot.T)


def _solve_frame(frames: _Frames, r: int, nbs: list[int], cv: dict[int, np.ndarray], cfg: RefineConfig
                 ) -> np.ndarray | None:
    """World-frame correction (4x4, about the frame's points' centre) of row ``r``; None if it cannot be solved."""
    src_c = frames.src[r]
    if len(src_c) < 50 or not nbs:
        return None
    t = cv[r]
    src = src_c @ t[:3, :3].T + t[:3, 3]
    c = src.mean(0)
    rot, shift = np.eye(3), np.zeros(3)
    s = cfg.model_step
    h, w = frames.ok[nbs[0]].shape
    inv = np.stack([invert(cv[j]) for j in nbs])  # (B, 4, 4) world -> neighbour camera
    fx = np.array([frames.k[j][0, 0] for j in nbs])[:, None]
    fy = np.array([frames.k[j][1, 1] for j in nbs])[:, None]
    cx = np.array([frames.k[j][0, 2] for j in nbs])[:, None]
    cy = np.array([frames.k[j][1, 2] for j in nbs])[:, None]
    model_p = np.concatenate([frames.world[j][0] for j in nbs])
    model_n = np.concatenate([frames.world[j][1] for j in nbs])
    model_ok = np.concatenate([frames.ok[j].ravel() for j in nbs])
    rt = np.swapaxes(inv[:, :3, :3], 1, 2)
    off = (np.arange(len(nbs)) * h * w)[:, None]
    solved = False
    for _ in range(cfg.iterations):
        p = (src - c) @ rot.T + c + shift
        pc = np.matmul(p[None], rt) + inv[:, None, :3, 3]  # (B, N, 3) in each neighbour's camera
        z = pc[..., 2]
        front = z > 0.1
        zz = np.where(front, z, 1.0)
        u = np.rint((fx * pc[..., 0] / zz + cx) / s).astype(np.int64)
        v = np.rint((fy * pc[..., 1] / zz + cy) / s).astype(np.int64)
        front &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        flat = np.where(front, off + v * w + u, 0)
        front &= model_ok[flat]
        b, n_idx = np.nonzero(front)
        f = flat[b, n_idx]
        pw, qw = p[n_idx], model_p[f]
        d = pw - qw
        close = np.einsum("ij,ij->i", d, d) < cfg.max_dist_m ** 2
        if close.sum() < 50:
            return None
        pw, qw, nw = pw[close], qw[close].astype(float), model_n[f[close]].astype(float)
        res = np.einsum("ij,ij->i", nw, pw - qw)
        jac = np.concatenate([np.cross(pw - c, nw), nw], 1)
        wt = np.minimum(1.0, cfg.huber_m / np.maximum(np.abs(res), 1e-12))
        hess = (jac * wt[:, None]).T @ jac / len(res)
        grad = (jac * wt[:, None]).T @ res / len(res)
        ev, vec = np.linalg.eigh(hess)
        good = ev > cfg.min_constraint ** 2
        if not good.any():
            return None
        step = -(vec[:, good] @ ((vec[:, good].T @ grad) / ev[good]))
        rot = rotvec_matrix(step[:3]) @ rot
        shift = shift + step[3:]
        solved = True
    if not solved:
        return None
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = c - rot @ c + shift
    return out


def _neighbours(times_s: np.ndarray, r: int, cfg: RefineConfig) -> list[int]:
    near = np.flatnonzero(np.abs(times_s - times_s[r]) <= cfg.neighbours_s)
    near = near[near != r]
    order = np.argsort(np.abs(times_s[near] - times_s[r]), kind="stable")
    return sorted(int(j) for j in near[order[:cfg.max_neighbours]])


def refine_chunk(cache_folder: str, rows: list[int], poses_arkit: np.ndarray, cfg: RefineConfig
                 ) -> list[np.ndarray | None]:
    """Corrections (world frame, left-multiplied; None: not solved) of some cache rows (run in a worker)."""
    from dungeon.mapping.fragments import FrameCache

    cache = FrameCache.load(Path(cache_folder))
    times_s = (np.asarray(cache.times_ns, np.int64) - int(cache.times_ns[0])) / 1e9
    nbs = {r: _neighbours(times_s, r, cfg) for r in rows}
    need = np.unique(np.concatenate([np.asarray(rows, int)] + [np.asarray(v, int) for v in nbs.values()]))
    frames = _Frames(cache, need, cfg)
    cv = {int(j): np.asarray(poses_arkit[int(j)], float) @ ARKIT_TO_CV for j in need}
    frames.place(cv)
    return [_solve_frame(frames, int(r), nbs[r], cv, cfg) for r in rows]


def _highpass(times_s: np.ndarray, local: np.ndarray, window_s: float) -> np.ndarray:
    """Camera-local 6-vectors (M, 6) minus their moving mean over ``window_s`` (centred)."""
    if window_s <= 0:
        return local
    csum = np.vstack([np.zeros((1, 6)), np.cumsum(local, axis=0)])
    lo = np.searchsorted(times_s, times_s - window_s / 2, side="left")
    hi = np.searchsorted(times_s, times_s + window_s / 2, side="right")
    return local - (csum[hi] - csum[lo]) / np.maximum(hi - lo, 1)[:, None]


def _to_local(poses: np.ndarray, world: list[np.ndarray | None], cfg: RefineConfig) -> tuple[np.ndarray, np.ndarray]:
    """Camera-local 6-vectors (rotvec, shift) of world corrections; and which were accepted."""
    out = np.zeros((len(poses), 6))
    ok = np.zeros(len(poses), bool)
    for r, d in enumerate(world):
        if d is None:
            continue
        local = invert(poses[r]) @ d @ poses[r]
        vec = np.concatenate([rotvec(local[:3, :3]), local[:3, 3]])
        if np.linalg.norm(vec[3:]) <= cfg.max_shift_m and np.degrees(np.linalg.norm(vec[:3])) <= cfg.max_turn_deg:
            out[r], ok[r] = vec, True
    return out, ok


def _compose(poses: np.ndarray, local: np.ndarray) -> np.ndarray:
    m = np.tile(np.eye(4), (len(local), 1, 1))
    m[:, :3, :3] = rotvec_matrix(local[:, :3])
    m[:, :3, 3] = local[:, 3:]
    return np.asarray(poses, float) @ m


def refine_poses(cache: Any, poses_arkit: np.ndarray, cfg: RefineConfig | None = None, runner: Any = None,
                 tick: Any = None) -> tuple[np.ndarray, np.ndarray, RefineStats]:
    """Refined poses of the cache rows (M, 4, 4) ARKit; their camera-local corrections (M, 6); stats."""
    cfg = cfg or RefineConfig()
    poses = np.asarray(poses_arkit, float).copy()
    times_s = (np.asarray(cache.times_ns, np.int64) - int(cache.times_ns[0])) / 1e9
    total = np.zeros((len(poses), 6))
    accepted = np.zeros(len(poses), bool)
    todo = np.arange(len(poses))
    if len(todo) > cfg.max_frames:
        todo = np.unique(np.linspace(0, len(poses) - 1, cfg.max_frames).round().astype(int))
    chunk = CHUNK
    for _ in range(cfg.passes):
        groups = [todo[a:a + chunk].tolist() for a in range(0, len(todo), chunk)]
        args = [(str(cache.folder), g, poses, cfg) for g in groups]
        if runner is None:
            results = []
            for a in args:
                results.append(refine_chunk(*a))
                if tick:
                    tick(1)
        else:
            results = runner.map(refine_chunk, args, tick)
        world = [d for res in results for d in res]
        local, ok = _to_local(poses[todo], world, cfg)
        if len(todo) < len(poses):  # the frames not refined take their neighbours' corrections
            local = np.stack([np.interp(times_s, times_s[todo[ok]], local[ok, k]) if ok.any()
                              else np.zeros(len(poses)) for k in range(6)], 1)
            ok_all = np.zeros(len(poses), bool)
            ok_all[todo[ok]] = True
            ok = np.ones(len(poses), bool) if ok.any() else ok_all
            accepted |= ok_all
        else:
            accepted |= ok
        local = _highpass(times_s, local, cfg.highpass_s) * ok[:, None]
        poses = _compose(poses, local)
        total += local
    n = int(accepted.sum())
    n_todo = len(todo)
    shift = np.linalg.norm(total[accepted, 3:], axis=1) if n else np.zeros(1)
    turn = np.degrees(np.linalg.norm(total[accepted, :3], axis=1)) if n else np.zeros(1)
    stats = RefineStats(len(poses), n, int(n_todo - n), int(len(poses) - n_todo), float(np.median(shift)),
                        float(np.median(turn)))
    return poses, total, stats


def spread_corrections(times_all: np.ndarray, poses_all: np.ndarray, cache_times: np.ndarray,
                       local: np.ndarray) -> np.ndarray:
    """Every frame's pose with the cache frames' camera-local corrections interpolated in time."""
    t = (np.asarray(times_all, np.int64) - int(cache_times[0])) / 1e9
    tc = (np.asarray(cache_times, np.int64) - int(cache_times[0])) / 1e9
    lv = np.stack([np.interp(t, tc, local[:, k]) for k in range(6)], 1)
    return _compose(poses_all, lv)
