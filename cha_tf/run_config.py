"""What a training run records in its ``model_dir``, and reading it back.

(The model itself is rebuilt from these records by ``cha_tf.loading``.)

``config.json`` holds the exact flags, the model's Keras config, the package
version and the git commit; ``stats.json`` the normalisation statistics. Both
are written atomically. Evaluation and export rebuild the model from them, so
nothing has to be retyped and the statistics are never recomputed from other
data.
"""

import glob
import json
import os
import subprocess
import warnings

from cha_tf.checkpoint_spec import BEST_VALIDATION, range_part
from data_utils.files import atomic_write

__all__ = ["CONFIG_FILE", "STATS_FILE", "write_json_atomic", "read_run_config", "git_commit",
           "RESUME_KEYS", "lr_schedule_record", "validation_protocol", "train_phases",
           "weight_decay", "dropouts", "stats_weighting", "resume_settings",
           "BEST_VALIDATION", "validation_history", "best_validation_step", "resolve_checkpoint_spec",
           "evaluated_steps", "resolve_checkpoint_steps", "named_steps", "last_checkpoint",
           "record_path",
           "training_files", "trained_on", "read_jsonl", "append_jsonl", "HISTORY_FILE"]

CONFIG_FILE = "config.json"
STATS_FILE = "stats.json"
# Flags that must match when resuming into an existing model_dir.
RESUME_KEYS = ("dataset", "actions", "batch", "lr", "eta", "l2", "dropout", "seed",
               "distance", "short_window", "synthetic_seed", "filters", "feature_units",
               "decoder_units", "validation")
# The learning-rate schedule must match too, compared as lr_schedule_record()
# (so that --lr_decay_steps=0 means the same --iterations).
# Flags that may change on resume (how, not what, is trained) are recorded in
# config.json by each start: precision, rollout, threads, eval_shards, jit_compile.


def write_json_atomic(path, obj):
    """``obj`` as indented JSON at ``path``, atomically (``data_utils.files.atomic_write``)."""
    atomic_write(path, json.dumps(obj, indent=2, sort_keys=True))


def validation_protocol(flags):
    """The window draw of a run's validation split, from its flags (a dict):
    ``--validation_protocol``, else ``--protocol``; None without ``--validation``.
    Compared on resume, as ``RESUME_KEYS`` are, so one run's validation errors
    stay comparable (records written before the flag existed read as their
    ``--protocol``)."""
    if not flags.get("validation"):
        return None
    return flags.get("validation_protocol") or flags.get("protocol") or "srnn8"


def train_phases(flags):
    """A run's ``--train_phases`` from its flags (a dict); records written
    before the flag existed read as 1, the paper's subsampling. Compared on
    resume."""
    return int(flags.get("train_phases") or 1)


def weight_decay(flags):
    """A run's ``--weight_decay`` (decoupled, AdamW) from its flags (a dict);
    records written before the flag existed read as 0.0, the paper's Adam.
    Compared on resume."""
    return float(flags.get("weight_decay") or 0.0)


def stats_weighting(flags):
    """A run's ``--stats_weighting`` from its flags (a dict); records written before
    the flag existed read as ``frame``, the paper's. Compared on resume."""
    return flags.get("stats_weighting") or "frame"


def dropouts(flags):
    """A run's ``(fc_dropout, decoder_dropout)`` from its flags (a dict), resolved:
    ``--fc_dropout`` unset is ``--dropout``; records written before the flags
    existed read as ``(--dropout, 0.0)``, the model they trained. Compared on
    resume."""
    fc = flags.get("fc_dropout")
    return (float(flags.get("dropout") if fc is None else fc),
            float(flags.get("decoder_dropout") or 0.0))


def resume_settings(flags, lr_schedule=None):
    """What must match to resume into a run, from its flags (a dict): the
    ``RESUME_KEYS`` as recorded, plus the learning-rate schedule (``lr_schedule``,
    the record's stored one, else ``lr_schedule_record``), the validation
    protocol, the training phases, the weight decay, the dropouts and the
    statistics' weighting as the readers above give them, so a record written
    before a flag existed reads as its default."""
    settings = {k: flags.get(k) for k in RESUME_KEYS}
    settings.update(lr_schedule=lr_schedule or lr_schedule_record(flags),
                    validation_protocol=validation_protocol(flags),
                    train_phases=train_phases(flags), weight_decay=weight_decay(flags))
    settings["fc_dropout"], settings["decoder_dropout"] = dropouts(flags)
    settings["stats_weighting"] = stats_weighting(flags)
    return settings


def lr_schedule_record(flags):
    """The learning-rate schedule a run's flags (a dict) give, with only the
    parameters that schedule uses and ``decay_steps`` 0 resolved to
    ``iterations``: ``{"schedule", "lr"[, "decay_steps", "final_lr" | "decay_rate"]}``.
    Records written before ``--lr_schedule`` existed read as ``constant``."""
    schedule = flags.get("lr_schedule") or "constant"
    record = {"schedule": schedule, "lr": flags.get("lr")}
    if schedule != "constant":
        record["decay_steps"] = int(flags.get("lr_decay_steps") or flags.get("iterations"))
        if schedule == "cosine":
            record["final_lr"] = float(flags.get("lr_final", 0.0))
        else:
            record["decay_rate"] = float(flags.get("lr_decay_rate", 0.95))
    return record


def read_run_config(model_dir):
    path = os.path.join(model_dir, CONFIG_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(
            f"{model_dir} is not a cha_tf run directory: {CONFIG_FILE} is missing")
    with open(path) as f:
        try:
            return json.load(f)
        except ValueError as e:
            raise ValueError(f"{path} is not valid JSON: {e}") from None


def git_commit(path=None):
    """``(commit, dirty)`` of the checkout holding ``path``, or ``(None, None)``."""
    path = path or os.path.dirname(os.path.abspath(__file__))
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=path, capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                    cwd=path, capture_output=True, text=True,
                                    timeout=10).stdout.strip()) if commit else None
        return commit, dirty
    except (OSError, subprocess.SubprocessError):
        return None, None


def read_stats(model_dir):
    """The run's normalisation statistics as a dict (mean, std, used_dims, dataset)."""
    path = os.path.join(model_dir, STATS_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path} is missing: the run's statistics travel with it")
    with open(path) as f:
        return json.load(f)


EVALUATED_DIR = "evaluated"  # checkpoints/evaluated/ckpt-N: weights of each evaluated step


def checkpoint_step(path):
    """The step N of a checkpoint prefix ``.../ckpt-N`` (or its ``.index`` file), else None."""
    tail = os.path.basename(str(path))
    if tail.endswith(".index"):
        tail = tail[:-len(".index")]
    number = tail[len("ckpt-"):]
    return int(number) if tail.startswith("ckpt-") and number.isdigit() else None


def last_checkpoint(paths):
    """The checkpoint of highest step among ``paths`` (the one an average ends at)."""
    if not paths:
        raise ValueError("no checkpoint paths given")
    return max(paths, key=lambda p: checkpoint_step(p) or -1)


def record_path(path, root=None):
    """``path`` as a record (``run.json``, a pretrained folder's ``source``) should
    hold it: relative to ``root`` (default: the working directory) when inside it,
    else absolute, so that a run kept elsewhere is not written as ``../..``."""
    root = os.path.abspath(root or os.getcwd())
    relative = os.path.relpath(os.path.abspath(path), root)
    if relative == os.pardir or relative.startswith(os.pardir + os.sep):
        return os.path.abspath(path)
    return relative


def _no_repeats(spec, steps):
    repeated = sorted({s for s in steps if steps.count(s) > 1})
    if repeated:
        raise ValueError(f"--checkpoint={spec}: steps {repeated} are listed more than once")
    return steps


def _steps_in(folder):
    """The steps of the ``ckpt-N`` checkpoints in ``folder`` (local files, no TensorFlow)."""
    return {checkpoint_step(index)
            for index in glob.glob(os.path.join(glob.escape(folder), "ckpt-*.index"))} - {None}


def evaluated_steps(model_dir):
    """Steps whose weights were kept when they were evaluated
    (``checkpoints/evaluated/ckpt-N``), in order."""
    return sorted(_steps_in(os.path.join(model_dir, "checkpoints", EVALUATED_DIR)))


def resolve_checkpoint_steps(model_dir, spec):
    """``--checkpoint``'s value -> the step numbers it names in a run directory.

    Comma-separated parts, in the order given: ``N`` (step N) and ``A-B`` (every
    evaluated step from A to B inclusive, i.e. every ``checkpoints/evaluated/``
    checkpoint in that span, in step order: the candidates of a weight average,
    ``cha_tf.loading.average_checkpoints``); ``best_validation`` alone is the
    evaluated step of lowest validation error. ``""``/None -> ``[]``. A range
    that holds no evaluated step, ``A > B``, a step named twice or a part that
    is none of these is a ValueError naming the part and what the run has.
    """
    if spec is not None and str(spec).strip() == BEST_VALIDATION:
        return [best_validation_step(model_dir)[0]]
    steps, evaluated = [], None
    for part in [p.strip() for p in str(spec or "").split(",") if p.strip()]:
        span = range_part(part)
        if part.isdigit():
            steps.append(int(part))
        elif span:
            if span[0] > span[1]:
                raise ValueError(f"--checkpoint={spec}: range {part!r} ends before it starts")
            if evaluated is None:
                evaluated = evaluated_steps(model_dir)
            inside = [s for s in evaluated if span[0] <= s <= span[1]]
            if not inside:
                raise ValueError(
                    f"--checkpoint={spec}: range {part!r} holds no evaluated step of "
                    f"{model_dir} (evaluated steps with kept weights: {evaluated or 'none'})")
            steps.extend(inside)
        else:
            raise ValueError(f"--checkpoint={spec}: {part!r} is neither a step number nor a "
                             "range A-B of evaluated steps")
    return _no_repeats(spec, steps)


def named_steps(model_dir, spec):
    """``resolve_checkpoint_steps`` when ``--checkpoint`` names steps (``N``,
    ``A,B``, ``A-B``, or any comma list), else None: the latest checkpoint
    (None), ``best_validation`` or a checkpoint path, for ``cha_tf.loading``."""
    text = str(spec or "").strip()
    if not ("," in text or text.isdigit() or range_part(text)):
        return None
    return resolve_checkpoint_steps(model_dir, text)


def iterations_before(config):
    """Training iterations behind step 0 of the run whose ``config.json`` (or
    ``publish_run`` record) this is: 0 from scratch, else those of the weights
    its ``--init_from`` warm start loaded (``source_iterations``; older records:
    the step of the source's ``ckpt-N``, or of the checkpoint a pretrained
    source was made from). None when the record does not tell."""
    init = config.get("init_from")
    if not init:
        return 0
    if init.get("source_iterations") is not None:
        return int(init["source_iterations"])
    step = checkpoint_step(init.get("checkpoint") or "")
    if step is None:
        step = checkpoint_step((init.get("pretrained_from") or {}).get("checkpoint") or "")
    return step


def total_iterations(config, checkpoint):
    """Training iterations behind the weights at ``checkpoint`` (a ``ckpt-N`` of
    the run whose config this is; for a pretrained folder's config, the
    checkpoint it was made from), warm-start sources included; None if unknown."""
    if config.get("pretrained"):
        checkpoint = (config["pretrained"].get("source") or {}).get("checkpoint") or ""
    step, before = checkpoint_step(checkpoint), iterations_before(config)
    return None if step is None or before is None else before + step


def available_steps(model_dir):
    """Steps with a readable checkpoint: the recent ones and every evaluated one."""
    ckpt_dir = os.path.join(model_dir, "checkpoints")
    return sorted(_steps_in(ckpt_dir) | _steps_in(os.path.join(ckpt_dir, EVALUATED_DIR)))


def training_files(config):
    """The data files a run's weights were trained on: its ``train_files``
    and, for a warm start, those of the run or pretrained folder it started
    from, followed while their ``config.json`` can be read. Returns
    ``(files, complete)``; ``complete`` is False when a warm start's source
    could not be read, so the list may lack files."""
    files, visited = list(config.get("train_files") or []), set()
    while True:
        source = (config.get("init_from") or {}).get("path")
        if not source or os.path.abspath(source) in visited:
            return files, True
        visited.add(os.path.abspath(source))
        try:
            config = read_run_config(source)
        except (FileNotFoundError, ValueError):
            return files, False
        files += [f for f in config.get("train_files") or [] if f not in files]


def trained_on(config, names):
    """``(seen, complete)``: which of ``names`` (e.g. a validation split's
    files) a run's weights were trained on, through its warm starts
    (``training_files``); ``complete`` False when a source could not be read."""
    files, complete = training_files(config)
    return [n for n in files if n in names], complete


HISTORY_FILE = "eval_history.jsonl"


def read_jsonl(path):
    """The records of a JSON-lines log (``metrics.jsonl``, ``eval_history.jsonl``);
    ``[]`` when the file does not exist. A line that is not JSON (one cut short
    by a crash mid-write) is skipped with a warning naming the file and line,
    so the rest of the log stays usable."""
    if not os.path.isfile(path):
        return []
    records = []
    with open(path) as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError as e:
                warnings.warn(f"{path}, line {number}: not JSON ({e}); skipped", stacklevel=2)
    return records


def append_jsonl(path, record):
    """Append ``record`` as one line of a JSON-lines log, first ending a line
    that a crash left unterminated so that this record stays readable."""
    line = (json.dumps(record) + "\n").encode()
    with open(path, "ab+") as f:
        f.seek(0, os.SEEK_END)
        if f.tell():
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                line = b"\n" + line
        f.write(line)
        f.flush()


def _validation_entries(model_dir, records=None):
    """``{step: (holdout, protocol, score)}``: the first validation entry of each
    step of ``records`` (default: the run's ``eval_history.jsonl``, read)."""
    by_step = {}
    if records is None:
        records = read_jsonl(os.path.join(model_dir, HISTORY_FILE))
    for entry in records:
        validation = entry.get("validation") or {}
        mean = (validation.get("average") or {}).get("mean")
        if mean and "step" in entry:
            by_step.setdefault(int(entry["step"]), (
                validation.get("holdout"), validation.get("protocol", entry.get("protocol")),
                sum(mean) / len(mean)))
    return by_step


def validation_history(model_dir):
    """``[(step, holdout, mean error over the horizons of the validation
    average)]`` from a run's ``eval_history.jsonl``, one entry per evaluated step,
    in step order. A step evaluated twice (a resumed run that redid steps after
    its last checkpoint) counts with its first entry: the weights kept in
    ``checkpoints/evaluated/`` are those of the first evaluation. Steps
    evaluated without a validation split are left out."""
    return [(step, holdout, score)
            for step, (holdout, _, score) in sorted(_validation_entries(model_dir).items())]


def best_validation_step(model_dir, records=None):
    """``(step, holdout, score)`` of the evaluated step with the lowest mean
    validation error (the earliest of equal ones); ValueError if the run has
    none (trained without ``--validation``), or if its entries mix held-out
    splits or window protocols (errors that cannot be compared). ``records``:
    the run's ``eval_history.jsonl`` records when the caller has read them."""
    entries = _validation_entries(model_dir, records)
    path = os.path.join(model_dir, HISTORY_FILE)
    if not entries:
        raise ValueError(f"--checkpoint={BEST_VALIDATION}: {path} has no validation errors "
                         "(train with --validation=... to have them)")
    for what, index in (("held-out splits", 0), ("window protocols", 1)):
        kinds = {}
        for step, entry in sorted(entries.items()):
            kinds.setdefault(entry[index], []).append(step)
        if len(kinds) > 1:
            raise ValueError(f"--checkpoint={BEST_VALIDATION}: {path} mixes {what} ("
                             + "; ".join(f"{k}: steps {v[0]}-{v[-1]}" for k, v in kinds.items())
                             + "), whose errors cannot be compared; give a step number")
    step, (holdout, _, score) = min(entries.items(), key=lambda e: (e[1][2], e[0]))
    return step, holdout, score


def resolve_checkpoint_spec(model_dir, spec):
    """``--checkpoint``'s value with ``best_validation`` replaced by that step's
    number; any other value unchanged."""
    if spec is not None and str(spec).strip() == BEST_VALIDATION:
        return str(best_validation_step(model_dir)[0])
    return spec


def checkpoint_path(model_dir, step):
    """The checkpoint prefix of step ``step``: a recent checkpoint (weights and
    optimizer) if kept, else the evaluated weights; FileNotFoundError naming the
    available steps otherwise. Local files, as ``cha_tf.run_dir`` reads them (no
    TensorFlow here: a bad step fails before it loads)."""
    ckpt_dir = os.path.join(model_dir, "checkpoints")
    for folder in (ckpt_dir, os.path.join(ckpt_dir, EVALUATED_DIR)):
        path = os.path.join(folder, f"ckpt-{int(step)}")
        if os.path.exists(path + ".index"):
            return path
    raise FileNotFoundError(
        f"--checkpoint={step}: {os.path.join(ckpt_dir, f'ckpt-{int(step)}')} does not exist; "
        f"available steps: {available_steps(model_dir)}")
