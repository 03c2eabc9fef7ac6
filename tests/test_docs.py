"""The documentation points at files that exist, and the README's results tables
are the numbers of the files they summarise (checked on the committed files,
nothing recomputed)."""

import glob
import json
import os
import re

import pytest

from conftest import ROOT

LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
HTML_ANCHOR = re.compile(r'<a id="([^"]+)"></a>')


def _prose_lines(path):
    """``(line number, line)`` outside fenced code blocks."""
    fenced = False
    for number, line in enumerate(open(path, encoding="utf-8"), 1):
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced:
            yield number, line


def _anchors(path):
    """GitHub's heading anchors of a markdown file, and its explicit ``<a id>`` ones."""
    found = set()
    for _, line in _prose_lines(path):
        found.update(HTML_ANCHOR.findall(line))
        if line.startswith("#"):
            heading = HTML_ANCHOR.sub("", line.lstrip("#")).strip().lower()
            found.add(re.sub(r"[^\w\- ]", "", heading).replace(" ", "-"))
    return found


def _documents():
    return ([os.path.join(ROOT, "README.md")] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
            + sorted(glob.glob(os.path.join(ROOT, "results", "**", "README.md"), recursive=True)))


def test_every_relative_link_in_the_docs_resolves():
    broken = []
    for document in _documents():
        for number, line in _prose_lines(document):
            for target in LINK.findall(line):
                if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                    continue
                path, _, anchor = target.partition("#")
                full = os.path.normpath(os.path.join(os.path.dirname(document), path)) if path \
                    else document
                where = f"{os.path.relpath(document, ROOT)}:{number}: {target}"
                if not os.path.exists(full):
                    broken.append(f"{where} (no such file)")
                elif anchor and full.endswith(".md") and anchor not in _anchors(full):
                    broken.append(f"{where} (no such heading)")
    assert not broken, "\n".join(broken)


def _cells(line):
    """The cells of a markdown table row, stripped."""
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _readme_tables():
    """``{protocol: [(label, [cell or None per horizon])]}`` of the README's results tables."""
    tables, protocol = {}, None
    for _, line in _prose_lines(os.path.join(ROOT, "README.md")):
        if line.startswith("| Euler error, "):
            protocol = "srnn8" if "`srnn8`" in line else "256"
            tables[protocol] = []
        elif protocol and line.startswith("|---"):
            continue
        elif protocol and line.startswith("|"):
            cells = [c.strip("*") for c in _cells(line)]
            tables[protocol].append((cells[0], [None if c == "n/a" else c for c in cells[1:]]))
        else:
            protocol = None
    return tables


def _expected(label, protocol):
    """The committed numbers a README row names: the shipped model's, the paper's
    CHA on the same actions, or zero-velocity's on the same windows, with or
    without the out-of-range windows."""
    from data_utils import report
    name = {"H3.6M": "h36m", "CMU": "cmu"}[label.split(",")[0]]
    result = json.load(open(os.path.join(ROOT, "pretrained", name, f"eval_{protocol}.json")))
    actions = sorted(result["actions"])
    count = re.search(r"\((\d+) actions\)|same (\d+) actions", label)
    if count:
        assert int(next(g for g in count.groups() if g)) == len(actions), label
    if "paper's CHA" in label:
        return report.published_average(name, actions, result["horizons_ms"])["CHA"][0]
    if "zero-velocity" in label:
        result = result["baselines"]["zero_velocity"]
    else:
        assert f"`pretrained/{name}`" in label, f"README row {label!r} names no known source"
    if "without" not in label:
        return result["average"]["mean"]
    without = result["average_without_flagged"]
    left_out = re.search(r"without the (?:same )?([\d,]+)", label).group(1)
    assert int(left_out.replace(",", "")) == without["windows_left_out"], label
    return without["mean"]


@pytest.mark.parametrize("protocol", ["srnn8", "256"])
def test_readme_results_tables_are_the_shipped_files(protocol):
    rows = _readme_tables()[protocol]
    assert len(rows) >= 4, rows
    for label, cells in rows:
        want = [None if v is None else f"{v:.3f}" for v in _expected(label, protocol)]
        assert cells == want, f"README, {protocol} table, row {label!r}: {cells} != {want}"


def test_results_index_lists_every_run_folder_with_its_numbers():
    """results/README.md has a row for each run folder, whose 80 / 400 / 1000 ms
    cell is that folder's eval_srnn8.json (n/a for a folder without one)."""
    results = os.path.join(ROOT, "results")
    rows = {}
    for _, line in _prose_lines(os.path.join(results, "README.md")):
        link = re.match(r"\| \[`[^`]+`\]\(([^)]+)\) \|", line)
        if link:
            rows[link.group(1).rstrip("/")] = _cells(line)
    folders = {os.path.relpath(p, results) for name in ("h36m", "cmu")
               for p in glob.glob(os.path.join(results, name, "*")) if os.path.isdir(p)}
    assert folders == set(rows), (sorted(folders - set(rows)), sorted(set(rows) - folders))
    for folder, cells in rows.items():
        path = os.path.join(results, folder, "eval_srnn8.json")
        want = "n/a"
        if os.path.exists(path):
            result = json.load(open(path))
            mean = [result["average"]["mean"][result["horizons_ms"].index(ms)] for ms in (80, 400, 1000)]
            want = " / ".join(f"{v:.3f}" for v in mean)
        assert cells[4] == want, f"results/README.md, {folder}: {cells[4]!r} != {want!r}"
