"""A dataset folder's manifest (`manifest.json`, written by `pioformer generate`): its one reader.

The manifest lists the folder's shards (path, scene, seed, split, sample and level counts)
with the settings they were generated with. `sim.data.dataset` writes it; `predictor`
(training, evaluation) and `sim` (stats, shard lists) read it through `read_manifest`.
Imports nothing heavy, so `pioformer dataset-stats` stays instant.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

#: File name of the manifest inside a dataset folder.
MANIFEST = "manifest.json"


def read_manifest(folder: str | os.PathLike) -> dict[str, Any]:
    """The parsed manifest of dataset folder `folder`; FileNotFoundError naming the fix if there is none."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(
            f"no {MANIFEST} in {folder}: not a dataset folder; make one with `pioformer generate --out {folder}`"
        )
    with open(path) as f:
        return json.load(f)
