"""How the package's commands start and fail: one place for every script.

``run(main)`` runs an absl ``main``: flag errors (unknown flag, bad enum,
a failed validator) and expected errors (``expected_errors()``: bad data, flags, run
directory, checkpoint) print one ``error: ...`` line naming the file, line,
flag or path and exit with status 2; ``--verbose`` shows their traceback too.
A reader that closes the output pipe (``| head``) ends the command quietly
(status 1).
Unexpected errors keep their traceback. TensorFlow's C++ start-up lines
(oneDNN notices, absl warnings) are silenced unless ``TF_CPP_MIN_LOG_LEVEL``
is set by the user: the variable hides most of them, and ``import tensorflow``
runs with its INFO and WARNING lines filtered from stderr, since TensorFlow 2.22
logs the oneDNN notice (on CPUs where oneDNN is on by default) before it reads
the variable.
"""

import errno
import importlib.machinery
import os
import re
import sys
import tempfile
from contextlib import contextmanager

_USER_LOG_LEVEL = "TF_CPP_MIN_LOG_LEVEL" in os.environ
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
# absl's "I0000 00:00:1798140215.52 8707 port.cc:153] ..." lines and its pre-init warning.
_START_UP_LINE = re.compile(
    r"[IW]\d{4} [\d:.]+ +\d+ \S+:\d+\] "
    r"|WARNING: All log messages before absl::InitializeLog\(\) is called")


@contextmanager
def _start_up_lines_filtered():
    """Send fd 2 to a temporary file meanwhile; then copy back all but start-up lines."""
    sys.stderr.flush()
    try:
        saved = os.dup(2)
        captured = tempfile.TemporaryFile()
    except OSError:  # no stderr to filter
        yield
        return
    os.dup2(captured.fileno(), 2)
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        captured.seek(0)
        text = captured.read().decode(errors="replace")
        captured.close()
        sys.stderr.write("".join(line for line in text.splitlines(keepends=True)
                                 if not _START_UP_LINE.match(line)))
        sys.stderr.flush()


class _QuietTensorFlowImport:
    """Meta-path finder: the first ``import tensorflow`` runs inside the filter above."""

    def find_spec(self, name, path=None, target=None):
        if name != "tensorflow":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            exec_module = spec.loader.exec_module

            def quiet_exec_module(module):
                with _start_up_lines_filtered():
                    exec_module(module)
            spec.loader.exec_module = quiet_exec_module
        return spec


if not _USER_LOG_LEVEL and "tensorflow" not in sys.modules:
    sys.meta_path.insert(0, _QuietTensorFlowImport())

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
            if e.errno == errno.EPIPE:  # the reader went away (``| head``): stop quietly
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                return 1
            if e.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            return _report(e)

    app.run(wrapped, argv=argv, flags_parser=_parse_flags)
