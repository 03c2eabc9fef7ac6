"""Shared pytest configuration: the realdata marker, caches and small helpers."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")


def pytest_configure(config):
    # A session-wide cache keeps tests from writing to the user's home folder.
    if "CHA_CACHE_DIR" not in os.environ:
        import tempfile
        os.environ["CHA_CACHE_DIR"] = tempfile.mkdtemp(prefix="cha_tf_test_cache_")


# The longest tests (1-1.5 minutes each on a 2-core machine), started first so that
# pytest-xdist's workers do not end on one of them alone (the last full run did:
# test_validation_split_is_scored_and_selects_a_step ran its 4 minutes on one core).
LONGEST_FIRST = (
    "test_validation_split_is_scored_and_selects_a_step",
    "test_export_serves_raw_frames_like_the_keras_model",
    "test_warm_start_from_a_run_and_from_a_pretrained_folder",
    "test_kill_9_during_checkpoint_writes_resumes_bit_identical",
    "test_mixed_bfloat16_precision",
    "test_training_fractions_use_the_all_core_matmul_rate",
)


def pytest_collection_modifyitems(config, items):
    # The longest tests first, then the slow-marked (training subprocesses), then the
    # rest; a stable sort, the same in every xdist worker.
    def rank(item):
        if item.originalname in LONGEST_FIRST:
            return 0, LONGEST_FIRST.index(item.originalname)
        return (1 if "slow" in item.keywords else 2), 0

    items.sort(key=rank)
    if os.environ.get("CHA_DATA_DIR"):
        return
    skip = pytest.mark.skip(reason="CHA_DATA_DIR is unset: real-data tests skipped")
    for item in items:
        if "realdata" in item.keywords:
            item.add_marker(skip)


def _archive(name):
    path = os.path.join(os.environ.get("CHA_DATA_DIR", ""), name)
    if not os.path.exists(path):
        pytest.skip(f"{path} not found")
    return path


@pytest.fixture
def h36m_zip():
    return _archive("h3.6m.zip")


@pytest.fixture
def cmu_zip():
    return _archive("cmu_mocap.zip")


@pytest.fixture(scope="session")
def synthetic_dataset():
    import data_utils
    return data_utils.load_dataset("synthetic")


_RUNNER = []


def _script_runner():
    if not _RUNNER:
        import atexit
        from script_runner import ScriptRunner
        _RUNNER.append(ScriptRunner(ROOT))
        atexit.register(_RUNNER[0].close)
    return _RUNNER[0]


# Variables read while Python, TensorFlow or Keras load: a run that sets one needs a
# new Python (a fork of the script server has loaded them already).
_IMPORT_TIME_ENV = ("PYTHON", "TF_CPP", "TF_ENABLE", "KERAS", "CUDA", "XLA", "OMP", "MKL",
                    "OPENBLAS")


def _fresh(env, fresh):
    return (fresh or os.environ.get("CHA_TEST_FRESH") == "1"
            or any(k.startswith(_IMPORT_TIME_ENV) for k in env or {}))


def script_env(env=None):
    full_env = dict(os.environ)
    full_env.update(env or {})
    full_env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    return full_env


def popen_script(args, env=None, fresh=False):
    """``subprocess.Popen([python] + ARGS, stdout=PIPE, stderr=STDOUT, text=True)``
    from the repository root (a fork of the script server, as ``run_script``)."""
    if _fresh(env, fresh):
        return subprocess.Popen([sys.executable] + list(args), cwd=ROOT, env=script_env(env),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return _script_runner().popen(args, script_env(env))


def run_script(args, timeout=600, env=None, check=True, fresh=False):
    """Run ``python ARGS`` from the repository root; returns CompletedProcess.

    A fork of a server that imported TensorFlow once (``script_runner``), unless
    ``fresh`` (a new Python: for tests of what a script imports or prints while
    TensorFlow loads), ``env`` sets a variable read while they load, or
    ``CHA_TEST_FRESH=1``."""
    full_env = script_env(env)
    if _fresh(env, fresh):
        proc = subprocess.run([sys.executable] + list(args), cwd=ROOT, capture_output=True,
                              text=True, timeout=timeout, env=full_env)
    else:
        proc = _script_runner().run(args, full_env, timeout)
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(args)} exited {proc.returncode}\nstdout:\n{proc.stdout[-4000:]}\n"
            f"stderr:\n{proc.stderr[-4000:]}")
    return proc


def tiny_trainer(ds, model_dir, iterations, evaluate_fn=None, log=None, checkpoint_every=2,
                 eval_every=2, **kwargs):
    """A small CHA ``Trainer`` on the in-memory dataset ``ds`` (batch 8, lr 1e-2),
    for in-process training tests; ``evaluate_fn`` defaults to scoring ``ds``'s
    test and validation windows, ``log`` to discarding the messages."""
    import data_utils
    from cha_tf.model import CHA
    from cha_tf.training import Trainer
    from data_utils.windows import TrainWindowSampler
    return Trainer(
        lambda: CHA(skeleton="synthetic", used_dims=ds.stats.used_dims.tolist(),
                    filters=(4, 8, 8), feature_units=8, decoder_units=8, rollout="loop"),
        TrainWindowSampler(ds.train_sequences, seed=0), str(model_dir), learning_rate=1e-2,
        batch_size=8, iterations=iterations, checkpoint_every=checkpoint_every,
        eval_every=eval_every,
        evaluate_fn=evaluate_fn or (lambda predictor: data_utils.evaluate_with_validation(
            predictor, ds)),
        log=log or (lambda message: None), keep_evaluated=False, **kwargs)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A small model trained for a few steps with train.py (shared by eval/export tests)."""
    d = str(tmp_path_factory.mktemp("tiny_run") / "run")
    run_script(["train.py", "--dataset=synthetic", "--rollout=loop", f"--model_dir={d}", "--iterations=12",
                "--filters=4,8,8", "--feature_units=8", "--decoder_units=8", "--batch=8",
                "--lr=1e-3", "--eval_every=12", "--checkpoint_every=6", "--log_every=6"])
    return d
