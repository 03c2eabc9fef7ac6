import numpy as np
import pytest

from data_utils.normalization import NormStats, compute_stats


def _data():
    rng = np.random.RandomState(0)
    a = rng.normal(size=(100, 6))
    a[:, 2] = 3.0  # constant -> dropped
    a[:, 4] = 1.0 + 1e-6 * rng.normal(size=100)  # below threshold -> dropped
    return [a[:60], a[60:]]


def test_stats_drop_constant_dims():
    s = compute_stats(_data(), "test")
    assert s.used_dims.tolist() == [0, 1, 3, 5]
    assert s.std[2] == 1.0 and s.std[4] == 1.0


def test_round_trip_restores_dropped_dims_to_mean(tmp_path):
    seqs = _data()
    s = compute_stats(seqs, "test")
    raw = seqs[1]
    norm = s.normalize(raw)
    assert norm.shape == (40, 4) and norm.dtype == np.float32
    back = s.unnormalize(norm)
    np.testing.assert_allclose(back[:, s.used_dims], raw[:, s.used_dims], atol=1e-5)
    np.testing.assert_allclose(back[:, 2], 3.0)
    np.testing.assert_allclose(back[:, 4], s.mean[4])
    s.save(str(tmp_path / "stats.json"))
    s2 = NormStats.load(str(tmp_path / "stats.json"))
    np.testing.assert_array_equal(s2.mean, s.mean)
    np.testing.assert_array_equal(s2.used_dims, s.used_dims)


def test_wrong_dims_are_clear_errors(tmp_path):
    s = compute_stats(_data(), "test")
    with pytest.raises(ValueError, match="frames have 5 dims"):
        s.normalize(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="normalised frames have 6 dims"):
        s.unnormalize(np.zeros((3, 6)))
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        NormStats.load(str(tmp_path / "bad.json"))


def test_file_weighting_counts_every_file_alike(tmp_path):
    """stats_weighting="file": the mean of the files' means, and the variance the
    mean over files of each one's squared deviation from it; "frame" is the plain
    mean over all frames (a long file dominates)."""
    rng = np.random.RandomState(0)
    long_file = rng.normal(5.0, 1.0, size=(900, 3))
    short_file = rng.normal(-5.0, 2.0, size=(100, 3))
    files = [long_file, short_file]
    frame = compute_stats(files, "h36m")
    by_file = compute_stats(files, "h36m", weighting="file")
    np.testing.assert_allclose(frame.mean, np.concatenate(files).mean(axis=0))
    mean = (long_file.mean(axis=0) + short_file.mean(axis=0)) / 2
    np.testing.assert_allclose(by_file.mean, mean)
    var = (((long_file - mean) ** 2).mean(axis=0) + ((short_file - mean) ** 2).mean(axis=0)) / 2
    np.testing.assert_allclose(by_file.std, np.sqrt(var))
    assert np.all(frame.mean > 3.5) and np.all(np.abs(by_file.mean) < 0.5)
    # Equal-length files weigh the same either way.
    equal = [long_file[:100], short_file]
    np.testing.assert_allclose(compute_stats(equal, "h36m", weighting="file").std,
                               compute_stats(equal, "h36m").std)
    # The record keeps the weighting (frame-weighted records are as before).
    assert "weighting" not in frame.to_dict()
    by_file.save(str(tmp_path / "stats.json"))
    assert NormStats.load(str(tmp_path / "stats.json")).weighting == "file"
    with pytest.raises(ValueError, match="weighting must be one of frame, file"):
        compute_stats(files, "h36m", weighting="clip")


def test_load_dataset_passes_the_weighting_on():
    import data_utils
    ds = data_utils.load_dataset("synthetic", actions="walking", stats_weighting="file")
    assert ds.stats.weighting == "file"
    with pytest.raises(ValueError, match="stats_weighting='clip': expected one of frame, file"):
        data_utils.load_dataset("synthetic", stats_weighting="clip")
