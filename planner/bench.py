"""Planner solve times cold and warm (ours vs CasADi sqpmethod vs scipy least_squares) on two instance mixes.

"random" (random_inputs.py): 10 neighbours x 6 modes, alternately straight and curved
lanes; per instance a cold plan, then the next cycle (ego moved along its plan,
predictions shifted one step and perturbed) planned warm. "conflict"
(conflict_scenarios.py): the scripted conflict situations (lead braking, stopped car, car
across the lane, crossing from either side, cut-in, on-ramp merge, slow lead plus crossing,
oncoming), straight and on an arc, the ego's speed scaled by 0.9-1; cold at t = 0, warm
at the next cycle with exact predictions. On exactly those problems, from exactly the
start our planner returned (its own yield decisions), the benchmark times our projected
Levenberg-Marquardt, CasADi's sqpmethod (Gauss-Newton Hessian, qrqp) and scipy's
least_squares (trf, the cost reference), in one run, interleaved; `plan` is the whole
plan() call, every start it solved included.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

from atomic_io import write_text_atomic

from .config import BACKEND_AUTO, BACKEND_COMPILED, BACKENDS, SolverSettings

#: The solver's targets (2 cores): warm median <= half of sqpmethod's, <= 10 ms, p95 <= 30 ms.
TARGET_WARM_MEDIAN_S = 0.010
TARGET_WARM_P95_S = 0.030
TARGET_SQP_RATIO = 0.5
#: The whole plan() call, all starts included, median <= 20 ms; >= 99 % of warm solves at scipy's cost.
TARGET_PLAN_WARM_MEDIAN_S = 0.020
TARGET_SAME_OPTIMUM_FRACTION = 0.99
MIXES = ("random", "conflict")
#: Ego speed scale of the conflict instances (below 1: still avoidable by braking at -4 m/s^2).
CONFLICT_SPEED_SCALE = (0.9, 1.0)
#: The relative cost gap to the reference counted as "the same optimum".
SAME_OPTIMUM_GAP = 1e-3
#: scipy least_squares settings of the reference (tight; capped so one bad instance cannot stall).
REFERENCE_TOLERANCE = 1e-12
REFERENCE_MAX_EVALUATIONS = 400
DEFAULT_INSTANCES = 50
#: Each timed call runs this many times on the same problem; its time is the fastest run
#: (timeit's rule: the others measure the machine's other load), the first run is kept too.
DEFAULT_REPEATS = 3
DEFAULT_SEED = 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="OUT", help="also write the result JSON to this file (atomically)")
    parser.add_argument("--instances", type=int, default=DEFAULT_INSTANCES,
                        help=f"random instances, half straight and half curved (default {DEFAULT_INSTANCES}, "
                             "at least 2)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="random seed of the instances")
    parser.add_argument("--repeats", type=int, default=DEFAULT_REPEATS,
                        help=f"runs of each timed call, the fastest counts (default {DEFAULT_REPEATS}; the first "
                             "run's times are reported too, as time_ms_first)")
    parser.add_argument("--mix", default="both", choices=MIXES + ("both",),
                        help="instances: random (10 neighbours x 6 modes), conflict (the scripted conflict situations), "
                             "or both (default; each reported on its own)")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip scipy least_squares (no cost gaps; much faster)")
    parser.add_argument("--backend", default="auto", choices=BACKENDS,
                        help="CasADi Functions of our solver: auto (compiled if `pioformer planner-compile` built "
                             "them, else interpreted), interpreted, or compiled (compiles if missing: minutes). "
                             "With compiled Functions the interpreted ones are timed too, on the same problems")


def main(args: argparse.Namespace) -> int:
    if args.instances < 2:
        raise ValueError(f"--instances={args.instances} must be at least 2 (one straight, one curved)")
    if args.json:
        _check_output_directory(args.json)
    if args.repeats < 1:
        raise ValueError(f"--repeats={args.repeats} must be at least 1")
    result = run_benchmark(args.instances, args.seed, reference=not args.no_reference, backend=args.backend,
                           repeats=args.repeats, mixes=MIXES if args.mix == "both" else (args.mix,))
    text = json.dumps(result, indent=2)
    if args.json:
        write_json_atomic(args.json, text)
    print(text)
    return 0


def _check_output_directory(path: str) -> None:
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"--json {path}: directory {directory} does not exist; create it first")


def write_json_atomic(path: str, text: str) -> None:
    """Write text and a newline to path atomically (atomic_io), into an existing folder."""
    _check_output_directory(path)
    write_text_atomic(path, text + "\n")


def run_benchmark(instances: int, seed: int, reference: bool = True, backend: str = BACKEND_AUTO,
                  repeats: int = DEFAULT_REPEATS, mixes: tuple[str, ...] = ("random",)) -> dict:
    """The benchmark's JSON: the first mix's results at the top level, every mix's under "mixes"."""
    import casadi
    import scipy

    from .config import PlannerConfig
    from .planner import Planner
    config = PlannerConfig(solver=SolverSettings(backend=backend))
    load_before = os.getloadavg()  # other processes share these cores: timings scale with load
    t0 = time.perf_counter()
    planner = Planner(config)
    planner.build_all_sizes()  # so no timed call includes a build
    build_s = time.perf_counter() - t0
    references = _SizedReferences(planner, config)
    t0 = time.perf_counter()
    references.sqp(config.max_neighbours)
    sqp_build_s = time.perf_counter() - t0
    by_mix = {}
    for mix in mixes:
        rng = np.random.default_rng(seed)
        cases = _random_cases(rng, instances) if mix == "random" else _conflict_cases(rng, instances)
        by_mix[mix] = _measure(planner, references, cases, reference, repeats)
    first = by_mix[mixes[0]]
    summary: dict = {
        "benchmark": "planner",
        "instances": instances,
        "mix": mixes[0],
        "straight": first["straight"],
        "curved": first["curved"],
        "neighbours": config.max_neighbours,
        "problem_sizes": list(config.problem_sizes),
        "modes": config.num_modes,
        "steps": config.horizon_steps,
        "seed": seed,
        "repeats": repeats,
        "backend": planner.backend,
        "library": None if planner.library is None else str(planner.library),
        "build_s": round(build_s, 3),
        "sqpmethod_build_s": round(sqp_build_s, 3),
        "setups": {
            "plan": "Planner.plan() whole call (sanitise, conflicts, starts, solves, safety check, fallbacks)",
            "ours": f"projected Levenberg-Marquardt on the condensed Gauss-Newton pieces, {planner.backend} CasADi, "
                    "from the start plan() returned, on that start's problem",
            "ours_interpreted": "the same solver with the interpreted Functions (only when ours is compiled)",
            "sqp": "CasADi sqpmethod, Gauss-Newton hess_lag, qrqp, same start",
            "reference": "scipy.optimize.least_squares trf, exact Jacobian, same start",
        },
        "results": first["results"],
        "targets": first["targets"],
        "mixes": by_mix,
        "environment": {"python": platform.python_version(), "casadi": casadi.__version__,
                        "scipy": scipy.__version__, "numpy": np.__version__, "cpus": os.cpu_count(),
                        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
                        "load_average_1min_before_after": [round(load_before[0], 2), round(os.getloadavg()[0], 2)]},
    }
    if "ours_interpreted_warm" in first["results"]:
        summary["interpreted_over_compiled_warm_median"] = round(
            first["results"]["ours_interpreted_warm"]["time_ms"]["median"]
            / first["results"]["ours_warm"]["time_ms"]["median"], 3)
    return summary


class _SizedReferences:
    """Per problem size (the planner solves each step on the smallest that holds its neighbours):
    sqpmethod on the symbolic Functions, and with compiled ones the interpreted solver beside
    (what compiling buys), each built on first use."""

    def __init__(self, planner, config) -> None:
        self.planner, self.config = planner, config
        self._sqp: dict = {}
        self._interpreted: dict = {}

    def _symbolic(self, slots: int):
        from .residuals import build_problem

        problem, _ = self.planner.sized_problem(slots)
        return problem if self.planner.backend != BACKEND_COMPILED else build_problem(self.config, slots)

    def sqp(self, slots: int):
        from .solver import SqpReference

        if slots not in self._sqp:
            self._sqp[slots] = SqpReference(self._symbolic(slots), self.planner.lower, self.planner.upper)
        return self._sqp[slots]

    def interpreted(self, slots: int):
        """The interpreted solver of this size, or None when the planner's is interpreted already."""
        from .solver import ProjectedLevenbergMarquardt

        if self.planner.backend != BACKEND_COMPILED:
            return None
        if slots not in self._interpreted:
            self._interpreted[slots] = ProjectedLevenbergMarquardt(
                self._symbolic(slots), self.planner.lower, self.planner.upper, self.config.solver)
        return self._interpreted[slots]


def _random_cases(rng: np.random.Generator, instances: int) -> list:
    """(curved, cold input, next-cycle input from the cold plan) of the random mix."""
    from .random_inputs import next_cycle, random_input

    cases = []
    for n in range(instances):
        curved = n % 2 == 1
        inp = random_input(rng, curved=curved)
        noise = np.random.default_rng(rng.integers(1 << 32))
        cases.append((curved, inp, lambda plan, inp=inp, noise=noise: next_cycle(inp, plan, noise)))
    return cases


def _conflict_cases(rng: np.random.Generator, instances: int) -> list:
    """(curved, cold input, next-cycle input) of the conflict mix: the situations in turn, straight and arc."""
    from dataclasses import replace

    from .conflict_scenarios import scenarios

    situations = scenarios(False) + scenarios(True)
    cases = []
    for n in range(instances):
        sc = situations[n % len(situations)]
        sc = replace(sc, ego_speed=sc.ego_speed * float(rng.uniform(*CONFLICT_SPEED_SCALE)))
        cold = sc.planning_input(sc.ego_state(), 0.0)
        step = 0.1

        def next_input(plan, sc=sc, step=step):
            return sc.planning_input(plan.states[0].copy(), step, previous_control=plan.controls[0].copy())
        cases.append((sc.lane.radius is not None, cold, next_input))
    return cases


def _measure(planner, references: _SizedReferences, cases: list, reference: bool, repeats: int) -> dict:
    """One mix's results: per case a cold plan and the next cycle's warm plan, each phase's
    solvers timed from the start plan() returned (_measure_phase); statistics, cost gaps, targets."""
    from .planner import Plan

    rows: dict[str, list] = {f"{who}_{phase}": [] for who in ("plan", "ours", "ours_interpreted", "sqp", "reference")
                             for phase in ("cold", "warm")}
    curved_flags = []
    for curved, inp, next_input in cases:
        curved_flags.append(curved)

        def plan_cold() -> Plan:
            planner.reset()
            return planner.plan(inp)

        planner.reset()  # the state build_instance sees: a new episode
        cold_inst = planner.build_instance(inp)
        cold, cold_times = _timed(plan_cold, repeats, lambda p: p.solve_time_s)
        nxt = next_input(cold)

        def plan_warm() -> Plan:
            planner.set_previous_plan(cold.controls)
            return planner.plan(nxt)

        planner.set_previous_plan(cold.controls)  # the state build_instance sees: after the cold plan
        warm_inst = planner.build_instance(nxt)
        warm, warm_times = _timed(plan_warm, repeats, lambda p: p.solve_time_s)
        for phase, inst, plan, plan_times in (("cold", cold_inst, cold, cold_times), ("warm", warm_inst, warm, warm_times)):
            _measure_phase(rows, phase, inst, plan, plan_times, references, reference, repeats)
    out: dict = {"instances": len(cases), "straight": int(len(cases) - sum(curved_flags)),
                 "curved": int(sum(curved_flags)), "results": {}}
    for key, values in rows.items():
        if values:
            out["results"][key] = _stats(values)
    res = out["results"]
    if reference:
        for who in ("ours", "sqp"):
            for phase in ("cold", "warm"):
                gap = np.array([_gap(a["cost"], b["cost"])
                                for a, b in zip(rows[f"{who}_{phase}"], rows[f"reference_{phase}"])])
                res[f"{who}_{phase}"]["gap_to_reference"] = {
                    "median": float(np.median(gap)), "p95": float(np.percentile(gap, 95)),
                    "max": float(np.max(gap)), "min": float(np.min(gap)),
                    "fraction_within_1e-3": float(np.mean(gap <= SAME_OPTIMUM_GAP)),
                }
    ours_warm, sqp_warm = res["ours_warm"]["time_ms"], res["sqp_warm"]["time_ms"]
    plan_warm = res["plan_warm"]["time_ms"]
    out["targets"] = {
        "ours_warm_median_over_sqp_warm_median": round(ours_warm["median"] / sqp_warm["median"], 3),
        "ours_warm_median_le_half_sqp": ours_warm["median"] <= TARGET_SQP_RATIO * sqp_warm["median"],
        "ours_warm_median_le_10ms": ours_warm["median"] <= 1e3 * TARGET_WARM_MEDIAN_S,
        "ours_warm_p95_le_30ms": ours_warm["p95"] <= 1e3 * TARGET_WARM_P95_S,
        "plan_warm_median_le_20ms": plan_warm["median"] <= 1e3 * TARGET_PLAN_WARM_MEDIAN_S,
    }
    if reference:
        out["targets"]["ours_warm_within_1e-3_of_scipy_ge_99pct"] = (
            res["ours_warm"]["gap_to_reference"]["fraction_within_1e-3"] >= TARGET_SAME_OPTIMUM_FRACTION)
    return out


def _measure_phase(rows: dict[str, list], phase: str, inst, plan, plan_times: dict,
                   references: _SizedReferences, reference: bool, repeats: int) -> None:
    """Append one phase's ("cold" or "warm") rows: the plan() call, and from the start it returned,
    on that start's problem, our solver, the interpreted one beside compiled, sqpmethod and
    (with `reference`) scipy's least_squares."""
    from scipy.optimize import least_squares

    from .problem import residual_jacobian, residual_vector, total_cost

    start = inst.starts[plan.start]
    u0, params = start.controls.reshape(-1), start.params
    slots = inst.problem.layout.neighbours
    sqp, interpreted = references.sqp(slots), references.interpreted(slots)
    rows[f"plan_{phase}"].append({**plan_times, "solver_time_s": plan.solver_time_s,
                                  "iterations": plan.iterations, "success": plan.success,
                                  "fallback": plan.fallback, "starts_solved": len(plan.starts_solved)})
    ours, times = _timed(lambda: inst.solver.solve(u0, params, inst.lower, inst.upper), repeats, lambda r: r.solve_time_s)
    rows[f"ours_{phase}"].append({**times, "iterations": ours.iterations,
                                  "cost": ours.cost, "converged": ours.converged})
    if interpreted is not None:
        again, times = _timed(lambda: interpreted.solve(u0, params, inst.lower, inst.upper), repeats, lambda r: r.solve_time_s)
        rows[f"ours_interpreted_{phase}"].append({**times, "iterations": again.iterations,
                                                  "cost": again.cost, "converged": again.converged})
    theirs, times = _timed(lambda: sqp.solve(u0, params, inst.lower, inst.upper), repeats, lambda r: r.solve_time_s)
    inst_s = _with_params(inst, params)
    rows[f"sqp_{phase}"].append({**times, "iterations": theirs.iterations,
                                 "cost": total_cost(theirs.controls, inst_s),
                                 "converged": theirs.status == "Solve_Succeeded"})
    if reference:
        t0 = time.perf_counter()
        ref = least_squares(residual_vector, u0, jac=residual_jacobian, bounds=(inst.lower, inst.upper),
                            args=(inst_s,), method="trf", xtol=REFERENCE_TOLERANCE,
                            ftol=REFERENCE_TOLERANCE, gtol=REFERENCE_TOLERANCE,
                            max_nfev=REFERENCE_MAX_EVALUATIONS)
        elapsed = time.perf_counter() - t0
        rows[f"reference_{phase}"].append({"time_s": elapsed, "first_time_s": elapsed, "iterations": int(ref.nfev),
                                           "cost": total_cost(ref.x, inst_s),
                                           "converged": bool(ref.status > 0)})


def _with_params(inst, params: np.ndarray):
    """The instance with another parameter vector (a start's problem), for residual_vector and total_cost."""
    from dataclasses import replace

    return replace(inst, params=params)


def _timed(call, repeats: int, seconds) -> tuple:
    """(first result, {"time_s": fastest, "first_time_s": first}) over `repeats` calls; the
    calls are deterministic, so every run returns the same result."""
    results = [call() for _ in range(repeats)]
    times = [seconds(r) for r in results]
    return results[0], {"time_s": min(times), "first_time_s": times[0]}


def _gap(cost: float, ref: float) -> float:
    """Relative excess of cost over the reference's (negative: we found a lower minimum)."""
    if not (np.isfinite(cost) and np.isfinite(ref)):
        return float("inf")
    return float((cost - ref) / max(abs(ref), 1e-12))


def _stats(values: list[dict]) -> dict:
    t = 1e3 * np.array([v["time_s"] for v in values])
    first = 1e3 * np.array([v["first_time_s"] for v in values])
    out = {"time_ms": {"median": round(float(np.median(t)), 3), "p95": round(float(np.percentile(t, 95)), 3),
                       "max": round(float(np.max(t)), 3)},
           "time_ms_first": {"median": round(float(np.median(first)), 3), "p95": round(float(np.percentile(first, 95)), 3)},
           "iterations": {"median": float(np.median([v["iterations"] for v in values])),
                          "p95": float(np.percentile([v["iterations"] for v in values], 95))}}
    if "solver_time_s" in values[0]:
        st = 1e3 * np.array([v["solver_time_s"] for v in values])
        out["solver_time_ms"] = {"median": round(float(np.median(st)), 3), "p95": round(float(np.percentile(st, 95)), 3)}
        out["success_fraction"] = float(np.mean([v["success"] for v in values]))
        fallbacks: dict[str, int] = {}
        for v in values:
            if v["fallback"]:
                fallbacks[v["fallback"]] = fallbacks.get(v["fallback"], 0) + 1
        out["fallbacks"] = fallbacks
        out["starts_solved_mean"] = float(np.mean([v["starts_solved"] for v in values]))
    if "converged" in values[0]:
        out["converged_fraction"] = float(np.mean([v["converged"] for v in values]))
    return out


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
