"""Which verified loops to believe: the drift prior, cycle agreement, and the drift level they imply.

A loop measures the relative pose of two fragments; the odometry chain between them predicts
it too, with an uncertainty that grows along the chain (the drift model). The checks here are
Mahalanobis tests of a loop against that prediction, and of two loops against each other (the
cycle loop a -> chain -> loop b -> chain must close). Loop covariances are floored at the
fragment-model error (``loop_sigma_m``): ICP's own figure (millimetres) made every loop,
aliases included, rigid.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dungeon.mapping.registration import PairResult
from dungeon.mapping.rigid import error_vector, invert, rotation_angle_deg

#: variance (m^2 or rad^2) given to directions a loop does not constrain (a corridor's axis)
UNCONSTRAINED_VARIANCE = 1e4


def _kept_directions(info: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(info)
    return w > 1e-9 * max(w.max(), 1e-30), w, v


def loop_covariance(lp: PairResult, loop_sigma_m: float, loop_sigma_deg: float) -> np.ndarray:
    """Realistic 6x6 covariance of a verified loop: ICP's own figure floored at the fragment-model error.

    Fragments are integrated from drifting poses (a 1-2 % scale error bends a 20 s window by
    ~0.2 m), so a loop is never better than ``loop_sigma_m`` / ``loop_sigma_deg``; directions
    the geometry does not constrain get a huge variance.
    """
    good, w, v = _kept_directions(np.asarray(lp.information, float))
    cov = (v[:, good] / w[good]) @ v[:, good].T + UNCONSTRAINED_VARIANCE * (v[:, ~good] @ v[:, ~good].T)
    cov[:3, :3] += np.eye(3) * np.radians(loop_sigma_deg) ** 2
    cov[3:, 3:] += np.eye(3) * loop_sigma_m ** 2
    return cov


def loop_information(lp: PairResult, loop_sigma_m: float, loop_sigma_deg: float) -> np.ndarray:
    """Information used in the pose graph: the inverse of :func:`loop_covariance`."""
    info = np.linalg.inv(loop_covariance(lp, loop_sigma_m, loop_sigma_deg))
    return (info + info.T) / 2


def chain_covariance(odo_cov: np.ndarray, a: int, b: int) -> np.ndarray:
    """Covariance of the reported relative pose of fragments ``a`` and ``b``.

    Drift is systematic (a yaw rate, a scale error), so the standard deviations of the steps add
    up along the chain rather than their variances.
    """
    lo, hi = min(a, b), max(a, b)
    if hi <= lo:
        return np.zeros((6, 6))
    sig = np.sqrt(np.clip(np.diagonal(odo_cov[lo:hi], axis1=1, axis2=2), 0, None)).sum(0)
    return np.diag(sig ** 2)


def reported_relative(lp: PairResult, references: Sequence[np.ndarray]) -> np.ndarray:
    """The relative pose (source -> target frame) the odometry chain reports for a loop."""
    return invert(np.asarray(references[lp.target])) @ np.asarray(references[lp.source])


def correction_vector(lp: PairResult, references: Sequence[np.ndarray]) -> np.ndarray:
    """6-vector of the correction a loop asks for (measured vs reported relative pose)."""
    return error_vector(invert(reported_relative(lp, references)) @ np.asarray(lp.transformation))


def correction_sigmas(lp: PairResult, references: Sequence[np.ndarray], odo_cov: np.ndarray,
                      loop_cov: np.ndarray) -> float:
    """Mahalanobis distance of a loop's correction under the drift prior plus the loop's own error."""
    v = correction_vector(lp, references)
    cov = chain_covariance(odo_cov, lp.source, lp.target) + loop_cov
    return float(np.sqrt(max(v @ np.linalg.solve(cov, v), 0.0)))


#: indices (Open3D order rx ry rz tx ty tz, fragment frames y up) of yaw and of the horizontal shift
YAW, HORIZONTAL = [1], [3, 5]


def _fit_factor(chi2_at, lo: float, hi: float) -> float:
    """The factor in [lo, hi] where ``chi2_at`` (decreasing) crosses 1 (bisection on log scale)."""
    if chi2_at(lo) <= 1.0:
        return lo
    if chi2_at(hi) >= 1.0:
        return hi
    a, b = np.log(lo), np.log(hi)
    for _ in range(30):
        m = 0.5 * (a + b)
        if chi2_at(float(np.exp(m))) > 1.0:
            a = m
        else:
            b = m
    return float(np.exp(0.5 * (a + b)))


def fit_drift_level(loops: Sequence[PairResult], references: Sequence[np.ndarray], odo_cov: np.ndarray,
                    loop_covs: Sequence[np.ndarray], lo: float, hi: float) -> np.ndarray:
    """Factors (6,) on the drift model's sigmas that make the loops' corrections typical (mean chi2 = 1).

    Yaw and the horizontal shift are fitted separately (a harsh yaw drift with an accurate
    scale, or the reverse, are both common); tilt and height keep the model's level.
    """
    level = np.ones(6)
    if not loops:
        return level
    vs = [correction_vector(lp, references) for lp in loops]
    chains = [chain_covariance(odo_cov, lp.source, lp.target) for lp in loops]
    for idx in (YAW, HORIZONTAL):
        sub = np.ix_(idx, idx)

        def chi2_at(f: float, idx=idx, sub=sub) -> float:
            out = []
            for v, c, lc in zip(vs, chains, loop_covs):
                cov = f * f * c[sub] + lc[sub]
                keep = np.diag(lc[sub]) < UNCONSTRAINED_VARIANCE / 10  # directions the loop measures
                if keep.any():
                    k = np.flatnonzero(keep)
                    out.append(float(v[idx][k] @ np.linalg.solve(cov[np.ix_(k, k)], v[idx][k])) / len(k))
            return float(np.mean(out)) if out else 0.0

        level[idx] = _fit_factor(chi2_at, lo, hi)
    return level


def scaled_covariance(cov: np.ndarray, level: np.ndarray) -> np.ndarray:
    """A covariance with its sigmas multiplied by ``level`` (6,)."""
    return cov * np.outer(level, level)


def cycle_error(a: PairResult, b: PairResult, references: Sequence[np.ndarray]) -> np.ndarray:
    """6-vector by which loop a, the chain, loop b and the chain back fail to close."""
    ra = [np.asarray(r, float) for r in references]
    ss = invert(ra[a.source]) @ ra[b.source]  # reported source a -> source b
    tt = invert(ra[a.target]) @ ra[b.target]
    return error_vector(invert(ss) @ invert(np.asarray(a.transformation)) @ tt @ np.asarray(b.transformation))


def pair_consistencies(loops: Sequence[PairResult], references: Sequence[np.ndarray], odo_cov: np.ndarray,
                       covs: Sequence[np.ndarray], pairs: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Mahalanobis distances (P,) of the cycles loop a -> odometry -> loop b -> odometry, for ``pairs`` (P, 2).

    0 when two loops agree. Two loops of the same revisit are joined by short odometry chains, so
    they must agree closely; loops far apart in time are tested only as loosely as the drift
    allows. Batched: the test over every two loops of a long survey is quadratic in the loops.
    """
    from scipy.spatial.transform import Rotation

    pairs = np.asarray(pairs, int).reshape(-1, 2)
    out = np.zeros(len(pairs))
    if not len(pairs):
        return out
    ra = np.asarray([np.asarray(r, float) for r in references])
    src = np.array([lp.source for lp in loops])
    tgt = np.array([lp.target for lp in loops])
    x = np.asarray([np.asarray(lp.transformation, float) for lp in loops])
    x_inv = invert(x)
    c = np.asarray(covs, float)
    # chain sigmas between fragments: differences of the cumulated per-edge sigmas
    steps = np.sqrt(np.clip(np.diagonal(odo_cov, axis1=1, axis2=2), 0, None)) if len(odo_cov) else np.zeros((0, 6))
    cum = np.concatenate([np.zeros((1, 6)), np.cumsum(steps, axis=0)])

    def chain(u: np.ndarray, w: np.ndarray) -> np.ndarray:
        lo, hi = np.minimum(u, w), np.maximum(u, w)
        return (cum[hi] - cum[lo]) ** 2

    for k in range(0, len(pairs), chunk):
        a, b = pairs[k:k + chunk, 0], pairs[k:k + chunk, 1]
        ss = invert(ra[src[a]]) @ ra[src[b]]
        tt = invert(ra[tgt[a]]) @ ra[tgt[b]]
        e = invert(ss) @ x_inv[a] @ tt @ x[b]
        v = np.concatenate([Rotation.from_matrix(e[:, :3, :3]).as_rotvec(), e[:, :3, 3]], axis=1)
        cov = c[a] + c[b]
        diag = chain(src[a], src[b]) + chain(tgt[a], tgt[b])
        cov[:, np.arange(6), np.arange(6)] += diag
        m = np.einsum("pi,pi->p", v, np.linalg.solve(cov, v[..., None])[..., 0])
        out[k:k + chunk] = np.sqrt(np.maximum(m, 0.0))
    return out


def _weak_translation(lp: PairResult) -> np.ndarray:
    h = np.asarray(lp.information, float)[3:, 3:]
    w, v = np.linalg.eigh(h)
    return v[:, w <= 1e-9 * max(w.max(), 1e-30)].T


def same_revisit_agree(a: PairResult, b: PairResult, references: Sequence[np.ndarray], revisit_steps: int,
                       agree_m: float, agree_deg: float, agree_step_m: float, agree_step_deg: float) -> bool | None:
    """For two loops of the same revisit (fragments at most ``revisit_steps`` apart on both sides):
    do they close their cycle within ``agree_m`` / ``agree_deg`` (plus a little per odometry step)?

    Only directions both loops constrain are compared (a corridor slide is not a disagreement).
    None when the loops are not of the same revisit.
    """
    ds, dt = abs(a.source - b.source), abs(a.target - b.target)
    if ds > revisit_steps or dt > revisit_steps:
        return None
    v = cycle_error(a, b, references)
    t = v[3:].copy()
    basis: list[np.ndarray] = []
    for u in np.concatenate([_weak_translation(a), _weak_translation(b)]):  # orthonormal basis of weak directions
        for q in basis:
            u = u - np.dot(u, q) * q
        if np.linalg.norm(u) > 1e-6:
            basis.append(u / np.linalg.norm(u))
    for q in basis:
        t = t - np.dot(t, q) * q
    steps = ds + dt
    ang = float(np.degrees(np.linalg.norm(v[:3])))
    return bool(np.linalg.norm(t) <= agree_m + agree_step_m * steps and ang <= agree_deg + agree_step_deg * steps)


def loop_residual(lp: PairResult, poses: Sequence[np.ndarray]) -> tuple[float, float]:
    """(metres in the directions the loop constrains, degrees) by which ``poses`` violate a loop."""
    e = invert(np.asarray(lp.transformation)) @ invert(np.asarray(poses[lp.target])) @ np.asarray(poses[lp.source])
    good, _, v = _kept_directions(np.asarray(lp.information)[3:, 3:])
    t = v[:, good].T @ e[:3, 3]
    return float(np.linalg.norm(t)), rotation_angle_deg(e[:3, :3])


def loop_chi2(lp: PairResult, poses: Sequence[np.ndarray], info: np.ndarray) -> float:
    """Chi-square of a loop's error under ``poses`` with the information it carries in the graph."""
    v = error_vector(invert(np.asarray(lp.transformation)) @ invert(np.asarray(poses[lp.target]))
                     @ np.asarray(poses[lp.source]))
    return float(max(v @ info @ v, 0.0))
