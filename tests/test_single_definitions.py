"""Each shared piece of logic has one definition, in the layer that owns it.

For every piece: its name is defined only in its home module, and no other module holds a
copy under another name (recognised by what the copy has to contain).
"""
import ast
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest

from tests.test_layers import MODULES

LEVEL_NAMES = {"slight", "moderate", "strong"}


def _is_two_pi(node: ast.AST) -> bool:
    """`2 * np.pi`, `2.0 * math.pi`, `np.pi * 2` or `math.tau`."""
    if isinstance(node, ast.Attribute) and node.attr == "tau":
        return True
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
        sides = (node.left, node.right)
        return (any(isinstance(s, ast.Constant) and s.value == 2 for s in sides)
                and any(isinstance(s, ast.Attribute) and s.attr == "pi" for s in sides))
    return False


def wraps_an_angle(node: ast.AST) -> bool:
    """`... % (2 pi)`: the wrap into [-pi, pi)."""
    return isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mod) and _is_two_pi(node.right)


def _is_sum(node: ast.AST) -> bool:
    return isinstance(node, ast.Call) and (
        (isinstance(node.func, ast.Attribute) and node.func.attr == "sum"))


def projects_on_segments(node: ast.AST) -> bool:
    """`np.clip(dot / length^2, 0, 1)`: the foot of a point on a segment, as a fraction of it."""
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "clip"
            and len(node.args) == 3 and isinstance(node.args[0], ast.BinOp) and isinstance(node.args[0].op, ast.Div)
            and _is_sum(node.args[0].left)
            and all(isinstance(a, ast.Constant) and a.value in (0, 1) for a in node.args[1:]))


def spells_level_names(node: ast.AST) -> bool:
    """A tuple / list / set holding the level names as string literals."""
    if not isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return False
    strings = {e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
    return LEVEL_NAMES <= strings


def spells_lane_index(node: ast.AST) -> bool:
    """`tuple[Hashable, Hashable, int]`: highway-env's lane index type."""
    return (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == "tuple"
            and isinstance(node.slice, ast.Tuple)
            and [getattr(e, "id", None) for e in node.slice.elts] == ["Hashable", "Hashable", "int"])


def names_the_manifest_file(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and node.value == "manifest.json"


@dataclass(frozen=True)
class Piece:
    what: str
    home: str  #: the module that defines it
    name: str  #: the name it is defined under there
    packages: tuple[str, ...]  #: where no other definition or copy may be
    copy: Callable[[ast.AST], bool]  #: recognises a copy under another name


PIECES = (
    Piece("polyline projection", "motion.polyline", "project_on_polyline", ("motion", "sim", "scenarios"), projects_on_segments),
    Piece("point-to-segment projection", "motion.polyline", "project_on_segments", ("motion", "sim", "scenarios"),
          projects_on_segments),
    Piece("angle wrapping", "motion.angles", "wrap_angle", ("motion", "sim", "scenarios"), wraps_an_angle),
    Piece("LaneIndex", "sim.scene.lanes", "LaneIndex", ("sim", "scenarios"), spells_lane_index),
    Piece("level names", "scenarios.types", "InteractionLevel", ("sim", "scenarios", "predictor"), spells_level_names),
    Piece("manifest reading", "predictor.manifest", "read_manifest", ("sim", "scenarios", "predictor"),
          names_the_manifest_file),
)


def _in(module: str, packages: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def _trees(packages: tuple[str, ...]) -> dict[str, ast.Module]:
    return {m: ast.parse(Path(p).read_text(), str(p)) for m, p in MODULES.items() if _in(m, packages)}


def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the docstring constants (a docstring may mention anything)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def _defined_names(tree: ast.Module) -> list[str]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.append(node.name)
        elif isinstance(node, ast.Assign):
            out += [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out.append(node.target.id)
    return out


@pytest.mark.parametrize("piece", PIECES, ids=lambda p: p.what)
def test_one_definition(piece):
    trees = _trees(piece.packages)
    assert piece.home in trees, f"{piece.home} is not a module of {piece.packages}"
    homes = [m for m, tree in trees.items() if piece.name in _defined_names(tree)]
    assert homes == [piece.home], f"{piece.what}: {piece.name} is defined in {homes}, expected only {piece.home}"


@pytest.mark.parametrize("piece", PIECES, ids=lambda p: p.what)
def test_no_copy_under_another_name(piece):
    copies = []
    for module, tree in _trees(piece.packages).items():
        if module == piece.home:
            continue
        skip = _docstrings(tree)
        for node in ast.walk(tree):
            if id(node) not in skip and piece.copy(node):
                copies.append(f"{module}:{node.lineno}")
    assert not copies, f"{piece.what} re-implemented outside {piece.home}: {copies}; use {piece.home}.{piece.name}"


@pytest.mark.parametrize("piece", PIECES, ids=lambda p: p.what)
def test_the_home_holds_what_the_copy_check_looks_for(piece):
    """The copy recogniser is not vacuous: it finds the original in its home (level names: in
    the enum's members, which are not a literal collection, so that one is checked on a sample)."""
    if piece.what == "level names":
        assert spells_level_names(ast.parse('("slight", "moderate", "strong")', mode="eval").body)
        return
    if piece.what == "LaneIndex":
        tree = _trees(("sim",))[piece.home]
    else:
        tree = _trees(piece.packages)[piece.home]
    skip = _docstrings(tree)
    assert any(id(n) not in skip and piece.copy(n) for n in ast.walk(tree)), f"{piece.what}: recogniser finds nothing in {piece.home}"
