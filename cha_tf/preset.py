"""The pretrained folder (a preset): a model's weights beside its config and statistics.

Laid out like a KerasHub preset: ``model.weights.h5`` is Keras's own weights
file (written by ``model.save_weights``, its arrays then stored as float16 to
halve it; ``model.load_weights`` reads it into a float32 model exactly),
``config.json`` the run's record with the model's Keras config under
``"model"``, ``stats.json`` the normalisation statistics. ``load_preset(path)``
returns the built model and its statistics in one call; with plain Keras::

    config = json.load(open("pretrained/h36m/config.json"))["model"]
    model = cha_tf.CHA.from_config(config)
    model.build((None, model.observed_frames, model.num_dims))
    model.load_weights("pretrained/h36m/model.weights.h5")

Folders written before 2026-12-21 hold ``weights.npz`` (one float16 array per
variable, keyed by ``weight_key``) instead; they load the same way here.
``cha_tf.loading`` reads a folder wherever a run directory is accepted;
``python -m cha_tf.pretrained`` (``cha_tf/pretrained.py``) makes one from a run.
The published results of a folder are computed from its rounded weights, so
they reproduce exactly.
"""

import json
import os
import shutil
import tempfile

import numpy as np

__all__ = ["WEIGHTS_FILE", "LEGACY_WEIGHTS_FILE", "is_pretrained", "weights_file",
           "save_pretrained", "load_weights", "load_preset", "assign_weights", "weight_key"]

WEIGHTS_FILE = "model.weights.h5"  # what folders hold (Keras's weights format)
LEGACY_WEIGHTS_FILE = "weights.npz"  # what folders written before 2026-12-21 hold


def weights_file(path):
    """The weights file of the pretrained folder ``path`` (Keras's, else the legacy
    ``weights.npz``), or None when ``path`` is no pretrained folder."""
    for name in (WEIGHTS_FILE, LEGACY_WEIGHTS_FILE):
        if os.path.isfile(os.path.join(path, name)):
            return os.path.join(path, name)
    return None


def is_pretrained(path):
    return weights_file(path) is not None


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
    for v in model.weights:
        value = np.asarray(v.numpy())
        if np.abs(value).max(initial=0) >= np.finfo(dtype).max:
            raise ValueError(f"{v.path} does not fit {dtype} (max |w| {np.abs(value).max()})")
    parent = os.path.dirname(os.path.abspath(output_dir))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".pretrained-", dir=parent)
    try:
        num_weights = _save_keras_weights(model, os.path.join(tmp, WEIGHTS_FILE), dtype)
        model_config = model.get_config()
        trained_precision = model_config.get("precision")
        if precision is not None:
            from cha_tf.model import PRECISIONS
            if precision not in PRECISIONS:
                raise ValueError(f"precision must be 'float32' or 'mixed_bfloat16', got "
                                 f"{precision!r}")
            model_config["precision"] = precision
        config = dict(config, model=model_config, pretrained={
            "dtype": dtype, "source": source, "num_weights": num_weights,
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


def _save_keras_weights(model, file, dtype):
    """``model.save_weights``, its arrays stored as ``dtype`` (float16 halves the
    file; HDF5 does not reclaim deleted data, so the file is copied over, groups
    and attributes as Keras wrote them); returns how many arrays it holds."""
    import h5py
    full = file[:-len(".weights.h5")] + ".float32.weights.h5"
    model.save_weights(full)
    count = [0]

    def copy(source, target):
        for key, value in source.attrs.items():
            target.attrs[key] = value
        for name, item in source.items():
            if isinstance(item, h5py.Dataset):
                data = item[()]
                stored = target.create_dataset(name, data=data.astype(dtype)
                                               if data.dtype.kind == "f" else data)
                for key, value in item.attrs.items():
                    stored.attrs[key] = value
                count[0] += 1
            else:
                copy(item, target.create_group(name))

    try:
        with h5py.File(full, "r") as source, h5py.File(file, "w") as target:
            copy(source, target)
    finally:
        os.remove(full)
    return count[0]


def load_weights(model, path):
    """Assign a pretrained folder's weights to a built ``model`` (float32): Keras's
    ``model.load_weights`` of ``model.weights.h5``, or a legacy ``weights.npz``."""
    file = weights_file(path)
    if file is None:
        raise FileNotFoundError(f"{path} is not a pretrained folder: neither {WEIGHTS_FILE} "
                                f"nor {LEGACY_WEIGHTS_FILE}")
    if file.endswith(LEGACY_WEIGHTS_FILE):
        with np.load(file) as data:
            stored = {k: data[k] for k in data.files}
        assign_weights(model, stored, file)
        return file
    try:
        model.load_weights(file)
    except ValueError as e:
        raise ValueError(f"{file} does not match the model: {(str(e).splitlines() or [''])[0]}") from None
    return file


def load_preset(path, **model_overrides):
    """``(model, stats)``: the built CHA of a pretrained folder with its weights, and
    its normalisation statistics (``data_utils.NormStats``), in one call.
    ``model_overrides``: how, not what, it computes (e.g. ``precision="float32"``)."""
    import data_utils
    from cha_tf.model import CHA
    with open(os.path.join(path, "config.json")) as f:
        config = json.load(f)
    with open(os.path.join(path, "stats.json")) as f:
        stats = data_utils.NormStats.from_dict(json.load(f))
    model = CHA.from_config({**config["model"], **model_overrides})
    model.build((None, model.observed_frames, model.num_dims))
    load_weights(model, path)
    return model, stats
