"""cha_tf: the convolutional hierarchical autoencoder (CHA) in Keras 3.

Li, Wang, Yang et al., "Efficient convolutional hierarchical autoencoder for
human motion prediction", The Visual Computer 2019.

Submodules are imported lazily so that ``cha_tf.skeleton`` (pure numpy) can be
used without loading TensorFlow.
"""

import importlib

__version__ = "0.1.0"

_LAZY = {
    "CHA": "cha_tf.model",
    "HierarchicalConv1D": "cha_tf.layers",
    "HierarchicalEncoder": "cha_tf.encoder",
    "DLoss": "cha_tf.losses",
    "d_loss": "cha_tf.losses",
    "load_preset": "cha_tf.preset",
    "predict": "cha_tf.predict",
    "Forecast": "cha_tf.predict",
    "Forecaster": "cha_tf.forecaster",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'cha_tf' has no attribute {name!r}")
