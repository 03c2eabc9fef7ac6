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
