"""The results file of a bench: ``benches/results/NAME.json``, one per bench, replaced by each
full-size run (a file holds one run, never a history of them).

Every file holds the same header, so that a figure always comes with where it was measured:

- ``bench``: the script's name; ``command``: its command line;
- ``commit``: ``git rev-parse HEAD`` of this repository, and ``dirty``: whether tracked files
  differed from it (``git status --porcelain --untracked-files=no``);
- ``cpu``: the processor's model name (``/proc/cpuinfo``), ``cpus``: the CPUs the OS shows,
  ``threads``: the engine threads the bench ran with;
- ``date``: when the run ended (ISO 8601, local time with its offset), and ``load_average``:
  the system's load averages over 1, 5 and 15 minutes then, the bench's own threads included
  (other work on the machine slows every timing: a load above the CPU count means the bench
  shared its CPUs);
- ``size``: what was run (grid, steps, repeats), and ``full_size``: whether it is the bench's
  default size;

then ``figures``, the bench's own figures. A bench writes its file to ``--results DIR``, and to
this folder by default only at its full size: a reduced run (``--small``, ``--quick``, the
tests) never replaces a committed full-size result unless asked to with ``--results``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import shlex
import subprocess
import sys
from pathlib import Path

from peripoint import provenance

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benches" / "results"


def add_arguments(p: argparse.ArgumentParser):
    """The options every bench takes for its results file."""
    p.add_argument(
        "--results",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"write NAME.json here (default: {RESULTS.relative_to(ROOT)}/ for a full-size run, nowhere for a reduced one)",
    )
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the results file here")


def git_state() -> tuple[str | None, bool | None]:
    """(commit, dirty) of this repository; (None, None) outside a git checkout."""

    def git(*args):
        return subprocess.run(
            ["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()

    try:
        return git("rev-parse", "HEAD"), bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None, None


def header(bench: str, threads: int | None, size: str, full_size: bool) -> dict:
    """Where and how the figures were measured (see the module doc). `threads` None or 0:
    every CPU, as the engine's default."""
    commit, dirty = git_state()
    cpus = os.cpu_count() or 1
    return {
        "bench": bench,
        "command": shlex.join(["python", _script_path(), *sys.argv[1:]]),
        "commit": commit,
        "dirty": dirty,
        "cpu": provenance.cpu_model(),
        "cpus": cpus,
        "threads": threads or cpus,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "size": size,
        "full_size": full_size,
    }


def _script_path() -> str:
    script = Path(sys.argv[0]).resolve()
    try:
        return str(script.relative_to(ROOT))
    except ValueError:
        return str(script)


def write(args: argparse.Namespace, head: dict, figures) -> dict:
    """Print the header, write the results file where `args` say, and return the document."""
    doc = {**head, "figures": _finite(figures)}
    text = json.dumps(doc, indent=1, allow_nan=False, default=_plain) + "\n"
    paths = []
    folder = args.results if args.results is not None else (RESULTS if head["full_size"] else None)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        paths.append(folder / f"{head['bench']}.json")
    if args.json is not None:
        paths.append(args.json)
    for path in paths:
        path.write_text(text)
    dirty = {True: " (modified)", False: "", None: ""}[head["dirty"]]
    print()
    print(f"commit   {head['commit'] or 'unknown'}{dirty}")
    print(f"machine  {head['cpu']} ({head['cpus']} cpus), {head['threads']} threads")
    print(f"command  {head['command']}")
    print(f"date     {head['date']} (load average {' '.join(map(str, head['load_average']))})")
    print(f"size     {head['size']}" + ("" if head["full_size"] else " (reduced)"))
    if paths:
        print("results  " + ", ".join(str(p) for p in paths))
    else:
        print(f"results  not written (a reduced run; --results DIR writes {head['bench']}.json there)")
    return doc


def _finite(v):
    """The figures with NaN and infinities as null (strict JSON has no such numbers)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def _plain(v):
    """numpy scalars and other values json does not know."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f if math.isfinite(f) else None
