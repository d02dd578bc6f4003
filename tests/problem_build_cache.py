"""Planner problems built once per test run, shared by pytest-xdist's worker processes.

Building one planner problem (planner.residuals.build_problem) takes seconds, and several test
files in different worker processes need the same ones. The first worker to need a problem builds
it and writes its CasADi Functions, serialised, to a directory of this test run; the others wait
for it (a lock per problem) and load the file, which takes a tenth of the build. Within a process
each problem is held in memory after its first use.

A loaded ProblemFunctions is the built one Function for Function (CasADi's own serialisation);
the symbols its lazily built reference Functions (`residual`, `cost`, `term_costs`, `jacobian`,
`gauss_newton`) work on are rebuilt by calling the loaded Functions on fresh symbols, the same
expressions up to common subexpressions, or, where the problem builds them on first use (numpy
safety rows), built by its own builder when a test needs them.
"""
from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import os
import pickle
from pathlib import Path

import casadi as ca

#: The field of ProblemFunctions holding its symbols, (U, P, r(U), S, r(S, U), S(U)), and the one
#: holding the reference Functions it built (rebuilt on use in the loading process).
SYMBOLS_FIELD = "_symbols"
BUILT_FIELD = "_built"
#: The extra Function saved beside the problem's own: r(S, U, P), the residuals of the states.
RESIDUAL_OF_STATES = "residual_of_states"


def problem_file_stem(key) -> str:
    """A file name for a problem key (a repr of frozen dataclasses and ints: stable across processes)."""
    return hashlib.sha256(repr(key).encode()).hexdigest()[:24]


def _pack(problem) -> dict:
    """The problem's fields, every Function serialised; its every-row symbols, where it holds them
    (CasADi evaluates every row), replaced by r(S, U, P), else left to its picklable builder."""
    packed = {}
    for field in dataclasses.fields(problem):
        value = getattr(problem, field.name)
        if field.name == BUILT_FIELD:
            continue
        if field.name == SYMBOLS_FIELD:
            if value:
                U, P, _, S, r_of_s, _ = value
                packed[RESIDUAL_OF_STATES] = ca.Function(RESIDUAL_OF_STATES, [S, U, P], [r_of_s]).serialize()
        elif isinstance(value, ca.Function):
            packed[field.name] = ("function", value.serialize())
        else:
            packed[field.name] = ("value", value)
    return packed


def _unpack(problem_type, packed: dict):
    """A problem of `problem_type` from `_pack`'s dict, its symbols rebuilt from the loaded Functions."""
    fields = {}
    for name, entry in packed.items():
        if name == RESIDUAL_OF_STATES:
            continue
        kind, value = entry
        fields[name] = ca.Function.deserialize(value) if kind == "function" else value
    if RESIDUAL_OF_STATES in packed:
        r_of_s_fn = ca.Function.deserialize(packed[RESIDUAL_OF_STATES])
        states = fields["states"]
        U = ca.SX.sym("U", states.size1_in(0))
        P = ca.SX.sym("P", states.size1_in(1))
        S = ca.SX.sym("S", r_of_s_fn.size1_in(0))
        S_of_u = states(U, P)
        fields[SYMBOLS_FIELD] = (U, P, r_of_s_fn(S_of_u, U, P), S, r_of_s_fn(S, U, P), S_of_u)
    return problem_type(**fields)


class ProblemBuildCache:
    """build(config, neighbours[, modes=...]) through an in-process dict and, when `directory` is
    given, a file per problem in it shared with the other processes of the test run;
    key_of(config, neighbours) and `modes` say which calls build the same problem."""

    def __init__(self, build, key_of, directory: Path | None):
        self._build, self._key_of, self._directory = build, key_of, directory
        self._in_process: dict = {}

    def __call__(self, config, neighbours=None, modes=None):
        key = self._key_of(config, neighbours) if modes is None else (self._key_of(config, neighbours), modes)
        if key not in self._in_process:
            self._in_process[key] = (self._build_one(config, neighbours, modes) if self._directory is None
                                     else self._shared(key, config, neighbours, modes))
        return self._in_process[key]

    def _build_one(self, config, neighbours, modes):
        return self._build(config, neighbours) if modes is None else self._build(config, neighbours, modes=modes)

    def _shared(self, key, config, neighbours, modes):
        """Load the problem's file, or build and write it, holding its lock meanwhile."""
        self._directory.mkdir(parents=True, exist_ok=True)
        stem = problem_file_stem(key)
        path = self._directory / f"{stem}.pkl"
        with open(self._directory / f"{stem}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if path.is_file():
                problem_type, packed = pickle.loads(path.read_bytes())
                return _unpack(problem_type, packed)
            problem = self._build_one(config, neighbours, modes)
            partial = path.with_suffix(".partial")
            partial.write_bytes(pickle.dumps((type(problem), _pack(problem)), protocol=pickle.HIGHEST_PROTOCOL))
            os.replace(partial, path)
            return problem
