import numpy as np
import pytest

from cha_tf.losses import DLoss, d_loss, frame_weights, l2_penalty


def test_frame_weights_by_hand():
    w = np.asarray(frame_weights(3, 0.5))
    np.testing.assert_allclose(w, np.array([0.5, 0.25, 0.125]) / 0.875, rtol=1e-6)


def test_d_loss_by_hand():
    y_true = np.zeros((1, 2, 2), np.float32)
    y_pred = np.array([[[3.0, 4.0], [1.0, 0.0]]], np.float32)  # frame distances 5 and 1
    eta = 0.9
    expected = (0.9 * 5 + 0.81 * 1) / (0.9 + 0.81)
    np.testing.assert_allclose(np.asarray(d_loss(y_true, y_pred, eta)), [expected], rtol=1e-5)
    expected_l1 = (0.9 * 7 + 0.81 * 1) / (0.9 + 0.81)
    np.testing.assert_allclose(np.asarray(d_loss(y_true, y_pred, eta, "l1")), [expected_l1], rtol=1e-5)
    assert float(DLoss(eta=eta)(y_true, y_pred)) == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError, match="distance"):
        d_loss(y_true, y_pred, eta, "l3")


def test_d_loss_gradient_finite_at_zero_error():
    import tensorflow as tf
    y = tf.zeros((2, 3, 4))
    p = tf.Variable(tf.zeros((2, 3, 4)))
    with tf.GradientTape() as tape:
        loss = tf.reduce_mean(d_loss(y, p))
    assert np.all(np.isfinite(tape.gradient(loss, p).numpy()))


def test_l2_penalty():
    w = [np.ones((2, 3), np.float32), 2 * np.ones((4,), np.float32)]
    assert float(l2_penalty(w, 0.1)) == pytest.approx(0.1 * (6 + 16))
    assert float(l2_penalty(w, 0.0)) == 0.0


def test_dloss_config_round_trip():
    loss = DLoss(eta=0.8, distance="l1")
    assert DLoss.from_config(loss.get_config()).get_config() == loss.get_config()
