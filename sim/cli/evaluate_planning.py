"""`pioformer evaluate-planning`: open-loop planning check on dataset samples (paper Sec. 5.4.3)."""
from __future__ import annotations

import argparse
import json

from cli_values import int_at_least
from sim.evaluation.open_loop_planning import DEFAULT_SAMPLES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder made by `pioformer generate`")
    parser.add_argument("--predictor", default="cv", help="comma list of predictors: cv, pioformer, ctn")
    parser.add_argument("--split", default="val", help="dataset split (default val)")
    parser.add_argument("--samples", type=int_at_least(1), default=DEFAULT_SAMPLES,
                        help="N samples with a full focal future, evenly spread over the split")
    parser.add_argument("--json", default=None, help="also write the JSON result here")


def main(args: argparse.Namespace) -> int:
    from atomic_io import write_text_atomic
    from sim.evaluation.open_loop_planning import evaluate_planning
    from sim.loop.run_dir import json_safe

    kinds = [k.strip() for k in args.predictor.split(",") if k.strip()]
    result = evaluate_planning(args.data, args.split, args.samples, kinds)
    text = json.dumps(json_safe(result), indent=1, allow_nan=False)
    print(text)
    if args.json:
        write_text_atomic(args.json, text + "\n")
    return 0
