"""Write docs/usage.md from the commands' own flag definitions, or check it is current.

  python tools/flag_docs.py            # rewrite docs/usage.md
  python tools/flag_docs.py --check    # exit 1 if docs/usage.md differs from the flags

Each command is run with absl's ``--helpxml`` (its flags as parsed, nothing else
happens), and the flags its own module and ``cha_tf.cli`` define are tabled with
their default and help text. ``tests/test_flag_docs.py`` runs ``--check``, so the
page cannot drift from the code.
"""

import os
import subprocess
import sys
import xml.etree.ElementTree as ET

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
USAGE = os.path.join(ROOT, "docs", "usage.md")

# (how a user runs it, the argv after the interpreter, the module file that defines its flags)
COMMANDS = (
    ("python train.py", ["train.py"], "train.py"),
    ("python eval.py", ["eval.py"], "eval.py"),
    ("python -m cha_tf.export", ["-m", "cha_tf.export"], "export.py"),
    ("python -m cha_tf.pretrained", ["-m", "cha_tf.pretrained"], "pretrained.py"),
    ("python -m cha_tf.history", ["-m", "cha_tf.history"], "history.py"),
    ("python -m cha_tf.predict", ["-m", "cha_tf.predict"], "predict.py"),
    ("python -m data_utils.convert", ["-m", "data_utils.convert"], "convert.py"),
    ("python tools/publish_run.py", ["tools/publish_run.py"], "publish_run.py"),
    ("python -m cha_tf.complexity", ["-m", "cha_tf.complexity"], "complexity.py"),
    ("python benchmarks/speed.py", ["benchmarks/speed.py"], "speed.py"),
    ("python benchmarks/evaluation.py", ["benchmarks/evaluation.py"], "evaluation.py"),
    ("python benchmarks/layers.py", ["benchmarks/layers.py"], "layers.py"),
    ("python benchmarks/latency.py", ["benchmarks/latency.py"], "latency.py"),
    ("python benchmarks/litert_ab.py", ["benchmarks/litert_ab.py"], "litert_ab.py"),
    ("python benchmarks/litert_parity.py", ["benchmarks/litert_parity.py"], "litert_parity.py"),
    ("python examples/stream_replay.py", ["examples/stream_replay.py"], "stream_replay.py"),
)
# Flags the commands define through shared helpers (--verbose, --checkpoint).
SHARED_MODULES = ("cha_tf.cli", "cha_tf.checkpoint_spec")

HEADER = """# Flags of every command

Generated from the commands' absl flag definitions by `python tools/flag_docs.py`; do not
edit by hand (`tests/test_flag_docs.py` fails when this page and the flags differ). Every
command also takes absl's own `--helpshort`, `--helpfull` and `--flagfile`. Expected errors
(bad data, flags, run directory, checkpoint) print one `error: ...` line and exit with status 2;
`--verbose` adds the traceback.
"""


def _flags(argv, module_file):
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
    proc = subprocess.run([sys.executable] + argv + ["--helpxml"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    start = proc.stdout.find("<?xml")
    if start < 0:
        raise RuntimeError(f"{' '.join(argv)} --helpxml printed no XML:\n{proc.stderr[-2000:]}")
    tree = ET.fromstring(proc.stdout[start:])
    rows = []
    for flag in tree.iter("flag"):
        where = flag.findtext("file") or ""
        if not (where.endswith(module_file) or where in SHARED_MODULES):
            continue
        rows.append((flag.findtext("name"), flag.findtext("type") or "",
                     flag.findtext("default") or "", " ".join((flag.findtext("meaning")
                                                               or "").split())))
    return sorted(rows, key=lambda r: (r[0] == "verbose", r[0]))


def _cell(text):
    return text.replace("|", "\\|")


def render():
    parts = [HEADER]
    for shown, argv, module_file in COMMANDS:
        parts.append(f"\n## `{shown}`\n\n| flag | type | default | meaning |\n|---|---|---|---|")
        for name, kind, default, meaning in _flags(argv, module_file):
            default = f"`{default}`" if default else "none"
            parts.append(f"| `--{name}` | {kind} | {_cell(default)} | {_cell(meaning)} |")
    return "\n".join(parts) + "\n"


def main(argv):
    text = render()
    if "--check" in argv:
        current = open(USAGE).read() if os.path.isfile(USAGE) else ""
        if current != text:
            print(f"{USAGE} is out of date: run python tools/flag_docs.py", file=sys.stderr)
            return 1
        print(f"{USAGE} matches the flags")
        return 0
    sys.path.insert(0, ROOT)
    from data_utils.files import atomic_write
    atomic_write(USAGE, text)
    print(f"wrote {USAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
