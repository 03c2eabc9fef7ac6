"""python -m cha_tf.history: a run's periodic evaluations as a table."""

import json
import os
import subprocess
import sys

import pytest

from cha_tf import history, run_config
from conftest import ROOT, run_script, script_env

HORIZONS = [80, 160, 320, 400, 560, 720, 840, 1000]


def _entry(step, test, validation=None, holdout="S11", protocol="256"):
    entry = {"step": step, "protocol": "srnn8", "horizons_ms": HORIZONS,
             "average": {"mean": [test] * 8}}
    if validation is not None:
        entry["validation"] = {"split": "validation", "holdout": holdout, "protocol": protocol,
                               "horizons_ms": HORIZONS,
                               "average": {"mean": [validation - 0.1] * 4 + [validation + 0.1] * 4}}
    return entry


def _run(tmp_path, entries, kept=(), tail=""):
    folder = tmp_path / "run"
    (folder / "checkpoints" / "evaluated").mkdir(parents=True)
    for step in kept:
        (folder / "checkpoints" / "evaluated" / f"ckpt-{step}.index").write_text("")
    with open(folder / "eval_history.jsonl", "w") as f:
        f.write("".join(json.dumps(e) + "\n" for e in entries) + tail)
    return str(folder)


def test_rows_take_each_steps_first_entry_and_know_the_kept_weights(tmp_path):
    # Step 200 was evaluated again after a resume: its first entry counts, as for best_validation.
    run = _run(tmp_path, [_entry(100, 1.5, 1.2), _entry(200, 1.4, 1.0), _entry(200, 1.3, 0.5),
                          _entry(300, 1.2, 1.1)], kept=(100, 300))
    rows = history.history_rows(run)
    assert [r["step"] for r in rows] == [100, 200, 300]
    assert [round(r["validation"], 6) for r in rows] == [1.2, 1.0, 1.1]
    assert [round(r["test"], 6) for r in rows] == [1.5, 1.4, 1.2]
    assert [r["kept"] for r in rows] == [True, False, True]
    assert rows[0]["split"] == ("S11", "256")
    assert rows[0]["validation_horizons"][0] == pytest.approx(1.1)


def test_table_marks_the_step_best_validation_selects(tmp_path):
    run = _run(tmp_path, [_entry(100, 1.5, 1.2), _entry(200, 1.1, 1.0), _entry(300, 0.9, 1.05)],
               kept=(100, 200, 300))
    text = history.format_history(run)
    best = run_config.best_validation_step(run)[0]
    marked = [line.split()[0] for line in text.splitlines()[2:] if "*" in line.split()[1]]
    assert best == 200 and marked == ["200"]
    assert "S11 held out, 256 windows" in text and "best_validation selects" in text
    assert "test" not in text.splitlines()[1]  # the test column only when asked
    with_test = history.format_history(run, horizons=True, test=True).splitlines()
    assert with_test[1].split() == ["step", "validation"] + [f"{m}ms" for m in HORIZONS] + [
        "test", "kept"]
    assert with_test[3].split()[-2:] == ["1.1000", "yes"]
    assert with_test[-1].startswith("test: the test windows' error, to report")


def test_run_without_validation_needs_test_and_mixed_splits_name_no_best(tmp_path):
    plain = _run(tmp_path / "a", [_entry(100, 1.5), _entry(200, 1.4)])
    with pytest.raises(ValueError, match="without --validation.*--test"):
        history.format_history(plain)
    text = history.format_history(plain, test=True)
    assert "*" not in text and text.splitlines()[-2].split() == ["200", "1.4000"]

    mixed = _run(tmp_path / "b", [_entry(100, 1.5, 1.2), _entry(200, 1.4, 0.9, holdout="S9")])
    text = history.format_history(mixed)
    assert "*" not in text and "mix held-out splits" in text
    with pytest.raises(ValueError, match="mixes held-out splits"):
        run_config.best_validation_step(mixed)


def test_a_line_cut_short_by_a_crash_is_skipped_with_a_warning(tmp_path):
    run = _run(tmp_path, [_entry(100, 1.5, 1.2)], tail='{"step": 200, "avera')
    with pytest.warns(UserWarning, match="line 2: not JSON"):
        rows = history.history_rows(run)
    assert [r["step"] for r in rows] == [100]


def test_command_prints_the_table_and_one_line_errors(tmp_path):
    run = _run(tmp_path, [_entry(100, 1.5, 1.2), _entry(200, 1.4, 1.0)], kept=(200,))
    proc = run_script(["-m", "cha_tf.history", f"--model_dir={run}", "--horizons"])
    lines = proc.stdout.splitlines()
    assert lines[0].startswith(f"{run}: 2 evaluations, steps 100-200")
    assert lines[3].split()[:2] == ["200", "1.0000*"] and lines[3].split()[-1] == "yes"
    for flags, message in ((["--model_dir=" + os.path.join(run, "nope")], "no such directory"),
                           ([f"--model_dir={tmp_path}"], "eval_history.jsonl not found"),
                           ([], "--model_dir is required")):
        bad = run_script(["-m", "cha_tf.history"] + flags, check=False)
        assert bad.returncode == 2, bad.stderr
        errors = [line for line in bad.stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and message in errors[0], bad.stderr


def test_a_reader_that_closes_the_pipe_ends_the_command_quietly(tmp_path):
    # ``| head``: more output than a pipe holds, then the reader goes away.
    run = _run(tmp_path, [_entry(step, 1.0, 1.0) for step in range(1, 4001)])
    proc = subprocess.Popen([sys.executable, "-m", "cha_tf.history", f"--model_dir={run}",
                             "--horizons"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=script_env())
    assert proc.stdout.readline().startswith(run.encode())
    proc.stdout.close()
    stderr = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 1 and "Traceback" not in stderr and "Broken" not in stderr, stderr


def test_compare_puts_other_runs_beside_at_the_same_steps_and_refuses_other_splits(tmp_path):
    run = _run(tmp_path / "a", [_entry(100, 1.5, 1.2), _entry(200, 1.4, 1.0)], kept=(100, 200))
    other = _run(tmp_path / "b", [_entry(200, 1.3, 0.8), _entry(300, 1.2, 0.7)])
    lines = history.format_history(run, compare=[other]).splitlines()
    assert lines[2].split() == ["step", "validation", "run", "kept"]  # the other's folder name
    assert lines[3].split() == ["100", "1.2000", "-", "yes"]
    assert lines[4].split() == ["200", "1.0000*", "0.8000", "yes"]  # its own best, not other's
    assert len(lines) == 6  # the other run's step 300 is past this run's steps

    third = _run(tmp_path / "e", [_entry(100, 1.3, 0.9)])
    markdown = history.format_history(run, compare=[other, third], markdown=True).split("\n\n")
    table = markdown[1].splitlines()  # two compared folders named 'run': their paths as given
    assert table[0] == f"| step | validation | {other} | {third} | kept |"
    assert table[1] == "|---|---|---|---|---|"
    assert table[3] == "| 200 | **1.0000** | 0.8000 | - | yes |"
    assert markdown[2].startswith("in bold: lowest validation error: step 200")

    for bad, message in ((_run(tmp_path / "c", [_entry(100, 1.0, 1.0, holdout="S9")]),
                          "validated on S9 held out, 256 windows, .* on S11 held out"),
                         (_run(tmp_path / "d", [_entry(100, 1.0)]), "no validation errors"),
                         (str(tmp_path), "eval_history.jsonl not found")):
        with pytest.raises(ValueError, match="^--compare=" + str(bad)) as e:
            history.format_history(run, compare=[bad])
        assert e.match(message)
    bad = run_script(["-m", "cha_tf.history", f"--model_dir={run}", f"--compare={tmp_path}"],
                     check=False)
    errors = [line for line in bad.stderr.splitlines() if line.startswith("error:")]
    assert bad.returncode == 2 and errors == [
        f"error: --compare={tmp_path}: {tmp_path}/eval_history.jsonl not found (is it a train.py "
        "run directory with --eval_every, and has it reached its first evaluation?)"], bad.stderr
