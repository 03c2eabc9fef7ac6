"""Score a model or a baseline with the standard protocol and compare with the paper.

  python eval.py --dataset=h36m --data_dir=h3.6m.zip --baseline=zero_velocity
  python eval.py --model_dir=RUN --data_dir=h3.6m.zip [--checkpoint=N] --protocol=256
  python eval.py --saved_model=EXPORT/1 --data_dir=h3.6m.zip --plot_dir=plots
  python eval.py --model_dir=RUN --data_dir=h3.6m.zip --validation=S11 --protocol=256
  python eval.py --model_dir=RUN --data_dir=h3.6m.zip --validation=S11 --protocol=256 \
      --checkpoint=1000-6000      # the mean of the weights of the steps evaluated in 1000-6000

The dataset and statistics of a trained model come from its run directory
(or the SavedModel's metadata); they are never recomputed from other data.
"""

import json
import os
import sys

from absl import app, flags

from cha_tf import cli
from cha_tf.choices import PRECISIONS
from data_utils.windows import PROTOCOLS
from cha_tf.checkpoint_spec import define_checkpoint_flag

cli.define_verbose()

_DATASET = flags.DEFINE_enum("dataset", None, ["h36m", "cmu", "synthetic"],
                             "Dataset (default: the trained model's own).")
_DATA_DIR = flags.DEFINE_string("data_dir", None, "The dataset's .zip archive or folder.")
_PROTOCOL = flags.DEFINE_enum("protocol", "srnn8", list(PROTOCOLS),
                              "srnn8: the 8 windows per action of the paper; 256: 256 windows.")
_VALIDATION = flags.DEFINE_string(
    "validation", None, "Score a split held out of training instead of the test windows: a "
    "training subject for h36m and synthetic (e.g. S11), a training trial for cmu (e.g. 5), as "
    "train.py --validation; its windows are drawn with --protocol, and the report leaves out "
    "the paper's rows (test-set errors). A --model_dir whose weights trained on those files "
    "gets a warning. Default: the test set.")
_BASELINE = flags.DEFINE_enum("baseline", None, ["zero_velocity"],
                              "Score a baseline instead of a model.")
_MODEL_DIR = flags.DEFINE_string("model_dir", None, "A train.py run directory.")
_CHECKPOINT = define_checkpoint_flag(
    "Step N of the run (default latest), best_validation (the evaluated "
    "step of lowest validation error of a run trained with --validation), or a comma list of "
    "steps and A-B ranges (every evaluated step from A to B): the mean of their weights "
    "(stochastic weight averaging) is scored, and written nowhere.")
_PRECISION = flags.DEFINE_enum(
    "precision", None, list(PRECISIONS),
    "Compute precision of --model_dir's model (default: the one it was trained or published "
    "in); e.g. float32 for weights trained with --precision=mixed_bfloat16.")
_SAVED_MODEL = flags.DEFINE_string("saved_model", None, "An exported EXPORT_DIR/VERSION.")
_ACTIONS = flags.DEFINE_string("actions", "all", "'all' or a comma list of actions.")
_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the result JSON here.")
_OUTPUT_MD = flags.DEFINE_string("output_md", None, "Write the markdown tables here.")
_PLOT_DIR = flags.DEFINE_string("plot_dir", None, "Write skeleton strips, GIFs and the error "
                                "plot here.")
_PLOT_ACTIONS = flags.DEFINE_string("plot_actions", "walking",
                                    "Comma list of actions to draw (with --plot_dir).")
_PLOT_WINDOWS = flags.DEFINE_string("plot_windows", "0", "Comma list of window indices to draw.")
_CACHE_DIR = flags.DEFINE_string("cache_dir", None, "Parse cache (default ~/.cache/cha_tf).")
_ALLOW_OTHER_DATASET = flags.DEFINE_bool(
    "allow_other_dataset", False, "Score a model on another dataset than the one it was trained "
    "on (e.g. a synthetic-trained run on Human3.6M, whose files have the same format); "
    "without it eval.py refuses, since the numbers would not be those of the model's task.")


def _plot_windows():
    """``--plot_windows`` as window indices; a UsageError before any scoring."""
    try:
        windows = [int(w) for w in _PLOT_WINDOWS.value.split(",") if w.strip()]
    except ValueError:
        raise app.UsageError(f"--plot_windows={_PLOT_WINDOWS.value}: expected a comma list of "
                             "window indices, e.g. 0,3") from None
    if any(w < 0 for w in windows):
        raise app.UsageError(f"--plot_windows={_PLOT_WINDOWS.value}: indices must be >= 0")
    return windows


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    sources = [n for n, v in (("--baseline", _BASELINE.value), ("--model_dir", _MODEL_DIR.value),
                              ("--saved_model", _SAVED_MODEL.value)) if v]
    if len(sources) != 1:
        raise app.UsageError("give exactly one of --baseline, --model_dir, --saved_model"
                             + (f" (got {', '.join(sources)})" if sources else ""))
    if _CHECKPOINT.value and not _MODEL_DIR.value:
        raise app.UsageError("--checkpoint needs --model_dir")
    if _PRECISION.value and not _MODEL_DIR.value:
        raise app.UsageError("--precision needs --model_dir (a SavedModel has its precision "
                             "built in: export it with --precision)")
    if _BASELINE.value and not _DATASET.value:
        raise app.UsageError("--baseline needs --dataset")
    windows = _plot_windows() if _PLOT_DIR.value else []

    import data_utils
    from data_utils import report
    from data_utils.files import atomic_write

    stats, predictor, model_name, dataset_name = None, None, None, _DATASET.value
    averaged_steps = []  # --checkpoint=A,B,... or A-B: the steps whose weights are averaged
    if _MODEL_DIR.value or _SAVED_MODEL.value:
        from cha_tf.runtime import set_threads
        set_threads(workload="inference")  # before any TensorFlow work
    if _MODEL_DIR.value:
        from cha_tf import run_config
        from cha_tf.loading import load_checkpoints
        from cha_tf.predictors import keras_predictor
        try:
            overrides = {"precision": _PRECISION.value} if _PRECISION.value else None
            model, stats_dict, config, paths = load_checkpoints(
                _MODEL_DIR.value, _CHECKPOINT.value, model_overrides=overrides)
        except (FileNotFoundError, ValueError) as e:
            raise app.UsageError(f"--model_dir={_MODEL_DIR.value}: {e}") from None
        trained_on = config["flags"]["dataset"]
        stats = data_utils.NormStats.from_dict(stats_dict)
        predictor = keras_predictor(model)
        path = run_config.last_checkpoint(paths)  # the last, if averaged
        source, dtype = os.path.basename(path), None
        if len(paths) > 1:  # the steps themselves go into the JSON
            averaged_steps = [run_config.checkpoint_step(p) for p in paths]
            source = (f"mean of {len(paths)} checkpoints, steps {min(averaged_steps)} to "
                      f"{max(averaged_steps)}")
        if "pretrained" in config:  # a pretrained folder: name the checkpoint it came from
            origin_record = config["pretrained"].get("source") or {}
            origin = origin_record.get("checkpoint") or "weights"
            source, dtype = os.path.basename(origin), config["pretrained"]["dtype"]
            averaged = origin_record.get("averaged_checkpoints")
            if averaged:  # python -m cha_tf.pretrained --checkpoint=A,B,...
                source = f"mean of {len(averaged)} checkpoints up to {source}"
        total = run_config.total_iterations(config, path)
        if total is not None and run_config.iterations_before(config):  # a warm start's weights
            source += f" = {total} it."
        if dtype:
            source += f", {dtype}"
        if model.precision != "float32":
            source += f", {model.precision} compute"
        model_name = f"CHA ({os.path.basename(os.path.normpath(_MODEL_DIR.value))}, {source})"
        print(f"loaded {path} ({trained_on}, {model.num_dims} dims)", flush=True)
    elif _SAVED_MODEL.value:
        from cha_tf.export import read_metadata
        from cha_tf.predictors import saved_model_predictor
        meta = read_metadata(_SAVED_MODEL.value)
        trained_on = meta["dataset"]
        stats = data_utils.NormStats.from_dict(meta["stats"])
        predictor = saved_model_predictor(_SAVED_MODEL.value)
        model_name = f"CHA (SavedModel {_SAVED_MODEL.value})"
    else:
        predictor = data_utils.zero_velocity_predictor
        model_name = "zero-velocity"
        trained_on = None
    if trained_on:
        if dataset_name and data_utils.dataset_family(dataset_name) != data_utils.dataset_family(trained_on):
            raise app.UsageError(
                f"the model was trained on {trained_on}; --dataset={dataset_name} does not match")
        if dataset_name and dataset_name != trained_on and not _ALLOW_OTHER_DATASET.value:
            raise app.UsageError(
                f"the model was trained on {trained_on}; --dataset={dataset_name} is another "
                "dataset (pass --allow_other_dataset to score it there anyway)")
        dataset_name = dataset_name or trained_on
    if dataset_name != "synthetic" and not _DATA_DIR.value:
        raise app.UsageError(f"--data_dir is required for --dataset={dataset_name}")

    try:
        data_utils.parse_actions(_ACTIONS.value, dataset_name)
        if _VALIDATION.value:
            data_utils.parse_validation(_VALIDATION.value, dataset_name)
    except ValueError as e:
        raise app.UsageError(str(e)) from None

    dataset = data_utils.load_dataset(dataset_name, _DATA_DIR.value, actions=_ACTIONS.value,
                                      protocol=_PROTOCOL.value, stats=stats,
                                      cache_dir=_CACHE_DIR.value, load_train=stats is None,
                                      validation=_VALIDATION.value)
    if _VALIDATION.value:
        dataset = dataset.validation_split()
        print(f"scoring the validation split: {dataset.validation_holdout} "
              f"({len(dataset.validation_names)} files), not the test set", flush=True)
        if not dataset.test:
            raise app.UsageError(f"--validation={_VALIDATION.value}: no action has windows "
                                 f"({dataset.skipped})")
        if _MODEL_DIR.value:
            seen, complete = run_config.trained_on(config, dataset.validation_names)
            if seen or not complete:
                print(f"warning: {_MODEL_DIR.value}'s weights were trained on "
                      + (f"{len(seen)} of the held-out files (e.g. {seen[0]})" if seen else
                         "files that cannot all be read back (a warm start's source is "
                         "missing), perhaps the held-out ones")
                      + ": this is not an error on unseen data", file=sys.stderr, flush=True)
    result, preds = data_utils.evaluate(predictor, dataset, model_name=model_name,
                                        return_predictions=True)
    if averaged_steps:
        result["averaged_steps"] = averaged_steps
    baselines = {}
    if not _BASELINE.value:
        zv = data_utils.evaluate(data_utils.zero_velocity_predictor, dataset,
                                 model_name="zero-velocity")
        baselines["zero-velocity"] = zv
        result["baselines"] = {"zero_velocity": {"actions": zv["actions"], "average": zv["average"]}}
    print(report.render_terminal(result, baselines), flush=True)
    if _OUTPUT_JSON.value:
        atomic_write(_OUTPUT_JSON.value, json.dumps(result, indent=1))
        print(f"wrote {_OUTPUT_JSON.value}")
    if _OUTPUT_MD.value:
        atomic_write(_OUTPUT_MD.value, report.render_markdown(result, baselines))
        print(f"wrote {_OUTPUT_MD.value}")
    if _PLOT_DIR.value:
        from data_utils import plots
        os.makedirs(_PLOT_DIR.value, exist_ok=True)
        split = "" if dataset.split == "test" else f"_{dataset.split}"
        for action in [a.strip() for a in _PLOT_ACTIONS.value.split(",") if a.strip()]:
            if action not in dataset.test:
                print(f"warning: cannot plot {action}: not scored "
                      f"({dataset.skipped.get(action, 'not in this dataset')})", file=sys.stderr)
                continue
            tw = dataset.test[action]
            for w in windows:
                if not 0 <= w < tw.observed.shape[0]:
                    raise app.UsageError(f"--plot_windows: {action} has windows 0..{tw.observed.shape[0] - 1}")
                stem = os.path.join(_PLOT_DIR.value, f"{dataset_name}{split}_{action}_w{w}")
                title = f"{model_name}: {action}, window {w}"
                plots.plot_strip(stem + ".png", tw.observed_raw[w], tw.future_raw[w],
                                 preds[action][w], dataset.skeleton, title)
                plots.plot_gif(stem + ".gif", tw.observed_raw[w], tw.future_raw[w],
                               preds[action][w], dataset.skeleton, title)
                print(f"wrote {stem}.png and {stem}.gif")
        curves = {model_name: (result["horizons_ms"], result["average"].get("mean", []))}
        for b, r in baselines.items():
            curves[b] = (r["horizons_ms"], r["average"].get("mean", []))
        if not split:  # the paper's rows are test-set errors
            for model, (values, srcs) in report.published_rows(
                    dataset_name, "average", result["horizons_ms"]).items():
                curves[f"{model} (paper, all actions)"] = (result["horizons_ms"], values)
        path = os.path.join(_PLOT_DIR.value,
                            f"{dataset_name}{split}_error_vs_horizon_{_PROTOCOL.value}.png")
        title = f"{dataset_name}, protocol {_PROTOCOL.value}, average over scored actions"
        if split:
            title += f", {dataset.split} ({dataset.validation_holdout} held out)"
        plots.plot_error_curves(path, curves, title)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    cli.run(main)
