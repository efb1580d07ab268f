"""Rigid transforms: inverse, applying one, a yaw-only transform, the one rotation-error convention, small-error vectors.

The rotation error between two poses is the geodesic angle of their relative rotation
(``|rotvec(R_a^T R_b)|``, degrees) everywhere in the product: loop residuals, alignment errors
against the simulator's truth, cycle checks and break sizes.
"""

from __future__ import annotations

import math

import numpy as np


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) (..., 4, 4)."""
    t = np.asarray(t, dtype=float)
    r = t[..., :3, :3]
    rt = np.swapaxes(r, -1, -2)
    out = np.zeros_like(t)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def apply(t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (N, 3) through a 4x4 transform."""
    p = np.asarray(pts, float)
    return p @ t[:3, :3].T + t[:3, 3]


def yaw_transform(yaw_rad: float, t: np.ndarray | tuple = (0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 rotation about z by ``yaw_rad`` then translation ``t``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = np.asarray(t, float)
    return m


def rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3) (axis times angle, radians)."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(r, float)
    flat = r.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(r.shape[:-2] + (3,))


def rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3): the inverse of :func:`rotvec`."""
    from scipy.spatial.transform import Rotation

    v = np.asarray(v, float)
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(v.shape[:-1] + (3, 3))


def rotation_angle_deg(r: np.ndarray) -> float:
    """Geodesic angle (degrees) of a rotation matrix: THE rotation-error convention."""
    r = np.asarray(r, float)[:3, :3]
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def error_vector(e: np.ndarray) -> np.ndarray:
    """6-vector (Open3D order rx ry rz tx ty tz) of a small 4x4 error transform."""
    return np.concatenate([rotvec(np.asarray(e, float)[:3, :3]), np.asarray(e, float)[:3, 3]])


def transform_error(estimated: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) between two 4x4 transforms."""
    est, tru = np.asarray(estimated, float), np.asarray(truth, float)
    return rotation_angle_deg(tru[:3, :3].T @ est[:3, :3]), float(np.linalg.norm(est[:3, 3] - tru[:3, 3]))
