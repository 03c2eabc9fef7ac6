"""The convolutional hierarchical module (CHM): H1 -> H2 -> H3 -> FC(256)."""

import keras
from keras import ops

from cha_tf.layers import IMPLEMENTATIONS, HierarchicalConv1D

__all__ = ["HierarchicalEncoder", "channel_groups"]


def channel_groups(node_inputs, filters):
    """Channel indices of a level's nodes, given which lower nodes each reads."""
    return [[n * filters + c for n in nodes for c in range(filters)] for nodes in node_inputs]


@keras.saving.register_keras_serializable(package="cha_tf")
class HierarchicalEncoder(keras.layers.Layer):
    """CHM: three hierarchical Conv1D levels and a fully connected layer.

    Paper section 3.2 and Table 1. H1 has one node per bone (20 for H3.6M, 22
    for CMU), H2 one node per body part (5), H3 one per half (2); their
    groupings come from ``cha_tf.skeleton.build_hierarchy``. The H3 output
    ``[batch, frames, 2 * h3_filters]`` is flattened into ``FC(units)``.

    Args:
      h1_inputs: per H1 node, the input dims it reads.
      h2_inputs: per H2 node, the H1 nodes it reads.
      h3_inputs: per H3 node, the H2 nodes it reads.
      filters: (H1, H2, H3) filters per node, the paper's (64, 256, 320).
      units: size of the output feature (256).
      kernel_size, dropout, negative_slope: as in ``HierarchicalConv1D``.
      fc_dropout: H3's drop rate, before the output FC (None: ``dropout``).
      feature_activation: activation of the output FC ("leaky_relu" or None).
      implementations, inference_implementations: per level,
        ``HierarchicalConv1D``'s implementation in training and at inference;
        the defaults are the fastest measured on CPU (``benchmarks/layers.py``,
        ``benchmarks/speed.py``): in training one im2col product per node,
        forward and backward (1.3x faster fp32 training steps than oneDNN's
        per-node convolutions on a 2-core AVX2 EPYC, 6.5x in emulated bf16);
        at inference the fused product for H1 (20 small nodes, one product)
        and one im2col product per node for H2 / H3, whose weights it reads
        in place where the fused product first stacks them into one tensor
        (a copy of 16 MB per encoder and forecast): on the EPYC batch-1
        forecasts 1.15x faster with XLA and 2x without it, batch-64 XLA
        throughput 0.89x (``benchmarks/speed.py --only=inference``).

    Example:
      >>> from cha_tf.skeleton import H36M, build_hierarchy
      >>> h = build_hierarchy(H36M)
      >>> enc = HierarchicalEncoder(h.h1_inputs, h.h2_inputs, h.h3_inputs)
      >>> enc(np.zeros((2, 50, 54), "float32")).shape
      (2, 256)
    """

    # Inference form of the output FC's product: "per_frame" (below, for XLA) or
    # "flat", one [batch, T*C] x [T*C, F] product: the LiteRT export's, whose
    # int8 quantisation then scales the weights per output unit (a per-frame
    # batched product gets one scale for all 3.3 M weights). Same function;
    # not part of the config.
    feature_layout = "per_frame"

    def __init__(self, h1_inputs, h2_inputs, h3_inputs, filters=(64, 256, 320), units=256,
                 kernel_size=5, dropout=0.2, negative_slope=0.2,
                 feature_activation="leaky_relu",
                 implementations=("im2col", "im2col", "im2col"),
                 inference_implementations=("fused", "im2col", "im2col"), fc_dropout=None,
                 **kwargs):
        super().__init__(**kwargs)
        self.h1_inputs = [list(map(int, g)) for g in h1_inputs]
        self.h2_inputs = [list(map(int, g)) for g in h2_inputs]
        self.h3_inputs = [list(map(int, g)) for g in h3_inputs]
        self.filters = tuple(int(f) for f in filters)
        if len(self.filters) != 3:
            raise ValueError(f"filters must hold 3 values (H1, H2, H3), got {filters}")
        self.units = int(units)
        self.kernel_size = int(kernel_size)
        self.dropout = float(dropout)
        self.fc_dropout = None if fc_dropout is None else float(fc_dropout)
        self.negative_slope = float(negative_slope)
        self.feature_activation = feature_activation
        self.implementations = tuple(implementations)
        self.inference_implementations = tuple(inference_implementations)
        for name, value in (("implementations", self.implementations),
                            ("inference_implementations", self.inference_implementations)):
            if len(value) != 3 or set(value) - set(IMPLEMENTATIONS):
                raise ValueError(f"{name} must be 3 of {IMPLEMENTATIONS} (H1, H2, H3), "
                                 f"got {list(value)}")
        common = dict(kernel_size=self.kernel_size, negative_slope=self.negative_slope,
                      dtype=self.dtype_policy)
        last_dropout = self.dropout if self.fc_dropout is None else self.fc_dropout
        impl, infer = self.implementations, self.inference_implementations
        self.h1 = HierarchicalConv1D(self.h1_inputs, self.filters[0], name="h1",
                                     implementation=impl[0], inference_implementation=infer[0],
                                     dropout=self.dropout, **common)
        self.h2 = HierarchicalConv1D(channel_groups(self.h2_inputs, self.filters[0]),
                                     self.filters[1], name="h2", implementation=impl[1],
                                     inference_implementation=infer[1], dropout=self.dropout,
                                     **common)
        self.h3 = HierarchicalConv1D(channel_groups(self.h3_inputs, self.filters[1]),
                                     self.filters[2], name="h3", implementation=impl[2],
                                     inference_implementation=infer[2], dropout=last_dropout,
                                     **common)
        self.feature = keras.layers.Dense(self.units, name="feature", dtype=self.dtype_policy)

    def build(self, input_shape):
        frames = input_shape[1]
        if frames is None:
            raise ValueError(f"{self.name}: the number of frames must be known, got {input_shape}")
        self.h1.build(input_shape)
        s1 = self.h1.compute_output_shape(input_shape)
        self.h2.build(s1)
        s2 = self.h2.compute_output_shape(s1)
        self.h3.build(s2)
        s3 = self.h3.compute_output_shape(s2)
        self.feature.build((input_shape[0], frames * s3[-1]))

    @property
    def levels(self):
        return (self.h1, self.h2, self.h3)

    def prepare_weights(self, training=False):
        """Per level, ``HierarchicalConv1D.prepare_weights(training)``; then, at
        inference, the output FC's kernel as ``[frames, channels, units]`` and
        its bias in the compute dtype (``None`` in training: the Dense layer)."""
        levels = tuple(level.prepare_weights(training) for level in self.levels)
        return levels + (None if training else self._prepare_feature(),)

    def _prepare_feature(self):
        kernel = self.feature.kernel  # [frames * channels, units], frame-major
        channels = self.h3.num_nodes * self.h3.filters
        kernel = ops.reshape(kernel, (kernel.shape[0] // channels, channels, self.units))
        return ops.cast(kernel, self.compute_dtype), ops.cast(self.feature.bias, self.compute_dtype)

    def call(self, inputs, training=None, prepared=None):
        prepared = prepared or (None,) * 4
        x = inputs
        for level, weights in zip(self.levels, prepared):
            x = level(x, training=training, prepared=weights)
        return self._feature(x, training, prepared[3])

    def _feature(self, x, training=False, prepared=None):
        if training:
            x = self.feature(ops.reshape(x, (ops.shape(x)[0], -1)))
        else:
            # Inference: FC(flatten(x)) as one product per frame, summed over the
            # frames (the same function, summed in float32): at batch 1 a
            # [1, T*C] x [T*C, F] product is a matrix-vector product, which XLA's
            # CPU back-end runs at about half the memory rate of the batched
            # [T, 1, C] x [T, C, F] one.
            kernel, bias = prepared if prepared is not None else self._prepare_feature()
            frames, channels, units = kernel.shape
            if self.feature_layout == "flat":
                flat = ops.reshape(ops.cast(x, kernel.dtype), (-1, frames * channels))
                x = ops.matmul(flat, ops.reshape(kernel, (frames * channels, units))) + bias
            else:
                per_frame = ops.matmul(ops.transpose(ops.cast(x, kernel.dtype), (1, 0, 2)),
                                       kernel)
                x = ops.cast(ops.sum(ops.cast(per_frame, "float32"), axis=0), kernel.dtype) + bias
        return self.activate_feature(x)

    def activate_feature(self, x):
        """The output FC's activation (``feature_activation``) of its pre-activation ``x``."""
        if self.feature_activation == "leaky_relu":
            x = ops.leaky_relu(x, negative_slope=self.negative_slope)
        return x

    def encode_window(self, window, prepared=None):
        """Inference: ``(feature, level_outputs)`` for a window, to slide from."""
        prepared = prepared or (None,) * 4
        outputs, x = [], window
        for level, weights in zip(self.levels, prepared):
            x = level(x, training=False, prepared=weights)
            outputs.append(x)
        return self._feature(x, False, prepared[3]), tuple(outputs)

    def slide_window(self, level_outputs, window, prepared=None):
        """Inference: ``encode_window`` of a window one frame after the last one.

        The new window drops the previous window's first frame and appends one
        frame. Each level then only recomputes the outputs near the ends whose
        receptive field changed (the zero padding of the first frames, the new
        last frame): with kernel 5 and a 20-frame window, 5, 9 and 13 of the
        20 positions of H1, H2, H3. The result equals ``encode_window(window)``
        up to float rounding.
        """
        prepared = prepared or (None,) * 4
        left = (self.kernel_size - 1) // 2
        right = self.kernel_size - 1 - left
        changed_left, changed_right = 0, 1  # input frames that differ from a shift
        outputs, x = [], window
        for level, previous, weights in zip(self.levels, level_outputs, prepared):
            changed_left, changed_right = changed_left + left, changed_right + right
            x = level.slide(previous, x, changed_left, changed_right, weights)
            outputs.append(x)
        return self._feature(x, False, prepared[3]), tuple(outputs)

    def prepare_tap_weights(self):
        """Inference weights of ``cha_tf.tap_slide.TapSlider``: per level
        ``HierarchicalConv1D.prepare_tap_weights()``, then the output FC's."""
        return tuple(level.prepare_tap_weights() for level in self.levels) + (
            self._prepare_feature(),)

    def compute_output_shape(self, input_shape):
        return (input_shape[0], self.units)

    def get_config(self):
        config = super().get_config()
        config.update({
            "h1_inputs": self.h1_inputs, "h2_inputs": self.h2_inputs,
            "h3_inputs": self.h3_inputs, "filters": list(self.filters), "units": self.units,
            "kernel_size": self.kernel_size, "dropout": self.dropout,
            "fc_dropout": self.fc_dropout, "negative_slope": self.negative_slope,
            "feature_activation": self.feature_activation,
            "implementations": list(self.implementations),
            "inference_implementations": list(self.inference_implementations),
        })
        return config
