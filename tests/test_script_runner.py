"""The tests' script runner (tests/script_runner.py) behaves as a fresh ``python``."""

import subprocess

import pytest

from conftest import run_script

_REPORT = ("import json, os, sys; "
           "print(json.dumps([sys.argv, os.getcwd(), sys.path[0], os.environ.get('CHA_PROBE'), "
           "__name__])); print('to stderr', file=sys.stderr); sys.exit(int(sys.argv[1]))")


@pytest.mark.parametrize("status", [0, 3])
def test_a_forked_run_sees_what_a_fresh_python_sees(status, monkeypatch):
    monkeypatch.setenv("CHA_PROBE", "set after the server started")
    forked = run_script(["-c", _REPORT, str(status), "--flag=x"], check=False)
    fresh = run_script(["-c", _REPORT, str(status), "--flag=x"], check=False, fresh=True)
    assert forked.returncode == fresh.returncode == status
    assert forked.stdout == fresh.stdout and "set after the server started" in forked.stdout
    assert forked.stderr.strip().endswith("to stderr")


def test_scripts_and_modules_run_as_main_with_their_exit_status(tmp_path):
    # A usage error of a script and of a module: status 2 and its one line, as fresh.
    for args in (["eval.py", "--protocol=nope"], ["-m", "cha_tf.export", "--format=nope"]):
        forked, fresh = run_script(args, check=False), run_script(args, check=False, fresh=True)
        assert forked.returncode == fresh.returncode == 2, forked.stderr
        assert forked.stderr.splitlines()[0] == fresh.stderr.splitlines()[0]
    # An uncaught exception prints its traceback and ends with status 1.
    proc = run_script(["-c", "raise ValueError('boom')"], check=False)
    assert proc.returncode == 1 and "ValueError: boom" in proc.stderr


def test_a_run_past_its_timeout_is_killed():
    with pytest.raises(subprocess.TimeoutExpired):
        run_script(["-c", "import time; print('started', flush=True); time.sleep(60)"],
                   timeout=2)
    assert run_script(["-c", "print('next')"]).stdout == "next\n"  # the server goes on


def test_popen_streams_lines_takes_signals_and_close_kills_what_is_left(tmp_path):
    import os
    import signal

    from conftest import ROOT, script_env
    from script_runner import ScriptRunner
    runner = ScriptRunner(ROOT)
    loop = ("import signal, sys, time\n"
            "signal.signal(signal.SIGTERM, lambda *a: (print('got SIGTERM', flush=True), "
            "sys.exit(0)))\n"
            "for i in range(600):\n"
            "    print(f'line {i}', flush=True); print('err', file=sys.stderr, flush=True)\n"
            "    time.sleep(0.05)\n")
    try:
        proc = runner.popen(["-c", loop], script_env())
        assert next(proc.stdout) == "line 0\n" and proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0 and rest.rstrip().endswith("got SIGTERM")
        left = runner.popen(["-c", loop], script_env())  # never waited for
        assert next(left.stdout).startswith("line")
    finally:
        runner.close()
    assert runner.server.poll() is not None
    with pytest.raises(ProcessLookupError):
        os.kill(left.pid, 0)


def test_popen_output_read_to_its_end_ends_when_the_run_does():
    """Iterating a forked run's output to the end stops once it exited (a test that
    waits for a line the run never prints then fails instead of hanging)."""
    from conftest import popen_script
    proc = popen_script(["-c", "import sys; print('one'); print('two', file=sys.stderr); "
                               "sys.stdout.write('no newline'); sys.exit(4)"])
    assert list(proc.stdout) in (["one\n", "two\n", "no newline"],
                                 ["two\n", "one\n", "no newline"])
    assert proc.poll() == 4
