"""How fast a training run's periodic evaluation is, four ways.

  python benchmarks/evaluation.py --dataset=h36m --data_dir=h3.6m.zip
      [--model_dir=pretrained/h36m] [--validation=S11 --validation_protocol=256]
      [--evaluations=3] [--settings=reused,reused_sharded] [--output_json=PATH]

Scores the test windows (and a held-out split's, with ``--validation``) as
``train.py``'s periodic evaluation does, ``--evaluations`` times with each
predictor, interleaved (one evaluation of each per round, so a shared
machine's drift falls on all alike), under training's thread pools:

- ``traced_per_evaluation``: a new ``keras_predictor`` for every evaluation,
  as the trainer did before it kept one: each evaluation traces the graph again;
- ``reused``: one predictor for the run (``Trainer.predictor()``, what
  ``train.py`` did until it sharded);
- ``reused_sharded``: the same with each batch split into parts forecast at
  once, ``cha_tf.runtime.evaluation_shards`` of them (at least 2): what
  ``train.py`` does with one thread per op, one part per inter-op thread;
- ``reused_xla``: the same, XLA-compiled (not used by ``train.py``: slower
  under its thread settings on 2 cores, and its predictions differ from the
  plain graph's by up to ~2e-5).

``--settings`` picks some of them (``reused`` always runs: the others are
compared with it). Prints each evaluation's seconds (the first, tracing or
compiling included, and the median of the rest), how many times each
predictor traced its graph, and how far its errors and normalised outputs
are from the plain graph's.
Without ``--model_dir`` the model is a full-size CHA with fresh weights (the
time does not depend on them).
"""

import os
import sys
import time

from absl import app, flags

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from cha_tf import cli  # noqa: E402,F401  (hides TensorFlow's start-up lines)
from data_utils.windows import PROTOCOLS  # noqa: E402

_DATASET = flags.DEFINE_enum("dataset", "synthetic", ["h36m", "cmu", "synthetic"],
                             "Dataset whose windows are scored.")
_DATA_DIR = flags.DEFINE_string("data_dir", None, "The dataset's .zip archive or folder.")
_MODEL_DIR = flags.DEFINE_string(
    "model_dir", None, "A train.py run or pretrained folder (its weights and statistics); "
    "default: a full-size CHA with fresh weights and the dataset's statistics.")
_ACTIONS = flags.DEFINE_string("actions", "all", "Actions to score (comma list or 'all').")
_PROTOCOL = flags.DEFINE_enum("protocol", "srnn8", list(PROTOCOLS), "Test windows.")
_VALIDATION = flags.DEFINE_string("validation", None,
                                  "Also score a held-out split, as train.py --validation.")
_VALIDATION_PROTOCOL = flags.DEFINE_enum("validation_protocol", None, list(PROTOCOLS),
                                         "The held-out split's windows (default --protocol).")
_EVALUATIONS = flags.DEFINE_integer("evaluations", 3, "Evaluations timed per predictor.",
                                    lower_bound=2)
SETTINGS = ("traced_per_evaluation", "reused", "reused_sharded", "reused_xla")
_SETTINGS = flags.DEFINE_list("settings", list(SETTINGS),
                              f"Predictors to time, of {', '.join(SETTINGS)}.")
_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the figures here.")


def check_settings(settings):
    """Raise ``ValueError`` naming any of ``settings`` that is not one of ``SETTINGS``."""
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        raise ValueError(f"unknown {', '.join(unknown)}; choose from {', '.join(SETTINGS)}")


def make_predictors(model, shards=2, settings=SETTINGS):
    """``{setting: () -> predictor}``: what each evaluation of a setting scores with
    (``reused`` always; ``shards`` parts for ``reused_sharded``)."""
    from cha_tf.predictors import keras_predictor
    check_settings(settings)
    options = {"reused": {}, "reused_sharded": {"shards": shards},
               "reused_xla": {"jit_compile": True}}
    out = {}
    for name in SETTINGS:
        if name == "traced_per_evaluation" and name in settings:
            out[name] = lambda: keras_predictor(model)
        elif name == "reused" or (name in settings and name in options):
            kept = keras_predictor(model, **options[name])
            out[name] = lambda kept=kept: kept
    return out


def periodic_evaluation(predictor, dataset):
    """``train.py``'s periodic evaluation (``data_utils.evaluate_with_validation``).
    Returns ``(result, outputs)``: the result dict and the predictor's
    normalised outputs, call by call."""
    import data_utils
    outputs = []

    def recorded(observed):
        outputs.append(predictor(observed))
        return outputs[-1]

    return data_utils.evaluate_with_validation(recorded, dataset, model_name="CHA"), outputs


def _means(result):
    out = {f"test/{a}": e["mean"] for a, e in result["actions"].items()}
    for a, e in (result.get("validation") or {}).get("actions", {}).items():
        out[f"validation/{a}"] = e["mean"]
    return out


def time_settings(make, dataset, evaluations, log=print):
    """Evaluate with every setting ``evaluations`` times, interleaved by round."""
    import numpy as np
    seconds = {name: [] for name in make}
    first, used = {}, {name: [] for name in make}
    for round_ in range(evaluations):
        for name, predictor_for in make.items():
            predictor = predictor_for()
            if all(predictor is not p for p in used[name]):
                used[name].append(predictor)
            t = time.perf_counter()
            result, preds = periodic_evaluation(predictor, dataset)
            seconds[name].append(time.perf_counter() - t)
            log(f"round {round_ + 1}/{evaluations}: {name} {seconds[name][-1]:.1f} s")
            first.setdefault(name, (result, preds))
    reference_result, reference_preds = first["reused"]
    out = {}
    for name, ts in seconds.items():
        result, preds = first[name]
        out[name] = {
            "seconds": ts, "first_s": ts[0], "median_later_s": float(np.median(ts[1:])),
            "total_s": float(sum(ts)),
            "traces": sum(p.function.experimental_get_tracing_count() for p in used[name]),
            "max_abs_error_diff": max(float(np.max(np.abs(np.subtract(v, _means(
                reference_result)[k])))) for k, v in _means(result).items()),
            "max_abs_prediction_diff": max(float(np.max(np.abs(p - q)))
                                           for p, q in zip(preds, reference_preds)),
        }
    base = out["traced_per_evaluation" if "traced_per_evaluation" in out else "reused"]
    for name in out:
        out[name]["speedup_later"] = base["median_later_s"] / out[name]["median_later_s"]
        out[name]["speedup_total"] = base["total_s"] / out[name]["total_s"]
    return out


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if _DATASET.value != "synthetic" and not _DATA_DIR.value:
        raise app.UsageError(f"--data_dir is required for --dataset={_DATASET.value}")
    if _VALIDATION_PROTOCOL.value and not _VALIDATION.value:
        raise app.UsageError("--validation_protocol needs --validation")
    try:
        check_settings(_SETTINGS.value)
    except ValueError as e:
        raise app.UsageError(f"--settings: {e}") from None
    from cha_tf.runtime import evaluation_shards, set_threads
    threads = set_threads()  # as train.py: before any TensorFlow work
    shards = max(2, evaluation_shards(*threads))

    import data_utils
    from cha_tf import hardware, loading, run_config
    from cha_tf.model import CHA

    stats = None
    if _MODEL_DIR.value:
        try:
            model, stats_dict, config, path = loading.load_run(_MODEL_DIR.value)
        except (FileNotFoundError, ValueError) as e:
            raise app.UsageError(f"--model_dir={_MODEL_DIR.value}: {e}") from None
        stats = data_utils.NormStats.from_dict(stats_dict)
    t = time.perf_counter()
    dataset = data_utils.load_dataset(
        _DATASET.value, _DATA_DIR.value, actions=_ACTIONS.value, protocol=_PROTOCOL.value,
        stats=stats, load_train=stats is None, validation=_VALIDATION.value,
        validation_protocol=_VALIDATION_PROTOCOL.value)
    if not _MODEL_DIR.value:
        model = CHA(skeleton=_DATASET.value, used_dims=dataset.stats.used_dims.tolist())
        model.build((None, model.observed_frames, model.num_dims))
        path = "fresh weights, full size"
    windows = sum(w.observed.shape[0] for w in dataset.test.values())
    held_out = sum(w.observed.shape[0] for w in dataset.validation.values())
    print(f"model: {path}; {windows} test windows ({_PROTOCOL.value})"
          + (f", {held_out} validation windows ({dataset.validation_protocol}, "
             f"{dataset.validation_holdout})" if dataset.validation_holdout else "")
          + f"; loaded in {time.perf_counter() - t:.0f} s", flush=True)

    print(f"threads {threads[0] or 'default'}:{threads[1] or 'default'} (intra:inter-op); "
          f"reused_sharded splits batches in {shards}", flush=True)
    figures = time_settings(make_predictors(model, shards, _SETTINGS.value), dataset,
                            _EVALUATIONS.value,
                            log=lambda m: print(m, flush=True))
    print(f"\n{'predictor':<24}{'traces':>7}{'first s':>9}{'later s':>9}{'total s':>9}"
          f"{'x later':>9}{'x total':>9}{'max |d err|':>13}{'max |d pred|':>14}")
    for name, f in figures.items():
        print(f"{name:<24}{f['traces']:>7}{f['first_s']:>9.1f}{f['median_later_s']:>9.1f}"
              f"{f['total_s']:>9.1f}"
              f"{f['speedup_later']:>9.2f}{f['speedup_total']:>9.2f}"
              f"{f['max_abs_error_diff']:>13.2e}{f['max_abs_prediction_diff']:>14.2e}")
    if _OUTPUT_JSON.value:
        import tensorflow as tf
        record = {"machine": {"cpus": os.cpu_count(), "cpu_model": hardware.cpu_info()["model"],
                              "tensorflow": tf.__version__},
                  "flags": {k: flags.FLAGS[k].value for k in (
                      "dataset", "model_dir", "actions", "protocol", "validation",
                      "validation_protocol", "evaluations", "settings")},
                  "threads": {"intra_op": threads[0], "inter_op": threads[1]},
                  "shards": shards,
                  "model": path, "test_windows": windows, "validation_windows": held_out,
                  "commit": run_config.git_commit(), "settings": figures}
        run_config.write_json_atomic(_OUTPUT_JSON.value, record)
        print(f"wrote {_OUTPUT_JSON.value}")
    return 0


if __name__ == "__main__":
    app.run(main)
