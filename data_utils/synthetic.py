"""A small generated motion dataset in exactly the H3.6M on-disk format.

Files ``h3.6m/dataset/S{1,5,6,7,8,9,11}/{action}_{1,2}.txt``, 99 comma-separated
columns at 50 Hz, written once to a cache folder and then read by the same
H3.6M loader as the real data. Only the 54 dims that real H3.6M keeps move; the
others are constant, so normalisation drops them exactly as on real data.

The motion is smooth and periodic and couples joints: every moving dim is a
fixed mixture of a few shared oscillators (an action's base frequency and its
harmonics) whose phase advances at a per-sequence tempo, plus slow drift. A
model that infers phase and tempo from the observed frames beats repeating the
last frame by a wide margin.
"""

import io
import os

import numpy as np

from cha_tf.skeleton import H36M
from data_utils import h36m
from data_utils.files import atomic_write

__all__ = ["SYNTHETIC_ACTIONS", "SUBJECTS", "write_synthetic", "synthetic_root"]

SYNTHETIC_ACTIONS = ("walking", "eating", "smoking")
SUBJECTS = (1, 5, 6, 7, 8, 9, 11)
# Bump when the generator changes, so cached copies are regenerated.
VERSION = 2
_BASE_HZ = {"walking": 0.9, "eating": 0.4, "smoking": 0.6}


def _sequence(rng, action, num_frames, mixing, rate_hz=50.0):
    t = np.arange(num_frames) / rate_hz
    tempo = rng.uniform(0.85, 1.15)
    phase = rng.uniform(0, 2 * np.pi)
    f = _BASE_HZ[action] * tempo
    # Harmonics fade (1, 1/2, 1/4) so the motion stays smooth.
    osc = [np.sin(2 * np.pi * f * k * t + k * phase) / 2 ** (k - 1) for k in (1, 2, 3)]
    osc += [np.cos(2 * np.pi * f * k * t + k * phase) / 2 ** (k - 1) for k in (1, 2, 3)]
    latent = np.stack(osc, axis=1)  # [T, 6]
    drift = 0.05 * np.sin(2 * np.pi * 0.05 * t + rng.uniform(0, 2 * np.pi))[:, None]
    return latent @ mixing + drift


def write_synthetic(root, seed=0, num_frames=700):
    """Write the dataset below ``root`` (creating ``root/h3.6m/dataset``).

    Deterministic for a seed. Files are written to a temporary name and renamed,
    so an interrupted write never leaves a truncated file behind.
    """
    used = np.array(H36M.used_dims)
    moving = used[used >= 3]  # the global position (0..2) moves too, below
    rng = np.random.RandomState(seed)
    base = rng.uniform(-0.3, 0.3, size=h36m.NUM_DIMS)
    constant = np.setdiff1d(np.arange(h36m.NUM_DIMS), used)
    base[constant] = np.round(base[constant], 2)
    mixing = {a: rng.normal(0, 0.1, size=(6, moving.size)) for a in SYNTHETIC_ACTIONS}
    folder = os.path.join(root, h36m.TOP, "dataset")
    for subject in SUBJECTS:
        sub_dir = os.path.join(folder, f"S{subject}")
        os.makedirs(sub_dir, exist_ok=True)
        for action in SYNTHETIC_ACTIONS:
            for sub in h36m.SUBACTIONS:
                frames = np.tile(base, (num_frames, 1))
                motion = _sequence(rng, action, num_frames, mixing[action])
                frames[:, moving] += motion
                frames[:, 0:3] = 100.0 * motion[:, :3]  # root position, in mm
                path = os.path.join(sub_dir, f"{action}_{sub}.txt")
                text = io.StringIO()
                np.savetxt(text, frames, fmt="%.7f", delimiter=",")
                atomic_write(path, text.getvalue())
    return os.path.join(root, h36m.TOP)


def synthetic_root(seed=0, cache_dir=None):
    """The cached synthetic dataset for ``seed``, generated on first use."""
    from data_utils.io import default_cache_dir
    base = os.path.join(cache_dir or default_cache_dir(), "synthetic", f"v{VERSION}-seed{seed}")
    marker = os.path.join(base, "COMPLETE")
    if not os.path.isfile(marker):
        write_synthetic(base, seed=seed)
        with open(marker, "w") as f:
            f.write("ok\n")
    return os.path.join(base, h36m.TOP)
