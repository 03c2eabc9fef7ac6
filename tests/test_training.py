"""cha_tf.training.restore_latest: what a resume restores, skips and says."""

import gc
import logging
import os

import keras
import numpy as np
import pytest
import tensorflow as tf

import data_utils
from cha_tf.run_config import HISTORY_FILE, read_jsonl
from cha_tf.training import restore_latest
from conftest import tiny_trainer


class _Records(logging.Handler):
    def __init__(self):
        super().__init__()
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@pytest.fixture
def tf_log():
    """Messages TensorFlow's Python logger emits during the test."""
    handler = _Records()
    logger = logging.getLogger("tensorflow")
    logger.addHandler(handler)
    yield handler.messages
    logger.removeHandler(handler)


def _state(seed_states=True, seed=0):
    """The Trainer's checkpoint layout on a small model with dropout (weights
    drawn afresh each call; no global seed is set, so other tests are untouched)."""
    model = keras.Sequential([keras.Input((3,)), keras.layers.Dense(4), keras.layers.Dropout(0.5, seed=seed + 1),
                              keras.layers.Dense(2)])
    optimizer = keras.optimizers.Adam(1e-3)
    optimizer.build(model.trainable_variables)
    step = tf.Variable(0, dtype=tf.int64, trainable=False)
    weight_ids = {id(w) for w in model.weights}
    seeds = [v for v in model.variables if id(v) not in weight_ids]
    assert seeds, "the dropout layer should own a seed-state variable"
    parts = dict(model=model, optimizer=optimizer, step=step)
    if seed_states:
        parts["seed_states"] = seeds
    return parts, seeds, tf.train.Checkpoint(**parts)


def _train_one_step(parts, seeds, step):
    model, optimizer = parts["model"], parts["optimizer"]
    with tf.GradientTape() as tape:
        loss = tf.reduce_sum(model(tf.ones((2, 3)), training=True) ** 2)
    optimizer.apply_gradients(zip(tape.gradient(loss, model.trainable_variables), model.trainable_variables))
    parts["step"].assign(step)


def _manager(checkpoint, directory):
    return tf.train.CheckpointManager(checkpoint, str(directory), max_to_keep=5)


def test_restore_latest_restores_every_part_quietly(tmp_path, tf_log):
    parts, seeds, checkpoint = _state(seed=0)
    _train_one_step(parts, seeds, 5)
    _manager(checkpoint, tmp_path).save(checkpoint_number=5)
    fresh, fresh_seeds, fresh_checkpoint = _state(seed=3)
    assert not np.allclose(fresh["model"].weights[0], parts["model"].weights[0])
    notes = []
    path = restore_latest(fresh_checkpoint, _manager(fresh_checkpoint, tmp_path), notes.append)
    assert path.endswith("ckpt-5") and not notes
    assert int(fresh["step"].numpy()) == 5
    assert int(fresh["optimizer"].iterations.numpy()) == 1
    for a, b in zip(parts["model"].weights, fresh["model"].weights):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(parts["optimizer"].variables, fresh["optimizer"].variables):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(seeds, fresh_seeds):
        np.testing.assert_array_equal(a, b)
    # The two partial restores each leave the other's values unread on purpose:
    # TF must not report them as missing (a resumed run's log once listed 357
    # "could not be found" lines, every kernel included, for a complete restore).
    gc.collect()
    assert not [m for m in tf_log if "could not be found" in m or "unrestored values" in m]


def test_restore_latest_skips_a_truncated_newest_checkpoint(tmp_path):
    parts, seeds, checkpoint = _state()
    manager = _manager(checkpoint, tmp_path)
    _train_one_step(parts, seeds, 1)
    manager.save(checkpoint_number=1)
    kept = [np.asarray(w).copy() for w in parts["model"].weights]
    _train_one_step(parts, seeds, 2)
    newest = manager.save(checkpoint_number=2)
    data = newest + ".data-00000-of-00001"
    with open(data, "r+b") as f:
        f.truncate(os.path.getsize(data) // 2)
    fresh, _, fresh_checkpoint = _state(seed=4)
    notes = []
    path = restore_latest(fresh_checkpoint, _manager(fresh_checkpoint, tmp_path), notes.append)
    assert path.endswith("ckpt-1") and int(fresh["step"].numpy()) == 1
    assert len(notes) == 1 and "ckpt-2 is unreadable" in notes[0] and "trying the previous one" in notes[0]
    for a, b in zip(kept, fresh["model"].weights):
        np.testing.assert_array_equal(a, b)


def test_restore_latest_accepts_a_checkpoint_without_seed_states(tmp_path, tf_log):
    old, seeds, old_checkpoint = _state(seed_states=False)
    _train_one_step(old, seeds, 3)
    _manager(old_checkpoint, tmp_path).save(checkpoint_number=3)
    fresh, _, fresh_checkpoint = _state(seed=5)
    notes = []
    path = restore_latest(fresh_checkpoint, _manager(fresh_checkpoint, tmp_path), notes.append)
    assert path.endswith("ckpt-3") and int(fresh["step"].numpy()) == 3
    assert notes == [f"note: {path} predates saving seed_states; continuing without"]
    for a, b in zip(old["model"].weights, fresh["model"].weights):
        np.testing.assert_array_equal(a, b)
    gc.collect()
    assert not [m for m in tf_log if "could not be found" in m]


def test_restore_latest_without_a_readable_checkpoint_returns_none(tmp_path):
    _, _, checkpoint = _state()
    assert restore_latest(checkpoint, _manager(checkpoint, tmp_path), print) is None
    _manager(checkpoint, tmp_path).save(checkpoint_number=1)
    with open(os.path.join(tmp_path, "ckpt-1.index"), "wb") as f:
        f.write(b"not a checkpoint index")
    notes = []
    assert restore_latest(checkpoint, _manager(checkpoint, tmp_path), notes.append) is None
    assert len(notes) == 1 and "ckpt-1 is unreadable" in notes[0]


def _steps(model_dir, name=HISTORY_FILE):
    return [r["step"] for r in read_jsonl(os.path.join(model_dir, name))]


def _drop_history_record(model_dir, step):
    path = os.path.join(model_dir, HISTORY_FILE)
    lines = open(path).readlines()
    kept = [line for line in lines if f'"step": {step}' not in line]
    assert len(kept) == len(lines) - 1
    open(path, "w").writelines(kept)


def test_sigterm_during_the_catch_up_evaluation_stops_cleanly(tmp_path, synthetic_dataset):
    """Trainer.run installs its SIGTERM handler before a catch-up evaluation: a
    SIGTERM during it lets the evaluation be recorded, trains no step and ends
    with the resume message (the default handler used to kill the process)."""
    import signal

    ds, run, messages = synthetic_dataset, tmp_path / "run", []
    tiny_trainer(ds, run, 2, log=messages.append).run()
    _drop_history_record(run, 2)
    metrics_before = _steps(run, "metrics.jsonl")

    def evaluate_then_signal(predictor):
        os.kill(os.getpid(), signal.SIGTERM)
        return data_utils.evaluate_with_validation(predictor, ds)

    messages.clear()
    # A handler of the test's own, so that a trainer which left SIGTERM to it
    # fails the assertions below instead of killing pytest.
    missed = []

    def guard(signum, frame):
        missed.append(signum)

    default = signal.signal(signal.SIGTERM, guard)
    try:
        summary = tiny_trainer(ds, run, 4, evaluate_then_signal, log=messages.append).run()
        handler_after = signal.getsignal(signal.SIGTERM)
    finally:
        signal.signal(signal.SIGTERM, default)
    assert not missed, "the trainer's handler was not installed during the catch-up"
    assert handler_after is guard  # put back
    assert summary["status"] == "interrupted" and summary["step"] == 2
    assert any("step 2 is due an evaluation" in m for m in messages)
    assert any(m.startswith("stopped by SIGTERM at step 2") for m in messages)
    assert _steps(run) == [2] and _steps(run, "metrics.jsonl") == metrics_before
    # The next start has nothing to catch up and trains on.
    messages.clear()
    summary = tiny_trainer(ds, run, 4, log=messages.append).run()
    assert summary["status"] == "complete" and summary["step"] == 4
    assert not any("due an evaluation" in m for m in messages)
    assert _steps(run) == [2, 4]


def test_a_caught_up_last_step_off_the_grid_is_evaluated_once(tmp_path, synthetic_dataset):
    """--iterations off the --eval_every grid: the last step's evaluation, lost and
    caught up, is recorded once (the end-of-run evaluation does not repeat it)."""
    ds, run, messages = synthetic_dataset, tmp_path / "run", []
    calls = []

    def evaluate_fn(predictor):
        calls.append(1)
        return data_utils.evaluate_with_validation(predictor, ds)

    tiny_trainer(ds, run, 3, evaluate_fn, log=messages.append).run()
    assert _steps(run) == [2, 3]
    _drop_history_record(run, 3)
    calls.clear()
    summary = tiny_trainer(ds, run, 3, evaluate_fn, log=messages.append).run()
    assert summary == {**summary, "status": "complete", "step": 3}
    assert len(calls) == 1 and _steps(run) == [2, 3]


def test_a_run_whose_checkpoints_are_all_unreadable_is_refused_untouched(tmp_path, synthetic_dataset):
    """Trainer.run does not start over beside checkpoints it cannot read (the
    manager would delete them as it saves new ones): it raises, naming the
    folder, and leaves every file as it was."""
    from cha_tf.preset import weight_key
    ds, run, messages = synthetic_dataset, tmp_path / "run", []
    trainer = tiny_trainer(ds, run, 4, log=messages.append)
    trainer.run()
    init = {weight_key(w): w.numpy() for w in trainer.model.weights}
    # A run with checkpoints keeps its own weights, and says the initial ones go unused.
    messages.clear()
    again = tiny_trainer(ds, run, 4, log=messages.append, init_weights=init)
    assert again.restore().endswith("ckpt-4")
    assert "note: the run has checkpoints, so its initial weights are not used" in messages
    ckpt_dir = run / "checkpoints"
    for data in ckpt_dir.glob("ckpt-*.data-*"):
        data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    before = {p.name: p.read_bytes() for p in ckpt_dir.iterdir() if p.is_file()}
    history = (run / HISTORY_FILE).read_bytes()
    messages.clear()
    with pytest.raises(RuntimeError, match=f"no readable checkpoint in {ckpt_dir}; move it away"):
        tiny_trainer(ds, run, 8, log=messages.append).run()
    assert sum("is unreadable" in m for m in messages) == len(list(ckpt_dir.glob("ckpt-*.index")))
    assert {p.name: p.read_bytes() for p in ckpt_dir.iterdir() if p.is_file()} == before
    assert (run / HISTORY_FILE).read_bytes() == history


def _tiny_cha(ds):
    from cha_tf.model import CHA
    used = ds.stats.used_dims.tolist()
    model = CHA(skeleton="synthetic", used_dims=used, filters=(4, 8, 8),
                feature_units=8, decoder_units=8, rollout="loop")
    model.build((None, 50, len(used)))
    return model


def test_adam_optimizer_decays_only_eq10s_kernels(synthetic_dataset):
    from cha_tf.training import adam_optimizer
    model = _tiny_cha(synthetic_dataset)
    variables = model.trainable_variables
    kernels = {id(w) for w in model.l2_weights()}
    assert 0 < len(kernels) < len(variables)  # biases exist and are not Eq. 10's
    rng = np.random.default_rng(0)
    for w in variables:  # biases start at zero, where a decay would not show
        w.assign(rng.normal(size=w.shape).astype(w.dtype))
    before = [w.numpy().copy() for w in variables]
    lr, decay = 1e-2, 3.0
    optimizer = adam_optimizer(model, lr, weight_decay=decay)
    assert isinstance(optimizer, keras.optimizers.AdamW)
    # With zero gradients Adam's own update is zero: what moves is the decay alone.
    optimizer.apply_gradients([(tf.zeros_like(w), w) for w in variables])
    for w, old in zip(variables, before):
        if id(w) in kernels:
            np.testing.assert_allclose(w.numpy(), old * (1 - lr * decay), rtol=1e-5, atol=1e-7)
        else:
            np.testing.assert_array_equal(w.numpy(), old)


def test_adam_optimizer_without_decay_is_the_papers_adam(synthetic_dataset):
    from cha_tf.training import adam_optimizer
    model = _tiny_cha(synthetic_dataset)
    optimizer = adam_optimizer(model, 5e-5)
    assert type(optimizer) is keras.optimizers.Adam and optimizer.built
    before = [w.numpy().copy() for w in model.trainable_variables]
    optimizer.apply_gradients([(tf.zeros_like(w), w) for w in model.trainable_variables])
    for w, old in zip(model.trainable_variables, before):
        np.testing.assert_array_equal(w.numpy(), old)
    with pytest.raises(ValueError, match="weight_decay must be >= 0, got -0.1"):
        adam_optimizer(model, 5e-5, weight_decay=-0.1)


def test_weight_decay_trains_resumes_and_shrinks_the_kernels(tmp_path, synthetic_dataset):
    """Same seed and steps, with and without decay: the decayed run's kernels end
    smaller; a resumed decayed run restores AdamW's state and matches its own
    uninterrupted twin."""
    norms = {}
    for name, decay in (("adam", 0.0), ("adamw", 20.0)):
        keras.utils.set_random_seed(3)
        trainer = tiny_trainer(synthetic_dataset, tmp_path / name, 6, eval_every=0,
                               weight_decay=decay)
        trainer.run()
        norms[name] = sum(float(tf.reduce_sum(w * w)) for w in trainer.model.l2_weights())
        if decay:
            final = [w.numpy() for w in trainer.model.weights]
    assert norms["adamw"] < 0.9 * norms["adam"]
    keras.utils.set_random_seed(3)
    half = tiny_trainer(synthetic_dataset, tmp_path / "resumed", 3, eval_every=0, weight_decay=20.0)
    half.run()
    keras.utils.set_random_seed(3)
    rest = tiny_trainer(synthetic_dataset, tmp_path / "resumed", 6, eval_every=0, weight_decay=20.0)
    rest.run()
    assert isinstance(rest.optimizer, keras.optimizers.AdamW)
    for got, want in zip((w.numpy() for w in rest.model.weights), final):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="weight_decay must be >= 0"):
        tiny_trainer(synthetic_dataset, tmp_path / "bad", 2, weight_decay=-1.0)
    assert not os.path.exists(tmp_path / "bad")
