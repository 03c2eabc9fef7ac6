"""Two or more LiteRT files timed against each other in one process, alternating.

  python benchmarks/litert_ab.py --files=OLD/1/forecast_int8.tflite,NEW/1/forecast_int8.tflite \\
      [--rounds=30] [--calls=5] [--threads=2] [--output_json=PATH]

A same-minutes comparison for a change to the LiteRT graph: this machine's speed
drifts by a third between hours (docs/performance.md), more than most changes
gain, so ``benchmarks/latency.py`` runs of two exports made at different times do
not compare them. Each round times ``--calls`` calls of every file in turn
(``forecast_*`` files on a seed, ``stream_*`` files on pushed frames, their state
carried on), after 10 untimed calls each; printed and written: each file's median
and p99, and each file's median over the first's.
"""

import json
import os
import sys
import time

from absl import app, flags

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from cha_tf import cli  # noqa: E402,F401  (hides TensorFlow's start-up lines)

_FILES = flags.DEFINE_list("files", None, "The .tflite files (of cha_tf exports) to compare.")
_ROUNDS = flags.DEFINE_integer("rounds", 30, "Rounds; each times every file in turn.")
_CALLS = flags.DEFINE_integer("calls", 5, "Timed calls per file and round.")
_THREADS = flags.DEFINE_integer("threads", 0, "Interpreter threads (0: the machine's cores).")
_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the figures here.")


def _caller(model, rng):
    """A no-argument call of ``model`` (a ``cha_tf.litert.LiteRTModel``)."""
    import numpy as np
    d = model.num_raw_dims
    if model.kind == "forecast":
        seed = rng.normal(scale=0.3, size=(1, model.observed_frames, d)).astype(np.float32)
        return lambda: model.forecast(seed)
    from cha_tf import streaming
    shapes = {n: tuple(s) for n, s in model.metadata["stream_state"].items()}
    held = {"state": streaming.initial_state(shapes)}
    frame = rng.normal(scale=0.3, size=(1, d)).astype(np.float32)

    def push():
        _, held["state"] = model.stream_step(frame, held["state"])
    return push


def main(argv):
    import numpy as np

    from cha_tf.hardware import cpu_record
    from cha_tf.litert import LiteRTModel
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if not _FILES.value or len(_FILES.value) < 2:
        raise app.UsageError("--files needs two or more .tflite files")
    rng = np.random.default_rng(0)
    models = [LiteRTModel(path, _THREADS.value or None) for path in _FILES.value]
    calls = [_caller(m, rng) for m in models]
    for call in calls:
        for _ in range(10):
            call()
    seconds = [[] for _ in calls]
    for _ in range(_ROUNDS.value):
        for call, times in zip(calls, seconds):
            for _ in range(_CALLS.value):
                t = time.perf_counter()
                call()
                times.append(time.perf_counter() - t)
    results = []
    for path, times in zip(_FILES.value, seconds):
        ms = 1e3 * np.asarray(times)
        results.append({"file": path, "median_ms": float(np.median(ms)),
                        "p99_ms": float(np.percentile(ms, 99)), "count": int(ms.size)})
    first = results[0]["median_ms"]
    for r in results:
        r["median_over_first"] = r["median_ms"] / first
        print(f"{r['file']}: median {r['median_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ms "
              f"({r['median_over_first']:.3f}x the first)")
    if _OUTPUT_JSON.value:
        out = {"machine": cpu_record(), "threads": models[0].num_threads,
               "rounds": _ROUNDS.value, "calls": _CALLS.value, "results": results,
               "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        with open(_OUTPUT_JSON.value, "w") as f:
            json.dump(out, f, indent=1)
        print(f"wrote {_OUTPUT_JSON.value}")


if __name__ == "__main__":
    app.run(main)
