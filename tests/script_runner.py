"""Run the project's scripts in forks of one pre-imported Python (tests only).

Each ``python train.py ...`` of a test used to pay TensorFlow's import (about 9 CPU
seconds on a 2-core machine) before doing anything. ``ScriptRunner`` starts one
server per pytest worker that imports TensorFlow, Keras and the package once and
never runs an op; every script run is a ``fork()`` of it that sets the
environment, working folder, ``sys.argv`` and ``sys.path[0]`` as ``python`` would,
sends fd 1 and 2 to files, and runs the script as ``__main__`` (``runpy``). Its exit
status is the script's. The fork holds no TensorFlow runtime (the server never made
one), so each run starts its own, as a fresh process does.

What differs from a fresh process: the modules are already imported. A test that
checks what a script imports, or what TensorFlow prints while it loads, asks
``run_script(..., fresh=True)``; a run whose ``env=`` sets a variable read while
Python, TensorFlow or Keras load gets a fresh process (``conftest._fresh``);
``CHA_TEST_FRESH=1`` runs every script fresh.

Protocol: the client writes one JSON line per run (``id``, ``args``, ``env``,
``cwd``, ``stdout``, ``stderr`` file paths); the server answers ``{"id", "pid"}``
when the fork starts and ``{"id", "returncode"}`` when it ends (negative: killed by
that signal). Several runs may go at once (``ScriptRunner.popen``: a trainer that
a test signals while it runs, or two workers of one cluster).
"""

import json
import os
import select
import signal
import subprocess
import shutil
import sys
import tempfile
import time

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
    os.close(null)
    opened = {}  # one open file for both streams where they share a path (merged)
    for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
        if path not in opened:
            opened[path] = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(opened[path], fd)
    for out in opened.values():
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
    """The server's loop: fork for each request (several may run at once), report
    each fork's pid when it starts and its status when it ends."""
    import importlib
    for name in PRELOAD:
        importlib.import_module(name)
    answers = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    answers.write(json.dumps({"ready": True}) + "\n")
    pending, running, open_ = b"", {}, True
    while open_ or running:
        if open_ and select.select([0], [], [], 0.05)[0]:
            chunk = os.read(0, 65536)
            open_, pending = bool(chunk), pending + chunk
            while b"\n" in pending:
                line, pending = pending.split(b"\n", 1)
                request = json.loads(line)
                pid = os.fork()
                if pid == 0:
                    answers.close()
                    _child(request)
                running[pid] = request["id"]
                answers.write(json.dumps({"id": request["id"], "pid": pid}) + "\n")
        elif not open_:
            time.sleep(0.05)
        while running:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if not pid:
                break
            answers.write(json.dumps({"id": running.pop(pid),
                                      "returncode": os.waitstatus_to_exitcode(status)}) + "\n")


# ---------------------------------------------------------------- the client
class ScriptRunner:
    """The client of one server (started on first use, stopped by ``close``)."""

    def __init__(self, root):
        self.root = root
        self.server = None
        self._next_id = 0
        self._answers = {}  # request id -> {"pid": N, "returncode": N}

    def _start(self):
        env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL=os.environ.get("TF_CPP_MIN_LOG_LEVEL", "2"))
        self.server = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__)], cwd=self.root, env=env,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            text=True, bufsize=1)
        ready, _, _ = select.select([self.server.stdout], [], [], 600)
        if not ready or json.loads(self.server.stdout.readline() or "{}").get("ready") is not True:
            raise RuntimeError("the test script server did not start")

    def _collect(self, timeout):
        """Read one of the server's answers, waiting up to ``timeout`` s; whether one came."""
        ready, _, _ = select.select([self.server.stdout], [], [], timeout)
        if ready:
            answer = json.loads(self.server.stdout.readline())
            self._answers.setdefault(answer.pop("id"), {}).update(answer)
        return bool(ready)

    def _wait_for(self, request_id, key, timeout):
        """The ``key`` of a request's answer (None after ``timeout`` s; with 0, the
        answers already sent are read, so a poll sees a run that ended)."""
        deadline = time.monotonic() + timeout
        while key not in self._answers.get(request_id, {}):
            left = deadline - time.monotonic()
            if not self._collect(max(left, 0)) and left <= 0:
                return None
        return self._answers[request_id][key]

    def start(self, args, env, stdout, stderr):
        """Fork ``python ARGS`` writing to the files ``stdout`` and ``stderr`` (the same
        path for both: merged); returns ``(request id, pid)``."""
        if self.server is None or self.server.poll() is not None:
            self._start()
        self._next_id += 1
        request = dict(id=self._next_id, args=list(args), env=env, cwd=self.root,
                       stdout=stdout, stderr=stderr)
        self.server.stdin.write(json.dumps(request) + "\n")
        self.server.stdin.flush()
        return self._next_id, self._wait_for(self._next_id, "pid", 60)

    def returncode(self, request_id, timeout):
        """The exit status of a started run (None while it runs past ``timeout`` s)."""
        return self._wait_for(request_id, "returncode", timeout)

    def run(self, args, env, timeout):
        """``subprocess.run([python] + args, cwd=root, capture_output=True,
        text=True, timeout=timeout, env=env)``, through a fork of the server."""
        with tempfile.TemporaryDirectory(prefix="cha_tf_run_") as tmp:
            out, err = os.path.join(tmp, "stdout"), os.path.join(tmp, "stderr")
            request_id, pid = self.start(args, env, out, err)
            code = self.returncode(request_id, timeout)
            if code is None:
                os.killpg(pid, signal.SIGKILL)
                self.returncode(request_id, 60)
            with open(out) as f_out, open(err) as f_err:
                stdout, stderr = f_out.read(), f_err.read()
            self._answers.pop(request_id, None)
        if code is None:
            raise subprocess.TimeoutExpired([sys.executable] + list(args), timeout, stdout, stderr)
        return subprocess.CompletedProcess([sys.executable] + list(args), code, stdout, stderr)

    def popen(self, args, env):
        """``subprocess.Popen([python] + args, stdout=PIPE, stderr=STDOUT, text=True)``'s
        uses in the tests, through a fork of the server (``ForkedProcess``)."""
        return ForkedProcess(self, args, env)

    def close(self):
        """Stop the server; a fork still running (a failed test's trainer) is killed."""
        if self.server is None or self.server.poll() is not None:
            return
        for answer in self._answers.values():
            if "pid" in answer and "returncode" not in answer:
                try:
                    os.killpg(answer["pid"], signal.SIGKILL)
                except ProcessLookupError:
                    pass
        self.server.stdin.close()
        try:
            self.server.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.server.kill()


class ForkedProcess:
    """A forked run whose merged output is read as it is written: ``pid``,
    ``stdout`` (iterate over its lines), ``send_signal``, ``kill``, ``poll``,
    ``wait``, ``communicate`` and ``returncode`` as ``subprocess.Popen``'s."""

    def __init__(self, runner, args, env):
        self._runner, self.args = runner, [sys.executable] + list(args)
        self._tmp = tempfile.mkdtemp(prefix="cha_tf_popen_")
        path = os.path.join(self._tmp, "output")
        open(path, "w").close()  # readable before the fork writes to it
        self._id, self.pid = runner.start(args, env, path, path)
        self._file = open(path)
        self.returncode = None
        self.stdout = iter(self._readline, "")

    def _readline(self):
        """The next line, waiting for the process to write it ('' once it ended)."""
        line = ""
        while True:
            line += self._file.readline()
            if line.endswith("\n"):
                return line
            if self.poll() is not None:
                return line + self._file.read()
            time.sleep(0.02)

    def poll(self):
        if self.returncode is None:
            self.returncode = self._runner.returncode(self._id, 0)
        return self.returncode

    def wait(self, timeout=600):
        if self.returncode is None:
            self.returncode = self._runner.returncode(self._id, timeout)
            if self.returncode is None:
                raise subprocess.TimeoutExpired(self.args, timeout)
        shutil.rmtree(self._tmp, ignore_errors=True)  # the open file stays readable
        return self.returncode

    def communicate(self, timeout=600):
        self.wait(timeout)
        rest = self._file.read()
        self._file.close()
        return rest, None

    def send_signal(self, sig):
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self):
        self.send_signal(signal.SIGKILL)


if __name__ == "__main__":
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    serve()
