"""Where a result came from: `case.resolved.toml` (the case with every default and derived
value filled in) and `run.log` (version, git commit, host, threads, command line, timings) in
every output folder, and the TOML writer they need (the standard library only reads TOML)."""

from __future__ import annotations

import contextlib
import datetime
import functools
import json
import math
import os
import platform
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

from .case import ARRAYS, Case

RESOLVED_NAME = "case.resolved.toml"
LOG_NAME = "run.log"
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


# --- a small TOML writer for the value types of a case: str, int, float, bool, lists, tables ---
def _key(k) -> str:
    k = str(k)
    return k if _BARE_KEY.fullmatch(k) else _string(k)


def _string(s: str) -> str:
    # A JSON string is a TOML basic string, but for DEL, which TOML wants escaped.
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(v) -> str:
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v)  # shortest exact repr: reads back to the same float; 'inf' is TOML too
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(f"no TOML form for {type(v).__name__}: {v!r}")


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _table(lines: list[str], path: list[str], d: dict):
    """Keys of `d` first, then its sub-tables and arrays of tables; None values are left out
    (TOML has no null; an absent key reads back as the schema default None)."""
    subs = []
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict) or _is_table_array(v):
            subs.append((k, v))
        else:
            lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in subs:
        name = ".".join(_key(p) for p in [*path, k])
        if isinstance(v, dict):
            lines.extend(["", f"[{name}]"])
            _table(lines, [*path, k], v)
        else:
            for item in v:
                lines.extend(["", f"[[{name}]]"])
                _table(lines, [*path, k], item)


def dumps_toml(data: dict) -> str:
    """TOML text of a dict of str, int, float (inf and nan included), bool, lists, tables and
    lists of tables; `tomllib.loads` gives the dict back (less its None values)."""
    lines: list[str] = []
    _table(lines, [], data)
    return "\n".join(lines).lstrip("\n") + "\n"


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
    return datetime.datetime.now(datetime.timezone.utc).astimezone().isoformat(timespec="seconds")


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
