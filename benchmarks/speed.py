"""Speed benchmark: training throughput, matmul roofline, forecast latency, memory.

  python benchmarks/speed.py --output_json=speed.json [--train_steps=10] [--skip_cem]
      [--only=matmul,train,latency,memory] [--precisions=float32,mixed_bfloat16]

Everything is measured in one run on the same machine, so the ratios printed are
comparable even when the machine is shared; absolute figures are not. The
training FLOP/s use the exact multiply-adds of the Keras model
(``cha_tf.complexity.forecast_macs``; 2 FLOPs each, training = 3x the forward
pass) and are compared with the dense matmul rate of the same precision.
"""

import json
import os
import resource
import subprocess
import sys
import tempfile
import time

from absl import app, flags

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the figures here.")
_TRAIN_STEPS = flags.DEFINE_integer("train_steps", 10, "Timed training steps per setting.")
_LATENCY_RUNS = flags.DEFINE_integer("latency_runs", 30, "Timed forecasts per latency figure.")
_SKIP_CEM = flags.DEFINE_bool("skip_cem", False, "Skip the (slow, 177 M-parameter) CEM model.")
_ONLY = flags.DEFINE_list("only", [], "Subset of: matmul, train, latency, memory.")
_PRECISIONS = flags.DEFINE_list("precisions", ["float32", "mixed_bfloat16"],
                                "CHA precisions to time (training and latency).")
_THREADS = flags.DEFINE_integer("threads", 0, "Intra-op threads (0: TensorFlow's default).")
_INTER_OP_THREADS = flags.DEFINE_integer(
    "inter_op_threads", -1, "Inter-op threads (0: TensorFlow's default; -1: train.py's default, "
    "1 on machines with at most 4 cores).")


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


def matmul_rates(n=2048, runs=10):
    import tensorflow as tf
    out = {}
    for dtype in ("float32", "bfloat16"):
        a = tf.cast(tf.random.normal((n, n), dtype=tf.float32), dtype)
        f = tf.function(lambda x: tf.linalg.matmul(x, x))
        t = _median_time(lambda: f(a).numpy(), runs)
        out[dtype] = 2 * n ** 3 / t
    return out


def train_throughput(encoder_type, batch, steps, precision="float32"):
    """Samples per second of the paper's training step (D-loss + L2, Adam)."""
    import keras
    import numpy as np
    import tensorflow as tf

    from cha_tf.model import CHA
    keras.utils.set_random_seed(0)
    model = CHA(encoder_type=encoder_type, precision=precision)
    model.build((None, 50, 54))
    opt = keras.optimizers.Adam(5e-5)
    rng = np.random.RandomState(0)
    x = tf.constant(rng.normal(size=(batch, 50, 54)).astype("float32"))
    y = tf.constant(rng.normal(size=(batch, 25, 54)).astype("float32"))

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


def latency(runs, precisions):
    import numpy as np
    import tensorflow as tf

    from cha_tf.export import export_model
    from cha_tf.model import CHA
    from cha_tf.skeleton import H36M
    stats = {"mean": [0.0] * 99, "std": [1.0] * 99, "used_dims": list(H36M.used_dims),
             "dataset": "h36m"}
    x1 = np.random.RandomState(0).normal(size=(1, 50, 54)).astype("float32")
    raw1 = np.zeros((1, 50, 99), "float32")
    raw1[..., list(H36M.used_dims)] = x1
    raw64 = np.repeat(raw1, 64, axis=0)
    out = {}
    for reuse in (False, True):
        model = CHA(reuse_convolutions=reuse)
        model.build((None, 50, 54))
        tag = "reuse" if reuse else "full"
        if reuse:
            out["keras_call_b1_ms"] = 1e3 * _median_time(
                lambda: np.asarray(model(x1, training=False)), max(3, runs // 5))
        f = tf.function(lambda x: model(x, training=False))
        out[f"tf_function_{tag}_b1_ms"] = 1e3 * _median_time(
            lambda: f(tf.constant(x1)).numpy(), runs)
    for precision in precisions:
        for jit in (False, True):
            model = CHA(precision=precision)
            model.build((None, 50, 54))
            tag = f"{precision}{'_xla' if jit else ''}"
            with tempfile.TemporaryDirectory() as d:
                loaded = tf.saved_model.load(
                    export_model(model, stats, "h36m", d, jit_compile=jit))
                serve = loaded.signatures["serving_default"]
                out[f"saved_model_{tag}_b1_ms"] = 1e3 * _median_time(
                    lambda: serve(seed=tf.constant(raw1))["prediction"].numpy(), runs)
                t = _median_time(lambda: serve(seed=tf.constant(raw64))["prediction"].numpy(),
                                 max(3, runs // 5))
                out[f"saved_model_{tag}_b64_forecasts_per_s"] = 64 / t
    return out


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


def main(argv):
    del argv
    import tensorflow as tf

    from cha_tf.complexity import forecast_macs
    from cha_tf.training import set_threads
    intra_op, inter_op = set_threads(_THREADS.value, _INTER_OP_THREADS.value)
    only = set(_ONLY.value) or {"matmul", "train", "latency", "memory"}
    result = {"machine": {"cpus": os.cpu_count(), "tensorflow": tf.__version__},
              "flags": {"train_steps": _TRAIN_STEPS.value, "precisions": _PRECISIONS.value,
                        "threads": intra_op, "inter_op_threads": inter_op}}
    if "matmul" in only:
        result["matmul_flops"] = matmul_rates()
        print(f"matmul fp32 {result['matmul_flops']['float32'] / 1e9:.1f} GFLOP/s, "
              f"bf16 {result['matmul_flops']['bfloat16'] / 1e9:.1f} GFLOP/s", flush=True)
    if "train" in only:
        steps = _TRAIN_STEPS.value
        train = {}
        for precision in _PRECISIONS.value:
            tag = "" if precision == "float32" else "_bf16"
            for batch, n in ((16, steps), (64, max(2, steps // 2))):
                train[f"cha{tag}_b{batch}"] = train_throughput("chm", batch, n, precision)
                print(f"cha{tag}_b{batch}: {train[f'cha{tag}_b{batch}']:.2f} samples/s",
                      flush=True)
        if not _SKIP_CEM.value:
            train["cem_b16"] = train_throughput("cem", 16, max(2, steps // 2))
            print(f"cem_b16: {train['cem_b16']:.2f} samples/s", flush=True)
            train["cha_over_cem_b16"] = train["cha_b16"] / train["cem_b16"]
        if "cha_bf16_b16" in train and "cha_b16" in train:
            train["bf16_over_fp32_b16"] = train["cha_bf16_b16"] / train["cha_b16"]
            train["bf16_over_fp32_b64"] = train["cha_bf16_b64"] / train["cha_b64"]
        flops_per_sample = 3 * 2 * forecast_macs("h36m")
        train["cha_train_flops_per_sample"] = flops_per_sample
        if "matmul_flops" in result:
            for key, dtype in (("cha", "float32"), ("cha_bf16", "bfloat16")):
                for batch in (16, 64):
                    if f"{key}_b{batch}" in train:
                        train[f"{key}_b{batch}_fraction_of_{dtype}_matmul"] = (
                            train[f"{key}_b{batch}"] * flops_per_sample
                            / result["matmul_flops"][dtype])
        result["train_samples_per_s"] = train
        for k, v in train.items():
            print(f"{k}: {v:.3g}", flush=True)
    if "latency" in only:
        result["latency"] = latency(_LATENCY_RUNS.value, _PRECISIONS.value)
        for k, v in result["latency"].items():
            print(f"{k}: {v:.1f}", flush=True)
    if "memory" in only:
        result["memory"] = training_run_memory()
        print(f"train.py peak RSS {result['memory']['train_py_peak_rss_mb']:.0f} MB", flush=True)
    result["benchmark_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if _OUTPUT_JSON.value:
        with open(_OUTPUT_JSON.value, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {_OUTPUT_JSON.value}")
    return 0


if __name__ == "__main__":
    app.run(main)
