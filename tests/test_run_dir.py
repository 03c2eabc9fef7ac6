"""cha_tf.run_dir: the lock, the checkpoint state file and leftovers (files only, no training)."""

import os

import pytest

from cha_tf import run_dir


def _fake_checkpoint(folder, step, complete=True):
    os.makedirs(folder, exist_ok=True)
    open(os.path.join(folder, f"ckpt-{step}.index"), "wb").write(b"i")
    if complete:
        open(os.path.join(folder, f"ckpt-{step}.data-00000-of-00001"), "wb").write(b"d")


def test_checkpoint_files_need_index_and_data(tmp_path):
    for step, complete in ((5, True), (10, True), (15, False)):
        _fake_checkpoint(str(tmp_path), step, complete)
    assert sorted(run_dir.checkpoint_files(str(tmp_path))) == [5, 10]
    assert run_dir.latest_checkpoint(str(tmp_path)).endswith("ckpt-10")
    assert run_dir.latest_checkpoint(str(tmp_path / "none")) is None


@pytest.mark.parametrize("content", [None, b"", b"garbage", b"\x00\xff", b'model_checkpoint_path: "ckpt-5"\n'])
def test_state_file_is_rebuilt_when_missing_unreadable_or_behind(tmp_path, content):
    folder = str(tmp_path)
    for step in (5, 10):
        _fake_checkpoint(folder, step)
    state = os.path.join(folder, "checkpoint")
    if content is not None:
        open(state, "wb").write(content)
    notes = []
    assert run_dir.repair_checkpoint_state(folder, notes.append) == [5, 10]
    text = open(state).read()
    assert 'model_checkpoint_path: "ckpt-10"' in text and text.count("all_model_checkpoint_paths") == 2
    assert "last_preserved_timestamp" in text and len(notes) == 1
    assert run_dir.repair_checkpoint_state(folder, notes.append) is None  # now current
    assert len(notes) == 1


def test_state_file_of_a_directory_without_checkpoints_is_left_alone(tmp_path):
    open(tmp_path / "checkpoint", "wb").write(b"garbage")
    assert run_dir.repair_checkpoint_state(str(tmp_path), print) is None
    assert open(tmp_path / "checkpoint", "rb").read() == b"garbage"


def test_leftovers_are_removed_and_named(tmp_path):
    (tmp_path / "checkpoints" / "ckpt-3_temp").mkdir(parents=True)
    (tmp_path / "checkpoints" / "evaluated" / "ckpt-4_temp").mkdir(parents=True)
    for name in ("tmpx.tmp", ".config.json.ab.tmp", "keep.txt"):
        open(tmp_path / name, "w").close()
    notes = []
    removed = run_dir.remove_leftovers(str(tmp_path), notes.append)
    assert len(removed) == 4 and sorted(os.listdir(tmp_path)) == ["checkpoints", "keep.txt"]
    assert "ckpt-3_temp" in notes[0]


def test_set_aside_keeps_the_files(tmp_path):
    _fake_checkpoint(str(tmp_path), 7)
    new = run_dir.set_aside_unreadable(os.path.join(str(tmp_path), "ckpt-7"), lambda m: None)
    assert not run_dir.checkpoint_files(str(tmp_path))
    assert os.path.isfile(new + ".index") and os.path.dirname(new).endswith("unreadable")


def test_acquire_returns_this_processes_own_lock(tmp_path):
    first = run_dir.acquire(str(tmp_path))
    assert run_dir.acquire(str(tmp_path)) is first
    assert "pid %d on" % os.getpid() in open(tmp_path / run_dir.LOCK_FILE).read()
    first.release()
