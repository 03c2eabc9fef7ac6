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


@pytest.mark.parametrize("encoder_type", ["chm", "cem"])
def test_fc_and_decoder_dropouts_act_where_named_and_only_in_training(encoder_type):
    """fc_dropout replaces the last level's rate (before the FC), decoder_dropout
    drops the decoder's hidden units; neither changes the inference function."""
    sizes = SMALL if encoder_type == "chm" else dict(feature_units=8, decoder_units=8)
    model = CHA(**sizes, encoder_type=encoder_type, dropout=0.1, fc_dropout=0.5,
                decoder_dropout=0.4, horizon=3)
    plain = CHA(**sizes, encoder_type=encoder_type, dropout=0.1, horizon=3)
    x = _x(54)
    model(x), plain(x)
    for encoder in (model.long_encoder, model.short_encoder):
        rates = ([level.dropout for level in encoder.levels] if encoder_type == "chm"
                 else [d.rate for d in encoder.dropouts])
        assert rates == [0.1, 0.1, 0.5]
    assert model.decoder_dropout_layer.rate == 0.4 and plain.decoder_dropout_layer is None
    plain.set_weights(model.get_weights())
    np.testing.assert_array_equal(np.asarray(model(x)), np.asarray(plain(x)))
    # Only the decoder drops: training calls still differ, with a fresh mask each.
    decoder_only = CHA(**sizes, encoder_type=encoder_type, dropout=0.0, decoder_dropout=0.5,
                       horizon=3)
    a, b = (np.asarray(decoder_only(x, training=True)) for _ in range(2))
    assert not np.allclose(a, b)
    clone = CHA.from_config(model.get_config())
    assert (clone.fc_dropout, clone.decoder_dropout) == (0.5, 0.4)
    with pytest.raises(ValueError, match="decoder_dropout must be in"):
        CHA(**sizes, decoder_dropout=1.0)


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


def _numpy_level(x, groups, kernels, biases, slope=0.2):
    """Reference H level: per node a 'same' convolution of its channels, LeakyReLU."""
    k = kernels[0].shape[0]
    left = (k - 1) // 2
    xp = np.pad(x, [(0, 0), (left, k - 1 - left), (0, 0)])
    outs = []
    for g, w, b in zip(groups, kernels, biases):
        xg = xp[..., g]
        y = sum(np.einsum("btc,cf->btf", xg[:, i:i + x.shape[1]], w[i]) for i in range(k)) + b
        outs.append(y)
    y = np.concatenate(outs, -1)
    return np.where(y > 0, y, slope * y)


@pytest.mark.parametrize("implementation", ["per_node", "fused", "im2col"])
@pytest.mark.parametrize("grouping", ["h1", "overlapping_ranges"])
def test_level_implementations_compute_the_reference(implementation, grouping):
    from cha_tf.layers import HierarchicalConv1D
    rng = np.random.RandomState(3)
    if grouping == "h1":
        groups, channels = build_hierarchy(H36M).h1_inputs, 54
    else:  # like H3: consecutive channel ranges that share a block
        groups, channels = [list(range(0, 12)), list(range(8, 20))], 20
    x = rng.normal(size=(2, 21, channels)).astype("float32")
    layer = HierarchicalConv1D(groups, 6, dropout=0.0, implementation=implementation)
    layer(x[:, :20])
    for w in layer.weights:
        w.assign(rng.normal(size=w.shape).astype("float32"))
    kernels = [np.asarray(w) for w in layer.kernels]
    biases = [np.asarray(b) for b in layer.biases]
    want = _numpy_level(x[:, 1:], groups, kernels, biases)
    np.testing.assert_allclose(np.asarray(layer(x[:, 1:])), want, atol=1e-4)
    # Sliding: reuse the previous window's outputs, recompute only the ends.
    previous = layer(x[:, :20])
    slid = layer.slide(previous, x[:, 1:], 2, 3)
    np.testing.assert_allclose(np.asarray(slid), want, atol=1e-4)


def _copy_weights(src, dst):
    for ws, wd in zip(src.weights, dst.weights):
        wd.assign(ws)


def _randomize(model, seed=0, scale=0.1):
    """Non-zero biases too, so that the zero padding of a window's edges matters.

    At ``scale`` 0.1 the small model's rollout stays within ~10, where a 1e-5
    tolerance allows float rounding. (At 0.3 it grows to ~1e7, where only
    bit-identical computations agree within 1e-5: on an AVX-512 Xeon the
    sliding and full rollouts happened to be, on an AVX2 EPYC they differ by
    1.6e-4 relative, so the tests do not use it.)
    """
    rng = np.random.RandomState(seed)
    for w in model.weights:
        w.assign(scale * rng.normal(size=w.shape).astype("float32"))


@pytest.mark.parametrize("short_window, kernel_size, rollout", [
    (20, 5, "unrolled"), (20, 5, "loop"), (12, 3, "unrolled"), (8, 5, "unrolled")])
def test_sliding_rollout_matches_full_recompute(short_window, kernel_size, rollout):
    """reuse_convolutions changes the cost, not the function (#8: within 1e-5)."""
    kwargs = dict(SMALL, short_window=short_window, kernel_size=kernel_size, rollout=rollout)
    full = CHA(**kwargs, reuse_convolutions=False)
    sliding = CHA(**kwargs, reuse_convolutions=True)
    x = _x(54)
    full(x), sliding(x)
    _randomize(full)
    _copy_weights(full, sliding)
    a, b = np.asarray(full(x)), np.asarray(sliding(x))
    assert np.abs(a - x[:, -1:]).max() > 0.1  # the model does move away from the seed
    np.testing.assert_allclose(b, a, atol=1e-5, rtol=0)


def test_slide_window_equals_encoding_the_slid_window():
    h = build_hierarchy(H36M)
    enc = HierarchicalEncoder(h.h1_inputs, h.h2_inputs, h.h3_inputs, filters=(4, 8, 8), units=6)
    rng = np.random.RandomState(1)
    frames = rng.normal(size=(2, 21, 54)).astype("float32")
    enc(frames[:, :20])
    for w in enc.weights:
        w.assign(0.3 * rng.normal(size=w.shape).astype("float32"))
    _, levels = enc.encode_window(frames[:, :20])
    feature, slid = enc.slide_window(levels, frames[:, 1:])
    want_feature, want_levels = enc.encode_window(frames[:, 1:])
    for got, want in zip(slid, want_levels):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-5)
    np.testing.assert_allclose(np.asarray(feature), np.asarray(want_feature), atol=1e-5)
    # Reusing the previous outputs is what makes it cheaper: a stale `levels`
    # (not the previous window's) gives a different answer.
    _, other = enc.encode_window(rng.normal(size=(2, 20, 54)).astype("float32"))
    stale, _ = enc.slide_window(other, frames[:, 1:])
    assert not np.allclose(np.asarray(stale), np.asarray(want_feature), atol=1e-3)


def test_training_with_dropout_uses_full_recompute_and_fresh_masks():
    model = CHA(**SMALL, dropout=0.5, reuse_convolutions=True)
    x = _x(54)
    a = np.asarray(model(x, training=True))
    b = np.asarray(model(x, training=True))
    assert not np.allclose(a, b)


def test_mixed_bfloat16_precision():
    x, y = _x(54, n=4), _x(54, n=4, seed=1)[:, :25]
    fp32 = CHA(**SMALL)
    mixed = CHA(**SMALL, precision="mixed_bfloat16")
    fp32(x), mixed(x)
    _randomize(fp32)
    _copy_weights(fp32, mixed)
    assert all(w.dtype == "float32" for w in mixed.weights)
    assert mixed.short_encoder.h2.compute_dtype == "bfloat16"
    out = mixed(x)
    assert out.dtype == "float32"
    a, b = np.asarray(fp32(x)), np.asarray(out)
    assert 0 < np.abs(a - b).max() < 0.1 * np.abs(a - x[:, -1:]).max()
    assert check_config_round_trip(mixed).precision == "mixed_bfloat16"
    check_save_load_equal(mixed, x)
    from keras_test_helper import check_training_step
    check_training_step(mixed, x, y, loss_fn=lambda t, p: tf.reduce_mean(mixed.prediction_loss(t, p)))
    with pytest.raises(ValueError, match="precision"):
        CHA(precision="float16")


def test_training_and_inference_implementations_compute_the_same_function():
    """Training runs im2col products and a flat FC, inference the fused product
    for H1 and a per-frame FC (defaults): the same function up to rounding."""
    model = CHA(**SMALL, dropout=0.0, reuse_convolutions=False)
    x = _x(54)
    model(x)
    _randomize(model)
    assert model.short_encoder.h1.implementation != model.short_encoder.h1.inference_implementation
    trained, inferred = np.asarray(model(x, training=True)), np.asarray(model(x))
    assert np.abs(trained - x[:, -1:]).max() > 1.0  # the rollout does move
    np.testing.assert_allclose(trained, inferred, atol=1e-5, rtol=0)


@pytest.mark.parametrize("reuse", [True, False])
def test_cha_implementations_choose_the_levels_and_keep_the_function(reuse):
    """CHA(implementations=, inference_implementations=) reach both encoders'
    levels, survive the config round trip and change the speed, not the forecast."""
    x = _x(54)
    default = CHA(**SMALL, dropout=0.0, reuse_convolutions=reuse)
    default(x)
    _randomize(default)
    chosen = dict(implementations=["per_node", "fused", "per_node"],
                  inference_implementations=["per_node", "per_node", "fused"])
    other = CHA(**SMALL, dropout=0.0, reuse_convolutions=reuse, **chosen)
    other(x)
    _copy_weights(default, other)
    for encoder in (other.long_encoder, other.short_encoder):
        assert [lvl.implementation for lvl in encoder.levels] == chosen["implementations"]
        assert ([lvl.inference_implementation for lvl in encoder.levels]
                == chosen["inference_implementations"])
    assert CHA.from_config(other.get_config()).short_encoder.h3.inference_implementation == "fused"
    assert default.get_config()["inference_implementations"] is None
    for training in (False, True):
        np.testing.assert_allclose(np.asarray(other(x, training=training)),
                                   np.asarray(default(x, training=training)), atol=1e-5, rtol=0)


def test_cha_implementations_errors_name_the_argument():
    with pytest.raises(ValueError, match="inference_implementations must be 3 of"):
        CHA(**SMALL, inference_implementations=["fused", "im2col"])
    with pytest.raises(ValueError, match="implementations must be 3 of.*'conv'"):
        CHA(**SMALL, implementations=["fused", "im2col", "conv"])
    with pytest.raises(ValueError, match="'chm' encoder; encoder_type='cem'"):
        CHA(encoder_type="cem", implementations=["fused"] * 3)


def test_inference_feature_is_the_dense_layer_per_frame():
    """The per-frame FC of inference equals the Dense layer on the flattened frames."""
    h = build_hierarchy(H36M)
    enc = HierarchicalEncoder(h.h1_inputs, h.h2_inputs, h.h3_inputs, filters=(4, 8, 8), units=6,
                              dropout=0.0)
    rng = np.random.RandomState(2)
    x = rng.normal(size=(3, 20, 54)).astype("float32")
    enc(x)
    for w in enc.weights:
        w.assign(0.3 * rng.normal(size=w.shape).astype("float32"))
    h3 = x
    for level in enc.levels:
        h3 = level(h3, training=False)
    flat = np.asarray(h3).reshape(3, -1) @ np.asarray(enc.feature.kernel) + np.asarray(
        enc.feature.bias)
    want = np.where(flat > 0, flat, 0.2 * flat)
    np.testing.assert_allclose(np.asarray(enc(x)), want, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(enc(x, training=True)), want, atol=1e-5, rtol=1e-5)
    prepared = enc.prepare_weights()
    assert prepared[3][0].shape == (20, 16, 6)
    np.testing.assert_allclose(np.asarray(enc(x, prepared=prepared)), want, atol=1e-5,
                               rtol=1e-5)
