import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import run_script

CLIENT = r"""
import json, sys
import numpy as np
import tensorflow as tf
assert "cha_tf" not in sys.modules
path, seed_file, out_file = sys.argv[1:4]
loaded = tf.saved_model.load(path)
fn = loaded.signatures["serving_default"]
seed = np.load(seed_file)
out = fn(seed=tf.constant(seed))["prediction"].numpy()
np.save(out_file, out)
meta = {"dataset": loaded.dataset.numpy().decode(), "horizon": int(loaded.horizon.numpy()),
        "frame_rate_hz": float(loaded.frame_rate_hz.numpy()),
        "outputs": list(fn.structured_outputs)}
try:
    fn(seed=tf.constant(seed[:, :40]))
    meta["bad_shape_error"] = None
except Exception as e:
    meta["bad_shape_error"] = str(e)
print(json.dumps(meta))
"""


def test_export_serves_raw_frames_like_the_keras_model(tiny_run, tmp_path):
    base = str(tmp_path / "export")
    run_script(["-m", "cha_tf.export", f"--model_dir={tiny_run}", f"--export_dir={base}"])
    path = os.path.join(base, "1")
    assert os.path.isfile(os.path.join(path, "saved_model.pb"))
    assert sorted(os.listdir(base)) == ["1"]  # no temporary leftovers

    from cha_tf import export, loading
    from cha_tf.predictors import keras_predictor
    model, stats, _, _ = loading.load_run(tiny_run)
    rng = np.random.RandomState(0)
    mean, std = np.float32(stats["mean"]), np.float32(stats["std"])
    used = np.array(stats["used_dims"])
    seed = (mean + std * rng.normal(size=(3, 50, len(mean)))).astype(np.float32)
    normalised = (seed[..., used] - mean[used]) / std[used]
    pred = keras_predictor(model)(normalised)
    expected = np.broadcast_to(mean, (3, 25, len(mean))).copy()
    dropped = np.setdiff1d(np.arange(len(mean)), used)
    expected[..., used] = pred * std[used] + mean[used]

    np.save(tmp_path / "seed.npy", seed)
    proc = subprocess.run([sys.executable, "-c", CLIENT, path, str(tmp_path / "seed.npy"),
                           str(tmp_path / "out.npy")], capture_output=True, text=True,
                          timeout=300, cwd=str(tmp_path), env=dict(os.environ, PYTHONPATH=""))
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = json.loads(proc.stdout.strip().splitlines()[-1])
    out = np.load(tmp_path / "out.npy")
    assert out.shape == (3, 25, len(mean))
    assert np.max(np.abs(out - expected)) < 1e-5
    np.testing.assert_allclose(out[..., dropped], np.broadcast_to(mean[dropped], out[..., dropped].shape))
    assert meta["dataset"] == "synthetic" and meta["horizon"] == 25 and meta["frame_rate_hz"] == 25.0
    assert meta["outputs"] == ["prediction"]
    assert "wrong number of frames" in meta["bad_shape_error"]

    # The next export takes version 2; an explicit existing version is refused.
    run_script(["-m", "cha_tf.export", f"--model_dir={tiny_run}", f"--export_dir={base}"])
    assert sorted(os.listdir(base)) == ["1", "2"]
    before = os.path.getmtime(os.path.join(path, "saved_model.pb"))
    proc = run_script(["-m", "cha_tf.export", f"--model_dir={tiny_run}", f"--export_dir={base}",
                       "--version=1"], check=False)
    assert proc.returncode != 0 and "already exists" in proc.stderr
    # A weight average exports like one checkpoint (every --checkpoint eval.py takes),
    # into the next free version; the existing ones are untouched.
    run_script(["-m", "cha_tf.export", f"--model_dir={tiny_run}", f"--export_dir={base}",
                "--checkpoint=6,12"])
    assert sorted(os.listdir(base)) == ["1", "2", "3"]
    averaged = export.read_metadata(os.path.join(base, "3"))["averaged_checkpoints"]
    assert [os.path.basename(p) for p in averaged] == ["ckpt-6", "ckpt-12"]
    assert os.path.getmtime(os.path.join(path, "saved_model.pb")) == before

    cli = shutil.which("saved_model_cli") or os.path.join(os.path.dirname(sys.executable), "saved_model_cli")
    if os.path.exists(cli):
        show = subprocess.run([cli, "show", "--dir", path, "--tag_set", "serve",
                               "--signature_def", "serving_default"], capture_output=True, text=True)
        assert "(-1, 50, 99)" in show.stdout and "prediction" in show.stdout


def test_failed_export_leaves_no_version(tiny_run, tmp_path, monkeypatch):
    import tensorflow as tf
    from cha_tf import export
    base = str(tmp_path / "export")

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(tf.saved_model, "save", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        export.export_run(tiny_run, base)
    assert os.listdir(base) == []


def test_saved_model_predictor_matches_keras(tiny_run, tmp_path):
    from cha_tf import export, loading
    from cha_tf.predictors import keras_predictor, saved_model_predictor
    model, stats, config, _ = loading.load_run(tiny_run)
    path = export.export_model(model, stats, "synthetic", str(tmp_path / "e"))
    x = np.random.RandomState(1).normal(size=(4, 50, model.num_dims)).astype(np.float32)
    a = keras_predictor(model)(x)
    b = saved_model_predictor(path)(x)
    assert np.max(np.abs(a - b)) < 1e-5
    assert export.read_metadata(path)["stats"]["used_dims"] == stats["used_dims"]


def test_xla_and_bf16_exports(tiny_run, tmp_path):
    """--jit_compile serves the same function; --precision=mixed_bfloat16 a close one."""
    from cha_tf import export, loading
    from cha_tf.predictors import keras_predictor, saved_model_predictor
    model, _, _, _ = loading.load_run(tiny_run)
    x = np.random.RandomState(2).normal(size=(3, 50, model.num_dims)).astype(np.float32)
    want = keras_predictor(model)(x)
    base = str(tmp_path / "e")
    xla = export.export_run(tiny_run, base, jit_compile=True)
    assert export.read_metadata(xla)["jit_compile"] is True
    assert np.max(np.abs(saved_model_predictor(xla)(x) - want)) < 1e-5
    bf16 = export.export_run(tiny_run, base, precision="mixed_bfloat16")
    assert export.read_metadata(bf16)["model_config"]["precision"] == "mixed_bfloat16"
    err = np.max(np.abs(saved_model_predictor(bf16)(x) - want))
    assert 0 < err < 0.1 * np.max(np.abs(want - x[:, -1:])) + 0.05
    with pytest.raises(ValueError, match="model_overrides"):
        loading.load_run(tiny_run, model_overrides={"filters": (1, 1, 1)})
    per_node, _, _, _ = loading.load_run(
        tiny_run, model_overrides={"inference_implementations": ["per_node"] * 3})
    assert per_node.long_encoder.h2.inference_implementation == "per_node"
    assert np.max(np.abs(keras_predictor(per_node)(x) - want)) < 1e-5
