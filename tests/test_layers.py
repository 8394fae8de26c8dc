"""The layer rule: strictly downward, shine_jax < shine_sim < shine_train < shine_lab <
shine_cli, and no module imports itself back.

Library (shine_jax): homology, guidance, costs, network, mpc, planner, prediction, dynamics,
checkpoint, export, runtime and their helpers. Above it, in order: shine_sim (sim/: the closed
loop, crowds, baselines, evaluation), shine_train (train/: data, training, Table I), shine_lab
(lab/: the experiments on the simulator), shine_cli (cli/). A module may import only its own
package and those below it. Importing any library module must load no simulator, training, lab
or CLI module, and neither mujoco nor matplotlib.
"""

import ast
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import shine_jax

FORBIDDEN = ("shine_sim", "shine_train", "shine_lab", "shine_cli", "benchmarks", "mujoco",
             "matplotlib")
ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"shine_jax": ROOT / "shine_jax", "shine_sim": ROOT / "sim",
            "shine_train": ROOT / "train", "shine_lab": ROOT / "lab", "shine_cli": ROOT / "cli"}
#: The layer order, bottom first; a module imports only from its own layer or below.
ORDER = ("shine_jax", "shine_sim", "shine_train", "shine_lab", "shine_cli")
#: No module above this many lines in the packages below the CLI.
MAX_LINES = 600


def library_modules() -> list[str]:
    return sorted(m.name for m in pkgutil.walk_packages(shine_jax.__path__, "shine_jax."))


def test_library_modules_import_nothing_above_them():
    modules = library_modules()
    assert {"shine_jax.guidance", "shine_jax.mpc", "shine_jax.planner", "shine_jax.export",
            "shine_jax.runtime", "shine_jax.checkpoint"} <= set(modules)
    code = ("import importlib, json, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    bad = sorted(m for m in loaded if m.split(".")[0] in FORBIDDEN)
    assert not bad, f"the library loaded {bad[:5]}"


def _imports(path: Path, package: str, module: str) -> set[str]:
    """First-party modules a source file imports (absolute and relative, lazy ones too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")[: -node.level] if path.name != "__init__.py" else \
                    module.split(".")[: len(module.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.add(name)
            found |= {f"{name}.{a.name}" for a in node.names}
    return {m for m in found if m.split(".")[0] in PACKAGES}


def import_graph() -> dict[str, set[str]]:
    modules = {}
    for package, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [package, *rel.parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    graph = {}
    for name, path in modules.items():
        targets = set()
        for imp in _imports(path, name.split(".")[0], name):
            while imp and imp not in modules:
                imp = imp.rpartition(".")[0]
            if imp and imp != name:
                targets.add(imp)
        graph[name] = targets
    return graph


def test_layers_point_downwards_and_there_are_no_cycles():
    graph = import_graph()
    rank = {name: i for i, name in enumerate(ORDER)}
    for module, targets in graph.items():
        for t in targets:
            assert rank[t.split(".")[0]] <= rank[module.split(".")[0]], f"{module} imports {t}"
    # No cycles between modules (a package __init__ re-exporting its own submodules is fine).
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for t in graph.get(m, ()):
            if t.startswith(m + ".") or m.startswith(t + "."):
                continue  # a package and its own submodules
            if state.get(t) == 1:
                raise AssertionError(f"import cycle: {' -> '.join([*stack, m, t])}")
            if t not in state:
                visit(t, [*stack, m])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [])


def test_no_module_below_the_cli_is_longer_than_the_limit():
    long = {}
    for package in ORDER[:-1]:
        for path in PACKAGES[package].rglob("*.py"):
            n = len(path.read_text().splitlines())
            if n > MAX_LINES:
                long[str(path.relative_to(ROOT))] = n
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_planner_kinds_and_scenario_names_are_written_once():
    """Each planner kind and scenario family name appears as a string literal in exactly one
    module of the packages (its registry); everything else reads the registry."""
    from shine_jax import kinds
    from shine_sim import registry

    names = set(kinds.KINDS) | set(registry.SCENARIOS) | set(registry.BASELINES)
    where: dict[str, set[str]] = {n: set() for n in names}
    for package in ORDER:
        for path in PACKAGES[package].rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if (isinstance(node, ast.Tuple | ast.List | ast.Set)
                        and len(node.elts) >= 2
                        and all(isinstance(e, ast.Constant) and e.value in names
                                for e in node.elts)):
                    where[node.elts[0].value].add(str(path.relative_to(ROOT)))
    repeated = {n: sorted(p) for n, p in where.items() if len(p) > 1}
    assert not repeated, f"name lists written in more than one module: {repeated}"
