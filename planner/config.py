"""Planner configuration: horizon, vehicle model, control bounds, cost weights, solver settings.

Every field is validated at construction (`PlannerConfig.__post_init__`), so a bad
configuration fails before any CasADi graph is built, with a `PlannerConfigError` (a
ValueError) naming the field, what was found and what is expected.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

from motion.bicycle import HIGHWAY_ENV_WHEELBASE
from motion.comfort_bounds import MAX_ABS_LON_JERK, MAX_ABS_YAW_ACCEL, MAX_LON_ACCEL

from .errors import PlannerConfigError

#: highway-env ContinuousAction defaults (highway_env.envs.common.action.ContinuousAction).
HIGHWAY_ENV_ACCELERATION_BOUND = 5.0  # [m/s^2]
HIGHWAY_ENV_STEERING_BOUND = math.pi / 4  # [rad] front-wheel angle
#: Normal plans brake no harder than this, inside nuPlan's comfort bound motion.comfort_bounds.MIN_LON_ACCEL.
COMFORT_BRAKING = -4.0  # [m/s^2], inside nuPlan's -4.05
#: The emergency stop's deceleration: a tyre limit on dry asphalt (about 0.8 g).
EMERGENCY_DECELERATION = -8.0  # [m/s^2]

#: Backends of the per-iteration CasADi Functions (planner/compiled.py): "auto" uses a cached
#: compiled library when one was built for this problem and the interpreted Functions otherwise;
#: "compiled" builds the library if it is missing (minutes, once); "interpreted" never compiles.
BACKEND_AUTO, BACKEND_INTERPRETED, BACKEND_COMPILED = "auto", "interpreted", "compiled"
BACKENDS = (BACKEND_AUTO, BACKEND_INTERPRETED, BACKEND_COMPILED)

#: Safety neighbour selection modes.
SAFETY_ALL_MODES = "all_modes"  #: every neighbour, every mode, weighted by probability
SAFETY_DIPP_CLOSEST_AHEAD = "dipp_closest_ahead"  #: DIPP: closest interactive neighbour ahead, top mode
SAFETY_SELECTIONS = (SAFETY_ALL_MODES, SAFETY_DIPP_CLOSEST_AHEAD)

#: Planner modes: "robust" plans one trajectory clear of every probable mode; "contingency" plans
#: a shared first segment, then one branch per scenario of the branched neighbours' modes
#: (contingency_problem.py).
MODE_ROBUST, MODE_CONTINGENCY = "robust", "contingency"
#: Where the safety rows are evaluated (PlannerConfig.safety_rows): in numpy beside the CasADi
#: Functions (safety_rows.py), or inside them as CasADi instructions (the same rows; the reference).
SAFETY_ROWS_NUMPY, SAFETY_ROWS_CASADI = "numpy", "casadi"
SAFETY_ROWS = (SAFETY_ROWS_NUMPY, SAFETY_ROWS_CASADI)
PLANNER_MODES = (MODE_ROBUST, MODE_CONTINGENCY)
#: How far the neighbour probabilities of one neighbour may be from summing to 1 in contingency
#: mode (they weigh its branches, so they must mean what they say).
PROBABILITY_SUM_TOLERANCE = 1e-3


@dataclass(frozen=True)
class CostWeights:
    """The weights xi_i of paper eq. 34 (residual = xi_i * C_i, cost = 1/2 sum ||xi_i C_i||^2).

    Units: each weight multiplies a residual in the unit named, so the squared weight is
    the price of one unit squared of that quantity per step.
    """

    # Ride comfort.
    acceleration: float = 0.3  #: per m/s^2
    jerk: float = 0.1  #: per m/s^3
    steering: float = 1.0  #: per rad
    steering_rate: float = 1.0  #: per rad/s
    lateral_acceleration: float = 0.1  #: per m/s^2
    #: Longitudinal jerk beyond PlannerConfig.max_jerk (a smooth hinge: softplus of |jerk| - bound).
    jerk_limit: float = 3.0  #: per m/s^3 beyond the bound
    #: Yaw acceleration beyond PlannerConfig.max_yaw_acceleration (softplus, like jerk_limit).
    yaw_acceleration_limit: float = 3.0  #: per rad/s^2 beyond the bound
    # Lane adherence (distance and heading to the route's centre line, exact on arcs).
    lane_lateral: float = 1.0  #: per m
    lane_heading: float = 3.0  #: per sin(rad)
    # Progress: speed towards min(speed limit, sqrt(a_lat_max / |curvature|)).
    speed: float = 0.5  #: per m/s
    # Safety: penetration into the size-dependent margin around each neighbour mode.
    safety: float = 10.0  #: per m, times sqrt(mode probability)
    #: Yield: the ego's front this far [m] past its speed-dependent gap behind a conflict's entry (conflicts.py).
    yield_gap: float = 10.0  #: per m
    # v >= 0 as a stiff residual (weight >= MIN_NONNEGATIVE_SPEED_WEIGHT).
    nonnegative_speed: float = 1.0e3  #: per m/s of negative speed


#: The minimum stiffness of the v >= 0 residual (at weight 10 plans reverse).
MIN_NONNEGATIVE_SPEED_WEIGHT = 1.0e3


@dataclass(frozen=True)
class SafetyMargins:
    """The footprint clearance residual (residuals.py, "safety").

    The ego is `ego_discs` discs along its axis (at its planned heading) that cover its box;
    each neighbour mode is a capsule along its predicted heading at that step (the segment
    of half length (L - W) / 2, radius W / 2). Each ego disc's residual is
    footprint_buffer - (disc-to-segment distance - r_disc - r_capsule), when positive: the
    clearance between the two footprints below the buffer, whatever the two headings.
    A car in the adjacent lane (centres 4 m apart, side by side) clears by 1.7 m; the
    distance kept to a car ahead in the ego's corridor is the yield residual's (ConflictSettings).
    """

    footprint_buffer: float = 0.5  #: [m] clearance wanted beyond footprint contact
    ego_discs: int = 3  #: discs covering the ego's box
    smoothing: float = 0.1  #: [m] eps of the smooth distance sqrt(d^2 + eps^2): finite at d = 0
    #: Below this predicted displacement per step [m] a neighbour's direction is taken from
    #: its given heading (or its other steps) rather than from noise.
    min_motion: float = 0.05


@dataclass(frozen=True)
class ConflictSettings:
    """Yield-or-pass before the solve, and the safety check after it (conflicts.py, safety_check.py).

    A neighbour mode with probability >= mode_probability_threshold whose predicted box
    reaches into the ego's corridor (the reference line +- W_ego / 2 + corridor_buffer) is a
    conflict; the ego passes it only if the start plan's rear is beyond the conflict zone
    pass_time_margin before the neighbour gets there, and yields otherwise: its front stays
    standstill_gap + time_gap * v behind the conflict's entry point. The same threshold picks
    the modes the returned plan's box-overlap check runs against.
    """

    mode_probability_threshold: float = 0.1  #: modes at or above it are conflicts and are checked
    corridor_buffer: float = 0.5  #: [m] beyond the ego's half width
    pass_time_margin: float = 1.0  #: [s]
    standstill_gap: float = 2.0  #: [m] front to the conflict's entry at rest
    time_gap: float = 1.0  #: [s] of speed added to the gap
    #: A neighbour behind the ego in its corridor heading within this [rad] of the lane closes from
    #: behind: no conflict, and the check ignores it (braking for it would only make things worse).
    same_direction_angle: float = 0.7854


@dataclass(frozen=True)
class SolverSettings:
    """Projected Levenberg-Marquardt on the condensed Gauss-Newton model (solver.py)."""

    max_iterations: int = 60
    #: Converged when no single control offers more than this relative cost decrease:
    #: max_i pg_i^2 / (2 H_ii (1 + cost)) (solver.stationarity; pg the projected gradient).
    stationarity_tolerance: float = 1e-8
    #: Stop when a step reduces the cost by less than this fraction.
    relative_cost_tolerance: float = 1e-12
    #: Converged (solver.CONVERGED_COST) when the last `cost_convergence_window` accepted steps
    #: together reduced the cost by no more than this fraction of it, a millionth a step: Ceres'
    #: function_tolerance and scipy's ftol, over a window of steps so that one short step does
    #: not end a solve. It ends solves that crawl along a hinge or a bound, which would otherwise
    #: run to max_iterations for a plan no different. 0 turns it off.
    cost_convergence_tolerance: float = 1e-5
    cost_convergence_window: int = 10
    initial_damping: float = 1e-3  #: mu_0, relative to max(diag(H))
    max_damping: float = 1e12  #: give up above this (no descent step found)
    #: Model the hinge rows (v >= 0, safety) piecewise in each step (solver.py); False: plain
    #: Gauss-Newton, which sees a hinge only where it is already active.
    hinge_model: bool = True
    backend: str = BACKEND_AUTO  #: BACKENDS
    #: Folder of compiled libraries; None: $PIOFORMER_SIM_CACHE or ~/.cache/pioformer-sim/planner.
    cache_dir: str | None = None


@dataclass(frozen=True)
class ContingencySettings:
    """The contingency mode (PlannerConfig.mode = "contingency"; scenario_tree.py, contingency_problem.py).

    The plan is a shared first segment of `shared_s` (the controls executed before the future is
    known), then one branch per scenario. A scenario assigns one mode to each conflicting
    branched neighbour (one whose modes of p >= probability_floor differ in what they demand of
    the ego: some conflict with its corridor and some do not, or their yield limits differ by
    demand_tolerance or more; at most max_branched_neighbours of them, the nearest; every other
    neighbour is walled off in every branch as in the robust mode); a neighbour's modes closer
    than mode_merge_distance at their endpoints are one mode; the `scenarios` most probable joint
    assignments are kept and every other one is merged into the kept one nearest to it. Branch s carries the residuals of the robust
    problem against its own scenario, scaled by sqrt(w_s) (cost sum_s w_s J_s); the shared
    segment also clears every mode of p >= probability_floor. w_s = p_s (expected cost) or, with
    cvar_alpha < 1, the Rockafellar-Uryasev weights of CVaR_alpha by iteratively re-weighted
    least squares (cvar_iterations solves at most).
    """

    scenarios: int = 4  #: S branches kept
    shared_s: float = 1.0  #: [s] the shared first segment, shorter than the horizon
    probability_floor: float = 0.05  #: modes at or above it are cleared by the shared segment
    #: CVaR level: 1 is the expectation, towards 0 the worst scenario
    cvar_alpha: float = 1.0
    cvar_iterations: int = 3
    max_branched_neighbours: int = 3
    #: [m] a neighbour's modes whose endpoints lie closer than this to a more probable one's are one
    #: mode to the scenarios (scenario_tree.mode_groups): under half a car length, the same future.
    mode_merge_distance: float = 2.0
    #: The kept scenario's branch also clears the modes of p >= probability_floor of the assignments
    #: merged into it (scenario_tree.ScenarioSet.merged_modes), so every probable mode is some
    #: branch's to clear; False plans each branch against its own assignment alone, and a probable
    #: mode in no kept assignment then fails the guarantee.
    plan_merged_modes: bool = True
    #: [m] two probable modes of a neighbour that both conflict demand the same of the ego when
    #: their yield limits (conflicts.nearest_conflict_limit) differ by less than this at every
    #: step; a neighbour is branched on only when its probable modes demand different things.
    demand_tolerance: float = 2.0
    #: [m/s^2] the hardest braking of a branch. A branch is driven only by the next steps' plans,
    #: whose first acceleration is bound to the comfort range and the jerk bound; a branch that
    #: brakes harder than they can is a promise nobody keeps, so the default is the comfort bound
    #: (nuPlan's -4.05 with margin). Down to emergency_deceleration may be set: a plan whose
    #: branch uses it records that on the plan (ContingencyPlan.hard_braking_branches).
    branch_braking: float = COMFORT_BRAKING


@dataclass(frozen=True)
class PlannerConfig:
    """Everything the planner needs besides its per-step inputs."""

    horizon_steps: int = 30  #: T, as the predictor's FUTURE_STEPS
    step_s: float = 0.1  #: dt, equal to highway-env's 1 / simulation_frequency at 10 Hz
    wheelbase: float = HIGHWAY_ENV_WHEELBASE  #: L of highway-env's kinematic bicycle [m]
    #: (min, max) acceleration [m/s^2] of normal plans (and of every fallback but the emergency stop):
    #: comfortable, inside highway-env ContinuousAction's (-5, 5) and nuPlan's [-4.05, 2.40].
    acceleration_range: tuple[float, float] = (COMFORT_BRAKING, MAX_LON_ACCEL)
    #: The emergency stop's acceleration [m/s^2] (the last fallback only): below acceleration_range[0].
    emergency_deceleration: float = EMERGENCY_DECELERATION
    #: When every plan overlaps, the emergency stop is used only if it lowers the predicted impact
    #: speed (the closing speed |v_ego - v_other| at the first overlapping step) by at least this
    #: [m/s] below every plan inside the normal bounds; otherwise (a car predicted to run into an
    #: ego that has stopped, or into its side from behind) harder braking changes nothing or makes
    #: the impact worse, and the normal plan with the lowest impact speed is driven, flagged as
    #: overlapping.
    emergency_min_impact_speed_gain: float = 0.25
    #: |longitudinal jerk| bound [m/s^3] of normal plans (the jerk_limit residual), nuPlan's.
    max_jerk: float = MAX_ABS_LON_JERK
    #: |yaw acceleration| bound [rad/s^2], nuPlan's: of normal plans (the yaw_acceleration_limit
    #: residual) and of the plans along the centre line (initial_plan.along_line: the car-following
    #: start, the braking fallbacks, the emergency stop).
    max_yaw_acceleration: float = MAX_ABS_YAW_ACCEL
    #: (min, max) front-wheel steering [rad], highway-env ContinuousAction's steering_range.
    steering_range: tuple[float, float] = (-HIGHWAY_ENV_STEERING_BOUND, HIGHWAY_ENV_STEERING_BOUND)
    #: Lateral acceleration allowed when choosing the reference speed on a curve [m/s^2].
    max_lateral_acceleration: float = 3.0
    #: Neighbour slots of the largest problem; beyond this the closest to the initial plan are kept.
    max_neighbours: int = 10
    #: Smaller problems the planner also builds, each on first use: a step is solved on the
    #: smallest problem whose slots hold its neighbours (an evaluation's cost grows with the slots,
    #: 0.55 / 1.09 / 1.53 / 2.27 ms for 2 / 4 / 6 / 10 of them, interpreted, measured here), and
    #: empty slots weigh nothing, so every size gives the same plan. () builds max_neighbours only.
    neighbour_capacities: tuple[int, ...] = (2, 4, 6)
    num_modes: int = 6  #: K prediction modes per neighbour
    safety_selection: str = SAFETY_ALL_MODES
    #: Half-width of the corridor [m] in which DIPP's selection counts a neighbour as interactive.
    dipp_corridor_half_width: float = 2.0
    weights: CostWeights = field(default_factory=CostWeights)
    margins: SafetyMargins = field(default_factory=SafetyMargins)
    conflicts: ConflictSettings = field(default_factory=ConflictSettings)
    solver: SolverSettings = field(default_factory=SolverSettings)
    #: Starts solved, cheapest (by start cost) first (planner.py): "initial" (inverse kinematics
    #: of the ego's top mode), "warm" (previous plan shifted), "car_following" (IDM-like braking
    #: for the nearest conflict).
    starts: tuple[str, ...] = ("initial", "warm", "car_following")
    #: Stop at the first start whose solution passes the safety check (the time budget); False:
    #: solve every start and keep the cheapest safe solution.
    stop_at_first_safe: bool = True
    #: A returned plan whose speed dips below this [m/s] is rejected (the v >= 0 residual is soft).
    min_plan_speed: float = -0.05
    #: Re-project the solution on the centre line and re-solve (warm) when the local circle's
    #: curvature at some step changed by more than this [1/m]: on lines and arcs the lane
    #: residual is exact wherever the reference point sits, so only curve transitions re-solve.
    reproject: bool = True
    reprojection_curvature_tolerance: float = 1e-3
    #: The first acceleration of every plan within max_jerk * step_s of the one applied last step,
    #: as a box bound (control_bounds.py); False: only the jerk residuals price the step.
    bound_first_acceleration: bool = True
    mode: str = MODE_ROBUST  #: PLANNER_MODES
    #: SAFETY_ROWS: "numpy" evaluates the safety rows, most of a problem's rows, as array operations
    #: beside the CasADi Functions (safety_rows.py); "casadi" inside them, as instructions of
    #: CasADi's virtual machine (the same rows and optimum, several times slower an evaluation).
    safety_rows: str = SAFETY_ROWS_NUMPY
    contingency: ContingencySettings = field(default_factory=ContingencySettings)

    def __post_init__(self) -> None:
        _positive_int(self, "horizon_steps", "e.g. 30 (the predictor's 3 s at 10 Hz)")
        _positive_int(self, "max_neighbours", "e.g. 10")
        if not (isinstance(self.neighbour_capacities, tuple)
                and all(isinstance(c, int) and not isinstance(c, bool) and c >= 1 for c in self.neighbour_capacities)):
            raise PlannerConfigError(
                f"PlannerConfig.neighbour_capacities={self.neighbour_capacities!r}; expected a tuple of ints >= 1 "
                "(e.g. (2, 4, 6)), or () for max_neighbours only")
        _positive_int(self, "num_modes", "e.g. 6 (the predictor's K)")
        for name in ("step_s", "wheelbase", "max_lateral_acceleration", "dipp_corridor_half_width"):
            _positive_float(self, name)
        _range(self, "acceleration_range", math.inf, "highway-env's default is (-5, 5)")
        _range(self, "steering_range", math.pi / 2, "highway-env's default is (-pi/4, pi/4); "
               "|delta| must stay below pi/2 where tan(delta) diverges")
        if self.safety_selection not in SAFETY_SELECTIONS:
            raise PlannerConfigError(
                f"PlannerConfig.safety_selection={self.safety_selection!r} is unknown; "
                f"choose one of {SAFETY_SELECTIONS}")
        if self.safety_rows not in SAFETY_ROWS:
            raise PlannerConfigError(
                f"PlannerConfig.safety_rows={self.safety_rows!r} is unknown; choose one of {SAFETY_ROWS}")
        if not (math.isfinite(self.min_plan_speed) and self.min_plan_speed <= 0):
            raise PlannerConfigError(f"PlannerConfig.min_plan_speed={self.min_plan_speed} must be <= 0")
        if not (math.isfinite(self.reprojection_curvature_tolerance)
                and self.reprojection_curvature_tolerance > 0):
            raise PlannerConfigError(
                f"PlannerConfig.reprojection_curvature_tolerance={self.reprojection_curvature_tolerance} "
                "must be > 0 [1/m]")
        for f in fields(self.weights):
            value = getattr(self.weights, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise PlannerConfigError(
                    f"PlannerConfig.weights.{f.name}={value!r} must be a finite number >= 0")
        if self.weights.nonnegative_speed < MIN_NONNEGATIVE_SPEED_WEIGHT:
            raise PlannerConfigError(
                f"PlannerConfig.weights.nonnegative_speed={self.weights.nonnegative_speed} must be "
                f">= {MIN_NONNEGATIVE_SPEED_WEIGHT:g}: a softer v >= 0 residual lets the plan reverse")
        _number(self.margins, "margins.footprint_buffer", 0.0, False)
        for name in ("smoothing", "min_motion"):
            _number(self.margins, f"margins.{name}", 0.0, True)
        if not (isinstance(self.margins.ego_discs, int) and 1 <= self.margins.ego_discs <= MAX_EGO_DISCS):
            raise PlannerConfigError(
                f"PlannerConfig.margins.ego_discs={self.margins.ego_discs!r}; expected an int in 1..{MAX_EGO_DISCS}")
        c = self.conflicts
        _number(c, "conflicts.mode_probability_threshold", 0.0, True)
        if c.mode_probability_threshold > 1:
            raise PlannerConfigError(
                f"PlannerConfig.conflicts.mode_probability_threshold={c.mode_probability_threshold}; expected in (0, 1]")
        for name in ("corridor_buffer", "pass_time_margin", "standstill_gap", "time_gap"):
            _number(c, f"conflicts.{name}", 0.0, False)
        _number(c, "conflicts.same_direction_angle", 0.0, True)
        if not (isinstance(self.emergency_deceleration, (int, float)) and math.isfinite(self.emergency_deceleration)
                and self.emergency_deceleration <= self.acceleration_range[0]):
            raise PlannerConfigError(
                f"PlannerConfig.emergency_deceleration={self.emergency_deceleration!r}; expected a finite number "
                f"<= acceleration_range[0]={self.acceleration_range[0]} (e.g. {EMERGENCY_DECELERATION})")
        _number(self, "max_jerk", 0.0, True)
        _number(self, "max_yaw_acceleration", 0.0, True)
        _number(self, "emergency_min_impact_speed_gain", 0.0, False)
        if (not isinstance(self.starts, tuple) or not self.starts or len(set(self.starts)) != len(self.starts)
                or any(name not in START_NAMES for name in self.starts)):
            raise PlannerConfigError(
                f"PlannerConfig.starts={self.starts!r}; expected a non-empty tuple of distinct names from {START_NAMES}")
        _check_solver(self.solver)
        if self.mode not in PLANNER_MODES:
            raise PlannerConfigError(f"PlannerConfig.mode={self.mode!r} is unknown; choose one of {PLANNER_MODES}")
        _check_contingency(self)

    @property
    def shared_steps(self) -> int:
        """The contingency mode's shared first segment in steps."""
        return int(round(self.contingency.shared_s / self.step_s))

    @property
    def control_lower(self) -> tuple[float, float]:
        """Lower bounds of one control (a, delta)."""
        return (float(self.acceleration_range[0]), float(self.steering_range[0]))

    @property
    def control_upper(self) -> tuple[float, float]:
        """Upper bounds of one control (a, delta)."""
        return (float(self.acceleration_range[1]), float(self.steering_range[1]))

    @property
    def problem_sizes(self) -> tuple[int, ...]:
        """The neighbour slots of every problem the planner may build, ascending; the last is max_neighbours."""
        return tuple(sorted({c for c in self.neighbour_capacities if c < self.max_neighbours} | {self.max_neighbours}))

    def problem_size_for(self, neighbours: int) -> int:
        """The slots of the smallest problem that holds `neighbours` selected neighbours."""
        return next(c for c in self.problem_sizes if c >= min(neighbours, self.max_neighbours))

    def as_dict(self) -> dict:
        return asdict(self)


#: The starts PlannerConfig.starts may name (planner.py).
START_NAMES = ("initial", "warm", "car_following")
#: More ego discs than this only grow the problem (3 cover a 5 m x 2 m car within 0.3 m).
MAX_EGO_DISCS = 6


def _check_solver(s: SolverSettings) -> None:
    """PlannerConfig.solver's fields, each with a message naming it."""
    if not (isinstance(s.max_iterations, int) and s.max_iterations >= 1):
        raise PlannerConfigError(f"PlannerConfig.solver.max_iterations={s.max_iterations!r} must be an int >= 1")
    for name in ("stationarity_tolerance", "relative_cost_tolerance", "initial_damping", "max_damping"):
        value = getattr(s, name)
        if not (math.isfinite(value) and value > 0):
            raise PlannerConfigError(f"PlannerConfig.solver.{name}={value} must be > 0")
    _number(s, "solver.cost_convergence_tolerance", 0.0, False)  # 0 turns the test off
    if not (isinstance(s.cost_convergence_window, int) and s.cost_convergence_window >= 1):
        raise PlannerConfigError(f"PlannerConfig.solver.cost_convergence_window={s.cost_convergence_window!r} "
                                 "must be an int >= 1")
    if s.backend not in BACKENDS:
        raise PlannerConfigError(f"PlannerConfig.solver.backend={s.backend!r} is unknown; choose one of {BACKENDS}")


def _check_contingency(cfg: PlannerConfig) -> None:
    """PlannerConfigError naming the ContingencySettings field that is out of range."""
    c = cfg.contingency
    for name in ("scenarios", "cvar_iterations", "max_branched_neighbours"):
        value = getattr(c, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise PlannerConfigError(f"PlannerConfig.contingency.{name}={value!r} must be an int >= 1")
    _number(c, "contingency.shared_s", 0.0, True)
    horizon = cfg.horizon_steps * cfg.step_s
    # The shared segment only has to fit the horizon where the tree is planned: a robust planner
    # with a short horizon does not use it.
    if cfg.mode == MODE_CONTINGENCY and not 1 <= cfg.shared_steps < cfg.horizon_steps:
        raise PlannerConfigError(
            f"PlannerConfig.contingency.shared_s={c.shared_s!r} s must cover at least one step of {cfg.step_s} s "
            f"and be shorter than the horizon (horizon_steps={cfg.horizon_steps}: {horizon:g} s), leaving the "
            "branches at least one step; shorten contingency.shared_s or lengthen horizon_steps")
    if not (isinstance(c.cvar_alpha, (int, float)) and not isinstance(c.cvar_alpha, bool)
            and math.isfinite(c.cvar_alpha) and 0 < c.cvar_alpha <= 1):
        raise PlannerConfigError(
            f"PlannerConfig.contingency.cvar_alpha={c.cvar_alpha!r}; expected in (0, 1] (1: the expected cost)")
    _number(c, "contingency.probability_floor", 0.0, True)
    _number(c, "contingency.mode_merge_distance", 0.0, False)
    _number(c, "contingency.demand_tolerance", 0.0, True)
    if not isinstance(c.plan_merged_modes, bool):
        raise PlannerConfigError(
            f"PlannerConfig.contingency.plan_merged_modes={c.plan_merged_modes!r}; expected true or false")
    if c.probability_floor >= 1:
        raise PlannerConfigError(
            f"PlannerConfig.contingency.probability_floor={c.probability_floor}; expected in (0, 1)")
    if not (isinstance(c.branch_braking, (int, float)) and math.isfinite(c.branch_braking)
            and cfg.emergency_deceleration <= c.branch_braking <= cfg.acceleration_range[0]):
        raise PlannerConfigError(
            f"PlannerConfig.contingency.branch_braking={c.branch_braking!r}; expected between "
            f"emergency_deceleration={cfg.emergency_deceleration} and acceleration_range[0]={cfg.acceleration_range[0]}")


def _number(obj, name: str, low: float, strict: bool) -> None:
    """obj.<last part of name> must be a finite number > low (strict) or >= low."""
    value = getattr(obj, name.split(".")[-1])
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) \
        and (value > low if strict else value >= low)
    if not ok:
        raise PlannerConfigError(
            f"PlannerConfig.{name}={value!r}; expected a finite number {'>' if strict else '>='} {low:g}")


def _positive_int(cfg: PlannerConfig, name: str, hint: str) -> None:
    value = getattr(cfg, name)
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
        raise PlannerConfigError(f"PlannerConfig.{name}={value!r} must be a positive int, {hint}")


def _positive_float(cfg: PlannerConfig, name: str) -> None:
    value = getattr(cfg, name)
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise PlannerConfigError(
            f"PlannerConfig.{name}={value!r} must be a finite number > 0")


def _range(cfg: PlannerConfig, name: str, magnitude_limit: float, hint: str) -> None:
    value = getattr(cfg, name)
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise PlannerConfigError(f"PlannerConfig.{name}={value!r} must be a (min, max) pair; {hint}") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise PlannerConfigError(f"PlannerConfig.{name}={value!r} must be finite; {hint}")
    if not low < 0 < high:
        raise PlannerConfigError(
            f"PlannerConfig.{name}={value!r} is inverted or excludes 0: need min < 0 < max; {hint}")
    if max(-low, high) >= magnitude_limit:
        raise PlannerConfigError(f"PlannerConfig.{name}={value!r} is too wide; {hint}")
