"""One compact binary log per closed-loop episode: record it step by step, save it, load it.

The log is a compressed `.npz` (no pickle: metadata is a JSON string stored as bytes)
holding everything metrics, reports and GIFs need, so they never re-simulate.

Time convention (fixed timestamps, `t = step * step_s`, step_s = 0.1 s):
- `state[s]` is every vehicle's state after `s` env steps (s = 0 right after reset).
- Decision arrays (`ego_control`, predictions, plan, timings) at index `s` are what the
  policy computed from `state[s]` and applied to go from `s` to `s + 1`; the last
  index has no decision (NaN / -1). `policy_active[s]` is False during the warm-up
  (the ego on IDM filling the 2 s history) and for IDM-ego policies throughout.

Arrays (S steps, V vehicles ever seen in first-seen order, R prediction rows,
K modes, T predicted steps, P plan steps):
| key              | shape          | meaning |
|------------------|----------------|---------|
| `vehicle_id`     | [V] int64      | stable vehicle id (sim/scene/env.py) |
| `vehicle_size`   | [V, 2] f32     | length, width [m] |
| `state`          | [S, V, 4] f32  | x, y, heading [rad], speed [m/s]; NaN where absent |
| `present`        | [S, V] bool    | vehicle on the road at that step |
| `crashed`        | [S, V] bool    | highway-env's `crashed` flag |
| `on_road`        | [S, V] bool    | highway-env's `on_road` |
| `policy_active`  | [S] bool       | the policy (not the warm-up IDM) chose the ego's action |
| `ego_control`    | [S, 2] f32     | applied acceleration [m/s^2], front-wheel steering [rad]; NaN if none |
| `ego_realised`   | [S, 2] f32     | acceleration [m/s^2] and yaw rate [rad/s] the ego realised from s to s + 1, after every clamp of highway-env's bicycle and of our scenes (warm-up steps included); NaN at the last step (format 3; older logs load with all NaN) |
| `pred_step`      | [R] int32      | decision step of the prediction row |
| `pred_vehicle`   | [R] int32      | vehicle index (into `vehicle_id`) |
| `pred_origin`    | [R, 2] f64     | position the offsets start from |
| `pred_delta_cm`  | [R, K, T, 2] int16 | per-step increments of the predicted positions [cm] |
| `pred_probs`     | [R, K] f32     | mode probabilities |
| `plan_states`    | [S, P, 4] f32  | the ego plan's states x, y, psi, v; NaN if no plan |
| `plan_cost`      | [S] f32        | the plan's total cost; NaN if no plan |
| `plan_fallback`  | [S] int8       | -1 no plan, 0 the optimiser's solution, i > 0 `meta["fallback_names"][i]` |
| `plan_iterations`| [S] int16      | solver iterations (-1 if no plan) |
| `plan_reference` | [S] int8       | which reference line the kept plan followed (0 = route lane, -1 none) |
| `time_sim`, `time_extract`, `time_predict`, `time_plan` | [S] f32 | wall time [s] of each part of the decision at step s (sim: the env step that applied it) |
| `time_step`      | [S] f32        | wall time [s] of the whole closed-loop step s (the parts + logging) |
| `lane_points`    | [Q, 2] f32     | all lane centre lines, concatenated |
| `lane_offsets`   | [L + 1] int32  | lane i is `lane_points[lane_offsets[i]:lane_offsets[i + 1]]` |
| `lane_width`     | [L] f32        | lane widths [m] |
| `lane_speed_limit` | [L] f32      | lane speed limits [m/s]; NaN where unknown (format 2; a format-1 log loads with all NaN) |
| `route_line`     | [Q_r, 2] f32   | the ego route's centre line (progress is measured along it) |

Predicted positions are stored as centimetre increments (exact to 0.5 cm after
rounding, and they compress well); `pred_traj()` decodes them to [R, K, T, 2] metres.
"""
from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from atomic_io import write_atomic
from sim.errors import RunDirectoryError
from sim.scene.state import VehicleState

#: Format version written into every log; bump when a key changes meaning.
LOG_FORMAT_VERSION = 3
#: Older versions this code still reads, with the keys they lack (filled as documented above).
READABLE_FORMAT_VERSIONS = {1: ("lane_speed_limit", "ego_realised"), 2: ("ego_realised",), 3: ()}
#: Quantum of the stored prediction increments [m].
PRED_QUANTUM_M = 0.01
#: Largest increment an int16 holds at that quantum [m].
PRED_MAX_INCREMENT_M = np.iinfo(np.int16).max * PRED_QUANTUM_M
#: `plan_fallback` codes with a fixed meaning.
NO_PLAN, SOLVER_PLAN = -1, 0
#: Suffix of episode log files.
LOG_SUFFIX = ".npz"

_STEP_FLOAT_KEYS = ("plan_cost", "time_sim", "time_extract", "time_predict", "time_plan", "time_step")
_REQUIRED_KEYS = (
    "vehicle_id", "vehicle_size", "state", "present", "crashed", "on_road", "policy_active",
    "ego_control", "ego_realised", "pred_step", "pred_vehicle", "pred_origin", "pred_delta_cm", "pred_probs",
    "plan_states", "plan_fallback", "plan_iterations", "plan_reference",
    "lane_points", "lane_offsets", "lane_width", "lane_speed_limit", "route_line",
) + _STEP_FLOAT_KEYS


@dataclass
class EpisodeLog:
    """A loaded (or just recorded) episode: `meta` plus the arrays of the module docstring."""

    meta: dict[str, Any]
    arrays: dict[str, np.ndarray]

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    @property
    def num_steps(self) -> int:
        return int(self.arrays["state"].shape[0])

    @property
    def num_vehicles(self) -> int:
        return int(self.arrays["vehicle_id"].shape[0])

    @property
    def ego(self) -> int:
        """Index of the ego vehicle in the vehicle axis."""
        return int(self.meta["ego_index"])

    @property
    def step_s(self) -> float:
        return float(self.meta["step_s"])

    @property
    def lanes(self) -> list[np.ndarray]:
        """Lane centre lines, each [n_i, 2]."""
        pts, off = self.arrays["lane_points"], self.arrays["lane_offsets"]
        return [pts[off[i]:off[i + 1]] for i in range(len(off) - 1)]

    def pred_traj(self) -> np.ndarray:
        """Decoded predictions [R, K, T, 2] metres, world frame."""
        delta = self.arrays["pred_delta_cm"].astype(np.float64) * PRED_QUANTUM_M
        origin = self.arrays["pred_origin"][:, None, None, :]
        return origin + np.cumsum(delta, axis=2)

    def predictions_at(self, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vehicle indices [n], traj [n, K, T, 2], probs [n, K]) of the predictions made at `step`."""
        rows = np.flatnonzero(self.arrays["pred_step"] == step)
        if rows.size == 0:
            k, t = self.arrays["pred_delta_cm"].shape[1:3]
            return np.zeros(0, np.int32), np.zeros((0, k, t, 2)), np.zeros((0, k))
        delta = self.arrays["pred_delta_cm"][rows].astype(np.float64) * PRED_QUANTUM_M
        traj = self.arrays["pred_origin"][rows][:, None, None, :] + np.cumsum(delta, axis=2)
        return self.arrays["pred_vehicle"][rows], traj, self.arrays["pred_probs"][rows]

    def save(self, path: str | Path) -> Path:
        """Write the log atomically (tmp file + os.replace); returns the path."""
        path = Path(path)
        if path.suffix != LOG_SUFFIX:
            raise ValueError(f"episode log path must end in {LOG_SUFFIX}, got {path}")
        payload = dict(self.arrays)
        payload["meta_json"] = np.frombuffer(json.dumps(self.meta, sort_keys=True).encode(), dtype=np.uint8)

        def write(tmp: str) -> None:
            with open(tmp, "wb") as fh:  # a file object: savez would append ".npz" to a name
                np.savez_compressed(fh, **payload)

        return write_atomic(path, write)


def load_episode_log(path: str | Path) -> EpisodeLog:
    """Read a log written by `EpisodeLog.save`; clear errors for a missing or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"episode log {path} does not exist; `pioformer run --out DIR` writes DIR/logs/*.npz")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise RunDirectoryError(f"episode log {path} is not a readable .npz file ({exc}); delete it and re-run") from None
    if "meta_json" not in arrays:
        raise RunDirectoryError(f"{path} is not an episode log (no meta_json); was it written by sim/loop/episode_log.py?")
    try:
        meta = json.loads(arrays.pop("meta_json").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunDirectoryError(f"episode log {path}: meta_json is not valid JSON ({exc}); delete it and re-run") from None
    if not isinstance(meta, dict):
        raise RunDirectoryError(f"episode log {path}: meta_json is a JSON {type(meta).__name__}; expected an object; "
                                "delete it and re-run")
    version = meta.get("format_version")
    if version not in READABLE_FORMAT_VERSIONS:
        raise RunDirectoryError(
            f"episode log {path} has format version {version}, this code reads "
            f"{', '.join(map(str, READABLE_FORMAT_VERSIONS))}; re-run the episodes"
        )
    if "lane_speed_limit" in READABLE_FORMAT_VERSIONS[version] and "lane_width" in arrays:
        arrays["lane_speed_limit"] = np.full(arrays["lane_width"].shape, np.nan, np.float32)
    if "ego_realised" in READABLE_FORMAT_VERSIONS[version] and "state" in arrays:
        arrays["ego_realised"] = np.full((arrays["state"].shape[0], 2), np.nan, np.float32)
    missing = [k for k in _REQUIRED_KEYS if k not in arrays]
    if missing:
        raise RunDirectoryError(f"episode log {path} lacks {', '.join(missing)}; re-run the episodes")
    return EpisodeLog(meta=meta, arrays=arrays)


@dataclass
class _Decision:
    control: np.ndarray | None = None
    pred_vehicle_ids: np.ndarray | None = None  # [n] ids
    pred_traj: np.ndarray | None = None  # [n, K, T, 2]
    pred_probs: np.ndarray | None = None  # [n, K]
    plan_states: np.ndarray | None = None  # [P, 4]
    plan_cost: float = float("nan")
    plan_fallback: str | None = None  # None: no plan; "": the optimiser's own solution
    plan_iterations: int = -1
    plan_reference: int = -1
    timings: dict[str, float] = field(default_factory=dict)


class EpisodeRecorder:
    """Collects an episode step by step; `finish()` turns it into an EpisodeLog.

    Call `record_state(step, vehicles)` for every step 0..S-1 in order, and
    `record_decision(step, ...)` for the steps where the policy acted.
    """

    def __init__(
        self,
        meta: Mapping[str, Any],
        ego_id: int,
        lanes: Iterable[np.ndarray],
        lane_widths: Iterable[float],
        route_line: np.ndarray,
        plan_steps: int = 30,
        step_s: float = 0.1,
        lane_speed_limits: Iterable[float] | None = None,
    ) -> None:
        """`lane_speed_limits`: one per lane [m/s]; None = unknown (NaN in the log)."""
        self.meta = dict(meta)
        self.ego_id = int(ego_id)
        self.plan_steps = int(plan_steps)
        self.step_s = float(step_s)
        lanes = [np.asarray(lane, dtype=np.float32).reshape(-1, 2) for lane in lanes]
        self.lane_widths = np.asarray(list(lane_widths), dtype=np.float32)
        if len(self.lane_widths) != len(lanes):
            raise ValueError(f"lane_widths has {len(self.lane_widths)} entries for {len(lanes)} lanes")
        self.lane_speed_limits = (np.full(len(lanes), np.nan, np.float32) if lane_speed_limits is None
                                  else np.asarray(list(lane_speed_limits), dtype=np.float32))
        if len(self.lane_speed_limits) != len(lanes):
            raise ValueError(f"lane_speed_limits has {len(self.lane_speed_limits)} entries for {len(lanes)} lanes")
        self.lane_points = np.concatenate(lanes) if lanes else np.zeros((0, 2), np.float32)
        self.lane_offsets = np.concatenate([[0], np.cumsum([len(lane) for lane in lanes])]).astype(np.int32)
        self.route_line = np.asarray(route_line, dtype=np.float32).reshape(-1, 2)
        self._index: dict[int, int] = {}
        self._sizes: list[tuple[float, float]] = []
        self._states: list[dict[int, VehicleState]] = []
        self._active: list[bool] = []
        self._decisions: dict[int, _Decision] = {}
        self._sim_time: dict[int, float] = {}
        self._step_time: dict[int, float] = {}
        self._realised: dict[int, tuple[float, float]] = {}
        self.events: list[dict[str, Any]] = []
        self._fallback_names: list[str] = [""]

    @property
    def num_steps(self) -> int:
        return len(self._states)

    def record_state(self, step: int, vehicles: Iterable[VehicleState], policy_active: bool) -> None:
        if step != len(self._states):
            raise ValueError(f"record_state: expected step {len(self._states)}, got {step} (steps must be in order)")
        by_id: dict[int, VehicleState] = {}
        for v in vehicles:
            vid = int(v.vehicle_id)
            if vid not in self._index:
                self._index[vid] = len(self._sizes)
                self._sizes.append((float(v.length), float(v.width)))
            by_id[vid] = v
        if step == 0 and self.ego_id not in by_id:
            raise ValueError(f"record_state: the ego (id {self.ego_id}) is not among the vehicles at step 0")
        self._states.append(by_id)
        self._active.append(bool(policy_active))

    def record_sim_time(self, step: int, seconds: float) -> None:
        """Wall time of the env step that applied the decision of `step`."""
        self._sim_time[int(step)] = float(seconds)

    def record_realised_motion(self, step: int, acceleration: float, yaw_rate: float) -> None:
        """The acceleration [m/s^2] and yaw rate [rad/s] the ego realised from `step` to `step + 1`."""
        self._realised[int(step)] = (float(acceleration), float(yaw_rate))

    def record_step_time(self, step: int, seconds: float) -> None:
        """Wall time of the whole closed-loop step `step` (extraction to the next state recorded)."""
        self._step_time[int(step)] = float(seconds)

    def record_decision(
        self,
        step: int,
        control: np.ndarray | None = None,
        pred_vehicle_ids: np.ndarray | None = None,
        pred_traj: np.ndarray | None = None,
        pred_probs: np.ndarray | None = None,
        plan_states: np.ndarray | None = None,
        plan_cost: float = float("nan"),
        plan_fallback: str | None = None,
        plan_iterations: int = -1,
        plan_reference: int = -1,
        timings: Mapping[str, float] | None = None,
    ) -> None:
        """What the policy did at `step`. `plan_fallback`: None = no plan, "" = solver's plan, else the fallback's name."""
        if pred_traj is not None:
            pred_traj = np.asarray(pred_traj, dtype=np.float64)
            if pred_traj.ndim != 4 or pred_traj.shape[-1] != 2:
                raise ValueError(f"pred_traj must be [n, K, T, 2], got {pred_traj.shape}")
            if not np.isfinite(pred_traj).all():
                raise ValueError(f"pred_traj at step {step} has non-finite values; log only predicted agents")
        self._decisions[int(step)] = _Decision(
            control=None if control is None else np.asarray(control, dtype=np.float32),
            pred_vehicle_ids=None if pred_vehicle_ids is None else np.asarray(pred_vehicle_ids, dtype=np.int64),
            pred_traj=pred_traj,
            pred_probs=None if pred_probs is None else np.asarray(pred_probs, dtype=np.float32),
            plan_states=None if plan_states is None else np.asarray(plan_states, dtype=np.float32),
            plan_cost=float(plan_cost),
            plan_fallback=plan_fallback,
            plan_iterations=int(plan_iterations),
            plan_reference=int(plan_reference),
            timings=dict(timings or {}),
        )

    def add_event(self, step: int, kind: str, **info: Any) -> None:
        """A discrete event (e.g. "ego_collision", "offroad", "route_end", "solver_error")."""
        self.events.append({"step": int(step), "kind": kind, **info})

    def _fallback_code(self, name: str | None) -> int:
        if name is None:
            return NO_PLAN
        if name not in self._fallback_names:
            self._fallback_names.append(name)
        return self._fallback_names.index(name)

    def finish(self, termination: str) -> EpisodeLog:
        """The EpisodeLog of the recorded steps; `termination` says why the episode ended."""
        s, v = len(self._states), len(self._sizes)
        if s == 0:
            raise ValueError("EpisodeRecorder.finish: no steps were recorded")
        state, present, crashed, on_road = self._state_arrays()
        p = self.plan_steps
        arrays: dict[str, np.ndarray] = {
            "vehicle_id": np.array(sorted(self._index, key=self._index.get), dtype=np.int64),
            "vehicle_size": np.array(self._sizes, dtype=np.float32).reshape(v, 2),
            "state": state, "present": present, "crashed": crashed, "on_road": on_road,
            "policy_active": np.array(self._active, bool),
            "ego_control": np.full((s, 2), np.nan, np.float32),
            "ego_realised": np.full((s, 2), np.nan, np.float32),
            "plan_states": np.full((s, p, 4), np.nan, np.float32),
            "plan_fallback": np.full(s, NO_PLAN, np.int8),
            "plan_iterations": np.full(s, -1, np.int16),
            "plan_reference": np.full(s, -1, np.int8),
            "lane_points": self.lane_points, "lane_offsets": self.lane_offsets,
            "lane_width": self.lane_widths, "lane_speed_limit": self.lane_speed_limits,
            "route_line": self.route_line,
        }
        for key in _STEP_FLOAT_KEYS:
            arrays[key] = np.full(s, np.nan, np.float32)
        for key, times in (("time_sim", self._sim_time), ("time_step", self._step_time)):
            for step, sec in times.items():
                if 0 <= step < s:
                    arrays[key][step] = sec
        for step, motion in self._realised.items():
            if 0 <= step < s:
                arrays["ego_realised"][step] = motion
        self._fill_decisions(arrays, state)
        meta = dict(self.meta)
        meta.update(
            format_version=LOG_FORMAT_VERSION,
            step_s=self.step_s,
            ego_id=self.ego_id,
            ego_index=self._index[self.ego_id],
            termination=termination,
            events=list(self.events),
            fallback_names=list(self._fallback_names),
        )
        return EpisodeLog(meta=meta, arrays=arrays)

    def _state_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(state [S, V, 4] f32 NaN where absent, present, crashed, on_road [S, V] bool)."""
        s, v = len(self._states), len(self._sizes)
        state = np.full((s, v, 4), np.nan, np.float32)
        present = np.zeros((s, v), bool)
        crashed = np.zeros((s, v), bool)
        on_road = np.zeros((s, v), bool)
        for step, by_id in enumerate(self._states):
            for vid, vs in by_id.items():
                j = self._index[vid]
                state[step, j] = (vs.x, vs.y, vs.heading, vs.speed)
                present[step, j] = True
                crashed[step, j] = bool(vs.crashed)
                on_road[step, j] = bool(vs.on_road)
        return state, present, crashed, on_road

    def _fill_decisions(self, arrays: dict[str, np.ndarray], state: np.ndarray) -> None:
        """Write every decision into its step's rows of `arrays`, and the prediction rows
        (`pred_*`, R rows over all steps) after them; state [S, V, 4] gives their origins."""
        s, p = len(self._states), self.plan_steps
        pred_step, pred_vehicle, pred_origin, pred_delta, pred_probs = [], [], [], [], []
        for step, d in sorted(self._decisions.items()):
            if not 0 <= step < s:
                raise ValueError(f"decision at step {step} outside the {s} recorded steps")
            if d.control is not None:
                arrays["ego_control"][step] = d.control
            if d.plan_states is not None:
                n = min(p, len(d.plan_states))
                arrays["plan_states"][step, :n] = d.plan_states[:n]
            arrays["plan_cost"][step] = d.plan_cost
            arrays["plan_fallback"][step] = self._fallback_code(d.plan_fallback)
            arrays["plan_iterations"][step] = d.plan_iterations
            arrays["plan_reference"][step] = d.plan_reference
            for part in ("extract", "predict", "plan"):
                if part in d.timings:
                    arrays[f"time_{part}"][step] = d.timings[part]
            if d.pred_traj is not None and len(d.pred_traj):
                idx, origin, delta = self._encoded_predictions(step, d, state)
                pred_step.append(np.full(len(idx), step, np.int32))
                pred_vehicle.append(idx)
                pred_origin.append(origin)
                pred_delta.append(delta.astype(np.int16))
                pred_probs.append(d.pred_probs.astype(np.float32))
        k_t = next((x.shape[1:3] for x in pred_delta), (0, 0))
        arrays["pred_step"] = np.concatenate(pred_step) if pred_step else np.zeros(0, np.int32)
        arrays["pred_vehicle"] = np.concatenate(pred_vehicle) if pred_vehicle else np.zeros(0, np.int32)
        arrays["pred_origin"] = np.concatenate(pred_origin) if pred_origin else np.zeros((0, 2))
        arrays["pred_delta_cm"] = (
            np.concatenate(pred_delta) if pred_delta else np.zeros((0, *k_t, 2), np.int16)
        )
        arrays["pred_probs"] = np.concatenate(pred_probs) if pred_probs else np.zeros((0, k_t[0]), np.float32)

    def _encoded_predictions(self, step: int, d: _Decision, state: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vehicle index [n] int32, origin [n, 2] f64, increments [n, K, T, 2] in PRED_QUANTUM_M)
        of one decision's predictions [n, K, T, 2], checked against the recorded vehicles."""
        ids = d.pred_vehicle_ids
        if ids is None or len(ids) != len(d.pred_traj):
            raise ValueError(f"step {step}: pred_vehicle_ids must name each of the {len(d.pred_traj)} rows")
        unknown = [int(i) for i in ids if int(i) not in self._index]
        if unknown:
            raise ValueError(f"step {step}: predictions for vehicles {unknown} never recorded in a state")
        idx = np.array([self._index[int(i)] for i in ids], np.int32)
        origin = state[step, idx, :2].astype(np.float64)
        # A vehicle absent at the step (should not happen) starts from its first point.
        origin = np.where(np.isfinite(origin), origin, d.pred_traj[:, 0, 0, :])
        pts = np.concatenate(
            [np.broadcast_to(origin[:, None, None, :], d.pred_traj[:, :, :1].shape), d.pred_traj], axis=2
        )
        rounded = np.round((pts - origin[:, None, None, :]) / PRED_QUANTUM_M)
        delta = np.diff(rounded, axis=2)
        if np.abs(delta).max(initial=0) > np.iinfo(np.int16).max:
            raise ValueError(
                f"step {step}: a predicted step moves more than {PRED_MAX_INCREMENT_M:.0f} m; "
                "the prediction is broken"
            )
        return idx, origin, delta


def log_bytes(log: EpisodeLog) -> int:
    """Size of the log as saved (for benchmarks and tests)."""
    buf = io.BytesIO()
    payload = dict(log.arrays)
    payload["meta_json"] = np.frombuffer(json.dumps(log.meta).encode(), dtype=np.uint8)
    np.savez_compressed(buf, **payload)
    return buf.getbuffer().nbytes
