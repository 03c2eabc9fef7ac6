"""tools/publish_run.py on a tiny synthetic run (subprocesses)."""

import json
import os

import pytest

from conftest import run_script

pytestmark = pytest.mark.slow


def test_publish_writes_everything_and_replaces_previous_results(tiny_run, tmp_path):
    out, pre = str(tmp_path / "results"), str(tmp_path / "pretrained")
    run_script(["tools/publish_run.py", f"--model_dir={tiny_run}", f"--output_dir={out}",
                f"--pretrained_dir={pre}", "--checkpoint=6", f"--compare={tiny_run}"])
    names = set(os.listdir(out))
    assert {"eval_srnn8.json", "eval_srnn8.md", "eval_srnn8.txt", "eval_256.json", "eval_256.md",
            "metrics.jsonl", "eval_history.jsonl", "run.json", "training_curves.png",
            "plots"} <= names
    record = json.load(open(os.path.join(out, "run.json")))
    assert record["iterations"] == record["iterations_this_run"] == 6
    assert record["published_from"] == f"{os.path.abspath(pre)} (outside the project)"
    # A run outside the project is named by its absolute path, not by "../".
    assert record["checkpoint"] == os.path.join(os.path.abspath(tiny_run), "checkpoints", "ckpt-6")
    assert "float16" in record["model"] and len(record["average_srnn8"]) == 8
    assert record["init_from"] is None and record["command"].startswith("train.py")
    coverage = json.load(open(os.path.join(tiny_run, "config.json")))["train_coverage"]
    assert record["train_coverage"] == coverage and coverage["walking"]["files"] == 12
    assert record["eval_precision"] == "float32"  # the run's own
    assert {"model.weights.h5", "eval_srnn8.json", "eval_srnn8.md", "eval_256.json",
            "eval_256.md"} <= set(os.listdir(pre))
    assert (json.load(open(os.path.join(pre, "eval_srnn8.json")))["average"]
            == json.load(open(os.path.join(out, "eval_srnn8.json")))["average"])

    # A refused pretrained folder fails before anything is touched.
    before = open(os.path.join(out, "run.json")).read()
    proc = run_script(["tools/publish_run.py", f"--model_dir={tiny_run}", f"--output_dir={out}",
                       f"--pretrained_dir={pre}"], check=False)
    assert proc.returncode != 0 and "never overwritten" in proc.stderr
    assert open(os.path.join(out, "run.json")).read() == before

    # Republishing another checkpoint replaces the folder as a whole; --precision
    # reaches eval.py.
    # (--plot_actions= : no skeleton strip or GIF, ~10 s each, where none is looked at)
    run_script(["tools/publish_run.py", f"--model_dir={tiny_run}", f"--output_dir={out}",
                "--precision=mixed_bfloat16", "--plot_actions="])
    record = json.load(open(os.path.join(out, "run.json")))
    assert record["iterations"] == 12 and ", float16" not in record["model"]
    assert record["eval_precision"] == "mixed_bfloat16"
    assert record["model"].endswith("mixed_bfloat16 compute)")
    assert sorted(os.listdir(tmp_path)) == ["pretrained", "results"]

    # A list of steps publishes their averaged weights (full precision, from a
    # scratch folder that is removed), the run counted to the last of them.
    swa = str(tmp_path / "swa")
    run_script(["tools/publish_run.py", f"--model_dir={tiny_run}", f"--output_dir={swa}",
                "--checkpoint=12,6", "--plot_actions="])
    record = json.load(open(os.path.join(swa, "run.json")))
    assert record["iterations"] == record["iterations_this_run"] == 12
    assert [os.path.basename(p) for p in record["averaged_checkpoints"]] == ["ckpt-12", "ckpt-6"]
    assert all(os.path.isabs(p) for p in record["averaged_checkpoints"])
    assert record["checkpoint_flag"] == "12,6"
    assert "mean of 2 checkpoints up to ckpt-12, float32" in record["model"]
    assert record["average_srnn8"] != json.load(open(os.path.join(out, "run.json")))["average_srnn8"]
    # Compared, an averaged folder is drawn as its model's point beside its curve.
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "tools"))
    import publish_run  # one import per process: it defines absl flags
    assert publish_run._averaged_point(swa, "swa") == {
        "swa: mean of 2 checkpoints": (12, [80, 160, 320, 400, 560, 720, 840, 1000],
                                       record["average_srnn8"])}
    assert publish_run._averaged_point(out, "single") == {}  # one checkpoint: its curve has it
    assert publish_run._averaged_point(tiny_run, "run") == {}
    run_script(["tools/publish_run.py", f"--model_dir={tiny_run}",
                f"--output_dir={tmp_path / 'beside'}", f"--compare={swa}", "--plot_actions="])
    proc = run_script(["tools/publish_run.py", f"--model_dir={tiny_run}", f"--output_dir={swa}",
                       "--checkpoint=6,7"], check=False)
    assert proc.returncode != 0 and "available steps" in proc.stderr
    proc = run_script(["tools/publish_run.py", f"--model_dir={tiny_run}", f"--output_dir={swa}",
                       "--checkpoint=1-11,12"], check=False)  # tiny_run evaluated step 12 only
    assert proc.returncode != 0 and "range '1-11' holds no evaluated step" in proc.stderr
    assert json.load(open(os.path.join(swa, "run.json"))) == record  # left as it was


def test_warm_started_runs_are_drawn_from_their_source_step(tmp_path):
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "tools"))
    import publish_run
    run = tmp_path / "ft"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(
        {"init_from": {"checkpoint": "/x/runs/a/checkpoints/ckpt-700"}}))
    (run / "metrics.jsonl").write_text('{"step": 10, "loss": 1.0}\n')
    (run / "eval_history.jsonl").write_text('{"step": 150, "horizons_ms": [80], '
                                            '"average": {"mean": [0.4]}}\n')
    label, metrics, history = publish_run._shifted(str(run))
    assert label == "ft (warm start at step 700)"
    assert metrics[0]["step"] == 710 and history[0]["step"] == 850
    # A warm start from a pretrained folder counts on from the run the folder was made from.
    (run / "config.json").write_text(json.dumps({"init_from": {
        "checkpoint": "/x/pretrained/cmu/weights.npz",
        "pretrained_from": {"checkpoint": "runs/cmu_paper/checkpoints/ckpt-502"}}}))
    label, metrics, history = publish_run._shifted(str(run))
    assert label == "ft (warm start at step 502)" and history[0]["step"] == 652
    (run / "config.json").write_text(json.dumps({"init_from": None}))
    label, metrics, _ = publish_run._shifted(str(run))
    assert label == "ft" and metrics[0]["step"] == 10
    # A published results folder (run.json, no config.json) is drawn too.
    os.remove(run / "config.json")
    (run / "run.json").write_text(json.dumps({"init_from": {"source_iterations": 40}}))
    label, metrics, _ = publish_run._shifted(str(run))
    assert label == "ft (warm start at step 40)" and metrics[0]["step"] == 50
    os.remove(run / "run.json")
    with pytest.raises(Exception, match="neither config.json"):
        publish_run._shifted(str(run))


def test_failed_publish_removes_the_pretrained_folder_it_made(tiny_run, tmp_path, monkeypatch):
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "tools"))
    import publish_run
    from absl import app, flags
    out, pre = str(tmp_path / "results"), str(tmp_path / "pretrained")

    def failing_eval(tmp, source_dir, checkpoint, precision):
        assert os.path.isdir(pre) and source_dir == os.path.abspath(pre)  # made before scoring
        raise app.Error("scoring failed (simulated)")

    monkeypatch.setattr(publish_run, "_evaluate_into", failing_eval)
    flags.FLAGS(["publish_run", f"--model_dir={tiny_run}", f"--output_dir={out}",
                 f"--pretrained_dir={pre}"])
    try:
        with pytest.raises(app.Error, match="simulated"):
            publish_run.main(["publish_run"])
    finally:
        flags.FLAGS.unparse_flags()
    assert not os.path.exists(pre) and not os.path.exists(out)
    assert [n for n in os.listdir(tmp_path) if n.startswith(".publish-")] == []
