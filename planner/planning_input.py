"""One step's planning input and its checks: `PlanningInput` as given, validated and sanitised.

A malformed input (wrong shape, not numeric, non-finite ego state) is a `PlannerInputError`
naming the field; a neighbour mode that is not finite is dropped, a neighbour without a valid
mode or with an invalid size is masked, and each such repair is noted on the plan.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import PlannerConfig
from .dynamics import CONTROL_DIM, STATE_DIM
from .errors import PlannerInputError
from .initial_plan import constant_velocity


@dataclass
class PlanningInput:
    """One step's planning problem, world frame (highway-env's), SI units."""

    ego_state: np.ndarray  #: [4] x, y, heading psi, speed v (centre reference point)
    ego_size: tuple[float, float]  #: length, width [m]
    reference_line: np.ndarray  #: [P, 2] the route's lane centre line, covering the horizon ahead
    speed_limit: float | np.ndarray  #: scalar or [P] per reference point [m/s]
    neighbour_traj: np.ndarray  #: [M, K, T, 2] predicted centres, T steps of dt starting dt ahead
    neighbour_probs: np.ndarray  #: [M, K]
    neighbour_size: np.ndarray  #: [M, 2] length, width
    initial_traj: np.ndarray | None = None  #: [T, 2] ego top-mode prediction; None -> constant velocity
    previous_control: np.ndarray | None = None  #: [2] control applied last step; None -> the warm start's
    neighbour_heading: np.ndarray | None = None  #: [M] current headings, used where a prediction stands still


@dataclass
class SanitisedNeighbours:
    """Sanitised neighbours, before slot selection."""

    traj: np.ndarray  #: [M, K, T, 2] finite (invalid modes zeroed)
    probs: np.ndarray  #: [M, K] renormalised over valid modes, 0 on invalid
    size: np.ndarray  #: [M, 2]
    heading: np.ndarray | None  #: [M]
    valid: np.ndarray  #: [M] bool: at least one valid mode


def float_array(value, name: str, expected: str) -> np.ndarray:
    """value as a float64 array, or a PlannerInputError naming PlanningInput.<name>."""
    if isinstance(value, (str, bytes)):
        raise PlannerInputError(f"PlanningInput.{name} is a {type(value).__name__}; expected numbers {expected}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(
            f"PlanningInput.{name} is not numeric ({type(exc).__name__}: {str(exc).splitlines()[0]}); "
            f"expected numbers {expected}") from None


def ego_state_of(state) -> np.ndarray:
    """[4] the ego state (x, y, heading, speed), checked finite."""
    state = float_array(state, "ego_state", "[4] (x, y, heading, speed)")
    if state.shape != (STATE_DIM,) or not np.all(np.isfinite(state)):
        raise PlannerInputError(
            f"PlanningInput.ego_state={state!r} must be 4 finite numbers (x, y, heading, speed)")
    return state


def ego_size_of(size) -> tuple[float, float]:
    """(length, width) [m] of the ego, checked positive."""
    try:
        length, width = (float(v) for v in size)
    except (TypeError, ValueError):
        raise PlannerInputError(f"PlanningInput.ego_size={size!r} must be (length, width) in metres") from None
    if not (np.isfinite(length) and np.isfinite(width) and length > 0 and width > 0):
        raise PlannerInputError(f"PlanningInput.ego_size={size!r} must be positive (length, width) in metres")
    return length, width


def initial_trajectory(inp: PlanningInput, state0: np.ndarray, config: PlannerConfig, notes: list[str]
                       ) -> np.ndarray:
    """[T, 2] the ego's top-mode prediction cut to the horizon, or constant velocity where there is
    none or it is not finite (noted in `notes`)."""
    T = config.horizon_steps
    initial_traj = None if inp.initial_traj is None else float_array(inp.initial_traj, "initial_traj", "[T, 2]")
    if initial_traj is not None:
        if initial_traj.ndim != 2 or initial_traj.shape[1] != 2 or initial_traj.shape[0] < T:
            raise PlannerInputError(
                f"PlanningInput.initial_traj has shape {initial_traj.shape}; expected [T>={T}, 2] "
                "ego positions (or None for constant velocity)")
        initial_traj = initial_traj[:T]
        if not np.all(np.isfinite(initial_traj)):
            notes.append("initial_traj not finite: constant velocity used")
            initial_traj = None
    if initial_traj is None:
        initial_traj = constant_velocity(state0, T, config.step_s)
    return initial_traj


def given_previous_control(inp: PlanningInput, config: PlannerConfig) -> np.ndarray | None:
    """[2] PlanningInput.previous_control clipped to the normal bounds, or None where none is given."""
    if inp.previous_control is None:
        return None
    prev = float_array(inp.previous_control, "previous_control", "[2] (acceleration, steering)")
    if prev.shape != (CONTROL_DIM,) or not np.all(np.isfinite(prev)):
        raise PlannerInputError(
            f"PlanningInput.previous_control={inp.previous_control!r} must be 2 finite numbers "
            "(acceleration, steering) or None")
    return np.clip(prev, config.control_lower, config.control_upper)


def _checked_neighbour_arrays(inp: PlanningInput, config: PlannerConfig
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """(traj [M, K', T', 2], probs [M, K'], size [M, 2], heading [M] or None) as given, shapes checked."""
    T, K = config.horizon_steps, config.num_modes
    traj = float_array(inp.neighbour_traj, "neighbour_traj", "[M, K, T, 2]")
    probs = float_array(inp.neighbour_probs, "neighbour_probs", "[M, K]")
    size = float_array(inp.neighbour_size, "neighbour_size", "[M, 2]")
    if traj.size == 0 and traj.ndim != 4:
        traj = np.zeros((0, K, T, 2))
        probs = np.zeros((0, K))
        size = np.zeros((0, 2))
    if traj.ndim != 4 or traj.shape[3] != 2 or traj.shape[2] < T:
        raise PlannerInputError(
            f"PlanningInput.neighbour_traj has shape {traj.shape}; expected [M, K, T>={T}, 2] "
            "(use np.zeros((0, K, T, 2)) for no neighbours)")
    M, k_in = traj.shape[:2]
    if probs.shape != (M, k_in):
        raise PlannerInputError(f"PlanningInput.neighbour_probs has shape {probs.shape}; expected [M, K]=({M}, {k_in})")
    if size.shape != (M, 2):
        raise PlannerInputError(f"PlanningInput.neighbour_size has shape {size.shape}; expected [M, 2]=({M}, 2)")
    heading = None
    if inp.neighbour_heading is not None:
        heading = float_array(inp.neighbour_heading, "neighbour_heading", "[M]")
        if heading.shape != (M,):
            raise PlannerInputError(f"PlanningInput.neighbour_heading has shape {heading.shape}; expected [M]=({M},)")
    return traj, probs, size, heading


def sanitise_neighbours(inp: PlanningInput, config: PlannerConfig) -> tuple[SanitisedNeighbours, list[str]]:
    """The neighbours with non-finite modes dropped, probabilities renormalised, K modes kept, and
    the notes saying what was repaired."""
    T, K = config.horizon_steps, config.num_modes
    traj, probs, size, heading = _checked_neighbour_arrays(inp, config)
    M, k_in = traj.shape[:2]
    notes: list[str] = []
    traj = traj[:, :, :T]
    mode_ok = np.all(np.isfinite(traj), axis=(2, 3)) & np.isfinite(probs) & (probs >= 0)
    dropped = int(np.sum(~mode_ok))
    if dropped:
        notes.append(f"dropped {dropped} non-finite neighbour modes")
    size_ok = np.all(np.isfinite(size), axis=1) & np.all(size > 0, axis=1)
    if np.any(~size_ok):
        notes.append(f"masked {int(np.sum(~size_ok))} neighbours with invalid size")
    p = np.where(mode_ok, probs, 0.0)
    total = p.sum(axis=1)
    # Valid modes but all-zero probabilities: spread uniformly over the valid modes.
    uniform = (total <= 0) & mode_ok.any(axis=1)
    p[uniform] = mode_ok[uniform].astype(float)
    total = p.sum(axis=1)
    valid = (total > 0) & size_ok
    p = np.where(valid[:, None], p / np.where(total > 0, total, 1.0)[:, None], 0.0)
    masked = int(np.sum(~valid & size_ok))
    if masked:
        notes.append(f"masked {masked} neighbours with no valid mode")
    traj = np.where(mode_ok[:, :, None, None], traj, 0.0)
    if k_in > K:  # keep the K most probable modes
        order = np.argsort(-p, axis=1)[:, :K]
        traj = np.take_along_axis(traj, order[:, :, None, None], axis=1)
        p = np.take_along_axis(p, order, axis=1)
        s = p.sum(axis=1, keepdims=True)
        p = np.where(s > 0, p / np.where(s > 0, s, 1.0), 0.0)
        notes.append(f"kept the {K} most probable of {k_in} modes")
    elif k_in < K:
        traj = np.concatenate([traj, np.zeros((M, K - k_in, T, 2))], axis=1)
        p = np.concatenate([p, np.zeros((M, K - k_in))], axis=1)
    size = np.where(size_ok[:, None], size, 0.0)
    if heading is not None:
        heading = np.where(np.isfinite(heading), heading, np.nan)
    return SanitisedNeighbours(traj=traj, probs=p, size=size, heading=heading, valid=valid), notes


def check_probabilities(inp: PlanningInput, tolerance: float) -> None:
    """PlannerInputError unless every neighbour's mode probabilities (PlanningInput.neighbour_probs
    [M, K]) are finite, >= 0 and sum to 1 within `tolerance`: the contingency mode weighs its
    branches by them."""
    probs = float_array(inp.neighbour_probs, "neighbour_probs", "[M, K]")
    if probs.size == 0:
        return
    if probs.ndim != 2:
        raise PlannerInputError(f"PlanningInput.neighbour_probs has shape {probs.shape}; expected [M, K]")
    bad = ~np.all(np.isfinite(probs) & (probs >= 0), axis=1)
    if np.any(bad):
        raise PlannerInputError(
            f"PlanningInput.neighbour_probs of neighbour {int(np.flatnonzero(bad)[0])} is not finite and >= 0 "
            f"({probs[bad][0]!r}); the contingency mode weighs its branches by them: give finite probabilities")
    total = probs.sum(axis=1)
    off = np.abs(total - 1.0) > tolerance
    if np.any(off):
        m = int(np.flatnonzero(off)[0])
        raise PlannerInputError(
            f"PlanningInput.neighbour_probs of neighbour {m} sum to {total[m]:.6g}; expected 1 within {tolerance:g} "
            "(the contingency mode weighs its branches by them: normalise each neighbour's modes)")
