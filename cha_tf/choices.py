"""The choice lists of the package's options, defined once (pure Python, no TensorFlow).

Flags (``train.py``, ``eval.py``, ``tools/publish_run.py``, ``cha_tf.export``,
``cha_tf.pretrained``, the benchmarks) and the library's checks both read these,
so a new choice is added in one place. The test protocols are
``data_utils.windows.PROTOCOLS``.
"""

__all__ = ["PRECISIONS", "ROLLOUTS", "DISTANCES", "LR_SCHEDULES", "STRATEGIES"]

PRECISIONS = ("float32", "mixed_bfloat16")  # compute precisions of CHA
ROLLOUTS = ("unrolled", "loop")  # how the 25-step rollout is built
DISTANCES = ("l2", "l1")  # the D-loss frame distance (Eq. 11)
LR_SCHEDULES = ("constant", "cosine", "exponential")  # Adam's learning rate over the steps
STRATEGIES = ("default", "mirrored", "multi_worker")  # tf.distribute strategies
