"""The 2D-convolution encoding module (CEM) of Li et al. 2018, as compared in CHA.

Used only as the baseline of the complexity analysis (paper section 4.4) and of
the speed benchmark. Following the paper's simplification, every convolution
keeps the input size (stride 1, 'same'); kernels are Li et al.'s (2, 7) and the
filters (64, 128, 256), so that the final fully connected layer holds the
paper's 177 M parameters (50 x 54 x 256 x 256).
"""

import keras
from keras import ops

__all__ = ["ConvEncoder2D"]


@keras.saving.register_keras_serializable(package="cha_tf")
class ConvEncoder2D(keras.layers.Layer):
    """CEM: three Conv2D layers over the (frames x dims) image and FC(units).

    Args:
      filters: filters of the three convolutions.
      kernel_size: 2D kernel (frames, dims).
      units: output feature size.
      dropout, negative_slope, fc_dropout: as in the CHA encoder (``fc_dropout``:
        the last convolution's drop rate, before the FC; None: ``dropout``).
    """

    def __init__(self, filters=(64, 128, 256), kernel_size=(2, 7), units=256, dropout=0.2,
                 negative_slope=0.2, feature_activation="leaky_relu", fc_dropout=None,
                 **kwargs):
        super().__init__(**kwargs)
        self.filters = tuple(int(f) for f in filters)
        self.kernel_size = tuple(int(k) for k in kernel_size)
        self.units = int(units)
        self.dropout = float(dropout)
        self.fc_dropout = None if fc_dropout is None else float(fc_dropout)
        self.negative_slope = float(negative_slope)
        self.feature_activation = feature_activation
        policy = self.dtype_policy
        self.convs = [keras.layers.Conv2D(f, self.kernel_size, padding="same", name=f"conv{i + 1}",
                                          dtype=policy)
                      for i, f in enumerate(self.filters)]
        rates = [self.dropout] * (len(self.filters) - 1) + [
            self.dropout if self.fc_dropout is None else self.fc_dropout]
        self.dropouts = [keras.layers.Dropout(rate, dtype=policy) for rate in rates]
        self.feature = keras.layers.Dense(self.units, name="feature", dtype=policy)

    def build(self, input_shape):
        shape = tuple(input_shape) + (1,)
        for conv in self.convs:
            conv.build(shape)
            shape = conv.compute_output_shape(shape)
        self.feature.build((input_shape[0], shape[1] * shape[2] * shape[3]))

    def call(self, inputs, training=None):
        x = ops.expand_dims(inputs, -1)
        for conv, drop in zip(self.convs, self.dropouts):
            x = drop(ops.leaky_relu(conv(x), negative_slope=self.negative_slope),
                     training=training)
        x = self.feature(ops.reshape(x, (ops.shape(x)[0], -1)))
        if self.feature_activation == "leaky_relu":
            x = ops.leaky_relu(x, negative_slope=self.negative_slope)
        return x

    def compute_output_shape(self, input_shape):
        return (input_shape[0], self.units)

    def get_config(self):
        config = super().get_config()
        config.update({"filters": list(self.filters), "kernel_size": list(self.kernel_size),
                       "units": self.units, "dropout": self.dropout,
                       "fc_dropout": self.fc_dropout,
                       "negative_slope": self.negative_slope,
                       "feature_activation": self.feature_activation})
        return config
