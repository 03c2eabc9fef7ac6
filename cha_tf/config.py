"""The typed configuration of a training run, validated once.

``TrainConfig`` groups the settings of ``train.py`` by role (Model Garden's
experiment configs): ``DataConfig`` (which data and windows), ``ModelConfig``
(the CHA and its loss, paper section 3 and Eq. 10-11), ``OptimizationConfig``
(Adam, the schedule, the steps) and ``RuntimeConfig`` (run directory, cadence,
threads, distribution). ``train.py`` builds it from its flags with
``TrainConfig.from_flags``; from Python, build it directly and call
``cha_tf.train_lib.train``. Every field is one flag of the same name and default
(``tests/test_config.py`` checks both), and ``flags()`` gives back the flat dict
that ``config.json`` records under ``"flags"`` and resume checks compare.

Pure Python: no TensorFlow is imported here.
"""

import contextlib
import dataclasses
import math
import os

from cha_tf.choices import DISTANCES, LR_SCHEDULES, PRECISIONS, ROLLOUTS, STRATEGIES
from data_utils.datasets import DATASETS, TRAIN_PHASES
from data_utils.normalization import STATS_WEIGHTINGS
from data_utils.windows import PROTOCOLS

__all__ = ["ConfigError", "flag_error", "DataConfig", "ModelConfig", "OptimizationConfig",
           "RuntimeConfig", "TrainConfig"]


class ConfigError(ValueError):
    """Settings that contradict each other or are out of range; the message names
    the flags at fault (all of them, ``; ``-separated)."""


@contextlib.contextmanager
def flag_error(flag, value):
    """A loader's ``FileNotFoundError`` / ``ValueError`` inside the block, raised as
    a ``ConfigError`` naming ``--flag=value`` (the commands' one-line error)."""
    try:
        yield
    except (FileNotFoundError, ValueError) as e:
        raise ConfigError(f"--{flag}={value}: {e}") from None


@dataclasses.dataclass(frozen=True)
class DataConfig:
    dataset: str = "h36m"
    data_dir: str = None
    actions: str = "all"
    protocol: str = "srnn8"
    validation: str = None
    validation_protocol: str = None
    train_phases: int = 1
    stats_weighting: str = "frame"
    cache_dir: str = None
    synthetic_seed: int = 0


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    short_window: int = 20
    filters: tuple = (64, 256, 320)
    feature_units: int = 256
    decoder_units: int = 256
    rollout: str = "unrolled"
    precision: str = "float32"
    dropout: float = 0.2
    fc_dropout: float = None
    decoder_dropout: float = 0.0
    eta: float = 0.9
    l2: float = 1e-5
    distance: str = "l2"

    def model_kwargs(self, skeleton, used_dims):
        """The ``cha_tf.CHA`` arguments of this config for a dataset's skeleton."""
        return dict(skeleton=skeleton, used_dims=list(used_dims), short_window=self.short_window,
                    filters=tuple(self.filters), feature_units=self.feature_units,
                    decoder_units=self.decoder_units, rollout=self.rollout,
                    precision=self.precision, dropout=self.dropout, fc_dropout=self.fc_dropout,
                    decoder_dropout=self.decoder_dropout, eta=self.eta, l2=self.l2,
                    distance=self.distance)


@dataclasses.dataclass(frozen=True)
class OptimizationConfig:
    lr: float = 5e-5
    lr_schedule: str = "constant"
    lr_decay_steps: int = 0
    lr_final: float = 0.0
    lr_decay_rate: float = 0.95
    batch: int = 16
    iterations: int = 20000
    weight_decay: float = 0.0
    seed: int = 0

    def schedule_record(self):
        """The schedule as ``config.json`` records it (``run_config.lr_schedule_record``)."""
        from cha_tf.run_config import lr_schedule_record
        return lr_schedule_record(dataclasses.asdict(self))


@dataclasses.dataclass(frozen=True)
class RuntimeConfig:
    model_dir: str = None
    checkpoint_every: int = 100
    eval_every: int = 500
    log_every: int = 10
    strategy: str = "default"
    num_cpu_devices: int = 0
    deterministic: bool = False
    jit_compile: bool = False
    keep_evaluated: bool = True
    threads: int = 0
    inter_op_threads: int = -1
    eval_shards: int = 0
    init_from: str = None
    init_checkpoint: str = None


_SECTIONS = (("data", DataConfig), ("model", ModelConfig), ("optimization", OptimizationConfig),
             ("runtime", RuntimeConfig))
_MINIMUM = {"batch": 1, "iterations": 1, "checkpoint_every": 0, "eval_every": 0, "log_every": 1,
            "num_cpu_devices": 0, "threads": 0, "inter_op_threads": -1, "eval_shards": 0,
            "short_window": 1, "feature_units": 1, "decoder_units": 1, "lr_decay_steps": 0}
_HINTS = {"threads": " (0: automatic)", "lr_decay_steps": " (0: --iterations)",
          "inter_op_threads": " (-1: automatic, 0: TensorFlow's default)"}
_CHOICES = {"dataset": DATASETS, "protocol": PROTOCOLS, "rollout": ROLLOUTS,
            "precision": PRECISIONS, "distance": DISTANCES, "lr_schedule": LR_SCHEDULES,
            "strategy": STRATEGIES, "stats_weighting": STATS_WEIGHTINGS}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    data: DataConfig = DataConfig()
    model: ModelConfig = ModelConfig()
    optimization: OptimizationConfig = OptimizationConfig()
    runtime: RuntimeConfig = RuntimeConfig()

    @staticmethod
    def field_names():
        """Every setting's name (= its ``train.py`` flag), section by section."""
        return [f.name for _, cls in _SECTIONS for f in dataclasses.fields(cls)]

    @classmethod
    def from_flags(cls, values, check=True):
        """A config from a flat ``{flag: value}`` dict (``train.py``'s flags, or a
        ``config.json``'s ``"flags"``); names it lacks take their defaults, names
        it does not know are a ``ConfigError``. ``check``: also ``validate()``."""
        values = dict(values)
        values.pop("verbose", None)
        unknown = sorted(set(values) - set(cls.field_names()))
        if unknown:
            raise ConfigError("unknown setting(s): " + ", ".join(f"--{n}" for n in unknown))
        errors = []
        if "filters" in values:
            values["filters"] = _filters(values["filters"], errors)
        sections = {name: section(**{f.name: values[f.name] for f in dataclasses.fields(section)
                                     if f.name in values}) for name, section in _SECTIONS}
        config = cls(**sections)
        if check:
            config.validate(errors)
        elif errors:
            raise ConfigError("; ".join(errors))
        return config

    def flags(self):
        """The flat ``{flag: value}`` dict, as absl holds ``train.py``'s flags
        (``filters`` a list of strings): what ``config.json`` records."""
        flat = {}
        for name, _ in _SECTIONS:
            flat.update(dataclasses.asdict(getattr(self, name)))
        flat["filters"] = [str(f) for f in flat["filters"]]
        return flat

    def resume_settings(self):
        """What must match to resume into a run (``run_config.resume_settings``)."""
        from cha_tf.run_config import resume_settings
        return resume_settings(self.flags(), self.optimization.schedule_record())

    def validate(self, errors=None):
        """Raise one ``ConfigError`` naming every contradictory or out-of-range
        setting (``errors``: messages found before, e.g. while parsing)."""
        errors = list(errors or [])
        errors += self._range_errors() + self._combination_errors() + self._environment_errors()
        if errors:
            raise ConfigError("; ".join(errors))
        return self

    def _range_errors(self):
        flat, errors = self.flags(), []
        for name, value in flat.items():
            if isinstance(value, float) and not math.isfinite(value):
                errors.append(f"--{name}={value} must be a finite number")
        for name, choices in _CHOICES.items():
            if flat[name] not in choices:
                errors.append(f"--{name}={flat[name]} must be one of {', '.join(choices)}")
        for name, low in _MINIMUM.items():
            if flat[name] < low:
                errors.append(f"--{name}={flat[name]} must be >= {low}{_HINTS.get(name, '')}")
        vp = self.data.validation_protocol
        if vp is not None and vp not in PROTOCOLS:
            errors.append(f"--validation_protocol={vp} must be one of {', '.join(PROTOCOLS)}")
        o, m = self.optimization, self.model
        if math.isfinite(o.lr) and not o.lr > 0:
            errors.append(f"--lr={o.lr} must be > 0")
        if math.isfinite(m.eta) and not 0 < m.eta <= 1:
            errors.append(f"--eta={m.eta} must be in (0, 1]")
        if m.l2 < 0:
            errors.append(f"--l2={m.l2} must be >= 0")
        if math.isfinite(o.weight_decay) and not o.weight_decay >= 0:
            errors.append(f"--weight_decay={o.weight_decay} must be >= 0")
        for name in ("dropout", "fc_dropout", "decoder_dropout"):
            value = getattr(m, name)
            if value is not None and not 0 <= value < 1:
                errors.append(f"--{name}={value} must be in [0, 1)")
        if self.data.train_phases not in TRAIN_PHASES:
            errors.append(f"--train_phases={self.data.train_phases} must be "
                          + " or ".join(map(str, TRAIN_PHASES)))
        if m.short_window > 50:
            errors.append(f"--short_window={m.short_window} exceeds the 50 observed frames")
        return errors

    def _combination_errors(self):
        d, o, r, errors = self.data, self.optimization, self.runtime, []
        if not r.model_dir:
            errors.append("--model_dir is required")
        if d.dataset != "synthetic" and not d.data_dir:
            errors.append(f"--data_dir is required for --dataset={d.dataset}")
        if o.lr_schedule == "cosine" and not 0 <= o.lr_final <= o.lr:
            errors.append(f"--lr_final={o.lr_final} must be in [0, --lr={o.lr}]")
        if o.lr_schedule == "exponential" and not 0 < o.lr_decay_rate <= 1:
            errors.append(f"--lr_decay_rate={o.lr_decay_rate} must be in (0, 1]")
        if r.num_cpu_devices > 1 and r.strategy != "mirrored":
            errors.append("--num_cpu_devices only applies to --strategy=mirrored")
        if d.validation and not r.eval_every:
            errors.append(f"--validation={d.validation} needs periodic evaluations "
                          "(--eval_every > 0) to select a step")
        if not d.validation and d.validation_protocol:
            errors.append(f"--validation_protocol={d.validation_protocol} needs --validation")
        if r.init_checkpoint and not r.init_from:
            errors.append("--init_checkpoint needs --init_from")
        if r.init_from and r.model_dir and (
                os.path.abspath(r.init_from) == os.path.abspath(r.model_dir)):
            errors.append("--init_from must be another run than --model_dir (rerun the same "
                          "command to resume)")
        if d.dataset in DATASETS:
            errors += _data_errors(d)
        return errors

    def _environment_errors(self):
        """What the machine must hold: the data, a warm start's run, TF_CONFIG."""
        d, r, errors = self.data, self.runtime, []
        if r.strategy == "multi_worker" and not os.environ.get("TF_CONFIG"):
            errors.append("--strategy=multi_worker needs TF_CONFIG set for every worker")
        if r.strategy != "multi_worker" and os.environ.get("TF_CONFIG"):
            errors.append("TF_CONFIG is set but --strategy is not multi_worker")
        if d.data_dir and not os.path.exists(d.data_dir):
            errors.append(f"--data_dir={d.data_dir} does not exist")
        if r.init_from and not os.path.isfile(os.path.join(r.init_from, "config.json")):
            errors.append(f"--init_from={r.init_from} is not a train.py run directory or "
                          "pretrained folder (no config.json)")
        return errors


def _filters(value, errors):
    """``--filters`` (a list of strings or ints) as three positive ints."""
    items = value.split(",") if isinstance(value, str) else list(value)
    try:
        filters = tuple(int(f) for f in items)
        if len(filters) != 3 or min(filters) < 1:
            raise ValueError
        return filters
    except (TypeError, ValueError):
        errors.append(f"--filters={','.join(map(str, items))} must be three positive integers")
        return tuple(items)


def _data_errors(data):
    """The actions and validation split must exist in the dataset."""
    import data_utils
    errors = []
    try:
        data_utils.parse_actions(data.actions, data.dataset)
    except ValueError as e:
        errors.append(str(e))
    if data.validation:
        try:
            data_utils.parse_validation(data.validation, data.dataset)
        except ValueError as e:
            errors.append(str(e))
    return errors
