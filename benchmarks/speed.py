"""Speed benchmark: training throughput, matmul roofline, forecast latency, memory.

  python benchmarks/speed.py --output_json=speed.json [--train_steps=10] [--skip_cem]

Everything is measured in one run on the same machine, so the ratios printed are
comparable even when the machine is shared; absolute figures are not.
"""

import json
import os
import resource
import sys
import tempfile
import time

from absl import app, flags

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the figures here.")
_TRAIN_STEPS = flags.DEFINE_integer("train_steps", 10, "Timed training steps per setting.")
_LATENCY_RUNS = flags.DEFINE_integer("latency_runs", 30, "Timed forecasts per latency figure.")
_SKIP_CEM = flags.DEFINE_bool("skip_cem", False, "Skip the (slow, 177 M-parameter) CEM model.")
_ONLY = flags.DEFINE_list("only", [], "Subset of: matmul, train, latency.")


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
        a = tf.random.normal((n, n), dtype=tf.float32)
        a = tf.cast(a, dtype)
        f = tf.function(lambda x: tf.linalg.matmul(x, x))
        t = _median_time(lambda: f(a).numpy(), runs)
        out[dtype] = 2 * n ** 3 / t
    return out


def train_throughput(encoder_type, batch, steps):
    import keras
    import numpy as np
    import tensorflow as tf

    from cha_tf.model import CHA
    keras.utils.set_random_seed(0)
    model = CHA(encoder_type=encoder_type)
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

    step()
    t = time.perf_counter()
    for _ in range(steps):
        step().numpy()
    return batch * steps / (time.perf_counter() - t)


def latency(runs):
    import numpy as np
    import tensorflow as tf

    from cha_tf.export import export_model
    from cha_tf.model import CHA
    from cha_tf.skeleton import H36M
    model = CHA()
    model.build((None, 50, 54))
    stats = {"mean": [0.0] * 99, "std": [1.0] * 99, "used_dims": list(H36M.used_dims),
             "dataset": "h36m"}
    x1 = np.random.RandomState(0).normal(size=(1, 50, 54)).astype("float32")
    raw1 = np.zeros((1, 50, 99), "float32")
    raw1[..., list(H36M.used_dims)] = x1
    raw64 = np.repeat(raw1, 64, axis=0)
    out = {}
    out["keras_call_b1_ms"] = 1e3 * _median_time(lambda: np.asarray(model(x1, training=False)), max(3, runs // 5))
    f = tf.function(lambda x: model(x, training=False))
    out["tf_function_b1_ms"] = 1e3 * _median_time(lambda: f(tf.constant(x1)).numpy(), runs)
    with tempfile.TemporaryDirectory() as d:
        path = export_model(model, stats, "h36m", d)
        loaded = tf.saved_model.load(path)
        serve = loaded.signatures["serving_default"]
        out["saved_model_b1_ms"] = 1e3 * _median_time(
            lambda: serve(seed=tf.constant(raw1))["prediction"].numpy(), runs)
        t = _median_time(lambda: serve(seed=tf.constant(raw64))["prediction"].numpy(), max(3, runs // 5))
        out["saved_model_b64_forecasts_per_s"] = 64 / t
    return out


def main(argv):
    del argv
    from cha_tf.complexity import forecast_mult_adds
    only = set(_ONLY.value) or {"matmul", "train", "latency"}
    result = {"machine": {"cpus": os.cpu_count()}}
    if "matmul" in only:
        result["matmul_flops"] = matmul_rates()
        print(f"matmul fp32 {result['matmul_flops']['float32'] / 1e9:.1f} GFLOP/s, "
              f"bf16 {result['matmul_flops']['bfloat16'] / 1e9:.1f} GFLOP/s", flush=True)
    if "train" in only:
        steps = _TRAIN_STEPS.value
        train = {"cha_b16": train_throughput("chm", 16, steps),
                 "cha_b64": train_throughput("chm", 64, max(2, steps // 2))}
        if not _SKIP_CEM.value:
            train["cem_b16"] = train_throughput("cem", 16, max(2, steps // 2))
            train["cha_over_cem"] = train["cha_b16"] / train["cem_b16"]
        # Training ~ 3x the forward pass; 2 FLOPs per multiply-add.
        flops_per_sample = 3 * 2 * forecast_mult_adds("h36m")
        train["cha_b16_train_flops"] = train["cha_b16"] * flops_per_sample
        if "matmul_flops" in result:
            train["cha_b16_fraction_of_fp32_matmul"] = (
                train["cha_b16_train_flops"] / result["matmul_flops"]["float32"])
        result["train_samples_per_s"] = train
        for k, v in train.items():
            print(f"{k}: {v:.3g}", flush=True)
    if "latency" in only:
        result["latency"] = latency(_LATENCY_RUNS.value)
        for k, v in result["latency"].items():
            print(f"{k}: {v:.1f}", flush=True)
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {result['peak_rss_mb']:.0f} MB")
    if _OUTPUT_JSON.value:
        with open(_OUTPUT_JSON.value, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    app.run(main)
