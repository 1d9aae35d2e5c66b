"""``katanad export CAMPAIGN.mcap --csv FILE``: a recording's poses as the section 5 CSV."""

from __future__ import annotations

import argparse
from pathlib import Path

from katanad.cli.calibrate import load_measurements
from katanad.interchange.csv import write_measurements


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("export", help="write a campaign recording's poses as CSV")
    p.add_argument("recording", type=Path, help="campaign MCAP file or campaign directory")
    p.add_argument("--csv", type=Path, required=True, help="output CSV (docs/ARCHITECTURE.md §4)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    data, split = load_measurements(args.recording)
    write_measurements(args.csv, data, split)
    print(f"{len(data)} poses written to {args.csv}")
    return 0
