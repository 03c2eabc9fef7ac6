"""Train CHA: ``python train.py --dataset=h36m --data_dir=PATH --model_dir=RUN``.

The flags are the fields of ``cha_tf.config.TrainConfig`` (same names and
defaults), validated there; ``cha_tf.train_lib.train`` does the work, and is
what a Python program calls to do the same. Rerun the same command to resume
from the last checkpoint in ``--model_dir``.
"""

import sys

from absl import app, flags

from cha_tf import cli
from cha_tf.choices import DISTANCES, LR_SCHEDULES, PRECISIONS, ROLLOUTS, STRATEGIES
from data_utils.datasets import DATASETS
from data_utils.normalization import STATS_WEIGHTINGS
from data_utils.windows import PROTOCOLS

FLAGS = flags.FLAGS
cli.define_verbose()

_DATASET = flags.DEFINE_enum("dataset", "h36m", list(DATASETS), "Dataset to train on.")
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
_FC_DROPOUT = flags.DEFINE_float(
    "fc_dropout", None, "Drop rate after the last H level, before each encoder's fully connected "
    "layer (default: --dropout); CNNHD's CMU model drops 0.5 there.")
_DECODER_DROPOUT = flags.DEFINE_float(
    "decoder_dropout", 0.0, "Drop rate after the decoder's hidden layer (0: none, the paper's); "
    "CNNHD's CMU model drops 0.5 there.")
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
_STATS_WEIGHTING = flags.DEFINE_enum(
    "stats_weighting", "frame", list(STATS_WEIGHTINGS), "How the normalisation statistics "
    "weight the training frames: frame = each frame once (the paper's); file = each file's "
    "frames as much as any other file's (a long file, e.g. CMU basketball_signal, no longer "
    "dominates).")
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


def main(argv):
    """``train.py``'s flags as a ``TrainConfig`` (validated), trained by ``train_lib.train``."""
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    from cha_tf import train_lib
    from cha_tf.config import TrainConfig
    # This module's flags, whether it runs as a script or main() is called from Python.
    flag_values = {f.name: f.value for f in FLAGS.get_key_flags_for_module(sys.modules[__name__])}
    return train_lib.train(TrainConfig.from_flags(flag_values))


if __name__ == "__main__":
    cli.run(main)
