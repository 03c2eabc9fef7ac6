"""Forecast latency on this machine: every graph a user can deploy, one process each.

  python benchmarks/latency.py --model_dir=pretrained/h36m --output_json=latency.json
      [--export_dir=DIR] [--runs=100] [--batch64_runs=3] [--stream_frames=200]
      [--threads=N] [--graphs=keras,saved_model,...]

Times, for one model (a run or pretrained folder): batch-1 forecasts of 25 frames
(median, p99) and batch-64 throughput through the Keras model (its
``tf.function``), the SavedModel (with and without XLA) and the LiteRT files
(fp32, float16 weights, int8 weights; a batch runs as batch-1 calls), and the
streaming ``cha_tf.Forecaster`` per pushed frame over Keras, the SavedModel and
LiteRT fp32 / int8. Each graph is built, timed and released in a child process
of its own, so one graph's memory never adds to the next; the JSON records each
child's peak resident memory and the benchmark's own, the thread count, the
file sizes and the CPU (model; bf16 and int8 vector units). The exports are
written once to ``--export_dir`` (default: a temporary folder) and reused
there by a later run. Compare figures of one run only: the machine is shared.
"""

import json
import os
import resource
import subprocess
import sys
import tempfile
import time

from absl import app, flags

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from cha_tf import cli  # noqa: E402,F401  (hides TensorFlow's start-up lines)

GRAPHS = ("keras", "saved_model", "saved_model_xla", "litert_fp32", "litert_float16",
          "litert_int8", "stream_keras", "stream_saved_model", "stream_litert_fp32",
          "stream_litert_int8")
# cha_tf.forecaster.DEADLINE_MS, not imported: it loads Keras, and this parent
# process stays small (each graph is timed in a child of its own).
DEADLINE_MS = 40.0

_MODEL_DIR = flags.DEFINE_string("model_dir", "pretrained/h36m", "Run or pretrained folder.")
_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the figures here.")
_EXPORT_DIR = flags.DEFINE_string("export_dir", None, "Where the SavedModel and LiteRT "
                                  "exports are written, or found from an earlier run.")
_RUNS = flags.DEFINE_integer("runs", 100, "Timed batch-1 forecasts per graph.")
_BATCH64_RUNS = flags.DEFINE_integer("batch64_runs", 3, "Timed batch-64 forecasts per graph.")
_STREAM_FRAMES = flags.DEFINE_integer("stream_frames", 200, "Timed pushes per streaming "
                                      "graph (after the 50 that fill the state).")
_THREADS = flags.DEFINE_integer("threads", 0, "Threads per graph (0: the machine's cores).")
_GRAPHS = flags.DEFINE_list("graphs", list(GRAPHS), f"Subset of {', '.join(GRAPHS)}.")
_CHILD = flags.DEFINE_string("child", None, "(internal) time this one graph and print JSON.")
_CHILD_PATHS = flags.DEFINE_string("child_paths", None, "(internal) the exports, as JSON.")


def needed_exports(graphs):
    """The exports ``graphs`` time: of saved_model, saved_model_xla, litert."""
    needed = set()
    for g in graphs:
        if g in ("saved_model", "saved_model_xla", "stream_saved_model"):
            needed.add(g.replace("stream_", ""))
        elif "litert" in g:
            needed.add("litert")
    return needed


def exports(model_dir, export_dir, needed):
    """Paths of the SavedModel (plain, XLA) and LiteRT exports, those in ``needed``
    written where missing."""
    paths = {"saved_model": os.path.join(export_dir, "saved_model", "1"),
             "saved_model_xla": os.path.join(export_dir, "saved_model_xla", "1"),
             "litert": os.path.join(export_dir, "litert", "1")}
    extra = {"saved_model": [], "saved_model_xla": ["--jit_compile"],
             "litert": ["--format=litert"]}
    for name, path in paths.items():
        if name not in needed or os.path.isdir(path):
            continue
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "cha_tf.export", f"--model_dir={model_dir}",
                        f"--export_dir={os.path.dirname(path)}", "--version=1"] + extra[name],
                       cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        print(f"exported {path} in {time.perf_counter() - t:.0f} s", flush=True)
    return paths


def _percentiles(seconds):
    import numpy as np
    ms = 1e3 * np.asarray(seconds)
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()), "count": int(ms.size)}


def _timed_each(fn, args):
    """Seconds of ``fn(arg)`` for each of ``args``."""
    times = []
    for arg in args:
        t = time.perf_counter()
        fn(arg)
        times.append(time.perf_counter() - t)
    return times


def _timed(fn, runs):
    return _timed_each(lambda _: fn(), range(runs))


def _feed(stats, frames, seed=0):
    """Raw frames near the training distribution (a smooth random walk)."""
    import numpy as np
    mean, std = np.float32(stats["mean"]), np.float32(stats["std"])
    walk = np.cumsum(np.random.RandomState(seed).normal(size=(frames, len(mean))), axis=0)
    return (mean + std * np.sin(walk / 10)).astype(np.float32)


def _forecast_fn(graph, model_dir, paths, threads):
    """``(forecast(raw [B, 50, D]) -> raw, stats)`` of a batch graph."""
    if graph.startswith("litert_"):
        from cha_tf.litert import LiteRTModel
        model = LiteRTModel(os.path.join(paths["litert"], f"forecast_{graph[7:]}.tflite"),
                            threads)
        return model.forecast, model.metadata["stats"]
    import tensorflow as tf
    if graph == "keras":
        from cha_tf import loading
        from cha_tf.serving import ServingModule
        model, stats, config, _ = loading.load_checkpoints(model_dir)
        module = ServingModule(model, stats, config["flags"]["dataset"], None)
        fn = tf.function(module.forecast_raw)
        return lambda raw: fn(tf.constant(raw)).numpy(), stats
    from cha_tf.export import read_metadata
    serve = tf.saved_model.load(paths[graph]).signatures["serving_default"]
    return (lambda raw: serve(seed=tf.constant(raw))["prediction"].numpy(),
            read_metadata(paths[graph])["stats"])


def _stream_forecaster(graph, model_dir, paths, threads):
    import cha_tf
    path = {"stream_keras": model_dir, "stream_saved_model": paths.get("saved_model")}.get(
        graph, paths.get("litert"))
    variant = graph.rsplit("_", 1)[1] if graph.startswith("stream_litert") else "int8"
    return cha_tf.Forecaster.load(path, variant=variant, num_threads=threads)


def time_graph(graph, model_dir, paths, runs, batch64_runs, stream_frames, threads):
    """The figures of one graph (run in a child process of its own)."""
    import numpy as np
    if not graph.startswith("litert"):
        import tensorflow as tf
        tf.config.threading.set_intra_op_parallelism_threads(threads)
        tf.config.threading.set_inter_op_parallelism_threads(threads)
    out = {"graph": graph}
    t = time.perf_counter()
    if graph.startswith("stream_"):
        forecaster = _stream_forecaster(graph, model_dir, paths, threads)
        out["load_s"] = time.perf_counter() - t
        stats = {"mean": np.zeros(forecaster.backend.num_raw_dims),
                 "std": np.ones(forecaster.backend.num_raw_dims)}
        feed = _feed(stats, 50 + stream_frames)
        for frame in feed[:50]:
            forecaster.push(frame)
        times = _timed_each(forecaster.push, feed[50:])
        out["per_frame"] = _percentiles(times)
        out["per_frame"]["missed_deadline"] = int(sum(t * 1e3 > DEADLINE_MS for t in times))
        return out
    forecast, stats = _forecast_fn(graph, model_dir, paths, threads)
    out["load_s"] = time.perf_counter() - t
    seed = _feed(stats, 50)[None]
    t = time.perf_counter()
    forecast(seed)
    out["first_call_s"] = time.perf_counter() - t
    _timed(lambda: forecast(seed), 3)
    out["batch1"] = _percentiles(_timed(lambda: forecast(seed), runs))
    batch = np.repeat(seed, 64, axis=0)
    forecast(batch)  # warm-up of the batch-64 shape (an XLA compile)
    times = _timed(lambda: forecast(batch), batch64_runs)
    out["batch64_samples_per_s"] = float(64 / np.median(times))
    return out


def run_child(graph, paths, threads):
    cmd = [sys.executable, os.path.abspath(__file__), f"--child={graph}",
           f"--model_dir={_MODEL_DIR.value}", f"--runs={_RUNS.value}",
           f"--batch64_runs={_BATCH64_RUNS.value}", f"--stream_frames={_STREAM_FRAMES.value}",
           f"--threads={threads}", f"--child_paths={json.dumps(paths)}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        return {"graph": graph, "error": proc.stderr.strip().splitlines()[-1:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def file_sizes(paths):
    sizes = {}
    for name in ("saved_model", "saved_model_xla"):
        folder = paths[name]
        if os.path.isdir(folder):
            sizes[name] = sum(os.path.getsize(os.path.join(d, f))
                              for d, _, files in os.walk(folder) for f in files)
    litert = paths["litert"]
    for f in sorted(os.listdir(litert)) if os.path.isdir(litert) else []:
        if f.endswith(".tflite"):
            sizes[f] = os.path.getsize(os.path.join(paths["litert"], f))
    return sizes


def print_table(result):
    print(f"{'graph':<22}{'b1 median':>11}{'b1 p99':>9}{'b64 /s':>9}{'frame med':>11}"
          f"{'frame p99':>11}{'missed':>8}{'peak MB':>9}")
    for r in result["graphs"]:
        if "error" in r:
            print(f"{r['graph']:<22} failed: {r['error']}")
            continue
        b1, frame = r.get("batch1", {}), r.get("per_frame", {})

        def cell(d, k, width):
            return f"{d[k]:>{width}.1f}" if k in d else " " * width
        print(f"{r['graph']:<22}{cell(b1, 'median_ms', 11)}{cell(b1, 'p99_ms', 9)}"
              f"{cell(r, 'batch64_samples_per_s', 9)}{cell(frame, 'median_ms', 11)}"
              f"{cell(frame, 'p99_ms', 11)}{frame.get('missed_deadline', ''):>8}"
              f"{r['peak_rss_mb']:>9.0f}")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    threads = _THREADS.value or os.cpu_count()
    if _CHILD.value:
        paths = json.loads(_CHILD_PATHS.value)
        out = time_graph(_CHILD.value, _MODEL_DIR.value, paths, _RUNS.value,
                         _BATCH64_RUNS.value, _STREAM_FRAMES.value, threads)
        out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(json.dumps(out))
        return 0
    unknown = set(_GRAPHS.value) - set(GRAPHS)
    if unknown:
        raise app.UsageError(f"--graphs: unknown {', '.join(sorted(unknown))}; choose from "
                             f"{', '.join(GRAPHS)}")
    from cha_tf.hardware import cpu_record
    export_dir = _EXPORT_DIR.value or tempfile.mkdtemp(prefix="cha_latency_")
    paths = exports(_MODEL_DIR.value, export_dir, needed_exports(_GRAPHS.value))
    result = {"model_dir": _MODEL_DIR.value, "threads": threads, "machine": cpu_record(),
              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "deadline_ms": DEADLINE_MS, "file_bytes": file_sizes(paths), "graphs": []}
    print(f"machine: {result['machine']}; {threads} thread(s)", flush=True)
    for graph in _GRAPHS.value:
        result["graphs"].append(run_child(graph, paths, threads))
        print(json.dumps(result["graphs"][-1]), flush=True)
    result["peak_rss_mb"] = {
        "benchmark": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "largest_child_exports_included": resource.getrusage(
            resource.RUSAGE_CHILDREN).ru_maxrss / 1024}
    print_table(result)
    if _OUTPUT_JSON.value:
        from data_utils.files import atomic_write
        atomic_write(_OUTPUT_JSON.value, json.dumps(result, indent=1))  # never a half-written file
        print(f"wrote {_OUTPUT_JSON.value}")
    return 0


if __name__ == "__main__":
    app.run(main)
