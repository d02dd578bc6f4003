"""The contingency mode: its scenarios and weights, its bad input, the first acceleration's jerk
bound, and its behaviour against the robust mode on a straight lane and on an arc.

Each behaviour case is one neighbour with two predicted modes, one benign (p = 0.7) and one
adverse (p = 0.3): a car waiting at a junction that stays or crosses, a car in the next lane
that keeps its lane or cuts in, a lead car that cruises or brakes hard. The assertions are on
the plans' boxes against the modes' boxes (planner.safety_check.check_plan), on how far and how
fast the plans drive, and on how hard their branches brake.
"""
from dataclasses import replace

import numpy as np
import pytest

from motion.comfort_bounds import MIN_LON_ACCEL
from planner import Planner, PlannerConfig, PlanningInput, SolverSettings
from planner.config import ContingencySettings, CostWeights
from planner.conflict_scenarios import ARC_RADIUS
from planner.control_bounds import control_bounds, first_acceleration_range
from planner.errors import PlannerConfigError, PlannerInputError
from planner.planning_input import check_probabilities
from planner.random_inputs import VEHICLE_SIZE, Lane
from planner.safety_check import check_plan
from planner.config import ConflictSettings
from planner.conflicts import corridor_occupancy
from planner.contingency_planner import ANY_MODE_PROBABILITY, branched_neighbours
from planner.residuals import assemble_smooth_gauss_newton
from planner.scenario_tree import CVAR_FLOOR_FRACTION, mode_groups, risk_weights, scenario_set

T, DT = 30, 0.1
P_ADVERSE = 0.3
#: The jerk bound times dt: how far the first acceleration may move from the applied one.
FIRST_STEP = PlannerConfig().max_jerk * DT


# ---------------------------------------------------------------- scenarios and weights (numpy only)
def test_scenarios_keep_the_most_probable_and_merge_the_rest_into_the_nearest():
    # Two neighbours, three modes each; endpoints on a line so "nearest" is plain to see.
    probs = np.array([[0.6, 0.3, 0.1], [0.5, 0.4, 0.1]])
    endpoints = np.array([[[0, 0], [10, 0], [11, 0]], [[0, 5], [20, 5], [21, 5]]], float)
    sc = scenario_set(np.array([3, 7]), probs, endpoints, count=2)
    np.testing.assert_array_equal(sc.assignments, [[0, 0], [0, 1]])  # 0.30, 0.24: the two most probable
    assert sc.covered == pytest.approx(0.54)
    # (1, 1), (1, 2), (2, 1), (2, 2) are far from both kept in neighbour 3; neighbour 7's mode decides:
    # assignments with neighbour 7 in mode 0 go to the first, in modes 1 or 2 to the second.
    np.testing.assert_allclose(sc.probability, [0.6 * 0.5 + 0.3 * 0.5 + 0.1 * 0.5, 0.5])
    assert sc.mode_of(1, 7) == 1 and sc.mode_of(1, 5) is None
    padded = sc.padded(4)
    assert padded.count == 4 and padded.probability.sum() == pytest.approx(1.0)
    np.testing.assert_array_equal(padded.assignments[2:], [[0, 0], [0, 0]])


def test_a_kept_scenario_plans_against_the_probable_modes_merged_into_it():
    # The first test's set: (0, 0) takes (1, 0) and (2, 0); (0, 1) takes (0, 2), (1, 1), (1, 2),
    # (2, 1), (2, 2). A branch must clear its merged futures' modes too, or none plans for them.
    probs = np.array([[0.6, 0.3, 0.1], [0.5, 0.4, 0.1]])
    endpoints = np.array([[[0, 0], [10, 0], [11, 0]], [[0, 5], [20, 5], [21, 5]]], float)
    sc = scenario_set(np.array([3, 7]), probs, endpoints, count=2)
    assert [sc.modes_of(0, 3).tolist(), sc.modes_of(0, 7).tolist()] == [[0, 1, 2], [0]]
    assert [sc.modes_of(1, 3).tolist(), sc.modes_of(1, 7).tolist()] == [[0, 1, 2], [1, 2]]
    # Only modes of p >= the floor join: the modes of p = 0.1 stay out unless assigned.
    assert scenario_set(np.array([3, 7]), probs, endpoints, count=2, floor=None).modes_of(1, 7).tolist() == [1]
    floored = scenario_set(np.array([3, 7]), probs, endpoints, count=2, floor=0.2)
    assert [floored.modes_of(0, 3).tolist(), floored.modes_of(1, 7).tolist()] == [[0, 1], [1]]
    np.testing.assert_array_equal(floored.padded(3).modes_of(2, 3), floored.modes_of(0, 3))
    # every mode of p >= the floor is some branch's to clear
    for j, c in ((3, 0), (7, 1)):
        planned = set().union(*(floored.modes_of(s, j).tolist() for s in range(floored.count)))
        assert planned == set(np.flatnonzero(probs[c] >= 0.2).tolist())


def test_no_conflicting_neighbour_is_one_certain_scenario():
    sc = scenario_set(np.zeros(0, int), np.zeros((0, 6)), np.zeros((0, 6, 2)), count=4)
    assert sc.count == 1 and sc.covered == 1.0


# A straight road along x, the ego's centre at x = 0 driving +x; neighbours' modes move along x at
# constant speed from (x0, y0) to lateral offset y1 at the horizon's end.
ROAD = np.stack([np.linspace(-50.0, 250.0, 301), np.zeros(301)], axis=1)
EGO_SIZE = (5.0, 2.0)


def _mode(x0: float, speed: float, y0: float, y1: float) -> np.ndarray:
    """[T, 2] one mode's centres."""
    t = DT * np.arange(1, T + 1)
    return np.stack([x0 + speed * t, y0 + (y1 - y0) * t / t[-1]], axis=1)


def _branched(neighbours: list[list[np.ndarray]], probs: list[list[float]], **settings) -> np.ndarray:
    """branched_neighbours of neighbours' modes ([M][K] arrays [T, 2]) with probabilities [M][K]."""
    traj = np.array([[np.asarray(m) for m in modes] for modes in neighbours])  # [M, K, T, 2]
    directions = np.zeros_like(traj)
    directions[..., 0] = 1.0
    M = len(neighbours)
    occ = corridor_occupancy(ROAD, traj, directions, np.array(probs), np.ones(M, bool), np.tile(VEHICLE_SIZE, (M, 1)),
                             0.0, EGO_SIZE, ConflictSettings(mode_probability_threshold=ANY_MODE_PROBABILITY))
    return branched_neighbours(occ, set(range(M)), 0.0, EGO_SIZE[0], ContingencySettings(**settings))


#: a neighbour two lanes over, whatever it does: none of its modes reaches the ego's corridor
FAR = [_mode(15.0, 12.0, 8.0, 8.0), _mode(15.0, 8.0, 8.0, 9.0), _mode(15.0, 16.0, 8.0, 7.5)]
#: a neighbour in the next lane that keeps it, slows in it, or cuts in
SPLIT = [_mode(10.0, 10.0, 4.0, 4.0), _mode(10.0, 6.0, 4.0, 4.0), _mode(10.0, 10.0, 4.0, 0.0)]
#: a lead car 25 m ahead whose modes all end within a metre of one another: each asks the same
LEAD_ALIKE = [_mode(25.0, 10.0, 0.0, 0.0), _mode(25.0, 10.2, 0.0, 0.0), _mode(25.0, 9.8, 0.0, 0.2)]
#: a lead car that cruises or brakes: both conflict, their yield limits end 12 m apart
LEAD_BRAKES = [_mode(25.0, 10.0, 0.0, 0.0), _mode(25.0, 6.0, 0.0, 0.0), _mode(25.0, 10.0, 0.0, 0.0)]
THIRDS = [0.4, 0.35, 0.25]


def test_a_neighbour_whose_modes_all_stay_off_the_corridor_is_not_branched():
    assert len(_branched([FAR], [THIRDS])) == 0


def test_a_neighbour_whose_modes_split_between_conflicting_and_not_is_branched():
    np.testing.assert_array_equal(_branched([FAR, SPLIT], [THIRDS, THIRDS]), [1])
    # the cut-in mode below the probability floor: the probable modes all stay off the corridor
    assert len(_branched([SPLIT], [[0.6, 0.38, 0.02]])) == 0


def test_a_lead_is_branched_only_where_its_modes_ask_different_things():
    assert len(_branched([LEAD_ALIKE], [THIRDS])) == 0  # all conflict alike: walled off in every branch
    np.testing.assert_array_equal(_branched([LEAD_BRAKES], [THIRDS]), [0])
    assert len(_branched([LEAD_BRAKES], [THIRDS], demand_tolerance=50.0)) == 0


def test_coverage_is_the_split_neighbours_mode_mass_when_only_it_splits():
    branched = _branched([FAR, SPLIT, LEAD_ALIKE], [THIRDS, THIRDS, THIRDS])
    np.testing.assert_array_equal(branched, [1])
    endpoints = np.array([[m[-1] for m in SPLIT]])
    sc = scenario_set(branched, np.array([THIRDS]), endpoints, count=4, merge_distance=2.0)
    assert sc.covered == pytest.approx(1.0)
    np.testing.assert_allclose(np.sort(sc.probability)[::-1], THIRDS)
    # against every neighbour branched on (27 joint assignments, 4 kept): a fraction
    everyone = scenario_set(np.arange(3), np.array([THIRDS] * 3), np.zeros((3, 3, 2)) + np.arange(3)[None, :, None],
                            count=4)
    assert everyone.covered < 0.3


def test_modes_that_end_near_each_other_are_one_mode():
    endpoints = np.array([[0.0, 0.0], [1.5, 0.0], [10.0, 0.0], [11.0, 0.0], [30.0, 0.0]])
    probs = np.array([0.3, 0.1, 0.2, 0.25, 0.15])
    np.testing.assert_array_equal(mode_groups(probs, endpoints, 2.0), [0, 0, 3, 3, 4])
    sc = scenario_set(np.array([5]), probs[None], endpoints[None], count=4, merge_distance=2.0)
    np.testing.assert_allclose(sc.probability, [0.45, 0.4, 0.15])
    assert sc.covered == pytest.approx(1.0)
    np.testing.assert_array_equal(sc.modes_of(0, 5), [2, 3])
    np.testing.assert_array_equal(sc.modes_of(1, 5), [0, 1])
    assert sc.modes_of(0, 4) is None


def test_the_branch_block_hessian_equals_the_dense_one():
    # 3 branches of 4 steps sharing 2 of 6 controls each: Js is zero outside each branch's columns.
    rng = np.random.default_rng(0)
    columns = np.array([[0, 1, 2, 3], [0, 1, 4, 5], [0, 1, 6, 7]])
    js = np.zeros((3 * 4 * 4, 8))
    for b, cols in enumerate(columns):
        js[b * 16:(b + 1) * 16, cols] = rng.normal(size=(16, 4))
    root = rng.normal(size=(12, 4, 4))
    ata = np.matmul(root.transpose(0, 2, 1), root).transpose(1, 0, 2).reshape(4, 48)  # [4, 4N], N = 12
    cross, btb = rng.normal(size=(8, 8)), np.eye(8)
    dense = assemble_smooth_gauss_newton(np.zeros(8), ata, cross, btb, js)
    np.testing.assert_allclose(assemble_smooth_gauss_newton(np.zeros(8), ata, cross, btb, js, columns), dense,
                               rtol=1e-12, atol=1e-12)


def test_cvar_weights_are_rockafellar_uryasev_s():
    p = np.array([0.5, 0.3, 0.2])
    costs = np.array([1.0, 5.0, 3.0])
    np.testing.assert_allclose(risk_weights(costs, p, 1.0), p)
    # alpha = 0.4: the worst (p 0.3) weighs 0.3 / 0.4, the next (at the value at risk) the rest 0.1 / 0.4.
    w = risk_weights(costs, p, 0.4)
    np.testing.assert_allclose(w, [CVAR_FLOOR_FRACTION * 0.5, 0.75, 0.25])


@pytest.mark.parametrize("field, settings", [
    ("scenarios", dict(scenarios=0)),
    ("shared_s", dict(shared_s=3.5)),
    ("cvar_alpha", dict(cvar_alpha=0.0)),
    ("cvar_alpha", dict(cvar_alpha=1.5)),
    ("plan_merged_modes", dict(plan_merged_modes="yes")),
])
def test_bad_contingency_settings_name_the_field(field, settings):
    with pytest.raises(PlannerConfigError, match=f"contingency.{field}"):
        PlannerConfig(mode="contingency", contingency=ContingencySettings(**settings))


@pytest.mark.parametrize("probs", [[[0.5, np.nan]], [[0.5, 0.49]], [[0.7, 0.7]]])
def test_probabilities_must_be_finite_and_sum_to_one(probs):
    inp = PlanningInput(np.zeros(4), VEHICLE_SIZE, np.zeros((2, 2)), 10.0, np.zeros((1, 2, T, 2)),
                        np.array(probs), np.array([VEHICLE_SIZE]))
    with pytest.raises(PlannerInputError, match="neighbour_probs"):
        check_probabilities(inp, 1e-3)


def test_first_acceleration_within_the_jerk_bound_of_the_applied_one():
    cfg = PlannerConfig()
    assert first_acceleration_range(np.array([0.0, 0.0]), 10.0, cfg) == pytest.approx((-FIRST_STEP, FIRST_STEP))
    assert first_acceleration_range(None, 10.0, cfg) == cfg.acceleration_range
    # Braking to rest at the bound: stopping (a = -v / dt) stays allowed rather than reversing.
    low, high = first_acceleration_range(np.array([-4.0, 0.0]), 0.1, cfg)
    assert low == pytest.approx(-4.0) and high == pytest.approx(-1.0)
    lower, upper = control_bounds(np.array([1.0, 0.0]), 10.0, cfg)
    assert lower[0] == pytest.approx(1.0 - FIRST_STEP) and upper[0] == pytest.approx(1.0 + FIRST_STEP)
    assert lower[2] == cfg.acceleration_range[0] and upper[1] == cfg.steering_range[1]


# ---------------------------------------------------------------- behaviour (CasADi builds: slow)
def _config(**changes) -> PlannerConfig:
    return PlannerConfig(max_neighbours=2, neighbour_capacities=(), solver=SolverSettings(backend="interpreted"),
                         conflicts=replace(PlannerConfig().conflicts, mode_probability_threshold=0.15), **changes)


@pytest.fixture(scope="module")
def planners():
    """(robust, contingency) planners of the same configuration (their builds take tens of seconds)."""
    return Planner(_config()), Planner(_config(mode="contingency"))


def _input(lane: Lane, ego_speed: float, modes: list[tuple[np.ndarray, np.ndarray]], standing_heading: float = 0.0
           ) -> PlanningInput:
    """One neighbour whose modes are (s [T], l [T]) in the lane frame, the adverse one first."""
    traj = np.stack([lane.point(s, l) for s, l in modes])[None]
    s0, l0 = modes[0][0][0], modes[0][1][0]
    heading = float(lane.heading(np.array(s0))) + standing_heading
    return PlanningInput(
        ego_state=np.array([0.0, 0.0, 0.0, ego_speed]), ego_size=VEHICLE_SIZE, reference_line=lane.centre_line(),
        speed_limit=ego_speed, neighbour_traj=traj, neighbour_probs=np.array([[P_ADVERSE, 1 - P_ADVERSE]]),
        neighbour_size=np.array([VEHICLE_SIZE]), neighbour_heading=np.array([heading]),
        previous_control=np.zeros(2))


def _boxes_clear(states: np.ndarray, lane: Lane, mode: tuple[np.ndarray, np.ndarray], heading: np.ndarray) -> bool:
    """Whether plan states [T', 4] clear the mode's boxes (headings [T] in the world frame) at every step."""
    centres = lane.point(*mode)[None, :len(states)]
    return check_plan(states, VEHICLE_SIZE, centres, heading[None, :len(states)], np.array([VEHICLE_SIZE]),
                      np.zeros(1, int), np.zeros(1, int)).passed


def _arc_length(lane: Lane, states: np.ndarray) -> np.ndarray:
    """[T] the ego centre's arc length along the lane of states [T, 4]."""
    if lane.radius is None:
        return states[:, 0]
    return lane.radius * np.arctan2(states[:, 0], lane.radius - states[:, 1])


def _plan_both(planners, inp):
    robust, contingency = planners
    robust.reset()
    contingency.reset()
    return robust.plan(inp), contingency.plan(inp)


def _assert_tree_keeps_its_promise(plan, lane, modes, headings):
    """The tree was driven; its shared segment clears every mode; every mode has a branch that clears
    it braking within nuPlan's comfort bound."""
    tree = plan.contingency
    assert tree is not None, plan.fallback_reason
    Ts = tree.shared_steps
    for mode, heading in zip(modes, headings):
        assert _boxes_clear(tree.states[0, :Ts], lane, mode, heading)
        clearing = [s for s in range(len(tree.states)) if _boxes_clear(tree.states[s], lane, mode, heading)]
        assert clearing
        assert max(tree.controls[s, :, 0].min() for s in clearing) >= MIN_LON_ACCEL
    return tree


def _lane(curved: bool) -> Lane:
    return Lane(ARC_RADIUS if curved else None)


def _times() -> np.ndarray:
    return DT * np.arange(1, T + 1)


@pytest.mark.slow
@pytest.mark.parametrize("curved", [False, True], ids=["straight", "arc"])
def test_junction_car_that_may_go_contingency_proceeds_slower_robust_waits(planners, curved):
    """A car waits at a junction 30 m ahead, 6 m to the right, facing the lane; it stays (p 0.7) or
    crosses at 6 m/s from t = 1 s (p 0.3). Ego at 10 m/s."""
    lane, t = _lane(curved), _times()
    s_cross = 30.0
    go = (np.full(T, s_cross), -6.0 + 6.0 * np.clip(t - 1.0, 0.0, None))
    stay = (np.full(T, s_cross), np.full(T, -6.0))
    headings = [lane.heading(go[0]) + np.pi / 2] * 2
    robust, contingency = _plan_both(planners, _input(lane, 10.0, [go, stay], np.pi / 2))
    # Robust waits: its front stays short of the crossing car's near side.
    assert _arc_length(lane, robust.states)[-1] + 2.5 < s_cross - 1.0
    tree = _assert_tree_keeps_its_promise(contingency, lane, [go, stay], headings)
    s_nominal = _arc_length(lane, contingency.states)
    assert s_nominal[-1] > _arc_length(lane, robust.states)[-1] + 3.0  # proceeds ...
    assert contingency.states[:, 3].min() < 10.0 - 0.3  # ... at reduced speed
    # If it goes: the branch for it brakes in time, short of the crossing.
    go_branch = [s for s in range(len(tree.states)) if tree.scenarios.mode_of(s, 0) == 0][0]
    assert _arc_length(lane, tree.states[go_branch])[-1] + 2.5 < s_cross - 1.0
    assert tree.controls[go_branch, :, 0].min() >= MIN_LON_ACCEL


@pytest.mark.slow
@pytest.mark.parametrize("curved", [False, True], ids=["straight", "arc"])
def test_possible_cut_in_keeps_speed_with_a_braking_branch(planners, curved):
    """A car 25 m ahead in the right lane at 14 m/s keeps its lane (p 0.7) or cuts in between 0.5 s
    and 2 s (p 0.3). Ego at 15 m/s."""
    lane, t = _lane(curved), _times()
    s = 25.0 + 14.0 * t
    cut_l = -4.0 + 4.0 * 0.5 * (1 - np.cos(np.pi * np.clip((t - 0.5) / 1.5, 0.0, 1.0)))
    cut, keep = (s, cut_l), (s, np.full(T, -4.0))
    headings = [lane.heading(s) + np.gradient(cut_l, s), lane.heading(s)]
    robust, contingency = _plan_both(planners, _input(lane, 15.0, [cut, keep]))
    tree = _assert_tree_keeps_its_promise(contingency, lane, [cut, keep], headings)
    Ts = tree.shared_steps
    # Keeps its speed, more of it than the robust plan, which yields to the cut-in now ...
    assert contingency.states[:, 3].min() >= 15.0 - 0.5
    assert contingency.states[Ts - 1, 3] > robust.states[Ts - 1, 3]
    # ... while the branch for the cut-in brakes for it.
    cut_branch = [s for s in range(len(tree.states)) if tree.scenarios.mode_of(s, 0) == 0][0]
    assert tree.states[cut_branch, -1, 3] < contingency.states[-1, 3] - 0.5


@pytest.mark.slow
@pytest.mark.parametrize("curved", [False, True], ids=["straight", "arc"])
def test_lead_that_may_brake_hard_keeps_the_distance_its_braking_branch_needs(planners, curved):
    """A lead 25 m ahead at 15 m/s cruises (p 0.7) or brakes at -6 m/s^2 to a stop (p 0.3). Ego at 15 m/s."""
    lane, t = _lane(curved), _times()
    cruise = (25.0 + 15.0 * t, np.zeros(T))
    tc = np.clip(t, 0.0, 2.5)
    brake = (25.0 + 15.0 * tc - 3.0 * tc ** 2, np.zeros(T))
    headings = [lane.heading(brake[0]), lane.heading(cruise[0])]
    robust, contingency = _plan_both(planners, _input(lane, 15.0, [brake, cruise]))
    tree = _assert_tree_keeps_its_promise(contingency, lane, [brake, cruise], headings)
    brake_branch = [s for s in range(len(tree.states)) if tree.scenarios.mode_of(s, 0) == 0][0]
    # The braking branch stops behind the stopped lead, within the comfort bound, from where the
    # shared segment left it; the nominal plan drives at least as far as the robust one.
    assert _arc_length(lane, tree.states[brake_branch])[-1] + 2.5 < brake[0][-1] - 2.5
    assert _arc_length(lane, contingency.states)[-1] >= _arc_length(lane, robust.states)[-1] - 0.5


@pytest.mark.slow
def test_replanning_never_steps_the_acceleration():
    """Without the jerk residuals the optimum in front of a stopped car brakes at -4 m/s^2 from the first
    step; with the bound the first acceleration stays within jerk * dt of the applied 0, in both modes."""
    lane = _lane(False)
    stopped = (np.full(T, 40.0), np.zeros(T))
    inp = replace(_input(lane, 15.0, [stopped, stopped]), neighbour_probs=np.array([[0.5, 0.5]]))
    weights = CostWeights(jerk=0.0, jerk_limit=0.0)
    free = Planner(_config(weights=weights, bound_first_acceleration=False)).plan(inp)
    assert free.controls[0, 0] == pytest.approx(-4.0, abs=0.05)
    for mode in ("robust", "contingency"):
        plan = Planner(_config(weights=weights, mode=mode)).plan(inp)
        assert abs(plan.controls[0, 0]) <= FIRST_STEP + 1e-9, (mode, plan.fallback)


@pytest.mark.slow
def test_bad_probabilities_never_reach_the_solver(planners, monkeypatch):
    _, contingency = planners
    lane = _lane(False)
    stay = (np.full(T, 30.0), np.full(T, -6.0))
    inp = replace(_input(lane, 10.0, [stay, stay]), neighbour_probs=np.array([[0.5, 0.6]]))
    monkeypatch.setattr(contingency, "build_instance", lambda *a, **k: pytest.fail("reached the problem build"))
    with pytest.raises(PlannerInputError, match="neighbour_probs"):
        contingency.plan(inp)



@pytest.mark.slow
def test_cvar_weighs_the_adverse_branch_by_its_tail():
    """CVaR_0.5 of the lead that may brake hard: the braking branch (p 0.3, the costlier) weighs
    0.3 / 0.5, the cruising scenario the rest of the tail; the tree still keeps its promise."""
    lane, t = _lane(False), _times()
    cruise = (25.0 + 15.0 * t, np.zeros(T))
    tc = np.clip(t, 0.0, 2.5)
    brake = (25.0 + 15.0 * tc - 3.0 * tc ** 2, np.zeros(T))
    planner = Planner(_config(mode="contingency", contingency=ContingencySettings(cvar_alpha=0.5)))
    plan = planner.plan(_input(lane, 15.0, [brake, cruise]))
    tree = _assert_tree_keeps_its_promise(plan, lane, [brake, cruise], [lane.heading(brake[0]), lane.heading(cruise[0])])
    adverse = np.array([tree.scenarios.mode_of(s, 0) == 0 for s in range(len(tree.weights))])
    # (copies of a scenario below the value at risk keep CVAR_FLOOR_FRACTION of their probability)
    assert tree.weights[adverse].sum() == pytest.approx(P_ADVERSE / 0.5, abs=CVAR_FLOOR_FRACTION)
    assert tree.weights[~adverse].sum() == pytest.approx(1 - P_ADVERSE / 0.5, abs=CVAR_FLOOR_FRACTION)
