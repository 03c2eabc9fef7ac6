"""Test windows of the standard protocols and random training windows.

Test protocols (docs/protocol.md): a fresh ``numpy.random.RandomState(1234567890)`` per
action. H3.6M ("srnn8", Martinez et al. 2017): starts ``randint(16, T - 150)``
alternating between the lengths of S5 sub-action 1 and 2, window i on sub-action
``i % 2 + 1``. CMU (Li et al. 2018): starts ``randint(0, n - 75)`` on the test
file. ``"256"`` draws 256 windows the same way. ``"all"`` takes every window of
every test file, starts ``0, 1, 2, ...`` (stride ``ALL_STRIDE`` at 25 Hz) up to the
last whole window, in file order (both H3.6M sub-actions). Observed frames are
``[s, s + 50)`` and ground truth ``[s + 50, s + 75)``.
"""

import dataclasses

import numpy as np

__all__ = ["PROTOCOLS", "ALL_STRIDE", "TEST_SEED", "OBSERVED", "HORIZON", "h36m_test_starts",
           "cmu_test_starts", "TestWindows", "make_test_windows", "TrainWindowSampler"]

OBSERVED = 50  # frames given to the model (2 s at 25 Hz)
HORIZON = 25   # frames it predicts (1 s)

TEST_SEED = 1234567890
# Windows per action drawn by each protocol; "all" (None) takes every window.
PROTOCOLS = {"srnn8": 8, "256": 256, "all": None}
ALL_STRIDE = 1  # frames at 25 Hz between two windows of the "all" protocol


def num_windows(protocol):
    """Windows per action of ``protocol`` (None: every window, ``"all"``)."""
    try:
        return PROTOCOLS[protocol]
    except KeyError:
        raise ValueError(
            f"unknown protocol {protocol!r}; expected one of {sorted(PROTOCOLS)}") from None


def h36m_test_starts(length_sub1, length_sub2, protocol="srnn8"):
    """[(sub_action, start)] of the H3.6M protocol; lengths at 25 Hz."""
    lengths = (length_sub1, length_sub2)
    if num_windows(protocol) is None:
        return [(sub + 1, s) for sub in range(2)
                for s in range(0, lengths[sub] - OBSERVED - HORIZON + 1, ALL_STRIDE)]
    rng = np.random.RandomState(TEST_SEED)
    out = []
    for i in range(num_windows(protocol)):
        sub = i % 2
        out.append((sub + 1, int(rng.randint(16, lengths[sub] - 150))))
    return out


def cmu_test_starts(length, protocol="srnn8", window=75):
    """[start] of the CMU protocol on a test file of ``length`` frames at 25 Hz."""
    if num_windows(protocol) is None:
        return list(range(0, length - window + 1, ALL_STRIDE))
    rng = np.random.RandomState(TEST_SEED)
    return [int(rng.randint(0, length - window)) for _ in range(num_windows(protocol))]


@dataclasses.dataclass
class TestWindows:
    """The test windows of one action.

    Attributes:
      observed: ``[n, 50, d]`` normalised observed frames (model input).
      future_raw: ``[n, 25, D]`` ground truth, raw (dropped dims at train mean).
      mask_raw: frames whose std decides the metric's kept columns.
      observed_raw: ``[n, 50, D]`` observed frames, raw (plots).
      starts: window starts (25 Hz frames).
      subactions: sub-action (H3.6M) or trial (CMU) of each window.
    """
    observed: np.ndarray
    future_raw: np.ndarray
    mask_raw: np.ndarray
    observed_raw: np.ndarray
    starts: list
    subactions: list



def make_test_windows(windows, stats, starts, subs, mask_from_window):
    """``TestWindows`` of ``windows`` (``[n, 75, D]`` raw 25 Hz frames): the observed
    frames normalised, and raw frames after a round trip through the statistics
    (dropped dims at their training mean). ``mask_from_window``: the column mask's
    frames are the whole window (CMU), else its future (H3.6M)."""
    norm = stats.normalize(windows)
    # Round trip through the statistics, as the reference evaluation does.
    round_trip = stats.unnormalize(norm)
    return TestWindows(
        observed=norm[:, :OBSERVED],
        future_raw=round_trip[:, OBSERVED:],
        mask_raw=round_trip if mask_from_window else round_trip[:, OBSERVED:],
        observed_raw=round_trip[:, :OBSERVED],
        starts=starts, subactions=subs)


class TrainWindowSampler:
    """Random training windows, reproducible for a seed and resumable.

    Each batch is a pure function of ``(seed, step)``: a sequence is drawn
    uniformly, then a start uniformly among its valid starts. The sampler's state
    is just ``{"seed", "step"}``, so a resumed run that restores the step draws
    exactly the stream an uninterrupted run would have drawn.

    Args:
      sequences: list of ``[T, D]`` arrays (normalised, 25 Hz).
      seed: integer seed.
      window: frames per window (50 observed + 25 future).
    """

    def __init__(self, sequences, seed=0, window=75):
        self.window = int(window)
        self.seed = int(seed)
        self.step = 0
        kept = [np.asarray(s, dtype=np.float32) for s in sequences if len(s) >= window]
        if not kept:
            raise ValueError(f"no training sequence has at least {window} frames")
        self._data = np.concatenate(kept, axis=0)
        lengths = np.array([len(s) for s in kept])
        self._offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self._num_starts = lengths - window + 1
        self.num_dims = self._data.shape[1]

    @property
    def num_sequences(self):
        return len(self._offsets)

    def batch_at(self, step, batch_size):
        """The batch ``[batch_size, window, D]`` of a given step (no state change)."""
        rng = np.random.default_rng([self.seed, int(step)])
        seq = rng.integers(0, self.num_sequences, size=batch_size)
        start = self._offsets[seq] + (rng.random(batch_size) * self._num_starts[seq]).astype(np.int64)
        idx = start[:, None] + np.arange(self.window)[None, :]
        return self._data[idx]

    def next_batch(self, batch_size):
        out = self.batch_at(self.step, batch_size)
        self.step += 1
        return out

    def get_state(self):
        return {"seed": self.seed, "step": self.step}

    def set_state(self, state):
        if int(state["seed"]) != self.seed:
            raise ValueError(
                f"sampler state has seed {state['seed']}, this sampler uses {self.seed}")
        self.step = int(state["step"])
