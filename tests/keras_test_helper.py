"""Shared checks for Keras layers and models (keras-hub style).

``run_layer_test`` checks that a layer's config round-trips, that a ``.keras``
save/load gives identical outputs, and that one training step changes the
weights and lowers a loss on a fixed batch.
"""

import os
import tempfile

import keras
import numpy as np
import tensorflow as tf


def check_config_round_trip(layer):
    config = layer.get_config()
    clone = layer.__class__.from_config(config)
    assert clone.get_config() == config
    return clone


def check_save_load_equal(model, x, atol=0.0):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "m.keras")
        model.save(path)
        loaded = keras.models.load_model(path)
    a = np.asarray(model(x, training=False))
    b = np.asarray(loaded(x, training=False))
    np.testing.assert_allclose(a, b, atol=atol, rtol=0)
    return loaded


def check_training_step(model, x, y, loss_fn=None, lr=1e-3, steps=3):
    """A few Adam steps on one fixed batch must lower the loss."""
    loss_fn = loss_fn or (lambda yt, yp: tf.reduce_mean(tf.square(yt - yp)))
    opt = keras.optimizers.Adam(lr)
    x = tf.convert_to_tensor(x)
    y = tf.convert_to_tensor(y)

    def loss_now():
        return float(loss_fn(y, model(x, training=False)))

    before = loss_now()
    for _ in range(steps):
        with tf.GradientTape() as tape:
            loss = loss_fn(y, model(x, training=True))
        grads = tape.gradient(loss, model.trainable_variables)
        assert all(g is not None for g in grads), "a weight got no gradient"
        opt.apply_gradients(zip(grads, model.trainable_variables))
    after = loss_now()
    assert after < before, f"loss did not decrease: {before} -> {after}"
    return before, after


def run_layer_test(layer_cls, init_kwargs, x, expected_shape):
    """Config round trip, output shape, .keras save/load equality, one training step."""
    layer = layer_cls(**init_kwargs)
    out = layer(x)
    assert tuple(out.shape) == tuple(expected_shape)
    check_config_round_trip(layer)
    inputs = keras.Input(shape=x.shape[1:], batch_size=None)
    model = keras.Model(inputs, layer_cls(**init_kwargs)(inputs))
    check_save_load_equal(model, x)
    y = np.random.RandomState(0).normal(size=expected_shape).astype("float32")
    check_training_step(model, x, y)
    return layer
