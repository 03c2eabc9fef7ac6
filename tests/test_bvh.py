"""BVH files and user clips (data_utils.bvh, data_utils.clips, data_utils.convert)."""

import os

import numpy as np
import pytest

from conftest import run_script
from data_utils import bvh, clips, kinematics
from data_utils.io import DataError
from data_utils.skeletons import CMU, H36M

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def _frames(skeleton, n=40, seed=0):
    """Smooth random raw frames: a moving root, every joint turning by < pi."""
    rng = np.random.RandomState(seed)
    t = np.arange(n)[:, None]
    J = skeleton.num_joints
    base = rng.normal(size=(1, 3 * J))
    r = (base + 0.4 * np.sin(0.1 * t + rng.uniform(0, 6, 3 * J))).reshape(n, J, 3)
    norms = np.linalg.norm(r, axis=-1, keepdims=True)
    r = r / norms * np.minimum(norms, 3.0)
    root = np.cumsum(rng.normal(size=(n, 3)) * 5, 0) + [0, 900, 0]
    return np.concatenate([root, r.reshape(n, -1)], 1)


@pytest.mark.parametrize("skeleton", [H36M, CMU], ids=["h36m", "cmu"])
@pytest.mark.parametrize("order", ORDERS)
def test_frames_to_bvh_and_back_for_every_channel_order(tmp_path, skeleton, order):
    frames = _frames(skeleton)
    path = bvh.write_bvh(str(tmp_path / "clip.bvh"), frames, skeleton, fps=50, order=order)
    back = bvh.read_bvh(path)
    assert back.skeleton is skeleton and back.fps == 50 and back.notes == []
    assert np.abs(back.frames - frames).max() < 1e-5  # rad (and mm for the root)
    text = open(path).read()
    assert f"CHANNELS 3 {' '.join(a + 'rotation' for a in order)}" in text


@pytest.mark.parametrize("skeleton", [H36M, CMU], ids=["h36m", "cmu"])
def test_bvh_forward_kinematics_equals_the_metric_kinematics(tmp_path, skeleton):
    """The pose a BVH reader builds (BVH rules; and bvhio's own hierarchy) is the one
    data_utils.kinematics computes from the expmap frames."""
    import bvhio
    frames = _frames(skeleton, n=12, seed=1)
    path = bvh.write_bvh(str(tmp_path / "clip.bvh"), frames, skeleton, order="YXZ")
    want = kinematics.forward_kinematics(frames, skeleton, zero_global=False)
    got, names = bvh.forward_kinematics(path)
    order = [names.index(n) for n in skeleton.joint_names]
    assert np.abs(got[:, order] - want).max() < 1e-3  # mm
    root = bvhio.readAsHierarchy(path)
    for frame in (0, 11):
        root.loadPose(frame)
        world = {j.Name: np.array(j.PositionWorld, np.float64) for j, _, _ in root.layout()}
        theirs = np.stack([world[n] for n in skeleton.joint_names])
        assert np.abs(theirs - want[frame]).max() < 1e-3  # float32 inside bvhio


def _edit(path, old, new, count=1):
    text = open(path).read()
    assert old in text, old
    open(path, "w").write(text.replace(old, new, count))


@pytest.fixture
def h36m_bvh(tmp_path):
    return bvh.write_bvh(str(tmp_path / "clip.bvh"), _frames(H36M, n=8), H36M, fps=25)


def test_bvh_of_another_hierarchy_lists_the_joints_it_lacks(h36m_bvh):
    _edit(h36m_bvh, "JOINT LeftHand\n", "JOINT Paw\n")
    _edit(h36m_bvh, "JOINT Head\n", "JOINT Skull\n")
    with pytest.raises(ValueError, match=r"clip.bvh: not the h36m skeleton: it lacks 2 of its 32 "
                                         r"joints: Head, LeftHand"):
        bvh.read_bvh(h36m_bvh)


@pytest.mark.parametrize("channels, message", [
    ("CHANNELS 3 Zrotation Wrotation Yrotation", "joint RightUpLeg has channels Zrotation "
                                                 "Wrotation Yrotation; expected three rotation"),
    ("CHANNELS 3 Zrotation Zrotation Yrotation", "joint RightUpLeg has channels Zrotation "
                                                 "Zrotation Yrotation"),
])
def test_bvh_with_an_unknown_channel_order_is_refused(h36m_bvh, channels, message):
    _edit(h36m_bvh, "CHANNELS 3 Zrotation Xrotation Yrotation", channels)
    with pytest.raises(ValueError, match=message):
        bvh.read_bvh(h36m_bvh)


def test_bvh_motion_faults_name_the_line(h36m_bvh):
    lines = open(h36m_bvh).read().splitlines()
    at = lines.index("MOTION") + 4  # 0-based index of the second frame
    for bad, message in ((lines[at].replace(" ", " x ", 1), "line %d: a motion value is not a number"),
                         (lines[at] + " 1.0", "line %d: 100 values; the hierarchy's channels need 99"),
                         (lines[at].replace(" ", " nan ", 1).rsplit(" ", 1)[0],
                          "line %d: a motion value is NaN or infinite")):
        edited = lines[:at] + [bad] + lines[at + 1:]
        open(h36m_bvh, "w").write("\n".join(edited) + "\n")
        with pytest.raises(ValueError, match=message % (at + 1)):
            bvh.read_bvh(h36m_bvh)


def test_bvh_rest_pose_and_parents_are_checked(h36m_bvh):
    original = open(h36m_bvh).read()
    _edit(h36m_bvh, "OFFSET 0 -442.894612 0", "OFFSET 442.894612 0 0")  # the shin sideways
    with pytest.raises(ValueError, match="the bone of RightLeg points elsewhere"):
        bvh.read_bvh(h36m_bvh)
    open(h36m_bvh, "w").write(original)
    _edit(h36m_bvh, "OFFSET 0 -442.894612 0", "OFFSET 0 -400 0")  # a shorter shin is read
    assert "1 bone length(s) differ from the h36m skeleton (e.g. RightLeg)" in bvh.read_bvh(
        h36m_bvh).notes[0]


def test_text_and_npz_clips_round_trip_and_resample(tmp_path):
    frames = _frames(CMU, n=120)
    for name in ("clip.txt", "clip.csv", "clip.npz"):
        path = clips.write_clip(str(tmp_path / name), frames, CMU, fps=50, observed=50)
        clip = clips.read_clip(path)
        assert clip.skeleton is CMU and clip.fps == 50
        np.testing.assert_allclose(clip.frames, frames, rtol=1e-11, atol=1e-12)
    np.testing.assert_array_equal(clips.resample(frames, 50), frames[::2])
    np.testing.assert_array_equal(clips.resample(frames, 100), frames[::4])
    # 120 Hz: every 5th 25 Hz frame (200 ms) falls on a 120 Hz frame (every 24th);
    # the others lie on the arc between two recorded frames.
    res = clips.resample(frames, 120)
    assert len(res) == int((len(frames) - 1) / 120 * 25) + 1
    np.testing.assert_allclose(res[::5], frames[::24][:len(res[::5])], atol=1e-9)
    between = res[1, 3:6]  # 40 ms = 4.8 frames: 80% of the way from frame 4 to frame 5
    assert np.linalg.norm(between - frames[4, 3:6]) < np.linalg.norm(frames[5, 3:6] - frames[4, 3:6])
    np.testing.assert_allclose(res[1, :3], 0.2 * frames[4, :3] + 0.8 * frames[5, :3], atol=1e-9)
    # A range of the resampled frames is that slice of them, for both kinds of rate.
    for fps in (50, 120):
        assert len(clips.resample(frames, fps)) == clips.resampled_length(len(frames), fps)
        np.testing.assert_array_equal(clips.resample(frames, fps, start=3, stop=9),
                                      clips.resample(frames, fps)[3:9])


def test_clip_faults_are_one_clear_line(tmp_path):
    bad = tmp_path / "short.txt"
    bad.write_text("1,2,3\n")
    with pytest.raises(DataError, match=r"short.txt, line 1: 3 values per frame; expected 99"):
        clips.read_clip(str(bad))
    rows = np.zeros((3, 99))
    np.savetxt(str(bad), rows, delimiter=",")
    text = bad.read_text().splitlines()
    text[1] = ",".join(["nan"] + text[1].split(",")[1:])
    bad.write_text("\n".join(text) + "\n")
    with pytest.raises(DataError, match="short.txt, line 2: non-finite value nan"):
        clips.read_clip(str(bad))
    with pytest.raises(DataError, match=r"unknown format '.mp4'"):
        clips.read_clip(str(tmp_path / "clip.mp4"))
    with pytest.raises(DataError, match="no such file"):
        clips.read_clip(str(tmp_path / "absent.bvh"))


def test_convert_command_dataset_file_to_bvh_and_back(tmp_path):
    frames = _frames(H36M, n=30)
    src = clips.write_clip(str(tmp_path / "walking_1.txt"), frames, H36M)
    out = run_script(["-m", "data_utils.convert", src, str(tmp_path / "w.bvh")]).stdout
    assert "wrote" in out and "30 h36m frames at 50 Hz (0.60 s)" in out
    assert open(tmp_path / "w.bvh").read().startswith("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n")
    assert "Frame Time: 0.02\n" in open(tmp_path / "w.bvh").read()
    run_script(["-m", "data_utils.convert", str(tmp_path / "w.bvh"), str(tmp_path / "back.txt")])
    assert np.abs(np.loadtxt(tmp_path / "back.txt", delimiter=",") - frames).max() < 1e-5
    proc = run_script(["-m", "data_utils.convert", src, str(tmp_path / "w.fbx")], check=False)
    assert proc.returncode == 2 and "unknown format '.fbx'" in proc.stderr
    assert not os.path.exists(tmp_path / "w.fbx")


@pytest.mark.realdata
@pytest.mark.parametrize("archive, member", [
    ("h3.6m.zip", "h3.6m/dataset/S5/walking_1.txt"),
    ("cmu_mocap.zip", "cmu_mocap/test/running/running_1.txt")])
def test_dataset_recordings_round_trip_through_bvh(tmp_path, archive, member):
    from data_utils.convert import convert
    source = os.path.join(os.environ["CHA_DATA_DIR"], archive)
    if not os.path.exists(source):
        pytest.skip(f"{source} not found")
    clip = convert(f"{source}:{member}", str(tmp_path / "rec.bvh"))
    back = clips.read_clip(str(tmp_path / "rec.bvh"))
    assert back.fps == 50 and back.skeleton is clip.skeleton
    assert np.abs(back.frames - clip.frames).max() < 1e-5
    want = kinematics.forward_kinematics(clip.frames[:200], clip.skeleton, zero_global=False)
    got, names = bvh.forward_kinematics(str(tmp_path / "rec.bvh"))
    order = [names.index(n) for n in clip.skeleton.joint_names]
    assert np.abs(got[:200, order] - want).max() < 1e-3


def test_forecast_plots_without_a_ground_truth(tmp_path):
    """A forecast past the end of a clip has nothing to compare with: one panel, one row."""
    from data_utils import plots
    frames = _frames(H36M, n=75, seed=2)
    gif = plots.plot_gif(str(tmp_path / "f.gif"), frames[45:50], None, frames[50:60], H36M, fps=25)
    png = plots.plot_strip(str(tmp_path / "f.png"), frames[:50], np.zeros((0, 99)), frames[50:],
                           H36M, every=6)
    from PIL import Image
    with Image.open(gif) as image:
        assert image.n_frames == 15 and image.size[0] < 400  # one panel, not two
    with Image.open(png) as image:
        assert image.size[1] < 300  # the prediction row alone
