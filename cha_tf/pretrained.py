"""Compact pretrained weights: a run's checkpoint as float16 arrays + config + stats.

  python -m cha_tf.pretrained --model_dir=runs/h36m_paper --checkpoint=1000 \\
      --output_dir=pretrained/h36m
  python -m cha_tf.pretrained --model_dir=runs/h36m_swa --checkpoint=2000,2500,3000 \\
      --output_dir=pretrained/h36m_swa      # the mean of three checkpoints' weights
  python -m cha_tf.pretrained --model_dir=runs/h36m_swa --checkpoint=1000-6000 \\
      --output_dir=pretrained/h36m_swa      # every evaluated step from 1000 to 6000

A pretrained folder holds ``weights.npz`` (one float16 array per variable,
keyed by its path inside the model), the run's ``config.json`` and
``stats.json``. ``cha_tf.run_config.load_run`` (and so ``eval.py
--model_dir`` and ``python -m cha_tf.export --model_dir``) reads such a folder
like a run directory. Loading casts the weights back to float32; the
published results of a pretrained folder are computed from the rounded
weights, so they reproduce exactly.
"""

import os
import shutil
import tempfile

import numpy as np

__all__ = ["WEIGHTS_FILE", "is_pretrained", "save_pretrained", "load_weights", "assign_weights",
           "weight_key", "average_checkpoints", "load_checkpoints"]

WEIGHTS_FILE = "weights.npz"


def is_pretrained(path):
    return os.path.isfile(os.path.join(path, WEIGHTS_FILE))


def weight_key(variable):
    """A weight's path without the model's own (instance-numbered) name:
    ``cha_3/long_encoder/h1/node0_kernel`` -> ``long_encoder/h1/node0_kernel``."""
    return variable.path.split("/", 1)[1]


def save_pretrained(model, stats, config, output_dir, dtype="float16", source=None,
                    precision=None):
    """Write ``model``'s weights (as ``dtype``), ``config`` and ``stats`` to ``output_dir``.

    ``precision``: the compute precision the folder's model runs in
    (``"float32"`` / ``"mixed_bfloat16"``; None: the run's own). Weights trained
    in bfloat16 are float32 variables, so a folder may serve them in float32;
    the training precision is kept as ``pretrained.trained_precision``.

    Refuses an existing ``output_dir`` (nothing is overwritten) and writes
    through a temporary folder, so a failure leaves nothing behind.
    """
    from cha_tf import run_config
    if os.path.exists(output_dir):
        raise FileExistsError(f"{output_dir} already exists; pretrained folders are never "
                              "overwritten")
    arrays = {}
    for v in model.weights:
        value = np.asarray(v.numpy())
        if np.abs(value).max(initial=0) >= np.finfo(dtype).max:
            raise ValueError(f"{v.path} does not fit {dtype} (max |w| {np.abs(value).max()})")
        arrays[weight_key(v)] = value.astype(dtype)
    parent = os.path.dirname(os.path.abspath(output_dir))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".pretrained-", dir=parent)
    try:
        np.savez_compressed(os.path.join(tmp, WEIGHTS_FILE), **arrays)
        model_config = model.get_config()
        trained_precision = model_config.get("precision")
        if precision is not None:
            from cha_tf.model import PRECISIONS
            if precision not in PRECISIONS:
                raise ValueError(f"precision must be 'float32' or 'mixed_bfloat16', got "
                                 f"{precision!r}")
            model_config["precision"] = precision
        config = dict(config, model=model_config, pretrained={
            "dtype": dtype, "source": source, "num_weights": len(arrays),
            "trained_precision": trained_precision})
        run_config.write_json_atomic(os.path.join(tmp, run_config.CONFIG_FILE), config)
        run_config.write_json_atomic(os.path.join(tmp, run_config.STATS_FILE), stats)
        for name in os.listdir(tmp):
            os.chmod(os.path.join(tmp, name), 0o644)
        os.chmod(tmp, 0o755)
        os.rename(tmp, output_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return output_dir


def assign_weights(model, arrays, source):
    """Assign ``{weight_key: array}`` to a built ``model``; every key and shape is
    checked before any weight changes. ``source`` names the arrays in errors."""
    keys = {weight_key(v): v for v in model.weights}
    missing, unexpected = sorted(set(keys) - set(arrays)), sorted(set(arrays) - set(keys))
    if missing or unexpected:
        raise ValueError(f"{source} does not match the model: missing {missing[:5]}, "
                         f"unexpected {unexpected[:5]}")
    for k, v in keys.items():
        if tuple(np.shape(arrays[k])) != tuple(v.shape):
            raise ValueError(f"{source}: {k} has shape {np.shape(arrays[k])}, the model "
                             f"{tuple(v.shape)}")
    for k, v in keys.items():
        v.assign(np.asarray(arrays[k]).astype(v.dtype))


def load_weights(model, path):
    """Assign a pretrained folder's weights to a built ``model`` (float32)."""
    file = os.path.join(path, WEIGHTS_FILE)
    with np.load(file) as data:
        stored = {k: data[k] for k in data.files}
    assign_weights(model, stored, file)


def average_checkpoints(model_dir, steps, model_overrides=None):
    """A run's weights averaged uniformly over the checkpoints at ``steps``.

    Stochastic weight averaging (Izmailov et al., "Averaging weights leads to
    wider optima and better generalization", UAI 2018): the mean of the weights
    a run passes through at a constant (or cycling) learning rate, in place of
    its last point. Each step must have a kept checkpoint (a recent one or an
    evaluated one, ``run_config.checkpoint_path``); the sums are kept in
    float64.

    Returns ``(model, stats_dict, config, checkpoint_paths)`` like
    ``run_config.load_run``, the model holding the mean weights.
    """
    from cha_tf import run_config
    if is_pretrained(model_dir):
        raise ValueError(f"{model_dir} is a pretrained folder (one set of weights); averaging "
                         "needs a train.py run directory")
    steps = [int(s) for s in steps]
    if len(steps) < 2:
        raise ValueError(f"averaging needs at least two checkpoint steps, got {steps}")
    repeated = sorted({s for s in steps if steps.count(s) > 1})
    if repeated:
        raise ValueError(f"checkpoint steps {repeated} are listed more than once")
    paths = [run_config.checkpoint_path(model_dir, s) for s in steps]
    model, stats, config, _ = run_config.load_run(model_dir, paths[0], model_overrides)
    sums = {weight_key(v): np.asarray(v.numpy(), np.float64) for v in model.weights}
    for path in paths[1:]:
        run_config.restore_weights(model, path)
        for v in model.weights:
            sums[weight_key(v)] += np.asarray(v.numpy(), np.float64)
    assign_weights(model, {k: total / len(paths) for k, total in sums.items()},
                   f"the mean of {len(paths)} checkpoints of {model_dir}")
    return model, stats, config, paths


def load_checkpoints(model_dir, checkpoint=None, model_overrides=None):
    """``run_config.load_run``, or ``average_checkpoints`` when ``checkpoint``
    names several steps (``"A,B"``, ``"A-B"``: ``run_config.named_steps``).

    Returns ``(model, stats_dict, config, paths)``: the one checkpoint loaded,
    or the averaged ones in the order named.
    """
    from cha_tf import run_config
    steps = run_config.named_steps(model_dir, checkpoint) or []
    if len(steps) > 1:
        return average_checkpoints(model_dir, steps, model_overrides)
    model, stats, config, path = run_config.load_run(
        model_dir, steps[0] if steps else checkpoint, model_overrides)
    return model, stats, config, [path]


def main(argv):
    from absl import app
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if not FLAGS.model_dir or not FLAGS.output_dir:
        raise app.UsageError("--model_dir and --output_dir are required")
    try:
        model, stats, config, paths = load_checkpoints(FLAGS.model_dir, FLAGS.checkpoint)
    except (FileNotFoundError, ValueError) as e:
        raise app.UsageError(f"--model_dir={FLAGS.model_dir}: {e}") from None
    from cha_tf.run_config import last_checkpoint, record_path
    if len(paths) > 1:
        source = {"checkpoint": record_path(last_checkpoint(paths)),
                  "averaged_checkpoints": [record_path(p) for p in paths],
                  "git_commit": config.get("git_commit")}
        origin = f"the mean of {len(paths)} checkpoints (--checkpoint={FLAGS.checkpoint})"
    else:
        source = {"checkpoint": record_path(paths[0]), "git_commit": config.get("git_commit")}
        origin = paths[0]
    out = save_pretrained(model, stats, config, FLAGS.output_dir, FLAGS.dtype, source=source,
                          precision=FLAGS.precision)
    size = os.path.getsize(os.path.join(out, WEIGHTS_FILE)) / 2 ** 20
    print(f"wrote {out} ({size:.1f} MB of {FLAGS.dtype} weights from {origin})")
    return 0


if __name__ == "__main__":
    from absl import app, flags
    flags.DEFINE_string("model_dir", None, "A train.py run directory.")
    from cha_tf import cli
    from cha_tf.checkpoint_spec import define_checkpoint_flag
    define_checkpoint_flag("Checkpoint step (default: latest), best_validation "
                           "(a run trained with --validation), or a comma list of steps and A-B "
                           "ranges (every evaluated step from A to B) whose weights are averaged "
                           "(stochastic weight averaging).")
    flags.DEFINE_string("output_dir", None, "The pretrained folder to create.")
    flags.DEFINE_enum("dtype", "float16", ["float16", "float32"], "Stored weight precision.")
    from cha_tf.model import PRECISIONS
    flags.DEFINE_enum("precision", None, list(PRECISIONS),
                      "Compute precision of the folder's model (default: the run's own).")
    FLAGS = flags.FLAGS
    cli.run(main)
