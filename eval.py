"""Score a model or a baseline with the standard protocol and compare with the paper.

  python eval.py --dataset=h36m --data_dir=h3.6m.zip --baseline=zero_velocity
  python eval.py --model_dir=RUN --data_dir=h3.6m.zip [--checkpoint=N] --protocol=256
  python eval.py --saved_model=EXPORT/1 --data_dir=h3.6m.zip --plot_dir=plots
  python eval.py --litert=EXPORT/1/forecast_int8.tflite --data_dir=h3.6m.zip
  python eval.py --model_dir=RUN --data_dir=h3.6m.zip --validation=S11 --protocol=256
  python eval.py --model_dir=RUN --data_dir=h3.6m.zip --validation=S11 --protocol=256 \
      --checkpoint=1000-6000      # the mean of the weights of the steps evaluated in 1000-6000

The dataset and statistics of a trained model come from its run directory
(or the SavedModel's metadata); they are never recomputed from other data.
"""

import sys

from absl import app, flags

from cha_tf import cli
from cha_tf.choices import PRECISIONS
from data_utils.datasets import DATASETS
from data_utils.windows import PROTOCOLS
from cha_tf.checkpoint_spec import define_checkpoint_flag

cli.define_verbose()

_DATASET = flags.DEFINE_enum("dataset", None, list(DATASETS),
                             "Dataset (default: the trained model's own).")
_DATA_DIR = flags.DEFINE_string("data_dir", None, "The dataset's .zip archive or folder.")
_PROTOCOL = flags.DEFINE_enum(
    "protocol", "srnn8", list(PROTOCOLS), "srnn8: the 8 windows per action of the paper; 256: "
    "256 windows; all: every window of every test file (docs/protocol.md).")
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
_LITERT = flags.DEFINE_string("litert", None, "A LiteRT forecast file, EXPORT_DIR/VERSION/"
                              "forecast_{fp32,float16,int8}.tflite (export --format=litert).")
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


def _check_flags(argv):
    """Contradictory flags fail before anything loads."""
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    sources = [n for n, v in (("--baseline", _BASELINE.value), ("--model_dir", _MODEL_DIR.value),
                              ("--saved_model", _SAVED_MODEL.value),
                              ("--litert", _LITERT.value)) if v]
    if len(sources) != 1:
        raise app.UsageError("give exactly one of --baseline, --model_dir, --saved_model, --litert"
                             + (f" (got {', '.join(sources)})" if sources else ""))
    if _CHECKPOINT.value and not _MODEL_DIR.value:
        raise app.UsageError("--checkpoint needs --model_dir")
    if _PRECISION.value and not _MODEL_DIR.value:
        raise app.UsageError("--precision needs --model_dir (a SavedModel has its precision "
                             "built in: export it with --precision)")
    if _BASELINE.value and not _DATASET.value:
        raise app.UsageError("--baseline needs --dataset")
    return _plot_windows() if _PLOT_DIR.value else []


def _source():
    """The ``cha_tf.scoring.ScoringSource`` the flags name."""
    from cha_tf import scoring
    if not (_MODEL_DIR.value or _SAVED_MODEL.value or _LITERT.value):
        return scoring.zero_velocity()
    if _LITERT.value:
        return scoring.from_litert(_LITERT.value)
    if _MODEL_DIR.value:
        scoring.check_run(_MODEL_DIR.value, _CHECKPOINT.value)  # fails before TensorFlow loads
    from cha_tf.runtime import set_threads
    set_threads(workload="inference")  # before any TensorFlow work
    if _SAVED_MODEL.value:
        return scoring.from_saved_model(_SAVED_MODEL.value)
    source = scoring.from_run(_MODEL_DIR.value, _CHECKPOINT.value, _PRECISION.value)
    print(source.loaded_line(), flush=True)
    return source


def _dataset(source, dataset_name):
    import data_utils
    from cha_tf import scoring
    try:
        data_utils.parse_actions(_ACTIONS.value, dataset_name)
        if _VALIDATION.value:
            data_utils.parse_validation(_VALIDATION.value, dataset_name)
    except ValueError as e:
        raise app.UsageError(str(e)) from None
    dataset = data_utils.load_dataset(dataset_name, _DATA_DIR.value, actions=_ACTIONS.value,
                                      protocol=_PROTOCOL.value, stats=source.stats,
                                      cache_dir=_CACHE_DIR.value, load_train=source.stats is None,
                                      validation=_VALIDATION.value)
    if not _VALIDATION.value:
        return dataset
    dataset = dataset.validation_split()
    print(f"scoring the validation split: {dataset.validation_holdout} "
          f"({len(dataset.validation_names)} files), not the test set", flush=True)
    if not dataset.test:
        raise app.UsageError(f"--validation={_VALIDATION.value}: no action has windows "
                             f"({dataset.skipped})")
    warning = scoring.holdout_warning(source, _MODEL_DIR.value, dataset)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    return dataset


def main(argv):
    windows = _check_flags(argv)
    from cha_tf import scoring

    source = _source()
    dataset_name = scoring.dataset_to_score(source, _DATASET.value, _ALLOW_OTHER_DATASET.value)
    if dataset_name != "synthetic" and not _DATA_DIR.value:
        raise app.UsageError(f"--data_dir is required for --dataset={dataset_name}")
    dataset = _dataset(source, dataset_name)
    result, preds, baselines = scoring.score(source, dataset,
                                             zero_velocity_baseline=not _BASELINE.value)
    print(scoring.render_terminal(result, baselines), flush=True)
    for path in scoring.write_reports(result, baselines, _OUTPUT_JSON.value, _OUTPUT_MD.value):
        print(f"wrote {path}")
    if _PLOT_DIR.value:
        from data_utils import plots
        actions = [a.strip() for a in _PLOT_ACTIONS.value.split(",") if a.strip()]
        try:
            written, warnings = plots.plot_scored(_PLOT_DIR.value, dataset, result, preds,
                                                  baselines, actions, windows, _PROTOCOL.value)
        except ValueError as e:
            raise app.UsageError(str(e)) from None
        for warning in warnings:
            print(f"warning: {warning}", file=sys.stderr)
        for path in written:
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    cli.run(main)
