"""Which HierarchicalConv1D implementation is fastest for each H level.

  python benchmarks/layers.py [--batches=16,1] [--frames=20] [--runs=15]

Times each implementation (``per_node``, ``fused``, ``im2col``) of the
full-size H3.6M short encoder's three levels: forward + backward at the
training batch, forward only at batch 1 (the forecast). Prints the best of
``--runs`` per cell; the default of ``HierarchicalEncoder(implementations=)``
follows these figures.
"""

import os
import sys
import time

from absl import app, flags

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from cha_tf import cli  # noqa: E402,F401  (hides TensorFlow's start-up lines)
from cha_tf.choices import PRECISIONS  # noqa: E402

_BATCHES = flags.DEFINE_list("batches", ["16", "1"], "Batch sizes to time.")
_FRAMES = flags.DEFINE_integer("frames", 20, "Frames per window (the short window).")
_RUNS = flags.DEFINE_integer("runs", 15, "Timed runs per cell (the best is reported).")
_PRECISION = flags.DEFINE_enum("precision", "float32", list(PRECISIONS),
                               "Compute precision of the levels.")


def _best_ms(fn, runs):
    fn()
    fn()
    best = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return 1e3 * best


def main(argv):
    del argv
    import numpy as np
    import tensorflow as tf

    from cha_tf.encoder import channel_groups
    from cha_tf.layers import IMPLEMENTATIONS, HierarchicalConv1D
    from cha_tf.skeleton import H36M, build_hierarchy

    h = build_hierarchy(H36M)
    levels = [("H1", h.h1_inputs, 64, 54), ("H2", channel_groups(h.h2_inputs, 64), 256, 1280),
              ("H3", channel_groups(h.h3_inputs, 256), 320, 1280)]
    rng = np.random.RandomState(0)
    for batch in (int(b) for b in _BATCHES.value):
        train = batch > 1
        print(f"batch {batch}, {_FRAMES.value} frames, "
              f"{'forward + backward' if train else 'forward'} (ms, best of {_RUNS.value})")
        print(f"  {'level':<6}" + "".join(f"{i:>10}" for i in IMPLEMENTATIONS))
        for name, groups, filters, channels in levels:
            x = tf.constant(rng.normal(size=(batch, _FRAMES.value, channels)).astype("float32"))
            weights = tf.constant(rng.normal(size=(batch, _FRAMES.value,
                                                   filters * len(groups))).astype("float32"))
            row = []
            for impl in IMPLEMENTATIONS:
                layer = HierarchicalConv1D(groups, filters, implementation=impl,
                                           dtype=_PRECISION.value)
                layer(x)

                @tf.function
                def step():
                    with tf.GradientTape() as tape:
                        tape.watch(x)
                        y = tf.cast(layer(x, training=True), tf.float32)
                        loss = tf.reduce_sum(y * weights)
                    grads = tape.gradient(loss, [x] + layer.trainable_variables)
                    return tf.add_n([tf.reduce_sum(g) for g in grads])

                forward = tf.function(lambda: tf.reduce_sum(
                    tf.cast(layer(x, training=False), tf.float32)))
                fn = step if train else forward
                row.append(_best_ms(lambda: fn().numpy(), _RUNS.value))
            print(f"  {name:<6}" + "".join(f"{t:>10.2f}" for t in row), flush=True)
    return 0


if __name__ == "__main__":
    app.run(main)
