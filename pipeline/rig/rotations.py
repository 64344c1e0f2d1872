"""Rotation conversions in numpy (float64 by default).

Conventions (docs/CONVENTIONS.md):
- matrices act on column vectors, ``p_world = R @ p_local``;
- Euler angles are in **degrees** and only appear at the BVH boundary; an
  order string such as ``"ZXY"`` means ``R = Rz @ Rx @ Ry`` (the order the
  channels are listed in a BVH ``CHANNELS`` line);
- 6D (Zhou et al.): the first two columns of the matrix, concatenated,
  ``[R00, R10, R20, R01, R11, R21]``.

Every function accepts any leading batch dimensions.
"""

from __future__ import annotations

import numpy as np

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def _axis_matrices(axis: str, angles_rad: np.ndarray) -> np.ndarray:
    """Elementary rotations about one axis. (...,) -> (..., 3, 3)."""
    c, s = np.cos(angles_rad), np.sin(angles_rad)
    out = np.zeros(angles_rad.shape + (3, 3), dtype=np.float64)
    i = _AXIS_INDEX[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Euler angles in degrees, in channel order, to matrices.

    angles_deg: (..., 3), ``angles_deg[..., i]`` is the angle about ``order[i]``.
    Returns (..., 3, 3) = R_order[0] @ R_order[1] @ R_order[2], in closed form: the
    product for order XYZ, with its axes relabelled (``R[o[p], o[q]] = M[p, q]`` for
    ``o`` the axis indices of ``order``) and, for an odd permutation such as ZYX, the
    angles negated (relabelling the axes by a reflection reverses the sense of rotation).
    """
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order must be a permutation of XYZ, got {order!r}")
    rad = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    o = [_AXIS_INDEX[a] for a in order]
    sign = 1.0 if (o[1] - o[0]) % 3 == 1 else -1.0  # +1 for XYZ, YZX, ZXY
    c = np.cos(rad)
    s = np.sin(rad) if sign > 0 else -np.sin(rad)
    c1, c2, c3 = c[..., 0], c[..., 1], c[..., 2]
    s1, s2, s3 = s[..., 0], s[..., 1], s[..., 2]
    out = np.empty(rad.shape[:-1] + (3, 3), dtype=np.float64)
    # M = Rx(a1) @ Ry(a2) @ Rz(a3), written out.
    out[..., o[0], o[0]] = c2 * c3
    out[..., o[0], o[1]] = -c2 * s3
    out[..., o[0], o[2]] = s2
    s1s2 = s1 * s2
    c1s2 = c1 * s2
    out[..., o[1], o[0]] = s1s2 * c3 + c1 * s3
    out[..., o[1], o[1]] = c1 * c3 - s1s2 * s3
    out[..., o[1], o[2]] = -s1 * c2
    out[..., o[2], o[0]] = s1 * s3 - c1s2 * c3
    out[..., o[2], o[1]] = c1s2 * s3 + s1 * c3
    out[..., o[2], o[2]] = c1 * c2
    return out


def matrix_to_euler(matrix: np.ndarray, order: str) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix`. (..., 3, 3) -> (..., 3) degrees.

    For ``R = R_a(x) R_b(y) R_c(z)`` with (a, b, c) a permutation of the axes,
    the middle angle comes from ``R[a, c]`` and the outer two from the
    remaining entries of row a and column c. Gimbal lock (|middle| = 90 deg)
    puts the whole rotation in the first angle.
    """
    order = order.upper()
    a, b, c = (_AXIS_INDEX[ch] for ch in order)
    # Parity of the permutation decides the signs.
    sign = 1.0 if (b - a) % 3 == 1 else -1.0
    m = np.asarray(matrix, dtype=np.float64)
    middle = np.arcsin(np.clip(sign * m[..., a, c], -1.0, 1.0))
    first = np.arctan2(-sign * m[..., b, c], m[..., c, c])
    last = np.arctan2(-sign * m[..., a, b], m[..., a, a])
    locked = np.abs(np.cos(middle)) < 1e-9
    if np.any(locked):
        # Middle angle +-90 deg: only first +- last is defined; put it all in first.
        first = np.where(locked, np.arctan2(sign * m[..., c, b], m[..., b, b]), first)
        last = np.where(locked, 0.0, last)
    return np.rad2deg(np.stack([first, middle, last], axis=-1))


def matrix_to_rotation_6d(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): first two columns, ``[R00,R10,R20,R01,R11,R21]``."""
    m = np.asarray(matrix)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def rotation_6d_to_matrix(rot6d: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns."""
    r = np.asarray(rot6d, dtype=np.float64)
    a1, a2 = r[..., :3], r[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity matrices of shape ``shape + (3, 3)``."""
    return np.broadcast_to(np.eye(3), tuple(shape) + (3, 3)).copy()
