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
