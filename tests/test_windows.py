import os

import numpy as np
import pytest

from data_utils.windows import TrainWindowSampler, cmu_test_starts, h36m_test_starts


def test_h36m_seed_draw_alternates_subactions():
    starts = h36m_test_starts(1000, 800, "srnn8")
    rng = np.random.RandomState(1234567890)
    expected = []
    for i in range(8):
        T = 1000 if i % 2 == 0 else 800
        expected.append((i % 2 + 1, rng.randint(16, T - 150)))
    assert starts == expected
    assert len(h36m_test_starts(1000, 800, "256")) == 256
    assert h36m_test_starts(1000, 800, "256")[:8] == expected  # same stream, extended


def test_cmu_seed_draw():
    rng = np.random.RandomState(1234567890)
    assert cmu_test_starts(500) == [rng.randint(0, 500 - 75) for _ in range(8)]
    with pytest.raises(ValueError, match="unknown protocol"):
        cmu_test_starts(500, "srnn9")


def test_sampler_is_reproducible_and_resumable():
    seqs = [np.arange(i * 1000, i * 1000 + 200 * 3, dtype=np.float32).reshape(200, 3)
            for i in range(4)]
    a = TrainWindowSampler(seqs, seed=7)
    stream = [a.next_batch(5) for _ in range(6)]
    b = TrainWindowSampler(seqs, seed=7)
    for _ in range(3):
        b.next_batch(5)
    state = b.get_state()
    c = TrainWindowSampler(seqs, seed=7)
    c.set_state(state)
    for k in range(3, 6):
        np.testing.assert_array_equal(c.next_batch(5), stream[k])
    # Windows are contiguous slices of one sequence.
    w = stream[0]
    assert w.shape == (5, 75, 3)
    np.testing.assert_array_equal(np.diff(w[:, :, 0], axis=1), 3.0)
    assert not np.array_equal(TrainWindowSampler(seqs, seed=8).batch_at(0, 5), stream[0])
    with pytest.raises(ValueError, match="seed"):
        TrainWindowSampler(seqs, seed=9).set_state(state)


def test_all_protocol_takes_every_window_in_file_order():
    from data_utils.windows import ALL_STRIDE
    assert ALL_STRIDE == 1
    starts = h36m_test_starts(200, 180, "all")
    assert starts[:2] == [(1, 0), (1, 1)] and starts[125:127] == [(1, 125), (2, 0)]
    assert len(starts) == (200 - 74) + (180 - 74) and starts[-1] == (2, 105)
    assert cmu_test_starts(100, "all") == list(range(26))
    assert cmu_test_starts(75, "all") == [0]


def test_all_protocol_scores_every_window_of_the_dataset(synthetic_dataset):
    import data_utils
    from data_utils.synthetic import synthetic_root
    from data_utils import h36m
    ds = data_utils.load_dataset("synthetic", actions="walking", protocol="all",
                                 stats=synthetic_dataset.stats, load_train=False)
    tw = ds.test["walking"]
    lengths = [len(np.loadtxt(os.path.join(synthetic_root(), h36m.relpath(5, "walking", sa)),
                              delimiter=",")[::2]) for sa in (1, 2)]
    assert tw.observed.shape[0] == sum(n - 74 for n in lengths)
    result = data_utils.evaluate(data_utils.zero_velocity_predictor, ds)
    assert result["protocol"] == "all"
    assert result["actions"]["walking"]["num_windows"] == sum(n - 74 for n in lengths)
