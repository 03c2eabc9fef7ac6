"""Writing files so that a crash, a full disk or a kill never leaves a half-written one.

The one atomic writer of the package: the data cache, the normalisation
statistics, run records (``config.json``, ``stats.json``), evaluation reports
and pretrained folders all go through ``atomic_write``. The content goes to a
temporary file beside the target, is flushed to disk, and is renamed over the
target only when complete; on any failure the temporary file is removed, so
nothing is left behind and the previous version of the target is untouched.
Files are created readable by everyone (``0644`` less the umask), like a plain
``open(path, "w")``, not ``mkstemp``'s private ``0600``.
"""

import os
import tempfile

__all__ = ["atomic_write", "TEMP_SUFFIX", "remove_stale_temporaries"]

TEMP_SUFFIX = ".tmp"
_MODE = 0o666


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path, data):
    """Write ``data`` (``str`` or ``bytes``) to ``path`` atomically, creating its folder.

    Raises whatever the write raises (e.g. ``OSError`` ENOSPC on a full disk)
    after removing the temporary file; ``path`` then holds what it held before.
    """
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".",
                               suffix=TEMP_SUFFIX)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _MODE & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise


def remove_stale_temporaries(folder):
    """Remove the temporary files ``atomic_write`` leaves only when its process was
    killed mid-write (``.NAME.*.tmp``, and the ``tmp*.tmp`` of older versions) in
    ``folder``; returns the names removed. Call it only while no other process
    writes there (a run directory under its lock)."""
    removed = []
    if not os.path.isdir(folder):
        return removed
    for name in os.listdir(folder):
        if name.endswith(TEMP_SUFFIX) and (name.startswith(".") or name.startswith("tmp")):
            try:
                os.remove(os.path.join(folder, name))
                removed.append(name)
            except OSError:
                pass
    return sorted(removed)
