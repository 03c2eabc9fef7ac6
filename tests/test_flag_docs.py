"""docs/usage.md is generated from the flag definitions and must match them."""

import os

from conftest import ROOT, run_script


def test_usage_page_matches_every_commands_flags():
    proc = run_script(["tools/flag_docs.py", "--check"], check=False)
    assert proc.returncode == 0, proc.stderr + proc.stdout


def test_usage_page_names_the_flags_users_look_up():
    text = open(os.path.join(ROOT, "docs", "usage.md")).read()
    for command, flag in (("python train.py", "--weight_decay"), ("python eval.py", "--checkpoint"),
                          ("python -m cha_tf.export", "--checkpoint"),
                          ("python eval.py", "--allow_other_dataset")):
        section = text.split(f"## `{command}`")[1].split("\n## ")[0]
        assert f"| `{flag}` |" in section, (command, flag)
