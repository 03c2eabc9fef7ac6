"""Speed benchmark: training throughput, matmul roofline, forecast latency, memory.

  python benchmarks/speed.py --output_json=speed.json [--train_steps=10] [--skip_cem]
      [--only=matmul,train,latency,bandwidth,memory,frozen,inference]
      [--precisions=float32,mixed_bfloat16] [--inference_sets=fused/fused/fused,...]
      [--batches=16,64] [--threads=N] [--inter_op_threads=N] [--thread_settings=0:1,1:2]
      [--model_config='{"filters": [4, 8, 8], "horizon": 3}']

Everything is measured in one run on the same machine, so the ratios printed are
comparable even when the machine is shared; absolute figures are not. The
training FLOP/s use the exact multiply-adds of the Keras model
(``cha_tf.complexity.forecast_macs``; 2 FLOPs each, training = 3x the forward
pass) and are compared with the dense matmul rate of the same precision. The
batch-1 latency comes with its floors: the weights one forecast reads
(``cha_tf.complexity.forecast_weight_reads``) over the read rate of a BLAS
matrix-vector product, and its multiply-adds over the matmul rate.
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
from cha_tf.choices import PRECISIONS  # noqa: E402

_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the figures here.")
_TRAIN_STEPS = flags.DEFINE_integer("train_steps", 10, "Timed training steps per setting.")
_LATENCY_RUNS = flags.DEFINE_integer("latency_runs", 30, "Timed batch-1 forecasts per latency "
                                     "figure (a fifth as many Keras calls and batch-64 calls).")
_LATENCY_ROUNDS = flags.DEFINE_integer(
    "latency_rounds", 5, "With --only=latency: rounds of timed calls alternating between the "
    "graphs (Keras call, tf.function, each SavedModel), --latency_runs split over them.")
_SKIP_CEM = flags.DEFINE_bool("skip_cem", False, "Skip the (slow, 177 M-parameter) CEM model.")
_ONLY = flags.DEFINE_list("only", [], "Subset of: matmul, train, bandwidth, memory (the "
                         "default: these four), latency (not by default: every SavedModel in "
                         "this process, several GB; benchmarks/latency.py times each graph in "
                         "a process of its own; includes bandwidth), frozen (not by "
                         "default: batch-1 forecasts with the weights frozen into the graph), "
                         "inference (not by default: forecasts per --inference_sets, "
                         "interleaved).")
_INFERENCE_SETS = flags.DEFINE_list(
    "inference_sets", ["fused/fused/fused", "fused/im2col/im2col"],
    "With --only=inference: the H1/H2/H3 inference implementations to compare, each "
    "'H1/H2/H3' of per_node, fused, im2col, optionally followed by ':full' (every rollout "
    "step recomputes the whole short window: CHA(reuse_convolutions=False)).")
_INFERENCE_ROUNDS = flags.DEFINE_integer(
    "inference_rounds", 8, "With --only=inference: rounds of timed calls alternating "
    "between the sets (5 at batch 1 and 2 at batch 64 per set and graph each round).")
_PRECISIONS = flags.DEFINE_list("precisions", list(PRECISIONS),
                                "CHA precisions to time (training and latency).")
_BATCHES = flags.DEFINE_list("batches", ["16", "64"], "CHA training batch sizes to time.")
_THREADS = flags.DEFINE_integer("threads", 0, "Intra-op threads (0: automatic, as train.py; "
                                "with --only=latency, as eval.py).")
_INTER_OP_THREADS = flags.DEFINE_integer(
    "inter_op_threads", -1, "Inter-op threads (-1: automatic, as --threads; 0: TensorFlow's "
    "default).")
_MODEL_CONFIG = flags.DEFINE_string(
    "model_config", "{}", "The timed CHA's keyword arguments as a JSON object, e.g. "
    "'{\"filters\": [4, 8, 8], \"horizon\": 3}' (default: the paper's model). Applies to "
    "train, latency, frozen and inference; the FLOP fractions count that model's work.")
_THREAD_SETTINGS = flags.DEFINE_list(
    "thread_settings", [],
    "Compare thread settings, each 'INTRA:INTER' (as --threads:--inter_op_threads), e.g. "
    "'0:1,1:2': the training and latency figures of each come from a child process of its "
    "own (thread pools are fixed per process), run one after the other; the matmul rate is "
    "measured here with all cores before and after them, and every FLOP fraction is "
    "relative to the better of the two.")


def _median_time(fn, runs, warmup=2):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2]


def _interleaved_medians(calls, runs_per_round, rounds):
    """Time ``calls`` (``{(name, batch): fn}``), alternating between them.

    Each of ``rounds`` rounds makes ``runs_per_round[key]`` timed calls of every
    function in turn, so a shared machine's drift falls on all of them alike.
    Returns ``{"{name}_b1_ms": ...}`` for batch 1 and
    ``{"{name}_b{batch}_forecasts_per_s": ...}`` otherwise, from the medians.
    """
    import numpy as np
    times = {key: [] for key in calls}
    for _ in range(rounds):
        for key, fn in calls.items():
            for _ in range(runs_per_round[key]):
                t = time.perf_counter()
                fn()
                times[key].append(time.perf_counter() - t)
    out = {}
    for (name, batch), ts in times.items():
        median = float(np.median(ts))
        if batch == 1:
            out[f"{name}_b1_ms"] = 1e3 * median
        else:
            out[f"{name}_b{batch}_forecasts_per_s"] = batch / median
    return out


def matmul_rates(n=2048, runs=10):
    import tensorflow as tf
    out = {}
    for dtype in ("float32", "bfloat16"):
        a = tf.cast(tf.random.normal((n, n), dtype=tf.float32), dtype)
        f = tf.function(lambda x: tf.linalg.matmul(x, x))
        t = _median_time(lambda: f(a).numpy(), runs)
        out[dtype] = 2 * n ** 3 / t
    return out


def all_core_matmul_rates():
    """``matmul_rates`` in a child process with TensorFlow's default thread pools
    (every core for the one product): the machine's rate, which a process whose
    pools were sized for training (one thread per op) cannot measure itself."""
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "matmul.json")
        cmd = [sys.executable, os.path.abspath(__file__), "--only=matmul", "--threads=0",
               "--inter_op_threads=0", f"--output_json={out}"]
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if proc.returncode:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout[-3000:]}")
        with open(out) as f:
            return json.load(f)["matmul_flops"]


def better_rates(before, after):
    """Per dtype, the better of two matmul rates: a shared VM's rate drifts over
    minutes, so fractions against the better one do not flatter."""
    return {k: max(before[k], after[k]) for k in before}


def read_bandwidth(megabytes=26, runs=30):
    """Bytes per second a matrix-vector product streams a ``megabytes`` float32 matrix.

    ``[1, K] x [K, K]`` through NumPy's BLAS (its own threads, all cores), whose
    kernel does one multiply-add per weight it reads, so its rate is the read
    rate a batch-1 forecast's products could reach. 26 MB is about what one
    rollout step reads (the short encoder's and the decoder's weights). A plain
    reduction (``np.sum``) is no measure: its pairwise summation is compute-bound
    at about half this rate (the figure before this version used it).
    """
    import numpy as np
    k = int((megabytes * 1e6 / 4) ** 0.5)
    rng = np.random.default_rng(0)
    w = rng.random((k, k), dtype=np.float32)
    x = rng.random((1, k), dtype=np.float32)
    return w.nbytes / _median_time(lambda: x @ w, runs)


def latency_floor(matmul_flops=None):
    """The batch-1 forecast's weight reads and multiply-adds, and the latency
    floors they set: bytes over the read rate, FLOPs (with reused
    convolutions) over the dense matmul rate of the same precision."""
    from cha_tf.complexity import forecast_macs, forecast_weight_reads
    reads = forecast_weight_reads("h36m")
    flops = 2 * forecast_macs("h36m", reuse_convolutions=True)
    bandwidth = read_bandwidth()
    rates = matmul_flops or matmul_rates()
    out = {"read_bandwidth_gb_per_s": bandwidth / 1e9,
           "forecast_weight_mb_fp32": 4 * reads / 1e6,
           "forecast_gflop": flops / 1e9,
           "memory_floor_b1_fp32_ms": 1e3 * 4 * reads / bandwidth,
           "memory_floor_b1_bf16_ms": 1e3 * 2 * reads / bandwidth,
           "compute_floor_b1_fp32_ms": 1e3 * flops / rates["float32"],
           "compute_floor_b1_bf16_ms": 1e3 * flops / rates["bfloat16"]}
    for precision in ("fp32", "bf16"):
        out[f"floor_b1_{precision}_ms"] = max(out[f"memory_floor_b1_{precision}_ms"],
                                              out[f"compute_floor_b1_{precision}_ms"])
    return out


def parse_model_config(text):
    """``--model_config`` -> ``CHA`` keyword arguments, checked by building the model's
    configuration once (an unknown name or bad value is a ``UsageError``)."""
    try:
        config = json.loads(text)
    except json.JSONDecodeError as e:
        raise app.UsageError(f"--model_config: not JSON ({e}): {text!r}") from None
    if not isinstance(config, dict):
        raise app.UsageError(f"--model_config: expected a JSON object, got {text!r}")
    if "skeleton" in config or "used_dims" in config:
        raise app.UsageError("--model_config: the timed model is H3.6M's (54 dims); "
                             "skeleton and used_dims cannot be chosen")
    from cha_tf.model import CHA
    try:
        CHA(**config)
    except (TypeError, ValueError) as e:
        raise app.UsageError(f"--model_config: {e}") from None
    return config


def train_flops_per_sample(model_config=None):
    """FLOPs of one training sample: 3x the forward pass's exact multiply-adds, 2 each."""
    from cha_tf.complexity import forecast_macs
    config = model_config or {}
    sizes = {k: config[k] for k in ("filters", "feature_units", "decoder_units", "horizon",
                                    "encoder_type") if k in config}
    if "short_window" in config:
        sizes["window"] = config["short_window"]
    if "observed_frames" in config:
        sizes["observed"] = config["observed_frames"]
    return 3 * 2 * forecast_macs("h36m", **sizes)


def train_throughput(encoder_type, batch, steps, precision="float32", model_config=None):
    """Samples per second of the paper's training step (D-loss + L2, Adam);
    ``model_config``: further ``CHA`` keyword arguments (the paper's model by default)."""
    import keras
    import numpy as np
    import tensorflow as tf

    from cha_tf.model import CHA
    keras.utils.set_random_seed(0)
    model = CHA(**dict(model_config or {}, encoder_type=encoder_type, precision=precision))
    model.build((None, model.observed_frames, 54))
    opt = keras.optimizers.Adam(5e-5)
    rng = np.random.RandomState(0)
    x = tf.constant(rng.normal(size=(batch, model.observed_frames, 54)).astype("float32"))
    y = tf.constant(rng.normal(size=(batch, model.horizon, 54)).astype("float32"))

    @tf.function
    def step():
        with tf.GradientTape() as tape:
            loss = tf.reduce_mean(model.prediction_loss(y, model(x, training=True)))
            loss += model.regularization_loss()
        grads = tape.gradient(loss, model.trainable_variables)
        opt.apply_gradients(zip(grads, model.trainable_variables))
        return loss

    step().numpy()
    step().numpy()
    t = time.perf_counter()
    for _ in range(steps):
        step().numpy()
    return batch * steps / (time.perf_counter() - t)


def latency(runs, precisions, matmul_flops=None, rounds=5, model_config=None):
    """The batch-1 forecast's floors (the paper's model), its pieces and the
    interleaved timings (of ``model_config``'s model)."""
    out = latency_floor(matmul_flops)
    out.update(latency_breakdown())
    out.update(forecast_latency(runs, precisions, rounds, model_config))
    return out


def forecast_latency(runs, precisions, rounds=5, model_config=None):
    """One forecast of the full horizon, in every graph a user can call, interleaved.

    The Keras call and a ``tf.function`` of a float32 CHA (with and without the
    sliding reuse), and the exported SavedModel of each precision, plain and
    XLA-compiled (``export_model(jit_compile=...)``), all with the same weights.
    Each SavedModel's first forecast after loading is timed on its own (graph
    set-up, and under XLA the compilation for that batch size); then the timed
    calls alternate between all graphs in ``rounds`` rounds, ``runs`` batch-1
    forecasts per graph in all (a fifth as many Keras calls and batch-64
    calls), so a shared machine's drift falls on every figure alike. Medians;
    and each graph's largest difference from the float32 Keras forecast.
    ``model_config``: keyword arguments of ``CHA`` (default: the paper's model).
    """
    import keras
    import numpy as np
    import tensorflow as tf

    from cha_tf.export import export_model
    from cha_tf.model import CHA
    from cha_tf.skeleton import H36M
    if rounds < 1 or runs < 1:
        raise ValueError(f"rounds and runs must be >= 1, got {rounds} and {runs}")
    config = dict(model_config or {})
    stats = {"mean": [0.0] * 99, "std": [1.0] * 99, "used_dims": list(H36M.used_dims),
             "dataset": "h36m"}
    x1 = np.random.RandomState(0).normal(size=(1, 50, 54)).astype("float32")
    raw1 = np.zeros((1, 50, 99), "float32")
    raw1[..., list(H36M.used_dims)] = x1
    raw64 = np.repeat(raw1, 64, axis=0)

    def new_model(**kwargs):
        keras.utils.set_random_seed(0)  # the same weights in every graph
        model = CHA(**config, **kwargs)
        model.build((None, 50, 54))
        return model

    keras_model = new_model()
    reference = np.asarray(keras_model(x1, training=False))
    calls = {("keras_call", 1): lambda: np.asarray(keras_model(x1, training=False))}
    out, keep = {}, []
    for reuse in (False, True):
        model = new_model(reuse_convolutions=reuse)
        f = tf.function(lambda x, m=model: m(x, training=False))
        tag = f"tf_function_{'reuse' if reuse else 'full'}"
        calls[tag, 1] = lambda f=f: f(tf.constant(x1)).numpy()
        out[f"{tag}_max_abs_diff"] = float(np.abs(calls[tag, 1]() - reference).max())
    exports = tempfile.TemporaryDirectory()
    try:
        for precision in precisions:
            for jit in (False, True):
                tag = f"saved_model_{precision}{'_xla' if jit else ''}"
                path = export_model(new_model(precision=precision), stats, "h36m",
                                    os.path.join(exports.name, tag), jit_compile=jit)
                loaded = tf.saved_model.load(path)
                keep.append(loaded)
                serve = loaded.signatures["serving_default"]
                t = time.perf_counter()
                y = serve(seed=tf.constant(raw1))["prediction"].numpy()
                out[f"{tag}_first_call_b1_s"] = time.perf_counter() - t
                out[f"{tag}_max_abs_diff"] = float(
                    np.abs(y[..., list(H36M.used_dims)] - reference).max())
                for b, raw in ((1, raw1), (64, raw64)):
                    calls[tag, b] = lambda s=serve, r=raw: s(seed=tf.constant(r))[
                        "prediction"].numpy()
        for fn in calls.values():
            fn()  # warm up (the batch-64 signatures' first call)
        # Per round: the ceiling of each figure's total calls over the rounds.
        per_round = {key: -(-(runs if key[1] == 1 and key[0] != "keras_call"
                              else max(1, runs // 5)) // rounds) for key in calls}
        out.update(_interleaved_medians(calls, per_round, rounds))
    finally:
        exports.cleanup()
    out["latency_rounds"] = rounds
    return out


def latency_breakdown(runs=20, chain=24):
    """Where a batch-1 fp32 XLA forecast spends its time, piece by piece.

    Each piece is XLA-compiled alone at batch 1: the long encoder (50 frames,
    once a forecast), the short encoder's first full window, and, per rollout
    step, each H level's ``slide``, the output FC and the decoder. The
    per-step pieces run ``chain`` times in one compiled function, each call
    feeding the next (so none is hoisted), and are reported per call. Each
    figure comes with its multiply-adds' rate (GFLOP/s) or weight read rate
    (GB/s) where those bound it.
    """
    import numpy as np
    import tensorflow as tf

    from cha_tf import complexity
    from cha_tf.model import CHA
    model = CHA()
    model.build((None, 50, 54))
    encoder = model.short_encoder
    rng = np.random.RandomState(0)
    seed = tf.constant(rng.normal(size=(1, 50, 54)).astype("float32"))
    window = seed[:, -model.short_window:]
    weights = encoder.prepare_weights(training=False)
    feature, levels = encoder.encode_window(window, weights)
    level_inputs = (window,) + tuple(levels[:-1])

    def timed(fn, *args):
        compiled = tf.function(fn, jit_compile=True)
        return 1e3 * _median_time(lambda: compiled(*args).numpy(), runs)

    def chained(piece):  # ``piece(x)`` -> output; x nudged by the output
        def fn(x):
            for _ in range(chain):
                y = piece(x)
                x = x + 1e-3 * tf.cast(tf.reduce_mean(y), x.dtype)
            return y
        return fn

    out = {"long_encoder_ms": timed(lambda x: model.long_encoder(x, training=False), seed),
           "first_window_ms": timed(lambda w: encoder.encode_window(w, weights)[0], window)}
    out["long_encoder_gflop_per_s"] = (2 * complexity.encoder_macs("chm", "h36m", 50)
                                       / out["long_encoder_ms"] / 1e6)
    layers = complexity.chm_layers("h36m", frames=model.short_window)
    spans = complexity.slide_recompute_spans(encoder.kernel_size)
    for i, (level, (a, b)) in enumerate(zip(encoder.levels, spans)):
        previous = levels[i]
        ms = timed(chained(lambda x, l=level, p=previous, a=a, b=b, w=weights[i]:
                           l.slide(p, x, a, b, w)), level_inputs[i]) / chain
        name = f"step_h{i + 1}_slide"
        out[f"{name}_ms"] = ms
        rows = 2 * max(a, b)  # head and tail, stacked
        out[f"{name}_gflop_per_s"] = 2 * rows * layers[i]["params"] / ms / 1e6
    out["step_fc_ms"] = timed(chained(lambda x: encoder._feature(x, False, weights[3])),
                              levels[-1]) / chain
    out["step_fc_gb_per_s"] = 4 * layers[3]["params"] / out["step_fc_ms"] / 1e6
    long_feature = model.long_encoder(seed, training=False)
    out["step_decoder_ms"] = timed(chained(lambda f: model._decode(long_feature, f, window)),
                                   feature) / chain
    per_step = sum(v for k, v in out.items() if k.startswith("step_") and k.endswith("_ms"))
    out["step_total_ms"] = per_step
    out["pieces_forecast_ms"] = (out["long_encoder_ms"] + out["first_window_ms"]
                                 + (model.horizon - 1) * per_step)
    return out


def frozen_latency(runs, precisions, implementations=("fused", "per_node"), model_config=None):
    """Batch-1 forecast with the weights frozen into the graph as constants.

    oneDNN keeps the reordered (packed) weights of a constant-weight fused
    product or convolution across calls, which a graph reading variables
    cannot; this times, per precision and inference implementation of the H
    levels, the same forecast as a ``tf.function`` reading variables, as that
    function frozen (``convert_variables_to_constants_v2``) and XLA-compiled,
    and the largest difference of the frozen forecast from the Keras call.
    ``model_config``: further ``CHA`` keyword arguments (the paper's model by default).
    """
    import numpy as np
    import tensorflow as tf
    from tensorflow.python.framework.convert_to_constants import (
        convert_variables_to_constants_v2)

    from cha_tf.model import CHA
    x1 = tf.constant(np.random.RandomState(0).normal(size=(1, 50, 54)).astype("float32"))
    out = {}
    for precision in precisions:
        for impl in implementations:
            model = CHA(**dict(model_config or {}, precision=precision))
            model.build((None, 50, 54))
            for encoder in (model.long_encoder, model.short_encoder):
                for level in encoder.levels:
                    level.inference_implementation = impl
            reference = model(x1, training=False).numpy()
            forward = tf.function(lambda x, m=model: m(x, training=False),
                                  input_signature=[tf.TensorSpec([None, 50, 54], tf.float32)])
            frozen = convert_variables_to_constants_v2(forward.get_concrete_function())
            xla = tf.function(lambda x, m=model: m(x, training=False), jit_compile=True)
            tag = f"{precision}_{impl}"
            out[f"tf_function_{tag}_b1_ms"] = 1e3 * _median_time(lambda: forward(x1).numpy(), runs)
            out[f"frozen_{tag}_b1_ms"] = 1e3 * _median_time(lambda: frozen(x1)[0].numpy(), runs)
            out[f"xla_{tag}_b1_ms"] = 1e3 * _median_time(lambda: xla(x1).numpy(), runs)
            out[f"frozen_{tag}_max_abs_diff"] = float(
                np.abs(frozen(x1)[0].numpy() - reference).max())
    return out


def inference_implementations_ab(sets, rounds=8, runs_b1=5, runs_b64=2, model_config=None):
    """Forecast time per set of inference implementations, interleaved.

    One fp32 CHA per set (same weights; ``sets`` from ``parse_inference_sets``:
    ``(levels, reuse_convolutions)``), each as a ``tf.function`` and an
    XLA-compiled one; the timed calls (batch 1, and batch 64 for throughput)
    alternate between the sets in ``rounds`` rounds, so a shared machine's
    drift falls on every set alike. Medians over all rounds, and the largest
    difference of each set's forecast from the first set's. ``model_config``:
    further ``CHA`` keyword arguments (the paper's model by default).
    """
    import keras
    import numpy as np
    import tensorflow as tf

    from cha_tf.model import CHA
    rng = np.random.RandomState(0)
    inputs = {b: tf.constant(rng.normal(size=(b, 50, 54)).astype("float32")) for b in (1, 64)}
    cases = [("tf_function", 1), ("xla", 1), ("tf_function", 64), ("xla", 64)]
    fns, out, reference = {}, {}, None
    for spec in sets:
        levels, reuse = spec
        keras.utils.set_random_seed(0)
        model = CHA(**dict(model_config or {}, inference_implementations=levels,
                           reuse_convolutions=reuse))
        model.build((None, 50, 54))
        for mode in ("tf_function", "xla"):
            fns[spec, mode] = tf.function(lambda x, m=model: m(x, training=False),
                                          jit_compile=mode == "xla")
        y = fns[spec, "xla"](inputs[1]).numpy()
        reference = y if reference is None else reference
        out[f"{_set_name(*spec)}_max_abs_diff"] = float(np.abs(y - reference).max())
        for mode, b in cases:
            fns[spec, mode](inputs[b]).numpy()  # compile, warm up
    calls = {(f"{_set_name(*spec)}_{mode}", b):
             (lambda fn=fns[spec, mode], x=inputs[b]: fn(x).numpy())
             for spec in sets for mode, b in cases}
    per_round = {key: runs_b1 if key[1] == 1 else runs_b64 for key in calls}
    out.update(_interleaved_medians(calls, per_round, rounds))
    return out


def _set_name(levels, reuse):
    return "/".join(levels) + ("" if reuse else ":full")


def parse_inference_sets(values):
    """``--inference_sets`` values -> ``[(levels, reuse_convolutions)]``."""
    from cha_tf.choices import IMPLEMENTATIONS
    sets = []
    for value in values:
        spec, _, mode = value.partition(":")
        levels = tuple(spec.split("/"))
        if len(levels) != 3 or set(levels) - set(IMPLEMENTATIONS):
            raise app.UsageError(f"--inference_sets: {value!r} is not H1/H2/H3 of "
                                 f"{', '.join(IMPLEMENTATIONS)}")
        if mode not in ("", "full"):
            raise app.UsageError(f"--inference_sets: {value!r}: after ':' only 'full' "
                                 "(recompute every window) is allowed")
        if (levels, mode != "full") in sets:
            raise app.UsageError(f"--inference_sets: {value!r} is given twice")
        sets.append((levels, mode != "full"))
    return sets


def training_run_memory(iterations=20):
    """Peak RSS of a real `train.py` run (synthetic data, full model, default flags).

    Read from the child's own high-water mark (``VmHWM``, which restarts at
    exec), not from ``RUSAGE_CHILDREN``, which counts the pages a forked child
    shares with this (large) process.
    """
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, os.path.join(ROOT, "train.py"), "--dataset=synthetic",
               f"--model_dir={d}/run", f"--cache_dir={d}/cache", f"--iterations={iterations}",
               "--eval_every=0", f"--checkpoint_every={iterations}", "--log_every=10"]
        t = time.perf_counter()
        log = open(os.path.join(d, "log.txt"), "w")
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        peak_kb = 0
        while proc.poll() is None:
            try:
                with open(f"/proc/{proc.pid}/status") as f:
                    for line in f:
                        if line.startswith("VmHWM:"):
                            peak_kb = max(peak_kb, int(line.split()[1]))
            except OSError:
                pass
            time.sleep(0.2)
        log.close()
        if proc.returncode:
            with open(os.path.join(d, "log.txt")) as f:
                raise RuntimeError(f"{' '.join(cmd)} failed:\n{f.read()[-2000:]}")
        wall = time.perf_counter() - t
    return {"train_py_peak_rss_mb": peak_kb / 1024, "train_py_iterations": iterations,
            "train_py_wall_s": wall}


def machine_record(tf):
    """The machine the figures come from: CPU model, native bf16 units, TensorFlow."""
    from cha_tf.hardware import bf16_matmul_units, cpu_info
    info = cpu_info()
    return {"cpus": os.cpu_count(), "cpu_model": info["model"],
            "bf16_matmul_units": bf16_matmul_units(info), "tensorflow": tf.__version__}


def describe_machine(machine):
    units = machine["bf16_matmul_units"]
    bf16 = ("unknown" if units is None else ", ".join(units) if units
            else "none (bf16 products are emulated)")
    return (f"machine: {machine['cpu_model'] or 'unknown CPU'}, {machine['cpus']} cores, "
            f"native bf16 products: {bf16}; TensorFlow {machine['tensorflow']}")


def parse_thread_settings(values):
    """``['0:1', '1:2']`` -> ``[(0, 1), (1, 2)]``; a clear error for anything else."""
    settings = []
    for value in values:
        parts = value.split(":")
        try:
            intra, inter = (int(p) for p in parts)
        except ValueError:
            raise app.UsageError(f"--thread_settings: {value!r} is not INTRA:INTER "
                                 "(two integers, e.g. 1:2)") from None
        if intra < 0 or inter < -1:
            raise app.UsageError(f"--thread_settings: {value!r}: INTRA must be >= 0 and "
                                 "INTER >= -1")
        settings.append((intra, inter))
    return settings


def compare_thread_settings(settings, only):
    """Run the training / latency figures once per thread setting, each in its own process."""
    rows = []
    for intra, inter in settings:
        with tempfile.TemporaryDirectory() as d:
            out = os.path.join(d, "child.json")
            cmd = [sys.executable, os.path.abspath(__file__), f"--output_json={out}",
                   f"--only={','.join(sorted(only & {'train', 'latency'}))}",
                   f"--threads={intra}", f"--inter_op_threads={inter}",
                   f"--train_steps={_TRAIN_STEPS.value}", f"--latency_runs={_LATENCY_RUNS.value}",
                   f"--latency_rounds={_LATENCY_ROUNDS.value}",
                   f"--precisions={','.join(_PRECISIONS.value)}",
                   f"--batches={','.join(_BATCHES.value)}", f"--skip_cem={_SKIP_CEM.value}",
                   f"--model_config={_MODEL_CONFIG.value}"]
            print(f"-- threads {intra}:{inter}", flush=True)
            proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            if proc.returncode:
                raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout[-3000:]}")
            with open(out) as f:
                child = json.load(f)
        row = {"threads": child["flags"]["threads"],
               "inter_op_threads": child["flags"]["inter_op_threads"]}
        for key in ("train_samples_per_s", "latency"):
            if key in child:
                row[key] = child[key]
        print(f"   done: {json.dumps(row)}", flush=True)
        rows.append(row)
    return rows


def add_fractions(train, matmul, infix="_of_"):
    """CHA's training FLOP/s as fractions of the matmul rates, per precision and batch."""
    per_sample = train.get("cha_train_flops_per_sample")
    for key, dtype in (("cha", "float32"), ("cha_bf16", "bfloat16")):
        for batch in map(int, _BATCHES.value):
            if f"{key}_b{batch}" in train and per_sample:
                train[f"{key}_b{batch}_fraction{infix}{dtype}_matmul"] = (
                    train[f"{key}_b{batch}"] * per_sample / matmul[dtype])


ONLY_CHOICES = ("matmul", "train", "latency", "bandwidth", "memory", "frozen", "inference")


def main(argv):
    del argv
    unknown = sorted(set(_ONLY.value) - set(ONLY_CHOICES))
    if unknown:
        raise app.UsageError(f"--only: unknown {', '.join(unknown)}; choose from "
                             f"{', '.join(ONLY_CHOICES)}")
    inference_sets = parse_inference_sets(_INFERENCE_SETS.value)
    for holder in (_LATENCY_RUNS, _LATENCY_ROUNDS, _INFERENCE_ROUNDS):
        if holder.value < 1:
            raise app.UsageError(f"--{holder.name} must be >= 1, got {holder.value}")
    settings = parse_thread_settings(_THREAD_SETTINGS.value)
    if settings:
        parse_model_config(_MODEL_CONFIG.value)  # a bad one fails before any child starts
        return main_thread_settings(settings)
    import tensorflow as tf

    from cha_tf.runtime import set_threads
    # Batch-1 latency is benchmarks/latency.py's (one child process per graph):
    # --only=latency here builds every SavedModel in this one process, and a
    # default run that did grew to 24 GB on a 24 GiB machine.
    only = set(_ONLY.value) or {"matmul", "train", "bandwidth", "memory"}
    # Automatic threads follow the training setting when training is timed.
    workload = "training" if "train" in only else "inference"
    intra_op, inter_op = set_threads(_THREADS.value, _INTER_OP_THREADS.value, workload)
    # After set_threads: building the model to check the config starts TensorFlow's pools.
    model_config = parse_model_config(_MODEL_CONFIG.value)
    result = {"machine": machine_record(tf),
              "flags": {"train_steps": _TRAIN_STEPS.value, "precisions": _PRECISIONS.value,
                        "threads": intra_op, "inter_op_threads": inter_op,
                        "model_config": model_config}}
    print(describe_machine(result["machine"]), flush=True)
    # With the training pools (one thread per op on small machines) a product
    # here would run on one core: the machine's rate then comes from child
    # processes with every core, before and after the training figures, and
    # the better of the two counts (a shared VM's rate drifts over minutes).
    in_children = "matmul" in only and intra_op != 0 and intra_op < (os.cpu_count() or 1)
    if "matmul" in only:
        result["matmul_flops"] = (all_core_matmul_rates if in_children else matmul_rates)()
        if in_children:
            result["matmul_flops_before"] = dict(result["matmul_flops"])
        print(f"matmul fp32 {result['matmul_flops']['float32'] / 1e9:.1f} GFLOP/s, "
              f"bf16 {result['matmul_flops']['bfloat16'] / 1e9:.1f} GFLOP/s"
              + (" (all cores, child process)" if in_children else ""), flush=True)
    if "train" in only:
        result["train_samples_per_s"] = _train_section(result, model_config, in_children)
    _timing_sections(result, only, model_config, inference_sets)
    result["benchmark_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if _OUTPUT_JSON.value:
        with open(_OUTPUT_JSON.value, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {_OUTPUT_JSON.value}")
    return 0


def _train_section(result, model_config, matmul_in_children):
    """--only=train: samples per second per precision and batch (and CEM's), their
    FLOP fractions; the all-core matmul rate measured again after them."""
    steps = _TRAIN_STEPS.value
    train = {}
    for precision in _PRECISIONS.value:
        tag = "" if precision == "float32" else "_bf16"
        for batch in map(int, _BATCHES.value):
            n = steps if batch <= 16 else max(2, steps // 2)
            train[f"cha{tag}_b{batch}"] = train_throughput("chm", batch, n, precision,
                                                           model_config)
            print(f"cha{tag}_b{batch}: {train[f'cha{tag}_b{batch}']:.2f} samples/s", flush=True)
    if not _SKIP_CEM.value:
        if "cha_b16" not in train:
            raise app.UsageError("the CHA/CEM ratio needs float32 in --precisions and 16 in "
                                 "--batches (or pass --skip_cem)")
        train["cem_b16"] = train_throughput("cem", 16, max(2, steps // 2),
                                            model_config=model_config)
        print(f"cem_b16: {train['cem_b16']:.2f} samples/s", flush=True)
        train["cha_over_cem_b16"] = train["cha_b16"] / train["cem_b16"]
    for batch in map(int, _BATCHES.value):
        if f"cha_bf16_b{batch}" in train and f"cha_b{batch}" in train:
            train[f"bf16_over_fp32_b{batch}"] = train[f"cha_bf16_b{batch}"] / train[f"cha_b{batch}"]
    train["cha_train_flops_per_sample"] = train_flops_per_sample(model_config)
    if matmul_in_children:
        result["matmul_flops_after"] = all_core_matmul_rates()
        result["matmul_flops"] = better_rates(result["matmul_flops_before"],
                                              result["matmul_flops_after"])
        print(f"matmul after: fp32 {result['matmul_flops_after']['float32'] / 1e9:.1f} "
              f"GFLOP/s, bf16 {result['matmul_flops_after']['bfloat16'] / 1e9:.1f} GFLOP/s "
              "(all cores; fractions use the better of the two)", flush=True)
    if "matmul_flops" in result:
        add_fractions(train, result["matmul_flops"])
    for k, v in train.items():
        print(f"{k}: {v:.3g}", flush=True)
    return train


def _timing_sections(result, only, model_config, inference_sets):
    """The --only sections after training: bandwidth / latency, frozen, inference, memory."""
    sections = []
    if "bandwidth" in only and "latency" not in only:
        sections.append(("latency", lambda: latency_floor(result.get("matmul_flops")), ".1f"))
    if "latency" in only:
        sections.append(("latency", lambda: latency(
            _LATENCY_RUNS.value, _PRECISIONS.value, result.get("matmul_flops"),
            _LATENCY_ROUNDS.value, model_config), ".4g"))
    if "frozen" in only:
        sections.append(("frozen", lambda: frozen_latency(
            _LATENCY_RUNS.value, _PRECISIONS.value, model_config=model_config), ".3g"))
    if "inference" in only:
        sections.append(("inference_implementations", lambda: inference_implementations_ab(
            inference_sets, rounds=_INFERENCE_ROUNDS.value, model_config=model_config), ".3g"))
    for key, measure, form in sections:
        result[key] = measure()
        for k, v in result[key].items():
            print(f"{k}: {v:{form}}", flush=True)
    if "memory" in only:
        result["memory"] = training_run_memory()
        print(f"train.py peak RSS {result['memory']['train_py_peak_rss_mb']:.0f} MB", flush=True)


def main_thread_settings(settings):
    import tensorflow as tf
    only = set(_ONLY.value) or {"matmul", "train", "latency"}
    if only - {"matmul", "train", "latency"}:
        raise app.UsageError("--thread_settings compares matmul, train and latency only, "
                             f"got --only={','.join(sorted(only))}")
    # This process keeps TensorFlow's default pools: the matmul rate of all cores.
    result = {"machine": machine_record(tf),
              "flags": {"train_steps": _TRAIN_STEPS.value, "precisions": _PRECISIONS.value,
                        "batches": _BATCHES.value, "thread_settings": _THREAD_SETTINGS.value},
              "matmul_flops_before": matmul_rates()}
    print(describe_machine(result["machine"]), flush=True)
    print(f"matmul, all cores: fp32 {result['matmul_flops_before']['float32'] / 1e9:.1f} "
          f"GFLOP/s, bf16 {result['matmul_flops_before']['bfloat16'] / 1e9:.1f} GFLOP/s",
          flush=True)
    rows = compare_thread_settings(settings, only)
    # A shared VM's rate drifts over minutes: the machine's rate is the better
    # of the two measurements around the children, so no fraction flatters.
    result["matmul_flops_after"] = matmul_rates()
    result["matmul_flops"] = better_rates(result["matmul_flops_before"],
                                          result["matmul_flops_after"])
    print(f"matmul, all cores, after: fp32 {result['matmul_flops_after']['float32'] / 1e9:.1f} "
          f"GFLOP/s, bf16 {result['matmul_flops_after']['bfloat16'] / 1e9:.1f} GFLOP/s",
          flush=True)
    for row in rows:
        add_fractions(row.get("train_samples_per_s", {}), result["matmul_flops"],
                      "_of_all_core_")
        line = "  ".join(f"{k} {v:.3g}" for k, v in {**row.get("train_samples_per_s", {}),
                                                       **row.get("latency", {})}.items()
                         if k != "cha_train_flops_per_sample")
        print(f"threads {row['threads']}:{row['inter_op_threads']}: {line}", flush=True)
    result["thread_settings"] = rows
    if _OUTPUT_JSON.value:
        with open(_OUTPUT_JSON.value, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {_OUTPUT_JSON.value}")
    return 0


if __name__ == "__main__":
    app.run(main)
