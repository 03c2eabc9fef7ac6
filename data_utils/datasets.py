"""One entry point from dataset files to training sequences and test windows."""

import dataclasses
import logging

from data_utils import cmu, h36m
from data_utils.io import DataError, MotionSource, read_motion
from data_utils.normalization import STATS_WEIGHTINGS, NormStats, compute_stats
from data_utils.skeletons import get_skeleton
from data_utils.windows import TestWindows, num_windows

__all__ = ["DATASETS", "MotionDataset", "TestWindows", "load_dataset", "parse_actions",
           "parse_validation", "dataset_family"]

DATASETS = ("h36m", "cmu", "synthetic")
TRAIN_PHASES = (1, 2)
_warned = set()
_log = logging.getLogger("data_utils")


@dataclasses.dataclass
class MotionDataset:
    """What ``load_dataset`` returns.

    Attributes:
      name: ``h36m``, ``cmu`` or ``synthetic``.
      protocol: ``srnn8`` or ``256``.
      skeleton: the ``data_utils.skeletons.Skeleton``.
      stats: the training statistics (computed, or the ones passed in).
      actions: the actions asked for.
      train_sequences: normalised 25 Hz training sequences ``[T, d]``, one per
        training file and phase (``train_phases``), in file order.
      train_names: the training files read.
      train_phases: 25 Hz subsamplings per training file (``load_dataset``).
      test: action -> ``TestWindows`` for every scorable action.
      skipped: action -> reason it cannot be scored.
      missing_files: every expected file that is absent.
      validation_holdout: what was held out of training for validation
        (``"S11"``, ``"trial 5"``), or None.
      validation: action -> ``TestWindows`` drawn from the held-out files with
        ``validation_protocol`` (empty without a holdout).
      validation_skipped: action -> reason it has no validation windows.
      validation_names: the held-out files that were read.
      validation_protocol: the protocol of the validation windows (None
        without a holdout).
      train_coverage: action -> ``{"files", "expected", "frames"}``: the
        training files read, those the layout expects (held-out ones not
        counted) and their frames as trained on (every other one; all of them
        with ``train_phases=2``); empty when
        the training files were not read. ``short_training_actions()`` names
        the actions a partial download cut.
      split: ``"test"``, or ``"validation"`` for what ``validation_split()``
        returns (``evaluate`` records it, and the report then leaves out the
        paper's test-set rows).
    """
    name: str
    protocol: str
    skeleton: object
    stats: NormStats
    actions: tuple
    train_sequences: list
    train_names: list
    test: dict
    skipped: dict
    missing_files: list
    validation_holdout: str = None
    validation: dict = dataclasses.field(default_factory=dict)
    validation_skipped: dict = dataclasses.field(default_factory=dict)
    validation_names: list = dataclasses.field(default_factory=list)
    validation_protocol: str = None
    split: str = "test"
    train_coverage: dict = dataclasses.field(default_factory=dict)
    train_phases: int = 1

    @property
    def num_raw_dims(self):
        return self.stats.num_raw_dims

    def short_training_actions(self):
        """The actions with fewer training files than the layout expects
        (``train_coverage`` entries), in action order: what a partial download
        takes from training, which no test-set skip shows."""
        return {a: c for a, c in self.train_coverage.items() if c["files"] < c["expected"]}

    def validation_split(self):
        """The held-out windows in the place of the test windows, so that
        ``data_utils.evaluate`` scores them (model selection without the test set)."""
        if self.validation_holdout is None:
            raise ValueError("this dataset has no validation split; load it with "
                             "load_dataset(..., validation=...)")
        if self.split == "validation":
            return self
        return dataclasses.replace(self, test=self.validation, skipped=self.validation_skipped,
                                   protocol=self.validation_protocol, split="validation")


def parse_actions(spec, dataset):
    """``"all"`` or a comma list -> tuple of action names, checked."""
    known = _actions_of(dataset)
    if spec in (None, "", "all"):
        return known
    names = tuple(a.strip() for a in spec.split(",") if a.strip())
    bad = [a for a in names if a not in known]
    if bad or not names:
        raise ValueError(
            f"--actions: unknown action(s) {bad or spec!r} for {dataset}; known: {', '.join(known)}")
    return names


def parse_validation(spec, dataset):
    """``--validation`` -> the part of the training files it holds out, or None.

    H3.6M (and synthetic): a training subject, ``S11`` or ``11`` (S5 is the test
    subject). CMU: a training trial number, ``5`` (every action's
    ``train/{action}/{action}_5.txt``). Returns the subject or trial as an int.
    """
    if spec in (None, "", "none"):
        return None
    return layout(dataset).parse_holdout(spec, dataset)


def layout(dataset):
    """The module that knows a dataset's files and windows (``h36m``, ``cmu``,
    ``synthetic``): its ``ACTIONS``, ``TOP``, ``file_lists``, ``test_windows``..."""
    from data_utils import synthetic
    layouts = {"h36m": h36m, "cmu": cmu, "synthetic": synthetic}
    try:
        return layouts[dataset]
    except KeyError:
        raise ValueError(f"unknown dataset {dataset!r}; expected one of "
                         f"{', '.join(DATASETS)}") from None


def _actions_of(dataset):
    return layout(dataset).ACTIONS


def _warn_missing(where):
    if where not in _warned:
        _warned.add(where)
        _log.warning("missing file (partial download?): %s", where)


def _read_all(source, relpaths, ncols, cache_dir, missing):
    out = {}
    for key, rel in relpaths:
        name = source.locate(rel)
        if name is None:
            missing.append(f"{source.top}/{rel}")
            _warn_missing(f"{source.path}: {source.top}/{rel}")
            continue
        out[key] = read_motion(source, name, ncols, cache_dir)
    return out


def _keep(action, made, windows, skipped):
    """File a ``(TestWindows, None)`` / ``(None, reason)`` pair under ``action``."""
    made_windows, reason = made
    if made_windows is None:
        skipped[action] = reason
    else:
        windows[action] = made_windows


def load_dataset(name, data_dir=None, actions="all", protocol="srnn8", stats=None,
                 cache_dir=None, load_train=True, synthetic_seed=0, validation=None,
                 validation_protocol=None, train_phases=1, stats_weighting="frame"):
    """Load a dataset: training sequences, statistics and test windows.

    Args:
      name: ``h36m``, ``cmu`` or ``synthetic``.
      data_dir: the ``.zip`` archive or the extracted folder (for ``synthetic``,
        optional: a folder holding a generated copy; default is the cache).
      actions: ``"all"``, a comma list, or a tuple of action names.
      protocol: ``srnn8`` (8 windows per action) or ``256``.
      stats: ``NormStats`` to use instead of computing them (evaluation of a
        trained model always passes the model's own statistics).
      cache_dir: parse cache folder (see ``data_utils.io.read_motion``).
      load_train: read the training files (not needed when ``stats`` is given
        and only evaluating).
      synthetic_seed: seed of the generated dataset.
      validation: hold part of the training files out for model selection
        (``parse_validation``: a subject such as ``"S11"`` for H3.6M, a trial
        such as ``5`` for CMU). Those files are not training sequences and do
        not enter computed statistics; their windows are ``.validation``
        (score them with ``.validation_split()``).
      validation_protocol: the protocol of the validation windows (default:
        ``protocol``); ``"256"`` gives a steadier model selection than 8 windows.
      train_phases: how many 25 Hz subsamplings of each 50 Hz training recording
        are training sequences. ``1``: frames 0, 2, 4, ... (the paper's, after
        Martinez et al. 2017); ``2``: also frames 1, 3, 5, ..., twice the
        training windows. Only training sequences change: the statistics, the
        test and the validation windows are the same for both.
      stats_weighting: how computed statistics weight the training frames
        (``data_utils.normalization.STATS_WEIGHTINGS``): ``"frame"`` (the
        paper's) or ``"file"`` (every file alike); unused when ``stats`` is given.

    Raises:
      DataError: no expected file at the path, or a malformed file.
      ValueError: unknown dataset, action or protocol, or statistics that do
        not fit the data.
    """
    _check_arguments(name, protocol, validation_protocol, train_phases, stats_weighting)
    validation_protocol = validation_protocol or protocol
    actions = parse_actions(actions, name) if isinstance(actions, (str, type(None))) else tuple(actions)
    holdout = parse_validation(validation, name)
    files = layout(name)
    source = MotionSource(files.root(data_dir, synthetic_seed=synthetic_seed, cache_dir=cache_dir),
                          files.TOP, generated=files.GENERATED)
    skeleton = get_skeleton(name)
    train_paths, test_paths, validation_paths = files.file_lists(source, actions, holdout)
    if not any(source.locate(rel) for _, rel in train_paths + test_paths):
        raise DataError(
            f"{source.path}: none of the expected {name} files found (looked for e.g. "
            f"{files.TOP}/{(train_paths + test_paths)[0][1]}); is --data_dir the right archive "
            "or folder?")

    missing = []
    train_raw = {}
    if load_train or stats is None:
        train_raw = _read_all(source, train_paths, skeleton.num_dims, cache_dir, missing)
        if not train_raw and stats is None:
            raise DataError(f"{source.path}: no training file of {name} found")
    test_raw = _read_all(source, test_paths, skeleton.num_dims, cache_dir, missing)
    validation_raw = _read_all(source, validation_paths, skeleton.num_dims, cache_dir, missing)
    if holdout is not None and not validation_raw:
        raise DataError(f"{source.path}: --validation={validation}: none of the held-out files "
                        f"found (looked for e.g. {files.TOP}/{validation_paths[0][1]})")
    stats = _statistics(stats, train_raw, name, skeleton.num_dims, stats_weighting)

    test, skipped, validation_windows, validation_skipped = _draw_windows(
        files, actions, test_raw, validation_raw, holdout, protocol, validation_protocol, stats)
    return MotionDataset(
        name=name, protocol=protocol, skeleton=skeleton, stats=stats, actions=tuple(actions),
        # Phase p is the 25 Hz subsampling starting at 50 Hz frame p; each
        # recording contributes one sequence per phase (TrainWindowSampler draws
        # sequences uniformly, so the action mix does not change).
        train_sequences=[stats.normalize(train_raw[key][phase::2]) for key, _ in train_paths
                         if key in train_raw for phase in range(train_phases)],
        train_names=[f"{files.TOP}/{rel}" for key, rel in train_paths if key in train_raw],
        test=test, skipped=skipped, missing_files=missing,
        validation_holdout=files.holdout_name(holdout) if holdout is not None else None,
        validation=validation_windows, validation_skipped=validation_skipped,
        validation_names=[f"{files.TOP}/{rel}" for key, rel in validation_paths
                          if key in validation_raw],
        validation_protocol=validation_protocol if holdout is not None else None,
        train_coverage=_coverage(files, train_paths, train_raw, train_phases),
        train_phases=train_phases)


def _check_arguments(name, protocol, validation_protocol, train_phases, stats_weighting):
    """Unknown names fail before any file is read."""
    if stats_weighting not in STATS_WEIGHTINGS:
        raise ValueError(f"stats_weighting={stats_weighting!r}: expected one of "
                         f"{', '.join(STATS_WEIGHTINGS)}")
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; expected one of {', '.join(DATASETS)}")
    num_windows(protocol)
    if train_phases not in TRAIN_PHASES:
        raise ValueError(f"train_phases={train_phases!r}: expected one of "
                         f"{', '.join(map(str, TRAIN_PHASES))}")
    num_windows(validation_protocol or protocol)


def _draw_windows(files, actions, test_raw, validation_raw, holdout, protocol,
                  validation_protocol, stats):
    """``(test, skipped, validation, validation_skipped)``: each action's windows by
    the layout's protocol draw, or the reason it has none."""
    test, skipped = {}, {}
    validation_windows, validation_skipped = {}, {}
    for a in actions:
        _keep(a, files.test_windows(test_raw, a, files.TOP, protocol, stats), test, skipped)
        if holdout is not None:
            _keep(a, files.validation_windows(validation_raw, a, holdout, files.TOP,
                                              validation_protocol, stats),
                  validation_windows, validation_skipped)
    return test, skipped, validation_windows, validation_skipped


def _statistics(stats, train_raw, name, ncols, weighting="frame"):
    """``stats`` checked against the data, or computed from the training files."""
    if stats is None:
        return compute_stats(list(train_raw.values()), name, weighting=weighting)
    if stats.num_raw_dims != ncols:
        raise ValueError(f"statistics have {stats.num_raw_dims} raw dims ({stats.dataset}); "
                         f"{name} data has {ncols}")
    if dataset_family(stats.dataset) != dataset_family(name):
        raise ValueError(f"statistics belong to {stats.dataset!r}, the data is {name!r}")
    return stats


def _coverage(files, train_paths, train_raw, train_phases):
    """Action -> ``{"files", "expected", "frames"}`` of the training files read
    (frames as trained on: every other one per phase); empty when none were read."""
    coverage = {}
    if not train_raw:
        return coverage
    for key, _ in train_paths:
        entry = coverage.setdefault(files.coverage_action(key),
                                    {"files": 0, "expected": 0, "frames": 0})
        entry["expected"] += 1
        if key in train_raw:
            entry["files"] += 1
            entry["frames"] += sum(len(train_raw[key][phase::2]) for phase in range(train_phases))
    return coverage


def dataset_family(name):
    """The on-disk format a dataset name belongs to (synthetic data is H3.6M)."""
    return "h36m" if name in ("h36m", "synthetic") else name
