import json
import os

import numpy as np
import pytest

import data_utils
from conftest import run_script
from data_utils.report import (comparison_tables, load_published, paper_gaps, published_average,
                               published_rows, render_markdown, render_terminal)


def test_baseline_json_and_markdown_format(tmp_path):
    j, md = str(tmp_path / "zv.json"), str(tmp_path / "zv.md")
    out = run_script(["eval.py", "--dataset=synthetic", "--baseline=zero_velocity",
                      f"--output_json={j}", f"--output_md={md}", "--protocol=256"]).stdout
    assert "average" in out
    r = json.load(open(j))
    assert r["dataset"] == "synthetic" and r["protocol"] == "256" and r["model"] == "zero-velocity"
    assert r["horizons_ms"] == [80, 160, 320, 400, 560, 720, 840, 1000]
    for entry in r["actions"].values():
        assert len(entry["mean"]) == len(entry["stderr"]) == len(entry["mpjpe_mm"]) == 8
        assert entry["num_windows"] == 256
    assert len(r["average"]["mean"]) == 8 and r["skipped"] == {}
    text = open(md).read()
    assert "## walking" in text and "±" in text and "**" in text


def test_model_eval_reproduces_training_hook(tiny_run, tmp_path):
    j = str(tmp_path / "m.json")
    run_script(["eval.py", f"--model_dir={tiny_run}", f"--output_json={j}"])
    r = json.load(open(j))
    hook = [json.loads(l) for l in open(os.path.join(tiny_run, "eval_history.jsonl"))][-1]
    assert hook["step"] == 12
    for action in hook["actions"]:
        np.testing.assert_allclose(r["actions"][action]["mean"], hook["actions"][action]["mean"],
                                   rtol=1e-6, atol=1e-7)
    assert "zero_velocity" in r["baselines"]
    # An older checkpoint is selectable; a missing one is a clear error.
    run_script(["eval.py", f"--model_dir={tiny_run}", "--checkpoint=6"])
    proc = run_script(["eval.py", f"--model_dir={tiny_run}", "--checkpoint=7"], check=False)
    assert proc.returncode != 0 and "available steps: [6, 12]" in proc.stderr


def test_saved_model_eval_and_plots(tiny_run, tmp_path):
    base = str(tmp_path / "export")
    run_script(["-m", "cha_tf.export", f"--model_dir={tiny_run}", f"--export_dir={base}"])
    a, b = str(tmp_path / "a.json"), str(tmp_path / "b.json")
    plots = str(tmp_path / "plots")
    run_script(["eval.py", f"--model_dir={tiny_run}", f"--output_json={a}"])
    run_script(["eval.py", f"--saved_model={base}/1", f"--output_json={b}",
                f"--plot_dir={plots}", "--plot_actions=walking", "--plot_windows=0,1"])
    ra, rb = json.load(open(a)), json.load(open(b))
    np.testing.assert_allclose(ra["average"]["mean"], rb["average"]["mean"], atol=1e-4)
    names = sorted(os.listdir(plots))
    assert "synthetic_walking_w0.png" in names and "synthetic_walking_w1.gif" in names
    assert "synthetic_error_vs_horizon_srnn8.png" in names


def test_wrong_dataset_for_model_is_refused(tiny_run, tmp_path):
    proc = run_script(["eval.py", f"--model_dir={tiny_run}", "--dataset=cmu",
                       f"--data_dir={tmp_path}"], check=False)
    assert proc.returncode != 0 and "trained on synthetic" in proc.stderr


def test_zero_decoder_scores_exactly_zero_velocity(synthetic_dataset):
    from cha_tf.model import CHA
    from cha_tf.predictors import keras_predictor
    model = CHA(filters=(4, 8, 8), feature_units=8, decoder_units=8,
                used_dims=synthetic_dataset.stats.used_dims.tolist())
    model.build((None, 50, model.num_dims))
    for w in model.decoder_output.weights:
        w.assign(np.zeros(w.shape, "float32"))
    a = data_utils.evaluate(keras_predictor(model), synthetic_dataset)
    b = data_utils.evaluate(data_utils.zero_velocity_predictor, synthetic_dataset)
    for action in b["actions"]:
        assert a["actions"][action]["mean"] == b["actions"][action]["mean"]
        assert a["actions"][action]["mpjpe_mm"] == b["actions"][action]["mpjpe_mm"]


def test_evaluate_with_validation_adds_the_held_out_split(synthetic_dataset):
    """Training's periodic evaluation: the test result, plus the held-out split's
    result under "validation" only when the dataset has one."""
    predictor = data_utils.zero_velocity_predictor
    plain = data_utils.evaluate_with_validation(predictor, synthetic_dataset)
    assert "validation" not in plain and "mpjpe_mm" not in plain["average"]
    assert plain["average"]["mean"] == data_utils.evaluate(
        predictor, synthetic_dataset, with_mpjpe=False)["average"]["mean"]
    held = data_utils.load_dataset("synthetic", validation="S11", validation_protocol="256")
    both = data_utils.evaluate_with_validation(predictor, held, model_name="zv")
    assert both["validation"]["split"] == "validation" and both["validation"]["holdout"] == "S11"
    assert both["validation"]["protocol"] == "256" and both["protocol"] == "srnn8"
    assert both["validation"] == data_utils.evaluate(predictor, held.validation_split(),
                                                     model_name="zv", with_mpjpe=False)
    assert both["average"]["mean"] != both["validation"]["average"]["mean"]


def test_euler_error_by_hand():
    true = np.zeros((1, 2, 9))
    pred = np.zeros((1, 2, 9))
    true[0, :, 6] = [0.1, 0.3]  # joint 1's first expmap component varies
    pred[0, :, 6] = [0.1, 0.1]
    pred[0, :, 0:6] = 5.0  # global dims never count
    err = data_utils.euler_error(pred, true)
    # A rotation about x by a: Euler (a, 0, 0) with the metric's convention.
    np.testing.assert_allclose(err, [[0.0, 0.2]], atol=1e-7)


def test_published_numbers_spot_checks():
    pub = load_published()

    def cell(dataset, model, action, ms, table):
        for row in pub["rows"]:
            if (row["dataset"], row["model"], row["action"], row["table"]) == (dataset, model, action, table):
                return row["values"][row["ms"].index(ms)]
        raise KeyError((dataset, model, action, table))

    assert cell("h36m", "ERD", "smoking", 320, "Table 2") == 3.73
    assert cell("h36m", "DAELSTM", "walking", 400, "Table 2") is None
    assert cell("h36m", "CHA", "discussion", 400, "Table 2") == 0.91
    assert cell("h36m", "CNNHD", "posing", 160, "Table 3") == 0.60
    assert cell("h36m", "CHA", "average", 400, "Table 3") == 1.11
    assert cell("h36m", "RRNN", "walkingtogether", 80, "Table 3") == 0.29
    assert cell("h36m", "CHA", "purchases", 1000, "Table 4") == 2.33
    assert cell("h36m", "CNNHD", "waiting", 840, "Table 4") == 2.24
    assert cell("cmu", "CHA", "jumping", 400, "Table 5") == 1.66
    assert cell("cmu", "RRNN", "washwindow", 320, "Table 5") == 0.72
    assert cell("cmu", "CHA", "basketball", 1000, "Table 6") == 1.54
    assert cell("cmu", "CHA", "soccer", 560, "Table 6") is None  # garbled in the text copy
    assert cell("cmu", "CNNHD", "walking", 720, "Table 6") == 0.65
    assert cell("cmu", "CHA", "average", 1000, "Table 7") == 1.41
    assert cell("cmu", "CNNHD", "average", 80, "Table 7") == 0.32
    rows = published_rows("h36m", "walking", [80, 160, 320, 400, 560, 720, 840, 1000])
    assert rows["CHA"][0] == [0.27, 0.45, 0.65, 0.74, 0.84, None, 0.91, 0.92]


def test_paper_average_over_the_scored_actions():
    """An average over fewer actions than the paper's is set beside the paper's own
    rows averaged over the same actions (by hand: Tables 2 and 4)."""
    horizons = [80, 160, 320, 400, 560, 720, 840, 1000]
    got = published_average("h36m", ["walking", "eating"], horizons)
    np.testing.assert_allclose([v for v in got["CHA"][0] if v is not None],
                               [0.235, 0.395, 0.59, 0.70, 0.83, 0.965, 1.065])
    assert got["CHA"][0][5] is None and got["CHA"][1] == ["Table 2", "Table 4"]
    # ERD has no 400 ms cell for walking: the mean is n/a there, not a one-action mean.
    assert got["ERD"][0][:3] == pytest.approx([1.48, 1.745, 2.06])
    assert got["ERD"][0][3:] == [None] * 5
    # CMU's Table 6 row of walking is unreadable: no mean past 400 ms.
    cmu = published_average("cmu", ["basketball", "walking"], horizons)["CHA"][0]
    assert cmu[:4] == pytest.approx([0.35, 0.52, 0.71, 0.785]) and cmu[4:] == [None] * 4

    def result(actions):
        entry = {"mean": [0.5] * 8, "stderr": [0.01] * 8}
        return {"dataset": "h36m", "model": "m", "horizons_ms": horizons,
                "actions": {a: entry for a in actions},
                "average": dict(entry, actions=list(actions))}

    def labels(actions):
        average = [t for t in comparison_tables(result(actions)) if t[0] == "average"][0]
        return [row[0] for row in average[2]]

    subset = labels(["walking", "eating"])
    assert "CHA (paper, mean of its Table 2, Table 4 rows of the 2 scored actions)" in subset
    all_actions = sorted({r["action"] for r in load_published()["rows"]
                          if r["dataset"] == "h36m" and r["action"] != "average"})
    assert len(all_actions) == 15
    assert not any("scored actions" in label for label in labels(all_actions))


def test_paper_gaps_count_the_cells_met_and_scale_the_misses():
    """#9: each cell of the paper's CHA rows is met when the error rounded to 0.01
    is at or below it; a miss carries its gap and the gap in standard errors."""
    horizons = [80, 160, 320, 400, 560, 720, 840, 1000]
    paper = published_rows("h36m", "walking", horizons)["CHA"][0]
    assert paper == [0.27, 0.45, 0.65, 0.74, 0.84, None, 0.91, 0.92]
    walking = {"mean": [0.274, 0.456, 0.60, 0.74, 0.84, 5.0, 0.91, 0.95],
               "stderr": [0.02, 0.03, 0.04, 0.04, 0.05, 0.06, 0.06, 0.06]}
    eating = {"mean": [0.21] + [0.1] * 7}  # no standard errors
    result = {"dataset": "h36m", "model": "m", "protocol": "srnn8", "horizons_ms": horizons,
              "actions": {"walking": walking, "eating": eating}, "average": {}}
    gaps = paper_gaps(result)
    # walking: 7 cells (no paper value at 720 ms, so its 5.0 is not a miss); eating: 7.
    assert gaps["cells"] == 14 and gaps["met"] == 11
    missed = {(m["action"], m["ms"]): m for m in gaps["missed"]}
    assert sorted(missed) == [("eating", 80), ("walking", 160), ("walking", 1000)]
    assert missed[("walking", 1000)]["gap"] == pytest.approx(0.03)
    assert missed[("walking", 1000)]["gap_se"] == pytest.approx(0.5)
    assert missed[("walking", 160)]["gap_se"] == pytest.approx(0.2)
    assert missed[("eating", 80)]["gap_se"] is None
    md = render_markdown(result)
    assert "## against the paper's CHA rows" in md and "11 of 14 cells" in md
    assert "| walking | 1000 ms | 0.950 | 0.92 | +0.030 | 0.50 |" in md
    assert "| eating | 80 ms | 0.210 | 0.20 | +0.010 | n/a |" in md
    assert "0.20 to 0.50 standard errors" in render_terminal(result)
    assert "8-window protocol" not in md
    assert "from the 256 one" in render_markdown(dict(result, protocol="256"))
    # A held-out training split is not the paper's test set: no paper rows at all.
    held_out = dict(result, split="validation", holdout="S11")
    assert paper_gaps(held_out)["cells"] == 0
    md = render_markdown(held_out)
    assert "(paper" not in md and "against the paper" not in md
    assert "validation split (S11 held out of training)" in md
    assert "(paper" not in render_terminal(held_out)
    assert "(paper" in render_markdown(result)
    # No paper rows (synthetic data): no section.
    synthetic = dict(result, dataset="synthetic")
    assert paper_gaps(synthetic)["cells"] == 0
    assert "against the paper" not in render_markdown(synthetic)


@pytest.mark.realdata
def test_zero_velocity_walking_matches_martinez(h36m_zip, tmp_path):
    j = str(tmp_path / "zv.json")
    run_script(["eval.py", "--dataset=h36m", f"--data_dir={h36m_zip}", "--baseline=zero_velocity",
                f"--output_json={j}"])
    r = json.load(open(j))
    assert [round(v, 2) for v in r["actions"]["walking"]["mean"][:4]] == [0.39, 0.68, 0.99, 1.15]
    assert len(r["actions"]) == 11
    assert sorted(r["skipped"]) == ["directions", "discussion", "sittingdown", "waiting"]


@pytest.mark.realdata
def test_zero_velocity_cmu(cmu_zip, tmp_path):
    j = str(tmp_path / "zv.json")
    run_script(["eval.py", "--dataset=cmu", f"--data_dir={cmu_zip}", "--baseline=zero_velocity",
                f"--output_json={j}"])
    r = json.load(open(j))
    assert sorted(r["actions"]) == ["basketball", "jumping", "running", "soccer", "walking", "washwindow"]
    assert sorted(r["skipped"]) == ["basketball_signal", "directing_traffic"]
    assert all(0.1 < e["mean"][0] < 1.0 for e in r["actions"].values())


def test_training_curves_from_a_runs_own_logs(tiny_run, tmp_path, monkeypatch):
    from data_utils.plots import plot_training_curves
    metrics = [json.loads(l) for l in open(os.path.join(tiny_run, "metrics.jsonl"))]
    history = [json.loads(l) for l in open(os.path.join(tiny_run, "eval_history.jsonl"))]
    assert metrics and history
    path = str(tmp_path / "curves.png")
    zv = [1.0] * len(history[0]["horizons_ms"])
    plot_training_curves(path, {"tiny": (metrics, history)}, zero_velocity=zv, smooth=2)
    import matplotlib.image
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 200 and image.std() > 0.01  # a drawn figure, not a blank canvas
    with pytest.raises(ValueError, match="no 90 ms horizon"):
        plot_training_curves(str(tmp_path / "x.png"), {"tiny": (metrics, history)},
                             horizons_ms=(90,))
    # A single evaluated model (an averaged one) drawn as a point beside the curves.
    horizons = history[0]["horizons_ms"]
    with_point = str(tmp_path / "point.png")
    plot_training_curves(with_point, {"tiny": (metrics, history)}, zero_velocity=zv, smooth=2,
                         points={"mean": (history[-1]["step"], horizons,
                                          [0.5 * e for e in history[-1]["average"]["mean"]])})
    drawn = matplotlib.image.imread(with_point)
    assert drawn.shape != image.shape or (drawn != image).any()
    # A run trained with --validation: its held-out errors are drawn too.
    validated = [dict(h, validation={"holdout": "S11", "average": {
        "mean": [0.7 * e for e in h["average"]["mean"]]}}) for h in history]
    with_validation = str(tmp_path / "validation.png")
    plot_training_curves(with_validation, {"tiny": (metrics, validated)}, zero_velocity=zv,
                         smooth=2)
    drawn = matplotlib.image.imread(with_validation)
    assert drawn.shape != image.shape or (drawn != image).any()
    # Three compared runs: the legend below the figure grows with its entries and
    # the saved image with it, while the panels keep their size.
    from data_utils import plots
    figures = []
    monkeypatch.setattr(plots.plt, "close", figures.append)
    for runs in ({"a": (metrics, validated)},
                 {name: (metrics, validated) for name in ("a", "b", "c")}):
        plot_training_curves(str(tmp_path / f"{len(runs)}.png"), runs, zero_velocity=zv, smooth=2)
    one, three = [f.axes[1].get_position().height * f.get_figheight() for f in figures]
    assert abs(three - one) < 0.02 * one  # the error panel keeps its height (inches)
    heights = [matplotlib.image.imread(str(tmp_path / f"{n}.png")).shape[0] for n in (1, 3)]
    assert heights[1] > heights[0] + 40  # the image grew to hold the longer legend
    with pytest.raises(ValueError, match="point 'mean' has no 80 ms horizon"):
        plot_training_curves(str(tmp_path / "z.png"), {"tiny": (metrics, history)},
                             points={"mean": (1, [160], [0.3])})
    with pytest.raises(ValueError, match="no runs"):
        plot_training_curves(str(tmp_path / "y.png"), {})


@pytest.mark.parametrize("script", ["eval", "predict"])
def test_scripts_hide_tensorflows_start_up_lines_unless_asked(tiny_run, tmp_path, script):
    """TensorFlow's C++ start-up lines (CPU feature notices, absl's pre-init warning,
    the oneDNN notice that TF_CPP_MIN_LOG_LEVEL alone does not hide) are not shown by
    default (``cha_tf.cli``; ``python -m cha_tf.predict`` used to set the variable itself,
    which turned the filter off); a user's TF_CPP_MIN_LOG_LEVEL shows them. oneDNN is
    forced on: it is on by default only on some CPUs."""
    import subprocess
    import sys

    import numpy as np

    from conftest import ROOT
    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    env["TF_ENABLE_ONEDNN_OPTS"] = "1"
    if script == "eval":
        command = [sys.executable, "eval.py", f"--model_dir={tiny_run}", "--actions=walking"]
    else:
        np.savetxt(tmp_path / "clip.txt", np.zeros((120, 99)), delimiter=",")
        command = [sys.executable, "-m", "cha_tf.predict", f"--model_dir={tiny_run}",
                   f"--input={tmp_path / 'clip.txt'}", f"--output={tmp_path / 'f.npz'}"]
    noisy = ("cpu_feature_guard", "oneDNN", "absl::InitializeLog", "I0000 ", "W0000 ")
    quiet = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True,
                           timeout=300)
    assert quiet.returncode == 0, quiet.stderr[-2000:]
    assert not [line for line in quiet.stderr.splitlines() if any(n in line for n in noisy)], \
        quiet.stderr
    shown = subprocess.run(command, cwd=ROOT, env=dict(env, TF_CPP_MIN_LOG_LEVEL="0"),
                           capture_output=True, text=True, timeout=300)
    assert any(n in shown.stderr for n in noisy), shown.stderr[-2000:]


def test_start_up_filter_drops_only_absl_info_and_warning_lines(capfd):
    """What ``import tensorflow`` writes to fd 2 comes back, less absl's I/W lines."""
    from cha_tf.cli import _start_up_lines_filtered
    with _start_up_lines_filtered():
        os.write(2, b"WARNING: All log messages before absl::InitializeLog() is called are "
                    b"written to STDERR\n"
                    b"I0000 00:00:1798139258.499534    4920 port.cc:153] oneDNN custom ...\n"
                    b"W1224 19:23:11.123456  77 cpu_feature_guard.cc:210] rebuild ...\n"
                    b"E0000 00:00:1798139258.5 4920 cuda_dnn.cc:8310] kept: an error\n"
                    b"UserWarning: kept too\n")
    err = capfd.readouterr().err
    assert err == ("E0000 00:00:1798139258.5 4920 cuda_dnn.cc:8310] kept: an error\n"
                   "UserWarning: kept too\n"), err
