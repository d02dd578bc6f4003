"""No function longer than 80 lines and no class longer than 300 in the project's packages.

A length runs from the first decorator (or the `def`/`class` line) to the node's `end_lineno`,
body and docstring included, so a long function has to be split by what its parts do rather
than squeezed.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scenarios", "sim", "predictor", "planner", "motion", "atomic_io", "cli_values")
MAX_FUNCTION_LINES = 80
MAX_CLASS_LINES = 300


def sized_nodes() -> list[tuple[str, str, int, int]]:
    """(kind, "file:line name", length, limit) of every function and class in the packages."""
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    kind, limit = "function", MAX_FUNCTION_LINES
                elif isinstance(node, ast.ClassDef):
                    kind, limit = "class", MAX_CLASS_LINES
                else:
                    continue
                first = min([node.lineno] + [d.lineno for d in node.decorator_list])
                where = f"{path.relative_to(ROOT)}:{first} {node.name}"
                found.append((kind, where, node.end_lineno - first + 1, limit))
    return found


def test_packages_are_scanned():
    assert any(kind == "function" for kind, *_ in sized_nodes())


def test_no_function_or_class_over_its_length_limit():
    over = [f"{where}: {kind} of {length} lines (limit {limit})"
            for kind, where, length, limit in sized_nodes() if length > limit]
    assert not over, "split these by what their parts do:\n" + "\n".join(over)
