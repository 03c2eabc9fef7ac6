import logging
import os
import time
import zipfile

import numpy as np
import pytest

import data_utils
from data_utils.io import DataError, MotionSource, read_motion


def _write(path, rows):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        for r in rows:
            f.write(",".join(str(v) for v in r) + "\n")


def _tiny_h36m(root, frames=400, seed=0):
    """A full H3.6M-layout tree for one action from the synthetic generator."""
    from data_utils.synthetic import write_synthetic
    return write_synthetic(str(root), seed=seed, num_frames=frames, marker=False)


def test_folder_and_zip_read_the_same(tmp_path):
    top = _tiny_h36m(tmp_path / "d")
    archive = tmp_path / "h3.6m.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for dirpath, _, files in os.walk(top):
            for fn in files:
                full = os.path.join(dirpath, fn)
                z.write(full, os.path.relpath(full, tmp_path / "d"))
    a = data_utils.load_dataset("h36m", str(top), actions="walking", cache_dir="")
    b = data_utils.load_dataset("h36m", str(archive), actions="walking", cache_dir="")
    c = data_utils.load_dataset("h36m", str(tmp_path / "d"), actions="walking", cache_dir="")
    assert len(a.train_sequences) == len(b.train_sequences) == len(c.train_sequences) == 12
    for x, y in zip(a.train_sequences, b.train_sequences):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.test["walking"].observed, b.test["walking"].observed)


def test_missing_file_is_warned_recorded_and_skipped(tmp_path, caplog):
    top = _tiny_h36m(tmp_path)
    os.remove(os.path.join(top, "dataset", "S5", "eating_2.txt"))
    os.remove(os.path.join(top, "dataset", "S8", "walking_1.txt"))
    with caplog.at_level(logging.WARNING, logger="data_utils"):
        ds = data_utils.load_dataset("h36m", top, actions="walking,eating", cache_dir="")
    assert "eating" not in ds.test and "walking" in ds.test
    assert "eating_2.txt" in ds.skipped["eating"]
    assert "h3.6m/dataset/S8/walking_1.txt" in ds.missing_files
    assert "h3.6m/dataset/S5/eating_2.txt" in ds.missing_files
    assert any("S8/walking_1.txt" in r.getMessage() for r in caplog.records)
    # The training side of the cut: walking has one of its 12 training files fewer.
    frames = {a: sum(len(x) for n, x in zip(ds.train_names, ds.train_sequences) if f"/{a}_" in n)
              for a in ("walking", "eating")}
    assert ds.train_coverage == {"walking": {"files": 11, "expected": 12, "frames": frames["walking"]},
                                 "eating": {"files": 12, "expected": 12, "frames": frames["eating"]}}
    assert frames["walking"] > 0 and list(ds.short_training_actions()) == ["walking"]
    result = data_utils.evaluate(data_utils.zero_velocity_predictor, ds, with_mpjpe=False)
    assert "eating" in result["skipped"] and "h3.6m/dataset/S8/walking_1.txt" in result[
        "missing_files"]


def test_path_without_expected_files_is_an_error(tmp_path):
    _write(str(tmp_path / "unrelated" / "notes.txt"), [[1, 2, 3]])
    with pytest.raises(DataError, match="none of the expected h36m files"):
        data_utils.load_dataset("h36m", str(tmp_path), cache_dir="")
    with pytest.raises(DataError, match="does not exist"):
        data_utils.load_dataset("h36m", str(tmp_path / "nope"), cache_dir="")


@pytest.mark.parametrize("bad_line, message", [
    ("1.0,2.0", "line 3: expected 99 comma-separated values, found 2"),
    (",".join(["0.5"] * 98 + ["abc"]), "line 3: non-numeric value 'abc'"),
    (",".join(["0.5"] * 98 + ["nan"]), "line 3: non-finite value"),
    (",".join(["inf"] + ["0.5"] * 98), "line 3: non-finite value"),
])
def test_malformed_lines_name_file_and_line(tmp_path, bad_line, message):
    path = tmp_path / "h3.6m" / "dataset" / "S1" / "walking_1.txt"
    good = ",".join(["0.1"] * 99)
    os.makedirs(path.parent)
    path.write_text("\n".join([good, good, bad_line, good]) + "\n")
    src = MotionSource(str(tmp_path), "h3.6m")
    name = src.locate("dataset/S1/walking_1.txt")
    with pytest.raises(DataError) as e:
        read_motion(src, name, 99, cache_dir="")
    assert message in str(e.value) and "walking_1.txt" in str(e.value)


def test_cache_is_used_and_invalidated_when_source_changes(tmp_path):
    path = tmp_path / "h3.6m" / "dataset" / "S1" / "walking_1.txt"
    _write(str(path), [[0.1] * 99, [0.2] * 99])
    cache = tmp_path / "cache"
    src = MotionSource(str(tmp_path), "h3.6m")
    name = src.locate("dataset/S1/walking_1.txt")
    a = read_motion(src, name, 99, cache_dir=str(cache))
    assert len(list((cache / "parsed").iterdir())) == 1
    np.testing.assert_array_equal(read_motion(src, name, 99, cache_dir=str(cache)), a)
    time.sleep(0.01)
    _write(str(path), [[0.3] * 99, [0.4] * 99, [0.5] * 99])
    b = read_motion(MotionSource(str(tmp_path), "h3.6m"), name, 99, cache_dir=str(cache))
    assert b.shape == (3, 99) and b[0, 0] == 0.3


@pytest.mark.realdata
def test_real_h36m_loads_in_seconds_and_has_54_dims(h36m_zip):
    t = time.time()
    data_utils.load_dataset("h36m", h36m_zip)  # fills the cache
    t = time.time()
    ds = data_utils.load_dataset("h36m", h36m_zip)
    assert time.time() - t < 20
    assert ds.stats.num_used_dims == 54
    assert sorted(ds.skipped) == ["directions", "discussion", "sittingdown", "waiting"]
    assert len(ds.test) == 11
    assert "h3.6m/dataset/S7/smoking_1.txt" in ds.missing_files


@pytest.mark.realdata
def test_real_cmu_has_70_dims(cmu_zip):
    ds = data_utils.load_dataset("cmu", cmu_zip)
    assert ds.stats.num_used_dims == 70
    assert sorted(ds.skipped) == ["basketball_signal", "directing_traffic"]
    assert "washwindow" in ds.test


@pytest.mark.realdata
def test_real_validation_splits(h36m_zip, cmu_zip):
    h36m = data_utils.load_dataset("h36m", h36m_zip, validation="S11", validation_protocol="256")
    assert sorted(h36m.validation_skipped) == ["sittingdown"]
    assert {w.observed.shape[0] for w in h36m.validation.values()} == {256}
    assert {w.observed.shape[0] for w in h36m.test.values()} == {8}
    assert "S11/sittingdown_1.txt" in h36m.validation_skipped["sittingdown"]
    assert len(h36m.validation) == 14 and len(h36m.test) == 11
    assert not [n for n in h36m.train_names if "/S11/" in n]
    # What the partial archive takes from training (README, the S11 run): smoking keeps
    # S1, S6 and S8 of five subjects; walking and eating are whole.
    short = h36m.short_training_actions()
    assert (short["smoking"]["files"], short["smoking"]["expected"]) == (6, 10)
    assert "walking" not in short and "eating" not in short
    assert h36m.train_coverage["smoking"]["frames"] < 0.6 * h36m.train_coverage["walking"]["frames"]
    cmu = data_utils.load_dataset("cmu", cmu_zip, validation="5", validation_protocol="256")
    assert {w.observed.shape[0] for w in cmu.validation.values()} == {256}
    # Trial 5 is absent for these two in this partial copy (washwindow has no training file).
    assert sorted(cmu.validation_skipped) == ["directing_traffic", "washwindow"]
    assert cmu.train_coverage["washwindow"] == {"files": 0, "expected": 4, "frames": 0}
    assert not [n for n in cmu.train_names if n.endswith("_5.txt")]


def _tiny_cmu(root, actions=("jumping", "running"), trials=(1, 2, 3, 4, 5), frames=300, seed=0):
    """A CMU-layout tree (117 columns) of smooth random motion."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] / 50.0
    for action in actions:
        for where in [f"train/{action}/{action}_{i}.txt" for i in trials] + [
                f"test/{action}/{action}_1.txt"]:
            phase, speed = rng.uniform(0, 6, 117), rng.uniform(0.5, 2, 117)
            _write(os.path.join(root, "cmu_mocap", where), 0.3 * np.sin(speed * t + phase))
    return os.path.join(root, "cmu_mocap")


def test_validation_subject_is_held_out_of_training_and_statistics(tmp_path):
    top = _tiny_h36m(tmp_path / "d")
    ds = data_utils.load_dataset("h36m", top, actions="walking,eating", cache_dir="",
                                 validation="S11")
    assert ds.validation_holdout == "S11" and set(ds.validation) == {"walking", "eating"}
    assert ds.train_names and not [n for n in ds.train_names if "/S11/" in n]
    assert len(ds.train_sequences) == 5 * 2 * 2
    assert sorted(ds.validation_names) == sorted(
        f"h3.6m/dataset/S11/{a}_{i}.txt" for a in ("walking", "eating") for i in (1, 2))
    # The held-out split can have its own draw: 256 windows beside 8 test windows.
    wide = data_utils.load_dataset("h36m", top, actions="walking,eating", cache_dir="",
                                   validation="S11", validation_protocol="256")
    assert wide.protocol == "srnn8" and wide.test["walking"].observed.shape[0] == 8
    assert wide.validation_protocol == "256" and wide.validation["walking"].observed.shape[0] == 256
    np.testing.assert_array_equal(wide.test["walking"].observed, ds.test["walking"].observed)
    np.testing.assert_array_equal(wide.stats.mean, ds.stats.mean)
    wide_result = data_utils.evaluate(data_utils.zero_velocity_predictor,
                                      wide.validation_split(), with_mpjpe=False)
    assert wide_result["protocol"] == "256"
    assert wide_result["actions"]["walking"]["num_windows"] == 256
    with pytest.raises(ValueError, match="unknown protocol '64'"):
        data_utils.load_dataset("h36m", top, actions="walking", cache_dir="", validation="S11",
                                validation_protocol="64")
    # The same as a download without S11 at all: statistics and test windows.
    import shutil
    shutil.rmtree(os.path.join(top, "dataset", "S11"))
    without = data_utils.load_dataset("h36m", top, actions="walking,eating", cache_dir="")
    np.testing.assert_array_equal(ds.stats.used_dims, without.stats.used_dims)
    np.testing.assert_allclose(ds.stats.unnormalize(ds.test["walking"].observed),
                               without.stats.unnormalize(without.test["walking"].observed))
    np.testing.assert_array_equal(ds.test["walking"].observed, without.test["walking"].observed)
    # Validation windows come from S11 with the test protocol's draw, not from S5.
    v = ds.validation["walking"]
    assert v.observed.shape == ds.test["walking"].observed.shape == (8, 50, ds.stats.num_used_dims)
    assert not np.allclose(v.observed, ds.test["walking"].observed)
    split = ds.validation_split()
    assert split.test is ds.validation and split.stats is ds.stats
    assert split.split == "validation" and split.protocol == ds.validation_protocol == "srnn8"
    assert split.validation_split() is split
    result = data_utils.evaluate(data_utils.zero_velocity_predictor, split, with_mpjpe=False)
    assert set(result["actions"]) == {"walking", "eating"}
    assert result["split"] == "validation" and result["holdout"] == "S11"
    assert "split" not in data_utils.evaluate(data_utils.zero_velocity_predictor, ds,
                                              with_mpjpe=False)
    plain = data_utils.load_dataset("h36m", str(tmp_path / "d" / "h3.6m"), actions="walking",
                                    cache_dir="")
    assert plain.validation_holdout is None and plain.validation == {}
    assert plain.validation_protocol is None and plain.split == "test"
    with pytest.raises(ValueError, match="no validation split"):
        plain.validation_split()
    # S11 is gone now: asking for it is an error that names what was looked for.
    with pytest.raises(DataError, match="--validation=S11: none of the held-out files.*S11"):
        data_utils.load_dataset("h36m", top, actions="walking", cache_dir="", validation="S11")


def test_second_train_phase_adds_the_odd_frames_and_nothing_else(tmp_path):
    top = _tiny_h36m(tmp_path / "d", frames=401)
    one = data_utils.load_dataset("h36m", top, actions="walking,eating", cache_dir="",
                                  validation="S11")
    two = data_utils.load_dataset("h36m", top, actions="walking,eating", cache_dir="",
                                  validation="S11", train_phases=2)
    assert one.train_phases == 1 and two.train_phases == 2
    assert len(two.train_sequences) == 2 * len(one.train_sequences) == 2 * len(one.train_names)
    assert two.train_names == one.train_names
    # Phase 0 of each file is the paper's sequence; phase 1 its odd 50 Hz frames.
    source = MotionSource(top, "h3.6m")
    raw = read_motion(source, source.locate("dataset/S1/walking_1.txt"), 99, "")
    assert one.train_names[0] == "h3.6m/dataset/S1/walking_1.txt"
    np.testing.assert_array_equal(two.train_sequences[0], one.train_sequences[0])
    np.testing.assert_allclose(two.stats.unnormalize(two.train_sequences[1]), raw[1::2],
                               atol=1e-5)
    assert len(two.train_sequences[0]) == 201 and len(two.train_sequences[1]) == 200
    for a, b in zip(one.train_sequences, two.train_sequences[::2]):
        np.testing.assert_array_equal(a, b)
    # Statistics, test and validation windows do not change.
    np.testing.assert_array_equal(two.stats.mean, one.stats.mean)
    np.testing.assert_array_equal(two.stats.used_dims, one.stats.used_dims)
    for split in ("test", "validation"):
        for a in ("walking", "eating"):
            np.testing.assert_array_equal(getattr(two, split)[a].observed,
                                          getattr(one, split)[a].observed)
    # Coverage counts the frames trained on: every other one, or all of them.
    assert one.train_coverage["walking"] == {"files": 10, "expected": 10, "frames": 10 * 201}
    assert two.train_coverage["walking"] == {"files": 10, "expected": 10, "frames": 10 * 401}
    with pytest.raises(ValueError, match="train_phases=3: expected one of 1, 2"):
        data_utils.load_dataset("h36m", top, actions="walking", cache_dir="", train_phases=3)


@pytest.mark.parametrize("dataset, spec, message", [
    ("h36m", "S5", "S5 is the test subject"),
    ("h36m", "S2", "one of the training subjects S1, S6, S7, S8, S9, S11"),
    ("synthetic", "eleven", "--validation='eleven'"),
    ("cmu", "S11", "a training trial number"),
    ("cmu", "0", "a training trial number"),
])
def test_bad_validation_specs_name_the_flag(dataset, spec, message):
    with pytest.raises(ValueError, match=message):
        data_utils.parse_validation(spec, dataset)


def test_validation_spec_forms():
    assert data_utils.parse_validation("S11", "h36m") == 11
    assert data_utils.parse_validation("s9", "synthetic") == 9
    assert data_utils.parse_validation("6", "h36m") == 6
    assert data_utils.parse_validation("5", "cmu") == 5
    assert data_utils.parse_validation(None, "cmu") is None
    assert data_utils.parse_validation("", "h36m") is None


def test_cmu_validation_trial_and_a_missing_one(tmp_path, caplog):
    top = _tiny_cmu(tmp_path)
    os.remove(os.path.join(top, "train", "running", "running_5.txt"))
    with caplog.at_level(logging.WARNING, logger="data_utils"):
        ds = data_utils.load_dataset("cmu", top, cache_dir="", actions="jumping,running",
                                     validation="5")
    assert ds.validation_holdout == "trial 5"
    assert not [n for n in ds.train_names if n.endswith("_5.txt")]
    assert len(ds.train_names) == 8 and set(ds.test) == {"jumping", "running"}
    assert set(ds.validation) == {"jumping"}
    assert ds.validation["jumping"].observed.shape == ds.test["jumping"].observed.shape
    assert "cmu_mocap/train/running/running_5.txt missing" in ds.validation_skipped["running"]
    assert "cmu_mocap/train/running/running_5.txt" in ds.missing_files
    # Held-out trials are not expected in training: nothing is short of training files.
    assert {a: (c["files"], c["expected"]) for a, c in ds.train_coverage.items()} == {
        "jumping": (4, 4), "running": (4, 4)}
    assert ds.short_training_actions() == {}
    result = data_utils.evaluate(data_utils.zero_velocity_predictor, ds.validation_split(),
                                 with_mpjpe=False)
    assert list(result["actions"]) == ["jumping"] and "running" in result["skipped"]
