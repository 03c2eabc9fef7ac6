"""How far each test window falls outside the training data (out-of-distribution report).

For every window of a scored dataset, the largest standardised excursion of its
frames: ``|x - mean| / std`` over the used dims, with the training statistics
the model normalises with, for the 50 observed and the 25 future frames, the
dim where it peaks, and the fraction of the 75 frames with any used dim beyond
the threshold. The flag rule was fixed on 2026-12-21, before any model was
scored with it: a window is **out of range** when any used dim of any of its 75
frames lies beyond ``THRESHOLD_SD`` = 6 training standard deviations of the
training mean. A data property only: the same windows are flagged for every
model (and the zero-velocity baseline) of a dataset and statistics.

``average_without_flagged`` recomputes a result's means without the flagged
windows, from the per-window errors ``evaluate(..., per_window=True)`` keeps.
"""

import numpy as np

__all__ = ["THRESHOLD_SD", "RULE", "ood_report", "average_without_flagged", "render_markdown",
           "render_terminal"]

THRESHOLD_SD = 6.0


def _rule(threshold):
    return (f"a window is out of range when any used dim of any of its 75 frames lies beyond "
            f"{threshold:g} training standard deviations of the training mean")


RULE = _rule(THRESHOLD_SD)


def _excursions(tw, stats, threshold):
    future = stats.normalize(tw.future_raw).astype(np.float64)
    observed = np.asarray(tw.observed, np.float64)
    frames = np.abs(np.concatenate([observed, future], axis=1))  # [n, 75, d]
    peak_dim = frames.max(axis=1).argmax(axis=-1)  # [n]
    return {
        "starts": [int(s) for s in tw.starts],
        "max_sd": frames.max(axis=(1, 2)).round(3).tolist(),
        "max_sd_observed": np.abs(observed).max(axis=(1, 2)).round(3).tolist(),
        "max_sd_future": np.abs(future).max(axis=(1, 2)).round(3).tolist(),
        "max_sd_dim": [int(stats.used_dims[d]) for d in peak_dim],
        "frames_outside": (frames > threshold).any(axis=-1).mean(axis=-1).round(4).tolist(),
    }


def ood_report(dataset, threshold=THRESHOLD_SD):
    """``{"rule", "threshold_sd", "actions": {action: per-window lists and "flagged"}}``
    for every scored action of ``dataset``."""
    actions = {}
    for action, tw in dataset.test.items():
        entry = _excursions(tw, dataset.stats, threshold)
        entry["flagged"] = [i for i, m in enumerate(entry["max_sd"]) if m > threshold]
        actions[action] = entry
    return {"rule": _rule(threshold), "threshold_sd": threshold, "actions": actions}


def average_without_flagged(result, report):
    """Per-action means and their average over the actions without the flagged
    windows (an action with every window flagged is left out); needs the
    per-window errors of ``evaluate(..., per_window=True)``."""
    per_action, left_out = {}, 0
    for action, entry in result["actions"].items():
        errors = np.asarray(entry["window_errors"], np.float64)
        flagged = set(report["actions"].get(action, {}).get("flagged", []))
        keep = [i for i in range(len(errors)) if i not in flagged]
        left_out += len(errors) - len(keep)
        if keep:
            per_action[action] = {"mean": errors[keep].mean(0).tolist(), "num_windows": len(keep)}
    mean = np.mean([v["mean"] for v in per_action.values()], 0).tolist() if per_action else []
    return {"mean": mean, "actions": per_action, "windows_left_out": left_out,
            "rule": report["rule"]}


def render_markdown(result):
    """The report's markdown section (empty without one)."""
    report, without = result.get("out_of_distribution"), result.get("average_without_flagged")
    if not report:
        return ""
    horizons = result["horizons_ms"]
    lines = ["", "## Out-of-range test windows", "", f"Rule: {report['rule']}.", "",
             "| action | windows | out of range | largest excursion (sd: observed / future, raw dim) "
             "| " + " | ".join(f"{h} ms" for h in horizons) + " |",
             "|---|---|---|---|" + "---|" * len(horizons)]
    for action, entry in report["actions"].items():
        peak = int(np.argmax(entry["max_sd"]))
        flagged = ", ".join(str(i) for i in entry["flagged"]) or "none"
        means = without["actions"].get(action, {}).get("mean") if without else None
        cells = [f"{v:.3f}" for v in means] if means else ["n/a"] * len(horizons)
        lines.append(f"| {action} | {len(entry['max_sd'])} | {flagged} | window {peak}: "
                     f"{entry['max_sd_observed'][peak]:.1f} / {entry['max_sd_future'][peak]:.1f}, "
                     f"dim {entry['max_sd_dim'][peak]} | " + " | ".join(cells) + " |")
    if without and without["mean"]:
        lines += ["", f"Average over the actions without the out-of-range windows "
                  f"({without['windows_left_out']} left out): "
                  + _by_horizon(horizons, without["mean"], " ms")
                  + ". The per-action errors in the table are those of the windows kept."]
        baseline = _baseline_without(result)
        if baseline:
            lines += ["", "Zero-velocity on the same windows: "
                      + _by_horizon(horizons, baseline["mean"], " ms") + "."]
    return "\n".join(lines) + "\n"


def _by_horizon(horizons, values, unit="ms"):
    """``80ms 0.310, 160ms 0.489, ...``: one value per horizon."""
    return ", ".join(f"{h}{unit} {v:.3f}" for h, v in zip(horizons, values))


def _baseline_without(result):
    """The zero-velocity baseline's average without the flagged windows, where the
    result carries one (``cha_tf.scoring.score`` adds it beside a model's)."""
    without = result.get("baselines", {}).get("zero_velocity", {}).get("average_without_flagged")
    return without if without and without["mean"] else None


def render_terminal(result):
    """The flagged windows per action and, with any, the average without them
    (the lines ``eval.py`` prints after its tables)."""
    flagged = {a: e["flagged"] for a, e in result["out_of_distribution"]["actions"].items()
               if e["flagged"]}
    without = result["average_without_flagged"]

    def listed(windows, total):
        shown = ", ".join(map(str, windows[:8])) + (", ..." if len(windows) > 8 else "")
        return f"{len(windows)} of {total} ({shown})"

    lines = [f"out-of-range windows ({result['out_of_distribution']['rule']}): "
             + ("; ".join(f"{a} {listed(w, result['actions'][a]['num_windows'])}"
                          for a, w in flagged.items()) or "none")]
    if flagged and without["mean"]:
        lines.append(f"  average without them ({without['windows_left_out']} left out): "
                     + _by_horizon(result["horizons_ms"], without["mean"]))
        baseline = _baseline_without(result)
        if baseline:
            lines.append("  zero-velocity without them: "
                         + _by_horizon(result["horizons_ms"], baseline["mean"]))
    return "\n".join(lines)
