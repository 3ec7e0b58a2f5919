"""Command line: `peripoint run CASE.toml [--out DIR] [--set key=value ...] [--restart CHECKPOINT]
[--overwrite]`, `peripoint report OUT_DIR [--compare OTHER_OUT ...]` and `peripoint case-reference`
(the case-file reference, Markdown, on stdout).

Exit status: 0 done, 2 a bad case file, checkpoint or output folder, 74 an output that could
not be written (full disk, no permission), 130 / 143 stopped by SIGINT / SIGTERM (a checkpoint
to resume from is written)."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path
from typing import NoReturn

from . import parallel
from .case import _shown, case_reference, load_case, parse_value
from .errors import CaseError, PeripointError


def _parse_sets(items):
    overrides = {}
    for item in items or []:
        k, eq, v = item.partition("=")
        if not eq or not k.strip():
            raise CaseError(f"--set {_shown(item)}: expected key=value, e.g. --set time.dt=2e-8")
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
    r.add_argument(
        "--restart",
        type=Path,
        default=None,
        metavar="CHECKPOINT",
        help="continue from a checkpoint of this case (default output folder: the checkpoint's)",
    )
    r.add_argument(
        "--overwrite", action="store_true", help="replace the results of a previous run in the output folder"
    )
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")
    _report_parser(sub)
    sub.add_parser(
        "case-reference",
        help="print the case-file reference (Markdown) written from the schema",
        description="Print every section and key of a case file (type, default, unit, allowed values, "
        "help) as Markdown; docs/case-reference.md is this output.",
    )
    args = p.parse_args(argv)
    if args.command == "report":
        return _report(args)
    if args.command == "case-reference":
        sys.stdout.write(case_reference())
        return 0
    return _run(args)


def _run(args) -> int:
    from .checkpoint import RunInterrupted
    from .output import OutputError
    from .runner import one_line, run

    out = args.out
    try:
        case = load_case(args.case, **_parse_sets(args.set))
        if out is None:
            out = args.restart.parent if args.restart else Path("out") / case.name
        summary = run(
            case,
            out,
            progress=False if args.no_progress or args.quiet else None,
            quiet=args.quiet,
            restart=args.restart,
            overwrite=args.overwrite,
        )
    except RunInterrupted as e:
        if parallel.launched_rank() == 0:  # every rank stopped at the same step: one says so
            print(f"peripoint: {e.args[0].split('; resume with')[0]}", file=sys.stderr)
            print(f"resume with: {_resume_command(args, e)}", file=sys.stderr)
        return e.exit_status
    except OutputError as e:
        print(f"peripoint: error: {e}", file=sys.stderr)
        return 74
    except PeripointError as e:
        print(f"peripoint: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("peripoint: interrupted", file=sys.stderr)
        return 130
    if not args.quiet and parallel.launched_rank() == 0:
        print(one_line(summary, out))
    return 0


def _resume_command(args, e) -> str:
    """The command line that continues an interrupted run: the same case and overrides, the
    checkpoint, and --out where the checkpoint's folder is not the output folder (over as
    many MPI ranks as the run had; any number resumes it)."""
    ranks = parallel.launched_ranks()
    cmd = [*(["mpiexec", "-n", str(ranks)] if ranks > 1 else []), "peripoint", "run", str(args.case)]
    for item in args.set or []:
        cmd += ["--set", item]
    cmd += ["--restart", str(e.checkpoint)]
    if e.out.resolve() != e.checkpoint.resolve().parent:
        cmd += ["--out", str(e.out)]
    return shlex.join(cmd)


def _time_us(text: str) -> float | None:
    if text.strip().lower() in ("last", "end"):
        return None
    try:
        return float(text) * 1e-6
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a time in µs or 'last'") from None


def _report_parser(sub):
    r = sub.add_parser(
        "report",
        help="pictures of a finished run: damage maps, tip position and speed, energy, animation",
        description="Write OUT_DIR/report/: damage maps, crack-tip position and speed, energy, PD "
        "share (coupled runs), an animation, report.md and report.html; with --compare, the curves "
        "of several runs overlaid and a table (PD %, loop time, speed-up over OUT_DIR, branching).",
    )
    r.add_argument("out", type=Path, metavar="OUT_DIR", help="output folder of a run (peripoint run --out)")
    r.add_argument(
        "--compare",
        nargs="+",
        type=Path,
        default=[],
        metavar="OTHER_OUT",
        help="runs to compare with OUT_DIR",
    )
    r.add_argument(
        "--labels", nargs="+", default=None, metavar="LABEL", help="names of OUT_DIR and the --compare runs"
    )
    r.add_argument(
        "--times",
        nargs="+",
        type=_time_us,
        default=None,
        metavar="T",
        help="damage snapshot times in µs, 'last' for the last frame (default: 0 32.2 last)",
    )
    r.add_argument(
        "--case",
        type=Path,
        default=None,
        help="case file whose [material] gives the wave speeds of runs whose summary.json does not carry them",
    )
    r.add_argument(
        "--animation",
        choices=("auto", "gif", "mp4", "none"),
        default="auto",
        help="damage animation: MP4 when ffmpeg is present, else GIF (default auto)",
    )
    r.add_argument("--window", type=float, default=3.0, help="tip-speed smoothing window in µs (default 3)")
    r.add_argument(
        "--out-dir", type=Path, default=None, metavar="DIR", help="where to write (default OUT_DIR/report)"
    )


def _report(args) -> int:
    from .report import DEFAULT_TIMES, write_report

    if args.labels is not None and len(args.labels) != 1 + len(args.compare):
        print(
            f"peripoint: error: --labels: {len(args.labels)} labels for {1 + len(args.compare)} runs "
            "(give one for OUT_DIR and one per --compare run)",
            file=sys.stderr,
        )
        return 2
    try:
        rep = write_report(
            args.out,
            args.compare,
            times=tuple(args.times) if args.times else DEFAULT_TIMES,
            case=args.case,
            labels=args.labels,
            animation=args.animation,
            window=args.window * 1e-6,
            dest=args.out_dir,
        )
    except PeripointError as e:
        print(f"peripoint: error: {e}", file=sys.stderr)
        return 2
    print(f"report: {len(rep.files)} files -> {rep.markdown}")
    return 0


def entry() -> NoReturn:
    """The `peripoint` command: `main`, then, on one process, the process ends without the
    interpreter's teardown. Every file of a run or report is written and closed when `main`
    returns; the teardown would only free the engine's arrays and finalise the imported
    modules, a tenth of a second of every command."""
    code = main()
    if parallel.launched_ranks() > 1 and (code == 0 or code >= 128):
        # Ranks that finished, or stopped for a signal (every rank after the same step), leave
        # through the interpreter's exit: mpi4py's MPI_Finalize, then the MPI library's own exit
        # handlers. A rank that skips either counts as failed for the launcher (MPICH's Hydra),
        # which kills the ranks still finishing. A rank that failed leaves at once, for the
        # launcher to stop the others.
        sys.exit(code)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
