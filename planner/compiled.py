"""Optional compiled CasADi Functions: C code generation + the system C compiler, cached.

The solver calls two Functions every iteration, `gauss_newton_pieces` and `casadi_cost`.
`compile_functions` writes them as C (CasADi's CodeGenerator), compiles a shared library
with the system C compiler and stores it under the cache folder, named by a hash of the C
source and the compiler command, so a library is reused exactly when it was built from the
same problem graph (horizon, step, wheelbase, neighbour slots, modes, ego discs, safety
smoothing, the yield gap's standstill_gap and time_gap, max_jerk,
max_yaw_acceleration; the cost weights are
parameters, so every weighting shares one library) with the same compiler.
Building takes about a minute a layout; it is never done implicitly: `SolverSettings.backend`
"auto" uses a cached library when there is one and the interpreted Functions otherwise, and
`pioformer planner-compile` builds it. Measured (docs/planner.md, "Compiled backend"): a
Gauss-Newton evaluation 5.6x faster, a whole robust plan() 0.87x the time, the same plans bitwise.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca

from .config import BACKEND_AUTO, BACKEND_COMPILED, BACKEND_INTERPRETED, SolverSettings
from .residuals import ProblemFunctions

#: The Functions the solver calls per iteration, compiled together into one library.
COMPILED_FUNCTIONS = ("gauss_newton_pieces", "casadi_cost")
#: Where libraries are cached unless SolverSettings.cache_dir or this variable says otherwise.
CACHE_ENV = "PIOFORMER_SIM_CACHE"
#: Compiler flags. gcc's time and memory grow steeply with the optimisation level on one huge
#: straight-line function; -O1 took 376 s and 2.2 GB here (README "Planner").
COMPILER_FLAGS = ("-O1", "-fPIC", "-shared")


class CompiledUnavailable(RuntimeError):
    """No compiled library (not built yet, or no C compiler)."""


def default_cache_dir() -> Path:
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pioformer-sim" / "planner"


def find_compiler() -> str | None:
    for name in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if name and shutil.which(name):
            return name
    return None


@dataclass(frozen=True)
class GeneratedCode:
    source: str  #: C source of COMPILED_FUNCTIONS
    key: str  #: sha256 of source + compiler command, first 16 hex digits


def generate_code(problem: ProblemFunctions, compiler: str | None) -> GeneratedCode:
    """The C source of the per-iteration Functions (milliseconds) and its cache key."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator("pioformer_planner.c", {"with_header": False})
        for name in COMPILED_FUNCTIONS:
            gen.add(getattr(problem, name))
        gen.generate(tmp + os.sep)
        source = Path(tmp, "pioformer_planner.c").read_text()
    digest = hashlib.sha256(source.encode())
    digest.update(" ".join((compiler or "", *COMPILER_FLAGS, ca.__version__)).encode())
    return GeneratedCode(source=source, key=digest.hexdigest()[:16])


def library_path(cache_dir: Path, code: GeneratedCode) -> Path:
    return Path(cache_dir) / f"planner-{code.key}.so"


def compile_functions(problem: ProblemFunctions, cache_dir: Path | None = None) -> tuple[Path, float]:
    """Build (or find) the library of `problem`; (path, seconds spent compiling, 0 if cached).

    The library is compiled into a temporary file in the cache folder and moved into
    place atomically, so a killed build leaves no half-written library behind.
    """
    cache_dir = default_cache_dir() if cache_dir is None else Path(cache_dir)
    compiler = find_compiler()
    if compiler is None:
        raise CompiledUnavailable("no C compiler found (tried $CC, gcc, cc, clang); install gcc or use "
                                  "SolverSettings(backend='interpreted')")
    code = generate_code(problem, compiler)
    target = library_path(cache_dir, code)
    if target.is_file():
        return target, 0.0
    cache_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=cache_dir) as tmp:
        src = Path(tmp, "pioformer_planner.c")
        src.write_text(code.source)
        out = Path(tmp, target.name)
        proc = subprocess.run([compiler, *COMPILER_FLAGS, str(src), "-o", str(out), "-lm"],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise CompiledUnavailable(f"{compiler} failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
        os.replace(out, target)
    return target, time.perf_counter() - t0


def cached_library(problem: ProblemFunctions, cache_dir: Path | None = None) -> Path | None:
    """The cached library of `problem` if one was built, else None (never compiles)."""
    cache_dir = default_cache_dir() if cache_dir is None else Path(cache_dir)
    compiler = find_compiler()
    if compiler is None or not cache_dir.is_dir() or not any(cache_dir.glob("planner-*.so")):
        return None  # without generating the code (most of a second) to name the library
    target = library_path(cache_dir, generate_code(problem, compiler))
    return target if target.is_file() else None


def with_compiled_functions(problem: ProblemFunctions, library: Path) -> ProblemFunctions:
    """`problem` with COMPILED_FUNCTIONS replaced by those of the library (same signatures)."""
    loaded = {name: ca.external(name, str(library)) for name in COMPILED_FUNCTIONS}
    for name, fn in loaded.items():
        own = getattr(problem, name)
        if fn.n_in() != own.n_in() or fn.n_out() != own.n_out() or any(
                fn.size_out(i) != own.size_out(i) for i in range(own.n_out())):
            raise CompiledUnavailable(f"{library}: {name} does not match the problem; delete it and rebuild")
    return replace(problem, **loaded)


def resolve_backend(problem: ProblemFunctions, settings: SolverSettings) -> tuple[ProblemFunctions, str, Path | None]:
    """(functions to solve with, "compiled" or "interpreted", library path or None) for the settings."""
    if settings.backend == BACKEND_INTERPRETED:
        return problem, BACKEND_INTERPRETED, None
    cache = None if settings.cache_dir is None else Path(settings.cache_dir)
    if settings.backend == BACKEND_COMPILED:
        library, _ = compile_functions(problem, cache)
    else:
        assert settings.backend == BACKEND_AUTO
        library = cached_library(problem, cache)
        if library is None:
            return problem, BACKEND_INTERPRETED, None
    return with_compiled_functions(problem, library), BACKEND_COMPILED, library


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cache-dir", default=None,
                        help=f"library folder (default ${CACHE_ENV} or ~/.cache/pioformer-sim/planner)")
    parser.add_argument("--max-neighbours", type=int, default=None,
                        help="neighbour slots of the problem (default PlannerConfig's); one library per configuration")


def main(args: argparse.Namespace) -> int:
    from .config import PlannerConfig
    from .neighbour_pairs import pair_capacities
    from .residuals import build_problem

    cfg = PlannerConfig() if args.max_neighbours is None else PlannerConfig(max_neighbours=args.max_neighbours)
    cache = None if args.cache_dir is None else Path(args.cache_dir)
    # The slot layouts (a step's neighbours, each with every mode) and the pair layouts the robust
    # plan is solved on (neighbour-mode pairs, neighbour_pairs.py), each the smallest that holds the step's.
    layouts = [({"neighbours": slots}, f"{slots} neighbours x {cfg.num_modes} modes", slots, cfg.num_modes)
               for slots in cfg.problem_sizes]
    layouts += [({"pairs": pairs}, f"{pairs} neighbour-mode pairs", pairs, 1) for pairs in pair_capacities(cfg)]
    for key, label, slots, modes in layouts:
        print(f"building the problem ({label}, {cfg.horizon_steps} steps) and compiling; this takes minutes once",
              flush=True)
        library, seconds = compile_functions(build_problem(cfg, slots, modes=modes), cache)
        print(json.dumps({**key, "library": str(library), "compile_s": round(seconds, 1), "cached": seconds == 0.0}),
              flush=True)
    return 0
