"""A notebook's cheap static check (the full executions are slow-marked): the file parses as a
notebook, every code cell compiles, every name it imports from the project exists, and every
attribute it reads off a project module (`env.run_batch`) exists there."""

import ast
import importlib
import json
from pathlib import Path

PROJECT = ("shine_jax", "shine_sim", "shine_train", "shine_lab", "shine_cli")


def code_cells(path: Path) -> list[str]:
    """The source of every code cell (nbformat 4 JSON); at least one."""
    nb = json.loads(path.read_text())
    assert nb["nbformat"] == 4, nb["nbformat"]
    cells = ["".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code"]
    assert cells, f"{path.name}: no code cells"
    return cells


def check_notebook(path: Path) -> None:
    modules = {}  # name bound in the notebook -> the project module it names
    for i, src in enumerate(code_cells(path)):
        tree = ast.parse(compile(src, f"{path.name}[cell {i}]", "exec",
                                 flags=ast.PyCF_ONLY_AST))
        compile(tree, f"{path.name}[cell {i}]", "exec")
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(PROJECT):
                module = importlib.import_module(node.module)
                for alias in node.names:
                    value = getattr(module, alias.name, None)
                    if value is None:  # a submodule not yet imported by its package
                        value = importlib.import_module(f"{node.module}.{alias.name}")
                    if isinstance(value, type(module)):
                        modules[alias.asname or alias.name] = value
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith(PROJECT):
                        modules[alias.asname or alias.name] = importlib.import_module(
                            alias.name)
    assert modules, f"{path.name}: imports nothing from the project"
    trees = [ast.parse(src) for src in code_cells(path)]
    rebound = {n.id for t in trees for n in ast.walk(t)
               if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    modules = {k: v for k, v in modules.items() if k not in rebound}
    for i, tree in enumerate(trees):
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in modules):
                assert hasattr(modules[node.value.id], node.attr), \
                    f"{path.name}[cell {i}]: {node.value.id}.{node.attr} does not exist"
