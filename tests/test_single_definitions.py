"""Each shared piece of logic has one definition, in the layer that owns it.

For every piece: its name is defined only in its home module, and no other module holds a
copy under another name (recognised by what the copy has to contain).
"""
import ast
import functools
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


def _call_name(node: ast.AST) -> str | None:
    """The called function's last name: `np.cos(x)` -> "cos", `cos(x)` -> "cos"."""
    if not isinstance(node, ast.Call):
        return None
    if isinstance(node.func, ast.Attribute):
        return node.func.attr
    return node.func.id if isinstance(node.func, ast.Name) else None


def _is_constant(node: ast.AST, *values: float) -> bool:
    return isinstance(node, ast.Constant) and not isinstance(node.value, bool) and node.value in values


def wraps_an_angle(node: ast.AST) -> bool:
    """`... % (2 pi)` (the wrap into [-pi, pi)) or `arctan2(sin(a), cos(a))` (the wrap into (-pi, pi])."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mod) and _is_two_pi(node.right):
        return True
    return (_call_name(node) in ("arctan2", "atan2") and len(node.args) == 2
            and [_call_name(a) for a in node.args] == ["sin", "cos"]
            and ast.dump(node.args[0].args[0]) == ast.dump(node.args[1].args[0]))


def _is_sum(node: ast.AST) -> bool:
    return _call_name(node) == "sum"


def _is_sum_of_products(node: ast.AST) -> bool:
    """`a * b + c * d`: a dot product of two plane vectors written out."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add)
            and all(isinstance(s, ast.BinOp) and isinstance(s.op, ast.Mult) for s in (node.left, node.right)))


def projects_on_segments(node: ast.AST) -> bool:
    """`clip(dot / length^2, 0, 1)`: the foot of a point on a segment, as a fraction of it (the dot
    product a `.sum()` or written out as `rx * dx + ry * dy`)."""
    return (_call_name(node) == "clip" and len(node.args) == 3
            and isinstance(node.args[0], ast.BinOp) and isinstance(node.args[0].op, ast.Div)
            and (_is_sum(node.args[0].left) or _is_sum_of_products(node.args[0].left))
            and all(_is_constant(a, 0, 1) for a in node.args[1:]))


def spells_box_corner_signs(node: ast.AST) -> bool:
    """Four (+-1, +-1) pairs: the corners of a box in units of its half length and half width."""
    if not isinstance(node, (ast.List, ast.Tuple)) or len(node.elts) != 4:
        return False
    pairs = set()
    for e in node.elts:
        if not (isinstance(e, (ast.List, ast.Tuple)) and len(e.elts) == 2):
            return False
        signs = []
        for v in e.elts:
            if isinstance(v, ast.UnaryOp) and isinstance(v.op, ast.USub) and _is_constant(v.operand, 1):
                signs.append(-1)
            elif _is_constant(v, 1):
                signs.append(1)
            else:
                return False
        pairs.add(tuple(signs))
    return pairs == {(1, 1), (1, -1), (-1, -1), (-1, 1)}


def compares_projection_extents(node: ast.AST) -> bool:
    """`pa.max(-1) < pb.min(-1)` or `pa.max(-1) - pb.min(-1)`: the separating-axis test of two boxes'
    projections on an axis."""
    if isinstance(node, ast.Compare) and len(node.comparators) == 1:
        left, right = node.left, node.comparators[0]
    elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Sub):
        left, right = node.left, node.right
    else:
        return False
    return {_call_name(left), _call_name(right)} == {"max", "min"} and all(
        isinstance(s, ast.Call) and isinstance(s.func, ast.Attribute) and s.args for s in (left, right))


def steps_the_bicycle(node: ast.AST) -> bool:
    """`v * cos(psi + beta)`: the position update of the kinematic bicycle (velocity along heading
    plus slip angle)."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult) and _call_name(node.right) in ("cos", "sin")
            and len(node.right.args) == 1 and isinstance(node.right.args[0], ast.BinOp)
            and isinstance(node.right.args[0].op, ast.Add))


def computes_a_slip_angle(node: ast.AST) -> bool:
    """`atan(0.5 * tan(delta))`: the bicycle's slip angle at its centre (reference point mid-wheelbase)."""
    if _call_name(node) not in ("atan", "arctan") or len(node.args) != 1:
        return False
    arg = node.args[0]
    return (isinstance(arg, ast.BinOp) and isinstance(arg.op, ast.Mult) and _is_constant(arg.left, 0.5)
            and _call_name(arg.right) == "tan")


def computes_idm_free_road_term(node: ast.AST) -> bool:
    """`1 - (v / v0) ** delta`: the free-road term of the Intelligent Driver Model."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Sub) and _is_constant(node.left, 1)
            and isinstance(node.right, ast.BinOp) and isinstance(node.right.op, ast.Pow)
            and isinstance(node.right.left, ast.BinOp) and isinstance(node.right.left.op, ast.Div))


#: nuPlan's comfort bounds that no other number in the code coincides with (|lon accel| 4.05,
#: |lat accel| 4.89, |yaw accel| 1.93, |lon jerk| 4.13, |jerk| 8.37).
COMFORT_BOUND_VALUES = (4.05, -4.05, 4.89, 1.93, 4.13, 8.37)


def spells_a_comfort_bound(node: ast.AST) -> bool:
    """A literal one of nuPlan's comfort bounds."""
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return False  # its operand is checked on its own
    return isinstance(node, ast.Constant) and isinstance(node.value, float) and node.value in COMFORT_BOUND_VALUES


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


#: Where the geometry and motion rules may not be copied: every library and the simulator.
MOTION_USERS = ("motion", "scenarios", "predictor", "planner", "sim")

PIECES = (
    Piece("polyline projection", "motion.polyline", "project_on_polyline", MOTION_USERS, projects_on_segments),
    Piece("point-to-segment projection", "motion.polyline", "project_on_segments", MOTION_USERS,
          projects_on_segments),
    Piece("angle wrapping", "motion.angles", "wrap_angle", MOTION_USERS, wraps_an_angle),
    Piece("oriented box corners", "motion.boxes", "box_corners", MOTION_USERS, spells_box_corner_signs),
    Piece("oriented box overlap", "motion.boxes", "boxes_overlap", MOTION_USERS, compares_projection_extents),
    Piece("kinematic bicycle step", "motion.bicycle", "euler_update", MOTION_USERS, steps_the_bicycle),
    Piece("bicycle slip angle", "motion.bicycle", "slip_angle", MOTION_USERS, computes_a_slip_angle),
    Piece("IDM acceleration", "motion.idm", "idm_acceleration", MOTION_USERS, computes_idm_free_road_term),
    Piece("comfort bounds", "motion.comfort_bounds", "MIN_LON_ACCEL", MOTION_USERS, spells_a_comfort_bound),
    Piece("LaneIndex", "sim.scene.lanes", "LaneIndex", ("sim", "scenarios"), spells_lane_index),
    Piece("level names", "scenarios.types", "InteractionLevel", ("sim", "scenarios", "predictor"), spells_level_names),
    Piece("manifest reading", "predictor.manifest", "read_manifest", ("sim", "scenarios", "predictor"),
          names_the_manifest_file),
)


def _in(module: str, packages: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


@functools.lru_cache(maxsize=None)
def _parsed(module: str) -> ast.Module:
    """A module's syntax tree, parsed once for every test here (the tests only read it)."""
    path = MODULES[module]
    return ast.parse(Path(path).read_text(), str(path))


def _trees(packages: tuple[str, ...]) -> dict[str, ast.Module]:
    return {m: _parsed(m) for m in MODULES if _in(m, packages)}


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
