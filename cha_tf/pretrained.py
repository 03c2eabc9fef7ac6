"""Compact pretrained weights: a run's checkpoint as float16 arrays + config + stats.

  python -m cha_tf.pretrained --model_dir=runs/h36m_paper --checkpoint=1000 \\
      --output_dir=pretrained/h36m
  python -m cha_tf.pretrained --model_dir=runs/h36m_swa --checkpoint=2000,2500,3000 \\
      --output_dir=pretrained/h36m_swa      # the mean of three checkpoints' weights
  python -m cha_tf.pretrained --model_dir=runs/h36m_swa --checkpoint=1000-6000 \\
      --output_dir=pretrained/h36m_swa      # every evaluated step from 1000 to 6000

A pretrained folder holds ``model.weights.h5`` (Keras's weights file, its
arrays stored as float16), the run's ``config.json`` and ``stats.json`` (the
format: ``cha_tf.preset``). ``cha_tf.loading.load_run``
(and so ``eval.py --model_dir`` and ``python -m cha_tf.export --model_dir``)
reads such a folder like a run directory. Loading casts the weights back to float32; the
published results of a pretrained folder are computed from the rounded
weights, so they reproduce exactly.
"""

import os

from cha_tf.preset import (LEGACY_WEIGHTS_FILE, WEIGHTS_FILE, assign_weights,  # noqa: F401
                           is_pretrained, load_preset, load_weights, save_pretrained, weight_key)

__all__ = ["WEIGHTS_FILE", "LEGACY_WEIGHTS_FILE", "is_pretrained", "save_pretrained",
           "load_weights", "load_preset", "assign_weights", "weight_key", "pretrained_from_run"]


def pretrained_from_run(model_dir, output_dir, checkpoint=None, dtype="float16", precision=None):
    """``python -m cha_tf.pretrained``: a run's checkpoint, or the mean of several
    (any ``--checkpoint`` spec), written as the pretrained folder ``output_dir``
    (refused if it exists). Returns the line the command prints."""
    from cha_tf.config import flag_error
    from cha_tf.loading import load_checkpoints
    from cha_tf.run_config import last_checkpoint, record_path
    with flag_error("model_dir", model_dir):
        model, stats, config, paths = load_checkpoints(model_dir, checkpoint)
    if len(paths) > 1:
        source = {"checkpoint": record_path(last_checkpoint(paths)),
                  "averaged_checkpoints": [record_path(p) for p in paths],
                  "git_commit": config.get("git_commit")}
        origin = f"the mean of {len(paths)} checkpoints (--checkpoint={checkpoint})"
    else:
        source = {"checkpoint": record_path(paths[0]), "git_commit": config.get("git_commit")}
        origin = paths[0]
    out = save_pretrained(model, stats, config, output_dir, dtype, source=source,
                          precision=precision)
    size = os.path.getsize(os.path.join(out, WEIGHTS_FILE)) / 2 ** 20
    return f"wrote {out} ({size:.1f} MB of {dtype} weights from {origin})"


def main(argv):
    from absl import app
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if not FLAGS.model_dir or not FLAGS.output_dir:
        raise app.UsageError("--model_dir and --output_dir are required")
    print(pretrained_from_run(FLAGS.model_dir, FLAGS.output_dir, FLAGS.checkpoint, FLAGS.dtype,
                              FLAGS.precision))
    return 0


if __name__ == "__main__":
    from absl import flags
    flags.DEFINE_string("model_dir", None, "A train.py run directory.")
    from cha_tf import cli
    from cha_tf.checkpoint_spec import define_checkpoint_flag
    define_checkpoint_flag("Checkpoint step (default: latest), best_validation "
                           "(a run trained with --validation), or a comma list of steps and A-B "
                           "ranges (every evaluated step from A to B) whose weights are averaged "
                           "(stochastic weight averaging).")
    flags.DEFINE_string("output_dir", None, "The pretrained folder to create.")
    flags.DEFINE_enum("dtype", "float16", ["float16", "float32"], "Stored weight precision.")
    from cha_tf.choices import PRECISIONS
    flags.DEFINE_enum("precision", None, list(PRECISIONS),
                      "Compute precision of the folder's model (default: the run's own).")
    FLAGS = flags.FLAGS
    cli.run(main)
