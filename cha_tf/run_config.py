"""What a training run records in its ``model_dir``, and reading it back.

``config.json`` holds the exact flags, the model's Keras config, the package
version and the git commit; ``stats.json`` the normalisation statistics. Both
are written atomically. Evaluation and export rebuild the model from them, so
nothing has to be retyped and the statistics are never recomputed from other
data.
"""

import json
import os
import subprocess
import tempfile

__all__ = ["CONFIG_FILE", "STATS_FILE", "write_json_atomic", "read_run_config", "git_commit",
           "RESUME_KEYS"]

CONFIG_FILE = "config.json"
STATS_FILE = "stats.json"
# Flags that must match when resuming into an existing model_dir.
RESUME_KEYS = ("dataset", "actions", "batch", "lr", "eta", "l2", "dropout", "seed",
               "distance", "short_window", "synthetic_seed")


def write_json_atomic(path, obj):
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True)
    os.replace(tmp, path)


def read_run_config(model_dir):
    path = os.path.join(model_dir, CONFIG_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(
            f"{model_dir} is not a cha_tf run directory: {CONFIG_FILE} is missing")
    with open(path) as f:
        try:
            return json.load(f)
        except ValueError as e:
            raise ValueError(f"{path} is not valid JSON: {e}") from None


def git_commit(path=None):
    """``(commit, dirty)`` of the checkout holding ``path``, or ``(None, None)``."""
    path = path or os.path.dirname(os.path.abspath(__file__))
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=path, capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                    cwd=path, capture_output=True, text=True,
                                    timeout=10).stdout.strip()) if commit else None
        return commit, dirty
    except (OSError, subprocess.SubprocessError):
        return None, None
