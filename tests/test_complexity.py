"""cha_tf.complexity: formula counts checked against the Keras model's own weights."""

import numpy as np
import pytest

from cha_tf.complexity import forecast_macs, forecast_weight_reads, report
from cha_tf.model import CHA


def _count(weights):
    return sum(int(np.prod(w.shape)) for w in weights)


@pytest.mark.parametrize("skeleton,dims", [("h36m", 54), ("cmu", 70)])
def test_forecast_weight_reads_match_the_keras_model(skeleton, dims):
    model = CHA(skeleton=skeleton)
    model.build((None, 50, dims))
    per_step = (_count(model.short_encoder.weights) + _count(model.decoder_hidden.weights)
                + _count(model.decoder_output.weights))
    expected = _count(model.long_encoder.weights) + model.horizon * per_step
    assert forecast_weight_reads(skeleton) == expected
    # Every weight of the model is read at least once.
    assert forecast_weight_reads(skeleton) > _count(model.weights)


@pytest.mark.parametrize("sizes", [{}, {"filters": (4, 8, 8), "feature_units": 8,
                                        "decoder_units": 6, "horizon": 3}])
def test_forecast_macs_match_the_keras_kernels(sizes):
    model = CHA(**sizes)
    model.build((None, 50, 54))

    def encoder(enc, frames):
        convs = sum(_count(level.kernels) for level in enc.levels) * frames
        return convs + int(np.prod(enc.feature.kernel.shape))

    decoder = (int(np.prod(model.decoder_hidden.kernel.shape))
               + int(np.prod(model.decoder_output.kernel.shape)))
    expected = encoder(model.long_encoder, 50) + model.horizon * (
        encoder(model.short_encoder, 20) + decoder)
    assert forecast_macs("h36m", **sizes) == expected
    reused = forecast_macs("h36m", reuse_convolutions=True, **sizes)
    assert 0.5 * expected < reused < expected
    taps = forecast_macs("h36m", reuse_convolutions=True, slide_by="tap_products", **sizes)
    # Each slide computes 1, 5, 9 rows' tap products where slide_window computes
    # 6, 10, 14 positions: 5 fewer per level, each costing the level's kernels.
    levels = model.short_encoder.levels
    per_position = sum(_count(level.kernels) for level in levels)
    # ... and H3's last row skips the 2 of 5 taps no output reads.
    last_row = _count(levels[2].kernels) * 2 // 5
    assert reused - taps == (model.horizon - 1) * (5 * per_position + last_row)


def _counting_encoder(filters=(4, 8, 8), units=4):
    """A small H3.6M CHM encoder whose levels record the rows each tap_products call
    receives (in the returned list, as ``(level index, rows)``)."""
    from cha_tf.encoder import HierarchicalEncoder
    from cha_tf.skeleton import H36M, build_hierarchy
    h = build_hierarchy(H36M)
    enc = HierarchicalEncoder(h.h1_inputs, h.h2_inputs, h.h3_inputs, filters=filters,
                              units=units)
    enc(np.zeros((1, 20, 54), "float32"))
    seen = []
    def macs(rows, prepared):
        kernels = prepared[0] if isinstance(prepared[0], tuple) else (prepared[0],)
        return rows * sum(_count([k]) for k in kernels)

    for i, level in enumerate(enc.levels):
        original = level.tap_products
        level.tap_products = (lambda rows, w, original=original, i=i: seen.append(
            (i, rows.shape[1], macs(rows.shape[1], w))) or original(rows, w))
    return enc, seen


def _slid_once(filters, units):
    """The counting encoder's slider after its first window, the heads of windows
    1-8 and one slide (to window 1; ``seen`` holds that slide's products only)."""
    from cha_tf import tap_slide
    enc, seen = _counting_encoder(filters, units)
    slider = tap_slide.TapSlider(enc, enc.prepare_tap_weights(), 20)
    slider.start(np.zeros((1, 20, 54), "float32"))
    slider.precompute_heads(20)
    seen.clear()
    slider.slide(np.zeros((1, 1, 54), "float32"))
    return enc, seen, slider


def _rows_per_level(seen):
    return [sum(rows for i, rows, _ in seen if i == level) for level in range(3)]


def test_tap_product_rows_are_those_the_slider_computes():
    """1, 5, 9 rows at H1/H2/H3: the rows TapSlider.slide passes to tap_products,
    in the products ``row_groups`` splits them into (1; 4 + 1; 8 + 1)."""
    from cha_tf.complexity import tap_product_rows
    from cha_tf import tap_slide
    assert tap_product_rows(5) == [1, 5, 9] and tap_product_rows(3, levels=2) == [1, 3]
    enc, seen = _counting_encoder()
    slider = tap_slide.TapSlider(enc, enc.prepare_tap_weights(), 20)
    slider.start(np.zeros((1, 20, 54), "float32"))
    seen.clear()
    slider.slide(np.zeros((1, 1, 54), "float32"))
    assert _rows_per_level(seen) == tap_product_rows(5)
    assert [rows for _, rows, _ in seen] == [1, 4, 1, 8, 1]


@pytest.mark.parametrize("rows,groups", [(1, [1]), (2, [1, 1]), (3, [3]), (4, [4]),
                                         (5, [4, 1]), (6, [4, 1, 1]), (7, [4, 3]),
                                         (9, [8, 1]), (32, [32])])
def test_row_groups_keep_every_row_once_in_groups_of_four_or_single_rows(rows, groups):
    from cha_tf.tap_slide import row_groups
    assert row_groups(rows) == groups and sum(groups) == rows


def test_report_holds_the_weight_reads():
    r = report("h36m", with_keras=False)
    assert r["forecast_weight_reads"] == forecast_weight_reads("h36m")
    assert 7e6 * 25 < r["forecast_weight_reads"] < 8e6 * 26


def test_slide_recompute_spans_match_the_encoder():
    """The spans complexity counts are those slide_window recomputes (5, 9, 13 of 20)."""
    from cha_tf.complexity import slide_recompute_spans
    assert slide_recompute_spans(5) == [(2, 3), (4, 5), (6, 7)]
    assert [a + b for a, b in slide_recompute_spans(5)] == [5, 9, 13]
    assert slide_recompute_spans(3, levels=2) == [(1, 2), (2, 3)]


def test_head_macs_are_what_a_kept_head_term_saves_a_slide():
    """A slide whose head term is known passes 1, 3, 5 rows to tap_products where
    one without passes 1, 5, 9, and skips the FC term of the 6 head outputs:
    head_macs counts those multiply-adds; a stream push skips 8 of them."""
    from cha_tf import tap_slide
    from cha_tf.complexity import forecast_macs, head_macs, stream_macs
    filters, units = (4, 8, 8), 6
    enc, seen, slider = _slid_once(filters, units)  # window 1: its head term is kept
    with_head = _rows_per_level(seen)
    for _ in range(8):
        slider.slide(np.zeros((1, 1, 54), "float32"))
    seen.clear()
    slider.slide(np.zeros((1, 1, 54), "float32"))  # window 10: no kept head
    seen = _rows_per_level(seen)
    assert with_head == [1, 3, 5] and seen == [1, 5, 9]
    per_row = [_count(level.kernels) for level in enc.levels]
    fc_head = 6 * enc.h3.num_nodes * enc.h3.filters * units
    saved = sum((b - a) * c for a, b, c in zip(with_head, seen, per_row)) + fc_head
    assert head_macs("h36m", filters=filters, feature_units=units) == saved
    assert tap_slide.cached_heads(enc, 20) == 8
    assert tap_slide.head_reach(enc) == 3 * (5 - 1)  # the count stream_macs uses
    # A push: less than a fresh forecast by tap products, by more than the 8 heads.
    sizes = dict(filters=filters, feature_units=units, decoder_units=6)
    fresh = forecast_macs("h36m", reuse_convolutions=True, slide_by="tap_products", **sizes)
    assert stream_macs("h36m", **sizes) < fresh - 8 * saved


def test_last_row_macs_are_the_taps_a_slide_skips():
    """A slide's tap products (H1 1 row; H2 3; H3 4 + 1, its head kept): H3's last
    row takes 3 of 5 taps; what that skips is last_row_macs."""
    from cha_tf.complexity import last_row_macs
    filters, units = (4, 8, 8), 6
    enc, seen, _ = _slid_once(filters, units)
    full = [_count([k]) for level in enc.levels
            for k in [np.asarray(level.prepare_tap_weights()[0])]]  # batched: no zeros
    assert [(i, rows) for i, rows, _ in seen] == [(0, 1), (1, 3), (2, 4), (2, 1)]
    skipped = sum(rows * full[i] - m for i, rows, m in seen)
    # H2's 3 rows are one product of all taps (no single last row): only H3 skips.
    assert skipped == _count(enc.levels[2].kernels) * 2 // 5 > 0
    assert last_row_macs("h36m", filters=filters, feature_units=units) == skipped
