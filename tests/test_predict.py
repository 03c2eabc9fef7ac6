"""cha_tf.predict: a forecast of a clip equals eval.py's of the same window."""

import os

import numpy as np
import pytest

from conftest import ROOT, run_script
from data_utils import bvh, clips, h36m
from data_utils.io import DataError


def _scored_window(model_dir, action="walking", window=1):
    """The test file, window start and eval's own prediction of one window."""
    import data_utils
    from cha_tf import loading
    from cha_tf.predictors import keras_predictor
    from data_utils.synthetic import synthetic_root
    model, stats, config, _ = loading.load_checkpoints(model_dir)
    stats = data_utils.NormStats.from_dict(stats)
    dataset = data_utils.load_dataset(config["flags"]["dataset"], actions=action, stats=stats,
                                      load_train=False)
    _, preds = data_utils.evaluate(keras_predictor(model), dataset, return_predictions=True)
    tw = dataset.test[action]
    path = os.path.join(synthetic_root(), h36m.relpath(h36m.TEST_SUBJECT, action,
                                                       tw.subactions[window]))
    return (model, stats), path, tw.starts[window], preds[action][window], tw.future_raw[window]


def test_predict_on_a_test_file_equals_the_evaluated_window(tiny_run):
    import cha_tf
    model, path, start, evaluated, future = _scored_window(tiny_run)
    last = 2 * (start + 49)  # the 50 Hz file's frame of the last observed 25 Hz frame
    for source in (tiny_run, model):  # a run directory, or a loaded (model, stats)
        result = cha_tf.predict(source, path, last_frame=last)
        assert result.observed.shape == (50, 99) and result.forecast.shape == (25, 99)
        assert np.abs(result.forecast - evaluated).max() < 1e-4
    used = model[1].used_dims
    np.testing.assert_allclose(result.future[:, used], future[:, used], atol=1e-5)
    # The same frames given as a 25 Hz array, a .bvh and an .npz forecast alike.
    frames = clips.read_clip(path).frames[: last + 1]
    for clip in (frames[::2], clips.read_clip(bvh.write_bvh(
            os.path.join(os.path.dirname(tiny_run), "clip.bvh"), frames, "h36m", fps=50))):
        again = cha_tf.predict(model, clip, input_fps=25)
        assert np.abs(again.forecast - result.forecast).max() < 1e-4


def test_predict_refuses_clips_it_cannot_forecast(tiny_run, tmp_path):
    from cha_tf.predict import load_model, predict
    model = load_model(tiny_run)[:2]
    with pytest.raises(DataError, match=r"98 frames at 50 Hz \(1.96 s\) up to the last frame used; "
                                        r"the model observes 2 s: 50 frames at 25 Hz, at least 99"):
        predict(model, np.zeros((98, 99)), input_fps=50)
    with pytest.raises(DataError, match=r"holds cmu frames \(117 values\); the model forecasts h36m"):
        predict(model, np.zeros((60, 117)))
    with pytest.raises(DataError, match="frame 3 holds NaN"):
        predict(model, np.where(np.arange(60)[:, None] == 3, np.nan, np.zeros((60, 99))))
    with pytest.raises(DataError, match="last frame 70 is outside the clip's frames 0..59"):
        predict(model, np.zeros((60, 99)), last_frame=70)


def test_predict_command_writes_bvh_npz_and_gif(tiny_run, tmp_path):
    _, path, start, _, _ = _scored_window(tiny_run)
    out = run_script(["-m", "cha_tf.predict", f"--model_dir={tiny_run}", f"--input={path}",
                      f"--output={tmp_path / 'forecast.bvh'}", f"--gif={tmp_path / 'f.gif'}",
                      f"--last_frame={2 * (start + 49)}"]).stdout
    assert "50 observed + 25 forecast h36m frames at 25 Hz" in out
    written = bvh.read_bvh(str(tmp_path / "forecast.bvh"))
    assert written.fps == 25 and written.frames.shape == (75, 99)
    assert os.path.getsize(tmp_path / "f.gif") > 10_000
    from cha_tf.predict import predict
    expected = predict(tiny_run, path, last_frame=2 * (start + 49))
    assert np.abs(written.frames - expected.frames).max() < 1e-4
    # Faults: one line, exit 2, nothing written.
    short = tmp_path / "short.txt"
    np.savetxt(short, np.zeros((40, 99)), delimiter=",")
    for args, message in (
            ([f"--input={short}", f"--output={tmp_path / 'x.bvh'}"], "40 frames at 50 Hz (0.80 s)"),
            ([f"--input={path}", f"--output={tmp_path / 'x.mov'}"], "unknown format '.mov'"),
            ([f"--input={path}"], "give --output, --gif or --png")):
        proc = run_script(["-m", "cha_tf.predict", f"--model_dir={tiny_run}"] + args, check=False)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr
    assert not os.path.exists(tmp_path / "x.bvh") and not os.path.exists(tmp_path / "x.mov")


@pytest.mark.realdata
def test_pretrained_h36m_predict_equals_eval_on_a_test_recording(h36m_zip):
    """The forecast of pretrained/h36m for a srnn8 window, from the raw S5 file."""
    import data_utils
    from cha_tf.predict import load_model, predict
    from cha_tf.predictors import keras_predictor
    model, stats, dataset = load_model(os.path.join(ROOT, "pretrained", "h36m"))
    data = data_utils.load_dataset("h36m", h36m_zip, actions="walking", stats=stats,
                                   load_train=False)
    _, preds = data_utils.evaluate(keras_predictor(model), data, return_predictions=True)
    tw = data.test["walking"]
    member = f"{h36m_zip}:{h36m.TOP}/{h36m.relpath(5, 'walking', tw.subactions[0])}"
    result = predict((model, stats), member, last_frame=2 * (tw.starts[0] + 49))
    assert np.abs(result.forecast - preds["walking"][0]).max() < 1e-4
