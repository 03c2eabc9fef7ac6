"""train.py end to end on synthetic data with a small model (subprocesses)."""

import glob
import json
import os
import signal
import socket
import time

import numpy as np
import pytest

from conftest import popen_script, run_script, tiny_trainer

pytestmark = pytest.mark.slow

TINY = ["--dataset=synthetic", "--rollout=loop", "--filters=4,8,8", "--feature_units=8", "--decoder_units=8",
        "--batch=8", "--log_every=1", "--eval_every=0"]


def _weights(ckpt_prefix):
    """Every model weight of a checkpoint, restored through the object graph."""
    from cha_tf import loading
    model_dir = ckpt_prefix.split(os.sep + "checkpoints")[0].split(os.sep + "worker-")[0]
    model, _, _, _ = loading.load_run(model_dir, ckpt_prefix)
    return {w.path: np.asarray(w) for w in model.weights}


def _latest(model_dir, sub="checkpoints"):
    import tensorflow as tf
    return tf.train.latest_checkpoint(os.path.join(model_dir, sub))


def _popen(args, env=None):
    return popen_script(["train.py"] + args, env=env)


def _wait_for_step(proc, step, timeout=600):
    t0, lines = time.time(), []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("step ") and int(line.split()[1].split("/")[0]) >= step:
            return lines
        if time.time() - t0 > timeout:
            break
    raise AssertionError("never reached step %d:\n%s" % (step, "".join(lines[-30:])))


def test_short_run_writes_checkpoint_events_and_run_record(tmp_path):
    d = str(tmp_path / "run")
    out = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=6",
                                            "--checkpoint_every=3", "--eval_every=6"]).stdout
    assert "finished: complete at step 6" in out
    assert "samples/s" in out and "ETA" in out
    assert _latest(d).endswith("ckpt-6")
    assert glob.glob(os.path.join(d, "logs", "events.out.tfevents.*"))
    cfg = json.load(open(os.path.join(d, "config.json")))
    assert cfg["flags"]["iterations"] == 6 and cfg["flags"]["dataset"] == "synthetic"
    assert cfg["package_version"] and "git_commit" in cfg and cfg["model"]["filters"] == [4, 8, 8]
    assert os.path.isfile(os.path.join(d, "stats.json"))
    history = [json.loads(l) for l in open(os.path.join(d, "eval_history.jsonl"))]
    assert history[-1]["step"] == 6 and history[-1]["protocol"] == "srnn8"
    # TensorBoard scalars: the training loss and the eval errors at each horizon.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(os.path.join(d, "logs"))
    acc.Reload()
    tags = acc.Tags()["tensors"] + acc.Tags()["scalars"]
    assert "train/d_loss" in tags and "eval_srnn8/average/1000ms" in tags
    # Rerunning the finished command resumes and has nothing left to do.
    again = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=6",
                                              "--checkpoint_every=3", "--eval_every=6"]).stdout
    assert "resumed from" in again and "nothing to do" in again


def test_main_called_from_python_records_the_same_flags(tmp_path):
    """train.main run from another program (sys.argv[0] is not train.py) still
    reads and records train.py's own flags."""
    d = str(tmp_path / "run")
    args = TINY + [f"--model_dir={d}", "--iterations=2", "--lr=2e-4"]
    code = ("from absl import app; import train; "
            f"app.run(train.main, argv=['train.py'] + {args!r})")
    out = run_script(["-c", code]).stdout
    assert "finished: complete at step 2" in out
    cfg = json.load(open(os.path.join(d, "config.json")))
    assert cfg["flags"]["lr"] == 2e-4 and cfg["flags"]["iterations"] == 2
    assert cfg["flags"]["dataset"] == "synthetic" and cfg["model"]["filters"] == [4, 8, 8]


def test_actions_short_of_training_files_are_warned_and_recorded(tmp_path):
    """A partial download that cuts an action's training files (the real archive's
    smoking: S7 and S9 absent) is said at the start and kept in config.json."""
    from data_utils.synthetic import write_synthetic
    top = write_synthetic(str(tmp_path / "data"))
    os.remove(os.path.join(top, "dataset", "S7", "smoking_1.txt"))
    d = str(tmp_path / "run")
    proc = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=1",
                                             f"--data_dir={tmp_path / 'data'}", "--cache_dir="])
    assert "training files missing for 1 action(s)" in proc.stderr
    assert "smoking 11 of 12 files" in proc.stderr
    coverage = json.load(open(os.path.join(d, "config.json")))["train_coverage"]
    assert coverage["smoking"]["files"] == 11 and coverage["walking"]["files"] == 12
    assert coverage["smoking"]["frames"] < coverage["walking"]["frames"]


def test_sigkill_resume_loses_at_most_checkpoint_every(tmp_path):
    d = str(tmp_path / "run")
    args = [f"--model_dir={d}", "--iterations=40", "--checkpoint_every=5"] + TINY
    proc = _popen(args)
    _wait_for_step(proc, 13)
    proc.kill()
    proc.wait()
    killed_at = int(_latest(d).rsplit("-", 1)[1])
    assert killed_at >= 10
    out = run_script(["train.py"] + args).stdout
    assert "resumed from" in out and f"at step {killed_at}" in out
    assert "finished: complete at step 40" in out
    first = [l for l in out.splitlines() if l.startswith("step ")][0]
    assert int(first.split()[1].split("/")[0]) == killed_at + 1


def _history(model_dir):
    from cha_tf import run_config
    return run_config.read_jsonl(os.path.join(model_dir, run_config.HISTORY_FILE))


def _drop_last_history_record(model_dir):
    path = os.path.join(model_dir, "eval_history.jsonl")
    lines = open(path).readlines()
    with open(path, "w") as f:
        f.writelines(lines[:-1])
    return json.loads(lines[-1])


def test_resume_catches_up_an_evaluation_lost_after_its_checkpoint(tmp_path):
    """A machine that dies after step N's checkpoint but during step N's
    evaluation leaves no record of N; the resumed run evaluates N first."""
    d = str(tmp_path / "run")
    flags = TINY + ["--eval_every=3", "--checkpoint_every=3", "--seed=2", f"--model_dir={d}"]
    run_script(["train.py", "--iterations=3"] + flags)
    lost = _drop_last_history_record(d)
    assert lost["step"] == 3 and _history(d) == []
    out = run_script(["train.py", "--iterations=6"] + flags).stdout
    assert "step 3 is due an evaluation that eval_history.jsonl lacks" in out
    history = _history(d)
    assert [h["step"] for h in history] == [3, 6]
    # Same weights, same windows: the caught-up record is the lost one.
    np.testing.assert_allclose(history[0]["average"]["mean"], lost["average"]["mean"], atol=1e-6)
    # The run's last step counts too, and a complete history asks for nothing.
    _drop_last_history_record(d)
    out = run_script(["train.py", "--iterations=6"] + flags).stdout
    assert "step 6 is due an evaluation" in out and "nothing to do" not in out
    assert [h["step"] for h in _history(d)] == [3, 6]
    out = run_script(["train.py", "--iterations=6"] + flags).stdout
    assert "nothing to do" in out and "due an evaluation" not in out
    assert [h["step"] for h in _history(d)] == [3, 6]


def test_sigterm_then_resume_equals_uninterrupted_run(tmp_path):
    common = ["--iterations=16", "--checkpoint_every=100", "--deterministic", "--seed=3"] + TINY
    full = str(tmp_path / "full")
    run_script(["train.py", f"--model_dir={full}"] + common)
    part = str(tmp_path / "part")
    proc = _popen([f"--model_dir={part}"] + common)
    _wait_for_step(proc, 6)
    proc.send_signal(signal.SIGTERM)
    rest = proc.communicate(timeout=300)[0]
    assert proc.returncode == 0, rest
    assert "stopped by SIGTERM" in rest
    stopped = int(_latest(part).rsplit("-", 1)[1])
    assert 6 <= stopped < 16
    run_script(["train.py", f"--model_dir={part}"] + common)
    a, b = _weights(_latest(full)), _weights(_latest(part))
    assert a.keys() == b.keys() and len(a) > 10
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("extra", [[], ["--weight_decay=20"]], ids=["adam", "adamw"])
def test_mirrored_two_cpu_devices_matches_one_device(tmp_path, extra):
    # weight decay 20 at lr 5e-5 shrinks the kernels 1e-3 a step: 10x the tolerance
    common = ["--iterations=5", "--checkpoint_every=100", "--dropout=0", "--seed=1",
              "--deterministic"] + TINY + extra
    one, two = str(tmp_path / "one"), str(tmp_path / "two")
    run_script(["train.py", f"--model_dir={one}"] + common)
    out = run_script(["train.py", f"--model_dir={two}", "--strategy=mirrored",
                      "--num_cpu_devices=2"] + common).stdout
    assert "2 replica(s)" in out
    a, b = _weights(_latest(one)), _weights(_latest(two))
    for name in a:
        np.testing.assert_allclose(a[name], b[name], atol=2e-5, rtol=1e-4, err_msg=name)


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_worker_multi_worker_run_ends_with_identical_weights(tmp_path):
    d = str(tmp_path / "mw")
    ports = [_free_port(), _free_port()]
    cluster = {"worker": [f"localhost:{p}" for p in ports]}
    args = [f"--model_dir={d}", "--iterations=4", "--checkpoint_every=100",
            "--strategy=multi_worker"] + TINY
    procs = [_popen(args, env={"TF_CONFIG": json.dumps(
        {"cluster": cluster, "task": {"type": "worker", "index": i}})}) for i in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    for p, o in zip(procs, outs):
        assert p.returncode == 0, o[-3000:]
    assert "2 replica(s)" in outs[0]
    a = _weights(_latest(d))
    b = _weights(_latest(d, os.path.join("worker-1", "checkpoints")))
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_diverging_run_stops_and_keeps_last_good_checkpoint(tmp_path):
    d = str(tmp_path / "run")
    proc = run_script(["train.py", f"--model_dir={d}", "--iterations=20", "--checkpoint_every=1",
                       "--lr=1e30"] + TINY, check=False)
    assert proc.returncode == 1
    assert "non-finite" in proc.stderr and "Last good checkpoint" in proc.stderr
    latest = _latest(d)
    step = int(latest.rsplit("-", 1)[1])
    assert step < 20
    bad_at = int(proc.stderr.split("at step ")[1].split()[0])
    assert step == bad_at - 1


# Every range and combination check of the settings is asserted in-process by
# tests/test_config.py (TrainConfig, the one place they are made); these start
# train.py itself: absl's parser, the config's error line, and no directory left.
@pytest.mark.parametrize("flags, message", [
    (["--batch=0"], "--batch=0 must be >= 1"),
    (["--no_such_flag=1"], "no_such_flag"),
    (["--deterministic=maybe"], "deterministic"),
    (["--dataset=h36m"], "--data_dir is required"),
    (["--init_from=/nonexistent/run"], "no config.json"),
    (["--lr_schedule=linear"], "lr_schedule"),
    (["--validation=S5"], "--validation='S5': for synthetic, one of the training subjects"),
    (["--validation=S11", "--validation_protocol=64"], "validation_protocol"),
])
def test_bad_flags_fail_before_any_work(tmp_path, flags, message):
    d = str(tmp_path / "run")
    t = time.time()
    proc = run_script(["train.py", f"--model_dir={d}", "--iterations=3"] + TINY[:1] + flags,
                      check=False)
    assert proc.returncode != 0
    assert message in proc.stderr + proc.stdout
    assert not os.path.exists(d)
    assert time.time() - t < 60


def test_resume_with_different_settings_is_refused(tmp_path):
    d = str(tmp_path / "run")
    run_script(["train.py", f"--model_dir={d}", "--iterations=2"] + TINY)
    proc = run_script(["train.py", f"--model_dir={d}", "--iterations=4", "--lr=1e-3"] + TINY,
                      check=False)
    assert proc.returncode != 0 and "different settings" in proc.stderr
    assert _latest(d).endswith("ckpt-2")


def _resume_key_round_trip(tmp_path, flag, key, recorded, refusal):
    """Trains 2 steps with ``flag``; checks that config.json records ``key`` as
    ``recorded``, that a resume without the flag is refused with ``refusal`` and
    leaves the checkpoint, and that a record written before the flag existed
    (``key`` deleted) resumes without it as the default. Returns the run folder
    and the stdout of its first and last runs."""
    d = str(tmp_path / "run")
    first = run_script(["train.py", f"--model_dir={d}", "--iterations=2", flag] + TINY)
    config_path = os.path.join(d, "config.json")
    with open(config_path) as f:
        config = json.load(f)
    assert config["flags"][key] == recorded
    proc = run_script(["train.py", f"--model_dir={d}", "--iterations=4"] + TINY, check=False)
    assert proc.returncode != 0 and refusal in proc.stderr
    assert _latest(d).endswith("ckpt-2")
    del config["flags"][key]
    with open(config_path, "w") as f:
        json.dump(config, f)
    resumed = run_script(["train.py", f"--model_dir={d}", "--iterations=4"] + TINY)
    assert _latest(d).endswith("ckpt-4")
    return d, first.stdout, resumed.stdout


def test_train_phases_is_recorded_and_a_resume_key(tmp_path):
    _, first, resumed = _resume_key_round_trip(tmp_path, "--train_phases=2", "train_phases", 2,
                                               "--train_phases=2 there, 1 now")
    # The synthetic download has 36 training files; an old record reads as one phase.
    assert "loaded 72 training sequences (2 phases of 36 files)" in first
    assert "loaded 36 training sequences," in resumed


def test_weight_decay_is_recorded_and_a_resume_key(tmp_path):
    d, _, _ = _resume_key_round_trip(tmp_path, "--weight_decay=0.5", "weight_decay", 0.5,
                                     "--weight_decay=0.5 there, 0.0 now")
    # An old record reads as plain Adam, so a resume with the flag is now refused.
    proc = run_script(["train.py", f"--model_dir={d}", "--iterations=6", "--weight_decay=0.5"]
                      + TINY, check=False)
    assert proc.returncode != 0 and "--weight_decay=0.0 there, 0.5 now" in proc.stderr
    assert _latest(d).endswith("ckpt-4")


def test_warm_start_from_a_run_and_from_a_pretrained_folder(tmp_path, tiny_run):
    """--init_from starts from the source's weights (one Adam step away) with a fresh optimizer."""
    source = _weights(_latest(tiny_run))
    folder = str(tmp_path / "pretrained")
    run_script(["-m", "cha_tf.pretrained",
                f"--model_dir={tiny_run}", f"--output_dir={folder}", "--dtype=float32"])
    for origin in (tiny_run, folder):
        d = str(tmp_path / ("from_" + os.path.basename(origin)))
        out = run_script(["train.py", f"--model_dir={d}", "--iterations=1", "--lr=1e-4",
                          f"--init_from={origin}"] + TINY).stdout
        assert "warm start from" in out and "finished: complete at step 1" in out
        record = json.load(open(os.path.join(d, "config.json")))["init_from"]
        assert record["checkpoint"].endswith(("ckpt-12", "model.weights.h5"))
        # Both sources hold the tiny run's 12 iterations, which this run counts on from.
        assert record["source_iterations"] == 12
        trained = _weights(_latest(d))
        key = lambda path: path.split("/", 1)[1]  # noqa: E731
        diffs = {key(p): np.abs(v - source[q]).max()
                 for p, v in trained.items() for q in source if key(q) == key(p)}
        assert len(diffs) == len(source)
        # Adam's first step moves each weight by at most lr; a fresh start differs by ~0.1.
        assert max(diffs.values()) <= 1.5e-4 and max(diffs.values()) > 0
        # Resuming keeps the run's own checkpoint and its record of the warm start.
        out = run_script(["train.py", f"--model_dir={d}", "--iterations=2", "--lr=1e-4",
                          f"--init_from={origin}"] + TINY).stdout
        assert "resumed from" in out and "not used" in out
        config = json.load(open(os.path.join(d, "config.json")))
        assert config["init_from"] == record
        assert [s["from_step"] for s in config["starts"]] == [0, 1]
        # eval.py names the weights by all the iterations behind them.
        j = os.path.join(d, "eval.json")
        run_script(["eval.py", f"--model_dir={d}", f"--output_json={j}"])
        assert json.load(open(j))["model"] == f"CHA ({os.path.basename(d)}, ckpt-2 = 14 it.)"


def test_warm_start_refuses_another_architecture(tmp_path, tiny_run):
    d = str(tmp_path / "run")
    proc = run_script(["train.py", f"--model_dir={d}", "--iterations=1", f"--init_from={tiny_run}"]
                      + TINY + ["--filters=4,8,16"], check=False)
    assert proc.returncode != 0
    assert "another architecture" in proc.stderr and "filters" in proc.stderr
    assert not os.path.exists(d)
    proc = run_script(["train.py", f"--model_dir={d}", "--iterations=1", f"--init_from={tiny_run}",
                       "--init_checkpoint=5"] + TINY, check=False)
    assert proc.returncode != 0 and "available steps: [6, 12]" in proc.stderr
    assert "Traceback" not in proc.stderr and not os.path.exists(d)


@pytest.mark.parametrize("args,expected", [
    # Automatic on a small machine: one thread per op, one op per core when training...
    ((0, -1, "training", 2), (1, 2)),
    ((0, -1, "training", 4), (1, 4)),
    # ...every core for one op at a time for a forecast.
    ((0, -1, "inference", 2), (0, 1)),
    # An explicit side is kept and the other shares the cores out.
    ((2, -1, "training", 4), (2, 2)),
    ((0, 1, "training", 2), (2, 1)),
    ((3, 0, "training", 2), (3, 0)),
    # Larger machines keep TensorFlow's defaults.
    ((0, -1, "training", 16), (0, 0)),
    ((0, -1, "inference", 16), (0, 0)),
])
def test_resolve_threads(args, expected):
    from cha_tf.training import resolve_threads
    intra, inter, workload, cores = args
    assert resolve_threads(intra, inter, workload, cores=cores) == expected


def test_resolve_threads_rejects_bad_values():
    from cha_tf.training import resolve_threads
    with pytest.raises(ValueError, match="workload"):
        resolve_threads(workload="serving")
    with pytest.raises(ValueError, match="-2"):
        resolve_threads(0, -2)


def test_evaluated_steps_stay_loadable_beyond_the_recent_checkpoints(tmp_path):
    """Every periodically evaluated step keeps its weights: eval.py reproduces its
    history entry after the recent-checkpoint window has moved on."""
    d = str(tmp_path / "run")
    run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=8",
                                      "--checkpoint_every=1", "--eval_every=2"])
    recent = sorted(os.path.basename(p) for p in glob.glob(os.path.join(d, "checkpoints",
                                                                         "ckpt-*.index")))
    assert recent == [f"ckpt-{s}.index" for s in (4, 5, 6, 7, 8)]
    from cha_tf import loading, run_config
    assert run_config.available_steps(d) == [2, 4, 5, 6, 7, 8]
    assert run_config.checkpoint_path(d, 2).endswith(os.path.join("evaluated", "ckpt-2"))
    out = str(tmp_path / "step2.json")
    run_script(["eval.py", f"--model_dir={d}", "--checkpoint=2", f"--output_json={out}"])
    history = {json.loads(l)["step"]: json.loads(l) for l in open(os.path.join(d, "eval_history.jsonl"))}
    np.testing.assert_allclose(json.load(open(out))["average"]["mean"],
                               history[2]["average"]["mean"], atol=1e-6)
    assert not np.allclose(history[2]["average"]["mean"], history[8]["average"]["mean"])
    bad = run_script(["eval.py", f"--model_dir={d}", "--checkpoint=3"], check=False)
    assert bad.returncode != 0 and "available steps: [2, 4, 5, 6, 7, 8]" in bad.stderr
    assert "Traceback" not in bad.stderr
    # A range names the evaluated steps in it (not the recent ckpt-5): eval.py scores
    # the mean of their weights as the pretrained folder of the same average does.
    assert run_config.resolve_checkpoint_steps(d, "2-6") == [2, 4, 6]
    folder, by_range = str(tmp_path / "mean_2_6"), str(tmp_path / "range.json")
    run_script(["-m", "cha_tf.pretrained", f"--model_dir={d}", "--checkpoint=2-6",
                f"--output_dir={folder}", "--dtype=float32"])
    averaged = run_config.read_run_config(folder)["pretrained"]["source"]["averaged_checkpoints"]
    assert [os.path.basename(p) for p in averaged] == ["ckpt-2", "ckpt-4", "ckpt-6"]
    by_range_run = run_script(["eval.py", f"--model_dir={d}", "--checkpoint=2-6",
                               f"--output_json={by_range}"])
    assert "loaded the mean of 3 checkpoints, steps 2 to 6, ending at " in by_range_run.stdout
    run_script(["eval.py", f"--model_dir={folder}", f"--output_json={out}"])
    mean = json.load(open(by_range))
    assert mean["averaged_steps"] == [2, 4, 6]
    assert "mean of 3 checkpoints, steps 2 to 6" in mean["model"]
    np.testing.assert_allclose(mean["average"]["mean"], json.load(open(out))["average"]["mean"],
                               atol=1e-6)
    assert not np.allclose(mean["average"]["mean"], history[6]["average"]["mean"], atol=1e-4)
    with pytest.raises(ValueError, match="is a pretrained folder"):
        loading.named_steps(folder, "2-6")
    bad = run_script(["eval.py", f"--model_dir={d}", "--checkpoint=5-5"], check=False)
    assert bad.returncode != 0 and "holds no evaluated step" in bad.stderr
    assert "evaluated steps with kept weights: [2, 4, 6, 8]" in bad.stderr
    # --keep_evaluated=false keeps only the recent checkpoints.
    d2 = str(tmp_path / "run2")
    run_script(["train.py"] + TINY + [f"--model_dir={d2}", "--iterations=2", "--eval_every=2",
                                      "--keep_evaluated=false"])
    assert not os.path.exists(os.path.join(d2, "checkpoints", "evaluated"))


def test_iterations_behind_a_warm_start():
    from cha_tf.run_config import iterations_before, total_iterations
    scratch = {"init_from": None}
    assert iterations_before(scratch) == 0 and total_iterations(scratch, "c/ckpt-40") == 40
    from_run = {"init_from": {"checkpoint": "/r/a/checkpoints/ckpt-700", "source_iterations": 900}}
    assert iterations_before(from_run) == 900 and total_iterations(from_run, "ckpt-50") == 950
    # Records written before source_iterations: the source's ckpt-N, or the
    # checkpoint a pretrained source was made from.
    assert iterations_before({"init_from": {"checkpoint": "/r/a/checkpoints/ckpt-700"}}) == 700
    old_pretrained = {"init_from": {"checkpoint": "/p/cmu/weights.npz", "pretrained_from": {
        "checkpoint": "runs/cmu_paper/checkpoints/ckpt-502"}}}
    assert iterations_before(old_pretrained) == 502
    assert iterations_before({"init_from": {"checkpoint": "/p/x/weights.npz"}}) is None
    assert total_iterations({"init_from": {"checkpoint": "/p/x/weights.npz"}}, "ckpt-5") is None
    # A pretrained folder's config counts the run it was made from.
    folder = dict(old_pretrained, pretrained={"source": {"checkpoint": "runs/c/checkpoints/ckpt-3000"}})
    assert total_iterations(folder, "/p/new/weights.npz") == 3502


def test_checkpoint_step():
    from cha_tf.run_config import checkpoint_step
    assert checkpoint_step("/runs/a/checkpoints/ckpt-2750") == 2750
    assert checkpoint_step("checkpoints/evaluated/ckpt-5.index") == 5
    assert checkpoint_step("pretrained/h36m/weights.npz") is None
    assert checkpoint_step("ckpt-latest") is None


def test_learning_rate_schedules():
    from cha_tf.training import learning_rate_schedule
    assert learning_rate_schedule(5e-5) == 5e-5
    cosine = learning_rate_schedule(1e-3, "cosine", decay_steps=10, final_lr=1e-4)
    at = lambda s, t: float(s(t))  # noqa: E731
    assert at(cosine, 0) == pytest.approx(1e-3)
    assert at(cosine, 5) == pytest.approx(5.5e-4)  # half way down the half cosine
    assert at(cosine, 10) == pytest.approx(1e-4) and at(cosine, 50) == pytest.approx(1e-4)
    assert at(cosine, 2) > at(cosine, 3) > at(cosine, 8)
    exponential = learning_rate_schedule(1e-3, "exponential", decay_steps=100, decay_rate=0.5)
    assert at(exponential, 100) == pytest.approx(5e-4) and at(exponential, 50) == pytest.approx(
        1e-3 * 0.5 ** 0.5)
    for kwargs, message in ((dict(schedule="step"), "unknown"), (dict(schedule="cosine"),
                            "decay_steps >= 1"), (dict(schedule="cosine", decay_steps=5,
                            final_lr=1.0), r"\[0, 0.001\]"), (dict(schedule="exponential",
                            decay_steps=5, decay_rate=1.5), r"\(0, 1\]")):
        with pytest.raises(ValueError, match=message):
            learning_rate_schedule(1e-3, **kwargs)


def test_lr_schedule_record():
    from cha_tf.run_config import lr_schedule_record
    # Records from before --lr_schedule read as the constant rate they trained at.
    assert lr_schedule_record({"lr": 5e-5, "iterations": 100}) == {"schedule": "constant",
                                                                  "lr": 5e-5}
    flags = {"lr": 1e-3, "iterations": 400, "lr_schedule": "cosine", "lr_decay_steps": 0,
             "lr_final": 1e-5, "lr_decay_rate": 0.95}
    assert lr_schedule_record(flags) == {"schedule": "cosine", "lr": 1e-3, "decay_steps": 400,
                                         "final_lr": 1e-5}
    assert lr_schedule_record(dict(flags, lr_schedule="exponential", lr_decay_steps=50)) == {
        "schedule": "exponential", "lr": 1e-3, "decay_steps": 50, "decay_rate": 0.95}


def test_cosine_schedule_resumes_where_it_stopped(tmp_path):
    """A run stopped half way down a cosine and resumed ends where an uninterrupted run does;
    resuming with another schedule is refused, and the log holds the rate of every step."""
    common = ["--checkpoint_every=100", "--deterministic", "--seed=2", "--lr=1e-3",
              "--lr_schedule=cosine", "--lr_decay_steps=8", "--lr_final=1e-4"] + TINY
    full, part = str(tmp_path / "full"), str(tmp_path / "part")
    run_script(["train.py", f"--model_dir={full}", "--iterations=8"] + common)
    run_script(["train.py", f"--model_dir={part}", "--iterations=4"] + common)
    refused = run_script(["train.py", f"--model_dir={part}", "--iterations=8"] + common
                         + ["--lr_final=0"], check=False)
    assert refused.returncode != 0 and "lr_schedule" in refused.stderr
    assert "'final_lr': 0.0001" in refused.stderr and _latest(part).endswith("ckpt-4")
    out = run_script(["train.py", f"--model_dir={part}", "--iterations=8"] + common).stdout
    assert "resumed from" in out and "lr 0.0001 " in out
    a, b = _weights(_latest(full)), _weights(_latest(part))
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    rates = [json.loads(l)["lr"] for l in open(os.path.join(part, "metrics.jsonl"))]
    assert len(rates) == 8 and rates == sorted(rates, reverse=True)
    assert rates[3] == pytest.approx(1e-4 + 0.9e-3 * 0.5 * (1 + np.cos(np.pi * 4 / 8)))
    assert rates[-1] == pytest.approx(1e-4)
    assert json.load(open(os.path.join(part, "config.json")))["lr_schedule"]["decay_steps"] == 8


def test_bf16_on_a_cpu_without_bf16_products_warns(tmp_path):
    """--precision=mixed_bfloat16 names the CPU and the missing flags; with them it is quiet."""
    for name, flags, warns in (("epyc", "fpu avx avx2 fma", True),
                               ("xeon", "fpu avx2 avx512_bf16 amx_bf16", False)):
        cpuinfo = tmp_path / f"cpuinfo_{name}"
        cpuinfo.write_text(f"processor\t: 0\nmodel name\t: Test {name}\nflags\t\t: {flags}\n")
        proc = run_script(["train.py", f"--model_dir={tmp_path / name}", "--iterations=1",
                           "--precision=mixed_bfloat16"] + TINY,
                          env={"CHA_CPUINFO": str(cpuinfo)})
        warned = "without native bfloat16 products (Test epyc" in proc.stderr
        assert warned == warns, proc.stderr[-2000:]


def test_validation_split_is_scored_and_selects_a_step(tmp_path, tiny_run):
    """--validation holds S11 out, each evaluation scores it, and
    --checkpoint=best_validation picks the evaluated step of lowest error."""
    d = str(tmp_path / "run")
    out = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=6", "--lr=3e-3",
                                            "--eval_every=2", "--validation=S11",
                                            "--validation_protocol=256"]).stdout
    assert "validation: S11 held out of training, 256 windows" in out
    assert out.count("validation (S11, 256) average") == 3
    history = [json.loads(line) for line in open(os.path.join(d, "eval_history.jsonl"))]
    assert [h["step"] for h in history] == [2, 4, 6]
    assert all(h["validation"]["holdout"] == "S11" and len(h["validation"]["average"]["mean"]) == 8
               for h in history)
    # 256 validation windows per action beside the paper's 8 test windows.
    assert all(h["protocol"] == "srnn8" and h["validation"]["protocol"] == "256"
               and h["validation"]["split"] == "validation" for h in history)
    assert {a: v["num_windows"] for a, v in history[0]["validation"]["actions"].items()} == {
        a: 256 for a in history[0]["actions"]}
    assert {v["num_windows"] for v in history[0]["actions"].values()} == {8}
    # Validation and test windows are different data: their errors differ.
    assert not np.allclose(history[0]["validation"]["average"]["mean"],
                           history[0]["average"]["mean"])
    config = json.load(open(os.path.join(d, "config.json")))
    assert config["flags"]["validation"] == "S11"
    assert config["train_files"] and not [n for n in config["train_files"] if "/S11/" in n]
    from cha_tf import run_config
    scores = {h["step"]: np.mean(h["validation"]["average"]["mean"]) for h in history}
    best = min(scores, key=lambda k: (scores[k], k))
    assert run_config.best_validation_step(d)[0] == best
    assert f"best validation step so far: {best}" in out
    picked = str(tmp_path / "best.json")
    run_script(["eval.py", f"--model_dir={d}", "--checkpoint=best_validation",
                f"--output_json={picked}"])
    np.testing.assert_allclose(json.load(open(picked))["average"]["mean"],
                               history[[h["step"] for h in history].index(best)]["average"]["mean"],
                               atol=1e-6)
    # eval.py scores the split itself: the same numbers as the history's entry.
    picked_validation = str(tmp_path / "best_validation.json")
    md = str(tmp_path / "best_validation.md")
    out = run_script(["eval.py", f"--model_dir={d}", "--checkpoint=best_validation",
                      "--validation=S11", "--protocol=256", f"--output_json={picked_validation}",
                      f"--output_md={md}", f"--plot_dir={tmp_path / 'plots'}"])
    # Its plots are named as the split's, beside (not over) the test set's.
    assert {"synthetic_validation_error_vs_horizon_256.png", "synthetic_validation_walking_w0.png",
            "synthetic_validation_walking_w0.gif"} <= set(os.listdir(tmp_path / "plots"))
    scored = json.load(open(picked_validation))
    assert scored["split"] == "validation" and scored["holdout"] == "S11"
    np.testing.assert_allclose(
        scored["average"]["mean"],
        history[[h["step"] for h in history].index(best)]["validation"]["average"]["mean"],
        atol=1e-6)
    assert "not the test set" in out.stdout and "weights were trained on" not in out.stderr
    assert "validation split (S11 held out of training)" in open(md).read()
    published = str(tmp_path / "published")
    run_script(["tools/publish_run.py", f"--model_dir={d}", f"--output_dir={published}",
                "--checkpoint=best_validation", "--plot_actions="])  # no strip / GIF to look at
    record = json.load(open(os.path.join(published, "run.json")))
    assert record["checkpoint_selection"]["step"] == best == record["iterations_this_run"]
    assert record["checkpoint_selection"]["holdout"] == "S11"
    assert record["checkpoint_selection"]["protocol"] == "256"
    assert record["checkpoint"].endswith(f"ckpt-{best}")
    # Another holdout is another training set: resuming with it is refused.
    proc = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=8", "--lr=3e-3",
                                             "--eval_every=2", "--validation=S9"], check=False)
    assert proc.returncode != 0 and "--validation=S11 there, S9 now" in proc.stderr
    # So is another validation draw, whose errors would not compare with these.
    proc = run_script(["train.py"] + TINY + [f"--model_dir={d}", "--iterations=8", "--lr=3e-3",
                                             "--eval_every=2", "--validation=S11"], check=False)
    assert proc.returncode != 0 and "--validation_protocol=256 there, srnn8 now" in proc.stderr
    # A run without a validation split has nothing to select.
    plain = str(tmp_path / "plain")
    run_script(["train.py"] + TINY + [f"--model_dir={plain}", "--iterations=2", "--eval_every=2"])
    bad = run_script(["eval.py", f"--model_dir={plain}", "--checkpoint=best_validation"],
                     check=False)
    assert bad.returncode != 0 and "has no validation errors" in bad.stderr
    assert "Traceback" not in bad.stderr
    # Warm-start weights that trained on the held-out files are named as such.
    warm = run_script(["train.py"] + TINY + [f"--model_dir={tmp_path / 'warm'}", "--iterations=2",
                                             "--eval_every=2", "--validation=S11",
                                             f"--init_from={tiny_run}"])
    assert "were trained on 6 file(s) this run holds out" in warm.stderr
    assert "h3.6m/dataset/S11/" in warm.stderr
    # eval.py --validation names weights that trained on the held-out files,
    # also through a warm start (the run above trained on S11 itself).
    for model_dir in (tiny_run, str(tmp_path / "warm")):
        seen = run_script(["eval.py", f"--model_dir={model_dir}", "--validation=S11"])
        assert "weights were trained on 6 of the held-out files" in seen.stderr, model_dir
    bad = run_script(["eval.py", f"--model_dir={d}", "--validation=S5"], check=False)
    assert bad.returncode != 0 and "S5 is the test subject" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_training_files_follow_warm_starts(tmp_path):
    """What a run's weights saw: its own files and those of the runs it was
    warm-started from, through a chain that may loop back on itself."""
    from cha_tf import run_config

    def run(name, files, source=None):
        folder = tmp_path / name
        config = {"train_files": files, "init_from": {"path": str(tmp_path / source)}
                  if source else None}
        run_config.write_json_atomic(str(folder / "config.json"), config)
        return config

    run("a", ["S1/x.txt", "S11/y.txt"], source="a")  # a pretrained folder names itself
    b = run("b", ["S1/x.txt", "S6/z.txt"], source="a")
    assert run_config.training_files(b) == (["S1/x.txt", "S6/z.txt", "S11/y.txt"], True)
    c = run("c", ["S7/w.txt"], source="gone")
    assert run_config.training_files(c) == (["S7/w.txt"], False)
    assert run_config.training_files({"train_files": ["S8/v.txt"]}) == (["S8/v.txt"], True)


def test_checkpoint_ranges_name_the_evaluated_steps(tmp_path):
    """--checkpoint parts: N, A-B (the evaluated steps inside, in order) and
    best_validation alone; errors name the part at fault and what the run has."""
    from cha_tf import run_config
    d = str(tmp_path)
    for folder, steps in (("checkpoints", (40, 45, 50)),
                          ("checkpoints/evaluated", (10, 20, 30, 40, 50))):
        os.makedirs(os.path.join(d, folder), exist_ok=True)
        for step in steps:
            open(os.path.join(d, folder, f"ckpt-{step}.index"), "w").close()
    assert run_config.evaluated_steps(d) == [10, 20, 30, 40, 50]
    assert run_config.resolve_checkpoint_steps(d, "20-45") == [20, 30, 40]
    assert run_config.resolve_checkpoint_steps(d, "45, 10-20") == [45, 10, 20]
    assert run_config.resolve_checkpoint_steps(d, "") == []
    assert run_config.named_steps(d, "30-30") == [30]
    assert run_config.named_steps(d, "7") == [7]  # whether it exists: checkpoint_path's error
    for spec in (None, "", "best_validation", os.path.join(d, "checkpoints", "ckpt-45")):
        assert run_config.named_steps(d, spec) is None
    for spec, message in (("11-19", "range '11-19' holds no evaluated step"),
                          ("30-20", "range '30-20' ends before it starts"),
                          ("10-30,20", r"steps \[20\] are listed more than once"),
                          ("10,last", "'last' is neither a step number nor a range"),
                          ("10,-5", "'-5' is neither")):
        with pytest.raises(ValueError, match=message):
            run_config.resolve_checkpoint_steps(d, spec)
    with pytest.raises(ValueError, match=r"kept weights: \[10, 20, 30, 40, 50\]"):
        run_config.named_steps(d, "51-99")
    with open(os.path.join(d, run_config.HISTORY_FILE), "w") as f:
        for step, error in ((10, 1.2), (20, 0.9), (30, 1.1)):
            f.write(json.dumps({"step": step, "validation": {
                "holdout": "S11", "average": {"mean": [error, error]}}}) + "\n")
    assert run_config.resolve_checkpoint_steps(d, "best_validation") == [20]


def test_best_validation_step_reads_the_history(tmp_path):
    from cha_tf import run_config
    path = tmp_path / "eval_history.jsonl"

    def line(step, validation=None):
        entry = {"step": step, "average": {"mean": [9.0, 9.0]}}
        if validation is not None:
            entry["validation"] = {"holdout": "S11", "average": {"mean": validation}}
        return json.dumps(entry) + "\n"

    with pytest.raises(ValueError, match="has no validation errors"):
        run_config.best_validation_step(str(tmp_path))
    path.write_text(line(2, [1.0, 1.0]) + line(4, [0.5, 0.7]) + line(6, [0.7, 0.5]) + line(8))
    assert run_config.validation_history(str(tmp_path)) == [
        (2, "S11", 1.0), (4, "S11", pytest.approx(0.6)), (6, "S11", pytest.approx(0.6))]
    assert run_config.best_validation_step(str(tmp_path))[0] == 4  # the earlier of a tie
    assert run_config.resolve_checkpoint_spec(str(tmp_path), "best_validation") == "4"
    assert run_config.resolve_checkpoint_spec(str(tmp_path), "6") == "6"
    assert run_config.resolve_checkpoint_spec(str(tmp_path), None) is None
    # A step evaluated again (a resumed run) counts with its first entry, the one
    # whose weights checkpoints/evaluated/ keeps.
    path.write_text(path.read_text() + line(2, [0.1, 0.1]) + line(6, [0.1, 0.1]))
    assert run_config.best_validation_step(str(tmp_path))[0] == 4
    path.write_text(line(6, [0.1, 0.1]) + path.read_text())
    assert run_config.best_validation_step(str(tmp_path))[:2] == (6, "S11")
    # Errors of different draws or held-out splits are not compared.
    kept = path.read_text()
    mixed = {"step": 10, "average": {"mean": [1.0]},
             "validation": {"holdout": "S11", "protocol": "256", "average": {"mean": [0.01]}}}
    path.write_text(kept + json.dumps(mixed) + "\n")
    with pytest.raises(ValueError, match=r"mixes window protocols \(None: steps 2-6; 256: "
                                         r"steps 10-10\)"):
        run_config.best_validation_step(str(tmp_path))
    mixed["validation"].update(holdout="S9", protocol=None)
    path.write_text(kept + json.dumps(mixed) + "\n")
    with pytest.raises(ValueError, match="mixes held-out splits"):
        run_config.best_validation_step(str(tmp_path))
    path.write_text(kept)
    # A line cut short by a crash is skipped with a warning naming it, and the
    # next record appended after it stays readable.
    path.write_text(path.read_text() + '{"step": 12, "validation": {"aver')
    run_config.append_jsonl(str(path), {"step": 14, "validation": {
        "holdout": "S11", "average": {"mean": [0.05, 0.05]}}})
    with pytest.warns(UserWarning, match="eval_history.jsonl, line 8: not JSON"):
        assert run_config.best_validation_step(str(tmp_path))[:2] == (14, "S11")
    assert path.read_text().count("\n") == 9


def test_evaluations_reuse_one_traced_predictor_that_follows_training(tmp_path, synthetic_dataset):
    """Every periodic evaluation scores with the trainer's one predictor: traced once
    per input shape for the run (not once per evaluation), and reading the weights
    as they train (each evaluation scores the current step)."""
    import data_utils
    ds = synthetic_dataset
    predictors = []

    def evaluate_fn(predictor):
        predictors.append(predictor)
        return data_utils.evaluate_with_validation(predictor, ds)

    trainer = tiny_trainer(ds, tmp_path / "run", 6, evaluate_fn, checkpoint_every=0)
    trainer.run()
    history = [json.loads(line) for line in open(tmp_path / "run" / "eval_history.jsonl")]
    assert [h["step"] for h in history] == [2, 4, 6]
    assert len(predictors) == 3 and all(p is predictors[0] for p in predictors)
    # One shape (8 windows per action): traced once for the three evaluations.
    assert predictors[0].function.experimental_get_tracing_count() == 1
    means = [h["average"]["mean"] for h in history]
    assert not np.allclose(means[0], means[1]) and not np.allclose(means[1], means[2])
    # The last evaluation is that of the final weights, as a fresh predictor scores them.
    from cha_tf.predictors import keras_predictor
    fresh = data_utils.evaluate(keras_predictor(trainer.model), ds, with_mpjpe=False)
    np.testing.assert_allclose(fresh["average"]["mean"], means[-1], rtol=1e-6)


def test_sharded_evaluations_score_what_one_part_does(tmp_path, synthetic_dataset):
    """Trainer(eval_shards=2): the periodic evaluation splits its batches in two parts
    (one per inter-op thread under training's one thread per op) and scores what an
    unsharded predictor of the same weights scores, up to float rounding."""
    import data_utils
    from cha_tf.predictors import keras_predictor
    ds = synthetic_dataset
    history = []

    def evaluate_fn(predictor):
        history.append((predictor, data_utils.evaluate_with_validation(predictor, ds)))
        return history[-1][1]

    def make(**kwargs):
        return tiny_trainer(ds, tmp_path / "run", 4, evaluate_fn, checkpoint_every=0, **kwargs)

    with pytest.raises(ValueError, match="eval_shards must be >= 1, got 0"):
        make(eval_shards=0)
    trainer = make(eval_shards=2)
    trainer.run()
    assert len(history) == 2 and all(p.shards == 2 for p, _ in history)
    assert history[0][0] is history[1][0]
    one_part = data_utils.evaluate(keras_predictor(trainer.model), ds, with_mpjpe=False)
    np.testing.assert_allclose(history[-1][1]["average"]["mean"], one_part["average"]["mean"],
                               atol=1e-5)
