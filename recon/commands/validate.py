"""``troughscan validate OBSERVATIONS MANUAL``: detected corners against clicks or truth."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from detect.observations import read_observations_csv
from recon.files import write_atomic
from recon.validate import compare, plot_png, read_reference

log = logging.getLogger("troughscan")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = sub.add_parser(
        "validate",
        help="compare observations.csv with hand clicks or a scene's truth.json",
        description=(
            "Histogram of pixel differences and the share of corners within N px, as "
            "numbers (validation.json) and a PNG plot; in validation.json also the "
            "confidence's calibration on these corners (by_confidence: the share within "
            "0.5 px per confidence bin) and their differences over their standard errors "
            "(sigma_check)."
        ),
    )
    parser.add_argument("observations", type=Path, help="observations.csv from detect")
    parser.add_argument("manual", type=Path, help="hand clicks CSV or truth.json")
    parser.add_argument("--out", type=Path, help="folder for validation.json and .png")
    parser.add_argument("--min-confidence", type=float, default=0.0)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Compare; give the exit code."""
    detected = read_observations_csv(args.observations)
    reference = read_reference(args.manual)
    result = compare(detected, reference, args.min_confidence)
    summary = result.summary()
    out = args.out or args.observations.parent
    write_atomic(out / "validation.json", json.dumps(summary, indent=1) + "\n")
    plot_png(result, out / "validation.png")
    log.info(
        "%d matched, %d missing, %d extra; median %s px; within 1/2/3 px: %s",
        summary["matched"], summary["missing"], summary["extra"], summary["median_px"],
        {k: round(v, 1) for k, v in summary["percent_within_px"].items()},
    )  # fmt: skip
    top = summary["by_confidence"]["0.9-1"]
    if top["corners"]:
        log.info(
            "of the %d corners given a confidence of 0.9 or more, %.0f %% are within 0.5 px",
            top["corners"], 100 * top["within_0.5px"],
        )  # fmt: skip
    return 0
