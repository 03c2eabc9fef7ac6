"""Published numbers of the paper and the comparison tables of ``eval.py``."""

import json
import math
import os

from data_utils.datasets import dataset_family, parse_actions

__all__ = ["load_published", "published_rows", "published_average", "comparison_tables",
           "paper_gaps", "render_markdown", "render_terminal"]

_PUBLISHED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "published_results.json")


def load_published():
    """The paper's Tables 2 to 7 (``data_utils/published_results.json``)."""
    with open(_PUBLISHED) as f:
        return json.load(f)


def published_rows(dataset, action, horizons_ms):
    """{model: ([value or None per horizon], [tables])} for one action."""
    pub = load_published()
    family = dataset_family(dataset)
    out = {}
    if dataset == "synthetic":
        return out
    for model in pub["models"]:
        values = [None] * len(horizons_ms)
        tables = []
        for row in pub["rows"]:
            if row["dataset"] != family or row["model"] != model or row["action"] != action:
                continue
            for ms, v in zip(row["ms"], row["values"]):
                if ms in horizons_ms and v is not None:
                    values[horizons_ms.index(ms)] = v
            tables.append(row["table"])
        if tables:
            out[model] = (values, sorted(set(tables)))
    return out


def published_average(dataset, actions, horizons_ms):
    """{model: ([value or None per horizon], [tables])}: the mean of the paper's
    per-action rows over ``actions``, for comparing an average over fewer actions
    than the paper's (archives that lack some test files) with the paper on the
    same actions. A horizon is None unless the paper has it for every one of
    ``actions``. The paper's cells are rounded to 0.01, so each mean carries up
    to 0.005 of rounding."""
    rows = {action: published_rows(dataset, action, horizons_ms) for action in actions}
    out = {}
    for model in load_published()["models"]:
        if not actions or any(model not in rows[a] for a in actions):
            continue
        values = []
        for j in range(len(horizons_ms)):
            cells = [rows[a][model][0][j] for a in actions]
            values.append(None if None in cells else sum(cells) / len(cells))
        if any(v is not None for v in values):
            out[model] = (values, sorted({t for a in actions for t in rows[a][model][1]}))
    return out


def comparison_tables(result, baselines=None):
    """Rows per action (and the average) for the model, baselines and the paper.

    Returns ``[(title, horizons, rows, notes)]`` with rows ``(label, values, stderrs)``.
    """
    horizons = result["horizons_ms"]
    tables = []
    names = list(result["actions"]) + (["average"] if result["average"] else [])
    # The paper scored the test subject / files; a held-out training split is not comparable.
    paper = not _is_validation(result)
    for action in names:
        entry = result["actions"].get(action) or result["average"]
        rows = [(result["model"], entry["mean"], entry.get("stderr"))]
        for bname, b in (baselines or {}).items():
            be = b["actions"].get(action) if action != "average" else b["average"]
            if be:
                rows.append((bname, be["mean"], be.get("stderr")))
        notes = []
        published = published_rows(result["dataset"], action, horizons) if paper else {}
        for model, (values, srcs) in published.items():
            rows.append((f"{model} (paper, {', '.join(srcs)})", values, None))
        if entry.get("mpjpe_mm"):
            notes.append("MPJPE (mm), " + result["model"] + ": " + ", ".join(
                f"{ms}ms {v:.1f}" for ms, v in zip(horizons, entry["mpjpe_mm"])))
        if action == "average":
            scored = result["average"].get("actions", [])
            notes.append(f"average over the {len(scored)} scored actions ({', '.join(scored)})"
                         + ("; the paper's averages cover all actions of the dataset" if paper
                            else ""))
            fewer = paper and set(scored) < set(parse_actions("all",
                                                             dataset_family(result["dataset"])))
            same_actions = published_average(result["dataset"], scored, horizons) if fewer else {}
            for model, (values, srcs) in same_actions.items():
                rows.append((f"{model} (paper, mean of its {', '.join(srcs)} rows of the "
                             f"{len(scored)} scored actions)", values, None))
            if same_actions:
                notes.append("'mean of its rows of the scored actions': the paper's per-action "
                             "values averaged over the same actions as this average (each "
                             "paper cell is rounded to 0.01); n/a where the paper lacks an "
                             "action at that horizon")
        tables.append((action, horizons, rows, notes))
    return tables


def paper_gaps(result, model="CHA"):
    """Every cell of ``result``'s scored actions against the paper's ``model`` rows.

    A cell (action, horizon where the paper has a value) is met when the
    result's error rounded to 0.01, the paper's precision, is at or below the
    paper's. For each miss, ``gap`` is the difference and ``gap_se`` that
    difference in standard errors of the result's mean over windows (None
    without a standard error): a scale for the gap, not a test. The paper scored
    the same windows and did not publish its per-window errors, so the paired
    comparison a test needs cannot be made; an unpaired one likely overstates its
    uncertainty (zero-velocity misses some of the paper's H3.6M cells by only
    about one standard error).

    Returns ``{"model", "cells", "met", "missed": [{"action", "ms", "value",
    "paper", "gap", "gap_se"}]}`` (``cells`` 0 where the paper has no such rows,
    e.g. on synthetic data).
    """
    horizons = result["horizons_ms"]
    cells, met, missed = 0, 0, []
    if _is_validation(result):  # the paper's rows are test-set errors
        return {"model": model, "cells": 0, "met": 0, "missed": []}
    for action, entry in result["actions"].items():
        row = published_rows(result["dataset"], action, horizons).get(model)
        if row is None:
            continue
        stderr = entry.get("stderr") or [None] * len(horizons)
        for ms, value, paper, se in zip(horizons, entry["mean"], row[0], stderr):
            if paper is None or value is None or math.isnan(value):
                continue
            cells += 1
            if round(value, 2) <= paper:
                met += 1
                continue
            missed.append({"action": action, "ms": ms, "value": value, "paper": paper,
                           "gap": value - paper,
                           "gap_se": (value - paper) / se if se else None})
    return {"model": model, "cells": cells, "met": met, "missed": missed}


def _gap_summary(gaps, protocol):
    """One sentence on ``paper_gaps``: how many cells are met, how far the misses are."""
    text = (f"{gaps['met']} of {gaps['cells']} cells of the paper's {gaps['model']} rows met "
            "(error rounded to 0.01 at or below the paper's)")
    if protocol != "srnn8":
        shown = "every-window ('all')" if protocol == "all" else protocol
        text += (f" (the paper's numbers come from the 8-window protocol, this result from "
                 f"the {shown} one)")
    ses = [m["gap_se"] for m in gaps["missed"] if m["gap_se"] is not None]
    if ses:
        text += (f"; the {len(gaps['missed'])} misses lie {min(ses):.2f} to {max(ses):.2f} "
                 "standard errors (of this model's mean over the windows) above the paper")
    return text


def _is_validation(result):
    return result.get("split", "test") != "test"


def _split_label(result):
    """', validation split (S11 held out of training)' for a held-out split's result."""
    if not _is_validation(result):
        return ""
    return f", {result['split']} split ({result.get('holdout')} held out of training)"


def _best(rows, j):
    vals = [r[1][j] for r in rows if r[1][j] is not None and not math.isnan(r[1][j])]
    return min(vals) if vals else None


def _cell(v, se, best, bold):
    if v is None:
        return "n/a"
    s = f"{v:.3f}" if se is None else f"{v:.3f} ± {se:.3f}"
    if best is not None and round(v, 2) == round(best, 2):
        s = f"**{s}**" if bold else f"{s} *"
    return s


def render_markdown(result, baselines=None, title=None):
    """The comparison as markdown; the best (lowest, to 2 decimals) per column in bold."""
    lines = [f"# {title or result['model']}: {result['dataset']}, protocol {result['protocol']}"
             f"{_split_label(result)}",
             "", "Euler-angle error (mean ± standard error over windows); lowest per column "
             "in **bold**; n/a: the paper has no value.", ""]
    if _is_validation(result):
        lines += ["Scored on the windows of a split held out of training, not on the test "
                  "set: the paper's rows (test-set errors) are left out.", ""]
    for action, horizons, rows, notes in comparison_tables(result, baselines):
        lines += [f"## {action}", "", "| model | " + " | ".join(f"{ms} ms" for ms in horizons) + " |",
                  "|---" * (len(horizons) + 1) + "|"]
        for label, values, ses in rows:
            cells = [_cell(v, None if ses is None else ses[j], _best(rows, j), True)
                     for j, v in enumerate(values)]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines += [""] + [f"{n}" for n in notes] + ([""] if notes else [])
    gaps = paper_gaps(result)
    if gaps["cells"]:
        summary = _gap_summary(gaps, result.get("protocol"))
        lines += [f"## against the paper's {gaps['model']} rows", "", summary + ".", ""]
        if gaps["missed"]:
            lines += ["The gap in standard errors is a scale, not a test: the paper scored the "
                      "same windows but did not publish its per-window errors.", "",
                      "| action | horizon | this model | paper | gap | gap / standard error |",
                      "|---|---|---|---|---|---|"]
            lines += [f"| {m['action']} | {m['ms']} ms | {m['value']:.3f} | {m['paper']:.2f} | "
                      f"{m['gap']:+.3f} | "
                      + ("n/a" if m["gap_se"] is None else f"{m['gap_se']:.2f}") + " |"
                      for m in gaps["missed"]]
            lines.append("")
    if result.get("skipped"):
        lines += ["## not scored", ""] + [f"- {a}: {why}" for a, why in result["skipped"].items()] + [""]
    if result.get("missing_files"):
        lines += [f"Missing files ({len(result['missing_files'])}): "
                  + ", ".join(result["missing_files"]), ""]
    return "\n".join(lines)


def render_terminal(result, baselines=None):
    """Plain-text tables for the terminal; the best per column is starred."""
    out = []
    if _is_validation(result):
        out.append(f"{result['dataset']}, protocol {result['protocol']}{_split_label(result)}: "
                   "not the test set, so without the paper's rows")
    for action, horizons, rows, notes in comparison_tables(result, baselines):
        width = max(len(r[0]) for r in rows) + 2
        out.append(f"\n{action}")
        out.append(" " * width + "".join(f"{ms:>8}" for ms in horizons))
        for label, values, _ in rows:
            cells = []
            for j, v in enumerate(values):
                best = _best(rows, j)
                mark = "*" if v is not None and best is not None and round(v, 2) == round(best, 2) else " "
                cells.append(f"{'n/a':>7} " if v is None else f"{v:7.3f}{mark}")
            out.append(f"{label:<{width}}" + "".join(cells))
        out += [f"  {n}" for n in notes]
    gaps = paper_gaps(result)
    if gaps["cells"]:
        out.append(f"\nagainst the paper: {_gap_summary(gaps, result.get('protocol'))}")
    if result.get("skipped"):
        out.append("\nnot scored: " + "; ".join(f"{a} ({why})" for a, why in result["skipped"].items()))
    return "\n".join(out)
