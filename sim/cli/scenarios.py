"""`pioformer scenarios`: print the scenario catalogue."""
from __future__ import annotations

import argparse
import json

from scenarios import SCENARIOS, format_table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the full definitions as JSON")


def main(args: argparse.Namespace) -> int:
    if args.json:
        print(json.dumps([s.summary() for s in SCENARIOS.values()], indent=2))
    else:
        print(format_table())
    return 0
