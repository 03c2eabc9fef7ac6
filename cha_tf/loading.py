"""One loader: a CHA model from a run's checkpoint, an average of its checkpoints,
or a pretrained folder.

``load_checkpoints`` takes every ``--checkpoint`` value (``cha_tf.checkpoint_spec``)
and is what ``eval.py``, ``cha_tf.export``, ``cha_tf.pretrained`` and
``tools/publish_run.py`` call; ``load_run`` loads one set of weights and
``average_checkpoints`` the element-wise mean of several. The records they read
(``config.json``, ``stats.json``, step resolution) are ``cha_tf.run_config``'s,
the pretrained folder format ``cha_tf.pretrained``'s.
"""

import os

import numpy as np

from cha_tf import preset, run_config, run_dir
from cha_tf.checkpoint_spec import CheckpointError, range_part
from cha_tf.run_config import (available_steps, checkpoint_path, checkpoint_step,
                               read_run_config, read_stats, resolve_checkpoint_spec)

__all__ = ["load_run", "load_checkpoints", "average_checkpoints", "restore_weights",
           "named_steps", "resolve_checkpoints"]


def named_steps(model_dir, spec):
    """The steps ``spec`` names (``run_config.named_steps``), ``[]`` for the latest,
    ``best_validation`` or a path; a pretrained folder (one set of weights) takes
    no step: a ValueError."""
    text = str(spec or "").strip()
    names_steps = "," in text or text.isdigit() or range_part(text) is not None
    if names_steps and preset.is_pretrained(model_dir):
        raise ValueError(f"{model_dir} is a pretrained folder (one set of weights); "
                         f"--checkpoint={text} does not apply")
    return run_config.named_steps(model_dir, spec) or []


def load_run(model_dir, checkpoint=None, model_overrides=None):
    """Rebuild a trained CHA from its run directory.

    Args:
      model_dir: the ``--model_dir`` of ``train.py``, or a pretrained folder
        (``cha_tf.preset``).
      checkpoint: a step number (``ckpt-N``), ``"best_validation"`` (the
        evaluated step of lowest validation error), a checkpoint path, or None
        for the latest. Several steps (a weight average) are refused here:
        ``average_checkpoints``.
      model_overrides: CHA arguments that change how, not what, it computes
        (``precision``, ``reuse_convolutions``, ``rollout``, ``implementations``,
        ``inference_implementations``).

    Returns:
      ``(model, stats_dict, config, checkpoint_path)``.
    """
    config, stats, path = _resolve_one(model_dir, checkpoint)  # before TensorFlow loads
    from cha_tf.model import CHA
    overrides = dict(model_overrides or {})
    allowed = {"precision", "reuse_convolutions", "rollout", "implementations",
               "inference_implementations"}
    if set(overrides) - allowed:
        raise ValueError(f"model_overrides may only set {sorted(allowed)}, got {sorted(overrides)}")
    model = CHA.from_config({**config["model"], **overrides})
    model.build((None, model.observed_frames, model.num_dims))
    if preset.is_pretrained(model_dir):
        path = preset.load_weights(model, model_dir)
    else:
        restore_weights(model, path, model_dir, offer_previous=checkpoint is None)
    _check_stats(model_dir, stats, model)
    return model, stats, config, path


def _resolve_one(model_dir, checkpoint=None):
    """``(config, stats, path)`` of ``load_run``'s weights, without TensorFlow: the
    records read and the checkpoint named (a pretrained folder's path is the folder)."""
    config = read_run_config(model_dir)
    stats = read_stats(model_dir)
    if preset.is_pretrained(model_dir):
        if checkpoint is not None:
            raise ValueError(f"{model_dir} is a pretrained folder (one set of weights); "
                             f"--checkpoint={checkpoint} does not apply")
        return config, stats, model_dir
    ckpt_dir = os.path.join(model_dir, "checkpoints")
    checkpoint = resolve_checkpoint_spec(model_dir, checkpoint)
    steps = named_steps(model_dir, checkpoint)
    if len(steps) > 1:
        raise ValueError(
            f"--checkpoint={checkpoint} names {len(steps)} steps, a weight average: score it "
            f"with eval.py --checkpoint={checkpoint}, or write it with python -m "
            f"cha_tf.pretrained --checkpoint={checkpoint} --output_dir=DIR and use DIR")
    if steps:
        checkpoint = steps[0]  # "N", or a range A-B that holds one evaluated step
    if checkpoint is None:
        path = run_dir.latest_checkpoint(ckpt_dir)
        if path is None:
            raise FileNotFoundError(f"no checkpoint in {ckpt_dir}")
    elif str(checkpoint).isdigit():
        path = checkpoint_path(model_dir, int(checkpoint))
    else:
        path = str(checkpoint)
    return config, stats, path


def resolve_checkpoints(model_dir, checkpoint=None):
    """The checkpoint paths ``load_checkpoints(model_dir, checkpoint)`` would read
    (one, or the averaged ones in order; a pretrained folder: the folder), found
    without loading TensorFlow: a bad directory or ``--checkpoint`` fails here
    with the error ``load_checkpoints`` gives, before any model is built."""
    steps = named_steps(model_dir, checkpoint)
    if len(steps) > 1:
        return _averaged_paths(model_dir, steps)
    return [_resolve_one(model_dir, steps[0] if steps else checkpoint)[2]]


def _readable(model, path):
    import tensorflow as tf
    try:
        tf.train.Checkpoint(model=model).restore(path).expect_partial() \
            .assert_existing_objects_matched()
        return None
    except run_dir.unreadable_checkpoint_errors() as e:
        return e


def restore_weights(model, path, model_dir=None, offer_previous=False):
    """Restore ``model``'s weights from checkpoint ``path``; a checkpoint that cannot
    be read is a ``CheckpointError`` naming it (with ``offer_previous``, also
    the newest earlier step of ``model_dir`` that reads, as train.py's resume
    falls back to it)."""
    error = _readable(model, path)
    if error is None:
        return path
    why = f"{type(error).__name__}: {(str(error).splitlines() or [''])[0][:160]}"
    message = f"checkpoint {path} is unreadable ({why})"
    step = checkpoint_step(path)
    if offer_previous and model_dir and step is not None:
        for earlier in reversed([s for s in available_steps(model_dir) if s < step]):
            if _readable(model, checkpoint_path(model_dir, earlier)) is None:
                message += f"; the previous readable one is step {earlier} (--checkpoint={earlier})"
                break
        else:
            message += "; no earlier checkpoint of the run reads either"
    raise CheckpointError(message)


def _check_stats(model_dir, stats, model):
    if len(stats["used_dims"]) != model.num_dims:
        raise ValueError(
            f"{model_dir}: statistics use {len(stats['used_dims'])} dims, the model {model.num_dims}")


def average_checkpoints(model_dir, steps, model_overrides=None):
    """A run's weights averaged uniformly over the checkpoints at ``steps``.

    Stochastic weight averaging (Izmailov et al., "Averaging weights leads to
    wider optima and better generalization", UAI 2018): the mean of the weights
    a run passes through at a constant (or cycling) learning rate, in place of
    its last point. Each step must have a kept checkpoint (a recent one or an
    evaluated one, ``run_config.checkpoint_path``); the sums are kept in
    float64.

    Returns ``(model, stats_dict, config, checkpoint_paths)`` like
    ``load_run``, the model holding the mean weights.
    """
    paths = _averaged_paths(model_dir, steps)
    model, stats, config, _ = load_run(model_dir, paths[0], model_overrides)
    sums = {preset.weight_key(v): np.asarray(v.numpy(), np.float64) for v in model.weights}
    for path in paths[1:]:
        restore_weights(model, path)
        for v in model.weights:
            sums[preset.weight_key(v)] += np.asarray(v.numpy(), np.float64)
    preset.assign_weights(model, {k: total / len(paths) for k, total in sums.items()},
                   f"the mean of {len(paths)} checkpoints of {model_dir}")
    return model, stats, config, paths


def _averaged_paths(model_dir, steps):
    if preset.is_pretrained(model_dir):
        raise ValueError(f"{model_dir} is a pretrained folder (one set of weights); averaging "
                         "needs a train.py run directory")
    steps = [int(s) for s in steps]
    if len(steps) < 2:
        raise ValueError(f"averaging needs at least two checkpoint steps, got {steps}")
    repeated = sorted({s for s in steps if steps.count(s) > 1})
    if repeated:
        raise ValueError(f"checkpoint steps {repeated} are listed more than once")
    return [checkpoint_path(model_dir, s) for s in steps]


def load_checkpoints(model_dir, checkpoint=None, model_overrides=None):
    """``load_run``, or ``average_checkpoints`` when ``checkpoint``
    names several steps (``"A,B"``, ``"A-B"``: ``run_config.named_steps``).

    Returns ``(model, stats_dict, config, paths)``: the one checkpoint loaded,
    or the averaged ones in the order named.
    """
    steps = named_steps(model_dir, checkpoint)
    if len(steps) > 1:
        return average_checkpoints(model_dir, steps, model_overrides)
    model, stats, config, path = load_run(
        model_dir, steps[0] if steps else checkpoint, model_overrides)
    return model, stats, config, [path]
