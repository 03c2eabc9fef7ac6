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
    FLAGS = flags.FLAGS
    if len(argv) != 3:
        print("error: usage: python -m data_utils.convert INPUT OUTPUT [--input_fps=HZ] "
              "[--output_fps=HZ] [--order=ZXY] [--skeleton=h36m|cmu]", file=sys.stderr)
        return 2
    for name in ("input_fps", "output_fps"):
        if FLAGS[name].value is not None and not FLAGS[name].value > 0:
            print(f"error: --{name}={FLAGS[name].value} must be > 0", file=sys.stderr)
            return 2
    try:
        clip = convert(argv[1], argv[2], FLAGS.input_fps, FLAGS.output_fps, FLAGS.order,
                       FLAGS.skeleton)
    except (clips.DataError, FileNotFoundError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for note in clip.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"wrote {argv[2]}: {len(clip.frames)} {clip.skeleton.name} frames at {clip.fps:g} Hz "
          f"({clip.seconds:.2f} s)")
    return 0


def _parse_flags(argv):
    try:
        return flags.FLAGS(argv)
    except flags.Error as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    flags.DEFINE_float("input_fps", None, "Frame rate of INPUT (default: a BVH's Frame Time, 50 "
                       "Hz for the datasets' text files).")
    flags.DEFINE_float("output_fps", None, "Resample to this rate (default: keep INPUT's rate).")
    flags.DEFINE_enum("order", bvh.DEFAULT_ORDER, list(EULER_ORDERS),
                      "Rotation channel order of a BVH OUTPUT.")
    flags.DEFINE_enum("skeleton", None, ["h36m", "cmu"], "The skeleton INPUT must have (default: "
                      "found from its column count or joint names).")
    app.run(main, flags_parser=_parse_flags)
