"""Human3.6M in exponential-map form (the ``h3.6m.zip`` release).

Layout: ``h3.6m/dataset/S{subject}/{action}_{subaction}.txt``, 50 Hz, 99 columns
(root position + 32 joints x expmap). Protocol of Martinez et al. 2017: train on
S1, S6, S7, S8, S9, S11, test on S5 sub-actions 1 and 2.
"""

import numpy as np

from data_utils.windows import HORIZON, OBSERVED, h36m_test_starts, make_test_windows

ACTIONS = ("walking", "eating", "smoking", "discussion", "directions", "greeting",
           "phoning", "posing", "purchases", "sitting", "sittingdown", "takingphoto",
           "waiting", "walkingdog", "walkingtogether")
TRAIN_SUBJECTS = (1, 6, 7, 8, 9, 11)
TEST_SUBJECT = 5
SUBACTIONS = (1, 2)
NUM_DIMS = 99
TOP = "h3.6m"


def relpath(subject, action, subaction):
    """Path of a sequence below the release's top folder."""
    return f"dataset/S{subject}/{action}_{subaction}.txt"

# --------------------------------------------------------------- the layout
# What data_utils.load_dataset asks of every dataset module (h36m, cmu, synthetic).
GENERATED = "refuse"  # a folder of data_utils.synthetic's files is not Human3.6M


def root(data_dir, **_):
    """The folder or archive to read: the user's ``--data_dir``."""
    return data_dir


def parse_holdout(spec, dataset="h36m"):
    """``--validation`` for this layout: a training subject, ``S11`` or ``11``."""
    text = str(spec).strip()
    digits = text[1:] if text[:1] in ("S", "s") else text
    subjects = ", ".join(f"S{s}" for s in TRAIN_SUBJECTS)
    if not digits.isdigit() or int(digits) not in TRAIN_SUBJECTS:
        why = " (S5 is the test subject)" if digits == str(TEST_SUBJECT) else ""
        raise ValueError(f"--validation={spec!r}: for {dataset}, one of the training subjects "
                         f"{subjects}{why}")
    return int(digits)


def holdout_name(holdout):
    return f"S{holdout}"


def file_lists(source, actions, holdout):
    """``(train, test, validation)`` lists of ``(key, relpath)``; keys
    ``(subject, action, sub-action)``. The held-out subject's files are
    validation, not training."""
    train = [((s, a, sa), relpath(s, a, sa))
             for s in TRAIN_SUBJECTS for a in actions for sa in SUBACTIONS]
    test = [((TEST_SUBJECT, a, sa), relpath(TEST_SUBJECT, a, sa))
            for a in actions for sa in SUBACTIONS]
    validation = [p for p in train if p[0][0] == holdout]
    return [p for p in train if p[0][0] != holdout], test, validation


def coverage_action(key):
    """The action a training file's key belongs to."""
    return key[1]


def windows(raw, action, subject, top, protocol, stats, label):
    """``(TestWindows, None)`` from the two 50 Hz sub-actions of ``subject``'s
    ``action`` in ``raw`` (the protocol's draw, docs/protocol.md), or
    ``(None, reason)``."""
    seqs = [raw.get((subject, action, sa)) for sa in SUBACTIONS]
    wheres = [f"{top}/{relpath(subject, action, sa)}" for sa in SUBACTIONS]
    absent = [w for s, w in zip(seqs, wheres) if s is None]
    if absent:
        return None, f"{label} file(s) missing: " + ", ".join(absent)
    seqs = [s[::2] for s in seqs]
    if min(len(s) for s in seqs) < 150 + 17:
        return None, f"{label} sequence too short for the protocol ({', '.join(wheres)})"
    draws = h36m_test_starts(len(seqs[0]), len(seqs[1]), protocol)
    stacked = np.stack([seqs[sa - 1][s:s + OBSERVED + HORIZON] for sa, s in draws])
    return make_test_windows(stacked, stats, [s for _, s in draws], [sa for sa, _ in draws],
                             mask_from_window=False), None


def test_windows(raw, action, top, protocol, stats):
    return windows(raw, action, TEST_SUBJECT, top, protocol, stats, "test")


def validation_windows(raw, action, holdout, top, protocol, stats):
    return windows(raw, action, holdout, top, protocol, stats, "validation")
