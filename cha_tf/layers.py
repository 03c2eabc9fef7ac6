"""The hierarchical 1D convolution: one H level of the CHA encoder."""

import keras
from keras import ops

__all__ = ["HierarchicalConv1D"]


@keras.saving.register_keras_serializable(package="cha_tf")
class HierarchicalConv1D(keras.layers.Layer):
    """A set of Conv1D nodes, each reading its own slice of the channels.

    Paper section 3.2, Fig. 2 and Table 1: every node of H1/H2/H3 is a 1D
    convolution over time (kernel 5, stride 1, 'same') of the channels its
    grouping names, followed by LeakyReLU(0.2) and dropout. The node outputs
    are concatenated in node order, ``filters`` channels each.

    Args:
      groups: list of lists of input channel indices, one list per node.
      filters: output channels per node.
      kernel_size: temporal kernel size.
      dropout: drop rate after the activation (the paper's "Dropout(0.8)" is a
        TensorFlow 1 keep probability, i.e. rate 0.2).
      negative_slope: LeakyReLU slope.
      kernel_initializer, bias_initializer: per-node weight initialisers.
      implementation: ``"fused"`` (default) computes all nodes with one gather
        and one batched matrix product over zero-padded node inputs;
        ``"per_node"`` runs one convolution per node (the reference). Both
        hold the same per-node weights and compute the same function.

    Example:
      >>> layer = HierarchicalConv1D(groups=[[0, 1], [1, 2, 3]], filters=8)
      >>> layer(np.zeros((2, 50, 4), "float32")).shape
      (2, 50, 16)

    Reference:
      Li et al., Efficient convolutional hierarchical autoencoder for human
      motion prediction, The Visual Computer 2019, section 3.2.
    """

    def __init__(self, groups, filters, kernel_size=5, dropout=0.2, negative_slope=0.2,
                 kernel_initializer="glorot_uniform", bias_initializer="zeros",
                 implementation="fused", **kwargs):
        super().__init__(**kwargs)
        self.groups = [[int(i) for i in g] for g in groups]
        if not self.groups or any(not g for g in self.groups):
            raise ValueError(f"{self.name}: every node needs at least one input channel")
        self.filters = int(filters)
        self.kernel_size = int(kernel_size)
        self.dropout = float(dropout)
        self.negative_slope = float(negative_slope)
        self.kernel_initializer = keras.initializers.get(kernel_initializer)
        self.bias_initializer = keras.initializers.get(bias_initializer)
        if implementation not in ("fused", "per_node"):
            raise ValueError(f"implementation must be 'fused' or 'per_node', got {implementation!r}")
        self.implementation = implementation
        self.dropout_layer = keras.layers.Dropout(self.dropout, name="dropout")
        # Fused layout: node inputs padded to the widest node with a zero channel.
        self.max_inputs = max(len(g) for g in self.groups)

    @property
    def num_nodes(self):
        return len(self.groups)

    @property
    def kernels(self):
        return [getattr(self, f"node{n}_kernel") for n in range(self.num_nodes)]

    @property
    def biases(self):
        return [getattr(self, f"node{n}_bias") for n in range(self.num_nodes)]

    def build(self, input_shape):
        channels = input_shape[-1]
        top = max(max(g) for g in self.groups)
        if channels is not None and top >= channels:
            raise ValueError(
                f"{self.name}: a node reads channel {top} but the input has {channels} "
                f"channels (input shape {tuple(input_shape)})")
        # One attribute per weight, so that tf.train.Checkpoint tracks each of
        # them (weights held only in a Python list are invisible to it).
        for n, g in enumerate(self.groups):
            setattr(self, f"node{n}_kernel", self.add_weight(
                name=f"node{n}_kernel", shape=(self.kernel_size, len(g), self.filters),
                initializer=self.kernel_initializer))
            setattr(self, f"node{n}_bias", self.add_weight(
                name=f"node{n}_bias", shape=(self.filters,), initializer=self.bias_initializer))
        self.dropout_layer.build(tuple(input_shape[:-1]) + (self.filters * self.num_nodes,))

    def call(self, inputs, training=None):
        if self.implementation == "fused":
            y = self._fused(inputs)
        else:
            y = self._per_node(inputs)
        y = ops.leaky_relu(y, negative_slope=self.negative_slope)
        return self.dropout_layer(y, training=training)

    def _fused(self, inputs):
        channels = inputs.shape[-1]
        k, c, n, f = self.kernel_size, self.max_inputs, self.num_nodes, self.filters
        # Gather every node's channels at once; index `channels` is a zero column.
        index = [g + [channels] * (c - len(g)) for g in self.groups]
        padded = ops.pad(inputs, [[0, 0], [0, 0], [0, 1]])
        x = ops.take(padded, ops.convert_to_tensor(sum(index, [])), axis=-1)
        steps = ops.shape(x)[1]
        # 'same' padding in time, then the kernel's taps side by side.
        left = (k - 1) // 2
        x = ops.pad(x, [[0, 0], [left, k - 1 - left], [0, 0]])
        taps = ops.stack([x[:, i:i + steps, :] for i in range(k)], axis=2)  # [B, T, K, N*C]
        taps = ops.reshape(taps, (ops.shape(taps)[0], steps, k, n, c))
        kernel = ops.stack([ops.pad(w, [[0, 0], [0, c - len(g)], [0, 0]])
                            for g, w in zip(self.groups, self.kernels)], axis=0)  # [N, K, C, F]
        bias = ops.concatenate([ops.expand_dims(b, 0) for b in self.biases], axis=0)  # [N, F]
        y = ops.einsum("btknc,nkcf->btnf", taps, kernel) + bias
        return ops.reshape(y, (ops.shape(y)[0], steps, n * f))

    def _per_node(self, inputs):
        outputs = []
        for g, kernel, bias in zip(self.groups, self.kernels, self.biases):
            x = ops.take(inputs, g, axis=-1)
            y = ops.conv(x, kernel, strides=1, padding="same") + bias
            outputs.append(y)
        return ops.concatenate(outputs, axis=-1) if len(outputs) > 1 else outputs[0]

    def compute_output_shape(self, input_shape):
        return tuple(input_shape[:-1]) + (self.filters * self.num_nodes,)

    def get_config(self):
        config = super().get_config()
        config.update({
            "groups": self.groups,
            "filters": self.filters,
            "kernel_size": self.kernel_size,
            "dropout": self.dropout,
            "negative_slope": self.negative_slope,
            "kernel_initializer": keras.initializers.serialize(self.kernel_initializer),
            "bias_initializer": keras.initializers.serialize(self.bias_initializer),
            "implementation": self.implementation,
        })
        return config
