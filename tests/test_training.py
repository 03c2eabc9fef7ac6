"""cha_tf.training.restore_latest: what a resume restores, skips and says."""

import gc
import logging
import os

import keras
import numpy as np
import pytest
import tensorflow as tf

from cha_tf.training import restore_latest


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
