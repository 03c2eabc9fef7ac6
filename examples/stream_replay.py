"""Replay a recording through ``cha_tf.Forecaster`` as a live feed, timing each forecast.

  python examples/stream_replay.py --model=EXPORT/1 --variant=int8 \\
      --input=h3.6m.zip:h3.6m/dataset/S5/walking_1.txt

The recording's 50 Hz frames arrive in real time (``--no_realtime``: as fast as
the forecasts allow); the Forecaster keeps every other one (25 Hz) and, once 50
have filled it, forecasts the next second on each. Printed: the latency of the
forecasts (median, p99, max) and how many missed the 40 ms a frame has at 25 Hz.
``--model`` takes what ``Forecaster.load`` takes: a LiteRT export folder or
``.tflite`` file, a SavedModel version folder, or a run / pretrained folder.
"""

import json
import os
import sys
import time

from absl import app, flags

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from cha_tf import cli  # noqa: E402,F401  (hides TensorFlow's start-up lines)

_MODEL = flags.DEFINE_string("model", None, "LiteRT export, SavedModel or run folder.")
_VARIANT = flags.DEFINE_enum("variant", "int8", ["fp32", "float16", "int8"],
                             "LiteRT weights, for a LiteRT export folder.")
_INPUT = flags.DEFINE_string("input", None, "A recording: .txt / .csv / .bvh / .npz, or "
                             "ARCHIVE.zip:MEMBER (data_utils.clips).")
_INPUT_FPS = flags.DEFINE_integer("input_fps", None, "The recording's rate (default: the "
                                  "file's: 50 Hz for the datasets' text files). 25 or 50.")
_MAX_FRAMES = flags.DEFINE_integer("max_frames", None, "Replay at most this many frames.")
_REALTIME = flags.DEFINE_bool("realtime", True, "Pace the frames at the recording's rate.")
_THREADS = flags.DEFINE_integer("threads", None, "LiteRT threads (default: all cores).")
_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the latencies here.")


def replay(forecaster, frames, fps, realtime=True):
    """Push ``frames`` at ``fps``; the latency (s) of each push that forecast."""
    latencies, start = [], time.perf_counter()
    for i, frame in enumerate(frames):
        if realtime:
            delay = start + i / fps - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        t = time.perf_counter()
        forecast = forecaster.push(frame)
        if forecast is not None:
            latencies.append(time.perf_counter() - t)
    return latencies


def main(argv):
    import numpy as np

    import cha_tf
    from cha_tf.forecaster import DEADLINE_MS
    from data_utils import clips
    from data_utils.io import DataError
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if not _MODEL.value or not _INPUT.value:
        raise app.UsageError("--model and --input are required")
    try:
        clip = clips.read_clip(_INPUT.value, fps=_INPUT_FPS.value)
    except DataError as e:
        raise app.UsageError(f"--input: {e}") from None
    if clip.fps not in (25, 50):
        raise app.UsageError(f"--input is at {clip.fps:g} Hz; the Forecaster takes 25 or 50 Hz "
                             "(resample it first: python -m data_utils.convert)")
    try:
        forecaster = cha_tf.Forecaster.load(_MODEL.value, variant=_VARIANT.value,
                                            input_fps=int(clip.fps), num_threads=_THREADS.value)
    except (FileNotFoundError, ValueError, ImportError) as e:
        raise app.UsageError(f"--model={_MODEL.value}: {e}") from None
    frames = clip.frames[:_MAX_FRAMES.value].astype(np.float32)
    print(f"replaying {len(frames)} frames at {clip.fps:g} Hz through "
          f"{type(forecaster.backend).__name__} ({_MODEL.value})", flush=True)
    ms = 1e3 * np.asarray(replay(forecaster, frames, clip.fps, _REALTIME.value))
    if not ms.size:
        raise app.UsageError(f"--input: {len(frames)} frames at {clip.fps:g} Hz give no "
                             "forecast (50 frames at 25 Hz are needed first)")
    missed = int((ms > DEADLINE_MS).sum())
    summary = {"forecasts": int(ms.size), "median_ms": float(np.median(ms)),
               "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
               "missed_deadline": missed, "deadline_ms": DEADLINE_MS}
    print(f"{ms.size} forecasts: median {summary['median_ms']:.1f} ms, p99 "
          f"{summary['p99_ms']:.1f} ms, max {summary['max_ms']:.1f} ms; {missed} missed the "
          f"{DEADLINE_MS:.0f} ms deadline")
    if _OUTPUT_JSON.value:
        with open(_OUTPUT_JSON.value, "w") as f:
            json.dump(dict(summary, model=_MODEL.value, input=_INPUT.value), f, indent=1)
    return 0


if __name__ == "__main__":
    app.run(main)
