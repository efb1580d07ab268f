"""Carry corrected fragment poses back to every frame, blended across window overlaps."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from dungeon.errors import InputError
from dungeon.mapping.camera import invert
from dungeon.types import Trajectory


def _quat(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_quat()


def _mat(q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


def blend_weights(times_ns: np.ndarray, spans_ns: Sequence[tuple[int, int]]) -> np.ndarray:
    """(N, F) weights: a hat over each window (zero at its ends), rows summing to 1.

    A frame outside every window takes the window whose middle is nearest. Because each weight
    falls to zero at its window's edge, the blend has no jump where a window starts or ends.
    """
    t = np.asarray(times_ns, dtype=np.float64)
    w = np.zeros((len(t), len(spans_ns)))
    for k, (a, b) in enumerate(spans_ns):
        u = (t - a) / max(b - a, 1)
        w[:, k] = np.clip(1.0 - np.abs(2.0 * u - 1.0), 0.0, None)
    # ends of the walk: the first (last) window alone keeps full weight up to its middle
    if len(spans_ns):
        a0, b0 = spans_ns[0]
        first = t <= (a0 + b0) / 2
        w[first, 0] = np.maximum(w[first, 0], 1.0)
        a1, b1 = spans_ns[-1]
        last = t >= (a1 + b1) / 2
        w[last, -1] = np.maximum(w[last, -1], 1.0)
    s = w.sum(1)
    empty = s <= 0
    if empty.any():
        mids = np.array([(a + b) / 2 for a, b in spans_ns])
        w[np.flatnonzero(empty), np.argmin(np.abs(t[empty, None] - mids[None]), axis=1)] = 1.0
        s = w.sum(1)
    return w / s[:, None]


def corrections(references: Sequence[np.ndarray], optimized: Sequence[np.ndarray]) -> np.ndarray:
    """(F, 4, 4) world corrections ``optimized @ inv(reference)`` of each fragment."""
    return np.stack([np.asarray(o) @ invert(np.asarray(r)) for r, o in zip(references, optimized)])


def apply(poses: np.ndarray, times_ns: np.ndarray, spans_ns: Sequence[tuple[int, int]],
          corr: np.ndarray) -> np.ndarray:
    """Corrected camera-to-world poses (N, 4, 4): the weighted blend of each window's correction."""
    poses = np.asarray(poses, dtype=float)
    w = blend_weights(times_ns, spans_ns)
    n = len(poses)
    pos = np.zeros((n, 3))
    qsum = np.zeros((n, 4))
    qref = None
    for k in range(len(corr)):
        rows = np.flatnonzero(w[:, k] > 0)
        if not len(rows):
            continue
        moved = corr[k] @ poses[rows]
        pos[rows] += w[rows, k, None] * moved[:, :3, 3]
        q = _quat(moved[:, :3, :3])
        if qref is None:
            qref = np.zeros((n, 4))
        first = ~qref.any(1)
        first_rows = rows[first[rows]]
        qref[first_rows] = q[first[rows]]
        sign = np.sign((q * qref[rows]).sum(1))
        sign[sign == 0] = 1.0
        qsum[rows] += w[rows, k, None] * q * sign[:, None]
    qsum /= np.linalg.norm(qsum, axis=1, keepdims=True)
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = _mat(qsum)
    out[:, :3, 3] = pos
    return out


def write_jsonl(path: Path, times_ns: np.ndarray, positions: np.ndarray) -> None:
    """The original project's trajectory.jsonl (epoch ns, ARKit-frame location), atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as fh:
        for t, p in zip(np.asarray(times_ns, dtype=np.int64), np.asarray(positions, float)):
            fh.write(json.dumps({"timestamp": int(t), "location": [float(p[0]), float(p[1]), float(p[2])]}) + "\n")
    tmp.replace(path)


def read_jsonl(path: Path) -> Trajectory:
    """Read a trajectory.jsonl written by :func:`write_jsonl` (frame 'arkit')."""
    path = Path(path)
    times, pos = [], []
    with open(path) as fh:
        for n, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
                times.append(int(obj["timestamp"]))
                loc = [float(v) for v in obj["location"]]
                if len(loc) != 3:
                    raise ValueError
                pos.append(loc)
            except (ValueError, KeyError, TypeError):
                raise InputError('expected {"timestamp": int ns, "location": [x, y, z]}', path=path, line=n) from None
    if not times:
        raise InputError("empty trajectory", path=path)
    return Trajectory(np.asarray(times, np.int64), np.asarray(pos, float), None, "arkit")
