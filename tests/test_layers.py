"""Imports only go down the layers, and no module imports another that imports it back.

Layers, lowest first (a module may import its own layer and the layers below it):

  motion, atomic_io, cli_values (base packages, side by side)
             <  scenarios  <  predictor, planner (libraries: never import sim, nor each other)
             <  sim.scene < sim.data < sim.loop < sim.evaluation < sim.bench < sim.cli

Every import counts, also the ones inside functions (lazy imports are still dependencies).
"""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("motion", "atomic_io", "cli_values", "scenarios", "predictor", "planner", "sim")
#: Lowest first; packages in one tuple are side by side and must not import each other.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("motion", "atomic_io", "cli_values"),
    ("scenarios",),
    ("predictor", "planner"),
    ("sim",),  # the package itself: its __init__ only
    ("sim.scene",),
    ("sim.data",),
    ("sim.rules",),
    ("sim.loop",),
    ("sim.evaluation",),
    ("sim.bench",),
    ("sim.cli",),
)


def project_modules() -> dict[str, Path]:
    """{dotted module name: file} of every module of the project's packages."""
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = project_modules()


def layer_of(module: str) -> tuple[int, str]:
    """(rank, layer name) of a module: the longest layer prefix that names it."""
    best = None
    for rank, group in enumerate(LAYERS):
        for name in group:
            if (module == name or module.startswith(name + ".")) and (best is None or len(name) > len(best[1])):
                best = (rank, name)
    assert best is not None, f"module {module} is in no layer; add its package to LAYERS"
    return best


def imported_modules(module: str, path: Path) -> set[str]:
    """The project modules `module` imports anywhere in its source (resolved to real modules)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for name in names:
            while name and name not in MODULES:  # "from x import y": y may be a name, not a module
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


GRAPH = {m: imported_modules(m, p) for m, p in MODULES.items()}


def test_every_module_imports_in_a_fresh_interpreter():
    code = (
        "import importlib, sys\n"
        f"names = {sorted(MODULES)!r}\n"
        "failed = []\n"
        "for n in names:\n"
        "    if n.endswith('__main__'):\n"
        "        continue\n"
        "    try:\n"
        "        importlib.import_module(n)\n"
        "    except Exception as exc:\n"
        "        failed.append(f'{n}: {type(exc).__name__}: {exc}')\n"
        "print('\\n'.join(failed))\n"
        "sys.exit(1 if failed else 0)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"modules that fail to import:\n{done.stdout}{done.stderr[-2000:]}"


def test_imports_only_go_down_the_layers():
    upward = []
    for module, targets in GRAPH.items():
        rank, layer = layer_of(module)
        for target in sorted(targets):
            t_rank, t_layer = layer_of(target)
            if t_rank > rank or (t_rank == rank and t_layer != layer):
                upward.append(f"{module} ({layer}) imports {target} ({t_layer})")
    assert not upward, "imports that do not go down the layers:\n" + "\n".join(upward)


def test_no_import_cycle():
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    cycles = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(GRAPH[module]):
            if state.get(target) == 1:
                cycles.append(" -> ".join(path[path.index(target):] + [target]))
            elif target not in state:
                visit(target, path + [target])
        state[module] = 2

    for module in sorted(GRAPH):
        if module not in state:
            visit(module, [module])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


@pytest.mark.parametrize("layer", [name for group in LAYERS for name in group])
def test_every_layer_has_modules(layer):
    assert any(m == layer or m.startswith(layer + ".") for m in MODULES), f"layer {layer} has no module"
