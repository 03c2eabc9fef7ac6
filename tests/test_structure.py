"""The package's shape: who may import whom (checked on the source, nothing imported)."""

import ast
import os

from conftest import ROOT

PACKAGES = ("cha_tf", "data_utils")


def _imports():
    """``{module: {imported package module, ...}}`` over every import statement of
    ``cha_tf`` and ``data_utils``, at module level or inside functions."""
    graph = {}
    for package in PACKAGES:
        for name in sorted(os.listdir(os.path.join(ROOT, package))):
            if not name.endswith(".py"):
                continue
            module = f"{package}.{name[:-3]}".replace(".__init__", "")
            tree = ast.parse(open(os.path.join(ROOT, package, name)).read())
            found = set()
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    found.update(alias.name for alias in node.names)
                elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    found.add(node.module)
                    # "from cha_tf import run_config" imports the module cha_tf.run_config.
                    found.update(f"{node.module}.{alias.name}" for alias in node.names)
            graph[module] = {m for m in found if m.split(".")[0] in PACKAGES and m != module}
    modules = set(graph)
    return {m: {i for i in imported if i in modules} for m, imported in graph.items()}


def test_data_utils_imports_nothing_from_cha_tf():
    graph = _imports()
    offenders = {m: sorted(i for i in imported if i.startswith("cha_tf"))
                 for m, imported in graph.items() if m.startswith("data_utils")}
    assert not {m: i for m, i in offenders.items() if i}, offenders


def test_no_import_circle_among_the_packages_modules():
    graph = _imports()
    state, cycles = {}, []

    def visit(module, path):
        state[module] = "open"
        for imported in sorted(graph.get(module, ())):
            if imported in ("cha_tf", "data_utils"):  # the package's lazy __init__
                continue
            if state.get(imported) == "open":
                cycles.append(path[path.index(imported):] + [imported])
            elif imported not in state:
                visit(imported, path + [imported])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, " | ".join(" -> ".join(c) for c in cycles)


def test_data_utils_knows_no_keras_or_tensorflow():
    offenders = {}
    for name in sorted(os.listdir(os.path.join(ROOT, "data_utils"))):
        if name.endswith(".py"):
            tree = ast.parse(open(os.path.join(ROOT, "data_utils", name)).read())
            for node in ast.walk(tree):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                bad = [n for n in names if n.split(".")[0] in ("keras", "tensorflow")]
                if bad:
                    offenders.setdefault(name, []).extend(bad)
    assert not offenders, offenders
