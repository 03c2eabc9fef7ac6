"""Rotation conversions with the conventions of the standard motion metric.

The Euler-angle error of Martinez et al. 2017 (and every paper the CHA paper
compares with) converts each joint's exponential map to a rotation matrix with
Rodrigues' formula and the matrix to Euler angles with the decomposition below.
All functions are vectorised over leading axes.
"""

import numpy as np

__all__ = ["expmap_to_rotmat", "rotmat_to_euler", "expmap_to_euler", "rotmat_to_expmap"]

_EPS = np.finfo(np.float32).eps


def expmap_to_rotmat(r):
    """Rodrigues' formula: ``[..., 3]`` axis-angle vectors to ``[..., 3, 3]`` matrices.

    As in the reference code the axis is ``r / (|r| + eps)``, so a zero vector
    gives the identity exactly.
    """
    r = np.asarray(r, dtype=np.float64)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    k = r / (theta + _EPS)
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
    """Inverse of ``expmap_to_rotmat`` for angles in [0, pi) (used by plots/tests)."""
    R = np.asarray(R, dtype=np.float64)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(theta)[..., None]
    scale = np.where(s > 1e-12, theta[..., None] / (2.0 * np.where(s > 1e-12, s, 1.0)), 0.5)
    return v * scale
