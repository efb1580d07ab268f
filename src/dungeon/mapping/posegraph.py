"""Fragment registration and pose-graph optimization.

* Odometry edges join consecutive fragments with their reported relative pose, weighted by a
  drift model (ICP between windows built from the same drifting poses would be tautological and
  would drown the loop edges).
* Loop candidates are fragment pairs whose reported camera tracks pass within ``loop_radius_m``.
  Each is verified by registration: a coarse 2-D correlative search (gravity is known, so x, z
  and yaw only) against wall points, then point-to-plane ICP. Its information matrix is built
  from the point-to-plane residuals, with the weak directions (a corridor's free axis) zeroed.
* Verified loops then pass three robustness checks before they may move anything (see
  :func:`optimize`): the drift prior (a correction the drift cannot explain is an alias), pairwise
  agreement (loops of the same revisit must close their cycle), and a batch solve that drops the
  worst violated loop and re-solves. Loop covariances are floored at the fragment-model error
  (``loop_sigma_m``): ICP's own figure (millimetres) made every loop, aliases included, rigid.
* Open3D's Levenberg-Marquardt global optimization solves the graph; when the reported poses
  already satisfy the kept loops within their noise, they are returned unchanged.
Fragment frames are the ARKit world axes (y up) translated, so "yaw" is a rotation about y.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dungeon.mapping.camera import invert


@dataclass(frozen=True)
class GraphConfig:
    """Settings of loop detection, registration and optimization."""

    loop_radius_m: float = 3.0
    min_loop_gap_s: float = 30.0
    max_loops_per_fragment: int = 4
    min_track_points: int = 5
    search_m: float = 3.0
    search_yaw_deg: float = 12.0
    search_yaw_step_deg: float = 1.0
    search_cell_m: float = 0.15
    reg_voxel_m: float = 0.1
    icp_distances_m: tuple[float, ...] = (0.4, 0.15)
    hypotheses: int = 4
    prior_floor_m: float = 1.0
    gate_sigmas: float = 3.0
    max_loop_residual_m: float = 0.3  # used by loop_residual() reports only
    max_loop_residual_deg: float = 1.5
    max_odometry_sigmas: float = 3.0
    ambiguity_ratio: float = 0.9
    min_fitness: float = 0.25
    max_rmse_m: float = 0.08
    point_sigma_m: float = 0.05
    effective_points: int = 300
    weak_ratio: float = 0.06
    drift_fraction: float = 0.02
    drift_yaw_deg_per_min: float = 1.5
    drift_tilt_deg: float = 0.2
    drift_floor_m: float = 0.02
    preference_loop_closure: float = 2.0
    edge_prune_threshold: float = 0.25
    loop_sigma_m: float = 0.15  # floor of a loop's 1-sigma error (fragments bent by drift)
    loop_sigma_deg: float = 0.5
    consistency_chi2: float = 16.8  # pairwise cycle test of loops far apart (6 dof, 99 %)
    residual_chi2: float = 12.6  # a loop left violated beyond this after the solve is dropped (95 %)
    keep_raw_chi2: float = 2.0  # mean loop chi2 of the reported poses below which they are kept
    revisit_steps: int = 2  # loops this close on both sides belong to the same revisit
    agree_m: float = 0.35  # ... and must close their cycle within this (+ agree_step_m a step)
    agree_deg: float = 1.0
    agree_step_m: float = 0.05
    agree_step_deg: float = 0.5
    robust_prune: bool = True  # Open3D line-process pass (uncertain loop edges) to prune aliases
    robust_odometry_scale: float = 0.04  # odometry information scale in that pass (sigmas x5)


@dataclass
class PairResult:
    """The outcome of registering fragment ``source`` onto fragment ``target``."""

    source: int
    target: int
    accepted: bool
    transformation: list = field(default_factory=lambda: np.eye(4).tolist())  # source -> target frame
    information: list = field(default_factory=lambda: np.zeros((6, 6)).tolist())
    fitness: float = 0.0
    rmse: float = 0.0
    search_shift_m: float = 0.0
    search_yaw_deg: float = 0.0
    weak_axes: int = 0
    icp_move_m: float = 0.0
    reason: str = ""


def loop_candidates(tracks: list[np.ndarray], spans_s: list[tuple[float, float]],
                    cfg: GraphConfig) -> list[tuple[int, int, int]]:
    """(i, j, score) for fragments apart in time whose reported tracks pass within the radius.

    ``spans_s`` are the windows' (start, end) times; pairs closer than ``min_loop_gap_s`` in time
    are the odometry chain, not loops. The score is the number of track points of ``j`` near
    ``i``'s track; each fragment keeps its best ``max_loops_per_fragment`` candidates.
    """
    from scipy.spatial import cKDTree

    trees = [cKDTree(t) if len(t) else None for t in tracks]
    cands = []
    for i in range(len(tracks)):
        if trees[i] is None:
            continue
        for j in range(i + 1, len(tracks)):
            if spans_s[j][0] - spans_s[i][1] < cfg.min_loop_gap_s or not len(tracks[j]):
                continue
            d, _ = trees[i].query(tracks[j], distance_upper_bound=cfg.loop_radius_m)
            score = int(np.isfinite(d).sum())
            if score >= cfg.min_track_points:
                cands.append((i, j, score))
    cands.sort(key=lambda c: -c[2])
    used: dict[int, int] = {}
    out = []
    for i, j, s in cands:
        if used.get(i, 0) >= cfg.max_loops_per_fragment or used.get(j, 0) >= cfg.max_loops_per_fragment:
            continue
        used[i] = used.get(i, 0) + 1
        used[j] = used.get(j, 0) + 1
        out.append((i, j, s))
    return sorted(out)


def _yaw(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    t = np.eye(4)
    t[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    return t


def _wall_xz(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Horizontal (x, z) positions of wall-like points (normal nearly horizontal)."""
    keep = np.abs(normals[:, 1]) < 0.5
    return points[keep][:, [0, 2]]


def correlative_search(src_pts: np.ndarray, src_nrm: np.ndarray, tgt_pts: np.ndarray,
                       tgt_nrm: np.ndarray, pivot: np.ndarray, cfg: GraphConfig,
                       top: int = 1) -> list[tuple[np.ndarray, float, float, float]]:
    """The best ``top`` distinct (yaw about ``pivot``, x, z shift) of source wall points over the target's.

    Inputs are in the target frame (source already moved by the prior). Each hypothesis is
    (4x4 correction applied on the left, score, shift length m, yaw deg), best first; peaks
    closer than 0.75 m and 3 degrees to a better one are suppressed. Empty without walls.
    """
    from scipy import ndimage, signal

    s2 = _wall_xz(src_pts, src_nrm)
    t2 = _wall_xz(tgt_pts, tgt_nrm)
    if len(s2) < 20 or len(t2) < 20:
        return [(np.eye(4), 0.0, 0.0, 0.0)]
    cell = cfg.search_cell_m
    pad = cfg.search_m + 1.0
    lo = t2.min(0) - pad
    hi = t2.max(0) + pad
    shape = np.ceil((hi - lo) / cell).astype(int) + 1
    occ = np.zeros(shape, bool)
    ij = np.floor((t2 - lo) / cell).astype(int)
    occ[ij[:, 0], ij[:, 1]] = True
    dist = ndimage.distance_transform_edt(~occ) * cell
    like = np.exp(-0.5 * (dist / max(cell, 0.1)) ** 2)
    p = int(round(cfg.search_m / cell))
    n_yaw = int(round(cfg.search_yaw_deg / cfg.search_yaw_step_deg))
    piv = np.asarray(pivot)[[0, 2]]
    yy, xx = np.mgrid[-p:p + 1, -p:p + 1]
    prior = 1.0 - 0.05 * (xx ** 2 + yy ** 2) / max(p * p, 1)
    yaws = np.radians(np.arange(-n_yaw, n_yaw + 1) * cfg.search_yaw_step_deg)
    vol = np.zeros((len(yaws), 2 * p + 1, 2 * p + 1))
    for k, a in enumerate(yaws):
        c, s = np.cos(a), np.sin(a)
        # rotation about y maps (x, z) -> (c x + s z, -s x + c z)
        rel = s2 - piv
        rot = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], 1) + piv
        ij = np.floor((rot - lo) / cell).astype(int)
        ok = (ij >= 0).all(1) & (ij < shape).all(1)
        img = np.zeros(shape, np.float32)
        np.add.at(img, (ij[ok, 0], ij[ok, 1]), 1.0)
        corr = signal.correlate(like, img, mode="full", method="fft")
        c0 = np.array(img.shape) - 1
        vol[k] = corr[c0[0] - p:c0[0] + p + 1, c0[1] - p:c0[1] + p + 1] * prior
    out: list[tuple[np.ndarray, float, float, float]] = []
    order = np.argsort(vol, axis=None)[::-1]
    taken: list[tuple[float, np.ndarray]] = []
    for flat in order[: 50000]:
        k, di, dj = np.unravel_index(flat, vol.shape)
        a = float(yaws[k])
        shift = np.array([(di - p) * cell, (dj - p) * cell])
        if any(abs(a - a2) < np.radians(3.0) and np.linalg.norm(shift - s2_) < 0.75 for a2, s2_ in taken):
            continue
        taken.append((a, shift))
        t = np.eye(4)
        t[:3, 3] = [piv[0], 0.0, piv[1]]
        corr_t = t @ _yaw(a) @ invert(t)
        corr_t[0, 3] += shift[0]
        corr_t[2, 3] += shift[1]
        out.append((corr_t, float(vol[k, di, dj]), float(np.linalg.norm(shift)), float(np.degrees(a))))
        if len(out) >= top:
            break
    return out


def weak_directions(normals: np.ndarray, ratio: float) -> np.ndarray:
    """Unit translation directions (K, 3) the correspondences' normals barely see.

    In a corridor all normals are across it or vertical, so the corridor's axis has an
    eigenvalue near zero in the normal covariance: ICP cannot measure a shift along it.
    """
    if len(normals) == 0:
        return np.eye(3)
    c = normals.T @ normals / len(normals)
    w, v = np.linalg.eigh(c)
    return v[:, w < ratio * max(w.max(), 1e-12)].T


def plane_information(src_pts: np.ndarray, tgt_nrm: np.ndarray, cfg: GraphConfig) -> tuple[np.ndarray, int]:
    """Point-to-plane information (6x6, Open3D order rx ry rz tx ty tz), weak axes unknown.

    ``src_pts`` are matched source points and ``tgt_nrm`` the normals they match, both in the
    source fragment's frame (Open3D's edge error perturbs the source side). Translation directions the normals do not constrain get zero information, so a
    slide along a corridor cannot pull the pose graph.
    """
    if len(src_pts) == 0:
        return np.zeros((6, 6)), 3
    # n . (w x p + t) = w . (p x n) + n . t  (perturbation in the source frame)
    j = np.concatenate([np.cross(src_pts, tgt_nrm), tgt_nrm], axis=1)
    h = j.T @ j / len(j)
    weak = weak_directions(tgt_nrm, cfg.weak_ratio)
    p = np.eye(6)
    for u in weak:
        p[3:, 3:] -= np.outer(u, u)
    h = p.T @ h @ p
    info = h * cfg.effective_points / cfg.point_sigma_m ** 2
    return info, int(len(weak))


def prior_sigma(distance_m: float, cfg: GraphConfig) -> float:
    """How far (m, 1 sigma) the reported relative pose of two fragments may be off after walking ``distance_m``."""
    return max(cfg.prior_floor_m, cfg.drift_fraction * distance_m)


def register_pair(src_path: str, tgt_path: str, src_id: int, tgt_id: int, init: np.ndarray,
                  pivot: np.ndarray, cfg: GraphConfig, prior_sigma_m: float = 1.0) -> PairResult:
    """Verify one loop candidate: correlative search, point-to-plane ICP on several hypotheses, checks.

    Hypotheses are ranked by fitness times a Gaussian prior on their distance from the reported
    relative pose (``prior_sigma_m``): repetitive buildings offer aliases that fit as well as
    the truth but lie further than the drift can explain.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.io.read_point_cloud(src_path).voxel_down_sample(cfg.reg_voxel_m)
    tgt = o3d.io.read_point_cloud(tgt_path).voxel_down_sample(cfg.reg_voxel_m)
    for pc in (src, tgt):
        if not pc.has_normals():
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * cfg.reg_voxel_m, max_nn=30))
    res = PairResult(src_id, tgt_id, False)
    if len(src.points) < 100 or len(tgt.points) < 100:
        res.reason = "too few points"
        return res
    init = np.asarray(init, float)
    sp = np.asarray(src.points) @ init[:3, :3].T + init[:3, 3]
    sn = np.asarray(src.normals) @ init[:3, :3].T
    hyps = correlative_search(sp, sn, np.asarray(tgt.points), np.asarray(tgt.normals),
                              init[:3, 3] if pivot is None else pivot, cfg, top=cfg.hypotheses)
    coarse_src = src.voxel_down_sample(2 * cfg.reg_voxel_m)
    coarse_tgt = tgt.voxel_down_sample(2 * cfg.reg_voxel_m)
    tried = []
    for corr, _, shift, yaw in hyps + [(np.eye(4), 0.0, 0.0, 0.0)]:
        t = corr @ init
        for d in cfg.icp_distances_m[:-1] or cfg.icp_distances_m:
            est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=d))
            t = reg.registration_icp(coarse_src, coarse_tgt, d, t, est,
                                     reg.ICPConvergenceCriteria(max_iteration=15)).transformation
        ev = reg.evaluate_registration(coarse_src, coarse_tgt, 2 * cfg.icp_distances_m[-1], t)
        off = float(np.linalg.norm(np.asarray(t)[:3, 3] - init[:3, 3]))
        score = float(ev.fitness) * float(np.exp(-0.5 * (off / prior_sigma_m) ** 2))
        tried.append((score, np.asarray(t), shift, yaw, corr @ init))
    tried.sort(key=lambda h: -h[0])
    best = tried[0]
    res.search_shift_m, res.search_yaw_deg = best[2], best[3]
    start = best[4]
    est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=cfg.icp_distances_m[-1]))
    result = reg.registration_icp(src, tgt, cfg.icp_distances_m[-1], best[1], est,
                                  reg.ICPConvergenceCriteria(max_iteration=30))
    t = result.transformation
    res.transformation = np.asarray(t).tolist()
    res.fitness, res.rmse = float(result.fitness), float(result.inlier_rmse)
    move = invert(start) @ np.asarray(t)
    res.icp_move_m = float(np.linalg.norm(move[:3, 3]))
    off = float(np.linalg.norm(np.asarray(t)[:3, 3] - init[:3, 3]))
    if off > cfg.gate_sigmas * prior_sigma_m:
        res.reason = f"correction {off:.1f} m exceeds {cfg.gate_sigmas:g} x {prior_sigma_m:.1f} m drift"
        return res
    # a different alignment nearly as good in a direction the geometry constrains: ambiguous
    ev = reg.evaluate_registration(src, tgt, cfg.icp_distances_m[-1], t)
    cs = np.asarray(ev.correspondence_set)
    weak = weak_directions(np.asarray(tgt.normals)[cs[:, 1]], cfg.weak_ratio) if len(cs) else np.eye(3)
    for fit, t2, *_ in tried[1:]:
        d = t2[:3, 3] - np.asarray(t)[:3, 3]
        for u in weak:
            d = d - np.dot(d, u) * u
        apart = float(np.linalg.norm(d))
        if apart > 1.0 and fit > cfg.ambiguity_ratio * best[0]:
            res.reason = f"ambiguous: another alignment {apart:.1f} m away fits {fit:.2f} vs {best[0]:.2f}"
            return res
    if len(cs) < 50:
        res.reason = "no overlap"
        return res
    if res.fitness < cfg.min_fitness:
        res.reason = f"fitness {res.fitness:.2f} < {cfg.min_fitness}"
        return res
    if len(weak) > 1:
        res.reason = "degenerate overlap (only one direction constrained)"
        return res
    if res.rmse > cfg.max_rmse_m:
        res.reason = f"rmse {res.rmse:.3f} > {cfg.max_rmse_m}"
        return res
    # Open3D's edge error is X^-1 Tt^-1 Ts: a perturbation of the *source* frame, so the
    # information is built from source-frame points and normals
    rot = np.asarray(t)[:3, :3]
    p = np.asarray(src.points)[cs[:, 0]]
    n = np.asarray(tgt.normals)[cs[:, 1]] @ rot
    info, weak = plane_information(p, n, cfg)
    res.information = info.tolist()
    res.weak_axes = weak
    res.accepted = True
    return res


def odometry_information(distance_m: float, dt_s: float, cfg: GraphConfig) -> np.ndarray:
    """Information of a reported relative pose from the drift model (Open3D order rx ry rz tx ty tz)."""
    yaw = np.radians(cfg.drift_yaw_deg_per_min * dt_s / 60.0) + np.radians(0.05)
    tilt = np.radians(cfg.drift_tilt_deg)
    horiz = cfg.drift_fraction * distance_m + cfg.drift_floor_m + yaw * distance_m * 0.5
    vert = 0.25 * cfg.drift_fraction * distance_m + cfg.drift_floor_m
    sig = np.array([tilt, yaw, tilt, horiz, vert, horiz])
    return np.diag(1.0 / sig ** 2)


def _pose_graph(references: list[np.ndarray], odometry: list[tuple[int, int, np.ndarray]],
                loops: list[PairResult], loop_infos: list[np.ndarray], *, uncertain: bool,
                odometry_scale: float = 1.0):
    """An Open3D pose graph: one node per fragment, odometry edges, then loop edges."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    g = reg.PoseGraph()
    for r in references:
        g.nodes.append(reg.PoseGraphNode(np.asarray(r, float)))
    for i, j, info in odometry:
        meas = invert(references[j]) @ references[i]
        g.edges.append(reg.PoseGraphEdge(i, j, meas, info * odometry_scale, uncertain=False))
    for lp, info in zip(loops, loop_infos):
        g.edges.append(reg.PoseGraphEdge(lp.source, lp.target, np.asarray(lp.transformation),
                                         info, uncertain=uncertain))
    return g


def _optimize(g, cfg: GraphConfig) -> None:
    """Open3D's global Levenberg-Marquardt optimization of ``g`` in place."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    opt = reg.GlobalOptimizationOption(
        max_correspondence_distance=cfg.icp_distances_m[-1], edge_prune_threshold=cfg.edge_prune_threshold,
        preference_loop_closure=cfg.preference_loop_closure, reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(g, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), opt)


def _solve(references: list[np.ndarray], odometry: list[tuple[int, int, np.ndarray]],
           loops: list[PairResult], cfg: GraphConfig, infos: list[np.ndarray] | None = None) -> list[np.ndarray]:
    loop_infos = [np.asarray(lp.information) if infos is None else infos[k] for k, lp in enumerate(loops)]
    g = _pose_graph(references, odometry, loops, loop_infos, uncertain=False)
    if loops:
        _optimize(g, cfg)
    return [np.asarray(n.pose) for n in g.nodes]


def loop_residual(lp: PairResult, poses: list[np.ndarray]) -> tuple[float, float]:
    """(metres in the directions the loop constrains, degrees) by which ``poses`` violate a loop."""
    from scipy.spatial.transform import Rotation

    e = invert(np.asarray(lp.transformation)) @ invert(poses[lp.target]) @ poses[lp.source]
    info_t = np.asarray(lp.information)[3:, 3:]
    w, v = np.linalg.eigh(info_t)
    keep = v[:, w > 1e-9 * max(w.max(), 1e-30)]
    t = keep.T @ e[:3, 3]
    ang = float(np.degrees(np.linalg.norm(Rotation.from_matrix(e[:3, :3]).as_rotvec())))
    return float(np.linalg.norm(t)), ang


def odometry_strain(references: list[np.ndarray], odometry: list[tuple[int, int, np.ndarray]],
                    poses: list[np.ndarray]) -> float:
    """Largest Mahalanobis distance (sigmas of the drift model) by which ``poses`` bend an odometry edge."""
    worst = 0.0
    for i, j, info in odometry:
        meas = invert(references[j]) @ references[i]
        e = invert(meas) @ invert(poses[j]) @ poses[i]
        r = e[:3, :3]
        v = np.array([(r[2, 1] - r[1, 2]) / 2, (r[0, 2] - r[2, 0]) / 2, (r[1, 0] - r[0, 1]) / 2, *e[:3, 3]])
        worst = max(worst, float(np.sqrt(max(v @ info @ v, 0.0))))
    return worst


def rotvec_error(e: np.ndarray) -> np.ndarray:
    """6-vector (Open3D order rx ry rz tx ty tz) of a small 4x4 error transform."""
    from scipy.spatial.transform import Rotation

    return np.concatenate([Rotation.from_matrix(e[:3, :3]).as_rotvec(), e[:3, 3]])


def loop_covariance(lp: PairResult, cfg: GraphConfig) -> np.ndarray:
    """Realistic 6x6 covariance of a verified loop: ICP's own figure floored at the fragment-model error.

    Fragments are integrated from drifting poses (a 1-2 % scale error bends a 20 s window by
    ~0.2 m), so a loop is never better than ``loop_sigma_m`` / ``loop_sigma_deg``; directions
    the geometry does not constrain (a corridor's axis) get a huge variance.
    """
    info = np.asarray(lp.information, float)
    w, v = np.linalg.eigh(info)
    big = 1e4
    good = w > 1e-9 * max(w.max(), 1e-30)
    cov = (v[:, good] / w[good]) @ v[:, good].T + big * (v[:, ~good] @ v[:, ~good].T)
    cov[:3, :3] += np.eye(3) * np.radians(cfg.loop_sigma_deg) ** 2
    cov[3:, 3:] += np.eye(3) * cfg.loop_sigma_m ** 2
    return cov


def loop_information(lp: PairResult, cfg: GraphConfig) -> np.ndarray:
    """Information used in the pose graph: the inverse of :func:`loop_covariance`, weak axes zeroed."""
    info = np.linalg.inv(loop_covariance(lp, cfg))
    return (info + info.T) / 2


def _chain_covariance(odo_cov: np.ndarray, a: int, b: int) -> np.ndarray:
    """Covariance of the reported relative pose of fragments ``a`` and ``b``.

    Drift is systematic (a yaw rate, a scale error), so the standard deviations of the steps add
    up along the chain rather than their variances.
    """
    lo, hi = min(a, b), max(a, b)
    if hi <= lo:
        return np.zeros((6, 6))
    sig = np.sqrt(np.clip(np.diagonal(odo_cov[lo:hi], axis1=1, axis2=2), 0, None)).sum(0)
    return np.diag(sig ** 2)


def _odometry_covariances(references: list[np.ndarray], odometry: list[tuple[int, int, np.ndarray]]) -> np.ndarray:
    cov = np.zeros((max(len(references) - 1, 0), 6, 6))
    for i, j, info in odometry:
        if j == i + 1:
            cov[i] = np.linalg.inv(info)
    return cov


def loop_correction_sigmas(lp: PairResult, references: list[np.ndarray], odo_cov: np.ndarray,
                           cfg: GraphConfig) -> float:
    """Mahalanobis distance of a loop's correction (measured vs reported relative pose) under the drift prior."""
    rep = invert(references[lp.target]) @ references[lp.source]
    v = rotvec_error(invert(rep) @ np.asarray(lp.transformation))
    cov = _chain_covariance(odo_cov, lp.source, lp.target) + loop_covariance(lp, cfg)
    return float(np.sqrt(max(v @ np.linalg.solve(cov, v), 0.0)))


def pair_consistency(a: PairResult, b: PairResult, references: list[np.ndarray], odo_cov: np.ndarray,
                     cfg: GraphConfig, covs: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """Mahalanobis distance of the cycle loop a -> odometry -> loop b -> odometry (0 when they agree).

    Two loops of the same revisit are joined by short odometry chains, so they must agree
    closely; loops far apart in time are tested only as loosely as the drift allows.
    """
    v = _cycle_error(a, b, references)
    cov = (_chain_covariance(odo_cov, a.source, b.source) + _chain_covariance(odo_cov, a.target, b.target)
           + (sum(covs) if covs is not None else loop_covariance(a, cfg) + loop_covariance(b, cfg)))
    return float(np.sqrt(max(v @ np.linalg.solve(cov, v), 0.0)))


def _cycle_error(a: PairResult, b: PairResult, references: list[np.ndarray]) -> np.ndarray:
    ra = [np.asarray(r, float) for r in references]
    ss = invert(ra[a.source]) @ ra[b.source]  # reported source a -> source b
    tt = invert(ra[a.target]) @ ra[b.target]
    return rotvec_error(invert(ss) @ invert(np.asarray(a.transformation)) @ tt @ np.asarray(b.transformation))


def _weak_translation(lp: PairResult) -> np.ndarray:
    h = np.asarray(lp.information, float)[3:, 3:]
    w, v = np.linalg.eigh(h)
    return v[:, w <= 1e-9 * max(w.max(), 1e-30)].T


def same_revisit_agree(a: PairResult, b: PairResult, references: list[np.ndarray], cfg: GraphConfig) -> bool | None:
    """For two loops of the same revisit (fragments at most ``revisit_steps`` apart on both sides):
    do they close their cycle within ``agree_m`` / ``agree_deg`` (plus a little per odometry step)?

    Only directions both loops constrain are compared (a corridor slide is not a disagreement).
    None when the loops are not of the same revisit.
    """
    ds, dt = abs(a.source - b.source), abs(a.target - b.target)
    if ds > cfg.revisit_steps or dt > cfg.revisit_steps:
        return None
    v = _cycle_error(a, b, references)
    t = v[3:].copy()
    weak = [u for u in np.concatenate([_weak_translation(a), _weak_translation(b)]) if len(u)]
    basis: list[np.ndarray] = []
    for u in weak:  # orthonormal basis of the weak directions
        for q in basis:
            u = u - np.dot(u, q) * q
        if np.linalg.norm(u) > 1e-6:
            basis.append(u / np.linalg.norm(u))
    for q in basis:
        t = t - np.dot(t, q) * q
    steps = ds + dt
    ang = float(np.degrees(np.linalg.norm(v[:3])))
    return bool(np.linalg.norm(t) <= cfg.agree_m + cfg.agree_step_m * steps
                and ang <= cfg.agree_deg + cfg.agree_step_deg * steps)


def consistent_set(loops: list[PairResult], references: list[np.ndarray], odo_cov: np.ndarray,
                   cfg: GraphConfig) -> list[int]:
    """Indices of a large set of mutually consistent loops (greedy maximum clique of pairwise agreement)."""
    n = len(loops)
    ok = np.eye(n, dtype=bool)
    lim = np.sqrt(cfg.consistency_chi2)
    covs = [loop_covariance(lp, cfg) for lp in loops]
    for i in range(n):
        for j in range(i + 1, n):
            near = same_revisit_agree(loops[i], loops[j], references, cfg)
            if near is None:
                near = pair_consistency(loops[i], loops[j], references, odo_cov, cfg, (covs[i], covs[j])) <= lim
            ok[i, j] = ok[j, i] = near
    degree = ok.sum(1)
    members: list[int] = []
    for k in sorted(range(n), key=lambda k: (-degree[k], -loops[k].fitness)):
        if all(ok[k, m] for m in members):
            members.append(k)
    return sorted(members)


def robust_prune(references: list[np.ndarray], odometry: list[tuple[int, int, np.ndarray]],
                 loops: list[PairResult], cfg: GraphConfig) -> set[int]:
    """Indices of the loops Open3D's robust optimization keeps (loop edges uncertain, line process).

    Odometry is softened (``robust_odometry_scale``) so that a large but real drift is not
    mistaken for an alias; aliases still cannot all be satisfied together and get pruned.
    """
    g = _pose_graph(references, odometry, loops, [loop_information(lp, cfg) for lp in loops],
                    uncertain=True, odometry_scale=cfg.robust_odometry_scale)
    _optimize(g, cfg)
    kept = {(e.source_node_id, e.target_node_id) for e in g.edges if e.uncertain}
    return {k for k, lp in enumerate(loops) if (lp.source, lp.target) in kept}


def _loop_chi2(lp: PairResult, poses: list[np.ndarray], info: np.ndarray) -> float:
    v = rotvec_error(invert(np.asarray(lp.transformation)) @ invert(poses[lp.target]) @ poses[lp.source])
    return float(max(v @ info @ v, 0.0))


def optimize(references: list[np.ndarray], odometry: list[tuple[int, int, np.ndarray]],
             loops: list[PairResult], cfg: GraphConfig) -> tuple[list[np.ndarray], dict]:
    """Pose-graph optimization of the loops that survive the drift prior and agree with each other.

    1. prior gate: a loop's correction must be within ``gate_sigmas`` of the drift accumulated
       between its fragments (odometry chain) plus the loop's own (floored) uncertainty;
    2. agreement: the largest set of loops that pairwise close their cycles
       (``consistency_chi2``) is kept; aliases disagree with the loops of the same revisit;
    3. one batch solve, then the worst loop left violated beyond ``residual_chi2`` (or an
       odometry edge bent beyond ``max_odometry_sigmas``) is dropped and the graph re-solved;
    2b. Open3D's robust optimization (loop edges uncertain) prunes loops that the others and
       the softened odometry cannot reconcile (ignored when it would prune every loop);
    4. if the reported poses already satisfy the kept loops within their noise (mean chi2 per
       loop below ``keep_raw_chi2``), the correction is noise: the reported poses are returned.
    Rejected loops get ``accepted = False`` and a ``reason``. Returns fragment-to-world poses and counts.
    """
    refs = [np.asarray(r, float) for r in references]
    odo_cov = _odometry_covariances(refs, odometry)
    cands = [lp for lp in loops if lp.accepted]
    gated = []
    for lp in cands:
        m = loop_correction_sigmas(lp, refs, odo_cov, cfg)
        if m > cfg.gate_sigmas:
            lp.accepted = False
            lp.reason = f"correction {m:.1f} sigma beyond the drift prior"
        else:
            gated.append(lp)
    members = set(consistent_set(gated, refs, odo_cov, cfg))
    kept = []
    for k, lp in enumerate(gated):
        if k in members:
            kept.append(lp)
        else:
            lp.accepted = False
            lp.reason = "disagrees with the other loops (cycle not closed)"
    stats = {"nodes": len(refs), "odometry_edges": len(odometry), "loop_edges": len(cands),
             "loops_after_prior": len(gated), "loops_consistent": len(kept), "solves": 0}
    if cfg.robust_prune and kept:
        alive = robust_prune(refs, odometry, kept, cfg)
        # pruning every loop means the drift exceeds the model, not that all loops are aliases
        if alive:
            for k, lp in enumerate(kept):
                if k not in alive:
                    lp.accepted = False
                    lp.reason = "pruned by the robust (line-process) optimization"
            kept = [lp for k, lp in enumerate(kept) if k in alive]
    stats["loops_robust"] = len(kept)
    poses = refs
    while kept:
        infos = [loop_information(lp, cfg) for lp in kept]
        trial = _solve(refs, odometry, kept, cfg, infos)
        stats["solves"] += 1
        chi = [_loop_chi2(lp, trial, inf) for lp, inf in zip(kept, infos)]
        worst = int(np.argmax(chi))
        strain = odometry_strain(refs, odometry, trial)
        if chi[worst] <= cfg.residual_chi2 and strain <= cfg.max_odometry_sigmas:
            poses = trial
            break
        bad = kept.pop(worst)
        bad.accepted = False
        bad.reason = (f"inconsistent with the other edges (loop chi2 {chi[worst]:.1f}; "
                      f"odometry bent {strain:.1f} sigma)")
    raw_chi = float(np.mean([_loop_chi2(lp, refs, loop_information(lp, cfg)) for lp in kept])) if kept else 0.0
    opt_chi = float(np.mean([_loop_chi2(lp, poses, loop_information(lp, cfg)) for lp in kept])) if kept else 0.0
    kept_raw = bool(kept) and raw_chi <= cfg.keep_raw_chi2
    if kept_raw:
        poses = refs
    stats.update(loop_edges_kept=len(kept), loop_chi2_raw=raw_chi, loop_chi2_optimized=opt_chi,
                 kept_reported=kept_raw or not kept)
    return poses, stats
