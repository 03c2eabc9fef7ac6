"""What ``eval.py`` scores, loaded and named as its report names it.

A ``ScoringSource`` is a predictor (``data_utils.evaluate``'s callable) with
the normalisation statistics it needs, the dataset it was trained on and the
name the tables give it: a run's checkpoint or an average of its checkpoints
(``from_run``), an exported SavedModel (``from_saved_model``) or the
zero-velocity baseline (``zero_velocity``). The dataset rules (a model is
scored on its own dataset unless asked otherwise) are ``dataset_to_score``;
``score`` computes what ``eval.py`` reports (``render_terminal``, ``write_reports``).
"""

import dataclasses
import os

from cha_tf.config import ConfigError, flag_error

__all__ = ["ScoringSource", "from_run", "from_saved_model", "from_litert", "zero_velocity", "dataset_to_score",
           "holdout_warning", "score", "render_terminal", "write_reports"]


@dataclasses.dataclass
class ScoringSource:
    predictor: object
    name: str
    stats: object = None  # data_utils.NormStats, None for a baseline
    trained_on: str = None
    config: dict = None  # a run's config.json
    averaged_steps: list = dataclasses.field(default_factory=list)
    loaded: str = None  # the checkpoint or file the weights came from
    num_dims: int = None

    def loaded_line(self):
        """What ``eval.py`` prints once the weights are loaded (an average says so,
        not only the checkpoint it ends at)."""
        what = self.loaded
        if self.averaged_steps:
            what = f"the {_average_label(self.averaged_steps)}, ending at {self.loaded}"
        return f"loaded {what} ({self.trained_on}, {self.num_dims} dims)"


def _average_label(steps):
    """How an average of the checkpoints of ``steps`` is named."""
    return f"mean of {len(steps)} checkpoints, steps {min(steps)} to {max(steps)}"


def _source_label(config, paths, model):
    """How the report names the weights: the checkpoint, an average, a pretrained
    folder's origin; the iterations behind a warm start; dtype and compute."""
    from cha_tf import run_config
    path = run_config.last_checkpoint(paths)
    label, dtype = os.path.basename(path), None
    if len(paths) > 1:
        label = _average_label([run_config.checkpoint_step(p) for p in paths])
    if "pretrained" in config:  # a pretrained folder: name the checkpoint it came from
        origin_record = config["pretrained"].get("source") or {}
        label = os.path.basename(origin_record.get("checkpoint") or "weights")
        dtype = config["pretrained"]["dtype"]
        averaged = origin_record.get("averaged_checkpoints")
        if averaged:  # python -m cha_tf.pretrained --checkpoint=A,B,...
            label = f"mean of {len(averaged)} checkpoints up to {label}"
    total = run_config.total_iterations(config, path)
    if total is not None and run_config.iterations_before(config):  # a warm start's weights
        label += f" = {total} it."
    if dtype:
        label += f", {dtype}"
    if model.precision != "float32":
        label += f", {model.precision} compute"
    return label


def check_run(model_dir, checkpoint=None):
    """The checkpoint paths ``from_run`` would load, found without TensorFlow
    (``loading.resolve_checkpoints``): a bad ``--model_dir`` or ``--checkpoint``
    is a ``ConfigError`` in a fraction of a second, before TensorFlow starts."""
    from cha_tf.loading import resolve_checkpoints
    with flag_error("model_dir", model_dir):
        return resolve_checkpoints(model_dir, checkpoint)


def from_run(model_dir, checkpoint=None, precision=None):
    """A run directory's (or pretrained folder's) weights: one checkpoint, or the
    mean of several (every ``--checkpoint`` form, ``cha_tf.checkpoint_spec``)."""
    import data_utils
    from cha_tf import run_config
    from cha_tf.loading import load_checkpoints
    from cha_tf.predictors import keras_predictor
    with flag_error("model_dir", model_dir):
        model, stats, config, paths = load_checkpoints(
            model_dir, checkpoint, model_overrides={"precision": precision} if precision else None)
    name = f"CHA ({os.path.basename(os.path.normpath(model_dir))}, " \
           f"{_source_label(config, paths, model)})"
    averaged = [run_config.checkpoint_step(p) for p in paths] if len(paths) > 1 else []
    return ScoringSource(predictor=keras_predictor(model), name=name,
                         stats=data_utils.NormStats.from_dict(stats),
                         trained_on=config["flags"]["dataset"], config=config,
                         averaged_steps=averaged, loaded=run_config.last_checkpoint(paths),
                         num_dims=model.num_dims)


def from_saved_model(export_path):
    """An exported ``EXPORT_DIR/VERSION`` (``cha_tf.export``), with its metadata's
    statistics and dataset."""
    import data_utils
    from cha_tf.export import read_metadata
    from cha_tf.predictors import saved_model_predictor
    meta = read_metadata(export_path)
    return ScoringSource(predictor=saved_model_predictor(export_path),
                         name=f"CHA (SavedModel {export_path})",
                         stats=data_utils.NormStats.from_dict(meta["stats"]),
                         trained_on=meta["dataset"], loaded=export_path)


def from_litert(path):
    """A LiteRT ``forecast_*.tflite`` of ``cha_tf.litert`` (its variant named)."""
    import data_utils
    from cha_tf.predictors import litert_predictor
    predictor = litert_predictor(path)
    meta = predictor.model.metadata
    return ScoringSource(predictor=predictor,
                         name=f"CHA (LiteRT {predictor.model.variant}, {path})",
                         stats=data_utils.NormStats.from_dict(meta["stats"]),
                         trained_on=meta["dataset"], loaded=path)


def zero_velocity():
    import data_utils
    return ScoringSource(predictor=data_utils.zero_velocity_predictor, name="zero-velocity")


def dataset_to_score(source, dataset=None, allow_other=False):
    """The dataset ``source`` is scored on: ``dataset``, else the one it trained on.
    Another family of files is refused; another dataset of the same files (a
    synthetic-trained run on Human3.6M) only with ``allow_other``."""
    import data_utils
    if not source.trained_on:
        return dataset
    if dataset and data_utils.dataset_family(dataset) != data_utils.dataset_family(
            source.trained_on):
        raise ConfigError(f"the model was trained on {source.trained_on}; --dataset={dataset} "
                          "does not match")
    if dataset and dataset != source.trained_on and not allow_other:
        raise ConfigError(f"the model was trained on {source.trained_on}; --dataset={dataset} is "
                          "another dataset (pass --allow_other_dataset to score it there anyway)")
    return dataset or source.trained_on


def holdout_warning(source, model_dir, dataset):
    """A warning (or None) when ``source``'s weights trained on the files of
    ``dataset``'s held-out validation split, themselves or through a warm start."""
    from cha_tf import run_config
    if source.config is None:
        return None
    seen, complete = run_config.trained_on(source.config, dataset.validation_names)
    if not seen and complete:
        return None
    return (f"warning: {model_dir}'s weights were trained on "
            + (f"{len(seen)} of the held-out files (e.g. {seen[0]})" if seen else
               "files that cannot all be read back (a warm start's source is missing), "
               "perhaps the held-out ones")
            + ": this is not an error on unseen data")


def score(source, dataset, zero_velocity_baseline=True):
    """What ``eval.py`` reports of ``source`` on ``dataset``: ``(result, predictions,
    baselines)``. ``result`` is ``data_utils.evaluate``'s (per window too) with the
    out-of-range report of ``data_utils.ood`` and, for an average, its steps;
    ``baselines`` holds zero-velocity on the same windows (``{}`` without it), whose
    average without the flagged windows ``result["baselines"]`` records too."""
    import data_utils
    from data_utils import ood
    result, predictions = data_utils.evaluate(source.predictor, dataset, model_name=source.name,
                                              return_predictions=True, per_window=True)
    result["out_of_distribution"] = ood.ood_report(dataset)
    result["average_without_flagged"] = ood.average_without_flagged(
        result, result["out_of_distribution"])
    if source.averaged_steps:
        result["averaged_steps"] = source.averaged_steps
    baselines = {}
    if zero_velocity_baseline:
        zv = data_utils.evaluate(data_utils.zero_velocity_predictor, dataset,
                                 model_name="zero-velocity", per_window=True)
        zv_without = ood.average_without_flagged(zv, result["out_of_distribution"])
        for entry in zv["actions"].values():
            del entry["window_errors"]  # the model's are kept; the baseline's means suffice
        baselines["zero-velocity"] = zv
        result["baselines"] = {"zero_velocity": {"actions": zv["actions"], "average": zv["average"],
                                                 "average_without_flagged": zv_without}}
    return result, predictions, baselines


def render_terminal(result, baselines):
    """The tables ``eval.py`` prints, then the out-of-range windows and the average
    without them."""
    from data_utils import ood, report
    return report.render_terminal(result, baselines) + "\n" + ood.render_terminal(result)


def write_reports(result, baselines, json_path=None, md_path=None):
    """Write ``result`` as JSON and the markdown tables (each atomically, where given);
    returns the paths written."""
    import json
    from data_utils import ood, report
    from data_utils.files import atomic_write
    written = []
    for path, text in ((json_path, lambda: json.dumps(result, indent=1)),
                       (md_path, lambda: report.render_markdown(result, baselines)
                        + ood.render_markdown(result))):
        if path:
            atomic_write(path, text())
            written.append(path)
    return written
