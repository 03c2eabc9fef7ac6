"""Who owns a run directory, and keeping its checkpoints findable after a fault.

A ``train.py`` run directory is written by one process at a time: ``RunLock``
holds an advisory ``fcntl.flock`` on ``MODEL_DIR/.lock`` for the life of the
process (the kernel releases it when the process ends, however it ends), and a
second trainer on the same directory is refused with the holder's pid, host
and start time.

``tf.train.CheckpointManager`` finds checkpoints through the state file
``checkpoints/checkpoint`` only; without it (deleted, emptied, garbled, binary)
a run would start again at step 0 and write over its own ``ckpt-N`` files.
``repair_checkpoint_state`` rebuilds that file from the ``ckpt-N`` files on
disk before the manager reads it, and ``remove_leftovers`` deletes what a
killed process leaves (TensorFlow's ``ckpt-N_temp/`` folders, the atomic
writer's temporary files).
"""

import datetime
import errno
import glob
import os
import shutil
import socket

from data_utils.files import atomic_write, remove_stale_temporaries

__all__ = ["RunDirectoryError", "RunLock", "LOCK_FILE", "STATE_FILE", "UNREADABLE_DIR",
           "checkpoint_files", "repair_checkpoint_state", "remove_leftovers",
           "set_aside_unreadable", "acquire", "latest_checkpoint", "discard_if_unused"]

LOCK_FILE = ".lock"
STATE_FILE = "checkpoint"  # tf.train.CheckpointManager's state file
UNREADABLE_DIR = "unreadable"


class RunDirectoryError(RuntimeError):
    """A run directory cannot be used as asked (in use, or its checkpoints unreadable)."""


class RunLock:
    """An exclusive advisory lock on a run directory, held until ``release`` or exit.

    Args:
      folder: the directory to own (created if absent).
      what: how the error names it (e.g. ``--model_dir=RUN``).

    Raises:
      RunDirectoryError: another live process holds it; the message names it.
    """

    def __init__(self, folder, what=None):
        import fcntl
        os.makedirs(folder, exist_ok=True)
        self.path = os.path.join(folder, LOCK_FILE)
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = self._holder()
            os.close(self._fd)
            self._fd = None
            if e.errno not in (errno.EWOULDBLOCK, errno.EACCES, errno.EAGAIN):
                raise
            raise RunDirectoryError(
                f"{what or folder} is in use by another process ({holder}); wait for it to "
                "end, or use another --model_dir") from None
        started = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        os.ftruncate(self._fd, 0)
        os.write(self._fd, f"pid {os.getpid()} on {socket.gethostname()} since {started}\n"
                 .encode())

    def _holder(self):
        try:
            with open(self.path) as f:
                return f.read().strip() or "holder unknown"
        except OSError:
            return "holder unknown"

    def release(self):
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _step(name):
    """N of ``ckpt-N.index`` (or ``ckpt-N``), else None."""
    stem = name[:-len(".index")] if name.endswith(".index") else name
    number = stem[len("ckpt-"):]
    return int(number) if stem.startswith("ckpt-") and number.isdigit() else None


def checkpoint_files(ckpt_dir):
    """``{step: prefix}`` of the complete ``ckpt-N`` checkpoints in ``ckpt_dir``
    (an ``.index`` file and at least one data shard)."""
    found = {}
    for index in glob.glob(os.path.join(glob.escape(ckpt_dir), "ckpt-*.index")):
        step = _step(os.path.basename(index))
        prefix = index[:-len(".index")]
        if step is not None and glob.glob(glob.escape(prefix) + ".data-*"):
            found[step] = prefix
    return found


def _read_state(ckpt_dir):
    """The state file's ``(latest step, [steps])``, or None when it is absent or unreadable."""
    path = os.path.join(ckpt_dir, STATE_FILE)
    if not os.path.isfile(path):
        return None
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError):
        return None
    latest, steps = None, []
    for line in text.splitlines():
        key, _, value = line.partition(":")
        value = value.strip().strip('"')
        step = _step(os.path.basename(value))
        if key.strip() == "model_checkpoint_path":
            latest = step
        elif key.strip() == "all_model_checkpoint_paths" and step is not None:
            steps.append(step)
        elif line.strip() and key.strip() not in ("all_model_checkpoint_timestamps",
                                                  "last_preserved_timestamp"):
            return None  # not a state file
    return (latest, steps) if latest is not None else None


def _write_state(ckpt_dir, steps):
    """The state file ``tf.train.CheckpointManager`` writes, for ``steps``: their
    timestamps (the index files' times) must follow ``last_preserved_timestamp``,
    or the manager does not count them as its checkpoints."""
    times = [os.path.getmtime(os.path.join(ckpt_dir, f"ckpt-{s}.index")) for s in steps]
    lines = [f'model_checkpoint_path: "ckpt-{steps[-1]}"']
    lines += [f'all_model_checkpoint_paths: "ckpt-{s}"' for s in steps]
    lines += [f"all_model_checkpoint_timestamps: {t!r}" for t in times]
    lines.append(f"last_preserved_timestamp: {min(times) - 1.0!r}")
    atomic_write(os.path.join(ckpt_dir, STATE_FILE), "\n".join(lines) + "\n")


def repair_checkpoint_state(ckpt_dir, log=print):
    """Make ``ckpt_dir``'s state file name the newest checkpoint on disk.

    Rewritten (from the ``ckpt-N`` files, in step order) when it is missing,
    empty, garbled or binary while checkpoints exist, or when a checkpoint
    newer than the one it names is complete on disk (a process killed between
    writing a checkpoint and recording it). Returns the steps it now lists
    when it was rewritten, else None.
    """
    on_disk = checkpoint_files(ckpt_dir)
    if not on_disk:
        return None
    state = _read_state(ckpt_dir)
    steps = sorted(on_disk)
    if state is not None and state[0] == steps[-1] and state[0] in on_disk:
        return None
    why = ("is missing" if not os.path.exists(os.path.join(ckpt_dir, STATE_FILE)) else
           "is unreadable" if state is None else
           f"names ckpt-{state[0]}, not the newest complete checkpoint ckpt-{steps[-1]}")
    _write_state(ckpt_dir, steps)
    log(f"note: {os.path.join(ckpt_dir, STATE_FILE)} {why}; rebuilt it from the checkpoint "
        f"files on disk (steps {', '.join(map(str, steps))})")
    return steps


def remove_leftovers(folder, log=print):
    """Delete what killed writers leave in a run directory ``folder``: TensorFlow's
    ``ckpt-N_temp/`` folders (in ``checkpoints/`` and ``checkpoints/evaluated/``)
    and the atomic writer's temporary files. Only under the run's lock."""
    removed = [os.path.join(folder, n) for n in remove_stale_temporaries(folder)]
    for sub in ("checkpoints", os.path.join("checkpoints", "evaluated")):
        where = os.path.join(folder, sub)
        removed += [os.path.join(where, n) for n in remove_stale_temporaries(where)]
        for temp in glob.glob(os.path.join(glob.escape(where), "ckpt-*_temp")):
            shutil.rmtree(temp, ignore_errors=True)
            removed.append(temp)
    if removed:
        log("note: removed what an interrupted write left: "
            + ", ".join(os.path.relpath(p, folder) for p in sorted(removed)))
    return removed


def set_aside_unreadable(prefix, log=print):
    """Move the files of the unreadable checkpoint ``prefix`` (``.../ckpt-N``) into
    ``unreadable/`` beside it, so a resumed run neither reads it again nor
    writes over it; returns the new prefix."""
    folder, name = os.path.split(prefix)
    target_dir = os.path.join(folder, UNREADABLE_DIR)
    os.makedirs(target_dir, exist_ok=True)
    stamp = datetime.datetime.now().strftime("%Y%m%dT%H%M%S")
    target = os.path.join(target_dir, f"{name}.{stamp}")
    for path in glob.glob(glob.escape(prefix) + ".*"):
        os.replace(path, target + path[len(prefix):])
    log(f"note: moved the unreadable {prefix} to {target}.* (kept for inspection)")
    return target


_held = {}


def unreadable_checkpoint_errors():
    """What restoring a damaged checkpoint raises: TensorFlow's errors, a failed
    match, and the ``IndexError`` ("Read less bytes than requested") a truncated
    data file gives from TF's checkpoint reader, which is not an ``OpError``."""
    import tensorflow as tf
    return (tf.errors.OpError, AssertionError, ValueError, IndexError)


def acquire(folder, what=None):
    """The ``RunLock`` of ``folder``: this process's own if it holds it already
    (a ``Trainer`` made after ``train.py`` locked the directory), else a new one."""
    key = os.path.realpath(folder)
    lock = _held.get(key)
    if lock is None or lock._fd is None:  # pylint: disable=protected-access
        lock = _held[key] = RunLock(folder, what)
    return lock


def latest_checkpoint(ckpt_dir):
    """The prefix of the newest complete ``ckpt-N`` in ``ckpt_dir`` found by its
    files, whatever the state file says (or None): what loaders take as "the
    latest", so a missing or damaged state file does not hide a run's weights."""
    found = checkpoint_files(ckpt_dir)
    return found[max(found)] if found else None


def discard_if_unused(folder):
    """Remove ``folder`` if it holds nothing but this process's lock file: what a
    refused start (bad data, another architecture, ...) would otherwise leave
    behind in a directory it created. Returns whether it was removed."""
    try:
        if sorted(os.listdir(folder)) != [LOCK_FILE]:
            return False
    except OSError:
        return False
    lock = _held.pop(os.path.realpath(folder), None)
    if lock is not None:
        lock.release()
    os.remove(os.path.join(folder, LOCK_FILE))
    os.rmdir(folder)
    return True
