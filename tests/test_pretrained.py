import glob
import json
import os

import numpy as np
import pytest

from conftest import ROOT, run_script


def test_record_path_and_last_checkpoint(tmp_path, monkeypatch):
    """Records name a path inside the working directory relatively, one outside
    it absolutely; the last checkpoint of an average is the highest step, not the last named."""
    from cha_tf import run_config
    monkeypatch.chdir(tmp_path)
    assert run_config.record_path(str(tmp_path / "runs" / "a")) == os.path.join("runs", "a")
    assert run_config.record_path("runs/a") == os.path.join("runs", "a")
    outside = os.path.dirname(str(tmp_path))
    assert run_config.record_path(os.path.join(outside, "b")) == os.path.join(outside, "b")
    assert run_config.record_path(outside) == outside  # ".." itself
    assert run_config.record_path(outside, root=outside) == "."
    assert run_config.last_checkpoint(["r/ckpt-12", "r/ckpt-6", "r/ckpt-100"]) == "r/ckpt-100"
    with pytest.raises(ValueError, match="no checkpoint"):
        run_config.last_checkpoint([])


def test_pretrained_round_trip_and_refusals(tiny_run, tmp_path):
    from cha_tf import loading, pretrained
    from cha_tf.predictors import keras_predictor
    model, stats, config, _ = loading.load_run(tiny_run)
    out = str(tmp_path / "pre")
    run_script(["-m", "cha_tf.pretrained", f"--model_dir={tiny_run}", f"--output_dir={out}"])
    assert pretrained.is_pretrained(out)
    stored = _stored_arrays(os.path.join(out, pretrained.WEIGHTS_FILE))
    assert {a.dtype for a in stored} == {np.dtype("float16")}
    assert len(stored) == len(model.weights)
    loaded, loaded_stats, loaded_config, path = loading.load_run(out)
    assert loaded_stats == stats and loaded_config["model"] == model.get_config()
    for a, b in zip(model.weights, loaded.weights):  # float16-rounded copies
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-3, atol=1e-4)
    x = np.random.RandomState(0).normal(size=(2, 50, model.num_dims)).astype("float32")
    assert np.max(np.abs(keras_predictor(loaded)(x) - keras_predictor(model)(x))) < 0.02
    # The pretrained folder evaluates and exports like a run directory.
    j = str(tmp_path / "e.json")
    run_script(["eval.py", f"--model_dir={out}", f"--output_json={j}"])
    assert json.load(open(j))["model"].startswith("CHA (pre")
    with pytest.raises(FileExistsError):
        pretrained.save_pretrained(model, stats, config, out)
    with pytest.raises(ValueError, match="pretrained folder"):
        loading.load_run(out, checkpoint=5)
    # Weights that do not match the config are refused by name.
    broken = str(tmp_path / "broken")
    os.makedirs(broken)
    for name in ("config.json", "stats.json"):
        with open(os.path.join(out, name)) as src, open(os.path.join(broken, name), "w") as dst:
            dst.write(src.read())
    # A legacy weights.npz folder (written before 2026-12-21) missing one array:
    arrays = {pretrained.weight_key(v): np.asarray(v.numpy(), np.float16) for v in loaded.weights}
    np.savez(os.path.join(broken, pretrained.LEGACY_WEIGHTS_FILE),
             **{k: arrays[k] for k in list(arrays)[1:]})
    with pytest.raises(ValueError, match="missing"):
        loading.load_run(broken)
    # A complete legacy folder loads to the same weights as the Keras-format one.
    np.savez(os.path.join(broken, pretrained.LEGACY_WEIGHTS_FILE), **arrays)
    legacy = loading.load_run(broken)[0]
    for a, b in zip(loaded.weights, legacy.weights):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The Keras-format folder loads with plain Keras, and with one call.
    import keras
    from cha_tf.model import CHA
    plain = CHA.from_config(loaded_config["model"])
    plain.build((None, plain.observed_frames, plain.num_dims))
    plain.load_weights(os.path.join(out, "model.weights.h5"))
    preset_model, preset_stats = pretrained.load_preset(out)
    assert preset_stats.to_dict() == stats
    for a, b, c in zip(loaded.weights, plain.weights, preset_model.weights):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    assert isinstance(plain, keras.Model)


def _stored_arrays(h5_file):
    """The arrays of a Keras weights file, in file order."""
    import h5py
    arrays = []
    with h5py.File(h5_file) as f:
        f.visititems(lambda name, obj: arrays.append(obj[()]) if isinstance(obj, h5py.Dataset)
                     else None)
    return arrays


PUBLISHED = sorted(glob.glob(os.path.join(ROOT, "pretrained", "*", "eval_srnn8.json")))


@pytest.mark.realdata
@pytest.mark.parametrize("result_file", PUBLISHED, ids=lambda p: os.path.basename(os.path.dirname(p)))
def test_pretrained_weights_reproduce_published_results(result_file):
    """#9: the shipped weights give the shipped numbers on the real data (within 0.005)."""
    import data_utils
    from cha_tf import loading
    from cha_tf.predictors import keras_predictor
    folder = os.path.dirname(result_file)
    model, stats, config, _ = loading.load_run(folder)
    name = config["flags"]["dataset"]
    archive = os.path.join(os.environ["CHA_DATA_DIR"],
                           {"h36m": "h3.6m.zip", "cmu": "cmu_mocap.zip"}[name])
    if not os.path.exists(archive):
        pytest.skip(f"{archive} not found")
    dataset = data_utils.load_dataset(name, archive, stats=data_utils.NormStats.from_dict(stats))
    got = data_utils.evaluate(keras_predictor(model), dataset, model_name="pretrained")
    want = json.load(open(result_file))
    assert sorted(got["actions"]) == sorted(want["actions"])
    for action, row in want["actions"].items():
        np.testing.assert_allclose(got["actions"][action]["mean"], row["mean"], atol=0.005,
                                   err_msg=f"{folder}: {action}")
    np.testing.assert_allclose(got["average"]["mean"], want["average"]["mean"], atol=0.005)
    zero_velocity = want["baselines"]["zero_velocity"]["average"]["mean"] if "baselines" in want else None
    if zero_velocity and name == "h36m":  # the first target of #9
        assert all(a < b for a, b in zip(want["average"]["mean"], zero_velocity))


def test_pretrained_folder_and_eval_choose_the_compute_precision(tiny_run, tmp_path):
    """A folder can serve its weights in another precision than they trained in
    (bf16-trained weights in float32, say), and eval.py --precision overrides either."""
    from cha_tf import loading, run_config
    out = str(tmp_path / "pre_bf16")
    run_script(["-m", "cha_tf.pretrained", f"--model_dir={tiny_run}", f"--output_dir={out}",
                "--precision=mixed_bfloat16"])
    config = run_config.read_run_config(out)
    assert config["model"]["precision"] == "mixed_bfloat16"
    assert config["pretrained"]["trained_precision"] == "float32"
    model, _, _, _ = loading.load_run(out)
    assert model.precision == "mixed_bfloat16"
    results = {}
    for flags in ([], ["--precision=float32"]):
        j = str(tmp_path / f"e{len(flags)}.json")
        run_script(["eval.py", f"--model_dir={out}", f"--output_json={j}"] + flags)
        results[len(flags)] = json.load(open(j))
    assert results[0]["model"].endswith(", float16, mixed_bfloat16 compute)")
    assert results[1]["model"].endswith(", float16)")
    bf16, fp32 = results[0]["average"]["mean"], results[1]["average"]["mean"]
    assert bf16 != fp32 and np.allclose(bf16, fp32, atol=0.05)
    bad = run_script(["eval.py", "--baseline=zero_velocity", "--dataset=synthetic",
                      "--precision=float32"], check=False)
    assert bad.returncode != 0 and "--precision needs --model_dir" in bad.stderr


def test_checkpoint_averaging_is_the_mean_of_the_weights(tiny_run, tmp_path):
    """Stochastic weight averaging: --checkpoint=A,B writes the element-wise mean
    of the two checkpoints' weights, names them in its record, and refuses bad lists."""
    from cha_tf import loading, pretrained, run_config
    first, _, _, _ = loading.load_run(tiny_run, 6)
    last, _, _, _ = loading.load_run(tiny_run, 12)
    want = {pretrained.weight_key(a): (np.asarray(a, np.float64) + np.asarray(b, np.float64)) / 2
            for a, b in zip(first.weights, last.weights)}
    assert any(np.abs(np.asarray(a) - np.asarray(b)).max() > 1e-4
               for a, b in zip(first.weights, last.weights))  # two different points
    model, _, _, paths = loading.average_checkpoints(tiny_run, [12, 6])
    assert [run_config.checkpoint_step(p) for p in paths] == [12, 6]
    for v in model.weights:
        np.testing.assert_allclose(np.asarray(v), want[pretrained.weight_key(v)], rtol=1e-6,
                                   atol=1e-7)

    out = str(tmp_path / "swa")
    run_script(["-m", "cha_tf.pretrained", f"--model_dir={tiny_run}", "--checkpoint=6,12",
                f"--output_dir={out}", "--dtype=float32"])
    config = run_config.read_run_config(out)
    source = config["pretrained"]["source"]
    assert [os.path.basename(p) for p in source["averaged_checkpoints"]] == ["ckpt-6", "ckpt-12"]
    # The run is outside the working directory: recorded by absolute path, not "../".
    assert source["checkpoint"] == run_config.checkpoint_path(os.path.abspath(tiny_run), 12)
    assert all(p.startswith(os.path.abspath(tiny_run) + os.sep)
               for p in source["averaged_checkpoints"])
    stored, _ = pretrained.load_preset(out)  # the folder's float32 arrays, read back
    for v in stored.weights:
        np.testing.assert_allclose(np.asarray(v), want[pretrained.weight_key(v)], rtol=1e-6,
                                   atol=1e-7)
    j = str(tmp_path / "e.json")
    run_script(["eval.py", f"--model_dir={out}", f"--output_json={j}"])
    assert "mean of 2 checkpoints up to ckpt-12" in json.load(open(j))["model"]

    for bad, message in (("6,6", "more than once"), ("6,99", "available steps"),
                         ("6,last", "is neither a step number nor a range")):
        target = str(tmp_path / f"bad_{bad.replace(',', '_')}")
        proc = run_script(["-m", "cha_tf.pretrained", f"--model_dir={tiny_run}",
                           f"--checkpoint={bad}", f"--output_dir={target}"], check=False)
        assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-500:]
        assert not os.path.exists(target)
    with pytest.raises(ValueError, match="pretrained folder"):
        loading.average_checkpoints(out, [6, 12])
    with pytest.raises(ValueError, match="at least two"):
        loading.average_checkpoints(tiny_run, [6])
    # load_run serves one checkpoint: a list is refused, a range of one step is that step.
    with pytest.raises(ValueError, match="names 2 steps, a weight average"):
        loading.load_run(tiny_run, "6,12")
    assert loading.load_run(tiny_run, "7-12")[3].endswith("ckpt-12")
