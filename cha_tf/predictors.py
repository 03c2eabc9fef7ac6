"""Predictors: normalised observed frames in, normalised predicted frames out.

``data_utils.evaluate`` scores any such callable; these wrap a Keras model, a
loaded SavedModel and a LiteRT file so that all are scored by the same code.
"""

import numpy as np
import tensorflow as tf

__all__ = ["keras_predictor", "saved_model_predictor", "litert_predictor"]


def keras_predictor(model, jit_compile=False, shards=1):
    """A compiled inference function of a CHA model (dropout off).

    It reads the model's variables when called, so one predictor follows a
    model that trains on; its ``tf.function`` is ``predict.function``, traced
    once for any batch size (``[None, observed_frames, num_dims]``: a test set
    of 8 windows per action and a validation split of 256 share one graph).

    ``shards`` > 1 splits each batch into that many near-equal parts, each
    forecast by its own copy of the model's graph inside the one function. The
    parts share no op, so TensorFlow's inter-op pool runs them at once: with
    training's one thread per op (``cha_tf.runtime.resolve_threads``), one
    forecast keeps a second core busy only where its own ops are independent
    (H2 / H3 nodes, the two encoders). Each window
    is forecast by the same function (row-wise equal to the unsharded batch up
    to float rounding: products of another row count may sum in another order).
    """
    shards = int(shards)
    if shards < 1:
        raise ValueError(f"shards must be >= 1, got {shards}")

    spec = tf.TensorSpec([None, model.observed_frames, model.num_dims], tf.float32)

    @tf.function(input_signature=[spec], jit_compile=jit_compile)
    def run(x):
        if shards == 1:
            return model(x, training=False)
        n = tf.shape(x)[0]
        # Near-equal parts; with fewer windows than shards some parts are empty.
        sizes = n // shards + tf.cast(tf.range(shards) < n % shards, n.dtype)
        parts = tf.split(x, sizes, num=shards, axis=0)
        return tf.concat([model(p, training=False) for p in parts], axis=0)

    def predict(observed):
        observed = np.asarray(observed, np.float32)
        model._check_shape(observed.shape)  # CHA's own message, not the signature's
        return run(tf.convert_to_tensor(observed)).numpy()

    predict.function = run
    predict.shards = shards
    return predict


def saved_model_predictor(export_path):
    """Predictor over an exported SavedModel's ``predict_normalized`` signature."""
    loaded = tf.saved_model.load(export_path)
    if "predict_normalized" not in loaded.signatures:
        raise ValueError(f"{export_path}: no 'predict_normalized' signature; not a cha_tf export")
    fn = loaded.signatures["predict_normalized"]

    def predict(observed):
        out = fn(observed=tf.convert_to_tensor(np.asarray(observed, np.float32)))
        return out["prediction"].numpy()

    predict.loaded = loaded
    return predict


def litert_predictor(path, num_threads=None):
    """Predictor over a LiteRT ``forecast_*.tflite`` (``cha_tf.litert``): its raw
    frames in and out, converted with the export's own statistics (the dropped
    dims at their mean, which the model does not read)."""
    from cha_tf.litert import LiteRTModel
    model = LiteRTModel(path, num_threads)
    stats = model.metadata["stats"]
    mean, std = np.float32(stats["mean"]), np.float32(stats["std"])
    used = np.asarray(stats["used_dims"])

    def predict(observed):
        observed = np.asarray(observed, np.float32)
        raw = np.broadcast_to(mean, observed.shape[:2] + mean.shape).copy()
        raw[..., used] = observed * std[used] + mean[used]
        return (model.forecast(raw)[..., used] - mean[used]) / std[used]

    predict.model = model
    return predict
