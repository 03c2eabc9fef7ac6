"""Predictors: normalised observed frames in, normalised predicted frames out.

``data_utils.evaluate`` scores any such callable; these wrap a Keras model and a
loaded SavedModel so that both are scored by the same code.
"""

import numpy as np
import tensorflow as tf

__all__ = ["keras_predictor", "saved_model_predictor"]


def keras_predictor(model, jit_compile=False):
    """A compiled inference function of a CHA model (dropout off).

    It reads the model's variables when called, so one predictor follows a
    model that trains on; its ``tf.function`` is ``predict.function``
    (traced at most once per input shape).
    """
    @tf.function(reduce_retracing=True, jit_compile=jit_compile)
    def run(x):
        return model(x, training=False)

    def predict(observed):
        return run(tf.convert_to_tensor(np.asarray(observed, np.float32))).numpy()

    predict.function = run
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
