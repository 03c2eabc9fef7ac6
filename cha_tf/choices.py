"""The choice lists of the package's options, defined once (pure Python, no TensorFlow).

Flags (``train.py``, ``eval.py``, ``tools/publish_run.py``, ``cha_tf.export``,
``cha_tf.pretrained``, the benchmarks) and the library's checks both read these,
so a new choice is added in one place. The test protocols are
``data_utils.windows.PROTOCOLS``.
"""

__all__ = ["PRECISIONS", "ROLLOUTS", "DISTANCES", "LR_SCHEDULES", "STRATEGIES",
           "IMPLEMENTATIONS", "EXPORT_FORMATS", "LITERT_VARIANTS"]

PRECISIONS = ("float32", "mixed_bfloat16")  # compute precisions of CHA
ROLLOUTS = ("unrolled", "loop")  # how the 25-step rollout is built
DISTANCES = ("l2", "l1")  # the D-loss frame distance (Eq. 11)
LR_SCHEDULES = ("constant", "cosine", "exponential")  # Adam's learning rate over the steps
STRATEGIES = ("default", "mirrored", "multi_worker")  # tf.distribute strategies
IMPLEMENTATIONS = ("per_node", "fused", "im2col", "dense")  # of an H level (cha_tf.layers)
EXPORT_FORMATS = ("savedmodel", "litert")  # python -m cha_tf.export --format
LITERT_VARIANTS = ("fp32", "float16", "int8")  # weight types of a LiteRT export
