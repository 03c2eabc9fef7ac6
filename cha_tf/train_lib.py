"""Train a CHA from a ``TrainConfig``: what ``train.py`` does, callable from Python.

  from cha_tf.config import TrainConfig
  from cha_tf import train_lib
  config = TrainConfig.from_flags({"dataset": "synthetic", "model_dir": "runs/demo",
                                   "iterations": 300})
  train_lib.train(config)

``train`` resumes from the last checkpoint of ``config.runtime.model_dir`` when
it holds one (the settings that decide what is trained must then match, see
``TrainConfig.resume_settings``), writes ``config.json`` / ``stats.json`` and
runs ``cha_tf.training.Trainer``. A start refused before it wrote anything
leaves no new directory behind.
"""

import dataclasses
import json
import os
import sys
import time

from cha_tf import run_config, run_dir
from cha_tf.config import ConfigError

__all__ = ["train", "ARCHITECTURE"]

# Model arguments a warm start must share with the run it starts from.
ARCHITECTURE = ("skeleton", "used_dims", "observed_frames", "short_window", "horizon", "filters",
                "feature_units", "decoder_units", "kernel_size", "encoder_type")


def _say(message, error=False):
    print(message, file=sys.stderr if error else sys.stdout, flush=True)


def train(config, command=None):
    """Train (or resume) the run ``config`` describes; returns the exit status
    (0 done, 1 the loss diverged). ``command``: what ``config.json`` records as the
    command line (default ``sys.argv``)."""
    model_dir = os.path.abspath(config.runtime.model_dir) if config.runtime.model_dir else None
    created = bool(model_dir) and not os.path.exists(model_dir)
    try:
        return _train(config.validate(), sys.argv if command is None else command)
    except BaseException:
        if created:
            run_dir.discard_if_unused(model_dir)
        raise


def _set_up_runtime(config):
    """Devices, threads, seeds, determinism; ``(threads, eval_shards)``."""
    import keras
    import tensorflow as tf

    from cha_tf.runtime import evaluation_shards, set_threads, split_cpu_devices
    r = config.runtime
    split_cpu_devices(r.num_cpu_devices)
    threads = set_threads(r.threads, r.inter_op_threads, workload="training")
    eval_shards = r.eval_shards or evaluation_shards(*threads)
    if not tf.config.list_physical_devices("GPU"):
        from cha_tf.hardware import bf16_warning
        warning = bf16_warning(config.model.precision)
        if warning:
            _say(f"warning: {warning}", error=True)
    keras.utils.set_random_seed(config.optimization.seed)
    if r.deterministic:
        tf.config.experimental.enable_op_determinism()
    return threads, eval_shards


def _previous_run(config, model_dir):
    """``(previous config.json or None, NormStats or None)``; the run directory is
    locked, and a resume with other settings is refused."""
    import data_utils
    from cha_tf.runtime import worker_info
    shown = f"--model_dir={config.runtime.model_dir}"
    # One process per run directory, held from before its records are read
    # until this process ends (the Trainer takes the same lock).
    if worker_info()[2]:
        run_dir.acquire(model_dir, what=shown)
    config_path = os.path.join(model_dir, run_config.CONFIG_FILE)
    if not os.path.isfile(config_path):
        if run_dir.checkpoint_files(os.path.join(model_dir, "checkpoints")):
            raise run_dir.RunDirectoryError(
                f"{shown} holds checkpoints but no {run_config.CONFIG_FILE}, so the settings "
                "they were trained with are unknown; put it back to resume, or move the "
                "directory away to start over")
        init_from = config.runtime.init_from
        # The warm-start weights were learned on their run's normalisation.
        stats = (data_utils.NormStats.load(os.path.join(init_from, run_config.STATS_FILE))
                 if init_from else None)
        return None, stats
    previous = run_config.read_run_config(model_dir)
    before = run_config.resume_settings(previous["flags"], previous.get("lr_schedule"))
    now = config.resume_settings()
    changed = [k for k in before if before[k] != now[k]]
    if changed:
        raise ConfigError(
            f"{model_dir} holds a run with different settings ("
            + ", ".join(f"--{k}={before.get(k)} there, {now.get(k)} now" for k in changed)
            + "); use a new --model_dir or the same flags to resume")
    return previous, data_utils.NormStats.load(os.path.join(model_dir, run_config.STATS_FILE))


def _load_data(config, stats):
    """The dataset of ``config.data``, with what it lacks said at the start."""
    import data_utils
    d = config.data
    _say(f"loading {d.dataset} from {d.data_dir or 'the synthetic cache'} ...")
    t = time.time()
    dataset = data_utils.load_dataset(
        d.dataset, d.data_dir, actions=d.actions, protocol=d.protocol, stats=stats,
        cache_dir=d.cache_dir, synthetic_seed=d.synthetic_seed, validation=d.validation,
        validation_protocol=d.validation_protocol, train_phases=d.train_phases,
        stats_weighting=d.stats_weighting)
    phases = (f" ({dataset.train_phases} phases of {len(dataset.train_names)} files)"
              if dataset.train_phases > 1 else "")
    _say(f"loaded {len(dataset.train_sequences)} training sequences{phases}, "
         f"{dataset.stats.num_used_dims} used dims, test actions: {', '.join(dataset.test)} "
         f"({time.time() - t:.1f}s); skipped: {dataset.skipped or 'none'}")
    short = dataset.short_training_actions()
    if short:
        _say(f"warning: training files missing for {len(short)} action(s), which train on "
             "less data than the paper's: " + ", ".join(
                 f"{a} {c['files']} of {c['expected']} files ({c['frames']:,} frames)"
                 for a, c in short.items()), error=True)
    if dataset.validation_holdout:
        _say(f"validation: {dataset.validation_holdout} held out of training, "
             f"{dataset.validation_protocol} windows; actions "
             f"{', '.join(dataset.validation) or 'none'}; skipped: "
             f"{dataset.validation_skipped or 'none'}")
        if not dataset.validation:
            raise ConfigError(f"--validation={d.validation}: no action has validation "
                              f"windows ({dataset.validation_skipped})")
    return dataset


def _initial_weights(config, model_kwargs, model_dir):
    """``({weight key: array}, record)`` of ``runtime.init_from``, or ``(None, None)``."""
    source_dir = config.runtime.init_from
    if not source_dir:
        return None, None
    import tensorflow as tf

    from cha_tf import loading
    from cha_tf.model import CHA
    from cha_tf.preset import weight_key
    if run_dir.latest_checkpoint(os.path.join(model_dir, "checkpoints")):
        _say(f"note: --init_from is not used: {model_dir} has checkpoints, so the run resumes")
        return None, None
    try:
        source, _, source_config, path = loading.load_run(source_dir,
                                                          config.runtime.init_checkpoint)
    except (FileNotFoundError, ValueError, tf.errors.OpError) as e:
        raise ConfigError(f"--init_from={source_dir}: {e}") from None
    wanted = json.loads(json.dumps(CHA(**model_kwargs).get_config()))
    have = json.loads(json.dumps(source.get_config()))
    differ = [f"{k}: {have.get(k)} there, {wanted.get(k)} here" for k in ARCHITECTURE
              if have.get(k) != wanted.get(k)]
    if differ:
        raise ConfigError(f"--init_from={source_dir} has another architecture ("
                          + "; ".join(differ) + ")")
    weights = {weight_key(w): w.numpy() for w in source.weights}
    return weights, {"path": os.path.abspath(source_dir), "checkpoint": os.path.abspath(path),
                     "pretrained_from": source_config.get("pretrained", {}).get("source"),
                     "source_iterations": run_config.total_iterations(source_config, path)}


def _make_trainer(config, dataset, model_kwargs, model_dir, init_weights, strategy,
                  eval_shards):
    import data_utils
    from cha_tf.model import CHA
    from cha_tf.optimization import learning_rate_schedule
    from cha_tf.training import Trainer
    from data_utils.windows import TrainWindowSampler
    o, r = config.optimization, config.runtime

    def evaluate_fn(predictor):
        return data_utils.evaluate_with_validation(predictor, dataset,
                                                   model_name="CHA (this run)")

    return Trainer(lambda: CHA(**model_kwargs),
                   TrainWindowSampler(dataset.train_sequences, seed=o.seed, window=75),
                   model_dir, init_weights=init_weights,
                   learning_rate=learning_rate_schedule(**o.schedule_record()),
                   batch_size=o.batch, iterations=o.iterations,
                   checkpoint_every=r.checkpoint_every, eval_every=r.eval_every,
                   log_every=r.log_every, evaluate_fn=evaluate_fn, strategy=strategy,
                   jit_compile=r.jit_compile, keep_evaluated=r.keep_evaluated,
                   eval_shards=eval_shards, weight_decay=o.weight_decay)


def _write_records(config, trainer, dataset, model_dir, previous, resumed_from, init_record,
                   strategy, command):
    """``stats.json`` (first start) and ``config.json`` with this start appended."""
    import keras
    import tensorflow as tf

    import cha_tf
    stats_path = os.path.join(model_dir, run_config.STATS_FILE)
    os.makedirs(model_dir, exist_ok=True)
    if not os.path.isfile(stats_path):
        dataset.stats.save(stats_path)
    commit, dirty = run_config.git_commit()
    written = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    flag_values = config.flags()
    # Every start of the run, with its commit, flags and command (a resumed
    # run may span several); "flags" and "command" stay the first start's.
    starts = []
    if previous is not None:
        starts = previous.get("starts") or [
            {"from_step": None, "git_commit": previous.get("git_commit"),
             "git_dirty": previous.get("git_dirty"), "written": previous.get("written")}]
    starts.append({"from_step": run_config.checkpoint_step(resumed_from) if resumed_from else 0,
                   "git_commit": commit, "git_dirty": dirty, "written": written,
                   "flags": flag_values, "command": list(command)})
    first = previous or {"flags": flag_values, "command": list(command)}
    run_config.write_json_atomic(os.path.join(model_dir, run_config.CONFIG_FILE), {
        "flags": first["flags"], "command": first["command"],
        "config": {name: dataclasses.asdict(getattr(config, name))
                   for name in ("data", "model", "optimization", "runtime")},
        "model": trainer.model.get_config(),
        "package_version": cha_tf.__version__, "git_commit": commit, "git_dirty": dirty,
        "tensorflow": tf.__version__, "keras": keras.__version__,
        "train_files": dataset.train_names, "missing_files": dataset.missing_files,
        "train_coverage": dataset.train_coverage,
        "written": written, "init_from": init_record, "starts": starts,
        "lr_schedule": config.optimization.schedule_record(),
        "replicas": strategy.num_replicas_in_sync})


def _warn_if_warm_start_saw_validation(config, dataset, init_record):
    _say(f"warm start from {init_record['checkpoint']} (fresh optimizer, step 0)")
    if not dataset.validation_holdout:
        return
    seen, complete = run_config.trained_on(run_config.read_run_config(config.runtime.init_from),
                                           dataset.validation_names)
    if seen:
        _say(f"warning: the --init_from weights were trained on {len(seen)} file(s) this run "
             f"holds out for validation (e.g. {seen[0]}): its validation errors are not those "
             "of unseen data", error=True)
    elif not complete:
        _say("warning: the --init_from weights' own warm start cannot be read, so whether they "
             "saw the held-out files is unknown", error=True)


def _report_end(summary, dataset, trainer, model_dir):
    _say(f"finished: {summary['status']} at step {summary['step']}"
         + (f", {summary['samples_per_second']:.1f} samples/s" if summary.get(
             "samples_per_second") else ""))
    if not (dataset.validation_holdout and trainer.is_chief):
        return
    try:
        step, holdout, score = run_config.best_validation_step(model_dir)
    except ValueError:
        _say("no step has been evaluated on the validation split yet")
    else:
        _say(f"best validation step so far: {step} (mean error {score:.4f} over the horizons, "
             f"{holdout} held out); --checkpoint={run_config.BEST_VALIDATION} selects it")


def _train(config, command):
    model_dir = os.path.abspath(config.runtime.model_dir)
    # The records first: a resume with other settings is refused before TensorFlow loads.
    previous, stats = _previous_run(config, model_dir)
    from cha_tf.runtime import make_strategy
    from cha_tf.training import TrainingDiverged
    threads, eval_shards = _set_up_runtime(config)
    strategy = make_strategy(config.runtime.strategy)
    dataset = _load_data(config, stats)
    model_kwargs = config.model.model_kwargs(config.data.dataset, dataset.stats.used_dims.tolist())
    init_weights, init_record = _initial_weights(config, model_kwargs, model_dir)
    if init_record is None and previous is not None:
        init_record = previous.get("init_from")
    trainer = _make_trainer(config, dataset, model_kwargs, model_dir, init_weights, strategy,
                            eval_shards)
    # Before any record is written: a run whose checkpoints cannot be read is refused
    # with the directory as it was.
    resumed_from = trainer.restore()
    if trainer.is_chief:
        _write_records(config, trainer, dataset, model_dir, previous, resumed_from, init_record,
                       strategy, command)
    if init_weights is not None:
        _warn_if_warm_start_saw_validation(config, dataset, init_record)
    _say(f"model: {trainer.model.count_params():,} parameters; {strategy.num_replicas_in_sync} "
         f"replica(s); threads {threads[0] or 'default'}:{threads[1] or 'default'} (intra:inter-op); "
         f"evaluation in {eval_shards} shard(s); model_dir {model_dir}")
    try:
        summary = trainer.run(restored=True)
    except TrainingDiverged as e:
        _say(f"error: {e}", error=True)
        return 1
    _report_end(summary, dataset, trainer, model_dir)
    return 0
