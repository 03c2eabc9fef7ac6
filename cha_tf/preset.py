"""The pretrained folder: a model's weights as float16 arrays beside its config and statistics.

A folder holds ``weights.npz`` (one array per variable, keyed by its path inside
the model, ``weight_key``), the run's ``config.json`` and ``stats.json``.
``cha_tf.loading`` reads such a folder wherever a run directory is accepted;
``python -m cha_tf.pretrained`` (``cha_tf/pretrained.py``) makes one from a run.
Loading casts the weights back to float32; the published results of a folder
are computed from the rounded weights, so they reproduce exactly.
"""


import os
import shutil
import tempfile

import numpy as np

__all__ = ["WEIGHTS_FILE", "is_pretrained", "save_pretrained", "load_weights", "assign_weights",
           "weight_key"]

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
