"""Sliding by tap products (cha_tf.tap_slide): the LiteRT rollout and stream."""

import numpy as np
import pytest

from cha_tf import streaming, tap_slide
from cha_tf.encoder import HierarchicalEncoder
from cha_tf.model import CHA
from cha_tf.skeleton import CMU, H36M, build_hierarchy

SMALL = dict(filters=(4, 8, 8), feature_units=8, decoder_units=8)


def _randomized_encoder(skeleton, seed, kernel_size=5):
    h = build_hierarchy(skeleton)
    enc = HierarchicalEncoder(h.h1_inputs, h.h2_inputs, h.h3_inputs, filters=(4, 8, 6),
                              units=6, kernel_size=kernel_size)
    rng = np.random.RandomState(seed)
    dims = 1 + max(max(g) for g in h.h1_inputs)
    enc(np.zeros((2, 20, dims), "float32"))
    for w in enc.weights:
        w.assign(0.3 * rng.normal(size=w.shape).astype("float32"))
    return enc, rng, dims


@pytest.mark.parametrize("skeleton,kernel_size", [(H36M, 5), (CMU, 5), (H36M, 3)])
def test_slider_equals_encoding_every_slid_window(skeleton, kernel_size):
    """start + 12 slides give encode_window's feature on each window (fp32, 1e-5):
    the rows kept by absolute index are those of the right frames."""
    enc, rng, dims = _randomized_encoder(skeleton, 2, kernel_size)
    frames = rng.normal(size=(2, 32, dims)).astype("float32")
    slider = tap_slide.TapSlider(enc, enc.prepare_tap_weights(), 20)
    features = [slider.start(frames[:, :20])]
    for t in range(20, 32):
        features.append(slider.slide(frames[:, t:t + 1]))
    for start, got in enumerate(features):
        want, _ = enc.encode_window(frames[:, start:start + 20])
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)
    assert np.abs(np.asarray(features[0]) - np.asarray(features[-1])).max() > 1e-2


def test_slider_resumes_from_its_state_as_a_stream_does():
    """state() after a slide, fed to a new slider's resume(), slides on to the
    same feature as the first slider; a zero state does not."""
    enc, rng, dims = _randomized_encoder(H36M, 4)
    frames = rng.normal(size=(1, 23, dims)).astype("float32")
    weights = enc.prepare_tap_weights()
    first = tap_slide.TapSlider(enc, weights, 20)
    first.start(frames[:, :20])
    first.slide(frames[:, 20:21])
    with pytest.raises(ValueError, match=r"no head terms of windows \[2, .*precompute_heads"):
        first.state()
    first.precompute_heads(21)  # windows 2..9 read only frames 0..20
    state = first.state()
    assert [tuple(s.shape[1:]) for s in state] == tap_slide.TapSlider.state_shapes(enc, 20)
    want = first.slide(frames[:, 21:22])
    resumed = tap_slide.TapSlider(enc, weights, 20)
    resumed.resume(state)
    np.testing.assert_allclose(np.asarray(resumed.slide(frames[:, 21:22])), np.asarray(want),
                               rtol=1e-5, atol=1e-5)
    cold = tap_slide.TapSlider(enc, weights, 20)
    cold.resume([np.zeros_like(np.asarray(s)) for s in state])
    assert not np.allclose(np.asarray(cold.slide(frames[:, 21:22])), np.asarray(want), atol=1e-3)


@pytest.mark.parametrize("before,after", [(2, 2), (2, 0), (0, 2), (0, 0)])
def test_tap_sum_picks_tap_j_of_row_t_plus_j_with_virtual_zero_rows(before, after):
    """tap_sum's 0/1 product equals summing tap j of row t + j over the block padded
    with zero rows (the definition), and the zero rows need not exist."""
    from cha_tf.layers import select_taps
    enc, rng, _ = _randomized_encoder(H36M, 9)
    level = enc.h2
    weights = level.prepare_tap_weights()
    k, channels = level.kernel_size, level.num_nodes * level.filters
    block = rng.normal(size=(2, 7, k * channels)).astype("float32")
    padded = np.concatenate([np.zeros((2, before, k * channels), "float32"), block,
                             np.zeros((2, after, k * channels), "float32")], axis=1)
    steps = padded.shape[1] - (k - 1)
    total = sum(padded[:, j:j + steps, j * channels:(j + 1) * channels] for j in range(k))
    want = np.asarray(level._activation(total + np.asarray(weights[1])))
    got = np.asarray(level.tap_sum(block, weights, before, after))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert select_taps(7, k, before, after).sum() == k * steps - (
        sum(max(0, before - t) for t in range(k)) + sum(max(0, after - t) for t in range(k)))
    with pytest.raises(ValueError, match="2 rows and 0 \\+ 1 zero rows give no output"):
        select_taps(2, k, 0, 1)


@pytest.mark.parametrize("level_name", ["h1", "h2", "h3"])
def test_a_last_row_with_only_its_last_taps_sums_the_same(level_name):
    """The window's last row read by taps [left, K) only: its products by
    last_taps_weights are the last columns of the full products, and tap_sum over
    the stacked taps equals the full block's sum; a selection that needs a dropped
    tap is refused."""
    from cha_tf.layers import select_taps
    enc, rng, _ = _randomized_encoder(H36M, 10)
    level = getattr(enc, level_name)
    weights = level.prepare_tap_weights()
    k, channels = level.kernel_size, level.num_nodes * level.filters
    width = 1 + max(max(g) for g in level.groups)
    inputs = rng.normal(size=(1, 6, width)).astype("float32")
    full = np.asarray(level.tap_products(inputs, weights))  # [1, 6, K * C]
    short = np.asarray(level.tap_products(inputs[:, -1:],
                                          level.last_taps_weights(weights, k - 2)))
    np.testing.assert_allclose(short[:, 0], full[:, -1, 2 * channels:], rtol=1e-5, atol=1e-5)
    stacked = np.concatenate([full[:, :-1].reshape(1, -1, channels),
                              short.reshape(1, -1, channels)], axis=1)
    want = np.asarray(level.tap_sum(full, weights, zeros_after=2))
    got = np.asarray(level.tap_sum(stacked, weights, zeros_after=2, last_taps=k - 2))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="reads tap 1 of the last row"):
        select_taps(6, k, 0, 3, last_taps=k - 2)
    with pytest.raises(ValueError, match="last_taps must be 1 to 5"):
        select_taps(6, k, 0, 2, last_taps=0)


@pytest.mark.parametrize("kernel_size", [5, 3])
def test_precomputed_heads_are_those_of_the_slid_windows(kernel_size):
    """precompute_heads batches the heads of the windows that read only observed
    frames (8 after the first for 20 frames and kernel 5: head_reach 12); slides
    that take them give encode_window's feature (fp32, 1e-5), and they are what
    those slides use (a wrong term changes the feature)."""
    enc, rng, dims = _randomized_encoder(H36M, 8, kernel_size)
    frames = rng.normal(size=(2, 30, dims)).astype("float32")
    reach = tap_slide.head_reach(enc)
    assert reach == (12 if kernel_size == 5 else 6)
    assert tap_slide.cached_heads(enc, 20) == 20 - reach
    slider = tap_slide.TapSlider(enc, enc.prepare_tap_weights(), 20)
    slider.start(frames[:, :20])
    slider.precompute_heads(20)
    assert sorted(slider.heads) == list(range(1, 21 - reach))
    for t in range(20, 30):
        got = slider.slide(frames[:, t:t + 1])
        want, _ = enc.encode_window(frames[:, t - 19:t + 1])
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)
    wrong = tap_slide.TapSlider(enc, enc.prepare_tap_weights(), 20)
    wrong.start(frames[:, :20])
    wrong.heads[1] = np.zeros((2, enc.units), "float32")
    want, _ = enc.encode_window(frames[:, 1:21])
    assert not np.allclose(np.asarray(wrong.slide(frames[:, 20:21])), np.asarray(want),
                           atol=1e-3)


def test_too_short_a_window_is_refused_and_the_model_slides_by_outputs():
    enc, _, _ = _randomized_encoder(H36M, 0)
    assert tap_slide.fits(enc, 20) and not tap_slide.fits(enc, 12)
    with pytest.raises(ValueError, match="12-frame window is too short"):
        tap_slide.TapSlider(enc, enc.prepare_tap_weights(), 12)
    model = CHA(**SMALL, short_window=10)
    model.slide_by = "tap_products"
    assert not model.slides_by_taps
    model(np.zeros((1, 50, 54), "float32"))  # the outputs form, no error


@pytest.mark.parametrize("rollout", ["unrolled", "loop"])
def test_model_forecasts_the_same_by_tap_products(rollout):
    """slide_by="tap_products" changes no forecast (fp32, 1e-5); the loop rollout
    keeps the output form (a symbolic loop holds no per-step tensors)."""
    rng = np.random.RandomState(5)
    model = CHA(**SMALL, rollout=rollout)
    x = rng.normal(size=(3, 50, 54)).astype("float32")
    model(x)
    for w in model.weights:
        w.assign(0.1 * rng.normal(size=w.shape).astype("float32"))
    want = np.asarray(model(x, training=False))
    model.slide_by = "tap_products"
    assert model.slides_by_taps == (rollout == "unrolled")
    got = np.asarray(model(x, training=False))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    assert np.abs(want - x[:, -1:]).max() > 0.1


def test_stream_by_tap_products_matches_fresh_forecasts():
    """The streaming step of a model sliding by tap products: its state is the
    slider's, and after 50 frames each step gives the fresh forecast."""
    import tensorflow as tf
    rng = np.random.RandomState(6)
    model = CHA(**SMALL)
    model(np.zeros((1, 50, 54), "float32"))
    for w in model.weights:
        w.assign(0.1 * rng.normal(size=w.shape).astype("float32"))
    model.slide_by = "tap_products"
    names = streaming.state_names(model)
    assert names[-5:] == ("short_taps1", "short_taps2", "short_taps3", "short_h3",
                          "short_heads")
    shapes = streaming.state_shapes(model)
    assert list(shapes) == list(names)
    assert [shapes[n] for n in names[-5:]] == tap_slide.TapSlider.state_shapes(
        model.short_encoder, 20)
    assert shapes["short_heads"] == (8, 8)  # 8 windows' head terms, 8 feature units
    frames = rng.normal(size=(58, 54)).astype("float32")
    state = streaming.initial_state(shapes)
    step = tf.function(lambda f, s: streaming.stream_step(model, f, s))
    for t in range(58):
        prediction, state = step(frames[t:t + 1], state)
        if t in (49, 57):
            want = np.asarray(model(frames[None, t - 49:t + 1], training=False))
            np.testing.assert_allclose(np.asarray(prediction), want, rtol=1e-5, atol=1e-5)


def test_kept_rows_come_back_whole_without_a_slice():
    """A block asked for whole is returned as itself (a slice of all its rows would be
    one more LiteRT op per use); parts are slices, in row order."""
    import tensorflow as tf
    rows = tap_slide._Rows()
    a, b = tf.zeros((1, 1, 3)), tf.ones((1, 2, 3))
    rows.add(4, a)
    rows.add(5, b)
    got = rows.get(4, 7)
    assert got[0] is a and got[1] is b
    part = rows.get(5, 6)
    assert len(part) == 1 and part[0] is not b and tuple(part[0].shape) == (1, 1, 3)
    with pytest.raises(ValueError, match="row 7 is not kept"):
        rows.get(6, 8)


@pytest.mark.parametrize("count", [1, 2, 4, 5, 6, 7, 8, 13, 25])
def test_concat_rows_joins_at_most_four_at_a_time_in_order(count, monkeypatch):
    """XNNPACK takes concatenations of at most four inputs; 5-7 pieces take two
    concatenations, the second copying each of the last three pieces once."""
    from keras import ops
    pieces = [np.full((1, 1, 3), i, "float32") for i in range(count)]
    arities, original = [], ops.concatenate
    monkeypatch.setattr(ops, "concatenate",
                        lambda xs, axis: arities.append(len(xs)) or original(xs, axis=axis))
    got = np.asarray(tap_slide.concat_rows(pieces))
    np.testing.assert_array_equal(got, np.concatenate(pieces, axis=1))
    assert all(2 <= a <= 4 for a in arities)
    if 5 <= count <= 7:
        assert arities == [count - 3, 4]
