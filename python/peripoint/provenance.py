"""Where a result came from: `case.resolved.toml` (the case with every default and derived
value filled in) and `run.log` (version, git commit, host, threads, command line, timings) in
every output folder."""

from __future__ import annotations

import contextlib
import datetime
import functools
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import tomli_w

from .case import ARRAYS, Case

RESOLVED_NAME = "case.resolved.toml"
LOG_NAME = "run.log"


def _toml_ready(value):
    """`value` as the plain Python that tomli-w writes: numpy scalars and arrays become Python
    numbers and lists, and None is left out of tables and lists (TOML has no null; an absent key
    reads back as the schema default None)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        return {str(k): _toml_ready(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_toml_ready(v) for v in value if v is not None]
    return value


def _is_table_array(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _table_array_entry(key: str, entry: dict) -> str:
    """One `[[key]]` section. tomli-w writes an array of short tables inline (`key = [{...}]`),
    which at the top level of a file comes before every section header, where a table header
    added above it (by a person editing the file) would take it in."""
    header = tomli_w.dumps({key: {}})  # "[key]\n", the key quoted as TOML needs it
    text = tomli_w.dumps({key: entry})
    # The entry's own header, when it has plain keys; its sub-tables [key.sub] belong to it.
    body = text[len(header) :] if text.startswith(header) else "\n" + text
    return "[" + header.rstrip("\n") + "]\n" + body


def dumps_toml(data: dict) -> str:
    """TOML text of a dict of str, int, float (inf and nan included), bool, lists, tables and
    lists of tables; `tomllib.loads` gives the dict back (less its None values). Laid out as the
    example case files are: plain keys first, then the tables and the `[[...]]` sections in the
    dict's order."""
    data = _toml_ready(data)
    plain = {k: v for k, v in data.items() if not (isinstance(v, dict) or _is_table_array(v))}
    sections = [tomli_w.dumps(plain)] if plain else []
    for key, value in data.items():
        if isinstance(value, dict):
            sections.append(tomli_w.dumps({key: value}))
        elif _is_table_array(value):
            sections.extend(_table_array_entry(key, entry) for entry in value)
    return "\n".join(sections)


def case_toml(case: Case) -> str:
    """The validated case as TOML: every default filled in; `validate` of it gives the same case."""
    data = {k: v for k, v in case.data.items() if not (k in ARRAYS and not v)}
    return dumps_toml(data)


def resolved_case_text(case: Case, derived: dict) -> str:
    """case.resolved.toml: the case with its defaults, then a [derived] table with what the
    setup computed from it (c, s0, horizon, dt, steps, nodes, bonds, ...)."""
    head = [
        f"# Resolved by Peripoint {version()} on {now()} from "
        f"{case.source if case.source else 'a case given from Python'}.",
        "# Every default is filled in; [derived] holds the values the setup computed (SI units).",
        "# To run this file again, remove the [derived] table.",
        "",
    ]
    derived = {k: v for k, v in derived.items() if v is not None}
    return "\n".join(head) + case_toml(case) + "\n" + dumps_toml({"derived": derived})


# --- the code's identity ------------------------------------------------------------------------
def cpu_model() -> str:
    """The processor's model name (Linux /proc/cpuinfo), for benchmark figures."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


@functools.cache
def version() -> str:
    try:
        from importlib.metadata import version as v

        return v("peripoint")
    except Exception:
        return "unknown"


@functools.cache
def git_commit() -> str | None:
    """The commit of the source tree the package is imported from, with ' (modified)' when
    tracked files differ from it; None outside a git checkout (an installed wheel)."""
    here = Path(__file__).resolve().parent

    def git(*args):
        return subprocess.run(
            ["git", "-C", str(here), *args], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + (" (modified)" if dirty else "")


def now() -> str:
    return datetime.datetime.now(datetime.UTC).astimezone().isoformat(timespec="seconds")


class RunLog:
    """run.log: one block per session (a restart appends its own), each line flushed as it is
    written so that a run killed at any point leaves what it got to."""

    def __init__(self, out: Path):
        self.path = Path(out) / LOG_NAME
        self._f = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for the run

    def line(self, text: str = ""):
        self._f.write(text + "\n")
        self._f.flush()

    def start(self, case: Case, out: Path, restart: Path | None):
        if self._f.tell():
            self.line()
        self.line(f"== peripoint run {'restarted' if restart else 'started'} {now()} ==")
        commit = git_commit()
        self.line(f"peripoint {version()}" + (f", git {commit}" if commit else ", git commit unknown"))
        self.line(f"python {platform.python_version()}, numpy {np.__version__}, {platform.platform()}")
        self.line(f"host {platform.node()}, {os.cpu_count()} CPUs, pid {os.getpid()}")
        self.line("command: " + shlex.join(sys.argv))
        self.line(f"case: {case.name} ({case.source if case.source else 'given from Python'})")
        self.line(f"output folder: {Path(out).resolve()}")
        if restart:
            self.line(f"restart from: {Path(restart).resolve()}")

    def close(self):
        with contextlib.suppress(OSError):
            self._f.close()
