"""The D-loss of Eq. 11 and the L2 weight term of Eq. 10."""

import keras
from keras import ops

__all__ = ["frame_weights", "d_loss", "DLoss", "l2_penalty"]

_SQRT_EPS = 1e-12  # keeps the gradient of ||.||_2 finite at exactly zero error


def frame_weights(horizon, eta=0.9):
    """Eq. 11's weights eta^k, k = 1..horizon, normalised by their sum."""
    w = ops.power(ops.cast(eta, "float32"), ops.arange(1, horizon + 1, dtype="float32"))
    return w / ops.sum(w)


def d_loss(y_true, y_pred, eta=0.9, distance="l2"):
    """Per-example D-loss ``[batch]``, Eq. 11.

    ``sum_k eta^k * d(f_hat_k, f_k) / sum_k eta^k`` with ``d`` the L2 norm of the
    frame difference (``distance="l2"``) or its L1 norm (``"l1"``).
    """
    diff = ops.cast(y_pred, "float32") - ops.cast(y_true, "float32")
    if distance == "l2":
        dist = ops.sqrt(ops.sum(ops.square(diff), axis=-1) + _SQRT_EPS)
    elif distance == "l1":
        dist = ops.sum(ops.abs(diff), axis=-1)
    else:
        raise ValueError(f"distance must be 'l2' or 'l1', got {distance!r}")
    w = frame_weights(ops.shape(diff)[1], eta)
    return ops.sum(dist * w, axis=-1)


@keras.saving.register_keras_serializable(package="cha_tf")
class DLoss(keras.losses.Loss):
    """Eq. 11 as a Keras loss (mean over the batch by default)."""

    def __init__(self, eta=0.9, distance="l2", name="d_loss", **kwargs):
        super().__init__(name=name, **kwargs)
        self.eta = float(eta)
        self.distance = distance

    def call(self, y_true, y_pred):
        return d_loss(y_true, y_pred, self.eta, self.distance)

    def get_config(self):
        config = super().get_config()
        config.update({"eta": self.eta, "distance": self.distance})
        return config


def l2_penalty(weights, l2):
    """Eq. 10's ``lambda * (||W_E||^2 + ||W_D||^2)``: squared L2 norm of the kernels."""
    if not l2:
        return ops.convert_to_tensor(0.0)
    return l2 * ops.sum(ops.stack([ops.sum(ops.square(w)) for w in weights]))
