"""cha_tf.config: train.py's flags are TrainConfig's fields, validated in one place."""

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from conftest import ROOT
from cha_tf.config import ConfigError, TrainConfig


def _train_flags():
    """train.py's own flags with their defaults, as absl parses them (no TensorFlow)."""
    proc = subprocess.run([sys.executable, "train.py", "--helpxml"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    tree = ET.fromstring(proc.stdout[proc.stdout.find("<?xml"):])
    return {f.findtext("name"): f for f in tree.iter("flag")
            if (f.findtext("file") or "").endswith("train.py")}


def test_every_train_flag_is_a_config_field_with_its_default():
    flags = _train_flags()
    assert sorted(flags) == sorted(TrainConfig.field_names())
    defaults = TrainConfig().flags()
    for name, flag in flags.items():
        shown = flag.findtext("default")
        want = defaults[name]
        if isinstance(want, bool):
            assert shown == str(want).lower(), name
        elif isinstance(want, list):
            assert shown == ",".join(want), name
        elif want is None:
            assert shown in ("", None), name
        else:
            assert type(want)(shown) == want, name


def test_flags_round_trip_and_resume_settings_of_an_older_record():
    values = dict(TrainConfig().flags(), dataset="synthetic", model_dir="/tmp/run", lr=1e-3,
                  filters=["4", "8", "8"])
    config = TrainConfig.from_flags(values)
    assert config.model.filters == (4, 8, 8) and config.optimization.lr == 1e-3
    assert config.flags() == values
    # A config.json "flags" written before --train_phases, --weight_decay, --lr_schedule
    # and --validation_protocol existed reads as their defaults.
    old = {k: v for k, v in values.items()
           if k not in ("train_phases", "weight_decay", "lr_schedule", "validation_protocol",
                        "fc_dropout", "decoder_dropout", "stats_weighting")}
    from cha_tf import run_config
    assert TrainConfig.from_flags(old).resume_settings() == run_config.resume_settings(old)
    assert TrainConfig.from_flags(old).resume_settings() == config.resume_settings()
    with pytest.raises(ConfigError, match="unknown setting"):
        TrainConfig.from_flags(dict(values, learning_rate=1))


def test_dropouts_and_weighting_are_compared_on_resume():
    """--fc_dropout unset is --dropout: setting it to the same value resumes the run,
    another value (or a decoder dropout, or per-file statistics) is another run."""
    values = dict(TrainConfig().flags(), dataset="synthetic", model_dir="/tmp/run")
    base = TrainConfig.from_flags(values).resume_settings()
    assert (base["fc_dropout"], base["decoder_dropout"]) == (0.2, 0.0)
    assert TrainConfig.from_flags(dict(values, fc_dropout=0.2)).resume_settings() == base
    for change in ({"fc_dropout": 0.5}, {"decoder_dropout": 0.5}, {"dropout": 0.3},
                   {"stats_weighting": "file"}):
        assert TrainConfig.from_flags(dict(values, **change)).resume_settings() != base
    kwargs = TrainConfig.from_flags(dict(values, fc_dropout=0.5, decoder_dropout=0.4)
                                    ).model.model_kwargs("synthetic", range(54))
    assert (kwargs["dropout"], kwargs["fc_dropout"], kwargs["decoder_dropout"]) == (0.2, 0.5, 0.4)


@pytest.mark.parametrize("changes, message", [
    ({"batch": 0}, "--batch=0 must be >= 1"),
    ({"strategy": "multi_worker"}, "needs TF_CONFIG"),
    ({"num_cpu_devices": 2}, "only applies to --strategy=mirrored"),
    ({"dataset": "h36m"}, "--data_dir is required"),
    ({"filters": ["1", "2"]}, "three positive integers"),
    ({"init_checkpoint": "3"}, "--init_checkpoint needs --init_from"),
    ({"init_from": "/nonexistent/run"}, "no config.json"),
    ({"inter_op_threads": -3}, "--inter_op_threads=-3 must be >= -1"),
    ({"eval_shards": -1}, "--eval_shards=-1 must be >= 0"),
    ({"lr_schedule": "cosine", "lr_final": 1.0}, "--lr_final=1.0 must be in [0, --lr=5e-05]"),
    ({"lr_schedule": "exponential", "lr_decay_rate": 0.0}, "--lr_decay_rate=0.0 must be in (0, 1]"),
    ({"lr_schedule": "linear"}, "--lr_schedule=linear must be one of constant, cosine"),
    ({"lr_decay_steps": -1}, "--lr_decay_steps=-1 must be >= 0"),
    ({"validation": "S5"}, "--validation='S5': for synthetic, one of the training subjects"),
    ({"validation": "S11", "eval_every": 0}, "--validation=S11 needs periodic evaluations"),
    ({"validation_protocol": "256"}, "--validation_protocol=256 needs --validation"),
    ({"validation": "S11", "validation_protocol": "64"}, "--validation_protocol=64 must be one of"),
    ({"train_phases": 3}, "--train_phases=3 must be 1 or 2"),
    ({"weight_decay": -1.0}, "--weight_decay=-1.0 must be >= 0"),
    ({"fc_dropout": 1.0}, "--fc_dropout=1.0 must be in [0, 1)"),
    ({"stats_weighting": "clip"}, "--stats_weighting=clip must be one of frame, file"),
    ({"decoder_dropout": -0.1}, "--decoder_dropout=-0.1 must be in [0, 1)"),
    ({"lr": float("inf"), "l2": float("nan")}, "--l2=nan must be a finite number; --lr=inf must be a "
                                               "finite number"),
    ({"short_window": 60}, "--short_window=60 exceeds the 50 observed frames"),
    ({"actions": "flying"}, "unknown action(s) ['flying']"),
])
def test_bad_settings_are_named_in_one_error(changes, message):
    values = dict(TrainConfig().flags(), dataset="synthetic", model_dir="/tmp/run")
    values.update(changes)
    with pytest.raises(ConfigError) as error:
        TrainConfig.from_flags(values)
    assert message in str(error.value)
    # Built directly (the Python route), the same settings fail the same way.
    if "filters" not in changes:
        import dataclasses
        config = TrainConfig.from_flags(values, check=False)
        with pytest.raises(ConfigError, match=".") as again:
            dataclasses.replace(config).validate()
        assert message in str(again.value)


def test_train_lib_trains_a_config_built_in_python(tmp_path, capsys):
    from cha_tf import run_config, train_lib
    from cha_tf.config import DataConfig, ModelConfig, OptimizationConfig, RuntimeConfig
    config = TrainConfig(
        data=DataConfig(dataset="synthetic", stats_weighting="file"),
        model=ModelConfig(filters=(4, 8, 8), feature_units=8, decoder_units=8, rollout="loop",
                          fc_dropout=0.5, decoder_dropout=0.3),
        optimization=OptimizationConfig(iterations=2, batch=8, lr=1e-3),
        runtime=RuntimeConfig(model_dir=str(tmp_path / "run"), eval_every=0, log_every=1))
    assert train_lib.train(config, command=["python", "my_script.py"]) == 0
    assert "finished: complete at step 2" in capsys.readouterr().out
    record = run_config.read_run_config(str(tmp_path / "run"))
    assert record["flags"] == config.flags() and record["command"] == ["python", "my_script.py"]
    assert record["config"]["model"]["filters"] == [4, 8, 8]
    # The CNNHD-style dropouts reach the model, the weighting the statistics.
    assert (record["model"]["fc_dropout"], record["model"]["decoder_dropout"]) == (0.5, 0.3)
    assert json.load(open(tmp_path / "run" / "stats.json"))["weighting"] == "file"
    assert TrainConfig.from_flags(record["flags"]) == config
    assert os.path.isfile(tmp_path / "run" / "checkpoints" / "ckpt-2.index")
