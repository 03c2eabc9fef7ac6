"""Forecast a user's own clip: the last 2 s observed, the next 1 s predicted.

  python -m cha_tf.predict --model_dir=pretrained/h36m --input=walking.bvh --output=forecast.bvh
  python -m cha_tf.predict --model_dir=pretrained/cmu --input=clip.txt --input_fps=120 \\
      --output=forecast.npz --gif=forecast.gif

From Python, ``cha_tf.predict(model, clip)`` returns a ``Forecast``. The model
observes 50 frames at 25 Hz (paper section 4.1) ending at ``last_frame`` of the
clip (default its last), resampled as ``data_utils.clips.resample`` says, and
forecasts the next 25 (1 s). Formats by extension: ``data_utils.clips``.
"""

import dataclasses
import os
import sys
import types

import numpy as np

if __name__ == "__main__":  # hide TensorFlow's start-up lines before anything imports it
    from cha_tf import cli

from data_utils import clips  # noqa: E402
from data_utils.io import DataError  # noqa: E402
from data_utils.skeletons import get_skeleton  # noqa: E402

__all__ = ["Forecast", "predict", "observed_window", "load_model"]

OBSERVED = 50
HORIZON = 25


@dataclasses.dataclass
class Forecast:
    """``observed`` ``[50, D]`` and ``forecast`` ``[25, D]`` raw expmap frames at 25 Hz;
    ``future``: the clip's own frames after the observed ones (up to 25; empty when
    the clip ends there), for comparison; ``skeleton``; ``notes`` on the input."""
    observed: np.ndarray
    forecast: np.ndarray
    future: np.ndarray
    skeleton: object
    notes: list
    fps: float = clips.MODEL_FPS

    @property
    def frames(self):
        """The observed frames followed by the forecast, ``[75, D]``."""
        return np.concatenate([self.observed, self.forecast], axis=0)


def observed_window(clip, last_frame=None):
    """``(observed [50, D], future [<=25, D])`` at 25 Hz: the 2 s of ``clip`` (a
    ``data_utils.clips.Clip``) ending at its frame ``last_frame`` and what follows."""
    n = len(clip.frames)
    last = n - 1 if last_frame is None else int(last_frame)
    if not 0 <= last < n:
        raise DataError(f"last frame {last_frame} is outside the clip's frames 0..{n - 1}")
    kept = int(np.floor(last / clip.fps * clips.MODEL_FPS + 1e-9)) + 1
    if kept < OBSERVED:
        need = int(np.ceil((OBSERVED - 1) * clip.fps / clips.MODEL_FPS)) + 1
        raise DataError(f"{last + 1} frames at {clip.fps:g} Hz ({(last + 1) / clip.fps:.2f} s) up to "
                        f"the last frame used; the model observes 2 s: {OBSERVED} frames at 25 Hz, "
                        f"at least {need} at {clip.fps:g} Hz")
    frames = clips.resample(clip.frames, clip.fps, start=kept - OBSERVED, stop=kept + HORIZON)
    return frames[:OBSERVED], frames[OBSERVED:]


def load_model(model_dir, checkpoint=None):
    """``(model, NormStats, dataset)`` of a run directory or pretrained folder; every
    ``--checkpoint`` value of ``eval.py`` (several steps: their mean)."""
    import data_utils
    from cha_tf import loading
    model, stats, config, _ = loading.load_checkpoints(model_dir, checkpoint)
    return model, data_utils.NormStats.from_dict(stats), config["flags"]["dataset"]


def predict(model, clip, input_fps=None, checkpoint=None, last_frame=None):
    """Forecast 1 s after ``clip``.

    Args:
      model: a run directory or pretrained folder, or a ``(CHA, NormStats)`` pair.
      clip: a file path (``data_utils.clips`` formats), a ``Clip``, or raw frames
        ``[T, D]`` (then ``input_fps`` is their rate, default 25).
      input_fps: the clip's frame rate, overriding the file's.
      checkpoint: with a run directory, the ``--checkpoint`` of ``eval.py``.
      last_frame: the clip's frame (at its own rate) the observation ends with.

    Returns:
      a ``Forecast``.
    """
    from cha_tf.predictors import keras_predictor
    if isinstance(model, (str, os.PathLike)):
        keras_model, stats, dataset = load_model(str(model), checkpoint)
        skeleton = get_skeleton(dataset)
    else:
        keras_model, stats = model
        skeleton = get_skeleton(stats.dataset)
    if isinstance(clip, (str, os.PathLike)):
        clip = clips.read_clip(str(clip), fps=input_fps)
    elif not isinstance(clip, clips.Clip):
        frames = np.asarray(clip, np.float64)
        if frames.ndim != 2:
            raise DataError(f"frames of shape {frames.shape}; expected [frames, {skeleton.num_dims}]")
        if not np.isfinite(frames).all():
            raise DataError(f"frame {int(np.argwhere(~np.isfinite(frames))[0, 0])} holds NaN or "
                            "infinite values")
        clip = clips.Clip(frames, float(input_fps or clips.MODEL_FPS),
                          clips.skeleton_of_width(frames.shape[1], "frames"))
    if clip.skeleton.num_dims != skeleton.num_dims:
        raise DataError(f"the clip holds {clip.skeleton.name} frames ({clip.skeleton.num_dims} "
                        f"values); the model forecasts {skeleton.name} ({skeleton.num_dims})")
    observed, future = observed_window(clip, last_frame)
    normalized = keras_predictor(keras_model)(stats.normalize(observed[None]))
    forecast = stats.unnormalize(normalized[0])
    return Forecast(observed=observed, forecast=forecast, future=future, skeleton=skeleton,
                    notes=list(clip.notes))


class _CallableModule(types.ModuleType):
    """``cha_tf.predict(...)`` calls ``predict`` even once this module is imported
    (which makes ``cha_tf.predict`` the module)."""

    def __call__(self, *args, **kwargs):
        return predict(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule


def main(argv):
    from absl import app, flags
    FLAGS = flags.FLAGS
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    missing = [f"--{n}" for n in ("model_dir", "input") if not FLAGS[n].value]
    if missing:
        raise app.UsageError(f"{' and '.join(missing)} required")
    if not (FLAGS.output or FLAGS.gif or FLAGS.png):
        raise app.UsageError("give --output, --gif or --png (where the forecast goes)")
    if FLAGS.input_fps is not None and not FLAGS.input_fps > 0:
        raise app.UsageError(f"--input_fps={FLAGS.input_fps} must be > 0")
    if FLAGS.output:
        clips.check_format(FLAGS.output)
    from cha_tf.runtime import set_threads
    set_threads(workload="inference")
    from cha_tf.config import flag_error
    with flag_error("model_dir", FLAGS.model_dir):
        model = load_model(FLAGS.model_dir, FLAGS.checkpoint)
    result = predict(model[:2], FLAGS.input, FLAGS.input_fps, last_frame=FLAGS.last_frame)
    for note in result.notes:
        print(f"note: {FLAGS.input}: {note}", file=sys.stderr)
    if FLAGS.output:
        clips.write_clip(FLAGS.output, result.frames, result.skeleton, result.fps,
                         observed=OBSERVED, order=FLAGS.order)
        print(f"wrote {FLAGS.output}: {OBSERVED} observed + {HORIZON} forecast "
              f"{result.skeleton.name} frames at 25 Hz")
    title = f"{os.path.basename(FLAGS.input)}: 1 s forecast"
    from data_utils import plots
    if FLAGS.gif:
        plots.plot_gif(FLAGS.gif, result.observed, result.future, result.forecast,
                       result.skeleton, title)
        print(f"wrote {FLAGS.gif}")
    if FLAGS.png:
        plots.plot_strip(FLAGS.png, result.observed, result.future, result.forecast,
                         result.skeleton, title)
        print(f"wrote {FLAGS.png}")
    return 0


if __name__ == "__main__":
    from absl import flags
    from cha_tf.checkpoint_spec import define_checkpoint_flag
    from data_utils.bvh import DEFAULT_ORDER
    from data_utils.rotations import EULER_ORDERS
    flags.DEFINE_string("model_dir", None, "A train.py run directory or a pretrained folder "
                        "(e.g. pretrained/h36m).")
    flags.DEFINE_string("input", None, "The clip: .txt/.csv (the datasets' rows, 99 or 117 "
                        "values a line), .bvh (the model's skeleton) or .npz; "
                        "ARCHIVE.zip:MEMBER reads a dataset file inside its archive.")
    flags.DEFINE_float("input_fps", None, "Frame rate of --input (default: a BVH's Frame Time, "
                       "50 Hz for text files as the datasets', an .npz's fps); 50 or 100 keep "
                       "every 2nd or 4th frame, other rates are interpolated.")
    flags.DEFINE_integer("last_frame", None, "The frame of --input (0-based, at its own rate) the "
                         "2 s observation ends with (default: its last); the recorded frames "
                         "after it are drawn beside the forecast.")
    flags.DEFINE_string("output", None, "Write the 50 observed and 25 forecast frames (25 Hz) "
                        "here: .bvh, .txt/.csv or .npz.")
    flags.DEFINE_enum("order", DEFAULT_ORDER, list(EULER_ORDERS),
                      "Rotation channel order of a .bvh --output.")
    flags.DEFINE_string("gif", None, "Write an animated skeleton GIF of the forecast here.")
    flags.DEFINE_string("png", None, "Write a skeleton strip of the forecast here.")
    define_checkpoint_flag("With a run directory: the step (default latest), best_validation, or "
                           "steps and A-B ranges whose weights are averaged, as eval.py.")
    cli.run(main)
