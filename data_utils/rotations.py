"""Rotation conversions with the conventions of the standard motion metric.

The Euler-angle error of Martinez et al. 2017 (and every paper the CHA paper
compares with) converts each joint's exponential map to a rotation matrix with
Rodrigues' formula and the matrix to Euler angles with the decomposition below.
All functions are vectorised over leading axes.
"""

import numpy as np

__all__ = ["expmap_to_rotmat", "rotmat_to_euler", "expmap_to_euler", "rotmat_to_expmap",
           "EULER_ORDERS", "euler_to_rotmat", "rotmat_to_euler_order", "slerp_rotmats"]

_EPS = np.finfo(np.float32).eps


def expmap_to_rotmat(r, exact=False):
    """Rodrigues' formula: ``[..., 3]`` axis-angle vectors to ``[..., 3, 3]`` matrices.

    As in the reference code the axis is ``r / (|r| + eps)``, so a zero vector
    gives the identity exactly (and other matrices are orthonormal only to about
    1e-7). ``exact=True`` takes the axis ``r / |r|``: an orthonormal matrix, for
    conversions that must round-trip (BVH Euler angles near gimbal lock).
    """
    r = np.asarray(r, dtype=np.float64)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    k = r / np.where(theta > 0, theta, 1.0) if exact else r / (theta + _EPS)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    K = np.stack([
        np.stack([zero, -kz, ky], -1),
        np.stack([kz, zero, -kx], -1),
        np.stack([-ky, kx, zero], -1),
    ], -2)
    s = np.sin(theta)[..., None]
    c = np.cos(theta)[..., None]
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + s * K + (1.0 - c) * (K @ K)


def rotmat_to_euler(R):
    """``[..., 3, 3]`` matrices to ``[..., 3]`` Euler angles (E1, E2, E3).

    E2 = -asin(R[0, 2]), E1 = atan2(R[1, 2], R[2, 2]), E3 = atan2(R[0, 1], R[0, 0]),
    i.e. ``R.T = Rz(E3) @ Ry(E2) @ Rx(E1)`` with right-handed elementary
    rotations (scipy: ``Rotation.from_matrix(R.T).as_euler("xyz")``). At gimbal lock
    (|R[0, 2]| == 1) E3 = 0 and E1 absorbs the remaining angle, as in the
    reference implementation.
    """
    R = np.asarray(R, dtype=np.float64)
    r02 = R[..., 0, 2]
    lock_pos = r02 == 1.0
    lock_neg = r02 == -1.0
    lock = lock_pos | lock_neg
    e2 = -np.arcsin(np.clip(r02, -1.0, 1.0))
    c2 = np.cos(e2)
    safe_c2 = np.where(lock, 1.0, c2)
    e1 = np.arctan2(R[..., 1, 2] / safe_c2, R[..., 2, 2] / safe_c2)
    e3 = np.arctan2(R[..., 0, 1] / safe_c2, R[..., 0, 0] / safe_c2)
    delta = np.arctan2(R[..., 0, 1], R[..., 0, 2])
    e3 = np.where(lock, 0.0, e3)
    e2 = np.where(lock_neg, np.pi / 2, np.where(lock_pos, -np.pi / 2, e2))
    e1 = np.where(lock, delta, e1)
    return np.stack([e1, e2, e3], -1)


def expmap_to_euler(r):
    """``[..., 3]`` exponential maps to ``[..., 3]`` Euler angles."""
    return rotmat_to_euler(expmap_to_rotmat(r))


def rotmat_to_expmap(R):
    """Inverse of ``expmap_to_rotmat``: the axis-angle vector of angle in [0, pi].

    Through the unit quaternion (Shepperd's method), so it stays accurate near
    pi, where the datasets' expmaps reach 3.1413 rad; for angles below pi it
    returns the same vector ``expmap_to_rotmat`` was given.
    """
    q = _rotmat_to_quat(np.asarray(R, dtype=np.float64))
    w, v = q[..., 0], q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    theta = 2.0 * np.arctan2(s, w)
    scale = np.where(s > 1e-12, theta / np.where(s > 1e-12, s, 1.0), 2.0)
    return v * scale[..., None]


def _rotmat_to_quat(R):
    """``[..., 3, 3]`` -> ``[..., 4]`` unit quaternions (w, x, y, z), w >= 0."""
    m = R
    tr = np.trace(m, axis1=-2, axis2=-1)
    cands = np.stack([  # 4 * the square of w, x, y, z: take the largest for accuracy
        1.0 + tr, 1.0 + 2.0 * m[..., 0, 0] - tr, 1.0 + 2.0 * m[..., 1, 1] - tr,
        1.0 + 2.0 * m[..., 2, 2] - tr], -1)
    pick = np.argmax(cands, axis=-1)
    big = np.sqrt(np.maximum(np.take_along_axis(cands, pick[..., None], -1)[..., 0], 1e-300))
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s21, s02, s10 = m[..., 2, 1] + m[..., 1, 2], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1]
    q = np.where(pick[..., None] == 0, np.stack([big * big, d21, d02, d10], -1),
        np.where(pick[..., None] == 1, np.stack([d21, big * big, s10, s02], -1),
        np.where(pick[..., None] == 2, np.stack([d02, s10, big * big, s21], -1),
                 np.stack([d10, s02, s21, big * big], -1))))
    q = q / (2.0 * big[..., None])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


# ------------------------------------------------ Euler angles of any axis order
# BVH files (and most animation tools) store a joint's local rotation as three
# angles about the axes its CHANNELS line lists, applied in that order to the
# child (intrinsic): "Zrotation Xrotation Yrotation" is M = Rz(z) @ Rx(x) @ Ry(y),
# column vectors. All six Tait-Bryan orders may appear.
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def _check_order(order):
    order = str(order).upper()
    if order not in EULER_ORDERS:
        raise ValueError(f"unknown Euler order {order!r}; expected one of {', '.join(EULER_ORDERS)}")
    return order


def _elementary(axis, angle):
    """``[..., 3, 3]`` right-handed rotations by ``angle`` (rad) about ``axis`` 0/1/2."""
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]  # the plane rotated: i -> j
    rows = [[None] * 3 for _ in range(3)]
    for a in range(3):
        for b in range(3):
            rows[a][b] = one if a == b == axis else zero
    rows[i][i], rows[i][j], rows[j][i], rows[j][j] = c, -s, s, c
    return np.stack([np.stack(r, -1) for r in rows], -2)


def euler_to_rotmat(angles, order):
    """``[..., 3]`` angles (rad, in the order's axis order) -> ``[..., 3, 3]``:
    ``R_a(angles[0]) @ R_b(angles[1]) @ R_c(angles[2])`` for ``order = "abc"``."""
    order = _check_order(order)
    angles = np.asarray(angles, dtype=np.float64)
    out = None
    for k, axis in enumerate(order):
        m = _elementary(_AXIS[axis], angles[..., k])
        out = m if out is None else out @ m
    return out


def rotmat_to_euler_order(R, order):
    """Inverse of ``euler_to_rotmat``: the middle angle in [-pi/2, pi/2], the
    others in (-pi, pi]; at gimbal lock the third angle is 0."""
    order = _check_order(order)
    R = np.asarray(R, dtype=np.float64)
    i, j, k = (_AXIS[a] for a in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for the cyclic orders XYZ, YZX, ZXY
    sin_b = np.clip(sign * R[..., i, k], -1.0, 1.0)
    b = np.arcsin(sin_b)
    lock = np.abs(sin_b) > 1.0 - 1e-12
    a = np.where(lock, np.arctan2(sign * R[..., k, j], R[..., j, j]),
                 np.arctan2(-sign * R[..., j, k], R[..., k, k]))
    c = np.where(lock, 0.0, np.arctan2(-sign * R[..., i, j], R[..., i, i]))
    return np.stack([a, b, c], -1)


def slerp_rotmats(R0, R1, t):
    """Rotations a fraction ``t`` (broadcast, in [0, 1]) of the way from ``R0`` to
    ``R1`` along the shortest arc (spherical linear interpolation)."""
    R0, R1 = np.asarray(R0, np.float64), np.asarray(R1, np.float64)
    delta = rotmat_to_expmap(np.swapaxes(R0, -1, -2) @ R1)  # R0^T R1, angle <= pi
    return R0 @ expmap_to_rotmat(delta * np.asarray(t, np.float64)[..., None], exact=True)
