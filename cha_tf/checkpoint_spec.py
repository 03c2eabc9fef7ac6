"""The ``--checkpoint`` value every command takes: one parser, one flag definition.

``N`` (step N), ``A,B,C`` (those steps), ``A-B`` (every evaluated step from A to
B), any comma list of steps and ranges, or ``best_validation`` (the evaluated
step of lowest validation error). ``eval.py``, ``cha_tf.export``,
``cha_tf.pretrained`` and ``tools/publish_run.py`` define the flag with
``define_checkpoint_flag``, so a value of another form is refused while the
flags are parsed, before any work.
"""

__all__ = ["BEST_VALIDATION", "CheckpointError", "check_spec", "range_part",
           "define_checkpoint_flag", "SPEC_HELP"]

BEST_VALIDATION = "best_validation"
SPEC_HELP = ("a step N, a list A,B,C, a range A-B of evaluated steps (or a comma list of "
             "these), or best_validation")


class CheckpointError(ValueError):
    """A checkpoint that was asked for cannot be read; the message names its file."""


def range_part(part):
    """``"A-B"`` -> ``(A, B)``; anything else -> None."""
    first, dash, last = part.partition("-")
    return (int(first), int(last)) if dash and first.isdigit() and last.isdigit() else None


def check_spec(spec):
    """``spec`` unchanged if it is None/empty or of a form above; else ValueError."""
    text = str(spec or "").strip()
    if not text or text == BEST_VALIDATION:
        return spec
    parts = [p.strip() for p in text.split(",")]
    bad = [p for p in parts if not (p.isdigit() or range_part(p))]
    if bad:
        raise ValueError(f"{bad[0]!r} is neither a step number nor a range A-B of evaluated "
                         f"steps (--checkpoint takes {SPEC_HELP})")
    return spec


def define_checkpoint_flag(help_text, flag_values=None):
    """Define ``--checkpoint`` (default None: the latest) with ``check_spec`` as its validator."""
    from absl import flags
    flag_values = flags.FLAGS if flag_values is None else flag_values
    holder = flags.DEFINE_string("checkpoint", None, help_text, flag_values=flag_values)

    def valid(value):
        try:
            check_spec(value)
        except ValueError as e:
            raise flags.ValidationError(str(e)) from None
        return True

    flags.register_validator("checkpoint", valid, flag_values=flag_values)
    return holder
