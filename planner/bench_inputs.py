"""Recorded plan() inputs: the planning inputs of closed-loop episodes, in call order, in one .npz file.

A recording is what a planner-based policy passed to `Planner.plan` during its episodes: every
call's `PlanningInput` and warm-start key, with the episode it belongs to (a new episode is a
`Planner.reset()`), so that a replay (planner/bench_replay.py) calls plan() in the same order on
the same inputs, warm-started from its own previous plans as in the closed loop. The recording
also keeps the recording policy's name and planner configuration (PlannerConfig as JSON).

File format: a NumPy .npz written with `allow_pickle=False` and read back the same way (no
pickle, readable by planner code alone): `episode` [N] int, `key` [N] str, `scene` [N] str,
`meta` a 0-d str (JSON: format version, policy, planner configuration), and per call i and
PlanningInput field f an array `i/f` (`ego_size` [2]; `speed_limit` 0-d or [P]; an optional
field that was None is absent).
"""
from __future__ import annotations

import io
import json
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

import numpy as np

from atomic_io import write_bytes_atomic

from .config import PlannerConfig
from .errors import PlannerInputError
from .planning_input import PlanningInput

#: The format version written in `meta`; a file of another version is refused with this named.
FORMAT_VERSION = 1
#: PlanningInput fields that may be None (absent from the file then).
OPTIONAL_FIELDS = ("initial_traj", "previous_control", "neighbour_heading")
INPUT_FIELDS = tuple(f.name for f in fields(PlanningInput))


@dataclass(frozen=True)
class RecordedCall:
    """One recorded plan() call."""

    episode: int  #: index of its episode in the recording (0, 1, ...)
    key: str  #: the warm-start key it was planned under
    scene: str  #: the scene (scenario name) it was recorded on
    inp: PlanningInput


@dataclass
class InputRecording:
    """The plan() calls of some episodes, in order; `add` while recording, `save` / `load` a file."""

    policy: str = ""  #: the recording policy's name
    config: dict[str, Any] = field(default_factory=dict)  #: its PlannerConfig as a dict (dataclasses.asdict)
    calls: list[RecordedCall] = field(default_factory=list)
    _episode: int = -1
    _scene: str = ""

    def start_episode(self, scene: str = "") -> None:
        """Calls added from now on belong to a new episode (the planner is reset before it)."""
        self._episode += 1
        self._scene = scene

    def add(self, inp: PlanningInput, key: str) -> None:
        """Record one plan(inp, warm_start_key=key) call of the current episode (a copy of its arrays)."""
        if self._episode < 0:
            self.start_episode()
        copied = PlanningInput(**{name: _copied(getattr(inp, name)) for name in INPUT_FIELDS})
        self.calls.append(RecordedCall(self._episode, str(key), self._scene, copied))

    @property
    def episodes(self) -> int:
        return len({c.episode for c in self.calls})

    def planner_config(self) -> PlannerConfig:
        """The recording policy's PlannerConfig (the defaults where none was recorded)."""
        return config_from_dict(self.config)

    def save(self, path: str) -> None:
        """Write the recording to `path` (.npz, atomically, no pickle)."""
        arrays: dict[str, np.ndarray] = {
            "meta": np.array(json.dumps({"format": FORMAT_VERSION, "policy": self.policy, "config": self.config})),
            "episode": np.array([c.episode for c in self.calls], dtype=np.int64),
            "key": np.array([c.key for c in self.calls], dtype=str),
            "scene": np.array([c.scene for c in self.calls], dtype=str),
        }
        for i, call in enumerate(self.calls):
            for name in INPUT_FIELDS:
                value = getattr(call.inp, name)
                if value is not None:
                    arrays[f"{i}/{name}"] = np.asarray(value, dtype=np.float64)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        write_bytes_atomic(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str) -> "InputRecording":
        """The recording in `path` (written by `save`)."""
        with np.load(path, allow_pickle=False) as data:
            if "meta" not in data.files:
                raise PlannerInputError(f"{path} is not a recording of plan() inputs (no 'meta' entry); "
                                        "record one with `pioformer bench planner-recorded --record-from SCENES`")
            meta = json.loads(str(data["meta"]))
            if meta.get("format") != FORMAT_VERSION:
                raise PlannerInputError(f"{path}: recording format {meta.get('format')!r}; this code reads format "
                                        f"{FORMAT_VERSION}: record it again")
            episodes, keys, scenes = data["episode"], data["key"], data["scene"]
            calls = [RecordedCall(int(episodes[i]), str(keys[i]), str(scenes[i]), _input_of(data, i))
                     for i in range(len(episodes))]
        recording = cls(policy=meta.get("policy", ""), config=meta.get("config", {}), calls=calls)
        recording._episode = max((c.episode for c in calls), default=-1)
        return recording


def _copied(value):
    return np.array(value, dtype=np.float64) if isinstance(value, np.ndarray) else value


def _input_of(data, i: int) -> PlanningInput:
    values = {}
    for name in INPUT_FIELDS:
        entry = f"{i}/{name}"
        if entry not in data.files:
            if name not in OPTIONAL_FIELDS:
                raise PlannerInputError(f"recorded call {i} has no {name!r}: the file is incomplete; record it again")
            values[name] = None
            continue
        value = data[entry]
        if name == "ego_size":
            value = (float(value[0]), float(value[1]))
        elif name == "speed_limit" and value.ndim == 0:
            value = float(value)
        values[name] = value
    return PlanningInput(**values)


def config_from_dict(values: dict[str, Any], base: Any = None) -> Any:
    """The PlannerConfig (or nested settings dataclass `base`) with the fields of `values` (as
    dataclasses.asdict gives them, lists for tuples) set; fields it does not name keep their defaults."""
    base = PlannerConfig() if base is None else base
    names = {f.name for f in fields(base)}
    updates = {}
    for key, value in values.items():
        if key not in names:
            raise PlannerInputError(f"recorded planner configuration field {key!r} is not a field of "
                                    f"{type(base).__name__}: the recording is of another planner version")
        current = getattr(base, key)
        if is_dataclass(current):
            updates[key] = config_from_dict(value, current)
        elif isinstance(current, tuple):
            updates[key] = tuple(value)
        else:
            updates[key] = value
    return replace(base, **updates)
