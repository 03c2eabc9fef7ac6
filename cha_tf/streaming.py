"""One forecast per incoming frame: the sliding-window step behind ``cha_tf.Forecaster``.

When a stream moves on by one frame, the 50-frame seed drops its first frame
and gains the new one. The long encoder's H1 / H2 / H3 outputs and those of the
short encoder's first window (the seed's last 20 frames) then change only near
the window's ends (``HierarchicalEncoder.slide_window``), so a step keeps them
as its state and recomputes only those positions; the 25-step rollout (Eq. 4/5)
then runs as in ``CHA.call``. The forecast equals a fresh call on the last 50
frames up to float rounding.

Where the model slides by tap products (``CHA.slides_by_taps``: the LiteRT
export's) the short encoder's state is, in place of its three level outputs,
the tap products of each level's stable input rows, the last level's stable
outputs, and the output FC's terms of the heads of the next 8 windows, which
read only observed frames (``cha_tf.tap_slide.TapSlider``); a push then
computes the heads of 17 of its 25 windows (one of them new among the
observed-only ones) where a fresh forecast computes 25.

The state starts as zeros. Every kept output was computed when the frames of its
receptive field were already the ones in the window, so after ``observed_frames``
steps no trace of the zeros is left and the forecasts are exact; the forecasts
before that are to be discarded (``Forecaster`` does).
"""

import numpy as np
from keras import ops

from cha_tf import tap_slide

__all__ = ["state_names", "state_shapes", "initial_state", "stream_step"]

# The short encoder's state: its level outputs, or (sliding by tap products)
# TapSlider.state(): the stable rows' tap products per level, the stable outputs
# and the head terms of the windows after the first whose heads read observed frames.
SHORT_OUTPUTS = ("short_h1", "short_h2", "short_h3")
SHORT_TAPS = ("short_taps1", "short_taps2", "short_taps3", "short_h3", "short_heads")


def _check_streamable(model):
    if model.encoder_type != "chm":
        raise ValueError("streaming forecasts slide the CHM encoders' outputs; this model's "
                         f"encoder_type is {model.encoder_type!r}")


def state_names(model):
    """The names of a stream's state, in the order of the ``stream_step`` signatures."""
    _check_streamable(model)
    short = SHORT_TAPS if model.slides_by_taps else SHORT_OUTPUTS
    return ("history", "long_h1", "long_h2", "long_h3") + short


def state_shapes(model):
    """``{name: shape without the batch}`` of a stream's state, in ``state_names``
    order: the normalised seed ``[n, d]``, each encoder level's outputs
    ``[frames, channels]`` or, by tap products, the short encoder's
    ``TapSlider.state_shapes``."""
    _check_streamable(model)
    shapes = {"history": (model.observed_frames, model.num_dims)}
    for prefix, encoder, frames in (("long", model.long_encoder, model.observed_frames),
                                    ("short", model.short_encoder, model.short_window)):
        if prefix == "short" and model.slides_by_taps:
            shapes.update(zip(SHORT_TAPS, tap_slide.TapSlider.state_shapes(encoder, frames)))
            continue
        for i, level in enumerate(encoder.levels, start=1):
            shapes[f"{prefix}_h{i}"] = (frames, level.num_nodes * level.filters)
    return shapes


def initial_state(shapes, batch=1):
    """Zeros of ``state_shapes``' shapes (float32), one stream per batch row."""
    return {name: np.zeros((batch,) + tuple(shape), np.float32) for name, shape in shapes.items()}


def stream_step(model, frame, state):
    """One frame on: ``frame`` ``[batch, d]`` normalised used dims, ``state`` a dict of
    ``state_names(model)``. Returns ``(prediction [batch, horizon, d], next_state)``,
    the forecast following the new seed (the last ``observed_frames`` frames)."""
    _check_streamable(model)
    dtype = "float32"
    frame = ops.reshape(ops.cast(frame, dtype), (-1, 1, frame.shape[-1]))
    history = ops.concatenate([state["history"][:, 1:], frame], axis=1)
    long_levels = tuple(state[f"long_h{i}"] for i in (1, 2, 3))
    long_feature, long_levels = model.long_encoder.slide_window(
        long_levels, history, model.long_encoder.prepare_weights())
    c = model.short_window
    window = history[:, -c:, :]
    weights = model.rollout_weights()
    encoder = model.short_encoder
    if model.slides_by_taps:
        slider = tap_slide.TapSlider(encoder, weights, c)
        slider.resume([state[n] for n in SHORT_TAPS])
        first_window = (slider.slide(window[:, -1:]), slider)
        slider.precompute_heads(c)  # the head of window c - head_reach is new
        short = dict(zip(SHORT_TAPS, slider.state()))
    else:
        first_window = encoder.slide_window(tuple(state[n] for n in SHORT_OUTPUTS), window,
                                            weights)
        short = dict(zip(SHORT_OUTPUTS, first_window[1]))
    buffer = ops.pad(window, [[0, 0], [0, model.horizon], [0, 0]])
    rollout = model._rollout_sliding(buffer, long_feature, weights, first_window)
    next_state = {"history": history}
    next_state.update({f"long_h{i}": x for i, x in enumerate(long_levels, start=1)})
    next_state.update(short)
    return rollout, {k: ops.cast(v, dtype) for k, v in next_state.items()}
