"""Convert a motion file between the datasets' text rows, BVH and .npz.

  python -m data_utils.convert h3.6m.zip:h3.6m/dataset/S5/walking_1.txt walking_1.bvh
  python -m data_utils.convert walking_1.bvh walking_1.txt
  python -m data_utils.convert cmu_mocap.zip:cmu_mocap/test/running/running_1.txt running.bvh

Formats by extension (``data_utils.clips``); a dataset file keeps its 50 Hz
unless ``--output_fps`` resamples it, so any H3.6M or CMU recording opens in
Blender or MotionBuilder with the skeleton's bone lengths.
"""

import sys

from absl import app, flags

from data_utils import bvh, clips
from data_utils.rotations import EULER_ORDERS

_INPUT_FPS = flags.DEFINE_float("input_fps", None, "Frame rate of INPUT (default: a BVH's "
                                "Frame Time, 50 Hz for the datasets' text files).")
_OUTPUT_FPS = flags.DEFINE_float("output_fps", None, "Resample to this rate (default: keep "
                                 "INPUT's rate).")
_ORDER = flags.DEFINE_enum("order", bvh.DEFAULT_ORDER, list(EULER_ORDERS),
                           "Rotation channel order of a BVH OUTPUT.")
_SKELETON = flags.DEFINE_enum("skeleton", None, ["h36m", "cmu"], "The skeleton INPUT must have "
                              "(default: found from its column count or joint names).")


def convert(source, target, input_fps=None, output_fps=None, order=bvh.DEFAULT_ORDER,
            skeleton=None):
    """Read ``source``, write ``target`` (formats by extension); returns the ``Clip`` written."""
    clip = clips.read_clip(source, fps=input_fps, skeleton=skeleton)
    if output_fps and output_fps != clip.fps:
        clip = clips.Clip(clips.resample(clip.frames, clip.fps, output_fps), output_fps,
                          clip.skeleton, clip.notes)
    clips.write_clip(target, clip.frames, clip.skeleton, clip.fps, order=order)
    return clip


def main(argv):
    if len(argv) != 3:
        raise app.UsageError("usage: python -m data_utils.convert INPUT OUTPUT [--input_fps=HZ] "
                             "[--output_fps=HZ] [--order=ZXY]")
    for flag in (_INPUT_FPS, _OUTPUT_FPS):
        if flag.value is not None and not flag.value > 0:
            raise app.UsageError(f"--{flag.name}={flag.value} must be > 0")
    try:
        clip = convert(argv[1], argv[2], _INPUT_FPS.value, _OUTPUT_FPS.value, _ORDER.value,
                       _SKELETON.value)
    except (clips.DataError, FileNotFoundError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for note in clip.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"wrote {argv[2]}: {len(clip.frames)} {clip.skeleton.name} frames at {clip.fps:g} Hz "
          f"({clip.seconds:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(app.run(main))
