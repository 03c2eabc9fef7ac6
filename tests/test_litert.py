"""LiteRT export and the streaming Forecaster on a small trained run."""

import json
import os

import numpy as np
import pytest

from conftest import run_script

pytest.importorskip("ai_edge_litert")


@pytest.fixture(scope="module")
def exports(tiny_run, tmp_path_factory):
    """The tiny run exported as LiteRT (fp32, int8) and as a SavedModel."""
    base = tmp_path_factory.mktemp("exports")
    lite = run_script(["-m", "cha_tf.export", f"--model_dir={tiny_run}",
                       f"--export_dir={base / 'lite'}", "--format=litert",
                       "--litert_variants=fp32,int8"])
    assert "stream_int8.tflite" in lite.stdout
    run_script(["-m", "cha_tf.export", f"--model_dir={tiny_run}",
                f"--export_dir={base / 'saved'}"])
    return {"litert": str(base / "lite" / "1"), "saved": str(base / "saved" / "1"),
            "run": tiny_run}


@pytest.fixture(scope="module")
def recording(tiny_run):
    """Raw frames [120, D] near the training distribution."""
    from cha_tf import loading
    _, stats, _, _ = loading.load_run(tiny_run)
    mean, std = np.float32(stats["mean"]), np.float32(stats["std"])
    walk = np.cumsum(np.random.RandomState(3).normal(size=(120, len(mean))), axis=0) / 10
    return (mean + std * np.sin(walk)).astype(np.float32)


def _saved_forecast(path, seed):
    import tensorflow as tf
    fn = tf.saved_model.load(path).signatures["serving_default"]
    return fn(seed=tf.constant(seed))["prediction"].numpy()


def test_litert_export_files_and_fp32_parity_with_the_saved_model(exports, recording):
    from cha_tf.litert import LiteRTModel
    folder = exports["litert"]
    assert sorted(os.listdir(folder)) == ["forecast_fp32.tflite", "forecast_int8.tflite",
                                          "metadata.json", "stream_fp32.tflite",
                                          "stream_int8.tflite"]
    meta = json.load(open(os.path.join(folder, "metadata.json")))
    assert meta["format"] == "litert" and meta["dataset"] == "synthetic"
    sizes = {n: os.path.getsize(os.path.join(folder, n)) for n in meta["files"]}
    assert sizes == {n: e["bytes"] for n, e in meta["files"].items()}
    # int8 weights: a smaller file (for this tiny model the unrolled graph's ops
    # are most of it; the paper's model's files are 21 and 82 MB).
    assert sizes["forecast_int8.tflite"] < 0.9 * sizes["forecast_fp32.tflite"]

    seeds = np.stack([recording[i:i + 50] for i in (0, 30, 70)])
    expected = _saved_forecast(exports["saved"], seeds)
    fp32 = LiteRTModel(os.path.join(folder, "forecast_fp32.tflite"), num_threads=1)
    got = np.concatenate([fp32.forecast(s[None]) for s in seeds])
    assert got.shape == expected.shape == (3, 25, recording.shape[1])
    assert np.abs(got - expected).max() <= 1e-4
    assert np.abs(fp32.forecast(seeds) - expected).max() <= 1e-4  # batch 3 after a resize
    int8 = LiteRTModel(os.path.join(folder, "forecast_int8.tflite"), num_threads=1)
    error = np.abs(int8.forecast(seeds[:1]) - expected[:1]).max()
    assert 0 < error < 0.1 * np.abs(expected).max()  # quantised, yet the same forecast


def test_xnnpack_runs_nearly_all_of_the_int8_graphs(exports):
    """The ops XNNPACK does not take (gathers, uneven splits, concatenations of six
    inputs) split the delegated graph, one partition per use. The graphs hold 4 of
    them, outside the rollout (2 gathers restoring the dropped dims, the long
    encoder's 2 uneven splits): at most 5 partitions (3 in the paper's model's
    files); one in the rollout would add one per step (138 before the tap-product
    graph avoided them)."""
    from ai_edge_litert.interpreter import Interpreter
    for name in ("forecast_int8.tflite", "stream_int8.tflite"):
        interpreter = Interpreter(model_path=os.path.join(exports["litert"], name),
                                  num_threads=1)
        interpreter.allocate_tensors()  # the delegate's partitions exist from here on
        ops = interpreter._get_ops_details()
        assert 1 <= sum(op["op_name"] == "DELEGATE" for op in ops) <= 5, name
        assert sum(op["op_name"] == "FULLY_CONNECTED" for op in ops) > 25  # unrolled steps


def test_litert_model_rejects_bad_input_naming_the_file(exports, recording):
    from cha_tf.litert import LiteRTModel
    path = os.path.join(exports["litert"], "forecast_fp32.tflite")
    model = LiteRTModel(path, num_threads=1)
    with pytest.raises(ValueError, match=r"forecast_fp32.tflite: seed must be \[batch, 50, "):
        model.forecast(recording[None, :40])
    bad = recording[None, :50].copy()
    bad[0, 3, 2] = np.nan
    with pytest.raises(ValueError, match="must be finite"):
        model.forecast(bad)
    with pytest.raises(ValueError, match="stream_step.. needs stream_"):
        model.stream_step(recording[:1], {})
    with pytest.raises(FileNotFoundError, match="no such LiteRT file"):
        LiteRTModel(path + ".missing")


def test_litert_export_never_overwrites_a_version(exports, tmp_path):
    base = os.path.dirname(exports["litert"])
    before = sorted(os.listdir(exports["litert"]))
    proc = run_script(["-m", "cha_tf.export", f"--model_dir={exports['run']}",
                       f"--export_dir={base}", "--format=litert", "--version=1",
                       "--litert_variants=fp32"], check=False)
    assert proc.returncode != 0 and "already exists" in proc.stderr
    assert sorted(os.listdir(exports["litert"])) == before
    proc = run_script(["-m", "cha_tf.export", f"--model_dir={exports['run']}",
                       f"--export_dir={tmp_path}", "--format=litert",
                       "--litert_variants=fp32,int4"], check=False)
    assert proc.returncode != 0 and "--litert_variants must be some of" in proc.stderr
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("backend", ["keras", "saved", "litert"])
def test_forecaster_matches_a_fresh_batch_1_forecast(exports, recording, backend):
    """Each push after the first 50 frames gives the fresh call's forecast on the
    last 50 frames (fp32, within 1e-5 of its scale), through all three backends."""
    import cha_tf
    path = {"keras": exports["run"], "saved": exports["saved"], "litert": exports["litert"]}
    forecaster = cha_tf.Forecaster.load(path[backend], variant="fp32")
    checked = 0
    for t, frame in enumerate(recording):
        forecast = forecaster.push(frame)
        if t < 49:
            assert forecast is None and not forecaster.ready
            continue
        if t in (49, 50, 77, 119):
            expected = _saved_forecast(exports["saved"], recording[None, t - 49:t + 1])[0]
            assert forecast.shape == expected.shape
            assert np.abs(forecast - expected).max() <= 1e-5 * max(1, np.abs(expected).max())
            checked += 1
    assert checked == 4 and forecaster.frames_kept == 120


def test_forecaster_at_50_hz_keeps_every_other_frame(exports, recording):
    import cha_tf
    at_25 = cha_tf.Forecaster.load(exports["run"])
    at_50 = cha_tf.Forecaster.load(exports["run"], input_fps=50)
    doubled = np.repeat(recording[:60], 2, axis=0)
    doubled[1::2] += 100.0  # the dropped frames: far off, must not matter
    out_25 = [at_25.push(f) for f in recording[:60]]
    out_50 = [at_50.push(f) for f in doubled]
    assert all(o is None for o in out_50[1::2])
    for a, b in zip(out_25[49:], out_50[98::2]):
        np.testing.assert_allclose(a, b, atol=1e-6)
    with pytest.raises(ValueError, match="input_fps must be 25 or 50"):
        cha_tf.Forecaster(at_25.backend, input_fps=30)


def test_forecaster_rejects_bad_frames_and_keeps_its_state(exports, recording):
    import cha_tf
    forecaster = cha_tf.Forecaster.load(exports["litert"], variant="fp32")
    for frame in recording[:50]:
        forecaster.push(frame)
    state = {k: v.copy() for k, v in forecaster.state.items()}
    with pytest.raises(ValueError, match=r"frame 50 \(0-based\) must hold"):
        forecaster.push(recording[50, :-1])
    bad = recording[50].copy()
    bad[0] = np.inf
    with pytest.raises(ValueError, match=r"frame 50 \(0-based\) must be finite"):
        forecaster.push(bad)
    assert all(np.array_equal(state[k], forecaster.state[k]) for k in state)
    forecaster.reset()
    assert forecaster.push(recording[0]) is None and forecaster.frames_seen == 1
    with pytest.raises(FileNotFoundError, match="without stream_float16.tflite"):
        cha_tf.Forecaster.load(exports["litert"], variant="float16")


def test_latency_benchmark_times_each_graph_in_its_own_process(exports, tmp_path):
    """benchmarks/latency.py on the tiny run's LiteRT export (found, not rewritten)."""
    import shutil
    export_dir = tmp_path / "exports"
    shutil.copytree(exports["litert"], export_dir / "litert" / "1")
    out = tmp_path / "latency.json"
    proc = run_script(["benchmarks/latency.py", f"--model_dir={exports['run']}",
                       f"--export_dir={export_dir}", f"--output_json={out}", "--runs=3",
                       "--batch64_runs=1", "--stream_frames=4", "--threads=1",
                       "--graphs=litert_int8,stream_litert_fp32,keras"])
    assert "exported" not in proc.stdout  # the existing export was reused
    result = json.loads(out.read_text())
    graphs = {g["graph"]: g for g in result["graphs"]}
    assert set(graphs) == {"litert_int8", "stream_litert_fp32", "keras"}
    assert graphs["litert_int8"]["batch1"]["count"] == 3
    assert graphs["litert_int8"]["batch64_samples_per_s"] > 0
    assert graphs["stream_litert_fp32"]["per_frame"]["count"] == 4
    assert all(g["peak_rss_mb"] > 10 for g in graphs.values())
    assert result["threads"] == 1 and result["machine"]["cores"] >= 1
    assert result["file_bytes"]["forecast_int8.tflite"] > 0
    bad = run_script(["benchmarks/latency.py", "--graphs=keras,tpu"], check=False)
    assert bad.returncode != 0 and "--graphs: unknown tpu" in bad.stderr


def test_ab_script_alternates_files_in_one_process(exports, tmp_path):
    """benchmarks/litert_ab.py: forecast and stream files timed in turn, medians
    relative to the first file; fewer than two files is a usage error."""
    folder = exports["litert"]
    files = [os.path.join(folder, n) for n in ("forecast_fp32.tflite", "forecast_int8.tflite",
                                               "stream_int8.tflite")]
    out = tmp_path / "ab.json"
    proc = run_script(["benchmarks/litert_ab.py", f"--files={','.join(files)}", "--rounds=2",
                       "--calls=2", "--threads=1", f"--output_json={out}"])
    result = json.loads(out.read_text())
    assert [r["file"] for r in result["results"]] == files
    assert all(r["count"] == 4 and r["median_ms"] > 0 for r in result["results"])
    assert result["results"][0]["median_over_first"] == 1.0
    assert result["machine"]["cores"] >= 1 and "1.000x the first" in proc.stdout
    bad = run_script(["benchmarks/litert_ab.py", f"--files={files[0]}"], check=False)
    assert bad.returncode != 0 and "two or more" in bad.stderr


def test_parity_script_compares_outputs_and_errors(exports, tmp_path):
    out = tmp_path / "parity.json"
    proc = run_script(["benchmarks/litert_parity.py", f"--saved_model={exports['saved']}",
                       f"--litert_dir={exports['litert']}", f"--output_json={out}"])
    result = json.loads(out.read_text())
    assert result["fp32"]["max_abs_diff"] <= 1e-4
    assert result["int8"]["max_abs_diff"] > result["fp32"]["max_abs_diff"]
    assert len(result["int8"]["change"]) == len(result["horizons_ms"]) == 8
    assert "float16" not in result and "LiteRT int8" in proc.stdout


def test_eval_scores_a_litert_file(exports):
    proc = run_script(["eval.py", f"--litert={exports['litert']}/forecast_int8.tflite"])
    assert "CHA (LiteRT int8" in proc.stdout and "walking" in proc.stdout.lower()
    bad = run_script(["eval.py", f"--litert={exports['litert']}/forecast_int8.tflite",
                      f"--model_dir={exports['run']}"], check=False)
    assert bad.returncode != 0 and "give exactly one of" in bad.stderr
