"""A user's motion clip: read and write by extension, resample to the model's 25 Hz.

Formats (chosen by the file's extension):

- ``.txt`` / ``.csv``: the datasets' own rows, comma-separated raw expmap values
  (99 per line for Human3.6M, 117 for CMU), at 50 Hz unless told otherwise;
- ``.bvh``: a BVH file of the H3.6M or CMU skeleton (``data_utils.bvh``), at the
  rate its ``Frame Time`` says;
- ``.npz``: ``frames`` ``[T, D]``, ``fps`` and ``skeleton`` arrays (written here;
  ``observed`` counts the observed frames of a forecast).

Resampling to 25 Hz keeps frames 0, k, 2k, ... where the rate is k x 25 Hz (as
the datasets' 50 Hz files are read); other rates (e.g. 120 Hz mocap) are
interpolated: the root position linearly, every joint rotation along the
shortest arc.
"""

import dataclasses
import io
import os

import numpy as np

from data_utils import bvh
from data_utils.files import atomic_write
from data_utils.io import DataError, parse_motion_bytes
from data_utils.rotations import expmap_to_rotmat, rotmat_to_expmap, slerp_rotmats
from data_utils.skeletons import SKELETONS, get_skeleton

__all__ = ["Clip", "FORMATS", "check_format", "DATASET_FPS", "MODEL_FPS", "read_clip", "write_clip",
           "resample", "resampled_length", "skeleton_of_width"]

FORMATS = (".txt", ".csv", ".bvh", ".npz")
DATASET_FPS = 50.0  # the datasets' text files
MODEL_FPS = 25.0


@dataclasses.dataclass
class Clip:
    """Raw expmap ``frames`` ``[T, D]`` of ``skeleton`` (a ``Skeleton``) at ``fps``;
    ``notes``: lines for the user about how the file was read."""
    frames: np.ndarray
    fps: float
    skeleton: object
    notes: list = dataclasses.field(default_factory=list)

    @property
    def seconds(self):
        return len(self.frames) / self.fps


def check_format(path):
    """The extension of ``path`` if it is one of ``FORMATS`` (a DataError otherwise)."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in FORMATS:
        raise DataError(f"{path}: unknown format {ext or '(no extension)'!r}; expected one of "
                        + ", ".join(FORMATS))
    return ext


def skeleton_of_width(width, where):
    """The skeleton whose raw frames have ``width`` values."""
    for name in ("h36m", "cmu"):
        if SKELETONS[name].num_dims == width:
            return SKELETONS[name]
    raise DataError(f"{where}: {width} values per frame; expected 99 (Human3.6M) or 117 (CMU)")


def _is_member(path):
    return ".zip:" in path


def _read_bytes(path):
    """A file's bytes; ``ARCHIVE.zip:MEMBER`` reads a file inside an archive."""
    if not _is_member(path):
        with open(path, "rb") as f:
            return f.read()
    import zipfile
    archive, member = path.split(".zip:", 1)
    try:
        with zipfile.ZipFile(archive + ".zip") as z:
            return z.read(member)
    except KeyError:
        raise DataError(f"{archive}.zip holds no {member}") from None
    except (OSError, zipfile.BadZipFile) as e:
        raise DataError(f"{archive}.zip: {e}") from None


def _read_rows(path):
    data = _read_bytes(path)
    first = next((l for l in data.split(b"\n") if l.strip()), b"")
    if not first:
        raise DataError(f"{path}: file holds no frames")
    skeleton = skeleton_of_width(first.count(b",") + 1, f"{path}, line 1")
    return parse_motion_bytes(data, skeleton.num_dims, path), skeleton


def read_clip(path, fps=None, skeleton=None):
    """A ``Clip`` from ``path`` (format by extension; ``ARCHIVE.zip:MEMBER`` reads a
    dataset file inside its archive). ``fps`` overrides the file's
    rate (a BVH's ``Frame Time``, 50 Hz for text, the ``fps`` of an ``.npz``);
    ``skeleton`` (a name) is checked against what the file holds."""
    ext = check_format(path)
    if _is_member(path) and ext not in (".txt", ".csv"):
        raise DataError(f"{path}: only the datasets' .txt files are read inside a .zip archive")
    if not _is_member(path) and not os.path.isfile(path):
        raise DataError(f"{path}: no such file")
    notes = []
    if ext == ".bvh":
        try:
            motion = bvh.read_bvh(path, skeleton)
        except ValueError as e:
            raise DataError(str(e)) from None
        frames, found, rate, notes = motion.frames, motion.skeleton, motion.fps, motion.notes
    elif ext == ".npz":
        with np.load(path, allow_pickle=False) as data:
            if "frames" not in data.files:
                raise DataError(f"{path}: no 'frames' array (has {', '.join(data.files) or 'none'})")
            frames = np.asarray(data["frames"], np.float64)
            rate = float(data["fps"]) if "fps" in data.files else DATASET_FPS
        if frames.ndim != 2:
            raise DataError(f"{path}: 'frames' has shape {frames.shape}; expected [frames, 99 or 117]")
        found = skeleton_of_width(frames.shape[1], path)
        if not np.isfinite(frames).all():
            row = int(np.argwhere(~np.isfinite(frames))[0, 0])
            raise DataError(f"{path}: frame {row} holds NaN or infinite values")
    else:
        frames, found = _read_rows(path)
        rate = DATASET_FPS
    if skeleton is not None and get_skeleton(skeleton).num_dims != found.num_dims:
        raise DataError(f"{path} holds {found.name} frames ({found.num_dims} values); the model "
                        f"needs {get_skeleton(skeleton).name} ({get_skeleton(skeleton).num_dims})")
    rate = float(fps) if fps else rate
    if not rate > 0:
        raise DataError(f"{path}: frame rate {rate} is not a positive number")
    return Clip(frames=frames, fps=rate, skeleton=found, notes=notes)


def _stride(fps, target_fps):
    """``k`` where ``fps`` is ``k x target_fps`` (every k-th frame), else None."""
    ratio = fps / target_fps
    return int(round(ratio)) if abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1 else None


def resampled_length(num_frames, fps, target_fps=MODEL_FPS):
    """Frames at ``target_fps`` of a clip of ``num_frames`` at ``fps`` (its first at time 0)."""
    step = _stride(fps, target_fps)
    if step:
        return (num_frames - 1) // step + 1
    return int(np.floor((num_frames - 1) / fps * target_fps + 1e-9)) + 1


def resample(frames, fps, target_fps=MODEL_FPS, start=0, stop=None):
    """``[T, D]`` raw expmap frames at ``fps`` -> frames ``start .. stop - 1`` at
    ``target_fps`` (default all of them); only the frames around those are read."""
    frames = np.asarray(frames, np.float64)
    length = resampled_length(len(frames), fps, target_fps)
    stop = length if stop is None else min(stop, length)
    step = _stride(fps, target_fps)
    if step:
        return frames[start * step:stop * step:step]
    times = np.arange(start, stop) * (fps / target_fps)
    lo = np.minimum(np.floor(times).astype(int), len(frames) - 1)
    hi = np.minimum(lo + 1, len(frames) - 1)
    t = times - lo
    J = (frames.shape[1] - 3) // 3
    rotations = [expmap_to_rotmat(frames[i, 3:].reshape(-1, J, 3), exact=True) for i in (lo, hi)]
    mid = slerp_rotmats(*rotations, np.broadcast_to(t[:, None], (len(t), J)))
    root = frames[lo, :3] * (1 - t[:, None]) + frames[hi, :3] * t[:, None]
    return np.concatenate([root, rotmat_to_expmap(mid).reshape(len(t), -1)], axis=1)


def write_clip(path, frames, skeleton, fps=MODEL_FPS, observed=None, order=bvh.DEFAULT_ORDER):
    """Write raw expmap ``frames`` by ``path``'s extension (atomically); ``observed``
    (the count of observed frames before a forecast) is kept in an ``.npz``."""
    ext = check_format(path)
    skeleton = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    frames = np.asarray(frames, np.float64)
    if ext == ".bvh":
        return bvh.write_bvh(path, frames, skeleton, fps, order)
    if ext == ".npz":
        buf = io.BytesIO()
        extra = {} if observed is None else {"observed": np.int64(observed)}
        np.savez(buf, frames=frames, fps=np.float64(fps), skeleton=np.str_(skeleton.name), **extra)
        atomic_write(path, buf.getvalue())
        return path
    text = io.StringIO()
    np.savetxt(text, frames, delimiter=",", fmt="%.12g")
    atomic_write(path, text.getvalue())
    return path
