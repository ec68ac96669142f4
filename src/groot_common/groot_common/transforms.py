"""Rigid transforms as 4×4 numpy matrices, and quaternions in ROS order (x, y, z, w).

tf2 is not available from PyPI (docs/architecture.md): static transforms are kept as matrices and composed here.
"""

from __future__ import annotations

import numpy as np

# A quaternion further than this from unit norm is treated as corrupt rather than renormalised.
QUATERNION_NORM_TOLERANCE = 1e-2
RIGID_TOLERANCE = 1e-4


def quaternion_to_matrix(q_xyzw, *, name: str = "quaternion") -> np.ndarray:
    """3×3 rotation from a quaternion (x, y, z, w); renormalises a nearly unit quaternion."""
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{name}: expected 4 finite values (x, y, z, w), got {q_xyzw!r}")
    norm = np.linalg.norm(q)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise ValueError(f"{name}: expected a unit quaternion, got norm {norm:.4f}")
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(rotation) -> np.ndarray:
    """Quaternion (x, y, z, w) with w ≥ 0 from a 3×3 rotation matrix (Shepperd's method, stable near 180°)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def make_transform(translation, q_xyzw, *, name: str = "transform") -> np.ndarray:
    """4×4 homogeneous transform from a translation and a quaternion (x, y, z, w)."""
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"{name}.translation: expected 3 finite values, got {translation!r}")
    transform = np.eye(4)
    transform[:3, :3] = quaternion_to_matrix(q_xyzw, name=f"{name}.rotation")
    transform[:3, 3] = t
    return transform


def check_rigid(transform, *, name: str = "transform") -> np.ndarray:
    """Return ``transform`` as a float64 4×4 after checking it is a proper rigid transform."""
    m = np.asarray(transform, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name}: expected a finite 4x4 matrix, got shape {m.shape}")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=RIGID_TOLERANCE):
        raise ValueError(f"{name}: expected last row [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=RIGID_TOLERANCE) or np.linalg.det(r) < 0:
        raise ValueError(f"{name}: rotation block is not orthonormal with determinant +1")
    return m


def invert_transform(transform) -> np.ndarray:
    m = check_rigid(transform)
    inverse = np.eye(4)
    inverse[:3, :3] = m[:3, :3].T
    inverse[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return inverse


def apply_transform(transform, points) -> np.ndarray:
    """Transform (N, 3) points by a 4×4 matrix."""
    m = np.asarray(transform)
    p = np.asarray(points)
    return p @ m[:3, :3].T + m[:3, 3]


def rotation_about_axis(axis, angle_rad: float) -> np.ndarray:
    """3×3 rotation of ``angle_rad`` about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1 - np.cos(angle_rad)) * (k @ k)
