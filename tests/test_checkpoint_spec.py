"""cha_tf.checkpoint_spec: the one parser of --checkpoint values."""

import pytest
from absl import flags

from cha_tf.checkpoint_spec import (BEST_VALIDATION, check_spec, define_checkpoint_flag,
                                    range_part)


@pytest.mark.parametrize("spec", [None, "", "12", "6,12", "1000-6000", "6, 1000-2000,12",
                                  BEST_VALIDATION, " best_validation "])
def test_known_forms_pass(spec):
    assert check_spec(spec) == spec


@pytest.mark.parametrize("spec, bad", [("abc", "abc"), ("6,last", "last"), ("1000-", "1000-"),
                                       ("-5", "-5"), ("6,,12", ""), ("ckpt-12", "ckpt-12"),
                                       ("best_validation,12", "best_validation")])
def test_other_forms_are_refused_naming_the_part(spec, bad):
    with pytest.raises(ValueError, match=f"^{bad!r} is neither a step number nor a range"):
        check_spec(spec)


def test_range_part():
    assert range_part("1000-6000") == (1000, 6000)
    assert range_part("12") is None and range_part("a-b") is None and range_part("5-") is None


def test_the_flag_refuses_at_parse_time():
    values = flags.FlagValues()
    define_checkpoint_flag("help", flag_values=values)
    values(["prog", "--checkpoint=1000-6000"])
    assert values.checkpoint == "1000-6000"
    with pytest.raises(flags.IllegalFlagValueError, match="'x' is neither"):
        values(["prog", "--checkpoint=x"])


_EXIT_REPORT = ("import atexit, runpy, sys; "
                "atexit.register(lambda: print('tensorflow loaded:', 'tensorflow' in sys.modules)); "
                "sys.argv = {argv!r}; {run}")


@pytest.mark.parametrize("command", [
    ["eval.py", "--checkpoint=5"],
    ["eval.py", "--checkpoint=6,7"],
    ["-m", "cha_tf.export", "--checkpoint=7", "--export_dir=EXPORT"],
    ["-m", "cha_tf.pretrained", "--checkpoint=1-3,12", "--output_dir=OUT"],
])
def test_a_step_the_run_lacks_fails_before_tensorflow_loads(command, tiny_run, tmp_path):
    """eval.py, cha_tf.export and cha_tf.pretrained resolve --model_dir and
    --checkpoint (cha_tf.loading.resolve_checkpoints) before TensorFlow starts:
    the error names the available steps in a fraction of a second."""
    import subprocess
    import sys

    from conftest import ROOT
    script, *flags_ = command if command[0] != "-m" else (command[1], *command[2:])
    argv = [script] + [f.replace("EXPORT", str(tmp_path / "e")).replace("OUT", str(tmp_path / "o"))
                       for f in flags_] + [f"--model_dir={tiny_run}"]
    run = (f"runpy.run_path({script!r}, run_name='__main__')" if command[0] != "-m"
           else f"runpy.run_module({script!r}, run_name='__main__', alter_sys=True)")
    proc = subprocess.run([sys.executable, "-c", _EXIT_REPORT.format(argv=argv, run=run)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "available steps: [6, 12]" in proc.stderr or "holds no evaluated step" in proc.stderr, \
        proc.stderr
    assert "tensorflow loaded: False" in proc.stdout
    assert not (tmp_path / "e").exists() and not (tmp_path / "o").exists()
