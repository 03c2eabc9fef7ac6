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
