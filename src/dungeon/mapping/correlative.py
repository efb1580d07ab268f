"""The 2-D correlative search: the best (yaw, shift) placements of one set of wall points on another.

Gravity is known for both clouds, so matching two clouds of walls is a 3-DoF search in the
horizontal plane. The target's walls become a likelihood field (a Gaussian of the distance to the
nearest wall cell), the source's walls an occupancy raster; for each yaw the source raster is
cross-correlated with the field by FFT, which scores every shift at once (Olson, "Real-time
correlative scan matching", ICRA 2009, does the same on a grid). Used both for loop closures
within a survey (small yaw range, shifts within a few metres of the reported pose) and for
cross-survey alignment (every yaw, every shift).

Placement of a source point ``x`` (2-D): ``R(yaw) (x - pivot) + pivot + shift`` with
``R(a) = [[cos a, -sin a], [sin a, cos a]]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Peak:
    """One placement: yaw (radians) about ``pivot``, then a shift (m); score = mean field value hit."""

    yaw: float
    shift: np.ndarray  # (2,)
    score: float
    pivot: np.ndarray  # (2,)

    def matrix(self) -> np.ndarray:
        """The 3x3 homogeneous 2-D transform of this placement."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        r = np.array([[c, -s], [s, c]])
        m = np.eye(3)
        m[:2, :2] = r
        m[:2, 2] = self.pivot - r @ self.pivot + self.shift
        return m


def _fft_size(n: int) -> int:
    from scipy.fft import next_fast_len

    return int(next_fast_len(int(n), real=True))


def search(src_xy: np.ndarray, tgt_xy: np.ndarray, *, yaws: np.ndarray, cell: float,
           pivot: np.ndarray | None = None, max_shift: float | None = None, sigma: float | None = None,
           shift_penalty: float = 0.0, top: int = 1, per_yaw: int = 5, min_sep_m: float = 0.75,
           min_sep_deg: float = 3.0) -> list[Peak]:
    """The ``top`` best distinct placements of ``src_xy`` (N, 2) on ``tgt_xy`` (M, 2), best first.

    ``yaws`` are the angles tried (radians), about ``pivot`` (default: the source centroid).
    ``max_shift`` bounds the shift (m) around the zero shift (None: anywhere the source overlaps
    the target); ``sigma`` is the likelihood field's width (default: one ``cell``);
    ``shift_penalty`` lowers scores by this share at ``max_shift`` (a mild prior for the reported
    pose). Placements closer than ``min_sep_m`` and ``min_sep_deg`` to a better one are dropped.
    """
    from scipy import ndimage

    src = np.asarray(src_xy, float).reshape(-1, 2)
    tgt = np.asarray(tgt_xy, float).reshape(-1, 2)
    piv = src.mean(axis=0) if pivot is None else np.asarray(pivot, float).reshape(2)
    # source raster: one point per half cell is plenty (speed)
    keys = np.unique(np.floor(src / (cell / 2)).astype(np.int64), axis=0)
    rel = (keys + 0.5) * (cell / 2) - piv
    r_max = float(np.linalg.norm(rel, axis=1).max()) + cell
    pad = (max_shift if max_shift is not None else 0.0) + cell * 2
    lo = np.minimum(tgt.min(axis=0), piv - r_max) - pad
    hi = np.maximum(tgt.max(axis=0), piv + r_max) + pad
    shape = (np.ceil((hi - lo) / cell).astype(int) + 1)
    occ = np.zeros(shape, bool)
    ij = np.floor((tgt - lo) / cell).astype(int)
    occ[ij[:, 0], ij[:, 1]] = True
    dist = ndimage.distance_transform_edt(~occ) * cell
    like = np.exp(-0.5 * (dist / (sigma or cell)) ** 2).astype(np.float32)
    # the source lives in a fixed square raster around the pivot; its cell (0, 0) is lattice cell q0
    side = int(math.ceil(2 * r_max / cell)) + 2
    q0 = np.floor((piv - r_max - lo) / cell).astype(int)
    if max_shift is not None:
        p = int(round(max_shift / cell))
        oi = np.arange(q0[0] - p, q0[0] + p + 1)
        oj = np.arange(q0[1] - p, q0[1] + p + 1)
        gi, gj = np.meshgrid(oi - q0[0], oj - q0[1], indexing="ij")
        prior = 1.0 - shift_penalty * (gi ** 2 + gj ** 2) / max(p * p, 1)
        # only the field the shifted source can reach enters the correlation: crop it (the same
        # sums over a 3-4x smaller FFT); lags then count from the window's corner (li, lj)
        n = side + 2 * p
        win = np.zeros((n, n), np.float32)
        a0, b0 = q0 - p
        ia, ja = max(a0, 0), max(b0, 0)
        ib, jb = min(a0 + n, shape[0]), min(b0 + n, shape[1])
        win[ia - a0:ib - a0, ja - b0:jb - b0] = like[ia:ib, ja:jb]
        like, li, lj = win, oi - a0, oj - b0
        ph = pw = _fft_size(n)
    else:
        ph, pw = _fft_size(shape[0] + side), _fft_size(shape[1] + side)
        oi = np.arange(-side + 1, shape[0])
        oj = np.arange(-side + 1, shape[1])
        li, lj = oi, oj
        prior = None
    f_like = np.fft.rfft2(like, s=(ph, pw))
    foot = max(1, int(round(min_sep_m / cell)))
    cands: list[tuple[float, float, np.ndarray]] = []
    n_src = float(len(rel))
    for a in np.asarray(yaws, float):
        c, s = math.cos(a), math.sin(a)
        rot = rel @ np.array([[c, s], [-s, c]]) + piv  # R(a) applied to row vectors
        q = np.floor((rot - lo) / cell).astype(int) - q0
        ok = (q >= 0).all(1) & (q < side).all(1)
        img = np.zeros((side, side), np.float32)
        img[q[ok, 0], q[ok, 1]] = 1.0
        corr = np.fft.irfft2(np.conj(np.fft.rfft2(img, s=(ph, pw))) * f_like, s=(ph, pw))
        vol = corr[np.ix_(li % ph, lj % pw)] / n_src
        if prior is not None:
            vol = vol * prior
        peaks = (vol == ndimage.maximum_filter(vol, size=2 * foot + 1, mode="constant", cval=-np.inf))
        idx = np.flatnonzero(peaks)
        if len(idx) > per_yaw:
            idx = idx[np.argpartition(vol.ravel()[idx], -per_yaw)[-per_yaw:]]
        for k in idx:
            i, j = divmod(int(k), vol.shape[1])
            shift = np.array([oi[i] - q0[0], oj[j] - q0[1]], float) * cell
            cands.append((float(vol.ravel()[k]), float(a), shift))
    cands.sort(key=lambda x: -x[0])
    out: list[Peak] = []
    sep = math.radians(min_sep_deg)
    for score, a, shift in cands:
        if any(_angle(a - b.yaw) < sep and np.linalg.norm(shift - b.shift) < min_sep_m for b in out):
            continue
        out.append(Peak(a, shift, score, piv))
        if len(out) >= top:
            break
    return out


def _angle(d: float) -> float:
    return abs((d + math.pi) % (2 * math.pi) - math.pi)
