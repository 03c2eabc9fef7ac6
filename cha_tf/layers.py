"""The hierarchical 1D convolution: one H level of the CHA encoder."""

import keras
import numpy as np
from keras import ops

from cha_tf.choices import IMPLEMENTATIONS  # re-exported here

__all__ = ["HierarchicalConv1D", "IMPLEMENTATIONS", "select_taps"]


def _consecutive(channels):
    return channels == list(range(channels[0], channels[0] + len(channels)))


def _flat_taps(inputs, kernel_size):
    """im2col: ``[B, T + K - 1, C]`` -> ``[B * T, K * C]``, the K taps side by side."""
    steps = ops.shape(inputs)[1] - (kernel_size - 1)
    taps = ops.concatenate([inputs[:, i:i + steps, :] for i in range(kernel_size)], axis=-1)
    return ops.reshape(taps, (-1, kernel_size * inputs.shape[-1]))


def _kernel_gradient(taps, upstream, kernel_shape):
    """``taps^T @ upstream`` as a ``[K, C, F]`` kernel gradient."""
    k, c, f = kernel_shape
    return ops.reshape(ops.matmul(ops.transpose(taps), ops.reshape(upstream, (-1, f))), (k, c, f))


@ops.custom_gradient
def _conv_valid(inputs, kernel):
    """``ops.conv(inputs, kernel, 1, "valid")`` ([B, T + K - 1, C] x [K, C, F]) whose
    kernel gradient is one im2col matrix product, ``taps^T @ upstream``, instead
    of the backward-filter convolution: 1.4x faster forward + backward for an
    H2 / H3 node in bfloat16 (batch 16, one thread; oneDNN's bf16 backward-filter
    kernel is the slow part at these shapes), 1.0-1.1x in float32.
    The input gradient stays the transposed convolution autograd would use."""
    outputs = ops.conv(inputs, kernel, strides=1, padding="valid")

    def grad(*args, upstream=None):
        if upstream is None:
            (upstream,) = args
        d_inputs = ops.conv_transpose(upstream, kernel, strides=1, padding="valid")
        taps = _flat_taps(inputs, kernel.shape[0])
        return d_inputs, _kernel_gradient(taps, upstream, kernel.shape)

    return outputs, grad


@ops.custom_gradient
def _conv_im2col(inputs, kernel):
    """``ops.conv(inputs, kernel, 1, "valid")`` ([B, T + K - 1, C] x [K, C, F]) as one
    matrix product of the kernel's taps side by side (im2col), forward and
    backward: the kernel gradient is ``taps^T @ upstream``, the input gradient
    ``upstream @ kernel^T`` summed back over the taps (col2im). On an AVX2 CPU
    (2-core AMD EPYC, float32, batch 16) five H2 nodes' forward + backward took
    24-33 ms against oneDNN's convolutions' 43-47 ms."""
    k, c, f = kernel.shape
    steps = ops.shape(inputs)[1] - (k - 1)
    taps = _flat_taps(inputs, k)
    flat_kernel = ops.reshape(kernel, (k * c, f))
    outputs = ops.reshape(ops.matmul(taps, flat_kernel), (-1, steps, f))

    def grad(*args, upstream=None):
        if upstream is None:
            (upstream,) = args
        d_kernel = _kernel_gradient(taps, upstream, kernel.shape)
        d_taps = ops.reshape(ops.matmul(ops.reshape(upstream, (-1, f)),
                                        ops.transpose(flat_kernel)), (-1, steps, k, c))
        d_inputs = d_taps[:, :, 0, :]
        d_inputs = ops.pad(d_inputs, [[0, 0], [0, k - 1], [0, 0]])
        for i in range(1, k):
            d_inputs = d_inputs + ops.pad(d_taps[:, :, i, :], [[0, 0], [i, k - 1 - i], [0, 0]])
        return d_inputs, d_kernel

    return outputs, grad


def select_taps(rows, kernel_size, zeros_before=0, zeros_after=0, last_taps=None):
    """The 0/1 matrix ``[T, rows * K]`` of ``HierarchicalConv1D.tap_sum``: output t
    takes tap j of row ``t + j - zeros_before`` (row r's tap j in column ``r * K + j``);
    the zero rows around the block select nothing. ``last_taps``: the last row holds
    only its last ``last_taps`` taps (``(rows - 1) * K + last_taps`` columns)."""
    k = kernel_size
    steps = rows + zeros_before + zeros_after - (k - 1)
    if steps < 1:
        raise ValueError(f"{rows} rows and {zeros_before} + {zeros_after} zero rows give no "
                         f"output of a kernel of {k}")
    missing = 0 if last_taps is None else k - int(last_taps)
    if not 0 <= missing < k:
        raise ValueError(f"last_taps must be 1 to {k} for a kernel of {k}, got {last_taps}")
    select = np.zeros((steps, rows * k - missing), np.float32)
    for t in range(steps):
        for j in range(k):
            r = t + j - zeros_before
            if r == rows - 1 and j < missing:
                raise ValueError(f"output {t} reads tap {j} of the last row, which holds "
                                 f"only taps {missing} to {k - 1}")
            if 0 <= r < rows:
                select[t, r * k + j - (missing if r == rows - 1 else 0)] = 1.0
    return select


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
      implementation: ``"per_node"`` (the layer's default; ``HierarchicalEncoder``
        trains with ``"im2col"``) runs one convolution per node
        over its channels (a slice where they are consecutive, as in H2/H3);
        ``"fused"`` computes all nodes with one batched matrix product over
        zero-padded node inputs (im2col): fewer kernels, the faster for H1's 20
        tiny nodes, slower backward for H2/H3's large ones; ``"im2col"`` one
        matrix product per node, forward and backward (``_conv_im2col``): the
        fastest for H2/H3 on AVX2 CPUs without oneDNN's AVX-512 convolution
        kernels; ``"dense"`` one convolution over all input channels whose
        kernel holds each node's weights in its own rows and columns and zeros
        elsewhere (one op for H1's 20 nodes: the LiteRT export's H1). All hold
        the same per-node weights and compute the same function; see
        ``benchmarks/layers.py`` for which is faster where.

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
                 implementation="per_node", inference_implementation=None, **kwargs):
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
        if implementation not in IMPLEMENTATIONS:
            raise ValueError(
                f"implementation must be one of {IMPLEMENTATIONS}, got {implementation!r}")
        self.implementation = implementation
        inference_implementation = inference_implementation or implementation
        if inference_implementation not in IMPLEMENTATIONS:
            raise ValueError(f"inference_implementation must be one of {IMPLEMENTATIONS}, "
                             f"got {inference_implementation!r}")
        self.inference_implementation = inference_implementation
        self.dropout_layer = keras.layers.Dropout(self.dropout, name="dropout",
                                                  dtype=self.dtype_policy)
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
        self._input_channels = channels
        top = max(max(g) for g in self.groups)
        if channels is not None and top >= channels:
            raise ValueError(
                f"{self.name}: a node reads channel {top} but the input has {channels} "
                f"channels (input shape {tuple(input_shape)})")
        # Contiguous nodes (H2, H3) read their channels through one split of
        # the input at every node boundary: its gradient is one concatenation,
        # where per-node slices would each scatter into a full-size zero tensor.
        self._split_cuts, self._node_segments = None, None
        if channels is not None and all(_consecutive(g) for g in self.groups):
            cuts = sorted({0, channels} | {g[0] for g in self.groups}
                          | {g[-1] + 1 for g in self.groups})
            self._split_cuts = cuts[1:-1]
            self._node_segments = [
                [j for j in range(len(cuts) - 1) if g[0] <= cuts[j] and cuts[j + 1] <= g[-1] + 1]
                for g in self.groups]
        # One attribute per weight, so that tf.train.Checkpoint tracks each of
        # them (weights held only in a Python list are invisible to it).
        for n, g in enumerate(self.groups):
            setattr(self, f"node{n}_kernel", self.add_weight(
                name=f"node{n}_kernel", shape=(self.kernel_size, len(g), self.filters),
                initializer=self.kernel_initializer))
            setattr(self, f"node{n}_bias", self.add_weight(
                name=f"node{n}_bias", shape=(self.filters,), initializer=self.bias_initializer))
        self.dropout_layer.build(tuple(input_shape[:-1]) + (self.filters * self.num_nodes,))

    def _implementation(self, training):
        return self.implementation if training else self.inference_implementation

    def call(self, inputs, training=None, prepared=None):
        left = (self.kernel_size - 1) // 2
        y = self._convolve(inputs, left, self.kernel_size - 1 - left, prepared,
                           self._implementation(training), training=bool(training))
        return self.dropout_layer(self._activation(y), training=training)

    def _activation(self, y):
        return ops.leaky_relu(y, negative_slope=self.negative_slope)

    def prepare_weights(self, training=False):
        """The weights in the form the implementation computes with, in the compute dtype.

        ``per_node``, ``im2col``: the nodes' kernels and biases; ``fused``: one ``[N, K*C, F]``
        kernel (zero rows where a node reads fewer than C channels) and ``[N, F]``
        biases. Preparing them costs a cast or a copy of every kernel, so a caller
        that applies the level many times (the 25 rollout steps) prepares them
        once and passes them as ``prepared`` (to calls with the same ``training``).
        """
        return self._prepare(self._implementation(training))

    def _prepare(self, implementation):
        dtype = self.compute_dtype
        if implementation in ("per_node", "im2col"):
            return (tuple(ops.cast(w, dtype) for w in self.kernels),
                    tuple(ops.cast(b, dtype) for b in self.biases))
        if implementation == "dense":
            return self._prepare_dense(dtype)
        k, c, f = self.kernel_size, self.max_inputs, self.filters
        kernel = ops.stack([ops.pad(w, [[0, 0], [0, c - len(g)], [0, 0]])
                            for g, w in zip(self.groups, self.kernels)], axis=0)  # [N, K, C, F]
        kernel = ops.reshape(kernel, (self.num_nodes, k * c, f))
        bias = ops.concatenate([ops.expand_dims(b, 0) for b in self.biases], axis=0)
        return ops.cast(kernel, dtype), ops.cast(bias, dtype)

    def _prepare_dense(self, dtype):
        """``[K, C_in, N*F]``: node n's kernel in the rows of its channels, columns
        ``[n*F, (n+1)*F)``, zeros elsewhere (placed by one-hot products, so that
        the gradient reaches the node kernels)."""
        columns = []
        for g, w in zip(self.groups, self.kernels):
            placement = ops.one_hot(ops.convert_to_tensor(g), self._input_channels, dtype=w.dtype)
            columns.append(ops.einsum("kcf,cd->kdf", w, placement))
        kernel = ops.concatenate(columns, axis=-1)
        return ops.cast(kernel, dtype), ops.cast(ops.concatenate(self.biases, axis=0), dtype)

    def _node_input(self, inputs, n):
        """Node ``n``'s channels: a slice where they are consecutive (H2, H3), else a gather."""
        g = self.groups[n]
        if _consecutive(g):
            return inputs[..., g[0]:g[0] + len(g)]
        return ops.take(inputs, g, axis=-1)

    def _convolve(self, inputs, pad_left, pad_right, prepared, implementation, training=False):
        """Pre-activation outputs ``[B, T', N*F]`` of the 'valid' positions of
        ``inputs`` ``[B, T, Cin]`` padded with ``pad_left`` / ``pad_right`` zero frames.
        ``training``: bfloat16 per-node convolutions take the faster kernel
        gradient (``_conv_valid``); inference graphs (and SavedModels) keep plain ones."""
        if prepared is None:
            prepared = self._prepare(implementation)
        inputs = ops.cast(inputs, self.compute_dtype)
        if pad_left or pad_right:
            inputs = ops.pad(inputs, [[0, 0], [pad_left, pad_right], [0, 0]])
        if implementation == "fused":
            return self._fused(inputs, *prepared)
        if implementation == "dense":
            kernel, bias = prepared
            return ops.conv(inputs, kernel, strides=1, padding="valid") + bias
        kernels, biases = prepared
        if self._split_cuts is not None:
            parts = ops.split(inputs, self._split_cuts, axis=-1) if self._split_cuts else [inputs]
            node_inputs = [parts[seg[0]] if len(seg) == 1 else
                           ops.concatenate([parts[j] for j in seg], axis=-1)
                           for seg in self._node_segments]
        else:
            node_inputs = [self._node_input(inputs, n) for n in range(self.num_nodes)]
        if implementation == "im2col":
            conv = _conv_im2col
        elif training and self.compute_dtype == "bfloat16":
            # per_node: the im2col kernel gradient only pays where oneDNN's
            # backward-filter kernel is slow: bfloat16 (1.2x faster training steps
            # at batch 16; in float32 no faster, so float32 keeps autograd's).
            conv = _conv_valid
        else:
            conv = lambda x, kernel: ops.conv(x, kernel, strides=1, padding="valid")  # noqa: E731
        outputs = [conv(x, kernel) + bias for x, kernel, bias in zip(node_inputs, kernels, biases)]
        return ops.concatenate(outputs, axis=-1) if len(outputs) > 1 else outputs[0]

    def _fused(self, inputs, kernel, bias):
        k, c, n, f = self.kernel_size, self.max_inputs, self.num_nodes, self.filters
        channels = inputs.shape[-1]
        batch, steps = ops.shape(inputs)[0], ops.shape(inputs)[1] - (k - 1)
        if all(_consecutive(g) for g in self.groups):
            # Node-major [N, B, T, C] from slices (cheap gradients).
            x = ops.stack([ops.pad(self._node_input(inputs, i), [[0, 0], [0, 0], [0, c - len(g)]])
                           for i, g in enumerate(self.groups)], axis=0)
        else:
            index = [g + [channels] * (c - len(g)) for g in self.groups]  # `channels`: a zero
            padded = ops.pad(inputs, [[0, 0], [0, 0], [0, 1]])
            x = ops.take(padded, ops.convert_to_tensor(sum(index, [])), axis=-1)
            x = ops.transpose(ops.reshape(x, (batch, steps + k - 1, n, c)), (2, 0, 1, 3))
        # im2col: the kernel's taps side by side, one batched product per level.
        taps = ops.stack([x[:, :, i:i + steps, :] for i in range(k)], axis=3)  # [N,B,T',K,C]
        taps = ops.reshape(taps, (n, batch * steps, k * c))
        y = ops.matmul(taps, kernel) + bias[:, None, :]  # [N, B*T', F]
        y = ops.transpose(ops.reshape(y, (n, batch, steps, f)), (1, 2, 0, 3))
        return ops.reshape(y, (batch, steps, n * f))

    def slide(self, previous, inputs, recompute_left, recompute_right, prepared=None):
        """Inference output for a window slid one frame on, reusing ``previous``.

        ``previous`` is this level's output for the previous window, ``inputs``
        the level's input for the new one, which agrees with the previous input
        shifted by one frame except near its ends. Outputs whose receptive field
        lies in the agreeing part are the previous outputs shifted by one; only
        the first ``recompute_left`` and last ``recompute_right`` positions are
        computed. Same function as ``call`` with ``training=False``.
        """
        k = self.kernel_size
        left, right = (k - 1) // 2, k - 1 - (k - 1) // 2
        steps = inputs.shape[1]
        impl = self.inference_implementation
        if recompute_left + recompute_right >= steps:
            return self._activation(self._convolve(inputs, left, right, prepared, impl))
        a, b = recompute_left, recompute_right
        # Positions [0, a) read input frames [-left, a + right), positions
        # [T - b, T) frames [T - b - left, T + right). Both spans are brought to
        # one length with extra zero frames on their far side and stacked along
        # the batch, so one pass computes max(a, b) outputs for each.
        span = max(a, b) + k - 1
        head = ops.pad(inputs[:, :a + right], [[0, 0], [left, span - (a + right + left)], [0, 0]])
        tail = ops.pad(inputs[:, steps - b - left:],
                       [[0, 0], [span - (b + left + right), right], [0, 0]])
        both = self._activation(
            self._convolve(ops.concatenate([head, tail], axis=0), 0, 0, prepared, impl))
        batch = ops.shape(inputs)[0]
        previous = ops.cast(previous, both.dtype)
        out = ops.concatenate([
            both[:batch, :a],
            previous[:, a + 1:steps - b + 1],
            both[batch:, max(a, b) - b:]], axis=1)
        # Static [?, T, N*F] even with an unknown batch (the slices above lose it).
        return ops.reshape(out, (-1, steps, self.num_nodes * self.filters))

    # Sliding by tap products (``cha_tf.tap_slide.TapSlider``): a
    # convolution output is ``bias + sum_k W_k x[t + k - left]``, so each input
    # row's products with the K taps, once computed, serve every output that
    # reads the row. A window slid by one frame then computes the products of
    # only the input rows that are new or changed (near its ends), where
    # ``slide`` recomputes whole output positions (each needing K input rows).

    def _tap_batched(self):
        """Whether the tap products run as one batched product over the nodes:
        every node reads as many consecutive channels (H2, H3 of H3.6M)."""
        return (self._split_cuts is not None
                and len({len(g) for g in self.groups}) == 1 and self.num_nodes > 1)

    def prepare_tap_weights(self):
        """Inference weights of the tap-product form, in the compute dtype: the
        kernel with the K taps side by side as columns, ``[N, C_n, K*F]`` where
        every node reads as many consecutive channels (one batched product), else
        ``[C_n, K*F]`` per node for consecutive channels, else one ``[C_in, K*N*F]``
        kernel with zeros outside each node's rows; and the level's bias ``[N*F]``."""
        dtype = self.compute_dtype
        k, f, n = self.kernel_size, self.filters, self.num_nodes
        bias = ops.cast(ops.concatenate(self.biases, axis=0), dtype)
        if self._split_cuts is not None:
            kernels = [ops.cast(ops.reshape(ops.transpose(w, (1, 0, 2)), (len(g), k * f)), dtype)
                       for g, w in zip(self.groups, self.kernels)]
            if self._tap_batched():
                return ops.stack(kernels, axis=0), bias
            return tuple(kernels), bias
        dense, _ = self._prepare_dense(dtype)  # [K, C_in, N*F]
        return ops.reshape(ops.transpose(dense, (1, 0, 2)), (-1, k * n * f)), bias

    def last_taps_weights(self, prepared, taps):
        """``prepare_tap_weights()`` with only the last ``taps`` taps: ``tap_products``
        then computes those (a window's last row: the outputs read its taps
        ``[left, K)`` only, the others fall past the window's end)."""
        kernels, bias = prepared
        first = (self.kernel_size - int(taps)) * self.filters  # per node, tap-major
        if isinstance(kernels, tuple):
            return tuple(kernel[:, first:] for kernel in kernels), bias
        if self._tap_batched():
            return kernels[:, :, first:], bias
        return kernels[:, first * self.num_nodes:], bias

    def tap_products(self, rows, prepared):
        """``rows`` ``[B, R, C_in]`` -> ``[B, R, K*N*F]``: each row's product with every
        tap of every node, tap-major (tap j's in columns ``[j*N*F, (j+1)*N*F)``), no bias.
        ``prepared``: ``prepare_tap_weights()``, or ``last_taps_weights()`` for fewer
        taps (K is then their count)."""
        kernels, _ = prepared
        f, n = self.filters, self.num_nodes
        columns = (kernels[0] if isinstance(kernels, tuple) else kernels).shape[-1]
        k = columns // f if self._split_cuts is not None else columns // (n * f)
        r, c = rows.shape[1], rows.shape[2]
        flat = ops.reshape(ops.cast(rows, self.compute_dtype), (-1, c))
        if self._split_cuts is None:
            return ops.reshape(ops.matmul(flat, kernels), (-1, r, k * n * f))
        # The nodes' consecutive channels by slices: XNNPACK runs slices, not the
        # uneven split ``_convolve`` takes for its cheaper gradient.
        if self._tap_batched():
            # [N, B*R, C_n] x [N, C_n, K*F]: one product (LiteRT: 1.2x faster than
            # five for H2 on a 2-core AVX2 EPYC, int8 weights). Nodes that read the
            # channels in order, C_n each (H2 of H3.6M), by a reshape and a transpose:
            # 2 ops where the slices and their concatenation take 3N.
            cn = len(self.groups[0])
            if all(g[0] == i * cn for i, g in enumerate(self.groups)) and n * cn == c:
                stacked = ops.transpose(ops.reshape(flat, (-1, n, cn)), (1, 0, 2))
            else:
                stacked = ops.concatenate([flat[None, :, g[0]:g[0] + cn] for g in self.groups],
                                          axis=0)
            products = ops.matmul(stacked, kernels)  # [N, B*R, K*F]
            products = ops.transpose(ops.reshape(products, (n, -1, k, f)), (1, 2, 0, 3))
            return ops.reshape(products, (-1, r, k * n * f))
        inputs = [flat[:, g[0]:g[0] + len(g)] if len(g) < c else flat for g in self.groups]
        products = [ops.reshape(ops.matmul(x, kernel), (-1, r, k, f))
                    for x, kernel in zip(inputs, kernels)]
        products = ops.concatenate(products, axis=-1) if n > 1 else products[0]
        return ops.reshape(products, (-1, r, k * n * f))

    def tap_sum(self, block, prepared, zeros_before=0, zeros_after=0, last_taps=None):
        """Activations ``[B, R + zeros_before + zeros_after - K + 1, N*F]`` of the 'valid'
        outputs over ``block``, the ``tap_products`` of ``R`` consecutive input rows,
        with that many zero rows before and after it (the 'same' padding): output t
        sums tap j of row ``t + j``. One product with a constant 0/1 matrix that
        picks those taps (``select_taps``) in place of K slices and K - 1 adds: a
        quarter fewer ops in the LiteRT rollout (XNNPACK hands each op to its
        threads, which costs more than the small op itself). With ``last_taps``
        the last row holds only its last ``last_taps`` taps (``last_taps_weights``)
        and ``block`` is the rows' taps stacked, ``[B, (R - 1) * K + last_taps, N*F]``."""
        _, bias = prepared
        k = self.kernel_size
        channels = self.num_nodes * self.filters
        if last_taps is None:
            rows = block.shape[1]
            taps = ops.reshape(block, (-1, rows * k, channels))  # row r's tap j at r * K + j
        else:
            rows, taps = (block.shape[1] - last_taps) // k + 1, block
        select = select_taps(rows, k, zeros_before, zeros_after, last_taps)
        total = ops.matmul(ops.cast(select[None], block.dtype), taps)
        return self._activation(total + bias)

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
            "inference_implementation": self.inference_implementation,
        })
        return config
