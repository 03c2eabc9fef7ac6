"""Parameters and multiply-adds of CHM and CEM under the paper's formulas (section 4.4).

  python -m cha_tf.complexity --dataset=h36m [--json]

Eq. 12/13 (computation of a 2D conv layer / an H level, bias included):
``A = M1 * M2 * Cout * ((K1*K2 + 1) * Cin + (Cin - 1))``, and for an H level
the same with M2 replaced by its nodes, each with its own ``Cin``.
Eq. 17/18 (parameters): ``B = K1 * K2 * Cin * Cout`` per conv / per node.
Eq. 15/19 (fully connected, no bias): ``M1 * M2 * Cout * F`` for CEM and
``M1 * Cout * F`` for CHM, where CHM's ``Cout`` is the width of the flattened
H3 output (2 nodes x 320). The report also counts the parameters of the Keras
layers actually built (biases included) and the multiply-adds of one full CHA
forecast (long encoder once, short encoder and decoder 25 times).
"""

import json

from cha_tf.skeleton import build_hierarchy, get_skeleton

__all__ = ["chm_layers", "cem_layers", "forecast_macs", "forecast_weight_reads", "report",
           "PAPER"]

PAPER = {"cem_mult_adds": 1240e6, "chm_mult_adds": 302e6, "compute_ratio": 4.1,
         "cem_params": 177e6, "chm_params": 11e6, "param_ratio": 15.1}


def _conv_cost(m, cin, cout, k):
    return m * cout * ((k + 1) * cin + (cin - 1))


def chm_layers(skeleton="h36m", used_dims=None, frames=50, filters=(64, 256, 320), units=256,
               kernel=5):
    """Per-layer ``{name, nodes, cin, cout, mult_adds, params}`` of one CHM encoder."""
    sk = get_skeleton(skeleton)
    h = build_hierarchy(sk, used_dims)
    level_cin = [
        [len(g) for g in h.h1_inputs],
        [len(g) * filters[0] for g in h.h2_inputs],
        [len(g) * filters[1] for g in h.h3_inputs],
    ]
    layers = []
    for i, (cins, cout) in enumerate(zip(level_cin, filters)):
        layers.append({
            "name": f"H{i + 1}", "nodes": len(cins), "cin": cins, "cout": cout,
            "mult_adds": sum(_conv_cost(frames, c, cout, kernel) for c in cins),
            "params": sum(kernel * c * cout for c in cins)})
    width = len(h.h3_inputs) * filters[2]
    layers.append({"name": "FC", "nodes": 1, "cin": [frames * width], "cout": units,
                   "mult_adds": frames * width * units, "params": frames * width * units})
    return layers


def cem_layers(num_dims=54, frames=50, filters=(64, 128, 256), kernel=(2, 7), units=256):
    """Per-layer costs of the 2D-conv encoder (stride 1, 'same', as the paper simplifies)."""
    k = kernel[0] * kernel[1]
    layers, cin = [], 1
    for i, cout in enumerate(filters):
        layers.append({"name": f"conv{i + 1}", "nodes": 1, "cin": [cin], "cout": cout,
                       "mult_adds": frames * num_dims * cout * ((k + 1) * cin + (cin - 1)),
                       "params": k * cin * cout})
        cin = cout
    fc = frames * num_dims * cin * units
    layers.append({"name": "FC", "nodes": 1, "cin": [frames * num_dims * cin], "cout": units,
                   "mult_adds": fc, "params": fc})
    return layers


def _keras_params(skeleton):
    from cha_tf.cem_encoder import ConvEncoder2D
    from cha_tf.encoder import HierarchicalEncoder
    sk = get_skeleton(skeleton)
    h = build_hierarchy(sk)
    d = len(sk.used_dims)
    chm = HierarchicalEncoder(h.h1_inputs, h.h2_inputs, h.h3_inputs)
    chm.build((None, 50, d))
    cem = ConvEncoder2D()
    cem.build((None, 50, d))
    return int(chm.count_params()), int(cem.count_params())


def forecast_mult_adds(skeleton="h36m", observed=50, window=20, horizon=25):
    """Multiply-adds of one 25-frame CHA forecast (formula costs, per sample)."""
    long_enc = sum(l["mult_adds"] for l in chm_layers(skeleton, frames=observed))
    short_enc = sum(l["mult_adds"] for l in chm_layers(skeleton, frames=window))
    d = len(get_skeleton(skeleton).used_dims)
    decoder = 2 * 256 * 256 + 256 * d
    return long_enc + horizon * (short_enc + decoder)


def encoder_macs(encoder_type, skeleton, frames, positions=None, filters=(64, 256, 320),
                 units=256):
    """Exact multiply-adds of one encoder over ``frames`` (``positions``: per H level,
    how many output frames are computed; all of them by default). ``filters`` and
    ``units``: the CHM encoder's H level widths and output features."""
    d = len(get_skeleton(skeleton).used_dims)
    if encoder_type == "cem":
        return sum(l["params"] * (frames * d if l["name"] != "FC" else 1)
                   for l in cem_layers(d, frames))
    layers = chm_layers(skeleton, frames=frames, filters=filters, units=units)
    positions = positions or (frames,) * 3
    return (sum(l["params"] * p for l, p in zip(layers[:3], positions)) + layers[3]["params"])


def slide_recompute_spans(kernel=5, levels=3):
    """Per H level, ``(first, last)``: how many of a slid window's first and last
    output positions ``HierarchicalEncoder.slide_window`` recomputes (the zero
    padding of the first frames and the new last frame reach that far)."""
    left = (kernel - 1) // 2
    right = kernel - 1 - left
    spans, a, b = [], 0, 1
    for _ in range(levels):
        a, b = a + left, b + right
        spans.append((a, b))
    return spans


def tap_product_rows(kernel=5, levels=3):
    """Per H level, how many input rows' tap products a slide by tap products
    computes (``cha_tf.tap_slide.TapSlider``): the new frame at H1, then the
    outputs the level below recomputed (1, 5, 9 with kernel 5)."""
    return [1 + level * (kernel - 1) for level in range(levels)]


def slid_positions(frames, kernel=5):
    """Per H level, the output positions a slide by outputs computes in a window of
    ``frames`` (``HierarchicalEncoder.slide_window``'s spans, 2 * max(a, b); all of
    them where the spans cover the window)."""
    return [frames if a + b >= frames else 2 * max(a, b)
            for a, b in slide_recompute_spans(kernel)]


def forecast_macs(skeleton="h36m", encoder_type="chm", observed=50, window=20, horizon=25,
                  kernel=5, reuse_convolutions=False, filters=(64, 256, 320), feature_units=256,
                  decoder_units=256, slide_by="outputs"):
    """Exact multiply-adds of one CHA forecast as the Keras model computes it.

    Unlike the paper's Eq. 12 count (its bias and addition terms), this is the
    multiply-adds of the convolutions, fully connected layers and decoder, the
    basis of a FLOP/s figure (2 FLOPs each). With ``reuse_convolutions`` the
    short encoder's steps after the first compute only the positions
    ``HierarchicalEncoder.slide_window`` recomputes: 2 * max(a, b) per level;
    with ``slide_by="tap_products"`` as well (``CHA.slide_by``, the LiteRT
    graph's) only the tap products of ``tap_product_rows`` rows per level
    (each row's products with the K taps cost what one output position does),
    less the taps of the last row no output reads (``last_row_macs``).
    ``filters``, ``feature_units``, ``decoder_units``: the model's widths (``CHA``'s
    arguments; the paper's by default).
    """
    d = len(get_skeleton(skeleton).used_dims)
    decoder = 2 * feature_units * decoder_units + decoder_units * d
    widths = {"filters": tuple(filters), "units": feature_units}
    long_enc = encoder_macs(encoder_type, skeleton, observed, **widths)
    short_enc = encoder_macs(encoder_type, skeleton, window, **widths)
    if not (reuse_convolutions and encoder_type == "chm"):
        return long_enc + horizon * (short_enc + decoder)
    if slide_by == "tap_products":
        slid = tap_slide_macs(skeleton, window, kernel, filters, feature_units)
    else:
        slid = encoder_macs("chm", skeleton, window, slid_positions(window, kernel), **widths)
    return long_enc + short_enc + (horizon - 1) * slid + horizon * decoder


def head_macs(skeleton="h36m", window=20, kernel=5, filters=(64, 256, 320), feature_units=256):
    """Multiply-adds of one window's head in a slide by tap products (the products of
    the head rows, 0 / 2 / 4 at H1 / H2 / H3 with kernel 5, and the output FC's
    term of the first 6 outputs): what a stream skips for each window whose head
    term it kept (``cha_tf.tap_slide``)."""
    left = (kernel - 1) // 2
    layers = chm_layers(skeleton, frames=window, filters=filters, units=feature_units,
                        kernel=kernel)
    products = sum(level * left * l["params"] for level, l in enumerate(layers[:3]))
    outputs = 3 * left  # the last level's head outputs (a + left)
    channels = layers[2]["nodes"] * layers[2]["cout"]
    return products + outputs * channels * feature_units


def row_groups(rows):
    """How a slide splits the ``rows`` input rows of one tap product: a multiple of 4
    in one product, then one product per row for a remainder of 1 or 2 (3 in one).
    XNNPACK's int8 products compute 4 rows at a time, or a single row by a kernel of
    its own that costs about a quarter of four: 5 rows in one product cost as 8, 9
    as 12 (docs/performance.md#row-groups)."""
    fours, rest = divmod(int(rows), 4)
    groups = [4 * fours] if fours else []
    return groups + ([1] * rest if rest < 3 else [rest])


def last_row_macs(skeleton="h36m", window=20, kernel=5, filters=(64, 256, 320),
                  feature_units=256):
    """Multiply-adds a slide by tap products skips at the window's last row: above
    H1 (where that row is not the one the slide keeps) and where ``row_groups``
    gives it a product of its own, its products with the first ``left`` taps, which
    no output reads (``TapSlider.last_row_weights``): H3's with kernel 5, its heads
    kept or batched (a tail of 1, 3, 5 rows)."""
    left = (kernel - 1) // 2
    right = kernel - 1 - left
    layers = chm_layers(skeleton, frames=window, filters=filters, units=feature_units,
                        kernel=kernel)
    return sum(l["params"] // kernel * left for i, l in enumerate(layers[:3])
               if i and row_groups(1 + i * right)[-1] == 1)


def tap_slide_macs(skeleton="h36m", window=20, kernel=5, filters=(64, 256, 320),
                   feature_units=256):
    """Multiply-adds of one slide by tap products (``TapSlider.slide``, its head
    included): the products of ``tap_product_rows`` rows per level and the output
    FC, less ``last_row_macs``."""
    return (encoder_macs("chm", skeleton, window, tap_product_rows(kernel),
                         filters=tuple(filters), units=feature_units)
            - last_row_macs(skeleton, window, kernel, filters, feature_units))


def stream_macs(skeleton="h36m", observed=50, window=20, horizon=25, kernel=5,
                filters=(64, 256, 320), feature_units=256, decoder_units=256):
    """Multiply-adds of one push of a LiteRT stream (``cha_tf.streaming.stream_step``
    sliding by tap products): the long encoder slid by outputs, 25 slides by tap
    products, the decoder, less the heads of the ``tap_slide.cached_heads``
    windows whose FC terms the state kept."""
    d = len(get_skeleton(skeleton).used_dims)
    widths = {"filters": tuple(filters), "units": feature_units}
    decoder = 2 * feature_units * decoder_units + decoder_units * d
    long_slide = encoder_macs("chm", skeleton, observed, slid_positions(observed, kernel),
                              **widths)
    slid = tap_slide_macs(skeleton, window, kernel, filters, feature_units)
    # tap_slide.cached_heads: a head reads the window's first 3 * (kernel - 1) frames.
    cached = max(0, window - 3 * (kernel - 1))
    heads = head_macs(skeleton, window, kernel, filters, feature_units)
    return long_slide + horizon * (slid + decoder) - cached * heads


def forecast_weight_reads(skeleton="h36m", observed=50, window=20, horizon=25, kernel=5,
                          units=256, decoder_units=256):
    """Weights (kernels and biases) one batch-1 CHA forecast reads from memory.

    The long encoder runs once; every one of the 25 rollout steps applies the
    short encoder and the decoder, so it reads all of their weights again,
    whichever positions it recomputes (7.56 M weights a step for H3.6M: 30 MB
    in float32). At batch 1 these reads, not the multiply-adds, bound the
    latency: bytes / memory bandwidth is a floor no kernel choice removes.
    """
    d = len(get_skeleton(skeleton).used_dims)

    def encoder(frames):
        layers = chm_layers(skeleton, frames=frames, units=units, kernel=kernel)
        biases = sum(l["nodes"] * l["cout"] for l in layers[:3]) + units
        return sum(l["params"] for l in layers) + biases

    decoder = (2 * units + 1) * decoder_units + (decoder_units + 1) * d
    return encoder(observed) + horizon * (encoder(window) + decoder)


def report(skeleton="h36m", with_keras=True):
    d = len(get_skeleton(skeleton).used_dims)
    chm, cem = chm_layers(skeleton), cem_layers(d)
    out = {"dataset": skeleton, "chm_layers": chm, "cem_layers": cem,
           "chm_mult_adds": sum(l["mult_adds"] for l in chm),
           "cem_mult_adds": sum(l["mult_adds"] for l in cem),
           "chm_params": sum(l["params"] for l in chm),
           "cem_params": sum(l["params"] for l in cem),
           "forecast_mult_adds": forecast_mult_adds(skeleton),
           "forecast_macs": {
               "cha": forecast_macs(skeleton),
               "cha_reuse_convolutions": forecast_macs(skeleton, reuse_convolutions=True),
               "cha_tap_products": forecast_macs(skeleton, reuse_convolutions=True,
                                                 slide_by="tap_products"),
               "cem": forecast_macs(skeleton, "cem"),
               "cha_stream_push": stream_macs(skeleton)},
           "forecast_weight_reads": forecast_weight_reads(skeleton),
           "paper": PAPER}
    out["compute_ratio"] = out["cem_mult_adds"] / out["chm_mult_adds"]
    out["param_ratio"] = out["cem_params"] / out["chm_params"]
    if with_keras:
        out["keras_chm_params"], out["keras_cem_params"] = _keras_params(skeleton)
    return out


def format_report(r):
    lines = [f"Complexity of one 50-frame encoder, {r['dataset']} (paper section 4.4)", ""]
    for title, key in (("CHM (this paper)", "chm_layers"), ("CEM (Li et al. 2018)", "cem_layers")):
        lines.append(f"{title}:")
        lines.append(f"  {'layer':<6}{'nodes':>6}{'Cin':>14}{'Cout':>6}{'mult-adds':>16}{'params':>14}")
        for l in r[key]:
            cin = str(l["cin"][0]) if len(set(l["cin"])) == 1 else f"{min(l['cin'])}-{max(l['cin'])}"
            lines.append(f"  {l['name']:<6}{l['nodes']:>6}{cin:>14}{l['cout']:>6}"
                         f"{l['mult_adds']:>16,}{l['params']:>14,}")
    p = r["paper"]
    lines += ["", f"{'':<28}{'ours':>14}{'paper':>14}",
              f"{'CEM mult-adds':<28}{r['cem_mult_adds'] / 1e6:>13.0f}M{p['cem_mult_adds'] / 1e6:>13.0f}M",
              f"{'CHM mult-adds':<28}{r['chm_mult_adds'] / 1e6:>13.0f}M{p['chm_mult_adds'] / 1e6:>13.0f}M",
              f"{'compute ratio CEM/CHM':<28}{r['compute_ratio']:>14.2f}{p['compute_ratio']:>14.1f}",
              f"{'CEM parameters':<28}{r['cem_params'] / 1e6:>13.1f}M{p['cem_params'] / 1e6:>13.0f}M",
              f"{'CHM parameters':<28}{r['chm_params'] / 1e6:>13.2f}M{p['chm_params'] / 1e6:>13.0f}M",
              f"{'parameter ratio CEM/CHM':<28}{r['param_ratio']:>14.2f}{p['param_ratio']:>14.1f}"]
    if "keras_chm_params" in r:
        lines += [f"{'Keras CHM encoder params':<28}{r['keras_chm_params']:>14,}  (biases included)",
                  f"{'Keras CEM encoder params':<28}{r['keras_cem_params']:>14,}  (biases included)"]
    lines.append(f"{'one 25-frame CHA forecast':<28}{r['forecast_mult_adds'] / 1e6:>13.0f}M mult-adds")
    m = r["forecast_macs"]
    lines += ["", "Exact multiply-adds of one 25-frame forecast of the Keras models:",
              f"  CHA {m['cha'] / 1e6:,.0f}M (inference with reused convolutions "
              f"{m['cha_reuse_convolutions'] / 1e6:,.0f}M, sliding by tap products "
              f"{m['cha_tap_products'] / 1e6:,.0f}M); CEM {m['cem'] / 1e6:,.0f}M; "
              f"ratio {m['cem'] / m['cha']:.1f}",
              f"  one push of a LiteRT stream (long encoder slid, 25 slides by tap products, 8 "
              f"heads kept): {m['cha_stream_push'] / 1e6:,.0f}M",
              f"Weights one batch-1 CHA forecast reads (long encoder once, short encoder and "
              f"decoder 25 times): {r['forecast_weight_reads'] / 1e6:,.0f}M "
              f"({4 * r['forecast_weight_reads'] / 1e6:,.0f} MB in float32)"]
    return "\n".join(lines)


def main(argv):
    del argv
    r = report(FLAGS.dataset, with_keras=FLAGS.keras)
    print(json.dumps(r, indent=1) if FLAGS.json else format_report(r))


if __name__ == "__main__":
    from absl import flags
    flags.DEFINE_enum("dataset", "h36m", ["h36m", "cmu"], "Skeleton to analyse.")
    flags.DEFINE_bool("json", False, "Print JSON instead of a table.")
    flags.DEFINE_bool("keras", True, "Also build the Keras encoders and count their parameters.")
    FLAGS = flags.FLAGS
    from cha_tf import cli
    cli.run(main)
