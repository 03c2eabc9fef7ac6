"""Fault injection: bad flags, bad data, killed processes, full disks, damaged files.

Each case asserts the message a user sees and that nothing already on disk
changed (checksums of the files that were there before).
"""

import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

from conftest import ROOT, popen_script, run_script, tiny_trainer

TINY = ["--dataset=synthetic", "--rollout=loop", "--filters=4,8,8", "--feature_units=8",
        "--decoder_units=8", "--batch=8", "--lr=1e-3", "--log_every=1", "--eval_every=0"]


def _checksums(folder, only=None):
    """``{relative path: sha1}`` of every file below ``folder`` (those ``only`` accepts)."""
    sums = {}
    for dirpath, _, files in os.walk(folder):
        for name in files:
            if name == ".lock":  # the lock's holder line, not the run's data
                continue
            full = os.path.join(dirpath, name)
            rel = os.path.relpath(full, folder)
            if only is None or only(rel):
                with open(full, "rb") as f:
                    sums[rel] = hashlib.sha1(f.read()).hexdigest()
    return sums


def _is_checkpoint(rel):
    return os.path.basename(rel).startswith("ckpt-")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny train.py run at step 12 with checkpoints 4, 8 and 12 (copied by each test)."""
    d = str(tmp_path_factory.mktemp("faults") / "run")
    run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=12",
                                      "--checkpoint_every=4"])
    return d


@pytest.fixture
def run_copy(trained, tmp_path):
    d = str(tmp_path / "run")
    shutil.copytree(trained, d)
    return d


def _error_line(proc):
    """The one ``error:`` line of a failed command (and no traceback)."""
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, proc.stderr[-2000:]
    return lines[0]


# ------------------------------------------------------------ the state file
@pytest.mark.parametrize("damage", ["missing", "garbled", "empty", "binary"])
def test_damaged_state_file_resumes_from_the_newest_checkpoint(damage, run_copy,
                                                               synthetic_dataset):
    """Without a readable ``checkpoints/checkpoint`` the run resumes from its newest
    ``ckpt-N`` (not step 0), and none of the files it had is written over."""
    state = os.path.join(run_copy, "checkpoints", "checkpoint")
    if damage == "missing":
        os.remove(state)
    else:
        with open(state, "wb") as f:
            f.write({"garbled": b"garbage", "empty": b"", "binary": b"\x00\xff\xfe\x81"}[damage])
    before = _checksums(run_copy, _is_checkpoint)
    messages = []
    trainer = tiny_trainer(synthetic_dataset, run_copy, 16, checkpoint_every=4, eval_every=0,
                           log=messages.append)
    trainer.run()
    assert any("rebuilt it from the checkpoint files on disk (steps 4, 8, 12)" in m
               for m in messages), messages
    assert any(m.startswith("resumed from") and m.endswith("ckpt-12 at step 12")
               for m in messages), messages
    after = _checksums(run_copy, _is_checkpoint)
    assert {k: after[k] for k in before if k in after} == {
        k: v for k, v in before.items() if k in after}
    assert "checkpoints/ckpt-16.index" in after


def test_train_py_resumes_without_state_file_and_records_each_starts_flags(run_copy):
    """The command-line form of the case above; a rerun with other --iterations keeps
    the first start's flags in ``flags`` and records its own in ``starts``."""
    os.remove(os.path.join(run_copy, "checkpoints", "checkpoint"))
    before = _checksums(run_copy, _is_checkpoint)
    out = run_script(["train.py"] + TINY + [f"--model_dir={run_copy}", "--iterations=16",
                                            "--checkpoint_every=4"]).stdout
    assert "resumed from" in out and "ckpt-12 at step 12" in out
    assert "finished: complete at step 16" in out
    after = _checksums(run_copy, _is_checkpoint)
    assert all(after[k] == v for k, v in before.items() if k in after)
    config = json.load(open(os.path.join(run_copy, "config.json")))
    assert config["flags"]["iterations"] == 12
    assert [s["flags"]["iterations"] for s in config["starts"][1:]] == [16]
    assert config["starts"][-1]["from_step"] == 12
    umask = os.umask(0)
    os.umask(umask)
    for name in ("config.json", "stats.json", "metrics.jsonl"):
        mode = stat.S_IMODE(os.stat(os.path.join(run_copy, name)).st_mode)
        assert mode == 0o666 & ~umask, (name, oct(mode))


def test_all_checkpoints_unreadable_is_refused_with_how_to_start_over(run_copy):
    for data in [p for p in os.listdir(os.path.join(run_copy, "checkpoints")) if ".data-" in p]:
        path = os.path.join(run_copy, "checkpoints", data)
        with open(path, "r+b") as f:
            f.truncate(100)
    before = _checksums(run_copy)
    proc = run_script(["train.py"] + TINY + [f"--model_dir={run_copy}", "--iterations=16",
                                             "--checkpoint_every=4"], check=False)
    line = _error_line(proc)
    assert "no readable checkpoint in" in line and "to start over" in line
    assert _checksums(run_copy) == before


def test_unreadable_newest_checkpoint_is_set_aside_not_written_over(run_copy,
                                                                     synthetic_dataset):
    newest = os.path.join(run_copy, "checkpoints", "ckpt-12.data-00000-of-00001")
    with open(newest, "r+b") as f:
        f.truncate(100)
    damaged = _checksums(os.path.join(run_copy, "checkpoints"),
                         lambda rel: rel.startswith("ckpt-12."))
    messages = []
    tiny_trainer(synthetic_dataset, run_copy, 12, checkpoint_every=4, eval_every=0,
                 log=messages.append).run()
    assert any("ckpt-8 at step 8" in m for m in messages), messages
    aside = os.path.join(run_copy, "checkpoints", "unreadable")
    kept = sorted(os.listdir(aside))
    assert len(kept) == 2 and all(k.startswith("ckpt-12.") for k in kept)
    kept_sums = _checksums(aside)
    assert sorted(kept_sums.values()) == sorted(damaged.values())


# ------------------------------------------------------- concurrent trainers
def test_a_second_trainer_on_the_same_directory_is_refused(run_copy):
    args = ["train.py"] + TINY + [f"--model_dir={run_copy}", "--iterations=100000",
                                  "--checkpoint_every=0"]
    first = popen_script(args)
    try:
        for line in first.stdout:
            if line.startswith("step "):
                break
        second = run_script(args, check=False)
        line = _error_line(second)
        assert "is in use by another process" in line and f"pid {first.pid} on" in line
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=120)
    config = json.load(open(os.path.join(run_copy, "config.json")))
    assert len(config["starts"]) == 2  # the first run's, and the one that held the lock
    steps = [json.loads(l)["step"] for l in open(os.path.join(run_copy, "metrics.jsonl"))]
    assert len(steps) == len(set(steps))


def test_run_lock_names_its_holder_and_dies_with_it(tmp_path):
    from cha_tf.run_dir import RunDirectoryError, RunLock
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; sys.path.insert(0, sys.argv[2]); "
         "from cha_tf.run_dir import RunLock; lock = RunLock(sys.argv[1]); print('held', "
         "flush=True); time.sleep(600)", str(tmp_path), ROOT], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunDirectoryError, match=f"in use by another process \\(pid {holder.pid} on"):
            RunLock(str(tmp_path))
    finally:
        holder.kill()
        holder.wait()
    RunLock(str(tmp_path)).release()  # the kernel released it with the process


# ------------------------------------------------ kill -9 while checkpointing
def _final_weights(model_dir):
    import tensorflow as tf
    reader = tf.train.load_checkpoint(tf.train.latest_checkpoint(os.path.join(model_dir,
                                                                              "checkpoints")))
    return {k: reader.get_tensor(k) for k in reader.get_variable_to_shape_map()
            if k.startswith("model/") and "OPTIMIZER_SLOT" not in k}


def test_kill_9_during_checkpoint_writes_resumes_bit_identical(tmp_path):
    """Checkpointing every step, the process is killed -9 twice at moments that fall
    inside checkpoint writes most of the time; resumed with the same command it ends
    with weights bit-identical to an uninterrupted run, and no ``ckpt-N_temp`` left."""
    args = TINY + ["--iterations=24", "--checkpoint_every=1", "--deterministic", "--seed=3"]
    plain = str(tmp_path / "plain")
    run_script(["train.py"] + args + [f"--model_dir={plain}"])
    killed = str(tmp_path / "killed")
    command = ["train.py"] + args + [f"--model_dir={killed}"]
    rng = np.random.RandomState(0)
    for target in (5, 13):
        proc = popen_script(command)
        for line in proc.stdout:
            if line.startswith("step ") and int(line.split()[1].split("/")[0]) >= target:
                break
        time.sleep(rng.uniform(0.0, 0.05))
        proc.kill()
        proc.wait()
    out = run_script(["train.py"] + args + [f"--model_dir={killed}"]).stdout
    assert "resumed from" in out and "finished: complete at step 24" in out
    a, b = _final_weights(plain), _final_weights(killed)
    assert a.keys() == b.keys() and a
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    left = [n for n in os.listdir(os.path.join(killed, "checkpoints")) if n.endswith("_temp")]
    assert not left


def test_leftovers_of_killed_writes_are_removed_at_the_next_start(run_copy, synthetic_dataset):
    temp_dir = os.path.join(run_copy, "checkpoints", "ckpt-16_temp")
    os.makedirs(temp_dir)
    with open(os.path.join(temp_dir, "part-00000"), "wb") as f:
        f.write(b"\0" * 1000)
    for name in ("tmpab12cd.tmp", ".config.json.x1y2.tmp"):
        open(os.path.join(run_copy, name), "w").close()
    messages = []
    tiny_trainer(synthetic_dataset, run_copy, 12, checkpoint_every=4, eval_every=0,
                 log=messages.append)
    assert not os.path.exists(temp_dir)
    assert not [n for n in os.listdir(run_copy) if n.endswith(".tmp")]
    assert any("removed what an interrupted write left" in m for m in messages)


# ------------------------------------------------------------------ full disk
@pytest.fixture
def small_disk(tmp_path):
    """A 1.2 MB tmpfs (root only; skipped where it cannot be mounted)."""
    where = tmp_path / "disk"
    where.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1200k", "tmpfs", str(where)],
                      capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield str(where)
    subprocess.run(["umount", str(where)], capture_output=True)


def test_full_disk_stops_with_one_line_and_keeps_the_checkpoints(trained, small_disk):
    d = os.path.join(small_disk, "run")
    shutil.copytree(trained, d, ignore=shutil.ignore_patterns("evaluated", "logs"))
    before = _checksums(d, _is_checkpoint)
    proc = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=40",
                                             "--checkpoint_every=4"], check=False)
    line = _error_line(proc)
    assert "could not write checkpoint" in line and "No space left on device" in line
    assert "make room and rerun the same command" in line
    after = _checksums(d, _is_checkpoint)
    assert {k: after[k] for k in before} == before
    leftovers = [p for p in _checksums(d) if p.endswith(".tmp") or "_temp" in p]
    assert not leftovers


def test_start_on_a_full_disk_leaves_no_temporary_file(small_disk):
    with open(os.path.join(small_disk, "filler"), "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
        except OSError:
            pass
    d = os.path.join(small_disk, "run")
    proc = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=4"],
                      check=False)
    line = _error_line(proc)
    assert "No space left on device" in line
    assert not [p for p in _checksums(small_disk) if p.endswith(".tmp")]


# ------------------------------------------------- eval and export checkpoints
def test_truncated_checkpoint_is_named_by_eval_and_export(run_copy, tmp_path):
    newest = os.path.join(run_copy, "checkpoints", "ckpt-12.data-00000-of-00001")
    with open(newest, "r+b") as f:
        f.truncate(100)
    before = _checksums(run_copy)
    lines = []
    for command in (["eval.py", f"--model_dir={run_copy}"],
                    ["-m", "cha_tf.export", f"--model_dir={run_copy}",
                     f"--export_dir={tmp_path / 'export'}"]):
        lines.append(_error_line(run_script(command, check=False)))
        assert "checkpoints/ckpt-12 is unreadable" in lines[-1], lines[-1]
        assert "the previous readable one is step 8 (--checkpoint=8)" in lines[-1], lines[-1]
    line = _error_line(run_script(["tools/publish_run.py", f"--model_dir={run_copy}",
                                   f"--output_dir={tmp_path / 'published'}"], check=False))
    # The loader's line, as eval.py gives it for the step publish_run resolved (12).
    assert line.startswith(lines[0].split(" (")[0]) and "is unreadable" in line, line
    assert _checksums(run_copy) == before
    assert not os.path.exists(tmp_path / "export" / "1")
    assert not os.path.exists(tmp_path / "published")


def test_loaders_find_the_latest_checkpoint_without_the_state_file(run_copy):
    from cha_tf import loading
    with open(os.path.join(run_copy, "checkpoints", "checkpoint"), "wb") as f:
        f.write(b"\x00\xff")
    model, _, _, path = loading.load_run(run_copy)
    assert path.endswith("ckpt-12") and model.built


@pytest.mark.parametrize("script", ["eval.py", "cha_tf.export", "cha_tf.pretrained",
                                    "tools/publish_run.py"])
def test_checkpoint_values_of_no_known_form_are_refused_by_the_flag_parser(script, run_copy):
    command = (["-m", script] if not script.endswith(".py") else [script]) + [
        f"--model_dir={run_copy}", "--checkpoint=abc"]
    proc = run_script(command, check=False)
    line = _error_line(proc)
    assert "--checkpoint=abc" in line and "'abc' is neither a step number nor a range" in line


# ------------------------------------------------------ data and dataset rules
def _fixture_h36m(root):
    from data_utils.synthetic import write_synthetic
    return write_synthetic(str(root), seed=1, num_frames=400, marker=False)


def test_synthetic_is_never_written_into_a_users_data_dir(tmp_path):
    empty = tmp_path / "mine"
    empty.mkdir()
    proc = run_script(["train.py"] + TINY + [f"--model_dir={tmp_path / 'run'}",
                                             f"--data_dir={empty}", "--iterations=2"],
                      check=False)
    line = _error_line(proc)
    assert "holds no generated synthetic dataset" in line and "leave --data_dir out" in line
    assert os.listdir(empty) == []


def test_h36m_reader_prefers_the_archive_over_generated_files(tmp_path):
    import data_utils
    from data_utils.synthetic import write_synthetic
    real = _fixture_h36m(tmp_path / "real")
    mixed = tmp_path / "mixed"
    write_synthetic(str(mixed), seed=0, num_frames=400)  # generated, marked
    with pytest.raises(data_utils.DataError, match="generated by the synthetic dataset"):
        data_utils.load_dataset("h36m", str(mixed), actions="walking", cache_dir="")
    with zipfile.ZipFile(mixed / "h3.6m.zip", "w") as z:
        for dirpath, _, files in os.walk(real):
            for name in files:
                full = os.path.join(dirpath, name)
                z.write(full, os.path.relpath(full, tmp_path / "real"))
    from_dir = data_utils.load_dataset("h36m", str(mixed), actions="walking", cache_dir="")
    from_zip = data_utils.load_dataset("h36m", str(mixed / "h3.6m.zip"), actions="walking",
                                       cache_dir="")
    np.testing.assert_array_equal(from_dir.test["walking"].observed,
                                  from_zip.test["walking"].observed)


def test_eval_refuses_another_dataset_unless_asked(tmp_path, run_copy):
    _fixture_h36m(tmp_path / "h36m")
    data = str(tmp_path / "h36m")
    proc = run_script(["eval.py", f"--model_dir={run_copy}", "--dataset=h36m",
                       f"--data_dir={data}", "--actions=walking"], check=False)
    line = _error_line(proc)
    assert "trained on synthetic; --dataset=h36m is another dataset" in line
    assert "--allow_other_dataset" in line
    ok = run_script(["eval.py", f"--model_dir={run_copy}", "--dataset=h36m",
                     f"--data_dir={data}", "--actions=walking", "--allow_other_dataset"])
    assert "walking" in ok.stdout


@pytest.mark.parametrize("content, message", [
    (b"1,2,3\n", "line 1: expected 99 comma-separated values, found 3"),
    (b",".join([b"0.1"] * 98 + [b"nan"]) + b"\n", "line 1: non-finite value"),
    (b"", "file holds no frames"),
])
def test_bad_data_files_are_named_with_their_line(tmp_path, content, message):
    import data_utils
    top = _fixture_h36m(tmp_path / "d")
    bad = os.path.join(top, "dataset", "S1", "walking_1.txt")
    with open(bad, "wb") as f:
        f.write(content)
    with pytest.raises(data_utils.DataError) as info:
        data_utils.load_dataset("h36m", top, actions="walking", cache_dir="")
    assert bad in str(info.value) and message in str(info.value)


def _zip_of(top, archive):
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as z:
        for dirpath, _, files in os.walk(top):
            for name in files:
                full = os.path.join(dirpath, name)
                z.write(full, os.path.relpath(full, os.path.dirname(top)))
    return archive


def test_damaged_archives_are_named(tmp_path):
    import data_utils
    top = _fixture_h36m(tmp_path / "d")
    archive = str(_zip_of(top, tmp_path / "h3.6m.zip"))
    data = open(archive, "rb").read()
    truncated = tmp_path / "truncated" / "h3.6m.zip"
    truncated.parent.mkdir()
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(data_utils.DataError, match="damaged or truncated .zip archive"):
        data_utils.load_dataset("h36m", str(truncated), actions="walking", cache_dir="")
    # Flip bytes inside the first member's compressed data: its CRC check fails.
    with zipfile.ZipFile(archive) as z:
        first = z.infolist()[0]
    start = first.header_offset + 30 + len(first.filename) + len(first.extra) + 10
    damaged = bytearray(data)
    for i in range(start, start + 8):
        damaged[i] ^= 0xFF
    crc = tmp_path / "crc" / "h3.6m.zip"
    crc.parent.mkdir()
    crc.write_bytes(bytes(damaged))
    with pytest.raises(data_utils.DataError) as info:
        data_utils.load_dataset("h36m", str(crc), actions="walking,eating,smoking",
                                cache_dir="")
    assert str(crc) in str(info.value) and first.filename in str(info.value)
    assert "damaged" in str(info.value)
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("notes/readme.txt", "1,2,3\n")
    with pytest.raises(data_utils.DataError, match="none of the expected h36m files"):
        data_utils.load_dataset("h36m", str(other), cache_dir="")


def test_bad_data_is_one_line_and_verbose_shows_the_traceback(tmp_path):
    from data_utils.synthetic import write_synthetic
    top = write_synthetic(str(tmp_path / "d"), seed=0, num_frames=300)
    bad = os.path.join(top, "dataset", "S1", "walking_1.txt")
    with open(bad, "w") as f:
        f.write("1,2,3\n")
    args = ["train.py"] + TINY + [f"--model_dir={tmp_path / 'run'}", "--iterations=2",
                                  f"--data_dir={tmp_path / 'd'}", "--cache_dir="]
    line = _error_line(run_script(args, check=False))
    assert bad in line and "line 1: expected 99 comma-separated values, found 3" in line
    verbose = run_script(args + ["--verbose"], check=False)
    assert verbose.returncode == 2 and "Traceback" in verbose.stderr


# ------------------------------------------------------------------- flags
def test_non_finite_flags_are_refused_before_anything_is_written(run_copy, tmp_path):
    fresh = str(tmp_path / "fresh")
    before = _checksums(run_copy)
    for d in (fresh, run_copy):
        proc = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--lr=inf", "--l2=nan",
                                                 "--weight_decay=inf"], check=False)
        line = _error_line(proc)
        for flag in ("--lr=inf", "--l2=nan", "--weight_decay=inf"):
            assert f"{flag} must be a finite number" in line
    proc = run_script(["train.py"] + TINY + [f"--model_dir={fresh}", "--l2=inf"], check=False)
    assert "--l2=inf must be a finite number" in _error_line(proc)
    assert not os.path.exists(fresh)
    assert _checksums(run_copy) == before
    flying = run_script(["train.py"] + TINY + [f"--model_dir={fresh}", "--actions=flying"],
                        check=False)
    assert "unknown action(s) ['flying']" in _error_line(flying)


def test_bad_plot_windows_fail_before_scoring(run_copy, tmp_path):
    proc = run_script(["eval.py", f"--model_dir={run_copy}", f"--plot_dir={tmp_path / 'p'}",
                       "--plot_windows=abc"], check=False)
    assert "--plot_windows=abc" in _error_line(proc)
    assert "loaded" not in proc.stdout and not os.path.exists(tmp_path / "p")


# ------------------------------------------------------------------- serving
def test_serving_refuses_non_finite_seeds_and_wrong_ranks(trained, tmp_path):
    import tensorflow as tf
    from cha_tf.export import export_run
    path = export_run(trained, str(tmp_path / "export"))
    serve = tf.saved_model.load(path).signatures["serving_default"]
    seed = np.zeros((3, 50, 99), np.float32)
    assert serve(seed=tf.constant(seed))["prediction"].shape == (3, 25, 99)
    seed[1, 7, 20] = np.nan
    with pytest.raises(tf.errors.InvalidArgumentError) as info:
        serve(seed=tf.constant(seed))
    assert "seed must be finite: NaN or inf in sample" in str(info.value)
    assert "[1]" in str(info.value) or " 1 " in str(info.value)
    for shape in ((50, 99), (2, 3, 50, 99), (2, 40, 99), (2, 50, 98)):
        with pytest.raises(tf.errors.InvalidArgumentError, match=r"seed must be \[batch, 50, 99\]"):
            serve(seed=tf.zeros(shape))
