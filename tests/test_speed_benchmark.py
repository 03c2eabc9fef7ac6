"""benchmarks/speed.py: its flags fail clearly before any measurement."""

import functools

import pytest

from conftest import run_script

# The benchmarked model of the tests below (--model_config): the code paths of the
# paper's model at a fraction of its tracing and compute time.
SMALL = '{"filters": [4, 8, 8], "feature_units": 8, "decoder_units": 8, "horizon": 3}'


@pytest.mark.parametrize("flags, message", [
    (["--thread_settings=1:x"], "'1:x' is not INTRA:INTER"),
    (["--thread_settings=2"], "'2' is not INTRA:INTER"),
    (["--thread_settings=-1:2"], "INTRA must be >= 0"),
    (["--thread_settings=1:2", "--only=memory"], "compares matmul, train and latency only"),
    (["--only=matmul,latncy"], "--only: unknown latncy"),
    (["--only=inference", "--inference_sets=fused/im2col"], "'fused/im2col' is not H1/H2/H3"),
    (["--only=inference", "--inference_sets=fused/im2col/conv"], "is not H1/H2/H3 of per_node"),
    (["--only=inference", "--inference_sets=fused/im2col/im2col:fast"], "only 'full'"),
    (["--only=inference", "--inference_sets=fused/im2col/im2col,fused/im2col/im2col"],
     "'fused/im2col/im2col' is given twice"),
    (["--only=latency", "--latency_rounds=0"], "--latency_rounds must be >= 1, got 0"),
    (["--only=latency", "--latency_runs=-3"], "--latency_runs must be >= 1, got -3"),
    (["--model_config={filters: 4}"], "--model_config: not JSON"),
    (["--model_config=[4, 8, 8]"], "--model_config: expected a JSON object"),
    (['--model_config={"skeleton": "cmu"}'], "skeleton and used_dims cannot be chosen"),
    (['--model_config={"filter": [4, 8, 8]}'], "--model_config: "),
    (['--model_config={"rollout": "scan"}'], "rollout must be 'loop' or 'unrolled'"),
])
def test_bad_thread_settings_are_usage_errors(flags, message):
    proc = run_script(["benchmarks/speed.py"] + flags, check=False, timeout=120)
    assert proc.returncode != 0
    assert message in proc.stdout + proc.stderr


@functools.cache
def _speed_module():
    """benchmarks/speed.py as a module, loaded once: it defines absl flags, which a
    second load in the same process would define again (DuplicateFlagError)."""
    import importlib.util
    import os

    from conftest import ROOT
    spec = importlib.util.spec_from_file_location(
        "speed", os.path.join(ROOT, "benchmarks", "speed.py"))
    speed = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(speed)
    return speed


def test_parse_thread_settings():
    speed = _speed_module()
    assert speed.parse_thread_settings(["0:1", "1:2", "2:-1"]) == [(0, 1), (1, 2), (2, -1)]


def test_bandwidth_only_prints_the_batch1_floors(tmp_path):
    """--only=bandwidth: the forecast's weight reads and FLOPs against the measured rates."""
    import json
    out = tmp_path / "speed.json"
    run_script(["benchmarks/speed.py", "--only=matmul,bandwidth", f"--output_json={out}"],
               timeout=300)
    result = json.load(open(out))
    from cha_tf.hardware import bf16_matmul_units, cpu_info
    machine = result["machine"]
    assert machine["cpu_model"] == cpu_info()["model"]
    assert machine["bf16_matmul_units"] == bf16_matmul_units()
    r = result["latency"]
    assert r["forecast_weight_mb_fp32"] > 800 and r["forecast_gflop"] > 3
    assert r["read_bandwidth_gb_per_s"] > 0
    for p in ("fp32", "bf16"):
        assert r[f"floor_b1_{p}_ms"] == max(r[f"memory_floor_b1_{p}_ms"],
                                            r[f"compute_floor_b1_{p}_ms"])
    assert abs(r["memory_floor_b1_bf16_ms"] * 2 - r["memory_floor_b1_fp32_ms"]) < 1e-6


def test_training_fractions_use_the_all_core_matmul_rate(tmp_path):
    """Training pools of one thread per op would time the matmul on one core: the rate
    comes from child processes with every core, before and after, and the better counts."""
    import json
    out = tmp_path / "speed.json"
    run_script(["benchmarks/speed.py", "--only=matmul,train", "--threads=1",
                "--inter_op_threads=2", "--precisions=float32", "--batches=2",
                "--train_steps=1", "--skip_cem", f"--model_config={SMALL}",
                f"--output_json={out}"], timeout=900)
    r = json.load(open(out))
    assert r["flags"]["threads"] == 1 and r["flags"]["model_config"] == json.loads(SMALL)
    before, after = r["matmul_flops_before"], r["matmul_flops_after"]
    for dtype in ("float32", "bfloat16"):
        assert r["matmul_flops"][dtype] == max(before[dtype], after[dtype]) > 0
    train = r["train_samples_per_s"]
    # The FLOPs counted are the small model's, not the paper's.
    speed = _speed_module()
    assert train["cha_train_flops_per_sample"] == speed.train_flops_per_sample(
        json.loads(SMALL)) < speed.train_flops_per_sample() / 100
    assert train["cha_b2_fraction_of_float32_matmul"] == (
        train["cha_b2"] * train["cha_train_flops_per_sample"] / r["matmul_flops"]["float32"])


def test_frozen_forecast_computes_the_same_function(tmp_path):
    """--only=frozen: the forecast with constant weights equals the Keras call in float32
    (it only changes how oneDNN holds the weights) and is timed beside the variable and
    XLA graphs, for both inference implementations of the H levels."""
    import json
    out = tmp_path / "speed.json"
    run_script(["benchmarks/speed.py", "--only=frozen", "--precisions=float32",
                "--latency_runs=1", f"--model_config={SMALL}", f"--output_json={out}"],
               timeout=900)
    r = json.load(open(out))["frozen"]
    for impl in ("fused", "per_node"):
        assert r[f"frozen_float32_{impl}_max_abs_diff"] < 1e-5
        for graph in ("tf_function", "frozen", "xla"):
            assert r[f"{graph}_float32_{impl}_b1_ms"] > 0


def test_inference_sets_compute_the_same_function(tmp_path):
    """--only=inference: each set of inference implementations (':full': without the
    sliding reuse) is timed in every graph and batch, and forecasts what the first
    set does (within 1e-5 in float32)."""
    import json
    out = tmp_path / "speed.json"
    run_script(["benchmarks/speed.py", "--only=inference", "--inference_rounds=1",
                "--inference_sets=fused/fused/fused,per_node/im2col/per_node:full",
                f"--model_config={SMALL}", f"--output_json={out}"], timeout=900)
    r = json.load(open(out))["inference_implementations"]
    assert r["fused/fused/fused_max_abs_diff"] == 0
    assert r["per_node/im2col/per_node:full_max_abs_diff"] < 1e-5
    for name in ("fused/fused/fused", "per_node/im2col/per_node:full"):
        for graph in ("tf_function", "xla"):
            assert r[f"{name}_{graph}_b1_ms"] > 0
            assert r[f"{name}_{graph}_b64_forecasts_per_s"] > 0


def test_forecast_latency_times_every_graph_of_one_function():
    """The latency figures (interleaved over rounds) come from graphs that forecast what
    the Keras call does, and each SavedModel's first call after loading is timed apart
    from the warm calls (XLA compiles there)."""
    speed = _speed_module()
    # A short horizon: exporting and loading the unrolled rollout dominate the time.
    small = {"filters": (4, 8, 8), "feature_units": 8, "decoder_units": 8, "horizon": 3}
    r = speed.forecast_latency(runs=2, precisions=["float32"], rounds=2, model_config=small)
    assert r["latency_rounds"] == 2
    for tag in ("tf_function_full", "tf_function_reuse", "saved_model_float32",
                "saved_model_float32_xla"):
        assert r[f"{tag}_max_abs_diff"] < 1e-5, tag
        assert r[f"{tag}_b1_ms"] > 0
    assert r["keras_call_b1_ms"] > 0
    for tag in ("saved_model_float32", "saved_model_float32_xla"):
        assert r[f"{tag}_b64_forecasts_per_s"] > 0
        assert r[f"{tag}_first_call_b1_s"] * 1e3 > r[f"{tag}_b1_ms"], tag
    with pytest.raises(ValueError, match="rounds and runs must be >= 1"):
        speed.forecast_latency(runs=1, precisions=["float32"], rounds=0, model_config=small)


def test_evaluation_benchmark_times_the_four_predictors(tmp_path, tiny_run):
    """benchmarks/evaluation.py: interleaved evaluations; the reused predictor scores
    exactly what a fresh one does, and traces the graph once for the run, not per
    evaluation; the sharded one scores it to float rounding."""
    import json
    out = tmp_path / "evaluation.json"
    proc = run_script(["benchmarks/evaluation.py", f"--model_dir={tiny_run}",
                       "--validation=S11", "--validation_protocol=256", "--evaluations=2",
                       f"--output_json={out}"], timeout=600)
    assert "reused_xla" in proc.stdout and "x later" in proc.stdout
    assert "reused_sharded splits batches in" in proc.stdout
    record = json.load(open(out))
    assert record["validation_windows"] > 0 and record["test_windows"] > 0
    assert record["shards"] >= 2
    settings = record["settings"]
    assert set(settings) == {"traced_per_evaluation", "reused", "reused_sharded", "reused_xla"}
    for name, f in settings.items():
        assert len(f["seconds"]) == 2 and all(s > 0 for s in f["seconds"])
        assert f["total_s"] == pytest.approx(sum(f["seconds"]))
    for name in ("traced_per_evaluation", "reused"):
        assert settings[name]["max_abs_error_diff"] == 0
        assert settings[name]["max_abs_prediction_diff"] == 0
    assert settings["reused_xla"]["max_abs_prediction_diff"] < 1e-4
    assert settings["reused_sharded"]["max_abs_prediction_diff"] < 1e-5
    assert settings["reused_sharded"]["max_abs_error_diff"] < 1e-5
    # Two input shapes (8 test and 256 validation windows), one graph of any batch
    # size: a reused predictor traces it once for the run, a fresh one again in
    # every evaluation.
    assert (settings["reused"]["traces"] == settings["reused_xla"]["traces"]
            == settings["reused_sharded"]["traces"] == 1)
    assert settings["traced_per_evaluation"]["traces"] == 2
    bad = run_script(["benchmarks/evaluation.py", "--validation_protocol=256"], check=False,
                     timeout=120)
    assert bad.returncode != 0 and "--validation_protocol needs --validation" in bad.stderr
    bad = run_script(["benchmarks/evaluation.py", "--settings=reused,fast"], check=False,
                     timeout=120)
    assert bad.returncode != 0 and "--settings: unknown fast" in bad.stderr
