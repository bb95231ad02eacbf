"""The package layout: no import cycles between modules, and subpackages import only the layers below them.

Every ``import`` of a momagen module anywhere in a file counts (module level, inside functions and
under ``TYPE_CHECKING``), so a cycle cannot hide behind a lazy import.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

import momagen

ROOT = Path(momagen.__file__).resolve().parent
# Each subpackage may import its own modules and those of strictly lower layers. The top level holds
# the commands (``python -m momagen.<name>``) and the shared error and CLI helpers.
LAYERS = {
    "errors": 0,
    "cli": 1, "world": 1,
    "planning": 2, "sim_backends": 2,
    "taskspec": 3,
    "io": 4,
    "tamp": 5,
    "authoring": 6, "evaluation": 6, "obs": 6, "export": 6, "learn": 6, "executors": 6,
    "search": 7, "replay": 7, "lint": 7, "experiment": 7, "report": 7, "explain": 7, "render_obs": 7, "merge": 7,
}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in ROOT.rglob("*.py")}


def imports(path: Path, known: set[str]) -> set[str]:
    """The momagen modules ``path`` imports (``from pkg import mod`` resolves to ``pkg.mod`` when that is a module)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "momagen"}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "momagen":
            subs = {f"{node.module}.{a.name}" for a in node.names} & known
            out |= subs or {node.module}
    return out


def graph() -> nx.DiGraph:
    mods = modules()
    g = nx.DiGraph()
    g.add_nodes_from(mods)
    for name, path in mods.items():
        g.add_edges_from((name, dep) for dep in imports(path, set(mods)) if dep != name)
    return g


def test_no_module_import_cycle():
    cycles = list(nx.simple_cycles(graph()))
    assert not cycles, f"import cycles: {cycles[:5]}"


def test_every_module_belongs_to_a_layer():
    tops = {name.split(".")[1] for name in modules() if name != "momagen"}
    assert tops <= set(LAYERS), f"not in LAYERS: {sorted(tops - set(LAYERS))}"


def test_imports_go_down_the_layers():
    def layer_of(module: str) -> str:
        return module.split(".")[1]

    wrong = [f"{a} (layer {LAYERS[layer_of(a)]}) imports {b} (layer {LAYERS[layer_of(b)]})"
             for a, b in graph().edges() if "." in a and "." in b and layer_of(a) != layer_of(b)
             and LAYERS[layer_of(b)] >= LAYERS[layer_of(a)]]
    assert not wrong, "\n".join(wrong)
