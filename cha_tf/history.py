"""A run's periodic evaluations as one table: what to watch on a long run.

  python -m cha_tf.history --model_dir=runs/cmu_val               # validation mean per step
  python -m cha_tf.history --model_dir=runs/cmu_val --horizons    # and at each horizon
  python -m cha_tf.history --model_dir=runs/cmu_val --test        # and the test windows' mean
  python -m cha_tf.history --model_dir=runs/cmu_val --compare=results/cmu/cmu_trial5_paper_20k
                                                                  # beside another run's curve

Reads the run's ``eval_history.jsonl`` (and which ``checkpoints/evaluated/``
weights are kept); nothing else, no TensorFlow, so it can watch a run while it
trains. A step evaluated twice (a resumed run that redid steps after its last
checkpoint) is shown with its first entry, as ``--checkpoint=best_validation``
counts it. The test windows' column is there to be reported, not to choose a
checkpoint on (docs/commands.md, ``--validation``).
"""

import os

from cha_tf import run_config
from cha_tf.config import ConfigError

__all__ = ["history_rows", "format_history"]


def _mean(values):
    return sum(values) / len(values) if values else None


def _read_history(model_dir):
    path = os.path.join(model_dir, run_config.HISTORY_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path} not found (is it a train.py run directory with "
                                "--eval_every, and has it reached its first evaluation?)")
    return run_config.read_jsonl(path)


def history_rows(model_dir, records=None):
    """One dict per evaluated step of a run, in step order: ``step``,
    ``validation`` (mean over the horizons, or None without a validation
    split), ``validation_horizons`` (the per-horizon errors), ``split``
    (``(holdout, protocol)`` or None), ``test`` (the test windows' mean over
    the horizons), ``horizons_ms`` and ``kept`` (its weights are in
    ``checkpoints/evaluated/``, so ``--checkpoint`` can name or average it).
    ``records``: the run's ``eval_history.jsonl`` records, if already read.
    FileNotFoundError when the run has no ``eval_history.jsonl``."""
    kept = set(run_config.evaluated_steps(model_dir))
    rows = {}
    for entry in _read_history(model_dir) if records is None else records:
        step = int(entry["step"]) if "step" in entry else None
        if step is None or step in rows:
            continue
        validation = entry.get("validation") or {}
        horizons = (validation.get("average") or {}).get("mean") or []
        rows[step] = {
            "step": step, "validation": _mean(horizons), "validation_horizons": horizons,
            "split": (validation.get("holdout"), validation.get("protocol")) if horizons else None,
            "test": _mean((entry.get("average") or {}).get("mean") or []),
            "horizons_ms": validation.get("horizons_ms") or entry.get("horizons_ms") or [],
            "kept": step in kept}
    return [rows[s] for s in sorted(rows)]


def _splits(rows):
    """The ``(holdout, protocol)`` pairs a run's validation errors were scored on."""
    return {r["split"] for r in rows if r["split"]}


def _split_name(split):
    holdout, protocol = split
    return f"{holdout} held out, {protocol} windows" if protocol == "256" else \
        f"{holdout} held out, protocol {protocol}"


def _compared(model_dir, split, folders):
    """The validation means by step of each ``--compare`` run, which must be
    scored on the same held-out split and windows as ``model_dir``'s run."""
    columns = []
    for folder in folders:
        try:
            rows = history_rows(folder)
        except FileNotFoundError as e:
            raise ConfigError(f"--compare={folder}: {e}") from None
        splits = _splits(rows)
        if not splits:
            raise ConfigError(f"--compare={folder}: no validation errors (trained without "
                              "--validation)")
        if splits != {split}:
            theirs = ", ".join(sorted(_split_name(s) for s in splits))
            raise ConfigError(f"--compare={folder}: validated on {theirs}, {model_dir} on "
                              f"{_split_name(split)}: their errors cannot be compared")
        columns.append({r["step"]: r["validation"] for r in rows if r["validation"] is not None})
    names = [os.path.basename(os.path.normpath(f)) for f in folders]
    if len(set(names)) < len(names):  # two runs of one name: show the paths as given
        names = list(folders)
    return names, columns


def _header(rows, horizons, test, several_splits, with_validation, kept, compared):
    cells = ["step"]
    if with_validation:
        cells.append("validation")
        if horizons:
            ms = next(r["horizons_ms"] for r in rows if r["validation"] is not None)
            cells += [f"{m}ms" for m in ms]
        if several_splits:
            cells.append("split")
    cells += compared
    if test:
        cells.append("test")
    return cells + (["kept"] if kept else [])


def _cells(row, best, horizons, test, several_splits, with_validation, kept, compared, star):
    cells = [str(row["step"])]
    if with_validation:
        if row["validation"] is None:
            cells.append("-")
            cells += ["-"] * (len(row["horizons_ms"]) if horizons else 0)
        else:
            cells.append(star(f"{row['validation']:.4f}") if row["step"] == best else
                         f"{row['validation']:.4f}")
            cells += [f"{v:.3f}" for v in row["validation_horizons"]] if horizons else []
        if several_splits:
            cells.append(_split_name(row["split"]) if row["split"] else "-")
    cells += [f"{c[row['step']]:.4f}" if row["step"] in c else "-" for c in compared]
    if test:
        cells.append(f"{row['test']:.4f}" if row["test"] is not None else "-")
    return cells + (["yes" if row["kept"] else "no"] if kept else [])


def _render(table, markdown):
    if markdown:
        lines = ["| " + " | ".join(line) + " |" for line in table]
        return lines[:1] + ["|" + "---|" * len(table[0])] + lines[1:]
    widths = [max(len(line[i]) for line in table) for i in range(len(table[0]))]
    return ["  ".join(c.rjust(w) for c, w in zip(line, widths)).rstrip() for line in table]


def format_history(model_dir, horizons=False, test=False, compare=(), markdown=False):
    """``python -m cha_tf.history``: the table of ``history_rows`` and a line
    naming the step ``--checkpoint=best_validation`` selects. ``compare``: run
    or results folders whose validation means are added as columns at the same
    steps (same held-out split and windows, or ``ConfigError`` naming
    ``--compare``). ``markdown``: a Markdown table, the best step in bold.
    ValueError when the run has nothing to show (no validation split and
    ``test`` off)."""
    records = _read_history(model_dir)
    rows = history_rows(model_dir, records)
    with_validation = any(r["validation"] is not None for r in rows)
    if not rows or not (with_validation or test):
        raise ValueError(f"{os.path.join(model_dir, run_config.HISTORY_FILE)} has "
                         + ("no evaluation yet" if not rows else
                            "no validation errors (the run was trained without --validation); "
                            "--test shows the test windows' errors"))
    splits = _splits(rows)
    several = len(splits) > 1
    if compare and len(splits) != 1:
        raise ConfigError(f"--compare needs {model_dir} validated on one held-out split and "
                         "window protocol")
    names, columns = _compared(model_dir, next(iter(splits)), compare) if compare else ([], [])
    best = None
    if with_validation and not several:  # the step --checkpoint=best_validation selects
        best = run_config.best_validation_step(model_dir, records)[0]
    kept = any(r["kept"] for r in rows)  # none in a results folder: it holds no checkpoints
    star = (lambda c: f"**{c}**") if markdown else (lambda c: c + "*")
    table = [_header(rows, horizons, test, several, with_validation, kept, names)] + [
        _cells(r, best, horizons, test, several, with_validation, kept, columns, star)
        for r in rows]
    ms = next((r["horizons_ms"] for r in rows if r["horizons_ms"]), [])
    span = f"{ms[0]}-{ms[-1]} ms" if ms else "the horizons"
    notes = [f"{model_dir}: {len(rows)} evaluations, steps {rows[0]['step']}-{rows[-1]['step']}; "
             f"errors are means over {span}"
             + (f"; validation: {_split_name(next(iter(splits)))}" if len(splits) == 1 else "")]
    if compare:
        notes.append("beside it, the validation mean of " + ", ".join(
            f"{name} ({len(c)} evaluations)" for name, c in zip(names, columns))
            + " at the same steps ('-': not evaluated there)")
    footer = []
    if best is not None:
        footer.append(("in bold:" if markdown else "*") + f" lowest validation error: step {best}" + (
            ", which --checkpoint=best_validation selects; --checkpoint=A-B averages the kept "
            "steps from A to B" if kept else ""))
    elif several:
        footer.append("the steps mix held-out splits or window protocols, whose errors cannot be "
                      "compared: --checkpoint=best_validation refuses this run; name a step")
    if test:
        footer.append("test: the test windows' error, to report; choosing a step on it makes it "
                      "optimistic")
    if markdown:  # paragraphs around the table
        return "\n\n".join(["\n".join(notes), "\n".join(_render(table, True))]
                            + (["\n".join(footer)] if footer else []))
    return "\n".join(notes + _render(table, False) + footer)


def main(argv):
    from absl import app
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if not FLAGS.model_dir:
        raise app.UsageError("--model_dir is required")
    try:
        if not os.path.isdir(FLAGS.model_dir):
            raise FileNotFoundError("no such directory")
        text = format_history(FLAGS.model_dir, FLAGS.horizons, FLAGS.test,
                              FLAGS.compare or (), FLAGS.markdown)
    except ConfigError:
        raise  # it names --compare
    except (FileNotFoundError, ValueError) as e:
        raise ConfigError(f"--model_dir={FLAGS.model_dir}: {e}") from None
    print(text)
    return 0


if __name__ == "__main__":
    from absl import flags
    from cha_tf import cli
    flags.DEFINE_string("model_dir", None, "A train.py run directory (it may still be training).")
    flags.DEFINE_boolean("horizons", False, "Also show the validation error at each horizon.")
    flags.DEFINE_boolean("test", False, "Also show the test windows' mean error (to report, "
                         "not to choose a checkpoint on).")
    flags.DEFINE_list("compare", None, "Run or results folders whose validation means are "
                      "shown beside the run's at the same steps (same held-out split and windows).")
    flags.DEFINE_boolean("markdown", False, "Print the table as Markdown (the lowest validation "
                         "error in bold), to paste into a document.")
    FLAGS = flags.FLAGS
    cli.run(main)
