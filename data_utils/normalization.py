"""Training-set statistics, the used dims, and normalise / unnormalise.

As in Martinez et al. 2017: mean and std per raw dim over every training frame
at the full 50 Hz rate (or, as an option, with every file weighted alike); dims
with std < 1e-4 are dropped (54 remain for H3.6M, 70 for CMU) and, on the way
back, restored to their training mean.
"""

import json

import numpy as np

__all__ = ["NormStats", "compute_stats", "STD_THRESHOLD", "STATS_WEIGHTINGS"]

STD_THRESHOLD = 1e-4
# How training frames count in the statistics: each frame once (the paper's,
# Martinez et al.'s), or each file's frames together as much as any other file's.
STATS_WEIGHTINGS = ("frame", "file")


class NormStats:
    """Normalisation statistics of one training set.

    Args:
      mean: ``[D]`` training mean per raw dim.
      std: ``[D]`` training std per raw dim (dropped dims hold 1.0).
      used_dims: sorted raw dims kept by the model.
      dataset: name of the dataset the statistics belong to.
      weighting: how they were computed (``STATS_WEIGHTINGS``).
    """

    def __init__(self, mean, std, used_dims, dataset, weighting="frame"):
        self.mean = np.asarray(mean, dtype=np.float64)
        self.std = np.asarray(std, dtype=np.float64)
        self.used_dims = np.asarray(used_dims, dtype=np.int64)
        self.dataset = dataset
        self.weighting = weighting
        if self.mean.shape != self.std.shape or self.mean.ndim != 1:
            raise ValueError(f"mean {self.mean.shape} and std {self.std.shape} must be equal [D]")

    @property
    def num_raw_dims(self):
        return self.mean.shape[0]

    @property
    def num_used_dims(self):
        return self.used_dims.shape[0]

    def normalize(self, raw):
        """``[..., D]`` raw frames -> ``[..., len(used_dims)]`` normalised (float32)."""
        raw = np.asarray(raw)
        if raw.shape[-1] != self.num_raw_dims:
            raise ValueError(
                f"frames have {raw.shape[-1]} dims, statistics of {self.dataset} expect "
                f"{self.num_raw_dims}")
        out = (raw[..., self.used_dims] - self.mean[self.used_dims]) / self.std[self.used_dims]
        return out.astype(np.float32)

    def unnormalize(self, norm):
        """``[..., len(used_dims)]`` -> ``[..., D]`` raw, dropped dims at their mean."""
        norm = np.asarray(norm, dtype=np.float64)
        if norm.shape[-1] != self.num_used_dims:
            raise ValueError(
                f"normalised frames have {norm.shape[-1]} dims, statistics of "
                f"{self.dataset} use {self.num_used_dims}")
        out = np.broadcast_to(self.mean, norm.shape[:-1] + (self.num_raw_dims,)).copy()
        out[..., self.used_dims] = norm * self.std[self.used_dims] + self.mean[self.used_dims]
        return out

    def to_dict(self):
        """The JSON record; ``weighting`` only where it is not the default, so the
        records of frame-weighted statistics are as they always were."""
        d = {"dataset": self.dataset, "mean": self.mean.tolist(),
             "std": self.std.tolist(), "used_dims": self.used_dims.tolist()}
        if self.weighting != "frame":
            d["weighting"] = self.weighting
        return d

    @classmethod
    def from_dict(cls, d):
        return cls(d["mean"], d["std"], d["used_dims"], d["dataset"],
                   d.get("weighting", "frame"))

    def save(self, path):
        """Write JSON atomically (a crash never leaves a half-written file)."""
        from data_utils.files import atomic_write
        atomic_write(path, json.dumps(self.to_dict()))

    @classmethod
    def load(cls, path):
        try:
            with open(path) as f:
                return cls.from_dict(json.load(f))
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"cannot read normalisation statistics {path}: {e}") from None


def compute_stats(sequences, dataset, threshold=STD_THRESHOLD, weighting="frame"):
    """Statistics over the frames of ``sequences`` (full-rate raw arrays, one per file).

    ``weighting="frame"``: every frame counts once (the paper's). ``"file"``: each
    frame is weighted by one over its file's length, so every file counts alike
    (the mean is the mean of the files' means; the variance the mean over files
    of each file's mean squared deviation from that mean): a long recording such
    as CMU's basketball_signal no longer dominates.
    """
    if weighting not in STATS_WEIGHTINGS:
        raise ValueError(f"weighting must be one of {', '.join(STATS_WEIGHTINGS)}, "
                         f"got {weighting!r}")
    sequences = list(sequences)
    if not sequences:
        raise ValueError(f"{dataset}: no training sequences to compute statistics from")
    if weighting == "frame":
        data = np.concatenate(sequences, axis=0)
        mean, std = data.mean(axis=0), data.std(axis=0)
    else:
        mean = np.mean([s.mean(axis=0) for s in sequences], axis=0)
        std = np.sqrt(np.mean([((s - mean) ** 2).mean(axis=0) for s in sequences], axis=0))
    used = np.where(std >= threshold)[0]
    std = np.where(std < threshold, 1.0, std)
    return NormStats(mean, std, used, dataset, weighting)
