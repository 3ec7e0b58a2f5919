"""Command line: `peripoint run CASE.toml [--out DIR] [--set key=value ...]`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .case import load_case, parse_value
from .errors import CaseError, PeripointError


def _parse_sets(items):
    overrides = {}
    for item in items or []:
        if "=" not in item:
            raise CaseError(f"--set {item}: expected key=value, e.g. --set time.dt=2e-8")
        k, v = item.split("=", 1)
        overrides[k.strip()] = parse_value(v.strip())
    return overrides


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="peripoint", description="Peridynamic dynamic-fracture solver")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a case file")
    r.add_argument("case", type=Path, help="TOML case file")
    r.add_argument("--out", type=Path, default=None, help="output folder (default: out/<case name>)")
    r.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a case key, e.g. time.dt=2e-8"
    )
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")
    args = p.parse_args(argv)

    from .runner import one_line, run

    try:
        case = load_case(args.case, **_parse_sets(args.set))
        out = args.out or Path("out") / case.name
        summary = run(case, out, progress=False if args.no_progress or args.quiet else None, quiet=args.quiet)
    except PeripointError as e:
        print(f"peripoint: error: {e}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(one_line(summary, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
