import numpy as np
import pytest

from cha_tf.layers import HierarchicalConv1D
from keras_test_helper import run_layer_test


def test_layer_standard_checks():
    x = np.random.RandomState(0).normal(size=(3, 12, 5)).astype("float32")
    run_layer_test(HierarchicalConv1D, {"groups": [[0, 1], [1, 2, 3], [4]], "filters": 4,
                                        "dropout": 0.0}, x, (3, 12, 12))


def test_nodes_read_only_their_channels():
    layer = HierarchicalConv1D(groups=[[0, 1], [2]], filters=3, dropout=0.0)
    x = np.random.RandomState(1).normal(size=(2, 10, 3)).astype("float32")
    y = np.asarray(layer(x))
    x2 = x.copy()
    x2[..., 2] += 5.0  # only node 1 reads channel 2
    y2 = np.asarray(layer(x2))
    np.testing.assert_array_equal(y[..., :3], y2[..., :3])
    assert not np.allclose(y[..., 3:], y2[..., 3:])


def test_matches_keras_conv1d_same_padding():
    import keras
    layer = HierarchicalConv1D(groups=[[0, 2]], filters=4, dropout=0.0, negative_slope=0.2)
    x = np.random.RandomState(2).normal(size=(2, 9, 3)).astype("float32")
    layer(x)
    conv = keras.layers.Conv1D(4, 5, padding="same")
    conv.build((None, 9, 2))
    conv.set_weights([np.asarray(layer.kernels[0]), np.asarray(layer.biases[0])])
    ref = np.asarray(keras.ops.leaky_relu(conv(x[..., [0, 2]]), 0.2))
    np.testing.assert_allclose(np.asarray(layer(x)), ref, atol=1e-6)


def test_dropout_only_in_training():
    layer = HierarchicalConv1D(groups=[[0]], filters=64, dropout=0.5)
    x = np.ones((4, 10, 1), "float32")
    a, b = np.asarray(layer(x, training=False)), np.asarray(layer(x, training=False))
    np.testing.assert_array_equal(a, b)
    t = np.asarray(layer(x, training=True))
    assert (t == 0).mean() > 0.3 and not np.array_equal(t, a)


def test_bad_groups_are_clear_errors():
    with pytest.raises(ValueError, match="at least one input channel"):
        HierarchicalConv1D(groups=[[0], []], filters=2)
    layer = HierarchicalConv1D(groups=[[0, 7]], filters=2)
    with pytest.raises(ValueError, match="reads channel 7 but the input has 3"):
        layer(np.zeros((1, 5, 3), "float32"))



def test_im2col_kernel_gradient_equals_the_convolutions():
    """``_conv_valid`` (its kernel gradient one im2col product) and ``_conv_im2col``
    (forward and both gradients as products) have the value and the input and kernel
    gradients of a plain 'valid' convolution, in float32 to 1e-5."""
    import tensorflow as tf
    from keras import ops
    from cha_tf.layers import _conv_im2col, _conv_valid
    rng = np.random.RandomState(3)
    x = tf.constant(rng.normal(size=(3, 15, 7)).astype("float32"))
    kernel = tf.constant(rng.normal(size=(5, 7, 6)).astype("float32"))
    upstream = tf.constant(rng.normal(size=(3, 11, 6)).astype("float32"))

    def value_and_gradients(conv):
        with tf.GradientTape() as tape:
            tape.watch([x, kernel])
            y = conv(x, kernel)
            loss = tf.reduce_sum(y * upstream)
        return [y] + tape.gradient(loss, [x, kernel])

    plain = value_and_gradients(lambda a, b: ops.conv(a, b, strides=1, padding="valid"))
    for conv in (_conv_valid, _conv_im2col):
        fast = value_and_gradients(conv)
        assert fast[0].shape == (3, 11, 6) and fast[1].shape == x.shape
        for a, b in zip(fast, plain):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("dtype, tolerance", [("float32", 1e-5), ("mixed_bfloat16", 2e-2)])
def test_implementations_share_weights_value_and_gradients(dtype, tolerance):
    """per_node, fused, im2col and dense layers with the same weights: same outputs and
    gradients in training (no dropout) and at inference, including where a node's
    channels are not consecutive (a gather) and nodes differ in width."""
    import keras
    import tensorflow as tf
    keras.utils.set_random_seed(1)
    groups = [[0, 1, 2], [3, 4, 5, 6], [1, 5]]
    x = tf.constant(np.random.RandomState(5).normal(size=(2, 13, 7)).astype("float32"))
    upstream = tf.constant(np.random.RandomState(6).normal(size=(2, 13, 15)).astype("float32"))
    results, weights = {}, None
    for impl in ("per_node", "fused", "im2col", "dense"):
        layer = HierarchicalConv1D(groups=groups, filters=5, dropout=0.0, dtype=dtype,
                                   implementation=impl)
        layer(x)
        if weights is None:
            weights = layer.get_weights()
        else:
            layer.set_weights(weights)
        out = []
        for training in (True, False):
            with tf.GradientTape() as tape:
                tape.watch(x)
                y = tf.cast(layer(x, training=training), "float32")
                loss = tf.reduce_sum(y * upstream)
            out += [y] + tape.gradient(loss, [x] + layer.trainable_weights)
        results[impl] = [np.asarray(tf.cast(t, "float32")) for t in out]
    for impl in ("fused", "im2col", "dense"):
        for a, b in zip(results[impl], results["per_node"]):
            assert np.abs(a - b).max() <= tolerance * max(1.0, np.abs(b).max()), impl


@pytest.mark.parametrize("groups", [[[0, 1, 2], [3, 4, 5, 6]], [[0, 2], [1, 3, 4]]])
def test_bfloat16_training_gradients_match_plain_convolutions(groups):
    """A bfloat16 layer in training (im2col kernel gradients) and at inference (plain
    convolutions; no dropout here, so the same function) agree to bfloat16 rounding.
    Seeded: unseeded, 1 initialisation in 25 exceeded 0.02 (0.025 at worst in 40)."""
    import keras
    import tensorflow as tf
    keras.utils.set_random_seed(0)
    layer = HierarchicalConv1D(groups=groups, filters=6, dropout=0.0, dtype="mixed_bfloat16")
    x = tf.constant(np.random.RandomState(3).normal(size=(3, 11, 7)).astype("float32"))
    layer(x)
    upstream = tf.constant(np.random.RandomState(4).normal(size=(3, 11, 12)).astype("float32"))

    def value_and_gradients(training):
        with tf.GradientTape() as tape:
            tape.watch(x)
            y = tf.cast(layer(x, training=training), "float32")
            loss = tf.reduce_sum(y * upstream)
        return [y] + tape.gradient(loss, [x] + layer.trainable_weights)

    fast, plain = value_and_gradients(True), value_and_gradients(False)
    assert len(fast) == 2 + 2 * len(groups)
    for a, b in zip(fast, plain):
        a, b = np.asarray(tf.cast(a, "float32")), np.asarray(tf.cast(b, "float32"))
        assert np.abs(a - b).max() <= 2e-2 * np.abs(b).max()


def test_encoder_feature_layouts_compute_the_same_function():
    """The output FC per frame (XLA's layout) or as one flat product (LiteRT's)."""
    import keras
    from cha_tf.encoder import HierarchicalEncoder
    from cha_tf.skeleton import H36M, build_hierarchy
    keras.utils.set_random_seed(0)
    h = build_hierarchy(H36M)
    encoder = HierarchicalEncoder(h.h1_inputs, h.h2_inputs, h.h3_inputs, filters=(4, 8, 8),
                                  units=16)
    x = np.random.RandomState(0).normal(size=(3, 20, 54)).astype("float32")
    per_frame = np.asarray(encoder(x, training=False))
    encoder.feature_layout = "flat"
    flat = np.asarray(encoder(x, training=False))
    assert HierarchicalEncoder.feature_layout == "per_frame"
    np.testing.assert_allclose(flat, per_frame, rtol=1e-5, atol=1e-5)
