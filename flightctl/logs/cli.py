"""``flightctl log {summary|plot|export} F.mcap``: review a flight log from the command line."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``log`` on the ``flightctl`` subparsers."""
    p: argparse.ArgumentParser = subparsers.add_parser("log", help="review an MCAP flight log")
    sub = p.add_subparsers(dest="log_command", required=True)
    s = sub.add_parser("summary", help="duration, tracking metrics, states, failsafes, timing, link")
    s.add_argument("file", help="F.mcap")
    s.add_argument("--truth", metavar="TRUTH.mcap",
                   help="the SITL's truth log (`flightctl sitl --ardrone --truth-log`): adds truth_metrics and "
                        "estimate_error")
    s.add_argument("--json", metavar="FILE|-")
    s.set_defaults(func=cmd_log)
    pl = sub.add_parser("plot", help="PNGs: setpoint vs actual, attitude/commands, u_F, timing, events")
    pl.add_argument("file", help="F.mcap")
    pl.add_argument("--out", required=True, metavar="DIR")
    pl.add_argument("--truth", metavar="TRUTH.mcap", help="draw the SITL's true position beside the estimate")
    pl.add_argument("--json", metavar="FILE|-")
    pl.set_defaults(func=cmd_log)
    e = sub.add_parser("export", help="one CSV per channel")
    e.add_argument("file", help="F.mcap")
    e.add_argument("--csv", "--out", dest="csv", required=True, metavar="DIR")
    e.add_argument("--topic", action="append", metavar="T", help="only this channel (repeatable), e.g. /state")
    e.add_argument("--json", metavar="FILE|-")
    e.set_defaults(func=cmd_log)
    return p


def cmd_log(args: argparse.Namespace) -> int:
    from flightctl.logs.review import LogError, export_csv, plot, read_log, read_truth, summary, summary_text
    from flightctl.report import emit

    try:
        log = read_log(args.file)
        truth = read_truth(args.truth) if getattr(args, "truth", None) else None
        if args.log_command == "summary":
            doc = summary(args.file, log=log, truth=truth)
            emit(doc, summary_text(doc), args.json)
            return 0
        warn = "".join(f"WARNING: {w}\n" for w in log.warnings)
        if args.log_command == "plot":
            files = plot(args.file, args.out, log=log, truth=truth)
        else:
            files = export_csv(args.file, args.csv, topics=args.topic, log=log)
        doc = {"file": args.file, "files": [str(f) for f in files], "warnings": log.warnings}
        emit(doc, warn + "\n".join(f"wrote {f}" for f in files), args.json)
        return 0
    except LogError as exc:
        print(f"flightctl log: error: {exc}", file=sys.stderr)
        return 2


__all__ = ["add_parser", "cmd_log"]
