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
