"""How the package's commands start and fail: one place for every script.

``run(main)`` runs an absl ``main``: flag errors (unknown flag, bad enum,
a failed validator) and expected errors (``expected_errors()``: bad data, flags, run
directory, checkpoint) print one ``error: ...`` line naming the file, line,
flag or path and exit with status 2; ``--verbose`` shows their traceback too.
Unexpected errors keep their traceback. TensorFlow's C++ start-up lines
(oneDNN notices, absl warnings) are silenced unless ``TF_CPP_MIN_LOG_LEVEL``
is set by the user.
"""

import errno
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from absl import app, flags  # noqa: E402

__all__ = ["run", "expected_errors", "USAGE_EXIT"]

USAGE_EXIT = 2
VERBOSE_HELP = ("Show the traceback of expected errors (bad data, flags, run directory, "
                "checkpoint) too, not only their one-line message.")


def define_verbose():
    """``--verbose``, defined once by each command (``run`` does it if the command did not)."""
    if "verbose" not in flags.FLAGS:
        flags.DEFINE_bool("verbose", False, VERBOSE_HELP)


def expected_errors():
    """The exception types a user's input causes (their message says what to fix)."""
    from cha_tf.checkpoint_spec import CheckpointError
    from cha_tf.config import ConfigError
    from cha_tf.run_dir import RunDirectoryError
    from data_utils.io import DataError
    return (app.UsageError, ConfigError, DataError, RunDirectoryError, CheckpointError)


def _parse_flags(argv):
    try:
        return flags.FLAGS(argv)
    except flags.Error as e:
        print(f"error: {e}", file=sys.stderr, flush=True)
        print(f"(run {os.path.basename(argv[0])} --helpshort for the flags)", file=sys.stderr)
        sys.exit(USAGE_EXIT)


def _report(error):
    if flags.FLAGS.verbose:
        import traceback
        traceback.print_exc()
    print(f"error: {error}", file=sys.stderr, flush=True)
    return USAGE_EXIT


def run(main, argv=None):
    """``absl.app.run(main)`` with the error handling above."""
    define_verbose()
    def wrapped(args):
        from absl import logging
        if not flags.FLAGS["verbosity"].present:  # TensorFlow's INFO lines, e.g. the saver's
            logging.set_verbosity(logging.WARNING)
        try:
            return main(args)
        except expected_errors() as e:
            return _report(e)
        except OSError as e:
            if e.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            return _report(e)

    app.run(wrapped, argv=argv, flags_parser=_parse_flags)
