"""cha_tf.predictors: the Keras predictor's batch shards; cha_tf.runtime.evaluation_shards."""

import numpy as np
import pytest

from cha_tf.model import CHA
from cha_tf.predictors import keras_predictor
from cha_tf.training import evaluation_shards


@pytest.fixture(scope="module")
def small_model():
    # A symbolic rollout loop: each shard is a copy of the graph, traced ~3x faster.
    # Seeded: over random weights the shards' rounding differs by 3e-6 to 6e-6 and
    # now and then passed the 1e-5 the test allows.
    import keras
    keras.utils.set_random_seed(0)
    model = CHA(skeleton="h36m", filters=(4, 8, 8), feature_units=8, decoder_units=8,
                rollout="loop")
    model.build((None, 50, model.num_dims))
    return model


@pytest.mark.parametrize("shards", [2, 3])
def test_sharded_predictor_forecasts_each_window_as_one_part_does(small_model, shards):
    """Every window comes back in its place with the unsharded forecast (to float
    rounding), for batches that split evenly, unevenly and into fewer windows than
    shards (empty parts); one trace per input shape."""
    x = np.random.RandomState(shards).randn(7, 50, small_model.num_dims).astype("float32")
    whole = keras_predictor(small_model)
    sharded = keras_predictor(small_model, shards=shards)
    assert sharded.shards == shards and whole.shards == 1
    for n in (7, 6, 2, 1):
        got = sharded(x[:n])
        assert got.shape == (n, 25, small_model.num_dims)
        np.testing.assert_allclose(got, whole(x[:n]), atol=1e-5, err_msg=f"{n} windows")
    # Forecasts are not permuted: distinct windows give distinct rows.
    assert np.abs(sharded(x)[0] - sharded(x)[1]).max() > 1e-3
    sharded(x)
    assert sharded.function.experimental_get_tracing_count() <= 2  # shapes 7, 6 then None


def test_shards_must_be_positive(small_model):
    with pytest.raises(ValueError, match="shards must be >= 1, got 0"):
        keras_predictor(small_model, shards=0)


@pytest.mark.parametrize("threads, shards", [
    ((1, 2), 2), ((1, 4), 4), ((2, 1), 1), ((1, 1), 1), ((0, 0), 1), ((2, 2), 1), ((0, 2), 1)])
def test_evaluation_shards_follow_one_thread_per_op(threads, shards):
    """One shard per inter-op thread only when each op runs on one thread (training's
    automatic setting on small machines); TensorFlow's default pools (0) keep one."""
    assert evaluation_shards(*threads) == shards
