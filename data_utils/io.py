"""Reading motion-capture text files from a folder or straight from a ``.zip``.

Both public releases (Human3.6M expmap, CMU mocap of Li et al. 2018) are one text
file per sequence, one frame per line, comma-separated floats. ``MotionSource``
hides whether those files live in an extracted folder or inside the archive, and
``read_motion`` parses one file with errors that name the file and line.

Parsing all of H3.6M as text takes several seconds on a small CPU, so parsed
arrays are cached as ``.npy`` files keyed by the source's identity (path, size,
modification time, and the member's CRC for archives); a changed source gets a
new key, so a stale cache is never read.
"""

import hashlib
import io
import os
import warnings
import zipfile

import numpy as np

from data_utils.files import atomic_write

__all__ = ["DataError", "MotionSource", "read_motion", "default_cache_dir"]


class DataError(ValueError):
    """A dataset file or folder is unusable; the message names it."""


def default_cache_dir():
    """``$CHA_CACHE_DIR`` or ``~/.cache/cha_tf``."""
    return os.environ.get("CHA_CACHE_DIR") or os.path.join(
        os.path.expanduser("~"), ".cache", "cha_tf")


class MotionSource:
    """A dataset root that is either a folder or a ``.zip`` archive.

    Files are addressed by their path below the dataset's own top folder, e.g.
    ``dataset/S1/walking_1.txt`` for H3.6M; the source finds them whether the user
    passed the archive, the extracted top folder, or the folder above it.

    Args:
      path: folder or ``.zip`` file.
      top: the dataset's top folder name inside the release (``h3.6m``,
        ``cmu_mocap``); also used to find ``<top>.zip`` inside a folder.
    """

    def __init__(self, path, top):
        if not path:
            raise DataError(f"no data path given for {top}: pass --data_dir")
        path = os.path.abspath(os.path.expanduser(path))
        if not os.path.exists(path):
            raise DataError(f"data path does not exist: {path}")
        self.path = path
        self.top = top
        self._zip = None
        if os.path.isdir(path):
            files = self._walk(path)
            if not files and os.path.isfile(os.path.join(path, top + ".zip")):
                self.path = path = os.path.join(path, top + ".zip")
            else:
                self._files = files
        if os.path.isfile(path):
            if not zipfile.is_zipfile(path):
                raise DataError(f"{path} is neither a folder nor a .zip archive")
            self._zip = zipfile.ZipFile(path)
            self._files = {
                info.filename: info for info in self._zip.infolist()
                if info.filename.endswith(".txt")}
        self._by_suffix = {}
        for name in self._files:
            parts = name.replace("\\", "/").split("/")
            for i in range(len(parts)):
                self._by_suffix.setdefault("/".join(parts[i:]), name)

    @staticmethod
    def _walk(root):
        found = {}
        for dirpath, _, filenames in os.walk(root):
            for fn in filenames:
                if fn.endswith(".txt"):
                    full = os.path.join(dirpath, fn)
                    found[os.path.relpath(full, root).replace(os.sep, "/")] = full
        return found

    @property
    def is_zip(self):
        return self._zip is not None

    def locate(self, relpath):
        """The source's own name for ``relpath`` or None when it is absent."""
        return self._by_suffix.get(relpath)

    def describe(self, name):
        """Human-readable location of a member, for messages."""
        if self.is_zip:
            return f"{self.path}:{name}"
        return self._files[name]

    def identity(self, name):
        """A string that changes whenever the member's content may have changed."""
        if self.is_zip:
            info = self._files[name]
            st = os.stat(self.path)
            return f"zip|{self.path}|{st.st_size}|{info.filename}|{info.CRC}|{info.file_size}"
        full = self._files[name]
        st = os.stat(full)
        return f"file|{full}|{st.st_size}|{st.st_mtime_ns}"

    def read_bytes(self, name):
        if self.is_zip:
            return self._zip.read(self._files[name])
        with open(self._files[name], "rb") as f:
            return f.read()


def _parse_slow(data, ncols, where):
    """Line-by-line parse that pinpoints the first bad line."""
    rows = []
    for lineno, raw in enumerate(io.BytesIO(data), start=1):
        line = raw.strip()
        if not line:
            continue
        fields = line.split(b",")
        if len(fields) != ncols:
            raise DataError(
                f"{where}, line {lineno}: expected {ncols} comma-separated values, "
                f"found {len(fields)}")
        try:
            row = [float(v) for v in fields]
        except ValueError:
            bad = next(v for v in fields if not _is_float(v))
            raise DataError(
                f"{where}, line {lineno}: non-numeric value {bad.decode(errors='replace')!r}"
            ) from None
        rows.append(row)
    return np.asarray(rows, dtype=np.float64).reshape(-1, ncols)


def _is_float(v):
    try:
        float(v)
        return True
    except ValueError:
        return False


def parse_motion_bytes(data, ncols, where):
    """Parse comma-separated frames; every error names ``where`` and the line.

    Returns a float64 array ``[frames, ncols]``.
    """
    lines = [ln for ln in data.split(b"\n") if ln.strip()]
    try:
        flat = np.array(b",".join(lines).split(b","), dtype=np.float64)
    except ValueError:
        flat = None
    if flat is None or flat.size != len(lines) * ncols or any(
            ln.count(b",") != ncols - 1 for ln in lines):
        arr = _parse_slow(data, ncols, where)
    else:
        arr = flat.reshape(len(lines), ncols)
    if arr.shape[0] == 0:
        raise DataError(f"{where}: file holds no frames")
    finite = np.isfinite(arr)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        # Map the row back to its line number, counting blank lines too.
        lineno = _nth_nonblank_line(data, row)
        raise DataError(
            f"{where}, line {lineno}: non-finite value {arr[row, col]!r} in column {col}")
    return arr


def _nth_nonblank_line(data, n):
    seen = -1
    for lineno, raw in enumerate(io.BytesIO(data), start=1):
        if raw.strip():
            seen += 1
            if seen == n:
                return lineno
    return -1


def read_motion(source, name, ncols, cache_dir=None):
    """Read one motion file as float64 ``[frames, ncols]``, through the cache.

    Args:
      source: a ``MotionSource``.
      name: the member name from ``source.locate``.
      ncols: the expected number of columns (99 for H3.6M, 117 for CMU).
      cache_dir: folder for parsed arrays; ``None`` uses ``default_cache_dir()``,
        ``""`` disables caching.
    """
    if cache_dir is None:
        cache_dir = default_cache_dir()
    key = hashlib.sha1(f"{source.identity(name)}|{ncols}".encode()).hexdigest()
    cache_file = os.path.join(cache_dir, "parsed", key + ".npy") if cache_dir else None
    if cache_file and os.path.isfile(cache_file):
        try:
            arr = np.load(cache_file, allow_pickle=False)
            if arr.ndim == 2 and arr.shape[1] == ncols:
                return arr
        except (OSError, ValueError):
            pass  # unreadable cache entry: fall through and rebuild it
    arr = parse_motion_bytes(source.read_bytes(name), ncols, source.describe(name))
    if cache_file:
        try:
            buffer = io.BytesIO()
            np.save(buffer, arr, allow_pickle=False)
            atomic_write(cache_file, buffer.getvalue())
        except OSError as e:  # a read-only home is not fatal
            warnings.warn(f"could not write parse cache {cache_file}: {e}")
    return arr
