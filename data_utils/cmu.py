"""CMU mocap, the 8-action subset of Li et al. 2018 (``cmu_mocap.zip``).

Layout: ``cmu_mocap/{train,test}/{action}/{action}_{i}.txt``, 117 columns (root
position + 38 joints x expmap). Training trials 1..5 (more for walking when
present), one test trial ``{action}_1.txt``.
"""

import numpy as np

from data_utils.windows import HORIZON, OBSERVED, cmu_test_starts, make_test_windows

ACTIONS = ("basketball", "basketball_signal", "directing_traffic", "jumping", "running",
           "soccer", "walking", "washwindow")
TRAIN_TRIALS = (1, 2, 3, 4, 5)
NUM_DIMS = 117
TOP = "cmu_mocap"


def train_relpath(action, trial):
    return f"train/{action}/{action}_{trial}.txt"


def test_relpath(action):
    return f"test/{action}/{action}_1.txt"

# --------------------------------------------------------------- the layout
# What data_utils.load_dataset asks of every dataset module (h36m, cmu, synthetic).
GENERATED = "refuse"


def root(data_dir, **_):
    """The folder or archive to read: the user's ``--data_dir``."""
    return data_dir


def parse_holdout(spec, dataset="cmu"):
    """``--validation`` for this layout: a training trial number, e.g. ``5``."""
    text = str(spec).strip()
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"--validation={spec!r}: for cmu, a training trial number "
                         f"(1-{TRAIN_TRIALS[-1]}, e.g. 5)")
    return int(text)


def holdout_name(holdout):
    return f"trial {holdout}"


def file_lists(source, actions, holdout):
    """``(train, test, validation)`` lists of ``(key, relpath)``; keys
    ``(action, trial)``. Walking has extra training trials in some releases:
    those present are taken. The held-out trial is validation, not training."""
    train = [((a, t), train_relpath(a, t)) for a in actions for t in TRAIN_TRIALS]
    for a in actions:
        t = TRAIN_TRIALS[-1] + 1
        while source.locate(train_relpath(a, t)) is not None:
            train.append(((a, t), train_relpath(a, t)))
            t += 1
    test = [((a, 1), test_relpath(a)) for a in actions]
    validation = ([((a, holdout), train_relpath(a, holdout)) for a in actions]
                  if holdout is not None else [])
    return [p for p in train if p[0][1] != holdout], test, validation


def coverage_action(key):
    """The action a training file's key belongs to."""
    return key[0]


def windows(seq, where, protocol, stats, label):
    """``(TestWindows, None)`` from one 50 Hz sequence (the protocol's draw,
    docs/protocol.md), or ``(None, reason)``."""
    if seq is None:
        return None, f"{label} file {where} missing"
    seq = seq[::2]
    if len(seq) < OBSERVED + HORIZON + 1:
        return None, f"{label} file {where} has only {len(seq)} frames at 25 Hz"
    starts = cmu_test_starts(len(seq), protocol, OBSERVED + HORIZON)
    stacked = np.stack([seq[s:s + OBSERVED + HORIZON] for s in starts])
    return make_test_windows(stacked, stats, starts, [1] * len(starts),
                             mask_from_window=True), None


def test_windows(raw, action, top, protocol, stats):
    return windows(raw.get((action, 1)), f"{top}/{test_relpath(action)}", protocol, stats,
                   "test")


def validation_windows(raw, action, holdout, top, protocol, stats):
    return windows(raw.get((action, holdout)), f"{top}/{train_relpath(action, holdout)}",
                   protocol, stats, "validation")
