"""Ship a trained run's result into predictor/weights/: `python -m predictor.export --run RUN --kind pioformer|ctn`.

Writes `<stem>.pt` (weights + config only, no optimiser state) and `<stem>.json` (model
config, stage, sha256 of the .pt, validation metrics, the run's settings and the training
commands given with --command), both atomically.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from atomic_io import write_text_atomic
from predictor.checkpoint import checkpoint_temperature, read_checkpoint, save_checkpoint, sha256_of
from predictor.errors import PredictorInputError
from predictor.inference import SHIPPED, WEIGHTS_DIR
from predictor.pioformer import Pioformer
from predictor.config import ModelConfig
from predictor.checkpoint import load_weights


def export(run: Path, kind: str, commands: list[str], weights_dir: Path = WEIGHTS_DIR) -> Path:
    final = json.loads((run / "final.json").read_text())
    source = run / final["checkpoint"]
    data = read_checkpoint(source)
    cfg = ModelConfig.from_dict(data["model_config"])
    if cfg.variant != SHIPPED[kind][1]:
        raise PredictorInputError(f"{source} is variant {cfg.variant!r}; --kind {kind} needs {SHIPPED[kind][1]!r}")
    model = Pioformer(cfg)
    load_weights(model, data["state_dict"], source)
    pt, meta_path = weights_dir / f"{SHIPPED[kind][0]}.pt", weights_dir / f"{SHIPPED[kind][0]}.json"
    save_checkpoint(pt, model, int(data["stage"]), metrics=data.get("metrics", {}),
                    temperature=checkpoint_temperature(source, data))
    history = {}
    for stage_dir in sorted(run.glob("stage*")):
        done = stage_dir / "done.json"
        if done.exists():
            history[stage_dir.name] = json.loads(done.read_text())
    meta = {
        "kind": kind, "file": pt.name, "sha256": sha256_of(pt), "model_config": cfg.to_dict(), "stage": int(data["stage"]),
        "val_metrics": data.get("metrics", {}), "run": json.loads((run / "run.json").read_text()),
        "stages": history, "commands": commands,
    }
    write_text_atomic(meta_path, json.dumps(meta, indent=2) + "\n")
    return pt


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m predictor.export", description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, type=Path)
    parser.add_argument("--kind", required=True, choices=sorted(SHIPPED))
    parser.add_argument("--command", action="append", default=[], help="training command(s) to record")
    args = parser.parse_args()
    pt = export(args.run, args.kind, args.command)
    print(f"wrote {pt} ({pt.stat().st_size / 1e6:.1f} MB) and {pt.with_suffix('.json').name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
