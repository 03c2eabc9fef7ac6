"""One forecast per incoming frame: the sliding-window step behind ``cha_tf.Forecaster``.

When a stream moves on by one frame, the 50-frame seed drops its first frame
and gains the new one. The long encoder's H1 / H2 / H3 outputs and those of the
short encoder's first window (the seed's last 20 frames) then change only near
the window's ends (``HierarchicalEncoder.slide_window``), so a step keeps them
as its state and recomputes only those positions; the 25-step rollout (Eq. 4/5)
then runs as in ``CHA.call``. The forecast equals a fresh call on the last 50
frames up to float rounding.

The state starts as zeros. Every kept output was computed when the frames of its
receptive field were already the ones in the window, so after ``observed_frames``
steps no trace of the zeros is left and the forecasts are exact; the forecasts
before that are to be discarded (``Forecaster`` does).
"""

import numpy as np
from keras import ops

__all__ = ["STATE_NAMES", "state_shapes", "initial_state", "stream_step"]

STATE_NAMES = ("history", "long_h1", "long_h2", "long_h3", "short_h1", "short_h2", "short_h3")


def _check_streamable(model):
    if model.encoder_type != "chm":
        raise ValueError("streaming forecasts slide the CHM encoders' outputs; this model's "
                         f"encoder_type is {model.encoder_type!r}")


def state_shapes(model):
    """``{name: shape without the batch}`` of a stream's state, in ``STATE_NAMES`` order:
    the normalised seed ``[n, d]`` and each encoder level's outputs ``[frames, channels]``."""
    _check_streamable(model)
    shapes = {"history": (model.observed_frames, model.num_dims)}
    for prefix, encoder, frames in (("long", model.long_encoder, model.observed_frames),
                                    ("short", model.short_encoder, model.short_window)):
        for i, level in enumerate(encoder.levels, start=1):
            shapes[f"{prefix}_h{i}"] = (frames, level.num_nodes * level.filters)
    return shapes


def initial_state(shapes, batch=1):
    """Zeros of ``state_shapes``' shapes (float32), one stream per batch row."""
    return {name: np.zeros((batch,) + tuple(shape), np.float32) for name, shape in shapes.items()}


def stream_step(model, frame, state):
    """One frame on: ``frame`` ``[batch, d]`` normalised used dims, ``state`` a dict of
    ``STATE_NAMES``. Returns ``(prediction [batch, horizon, d], next_state)``, the
    forecast following the new seed (the last ``observed_frames`` frames)."""
    _check_streamable(model)
    dtype = "float32"
    history = ops.concatenate([state["history"][:, 1:], ops.cast(frame, dtype)[:, None, :]],
                              axis=1)
    long_levels = tuple(state[f"long_h{i}"] for i in (1, 2, 3))
    long_feature, long_levels = model.long_encoder.slide_window(
        long_levels, history, model.long_encoder.prepare_weights())
    c = model.short_window
    window = history[:, -c:, :]
    weights = model.short_encoder.prepare_weights()
    short_levels = tuple(state[f"short_h{i}"] for i in (1, 2, 3))
    first_window = model.short_encoder.slide_window(short_levels, window, weights)
    buffer = ops.pad(window, [[0, 0], [0, model.horizon], [0, 0]])
    rollout = model._rollout_sliding(buffer, long_feature, weights, first_window)
    next_state = {"history": history}
    for prefix, levels in (("long", long_levels), ("short", first_window[1])):
        for i, x in enumerate(levels, start=1):
            next_state[f"{prefix}_h{i}"] = ops.cast(x, dtype)
    return rollout[:, c:, :], next_state
