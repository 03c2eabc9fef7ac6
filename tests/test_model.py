import keras
import numpy as np
import pytest
import tensorflow as tf

from cha_tf.encoder import HierarchicalEncoder
from cha_tf.model import CHA
from cha_tf.skeleton import CMU, H36M, build_hierarchy
from keras_test_helper import check_config_round_trip, check_save_load_equal, run_layer_test

SMALL = dict(filters=(4, 8, 8), feature_units=8, decoder_units=8)


def _x(d, n=2, seed=0):
    return np.random.RandomState(seed).normal(size=(n, 50, d)).astype("float32")


def test_encoder_standard_checks():
    h = build_hierarchy(H36M)
    kwargs = dict(h1_inputs=h.h1_inputs, h2_inputs=h.h2_inputs, h3_inputs=h.h3_inputs,
                  filters=(4, 8, 8), units=6, dropout=0.0)
    run_layer_test(HierarchicalEncoder, kwargs, _x(54), (2, 6))


@pytest.mark.parametrize("skeleton, dims", [("h36m", 54), ("cmu", 70)])
def test_full_size_output_shapes(skeleton, dims):
    model = CHA(skeleton=skeleton)
    assert tuple(model(_x(dims)).shape) == (2, 25, dims)
    assert len(model.hierarchy.h1_inputs) == (20 if skeleton == "h36m" else 22)


def test_config_round_trip_and_save_load_equality():
    model = CHA(skeleton="cmu", **SMALL)
    x = _x(70)
    model(x)
    clone = check_config_round_trip(model)
    assert clone.used_dims == list(CMU.used_dims)
    check_save_load_equal(model, x)


def test_residual_link_repeats_last_frame_when_decoder_is_zero():
    model = CHA(**SMALL)
    x = _x(54)
    model(x)
    for w in model.decoder_output.weights:
        w.assign(np.zeros(w.shape, "float32"))
    y = np.asarray(model(x))
    np.testing.assert_array_equal(y, np.repeat(x[:, -1:], 25, axis=1))


def test_rollout_slides_short_window_over_predictions():
    """Changing only frames before the short window changes predictions only via E_l."""
    model = CHA(**SMALL, dropout=0.0)
    x = _x(54)
    y = np.asarray(model(x))
    # Step k's prediction equals decode_step on the window of (observed tail + predictions).
    long_feature = model.long_encoder(x)
    window = np.concatenate([x[:, -20 + 3:], y[:, :3]], axis=1)
    step4 = np.asarray(model.decode_step(long_feature, window))
    np.testing.assert_allclose(step4, y[:, 3], atol=1e-5)


def test_dropout_only_in_training():
    model = CHA(**SMALL, dropout=0.5)
    x = _x(54)
    np.testing.assert_array_equal(np.asarray(model(x)), np.asarray(model(x)))
    assert not np.allclose(np.asarray(model(x, training=True)), np.asarray(model(x, training=True)))


def test_gradient_step_lowers_d_loss_on_fixed_batch():
    model = CHA(**SMALL, dropout=0.0)
    x, y = _x(54, n=4), _x(54, n=4, seed=1)[:, :25]
    opt = keras.optimizers.Adam(1e-3)

    def loss():
        return tf.reduce_mean(model.prediction_loss(y, model(x))) + model.regularization_loss()

    before = float(loss())
    for _ in range(5):
        with tf.GradientTape() as tape:
            value = loss()
        grads = tape.gradient(value, model.trainable_variables)
        opt.apply_gradients(zip(grads, model.trainable_variables))
    assert float(loss()) < before


def test_regularization_covers_kernels_not_biases():
    model = CHA(**SMALL, l2=0.5)
    model(_x(54))
    kernels = [w for w in model.trainable_weights if "bias" not in w.path]
    expected = 0.5 * sum(float(np.sum(np.square(np.asarray(w)))) for w in kernels)
    assert float(model.regularization_loss()) == pytest.approx(expected, rel=1e-5)
    assert len(kernels) < len(model.trainable_weights)


def test_bad_input_shape_is_a_clear_error():
    model = CHA(**SMALL)
    with pytest.raises(ValueError, match=r"expects normalised frames \[batch, 50, 54\].*\(2, 40, 54\)"):
        model(np.zeros((2, 40, 54), "float32"))
    with pytest.raises(ValueError, match="short_window"):
        CHA(short_window=60)
    with pytest.raises(ValueError, match="encoder_type"):
        CHA(encoder_type="rnn")


def test_cem_variant_builds():
    model = CHA(encoder_type="cem", feature_units=8, decoder_units=8)
    assert tuple(model(_x(54)).shape) == (2, 25, 54)


def test_loop_and_unrolled_rollouts_are_the_same_function():
    a = CHA(**SMALL, rollout="loop")
    b = CHA(**SMALL, rollout="unrolled")
    x = _x(54)
    a(x), b(x)
    for wa, wb in zip(a.weights, b.weights):
        wb.assign(wa)
    np.testing.assert_allclose(np.asarray(a(x)), np.asarray(b(x)), atol=1e-6)
    with pytest.raises(ValueError, match="rollout"):
        CHA(rollout="scan")


def test_fused_and_per_node_levels_agree():
    from cha_tf.layers import HierarchicalConv1D
    x = np.random.RandomState(3).normal(size=(2, 20, 54)).astype("float32")
    h = build_hierarchy(H36M)
    a = HierarchicalConv1D(h.h1_inputs, 16, dropout=0.0)
    b = HierarchicalConv1D(h.h1_inputs, 16, dropout=0.0, implementation="per_node")
    a(x), b(x)
    for wa, wb in zip(a.weights, b.weights):
        wb.assign(wa)
    np.testing.assert_allclose(np.asarray(a(x)), np.asarray(b(x)), atol=1e-5)
