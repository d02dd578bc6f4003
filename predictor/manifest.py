"""A dataset folder's manifest (`manifest.json`, written by `pioformer generate`): its one reader.

The manifest lists the folder's shards (path, scene, seed, split, sample and level counts)
with the settings they were generated with. `sim.data.dataset` writes it; `predictor`
(training, evaluation) and `sim` (stats, shard lists) read it through `read_manifest`, which
checks the schema below: a manifest that is not JSON, truncated, of another shape or with a
field of the wrong type is a `ManifestError` naming the file and the field, what was found and
what was expected. Imports nothing heavy, so `pioformer dataset-stats` stays instant.
"""
from __future__ import annotations

import json
import os
from pathlib import Path, PurePosixPath
from typing import Any, Mapping

from predictor.errors import ManifestError
from scenarios import InteractionLevel

#: File name of the manifest inside a dataset folder.
MANIFEST = "manifest.json"
#: The fix every manifest error names.
REGENERATE = "re-generate the dataset with `pioformer generate`"
#: Fields every "shards" entry has, and fields it may have, with their JSON types.
SHARD_FIELDS: dict[str, type] = {"path": str, "split": str}
OPTIONAL_SHARD_FIELDS: dict[str, type] = {"scene": str, "seed": int, "samples": int, "levels": dict}
#: Fields of "counts" (the totals `pioformer dataset-stats` prints) and of each "per_scene" entry.
COUNT_FIELDS: dict[str, type] = {"samples": int, "episodes": int, "per_scene": dict, "per_split": dict, "per_level": dict}
SCENE_COUNT_FIELDS: dict[str, type] = {"episodes": int, "samples": int, "splits": dict, "levels": dict}
#: The keys of every level count (per_level, a scene's or a split's or a shard's levels).
LEVELS: tuple[str, ...] = tuple(level.label for level in InteractionLevel)

_JSON_NAMES = {str: "a string", int: "an integer", dict: "an object", list: "a list"}


def _describe(value: Any) -> str:
    """What a JSON value is, for a message: its type and (if short) the value itself."""
    kind = {dict: "an object", list: "a list", str: "a string", bool: "a boolean", int: "an integer",
            float: "a number", type(None): "null"}.get(type(value), type(value).__name__)
    text = json.dumps(value) if isinstance(value, (str, int, float, bool)) or value is None else ""
    return f"{kind} {text}" if text and len(text) <= 40 else kind


def _field(path: Path, obj: Mapping[str, Any], key: str, kind: type, where: str) -> Any:
    """obj[key] if it is of JSON type `kind` (an int is never a bool); ManifestError otherwise."""
    if key not in obj:
        raise ManifestError(f"{path}: {where}{key} is missing; expected {_JSON_NAMES[kind]}; {REGENERATE}")
    value = obj[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ManifestError(f"{path}: {where}{key} is {_describe(value)}; expected {_JSON_NAMES[kind]}; {REGENERATE}")
    if kind is int and value < 0:
        raise ManifestError(f"{path}: {where}{key} is {value}; expected an integer >= 0; {REGENERATE}")
    return value


def _check_counts(path: Path, obj: Mapping[str, Any], where: str, required: tuple[str, ...]) -> None:
    """Every `required` key is in the count object `obj`, and every value is an integer >= 0."""
    for key in dict.fromkeys((*required, *obj)):
        _field(path, obj, key, int, where)


def _check_shard(path: Path, entry: Any, i: int) -> None:
    where = f"shards[{i}]"
    if not isinstance(entry, dict):
        raise ManifestError(f"{path}: {where} is {_describe(entry)}; expected an object with "
                            f"{', '.join(SHARD_FIELDS)}; {REGENERATE}")
    for key, kind in SHARD_FIELDS.items():
        _field(path, entry, key, kind, f"{where}.")
    for key, kind in OPTIONAL_SHARD_FIELDS.items():
        if key in entry:
            _field(path, entry, key, kind, f"{where}.")
    if "levels" in entry:
        _check_counts(path, entry["levels"], f"{where}.levels.", LEVELS)
    rel = PurePosixPath(entry["path"])
    if not entry["path"] or rel.is_absolute() or ".." in rel.parts or Path(entry["path"]).is_absolute():
        raise ManifestError(f"{path}: {where}.path is {entry['path']!r}; expected a path inside the dataset "
                            f"folder (e.g. 'shards/highway_0.npz'); {REGENERATE}")


def check_manifest(path: Path, manifest: Any, with_counts: bool = False) -> dict[str, Any]:
    """`manifest` (the parsed JSON of file `path`) if it follows the schema; ManifestError otherwise.

    "shards" is required; "counts" is checked where present and required with `with_counts`.
    """
    if not isinstance(manifest, dict):
        raise ManifestError(f"{path}: the manifest is {_describe(manifest)}; expected a JSON object with "
                            f"a 'shards' list; {REGENERATE}")
    shards = _field(path, manifest, "shards", list, "")
    for i, entry in enumerate(shards):
        _check_shard(path, entry, i)
    if "counts" not in manifest and not with_counts:
        return manifest
    counts = _field(path, manifest, "counts", dict, "")
    for key, kind in COUNT_FIELDS.items():
        _field(path, counts, key, kind, "counts.")
    for name, scene in counts["per_scene"].items():
        where = f"counts.per_scene.{name}"
        if not isinstance(scene, dict):
            raise ManifestError(f"{path}: {where} is {_describe(scene)}; expected an object; {REGENERATE}")
        for key, kind in SCENE_COUNT_FIELDS.items():
            _field(path, scene, key, kind, f"{where}.")
        _check_counts(path, scene["splits"], f"{where}.splits.", tuple(counts["per_split"]))
        _check_counts(path, scene["levels"], f"{where}.levels.", LEVELS)
    for name, split in counts["per_split"].items():
        if not isinstance(split, dict):
            raise ManifestError(f"{path}: counts.per_split.{name} is {_describe(split)}; expected an object; {REGENERATE}")
        _check_counts(path, split, f"counts.per_split.{name}.", ("episodes", "samples", *LEVELS))
    _check_counts(path, counts["per_level"], "counts.per_level.", LEVELS)
    return manifest


#: The manifest's record of how the dataset was produced (command, workers, episodes resumed):
#: not part of what the dataset is, so not of its fingerprint.
GENERATION_BLOCK = "generation"


def manifest_sha256(folder: str | os.PathLike) -> str:
    """The sha256 of what a dataset folder's manifest says the dataset is (shards, settings,
    seeds, counts: canonical JSON of every block but GENERATION_BLOCK): which dataset a result
    was measured on, so that results of two datasets are never compared as if of one, and the
    same for every regeneration of one dataset however its generation was split or resumed."""
    import hashlib

    manifest = read_manifest(folder)  # the one reader: a missing or malformed manifest says so and how to fix it
    content = {key: value for key, value in manifest.items() if key != GENERATION_BLOCK}
    return hashlib.sha256(json.dumps(content, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def read_manifest(folder: str | os.PathLike, with_counts: bool = False) -> dict[str, Any]:
    """The parsed, schema-checked manifest of dataset folder `folder` ("counts" required with `with_counts`).

    FileNotFoundError naming the fix if there is none; ManifestError (a ValueError) naming the
    file, the field (or the JSON line and column), what was found and what was expected otherwise.
    """
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(
            f"no {MANIFEST} in {folder}: not a dataset folder; make one with `pioformer generate --out {folder}`"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ManifestError(f"{path}: not UTF-8 text (byte {exc.start}); expected the JSON `pioformer generate` "
                            f"writes; {REGENERATE}") from None
    try:
        manifest = json.loads(text)
    except json.JSONDecodeError as exc:
        truncated = exc.pos >= len(text.rstrip())
        raise ManifestError(f"{path}: {'truncated' if truncated else 'invalid'} JSON at line {exc.lineno} column "
                            f"{exc.colno} ({exc.msg}); expected a JSON object; {REGENERATE}") from None
    return check_manifest(path, manifest, with_counts)
