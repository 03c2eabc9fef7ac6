"""Run the project's scripts in forks of one pre-imported Python (tests only).

Each ``python train.py ...`` of a test used to pay TensorFlow's import (about 9 CPU
seconds on a 2-core machine) before doing anything. ``ScriptRunner`` starts one
server per pytest worker that imports TensorFlow, Keras and the package once and
never runs an op; every script run is a ``fork()`` of it that sets the
environment, working folder, ``sys.argv`` and ``sys.path[0]`` as ``python`` would,
sends fd 1 and 2 to files, and runs the script as ``__main__`` (``runpy``). Its exit
status is the script's. The fork holds no TensorFlow runtime (the server never made
one), so each run starts its own, as a fresh process does.

What differs from a fresh process: the modules are already imported (a test that
checks what a script imports, or what TensorFlow prints while it loads, asks
``run_script(..., fresh=True)``) and a script run with ``env=`` always gets a fresh
process (variables TensorFlow reads while it loads). ``CHA_TEST_FRESH=1`` runs every
script fresh.

Protocol: the client writes one JSON line per run (``args``, ``env``, ``cwd``,
``stdout``, ``stderr`` file paths); the server answers ``{"pid": N}`` when the fork
starts and ``{"returncode": N}`` when it ends (negative: killed by that signal).
"""

import json
import os
import select
import signal
import subprocess
import sys
import tempfile

PRELOAD = ("tensorflow", "keras", "numpy", "absl.flags", "absl.app", "data_utils",
           "data_utils.plots", "cha_tf", "cha_tf.model", "cha_tf.training",
           "cha_tf.train_lib", "cha_tf.loading", "cha_tf.serving", "cha_tf.predictors",
           "cha_tf.runtime", "cha_tf.optimization", "cha_tf.config")


# ---------------------------------------------------------------- the server
def _python_path0(args, cwd):
    """``sys.path[0]`` as ``python ARGS`` sets it."""
    if args[0] in ("-m", "-c"):
        return cwd if args[0] == "-m" else ""
    return os.path.dirname(os.path.abspath(os.path.join(cwd, args[0])))


def _run_as_main(args):
    """Run ``python ARGS``'s program in this process; returns its exit status."""
    import runpy
    import traceback
    try:
        if args[0] == "-c":
            sys.argv = ["-c"] + list(args[2:])
            exec(compile(args[1], "<string>", "exec"), {"__name__": "__main__"})
        elif args[0] == "-m":
            sys.argv = [args[1]] + list(args[2:])
            sys.modules.pop(args[1], None)  # as `python -m`: executed fresh, no warning
            runpy.run_module(args[1], run_name="__main__", alter_sys=True)
        else:
            sys.argv = list(args)
            runpy.run_path(args[0], run_name="__main__")
        return 0
    except SystemExit as e:
        if e.code is None:
            return 0
        if isinstance(e.code, int):
            return e.code
        print(e.code, file=sys.stderr)
        return 1
    except BaseException:  # as Python's own top level: the traceback, status 1
        traceback.print_exc()
        return 1


def _child(request):
    os.setpgid(0, 0)  # a timeout kills the script and whatever it started
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import numpy
    numpy.random.seed()  # as a fresh process: not the server's state (`random` reseeds itself)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
        out = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(out, fd)
        os.close(out)
    os.environ.clear()
    os.environ.update(request["env"])
    os.chdir(request["cwd"])
    sys.path[0] = _python_path0(request["args"], request["cwd"])
    status = _run_as_main(request["args"])
    import atexit
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    os._exit(status & 0xFF if status >= 0 else 1)


def serve():
    """The server's loop: read a request, fork, report the pid and the status."""
    import importlib
    for name in PRELOAD:
        importlib.import_module(name)
    answers = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    answers.write(json.dumps({"ready": True}) + "\n")
    for line in sys.stdin:
        request = json.loads(line)
        pid = os.fork()
        if pid == 0:
            answers.close()
            _child(request)
        answers.write(json.dumps({"pid": pid}) + "\n")
        _, status = os.waitpid(pid, 0)
        code = os.waitstatus_to_exitcode(status)
        answers.write(json.dumps({"returncode": code}) + "\n")


# ---------------------------------------------------------------- the client
class ScriptRunner:
    """The client of one server (started on first use, stopped by ``close``)."""

    def __init__(self, root):
        self.root = root
        self.server = None

    def _start(self):
        env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL=os.environ.get("TF_CPP_MIN_LOG_LEVEL", "2"))
        self.server = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__)], cwd=self.root, env=env,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            text=True, bufsize=1)
        if json.loads(self._answer(600) or "{}").get("ready") is not True:
            raise RuntimeError("the test script server did not start")

    def _answer(self, timeout):
        ready, _, _ = select.select([self.server.stdout], [], [], timeout)
        return self.server.stdout.readline() if ready else None

    def run(self, args, env, timeout):
        """``subprocess.run([python] + args, cwd=root, capture_output=True,
        text=True, timeout=timeout, env=env)``, through a fork of the server."""
        if self.server is None or self.server.poll() is not None:
            self._start()
        with tempfile.TemporaryDirectory(prefix="cha_tf_run_") as tmp:
            out, err = os.path.join(tmp, "stdout"), os.path.join(tmp, "stderr")
            request = dict(args=list(args), env=env, cwd=self.root, stdout=out, stderr=err)
            self.server.stdin.write(json.dumps(request) + "\n")
            self.server.stdin.flush()
            pid = json.loads(self._answer(60))["pid"]
            answer = self._answer(timeout)
            if answer is None:
                os.killpg(pid, signal.SIGKILL)
                self._answer(60)
            with open(out) as f_out, open(err) as f_err:
                stdout, stderr = f_out.read(), f_err.read()
            if answer is None:
                raise subprocess.TimeoutExpired([sys.executable] + list(args), timeout,
                                                stdout, stderr)
            code = json.loads(answer)["returncode"]
        return subprocess.CompletedProcess([sys.executable] + list(args), code, stdout, stderr)

    def close(self):
        if self.server is not None and self.server.poll() is None:
            self.server.stdin.close()
            self.server.wait(timeout=60)


if __name__ == "__main__":
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    serve()
