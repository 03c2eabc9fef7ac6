"""Publish a training run: evaluation under both protocols, curves and a run record.

  python tools/publish_run.py --model_dir=runs/h36m_paper --data_dir=/data/h3.6m.zip \\
      --output_dir=results/h36m/h36m_paper_settings [--checkpoint=N, A,B,... or A-B] \\
      [--pretrained_dir=pretrained/h36m] \\
      [--compare=runs/other_run,results/published_folder] [--plot_actions=walking]

Writes, into ``--output_dir`` (built in a temporary folder next to it and
swapped in only when everything succeeded, so a failure leaves the previous
results untouched):

- ``eval_srnn8.json/.md/.txt`` and ``eval_256.json/.md``: what ``eval.py`` writes
  and prints for each protocol;
- ``plots/``: ``eval.py --plot_dir``'s error-versus-horizon plot and skeleton strips;
- ``training_curves.png``: loss and the periodic test error against the step
  (``data_utils.plots.plot_training_curves``), beside the ``--compare`` runs;
- ``metrics.jsonl``, ``eval_history.jsonl``: the run's own logs;
- ``run.json``: command, commit(s), warm start, iterations, compute time and
  the average errors beside zero-velocity.

With ``--pretrained_dir`` the checkpoint is first written as a float16
pretrained folder (as ``python -m cha_tf.pretrained``, which refuses an existing
folder), the published numbers are those of the shipped weights, and the
folder gets its ``eval_srnn8.json/.md`` and ``eval_256.json/.md``.
Only wires flags to library calls: ``cha_tf.pretrained.pretrained_from_run``,
``cha_tf.scoring`` (what ``eval.py`` computes, with one loaded model for both
protocols) and ``data_utils``.
"""

import json
import os
import shutil
import sys
import tempfile

from absl import app, flags

from cha_tf import cli
from cha_tf.choices import PRECISIONS
from cha_tf.checkpoint_spec import define_checkpoint_flag

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from cha_tf import run_config, run_dir  # noqa: E402  (light: TensorFlow loads inside its functions)
from cha_tf.pretrained import pretrained_from_run  # noqa: E402
from data_utils.files import atomic_write  # noqa: E402

_MODEL_DIR = flags.DEFINE_string("model_dir", None, "The train.py run directory.")
_DATA_DIR = flags.DEFINE_string("data_dir", None, "The dataset's .zip archive or folder "
                                "(not needed for synthetic runs).")
_OUTPUT_DIR = flags.DEFINE_string("output_dir", None, "The results folder to (re)write.")
_CHECKPOINT = define_checkpoint_flag(
    "Step of the run (default: latest), best_validation (the evaluated "
    "step of lowest validation error, for runs trained with --validation), or a comma list of "
    "steps and A-B ranges (every evaluated step from A to B) whose weights are averaged and "
    "published (stochastic weight averaging; the curves and iteration count run to the last "
    "step).")
_PRETRAINED_DIR = flags.DEFINE_string(
    "pretrained_dir", None, "Also write the checkpoint as a pretrained folder here and publish "
    "the numbers of those (float16) weights.")
_COMPARE = flags.DEFINE_list("compare", [], "Other run directories (or published results "
                              "folders, with their logs and run.json) drawn in the curves.")
_PLOT_ACTIONS = flags.DEFINE_string("plot_actions", "walking", "Actions eval.py draws.")
_PRECISION = flags.DEFINE_enum(
    "precision", None, list(PRECISIONS),
    "Compute precision of the published numbers and of the pretrained folder's model "
    "(default: the run's own; float32 for a bf16-trained run's weights at full precision).")
# Gaps between logged steps longer than this are pauses (a run stopped and resumed later), not compute.
_PAUSE_S = 600


def _record_path(path):
    """``path`` for run.json's path fields: relative to the project, absolute when outside it."""
    return run_config.record_path(path, ROOT)


def _project_path(path):
    """``_record_path(path)``, saying so when it is outside the project."""
    recorded = _record_path(path)
    return f"{recorded} (outside the project)" if os.path.isabs(recorded) else recorded


def _run_record(run_dir):
    """A run directory's ``config.json``, or a published folder's ``run.json``."""
    for name in ("config.json", "run.json"):
        if os.path.isfile(os.path.join(run_dir, name)):
            return json.load(open(os.path.join(run_dir, name)))
    raise app.UsageError(f"{run_dir} has neither config.json (a train.py run) nor run.json "
                         "(a published results folder)")


def _shifted(run_dir):
    """``(label, metrics, history)`` of a run (or published results folder), its
    steps counted on from the iterations behind its warm start
    (``run_config.iterations_before``: a run's ``ckpt-N`` or a pretrained
    folder), so a continuation lines up with the run it continues."""
    metrics = run_config.read_jsonl(os.path.join(run_dir, "metrics.jsonl"))
    history = run_config.read_jsonl(os.path.join(run_dir, "eval_history.jsonl"))
    label = os.path.basename(os.path.normpath(run_dir))
    offset = run_config.iterations_before(_run_record(run_dir))
    if offset:
        metrics = [dict(m, step=m["step"] + offset) for m in metrics]
        history = [dict(h, step=h["step"] + offset) for h in history]
        label += f" (warm start at step {offset})"
    return label, metrics, history


def _averaged_point(results_dir, label):
    """``{label: (iterations, horizons_ms, errors)}`` of a published results folder
    whose model is a mean of checkpoints (its ``run.json`` lists them): its
    8-window average, which none of its curve's checkpoints has; ``{}`` for
    any other folder or run."""
    record_path = os.path.join(results_dir, "run.json")
    eval_path = os.path.join(results_dir, "eval_srnn8.json")
    if not (os.path.isfile(record_path) and os.path.isfile(eval_path)):
        return {}
    record = json.load(open(record_path))
    if not record.get("averaged_checkpoints"):
        return {}
    # As _shifted: the run's own steps where the iterations behind its start are unknown.
    step = record["iterations"] if record.get("iterations") is not None \
        else record["iterations_this_run"]
    return {f"{label}: mean of {len(record['averaged_checkpoints'])} checkpoints":
            (step, json.load(open(eval_path))["horizons_ms"], record["average_srnn8"])}


def _compute_seconds(metrics):
    times = [m["time"] for m in metrics if "time" in m]
    return sum(b - a for a, b in zip(times, times[1:]) if 0 < b - a < _PAUSE_S)


def _check_flags(argv):
    """The run, the runs to compare and the pretrained folder, checked before any work;
    returns the run directory (absolute)."""
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    for holder in (_MODEL_DIR, _OUTPUT_DIR):
        if not holder.value:
            raise app.UsageError(f"--{holder.name} is required")
    model_dir = os.path.abspath(_MODEL_DIR.value)
    if not os.path.isfile(os.path.join(model_dir, "config.json")):
        raise app.UsageError(f"--model_dir={model_dir} is not a train.py run (no config.json)")
    for other in _COMPARE.value:
        if not os.path.isfile(os.path.join(other, "metrics.jsonl")):
            raise app.UsageError(f"--compare={other} has no metrics.jsonl (neither a train.py run "
                                 "nor a published results folder)")
        try:
            _run_record(other)  # config.json or run.json
        except app.UsageError as e:
            raise app.UsageError(f"--compare={e}") from None
    if _PRETRAINED_DIR.value and os.path.exists(_PRETRAINED_DIR.value):
        raise app.UsageError(f"--pretrained_dir={_PRETRAINED_DIR.value} exists; pretrained folders "
                             "are never overwritten (remove it first)")
    return model_dir


def _selected(model_dir):
    """``(config, steps, checkpoint path, step, selection record)`` of ``--checkpoint``:
    the steps named (several: a weight average), else the latest checkpoint."""
    selection = None
    try:
        config = run_config.read_run_config(model_dir)
        checkpoint_spec = _CHECKPOINT.value
        if (checkpoint_spec or "").strip() == run_config.BEST_VALIDATION:
            best, holdout, score = run_config.best_validation_step(model_dir)
            checkpoint_spec = str(best)
            selection = {"rule": run_config.BEST_VALIDATION, "step": best, "holdout": holdout,
                         "protocol": run_config.validation_protocol(config["flags"]),
                         "validation_mean_error": score}
            print(f"--checkpoint={_CHECKPOINT.value}: step {best} (mean validation error "
                  f"{score:.4f}, {holdout} held out)", flush=True)
        steps = run_config.resolve_checkpoint_steps(model_dir, checkpoint_spec)
    except (ValueError, FileNotFoundError) as e:
        raise app.UsageError(str(e)) from None
    if steps:
        ckpt_path = run_config.last_checkpoint(
            [run_config.checkpoint_path(model_dir, s) for s in steps])
    else:
        ckpt_dir = os.path.join(model_dir, "checkpoints")
        ckpt_path = run_dir.latest_checkpoint(ckpt_dir)
        if ckpt_path is None:
            raise app.UsageError(f"--model_dir={model_dir} has no checkpoint in {ckpt_dir}")
    return config, steps, ckpt_path, str(run_config.checkpoint_step(ckpt_path)), selection


def _evaluate_into(tmp, source_dir, checkpoint, precision):
    """Score the weights under both protocols into ``tmp``, as ``eval.py`` would
    (``cha_tf.scoring``; plots with the paper's 8 windows)."""
    import data_utils
    from cha_tf import scoring
    from data_utils import plots
    source = scoring.from_run(source_dir, checkpoint, precision)
    loaded = source.loaded_line()
    print(loaded, flush=True)
    actions = [a.strip() for a in _PLOT_ACTIONS.value.split(",") if a.strip()]
    for protocol in ("srnn8", "256"):
        dataset = data_utils.load_dataset(scoring.dataset_to_score(source), _DATA_DIR.value,
                                          protocol=protocol, stats=source.stats,
                                          load_train=False)
        result, predictions, baselines = scoring.score(source, dataset)
        text = scoring.render_terminal(result, baselines)
        scoring.write_reports(result, baselines, os.path.join(tmp, f"eval_{protocol}.json"),
                              os.path.join(tmp, f"eval_{protocol}.md"))
        print(f"scored {protocol}: average {_rounded(result['average']['mean'])}", flush=True)
        if protocol == "srnn8":
            atomic_write(os.path.join(tmp, "eval_srnn8.txt"), f"{loaded}\n{text}\n")
            try:
                _, warnings = plots.plot_scored(os.path.join(tmp, "plots"), dataset, result,
                                                predictions, baselines, actions, [0], protocol)
            except ValueError as e:
                raise app.UsageError(f"--plot_actions: {e}") from None
            for warning in warnings:
                print(f"warning: {warning}", file=sys.stderr)


def _rounded(values):
    return " ".join(f"{v:.3f}" for v in values)


def _run_json(tmp, model_dir, config, ckpt_path, step, averaged, selection, source, scratch):
    """``run.json``: how the published weights were trained, chosen and scored."""
    metrics = [m for m in run_config.read_jsonl(os.path.join(model_dir, "metrics.jsonl"))
               if m["step"] <= int(step)]
    result = json.load(open(os.path.join(tmp, "eval_srnn8.json")))
    record = {
        "command": " ".join(config["command"]),
        "git_commit_of_last_start": config.get("git_commit"),
        "git_dirty": config.get("git_dirty"),
        "starts": config.get("starts"),
        "init_from": config.get("init_from"),
        "checkpoint": _record_path(ckpt_path),
        "averaged_checkpoints": averaged or None,
        "checkpoint_flag": _CHECKPOINT.value,
        "checkpoint_selection": selection,
        "iterations": run_config.total_iterations(config, ckpt_path),
        # Per action, the training files the run read of those expected (train.py's
        # record; None for runs from before it kept one).
        "train_coverage": config.get("train_coverage"),
        "iterations_this_run": int(step),
        "compute_seconds": round(_compute_seconds(metrics)),
        "compute_seconds_note": f"this run's steps: sum of the gaps between logged steps "
                                f"under {_PAUSE_S} s (pauses between starts left out)",
        "published_from": (f"the float32 mean of {len(averaged)} checkpoints (scratch folder)"
                           if scratch else _project_path(source)),
        "model": result["model"],
        # Without --precision the pretrained folder keeps the run's.
        "eval_precision": _PRECISION.value or config["model"].get("precision", "float32"),
        "average_srnn8": result["average"]["mean"],
        "average_srnn8_zero_velocity": result["baselines"]["zero_velocity"]["average"]["mean"],
        "average_256": json.load(open(os.path.join(tmp, "eval_256.json")))["average"]["mean"],
    }
    with open(os.path.join(tmp, "run.json"), "w") as f:
        json.dump(record, f, indent=1)
    return record


def _training_curves(tmp, model_dir, config, zero_velocity):
    from data_utils.plots import plot_training_curves
    runs, points = {}, {}
    for run in [model_dir] + list(_COMPARE.value):
        label, run_metrics, run_history = _shifted(run)
        runs[label] = (run_metrics, run_history)
        # An averaged model is none of its curve's checkpoints: drawn beside them
        # (this run's from the record and results just written to tmp).
        points.update(_averaged_point(tmp if run == model_dir else run, label))
    plot_training_curves(os.path.join(tmp, "training_curves.png"), runs,
                         zero_velocity=zero_velocity, points=points,
                         title=f"{config['flags'].get('dataset')}: {', '.join(runs)}")


def _put_in_place(tmp, output, pretrained):
    """``tmp`` becomes ``output`` (an older folder there is replaced only once the new
    one is complete); a new pretrained folder gets its own results."""
    backup = None
    if os.path.exists(output):
        backup = output + ".previous"
        shutil.rmtree(backup, ignore_errors=True)
        os.rename(output, backup)
    if pretrained:
        # The folder's own record of what its weights give (tests/test_pretrained.py).
        for name in ("eval_srnn8.json", "eval_srnn8.md", "eval_256.json", "eval_256.md"):
            shutil.copy(os.path.join(tmp, name), os.path.join(pretrained, name))
    os.rename(tmp, output)
    if backup:
        shutil.rmtree(backup)


def main(argv):
    model_dir = _check_flags(argv)
    config, steps, ckpt_path, step, selection = _selected(model_dir)
    averaged = ([_record_path(run_config.checkpoint_path(model_dir, s)) for s in steps]
                if len(steps) > 1 else [])
    source, created, scratch = model_dir, None, None
    checkpoint_arg = ",".join(map(str, steps)) if averaged else step
    from cha_tf.runtime import set_threads
    set_threads(workload="inference")  # before any TensorFlow work
    if _PRETRAINED_DIR.value:
        print(pretrained_from_run(model_dir, _PRETRAINED_DIR.value, checkpoint_arg,
                                  precision=_PRECISION.value), flush=True)
        source = created = os.path.abspath(_PRETRAINED_DIR.value)
    output = os.path.abspath(_OUTPUT_DIR.value)
    os.makedirs(os.path.dirname(output), exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".publish-", dir=os.path.dirname(output))
    try:
        if averaged and not created:
            # The mean weights, at full precision, in a scratch folder removed at the end.
            scratch = tempfile.mkdtemp(prefix="cha-averaged-")
            source = os.path.join(scratch, os.path.basename(model_dir) + "_averaged")
            print(pretrained_from_run(model_dir, source, checkpoint_arg, dtype="float32",
                                      precision=_PRECISION.value), flush=True)
        _evaluate_into(tmp, source, step if source == model_dir else None, _PRECISION.value)
        for name in ("metrics.jsonl", "eval_history.jsonl"):
            if os.path.isfile(os.path.join(model_dir, name)):
                shutil.copy(os.path.join(model_dir, name), os.path.join(tmp, name))
        record = _run_json(tmp, model_dir, config, ckpt_path, step, averaged, selection, source, scratch)
        _training_curves(tmp, model_dir, config, record["average_srnn8_zero_velocity"])
        _put_in_place(tmp, output, created)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if created:  # made by this call; a retry must be able to make it again
            shutil.rmtree(created, ignore_errors=True)
        raise
    finally:
        if scratch:
            shutil.rmtree(scratch, ignore_errors=True)
    print(json.dumps(record, indent=1))
    print(f"wrote {output}")


if __name__ == "__main__":
    cli.run(main)
