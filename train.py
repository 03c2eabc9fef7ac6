"""Train CHA: ``python train.py --dataset=h36m --data_dir=PATH --model_dir=RUN``.

Flags map onto library calls only: ``data_utils.load_dataset`` for the data,
``cha_tf.CHA`` for the model, ``cha_tf.training.Trainer`` for the loop. Rerun
the same command to resume from the last checkpoint in ``--model_dir``.
"""

import math
import os
import sys
import time

from absl import app, flags

from cha_tf import cli
from cha_tf.choices import DISTANCES, LR_SCHEDULES, PRECISIONS, ROLLOUTS, STRATEGIES
from data_utils.windows import PROTOCOLS

FLAGS = flags.FLAGS
cli.define_verbose()

_DATASET = flags.DEFINE_enum("dataset", "h36m", ["h36m", "cmu", "synthetic"], "Dataset to train on.")
_DATA_DIR = flags.DEFINE_string(
    "data_dir", None, "The dataset's .zip archive or extracted folder (optional for synthetic).")
_MODEL_DIR = flags.DEFINE_string(
    "model_dir", None, "Run directory: checkpoints, TensorBoard logs, config.json, stats.json.")
_LR = flags.DEFINE_float("lr", 5e-5, "Adam learning rate (paper: 5e-5); the start of --lr_schedule.")
_LR_SCHEDULE = flags.DEFINE_enum(
    "lr_schedule", "constant", list(LR_SCHEDULES),
    "constant (the paper) | cosine (--lr to --lr_final over --lr_decay_steps) | exponential "
    "(--lr times --lr_decay_rate per --lr_decay_steps). Counted from this run's step 0: a warm "
    "start begins the schedule again.")
_LR_DECAY_STEPS = flags.DEFINE_integer(
    "lr_decay_steps", 0, "Steps of the cosine decay / per --lr_decay_rate factor (0: --iterations).")
_LR_FINAL = flags.DEFINE_float("lr_final", 0.0, "Learning rate the cosine schedule ends at.")
_LR_DECAY_RATE = flags.DEFINE_float(
    "lr_decay_rate", 0.95, "Factor per --lr_decay_steps of the exponential schedule.")
_BATCH = flags.DEFINE_integer("batch", 16, "Global batch size, split across replicas (paper: 16).")
_ITERATIONS = flags.DEFINE_integer("iterations", 20000, "Total training steps.")
_ETA = flags.DEFINE_float("eta", 0.9, "D-loss decay eta of Eq. 11 (paper: 0.9).")
_L2 = flags.DEFINE_float("l2", 1e-5, "Weight lambda of the L2 term of Eq. 10 (paper: no value).")
_DROPOUT = flags.DEFINE_float("dropout", 0.2, "Drop rate after each H level (paper keep 0.8).")
_WEIGHT_DECAY = flags.DEFINE_float(
    "weight_decay", 0.0, "Decoupled weight decay of the kernels (AdamW: each step, w -= lr * "
    "weight_decay * w, besides --l2's Eq. 10 term); 0 = plain Adam, the paper's.")
_DISTANCE = flags.DEFINE_enum("distance", "l2", list(DISTANCES), "D-loss frame distance.")
_SHORT_WINDOW = flags.DEFINE_integer("short_window", 20, "Frames of the short-term encoder (C).")
_FILTERS = flags.DEFINE_list("filters", ["64", "256", "320"], "Filters per node of H1, H2, H3.")
_FEATURE_UNITS = flags.DEFINE_integer("feature_units", 256, "Size of each encoder's feature.")
_DECODER_UNITS = flags.DEFINE_integer("decoder_units", 256, "Hidden size of the decoder.")
_ROLLOUT = flags.DEFINE_enum(
    "rollout", "unrolled", list(ROLLOUTS), "How the 25-step rollout is built: unrolled "
    "(fastest steps) or a symbolic loop (starts about 3x faster; for short runs and tests).")
_TRAIN_PHASES = flags.DEFINE_integer(
    "train_phases", 1, "25 Hz subsamplings of each 50 Hz training recording that train: 1 = "
    "frames 0, 2, 4, ... (the paper's); 2 = also frames 1, 3, 5, ... (twice the training "
    "windows). Statistics, test and validation windows are the same for both.")
_ACTIONS = flags.DEFINE_string("actions", "all", "'all' or a comma list of actions to train on.")
_SEED = flags.DEFINE_integer("seed", 0, "Seed of initialisation, dropout and the window sampler.")
_CHECKPOINT_EVERY = flags.DEFINE_integer("checkpoint_every", 100, "Steps between checkpoints.")
_EVAL_EVERY = flags.DEFINE_integer(
    "eval_every", 500, "Steps between test-protocol evaluations, also run at the last step "
    "(0: none).")
_LOG_EVERY = flags.DEFINE_integer("log_every", 10, "Steps between progress lines.")
_PROTOCOL = flags.DEFINE_enum("protocol", "srnn8", list(PROTOCOLS),
                              "Test protocol of the periodic evaluation.")
_VALIDATION = flags.DEFINE_string(
    "validation", None, "Hold part of the training data out for model selection: a training "
    "subject for h36m and synthetic (e.g. S11), a training trial for cmu (e.g. 5). Its files "
    "neither train nor enter the normalisation statistics; every periodic evaluation also "
    "scores its windows (drawn with --validation_protocol) into eval_history.jsonl, and the run ends "
    "naming the step of lowest validation error (--checkpoint=best_validation in eval.py, "
    "publish_run and cha_tf.pretrained). Default: none (the paper's training set).")
_VALIDATION_PROTOCOL = flags.DEFINE_enum(
    "validation_protocol", None, list(PROTOCOLS),
    "With --validation: the window draw of the held-out split (default: --protocol). 256 is "
    "recommended: 8 windows per action of a held-out split are too few to choose between "
    "steps, and the test windows can stay at the paper's 8.")
_STRATEGY = flags.DEFINE_enum("strategy", "default", list(STRATEGIES),
                              "tf.distribute strategy; multi_worker reads TF_CONFIG.")
_NUM_CPU_DEVICES = flags.DEFINE_integer(
    "num_cpu_devices", 0, "Split the CPU into this many logical devices (for --strategy=mirrored "
    "on a machine without GPUs).")
_DETERMINISTIC = flags.DEFINE_bool(
    "deterministic", False, "Deterministic ops, so an interrupted and resumed run ends with the "
    "same weights as an uninterrupted one (slower).")
_PRECISION = flags.DEFINE_enum(
    "precision", "float32", list(PRECISIONS),
    "float32, or mixed_bfloat16: encoders and decoder compute in bfloat16 (AMX/AVX512-BF16 "
    "CPUs, recent GPUs), variables and the rollout's residual sums stay float32.")
_JIT = flags.DEFINE_bool("jit_compile", False, "Compile the training step with XLA.")
_KEEP_EVALUATED = flags.DEFINE_bool(
    "keep_evaluated", True, "Keep the weights of every periodically evaluated step in "
    "MODEL_DIR/checkpoints/evaluated/ (80 MB each for the full model) beyond the 5 most recent "
    "checkpoints, so eval.py, export and publish_run can use any step of the eval history.")
_THREADS = flags.DEFINE_integer(
    "threads", 0, "Intra-op threads (0: automatic: 1 on machines with at most 4 cores, "
    "TensorFlow's default otherwise; see cha_tf.runtime.resolve_threads).")
_INTER_OP_THREADS = flags.DEFINE_integer(
    "inter_op_threads", -1, "Ops run concurrently (-1: automatic: one per core on machines with "
    "at most 4 cores, TensorFlow's default otherwise; 0: TensorFlow's default).")
_EVAL_SHARDS = flags.DEFINE_integer(
    "eval_shards", 0, "Split each batch of the periodic evaluation into this many parts "
    "forecast at once (0: automatic: one per inter-op thread when ops run on one thread each, "
    "as on machines with at most 4 cores, else 1; see cha_tf.runtime.evaluation_shards). "
    "Errors equal one part's up to float rounding.")
_INIT_FROM = flags.DEFINE_string(
    "init_from", None, "Warm start: a train.py run directory or a pretrained folder whose model "
    "weights (and normalisation statistics) start this run; Adam's state and the step start "
    "fresh (the window sampler too: pass another --seed to draw other windows than the source's "
    "first steps). Used only while --model_dir has no checkpoint; architecture flags must match.")
_INIT_CHECKPOINT = flags.DEFINE_string(
    "init_checkpoint", None, "Step (or checkpoint path) of the --init_from run to start from "
    "(default: its latest).")
_CACHE_DIR = flags.DEFINE_string("cache_dir", None, "Parse cache (default ~/.cache/cha_tf).")
_SYNTHETIC_SEED = flags.DEFINE_integer("synthetic_seed", 0, "Seed of the synthetic dataset.")


def _validate():
    """Contradictory or out-of-range flags fail before any work starts."""
    errors = []
    module = sys.modules[__name__]
    for flag in FLAGS.get_flags_for_module(module):
        if isinstance(flag.value, float) and not math.isfinite(flag.value):
            errors.append(f"--{flag.name}={flag.value} must be a finite number")
    if not _MODEL_DIR.value:
        errors.append("--model_dir is required")
    if _DATASET.value != "synthetic" and not _DATA_DIR.value:
        errors.append(f"--data_dir is required for --dataset={_DATASET.value}")
    for holder, low in ((_BATCH, 1), (_ITERATIONS, 1), (_CHECKPOINT_EVERY, 0), (_EVAL_EVERY, 0),
                        (_LOG_EVERY, 1), (_NUM_CPU_DEVICES, 0), (_THREADS, 0), (_INTER_OP_THREADS, -1),
                        (_EVAL_SHARDS, 0),
                        (_SHORT_WINDOW, 1), (_FEATURE_UNITS, 1), (_DECODER_UNITS, 1)):
        if holder.value < low:
            errors.append(f"--{holder.name}={holder.value} must be >= {low}")
    try:
        filters = [int(f) for f in _FILTERS.value]
        if len(filters) != 3 or min(filters) < 1:
            raise ValueError
    except ValueError:
        errors.append(f"--filters={','.join(_FILTERS.value)} must be three positive integers")
    if not _LR.value > 0:
        errors.append(f"--lr={_LR.value} must be > 0")
    if not 0 < _ETA.value <= 1:
        errors.append(f"--eta={_ETA.value} must be in (0, 1]")
    if _LR_DECAY_STEPS.value < 0:
        errors.append(f"--lr_decay_steps={_LR_DECAY_STEPS.value} must be >= 0 (0: --iterations)")
    if _LR_SCHEDULE.value == "cosine" and not 0 <= _LR_FINAL.value <= _LR.value:
        errors.append(f"--lr_final={_LR_FINAL.value} must be in [0, --lr={_LR.value}]")
    if _LR_SCHEDULE.value == "exponential" and not 0 < _LR_DECAY_RATE.value <= 1:
        errors.append(f"--lr_decay_rate={_LR_DECAY_RATE.value} must be in (0, 1]")
    if _L2.value < 0:
        errors.append(f"--l2={_L2.value} must be >= 0")
    if not _WEIGHT_DECAY.value >= 0:
        errors.append(f"--weight_decay={_WEIGHT_DECAY.value} must be >= 0")
    if not 0 <= _DROPOUT.value < 1:
        errors.append(f"--dropout={_DROPOUT.value} must be in [0, 1)")
    from data_utils.datasets import TRAIN_PHASES
    if _TRAIN_PHASES.value not in TRAIN_PHASES:
        errors.append(f"--train_phases={_TRAIN_PHASES.value} must be "
                      + " or ".join(map(str, TRAIN_PHASES)))
    if _SHORT_WINDOW.value > 50:
        errors.append(f"--short_window={_SHORT_WINDOW.value} exceeds the 50 observed frames")
    if _NUM_CPU_DEVICES.value > 1 and _STRATEGY.value != "mirrored":
        errors.append("--num_cpu_devices only applies to --strategy=mirrored")
    if _STRATEGY.value == "multi_worker" and not os.environ.get("TF_CONFIG"):
        errors.append("--strategy=multi_worker needs TF_CONFIG set for every worker")
    if _STRATEGY.value != "multi_worker" and os.environ.get("TF_CONFIG"):
        errors.append("TF_CONFIG is set but --strategy is not multi_worker")
    if _DATA_DIR.value and not os.path.exists(_DATA_DIR.value):
        errors.append(f"--data_dir={_DATA_DIR.value} does not exist")
    if _THREADS.value < 0:
        errors.append(f"--threads={_THREADS.value} must be >= 0 (0: automatic)")
    if _INTER_OP_THREADS.value < -1:
        errors.append(f"--inter_op_threads={_INTER_OP_THREADS.value} must be >= -1 "
                      "(-1: automatic, 0: TensorFlow's default)")
    import data_utils
    try:
        data_utils.parse_actions(_ACTIONS.value, _DATASET.value)
    except ValueError as e:
        errors.append(str(e))
    if _VALIDATION.value:
        try:
            data_utils.parse_validation(_VALIDATION.value, _DATASET.value)
        except ValueError as e:
            errors.append(str(e))
        if not _EVAL_EVERY.value:
            errors.append(f"--validation={_VALIDATION.value} needs periodic evaluations "
                          "(--eval_every > 0) to select a step")
    elif _VALIDATION_PROTOCOL.value:
        errors.append(f"--validation_protocol={_VALIDATION_PROTOCOL.value} needs --validation")
    if _INIT_CHECKPOINT.value and not _INIT_FROM.value:
        errors.append("--init_checkpoint needs --init_from")
    if _INIT_FROM.value and not os.path.isfile(os.path.join(_INIT_FROM.value, "config.json")):
        errors.append(f"--init_from={_INIT_FROM.value} is not a train.py run directory or "
                      "pretrained folder (no config.json)")
    if _INIT_FROM.value and _MODEL_DIR.value and (
            os.path.abspath(_INIT_FROM.value) == os.path.abspath(_MODEL_DIR.value)):
        errors.append("--init_from must be another run than --model_dir (rerun the same "
                      "command to resume)")
    if errors:
        raise app.UsageError("; ".join(errors))


# Model arguments a warm start must share with the run it starts from.
_ARCHITECTURE = ("skeleton", "used_dims", "observed_frames", "short_window", "horizon", "filters",
                 "feature_units", "decoder_units", "kernel_size", "encoder_type")


def _initial_weights(model_kwargs, model_dir):
    """``({weight key: array}, record)`` of --init_from, or ``(None, None)``."""
    if not _INIT_FROM.value:
        return None, None
    import json

    import tensorflow as tf

    from cha_tf import loading, run_config
    from cha_tf.model import CHA
    from cha_tf.preset import weight_key
    from cha_tf.run_dir import latest_checkpoint
    if latest_checkpoint(os.path.join(model_dir, "checkpoints")):
        print(f"note: --init_from is not used: {model_dir} has checkpoints, so the run resumes",
              flush=True)
        return None, None
    source_dir = _INIT_FROM.value
    try:
        source, _, source_config, path = loading.load_run(source_dir, _INIT_CHECKPOINT.value)
    except (FileNotFoundError, ValueError, tf.errors.OpError) as e:
        raise app.UsageError(f"--init_from={source_dir}: {e}") from None
    wanted = json.loads(json.dumps(CHA(**model_kwargs).get_config()))
    have = json.loads(json.dumps(source.get_config()))
    differ = [f"{k}: {have.get(k)} there, {wanted.get(k)} here" for k in _ARCHITECTURE
              if have.get(k) != wanted.get(k)]
    if differ:
        raise app.UsageError(f"--init_from={source_dir} has another architecture ("
                             + "; ".join(differ) + ")")
    weights = {weight_key(w): w.numpy() for w in source.weights}
    return weights, {"path": os.path.abspath(source_dir), "checkpoint": os.path.abspath(path),
                     "pretrained_from": source_config.get("pretrained", {}).get("source"),
                     "source_iterations": run_config.total_iterations(source_config, path)}


def main(argv):
    """Train (``_train``); a start refused before it wrote anything leaves no new directory."""
    model_dir = os.path.abspath(_MODEL_DIR.value) if _MODEL_DIR.value else None
    created = bool(model_dir) and not os.path.exists(model_dir)
    try:
        return _train(argv)
    except BaseException:
        if created:
            from cha_tf import run_dir
            run_dir.discard_if_unused(model_dir)
        raise


def _train(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    _validate()

    # Heavy imports after flag validation, so a bad flag fails fast.
    import keras
    import tensorflow as tf

    import cha_tf
    import data_utils
    from cha_tf import run_config
    from cha_tf.model import CHA
    from cha_tf.optimization import learning_rate_schedule
    from cha_tf.runtime import make_strategy, split_cpu_devices
    from cha_tf.training import Trainer, TrainingDiverged
    from data_utils.windows import TrainWindowSampler

    split_cpu_devices(_NUM_CPU_DEVICES.value)
    from cha_tf.runtime import evaluation_shards, set_threads
    threads = set_threads(_THREADS.value, _INTER_OP_THREADS.value, workload="training")
    eval_shards = _EVAL_SHARDS.value or evaluation_shards(*threads)
    if not tf.config.list_physical_devices("GPU"):
        from cha_tf.hardware import bf16_warning
        warning = bf16_warning(_PRECISION.value)
        if warning:
            print(f"warning: {warning}", file=sys.stderr, flush=True)
    keras.utils.set_random_seed(_SEED.value)
    if _DETERMINISTIC.value:
        tf.config.experimental.enable_op_determinism()

    model_dir = os.path.abspath(_MODEL_DIR.value)
    # This module's flags, whether it runs as a script or main() is called from Python.
    flag_values = {f.name: f.value for f in FLAGS.get_key_flags_for_module(sys.modules[__name__])}
    lr_schedule = run_config.lr_schedule_record(flag_values)
    config_path = os.path.join(model_dir, run_config.CONFIG_FILE)
    stats_path = os.path.join(model_dir, run_config.STATS_FILE)
    stats, previous = None, None
    # One process per run directory, held from before its records are read
    # until this process ends (the Trainer takes the same lock).
    from cha_tf import run_dir
    from cha_tf.runtime import worker_info
    if worker_info()[2]:
        run_dir.acquire(model_dir, what=f"--model_dir={_MODEL_DIR.value}")
    if not os.path.isfile(config_path) and run_dir.checkpoint_files(
            os.path.join(model_dir, "checkpoints")):
        raise run_dir.RunDirectoryError(
            f"--model_dir={_MODEL_DIR.value} holds checkpoints but no {run_config.CONFIG_FILE}, so "
            "the settings they were trained with are unknown; put it back to resume, or move "
            "the directory away to start over")
    if os.path.isfile(config_path):
        previous = run_config.read_run_config(model_dir)
        before = run_config.resume_settings(previous["flags"], previous.get("lr_schedule"))
        now = run_config.resume_settings(flag_values, lr_schedule)
        changed = [k for k in before if before[k] != now[k]]
        if changed:
            raise app.UsageError(
                f"{model_dir} holds a run with different settings ("
                + ", ".join(f"--{k}={before.get(k)} there, {now.get(k)} now" for k in changed)
                + "); use a new --model_dir or the same flags to resume")
        stats = data_utils.NormStats.load(stats_path)
    elif _INIT_FROM.value:
        # The warm-start weights were learned on their run's normalisation.
        stats = data_utils.NormStats.load(os.path.join(_INIT_FROM.value, run_config.STATS_FILE))

    strategy = make_strategy(_STRATEGY.value)
    print(f"loading {_DATASET.value} from {_DATA_DIR.value or 'the synthetic cache'} ...",
          flush=True)
    t = time.time()
    dataset = data_utils.load_dataset(
        _DATASET.value, _DATA_DIR.value, actions=_ACTIONS.value, protocol=_PROTOCOL.value,
        stats=stats, cache_dir=_CACHE_DIR.value, synthetic_seed=_SYNTHETIC_SEED.value,
        validation=_VALIDATION.value, validation_protocol=_VALIDATION_PROTOCOL.value,
        train_phases=_TRAIN_PHASES.value)
    phases = (f" ({dataset.train_phases} phases of {len(dataset.train_names)} files)"
              if dataset.train_phases > 1 else "")
    print(f"loaded {len(dataset.train_sequences)} training sequences{phases}, "
          f"{dataset.stats.num_used_dims} used dims, test actions: {', '.join(dataset.test)} "
          f"({time.time() - t:.1f}s); skipped: {dataset.skipped or 'none'}", flush=True)
    short = dataset.short_training_actions()
    if short:
        print(f"warning: training files missing for {len(short)} action(s), which train on "
              "less data than the paper's: " + ", ".join(
                  f"{a} {c['files']} of {c['expected']} files ({c['frames']:,} frames)"
                  for a, c in short.items()), file=sys.stderr, flush=True)
    if dataset.validation_holdout:
        print(f"validation: {dataset.validation_holdout} held out of training, "
              f"{dataset.validation_protocol} windows; actions "
              f"{', '.join(dataset.validation) or 'none'}; skipped: "
              f"{dataset.validation_skipped or 'none'}", flush=True)
        if not dataset.validation:
            raise app.UsageError(f"--validation={_VALIDATION.value}: no action has validation "
                                 f"windows ({dataset.validation_skipped})")

    sampler = TrainWindowSampler(dataset.train_sequences, seed=_SEED.value, window=75)
    model_kwargs = dict(skeleton=_DATASET.value, used_dims=dataset.stats.used_dims.tolist(),
                        short_window=_SHORT_WINDOW.value,
                        filters=tuple(int(f) for f in _FILTERS.value),
                        feature_units=_FEATURE_UNITS.value, decoder_units=_DECODER_UNITS.value,
                        rollout=_ROLLOUT.value, precision=_PRECISION.value,
                        dropout=_DROPOUT.value, eta=_ETA.value,
                        l2=_L2.value, distance=_DISTANCE.value)

    def evaluate_fn(predictor):
        return data_utils.evaluate_with_validation(predictor, dataset,
                                                   model_name="CHA (this run)")

    init_weights, init_record = _initial_weights(model_kwargs, model_dir)
    if init_record is None and previous is not None:
        init_record = previous.get("init_from")
    trainer = Trainer(lambda: CHA(**model_kwargs), sampler, model_dir, init_weights=init_weights,
                      learning_rate=learning_rate_schedule(**lr_schedule),
                      batch_size=_BATCH.value,
                      iterations=_ITERATIONS.value, checkpoint_every=_CHECKPOINT_EVERY.value,
                      eval_every=_EVAL_EVERY.value, log_every=_LOG_EVERY.value,
                      evaluate_fn=evaluate_fn, strategy=strategy, jit_compile=_JIT.value,
                      keep_evaluated=_KEEP_EVALUATED.value, eval_shards=eval_shards,
                      weight_decay=_WEIGHT_DECAY.value)
    # Before any record is written: a run whose checkpoints cannot be read is refused
    # with the directory as it was.
    resumed_from = trainer.restore()
    if trainer.is_chief:
        os.makedirs(model_dir, exist_ok=True)
        if not os.path.isfile(stats_path):
            dataset.stats.save(stats_path)
        commit, dirty = run_config.git_commit()
        written = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        # Every start of the run, with its commit, flags and command (a resumed
        # run may span several); "flags" and "command" stay the first start's.
        starts = []
        if previous is not None:
            starts = previous.get("starts") or [
                {"from_step": None, "git_commit": previous.get("git_commit"),
                 "git_dirty": previous.get("git_dirty"), "written": previous.get("written")}]
        starts.append({"from_step": run_config.checkpoint_step(resumed_from) if resumed_from else 0,
                       "git_commit": commit, "git_dirty": dirty, "written": written,
                       "flags": flag_values, "command": sys.argv})
        first = previous or {"flags": flag_values, "command": sys.argv}
        run_config.write_json_atomic(config_path, {
            "flags": first["flags"], "command": first["command"],
            "model": trainer.model.get_config(),
            "package_version": cha_tf.__version__, "git_commit": commit, "git_dirty": dirty,
            "tensorflow": tf.__version__, "keras": keras.__version__,
            "train_files": dataset.train_names, "missing_files": dataset.missing_files,
            "train_coverage": dataset.train_coverage,
            "written": written, "init_from": init_record, "starts": starts,
            "lr_schedule": lr_schedule,
            "replicas": strategy.num_replicas_in_sync})
    if init_weights is not None:
        print(f"warm start from {init_record['checkpoint']} (fresh optimizer, step 0)", flush=True)
        if dataset.validation_holdout:
            seen, complete = run_config.trained_on(run_config.read_run_config(_INIT_FROM.value),
                                                    dataset.validation_names)
            if seen:
                print(f"warning: the --init_from weights were trained on {len(seen)} file(s) "
                      f"this run holds out for validation (e.g. {seen[0]}): its validation "
                      "errors are not those of unseen data", file=sys.stderr, flush=True)
            elif not complete:
                print("warning: the --init_from weights' own warm start cannot be read, so "
                      "whether they saw the held-out files is unknown", file=sys.stderr,
                      flush=True)
    print(f"model: {trainer.model.count_params():,} parameters; {strategy.num_replicas_in_sync} "
          f"replica(s); threads {threads[0] or 'default'}:{threads[1] or 'default'} (intra:inter-op); "
          f"evaluation in {eval_shards} shard(s); model_dir {model_dir}", flush=True)
    try:
        summary = trainer.run(restored=True)
    except TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr, flush=True)
        return 1
    print(f"finished: {summary['status']} at step {summary['step']}"
          + (f", {summary['samples_per_second']:.1f} samples/s" if summary.get(
              "samples_per_second") else ""), flush=True)
    if dataset.validation_holdout and trainer.is_chief:
        try:
            step, holdout, score = run_config.best_validation_step(model_dir)
        except ValueError:
            print("no step has been evaluated on the validation split yet", flush=True)
        else:
            print(f"best validation step so far: {step} (mean error {score:.4f} over the "
                  f"horizons, {holdout} held out); --checkpoint={run_config.BEST_VALIDATION} "
                  "selects it", flush=True)
    return 0


if __name__ == "__main__":
    cli.run(main)
