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

    Example:
      >>> layer = HierarchicalConv1D(groups=[[0, 1], [1, 2, 3]], filters=8)
      >>> layer(np.zeros((2, 50, 4), "float32")).shape
      (2, 50, 16)

    Reference:
      Li et al., Efficient convolutional hierarchical autoencoder for human
      motion prediction, The Visual Computer 2019, section 3.2.
    """

    def __init__(self, groups, filters, kernel_size=5, dropout=0.2, negative_slope=0.2,
                 kernel_initializer="glorot_uniform", bias_initializer="zeros", **kwargs):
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
        self.dropout_layer = keras.layers.Dropout(self.dropout, name="dropout")

    @property
    def num_nodes(self):
        return len(self.groups)

    def build(self, input_shape):
        channels = input_shape[-1]
        top = max(max(g) for g in self.groups)
        if channels is not None and top >= channels:
            raise ValueError(
                f"{self.name}: a node reads channel {top} but the input has {channels} "
                f"channels (input shape {tuple(input_shape)})")
        self.kernels, self.biases = [], []
        for n, g in enumerate(self.groups):
            self.kernels.append(self.add_weight(
                name=f"node{n}_kernel", shape=(self.kernel_size, len(g), self.filters),
                initializer=self.kernel_initializer))
            self.biases.append(self.add_weight(
                name=f"node{n}_bias", shape=(self.filters,), initializer=self.bias_initializer))
        self.dropout_layer.build(tuple(input_shape[:-1]) + (self.filters * self.num_nodes,))

    def call(self, inputs, training=None):
        outputs = []
        for g, kernel, bias in zip(self.groups, self.kernels, self.biases):
            x = ops.take(inputs, g, axis=-1)
            y = ops.conv(x, kernel, strides=1, padding="same") + bias
            outputs.append(y)
        y = ops.concatenate(outputs, axis=-1) if len(outputs) > 1 else outputs[0]
        y = ops.leaky_relu(y, negative_slope=self.negative_slope)
        return self.dropout_layer(y, training=training)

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
        })
        return config
