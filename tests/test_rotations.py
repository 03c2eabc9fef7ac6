import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_utils.rotations import (expmap_to_euler, expmap_to_rotmat, rotmat_to_euler,
                                  rotmat_to_expmap)


def test_rodrigues_matches_scipy():
    r = np.random.RandomState(0).normal(size=(500, 3))
    np.testing.assert_allclose(expmap_to_rotmat(r), Rotation.from_rotvec(r).as_matrix(),
                               atol=1e-6)


def test_euler_matches_scipy_convention():
    r = np.random.RandomState(1).normal(size=(500, 3))
    R = Rotation.from_rotvec(r).as_matrix()
    ref = Rotation.from_matrix(np.swapaxes(R, -1, -2)).as_euler("xyz")
    np.testing.assert_allclose(rotmat_to_euler(R), ref, atol=1e-9)


def test_euler_of_hand_built_rotation():
    a, b, c = 0.3, -0.4, 1.1
    cx, sx, cy, sy, cz, sz = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    R = (Rz @ Ry @ Rx).T
    np.testing.assert_allclose(rotmat_to_euler(R), [a, b, c], atol=1e-12)


def test_zero_rotation():
    np.testing.assert_array_equal(expmap_to_rotmat(np.zeros((4, 3))), np.broadcast_to(np.eye(3), (4, 3, 3)))
    np.testing.assert_array_equal(expmap_to_euler(np.zeros((2, 5, 3))), np.zeros((2, 5, 3)))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_gimbal_lock(sign):
    # R[0, 2] == sign exactly: E3 = 0, E2 = -sign * pi / 2, E1 = atan2(R01, R02).
    t = 0.7
    R = np.array([[0.0, 0.0, sign], [np.sin(t), np.cos(t), 0.0], [-sign * np.cos(t), sign * np.sin(t), 0.0]])
    e = rotmat_to_euler(R[None])[0]
    assert e[2] == 0.0
    assert e[1] == pytest.approx(-sign * np.pi / 2)
    assert e[0] == pytest.approx(np.arctan2(R[0, 1], R[0, 2]))
    assert np.all(np.isfinite(e))


def test_vectorised_shapes_and_expmap_round_trip():
    r = np.random.RandomState(2).uniform(-1, 1, size=(3, 7, 3))
    assert expmap_to_euler(r).shape == (3, 7, 3)
    np.testing.assert_allclose(rotmat_to_expmap(expmap_to_rotmat(r)), r, atol=1e-6)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_every_bvh_euler_order_matches_scipy_and_round_trips(order):
    from data_utils.rotations import euler_to_rotmat, rotmat_to_euler_order
    rng = np.random.RandomState(3)
    angles = np.stack([rng.uniform(-3.1, 3.1, 400), rng.uniform(-1.5, 1.5, 400),
                       rng.uniform(-3.1, 3.1, 400)], -1)
    R = euler_to_rotmat(angles, order)
    # Intrinsic rotations in the order listed, as BVH CHANNELS mean (scipy: upper case).
    np.testing.assert_allclose(R, Rotation.from_euler(order, angles).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rotmat_to_euler_order(R, order), angles, atol=1e-10)
    # Gimbal lock (middle angle +-90 degrees): the matrix, not the angles, comes back.
    locked = angles.copy()
    locked[:, 1] = np.where(rng.uniform(size=400) < 0.5, np.pi / 2, -np.pi / 2)
    R = euler_to_rotmat(locked, order)
    np.testing.assert_allclose(euler_to_rotmat(rotmat_to_euler_order(R, order), order), R,
                               atol=1e-10)
    with pytest.raises(ValueError, match="unknown Euler order 'XXY'"):
        euler_to_rotmat(angles, "XXY")


def test_rotmat_to_expmap_is_accurate_near_pi():
    rng = np.random.RandomState(4)
    axis = rng.normal(size=(1000, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    for angle in (1e-7, 0.5, 3.0, 3.1413, np.pi - 1e-6):
        r = axis * angle
        np.testing.assert_allclose(rotmat_to_expmap(expmap_to_rotmat(r, exact=True)), r,
                                   atol=1e-9 if angle < 3.1414 else 1e-6)


def test_slerp_follows_a_constant_angular_velocity():
    from data_utils.rotations import slerp_rotmats
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R0 = expmap_to_rotmat(axis * 0.2, exact=True)
    R1 = expmap_to_rotmat(axis * 1.4, exact=True)
    np.testing.assert_allclose(slerp_rotmats(R0, R1, 0.25), expmap_to_rotmat(axis * 0.5, exact=True),
                               atol=1e-12)
