"""data_utils.ood: the out-of-range report of the test windows, and eval.py's use of it."""

import copy
import json

import numpy as np

from conftest import run_script
from data_utils import evaluate, ood, zero_velocity_predictor


def test_a_window_beyond_six_training_sd_is_flagged_and_left_out(synthetic_dataset):
    ds = copy.deepcopy(synthetic_dataset)
    tw = ds.test["walking"]
    assert ood.ood_report(ds)["actions"]["walking"]["flagged"] == []  # the generated data
    tw.observed[2, 10, 7] = 9.5  # window 2, observed frame 10, the 8th used dim: 9.5 sd
    tw.future_raw[5, 3, ds.stats.used_dims[4]] = (ds.stats.mean[ds.stats.used_dims[4]]
                                                  - 7.0 * ds.stats.std[ds.stats.used_dims[4]])
    report = ood.ood_report(ds)
    walking = report["actions"]["walking"]
    assert walking["flagged"] == [2, 5] and "6 training standard deviations" in report["rule"]
    assert walking["max_sd"][2] == 9.5 and walking["max_sd_observed"][2] == 9.5
    assert walking["max_sd_dim"][2] == int(ds.stats.used_dims[7])
    assert abs(walking["max_sd_future"][5] - 7.0) < 1e-3
    assert walking["frames_outside"][2] == round(1 / 75, 4)
    result = evaluate(zero_velocity_predictor, ds, per_window=True, with_mpjpe=False)
    errors = np.asarray(result["actions"]["walking"]["window_errors"])
    assert errors.shape == (len(tw.starts), 8)
    np.testing.assert_allclose(errors.mean(0), result["actions"]["walking"]["mean"])
    without = ood.average_without_flagged(result, report)
    keep = [i for i in range(len(errors)) if i not in (2, 5)]
    np.testing.assert_allclose(without["actions"]["walking"]["mean"], errors[keep].mean(0))
    assert without["windows_left_out"] == 2 and without["actions"]["walking"]["num_windows"] == 6
    others = [result["actions"][a]["mean"] for a in result["actions"] if a != "walking"]
    np.testing.assert_allclose(without["mean"], np.mean(others + [errors[keep].mean(0)], 0))
    result.update(out_of_distribution=report, average_without_flagged=without)
    text = ood.render_markdown(result)
    assert "| walking | 8 | 2, 5 | window 2: 9.5 / " in text and "(2 left out)" in text


def test_eval_reports_the_out_of_range_windows(tmp_path):
    out = run_script(["eval.py", "--dataset=synthetic", "--baseline=zero_velocity",
                      f"--output_json={tmp_path / 'r.json'}", f"--output_md={tmp_path / 'r.md'}"]).stdout
    assert "out-of-range windows (a window is out of range when" in out
    result = json.load(open(tmp_path / "r.json"))
    assert set(result["out_of_distribution"]["actions"]) == set(result["actions"])
    assert len(result["actions"]["walking"]["window_errors"]) == 8
    assert result["average_without_flagged"]["windows_left_out"] == sum(
        len(e["flagged"]) for e in result["out_of_distribution"]["actions"].values())
    assert "## Out-of-range test windows" in open(tmp_path / "r.md").read()


def test_score_gives_zero_velocity_without_the_same_windows(synthetic_dataset):
    """Beside a model's average without the flagged windows, its report gives the
    zero-velocity baseline's on the same windows (the README's paired rows)."""
    from cha_tf import scoring
    ds = copy.deepcopy(synthetic_dataset)
    ds.test["walking"].observed[3, 0, 0] = -8.0  # window 3 of walking: 8 sd
    shifted = lambda x: zero_velocity_predictor(x) + 0.01  # noqa: E731 (not the baseline itself)
    source = scoring.ScoringSource(predictor=shifted, name="shifted", stats=ds.stats)
    result, _, baselines = scoring.score(source, ds)
    baseline = result["baselines"]["zero_velocity"]
    assert result["average_without_flagged"]["windows_left_out"] == 1
    assert baseline["average_without_flagged"]["windows_left_out"] == 1
    plain = evaluate(zero_velocity_predictor, ds, per_window=True)
    errors = np.asarray(plain["actions"]["walking"]["window_errors"])
    np.testing.assert_allclose(baseline["average_without_flagged"]["actions"]["walking"]["mean"],
                               np.delete(errors, 3, axis=0).mean(0))
    assert baseline["average_without_flagged"]["mean"] != result["average_without_flagged"]["mean"]
    assert "window_errors" not in baseline["actions"]["walking"]
    assert "window_errors" not in baselines["zero-velocity"]["actions"]["walking"]
    text = ood.render_markdown(result)
    assert "Zero-velocity on the same windows: 80 ms " in text
    assert "zero-velocity without them: 80ms " in ood.render_terminal(result)
