"""Compare two builds of Peripoint: do they write the same bits, and how fast is each one's time loop?

`build` installs one revision (a commit, a branch, or `worktree`: the working tree as it is now,
uncommitted and untracked files included) into a folder of its own: a `git worktree` of the
revision in a temporary folder, `maturin build --release` there (a cargo target folder per build
folder, reused by the next build into it), and `pip install --no-deps --target DIR/site`. A run
of a build is `python -m peripoint.cli run ...` with DIR/site first on PYTHONPATH, from a folder
where the repository's python/ is not importable (checked through `peripoint.__file__` and
`peripoint._core.__file__`), so that each build runs its own extension module and Python code.

`bits` runs every examples/*.toml (or the given cases) with both builds and compares what the runs
write: energy.csv, crack_tip.csv, pd_fraction.csv, the .pvd index, the pictures and the last VTU
frame (every frame with --all-frames) byte for byte (a differing frame is decoded to name the first
differing array and point); summary.json field by field less its timing and provenance fields
(times, loop phases, peak memory, host, version, file paths); case.resolved.toml less its
"# Resolved by ... on DATE" line, as text, and where only the text differs, as TOML values (a
change of TOML writer is no change of the run's inputs). run.log is provenance only (dates, pid,
command line, timings) and is not compared. Nothing a run writes embeds a date or a path but
those. One line per example and file: `same` or the first difference; --work DIR keeps the
outputs. Exit status: 0 all the same, 1 something differs, 2 a run failed (in both builds alike).

`time` runs one case N times per build, interleaved A, B, A, B, ..., and reports the medians of
summary.json's `loop_time_s` (a static case: `solve_time_s`) and of the whole process's wall time
(measured here around the subprocess), the ratios B/A, the CPU model, the threads the runs used
and the exact commands (--threads N sets run.threads; default: what the case says).

Usage:
    python benches/compare_builds.py build b43745b /tmp/builds/b43745b
    python benches/compare_builds.py bits /tmp/builds/b43745b /tmp/builds/worktree --set time.end=2e-5 --set output.frames=4
    python benches/compare_builds.py time /tmp/builds/b43745b /tmp/builds/worktree --case examples/ha_bobaru_2010.toml --runs 5 --json t.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

# summary.json: fields that measure the run or say where it ran, not what it computed.
TIMING_FIELDS = {
    "setup_time_s",
    "solve_time_s",
    "loop_time_s",
    "loop_phases_s",
    "setup_phases_s",
    "output_time_s",
    "checkpoint_time_s",
    "wall_time_s",
    "bond_updates_per_s",
    "peak_memory_MiB",
}
PROVENANCE_FIELDS = {"host", "cpu_count", "peripoint_version", "case_file", "checkpoint_file", "git_commit"}
# checkpoint.npz meta: the same, and when it was written.
CHECKPOINT_META_SKIP = TIMING_FIELDS | PROVENANCE_FIELDS | {"written", "time_written", "restarts"}
NOT_COMPARED = {"run.log": "provenance only: dates, pid, command line, timings"}
FIRST_FILES = ("energy.csv", "crack_tip.csv", "pd_fraction.csv", "summary.json", "case.resolved.toml")


def git(*args, cwd=REPO) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def cpu_model() -> str:
    # peripoint.provenance.cpu_model, repeated: this driver imports neither build's package.
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


# --- build ----------------------------------------------------------------------------------------
def _overlay_working_tree(dst: Path) -> list[str]:
    """Copy the working tree's tracked and untracked (not ignored) files over the worktree at
    `dst` (a checkout of HEAD) and delete there what was deleted here; returns `git status`."""
    listed = git("ls-files", "-z", "--cached", "--others", "--exclude-standard").split("\0")
    for rel in filter(None, listed):
        src, out = REPO / rel, dst / rel
        if src.is_file() or src.is_symlink():
            out.parent.mkdir(parents=True, exist_ok=True)
            if out.is_symlink() or out.exists():
                out.unlink()
            # A new mtime (no copy2): cargo decides freshness by mtimes, and this folder's
            # target may hold a build of a newer revision than the file's last edit.
            shutil.copy(src, out, follow_symlinks=False)
        elif not src.exists() and (out.exists() or out.is_symlink()):
            out.unlink()
    return [line for line in git("status", "--porcelain").splitlines() if line]


def cmd_build(args) -> int:
    dest = Path(args.dir).resolve()
    dest.mkdir(parents=True, exist_ok=True)
    rev = args.rev
    commit = git("rev-parse", "--verify", ("HEAD" if rev == "worktree" else rev) + "^{commit}")
    tmp = Path(tempfile.mkdtemp(prefix="peripoint-build-"))
    src = tmp / "src"
    changes: list[str] = []
    log_path = dest / "build.log"
    try:
        git("worktree", "add", "--detach", str(src), commit)
        if rev == "worktree":
            changes = _overlay_working_tree(src)
            # What was built, for later: the snapshot against HEAD, new files included.
            git("add", "--intent-to-add", "--all", cwd=src)
            diff = subprocess.run(
                ["git", "diff", "--binary", "HEAD"], cwd=src, capture_output=True, check=True
            )
            (dest / "source.diff").write_bytes(diff.stdout)
        else:
            (dest / "source.diff").unlink(missing_ok=True)
        wheels = dest / "wheels"
        shutil.rmtree(wheels, ignore_errors=True)
        env = dict(os.environ, CARGO_TARGET_DIR=str(dest / "target"))
        cmd = ["maturin", "build", "--release", "--interpreter", sys.executable, "--out", str(wheels)]
        print(f"building {rev} ({commit[:12]}) in {src}: {shlex.join(cmd)} (log: {log_path})", flush=True)
        t0 = time.perf_counter()
        with open(log_path, "w") as log:
            r = subprocess.run(cmd, cwd=src, env=env, stdout=log, stderr=subprocess.STDOUT)
        build_time = time.perf_counter() - t0
        if r.returncode:
            print(log_path.read_text()[-4000:], file=sys.stderr)
            print(f"maturin build failed (exit {r.returncode}); log: {log_path}", file=sys.stderr)
            return 1
        (wheel,) = sorted(wheels.glob("*.whl"))
        site = dest / "site"
        shutil.rmtree(site, ignore_errors=True)
        subprocess.run(
            [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
            check=True,
            env=dict(os.environ, PIP_ROOT_USER_ACTION="ignore", PIP_DISABLE_PIP_VERSION_CHECK="1"),
        )
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(src)], cwd=REPO, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
        subprocess.run(["git", "worktree", "prune"], cwd=REPO, capture_output=True)
    where = check_isolated(dest)
    info = {
        "rev": rev,
        "commit": commit,
        "working_tree_changes": changes,
        "built": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "build_time_s": round(build_time, 1),
        "wheel": wheel.name,
        "maturin": subprocess.run(["maturin", "--version"], capture_output=True, text=True).stdout.strip(),
        "rustc": subprocess.run(["rustc", "--version"], capture_output=True, text=True).stdout.strip(),
        "cargo_target_dir": str(dest / "target"),
        "imports": where,
    }
    (dest / "build.json").write_text(json.dumps(info, indent=2) + "\n")
    print(f"built {rev} ({commit[:12]}) in {build_time:.0f} s: {wheel.name} -> {site}")
    if changes:
        print(
            f"  with {len(changes)} working-tree change(s) (the snapshot: {dest / 'source.diff'}): "
            + "; ".join(changes)
        )
    print(f"  imports {where['peripoint']} and {where['_core']}")
    return 0


# --- running a build -------------------------------------------------------------------------------
def build_env(dest: Path) -> dict:
    site = Path(dest).resolve() / "site"
    if not (site / "peripoint").is_dir():
        sys.exit(f"{dest}: no build there (no site/peripoint); run `build REV {dest}` first")
    old = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=str(site) + (os.pathsep + old if old else ""))


def check_isolated(dest: Path, cwd: Path | None = None) -> dict:
    """Import peripoint as a run of this build will (from `cwd`, the runs' folder; default an
    empty folder); fail unless both the package and its extension module come from DEST/site."""
    site = (Path(dest).resolve() / "site").resolve()
    given = cwd is not None
    cwd = Path(cwd) if given else Path(tempfile.mkdtemp(prefix="peripoint-cwd-"))
    try:
        code = "import json, peripoint, peripoint._core as c; print(json.dumps([peripoint.__file__, c.__file__]))"
        r = subprocess.run(
            [sys.executable, "-c", code], cwd=cwd, env=build_env(dest), capture_output=True, text=True
        )
    finally:
        if not given:
            shutil.rmtree(cwd, ignore_errors=True)
    if r.returncode:
        sys.exit(f"{dest}: peripoint does not import: {r.stderr.strip()}")
    pkg, core = (Path(p).resolve() for p in json.loads(r.stdout))
    for p in (pkg, core):
        if site not in p.parents:
            sys.exit(f"{dest}: a run would import {p}, not the build in {site}")
    return {"peripoint": str(pkg), "_core": str(core)}


def build_label(dest: Path) -> str:
    try:
        info = json.loads((Path(dest) / "build.json").read_text())
        extra = (
            f", {len(info['working_tree_changes'])} working-tree changes"
            if info.get("working_tree_changes")
            else ""
        )
        return f"{info['rev']} ({info['commit'][:12]}{extra})"
    except (OSError, ValueError, KeyError):
        return "unknown revision"


def run_command(case: Path, out: Path, sets: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "peripoint.cli", "run", str(case), "--out", str(out), "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def shown_command(dest: Path, cwd: Path, cmd: list[str]) -> str:
    site = Path(dest).resolve() / "site"
    return f"cd {shlex.quote(str(cwd))} && PYTHONPATH={shlex.quote(str(site))} {shlex.join(cmd)}"


def run_once(dest: Path, case: Path, out: Path, sets: list[str], cwd: Path) -> tuple[int, str, float]:
    """One run of the build in `dest`: (exit status, stderr, wall seconds of the process)."""
    cmd = run_command(case, out, sets)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, env=build_env(dest), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    return r.returncode, r.stderr.strip(), wall


# --- comparing outputs -----------------------------------------------------------------------------
def _short(v, n=90) -> str:
    s = v if isinstance(v, str) else repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


class Same(str):
    """A comparison that found no difference, with a note (e.g. same values, other text)."""


def diff_text(a: str, b: str) -> str | None:
    if a == b:
        return None
    la, lb = a.splitlines(), b.splitlines()
    for i, (x, y) in enumerate(zip(la, lb)):
        if x != y:
            return f"line {i + 1}: A {_short(x)!s} | B {_short(y)!s}"
    if len(la) != len(lb):
        return f"A has {len(la)} lines, B {len(lb)} (the first {min(len(la), len(lb))} agree)"
    return "line endings or trailing newline differ"


def diff_bytes(a: bytes, b: bytes) -> str | None:
    if a == b:
        return None
    n = min(len(a), len(b))
    i = next((k for k in range(n) if a[k] != b[k]), n)
    return f"first differing byte at offset {i} (sizes {len(a)} and {len(b)})"


def _flatten(d, prefix=""):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _flatten(v, f"{prefix}{k}.")
    else:
        yield prefix[:-1], d


def diff_json_fields(a: dict, b: dict, skip: set[str]) -> str | None:
    fa = dict(_flatten({k: v for k, v in a.items() if k not in skip}))
    fb = dict(_flatten({k: v for k, v in b.items() if k not in skip}))
    bad = [k for k in dict.fromkeys([*fa, *fb]) if fa.get(k, KeyError) != fb.get(k, KeyError)]
    if not bad:
        return None
    k = bad[0]
    va = fa.get(k, "<absent>")
    vb = fb.get(k, "<absent>")
    more = (
        f" (and {len(bad) - 1} more: {', '.join(bad[1:6])}{'...' if len(bad) > 6 else ''})"
        if len(bad) > 1
        else ""
    )
    return f"{k}: A {_short(va)} | B {_short(vb)}{more}"


_VTK_DTYPES = {"Float64": "<f8", "Float32": "<f4", "Int64": "<i8", "Int32": "<i4", "UInt8": "u1"}


def read_vtu(path: Path) -> dict[str, np.ndarray]:
    """The arrays of one of our VTU files (raw appended data, UInt64 block headers), by
    section/name, e.g. 'PointData/damage'; FieldData arrays as text."""
    data = path.read_bytes()
    marker = b'<AppendedData encoding="raw">'
    i = data.index(marker)
    base = data.index(b"_", i + len(marker)) + 1
    header = data[:i].decode()
    sections = [
        (m.start(), m.group(1)) for m in re.finditer(r"<(Points|Cells|PointData|CellData|FieldData)>", header)
    ]
    arrays = {}
    for m in re.finditer(r"<DataArray\b([^>]*?)(/>|>(.*?)</DataArray>)", header, re.S):
        attrs = dict(re.findall(r'(\w+)="([^"]*)"', m.group(1)))
        section = next((s for pos, s in reversed(sections) if pos < m.start()), "")
        key = f"{section}/{attrs.get('Name', section)}"
        if attrs.get("format") == "appended":
            off = base + int(attrs["offset"])
            n = int(np.frombuffer(data[off : off + 8], "<u8")[0])
            a = np.frombuffer(data[off + 8 : off + 8 + n], _VTK_DTYPES[attrs["type"]])
            comps = int(attrs.get("NumberOfComponents", 1))
            arrays[key] = a.reshape(-1, comps) if comps > 1 else a
        else:
            arrays[key] = np.array((m.group(3) or "").strip())
    return arrays


def diff_arrays(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> str | None:
    for key in dict.fromkeys([*a, *b]):
        if key not in a or key not in b:
            return f"{key}: only in {'B' if key not in a else 'A'}"
        x, y = a[key], b[key]
        if x.dtype != y.dtype or x.shape != y.shape:
            return f"{key}: A {x.dtype}{x.shape} | B {y.dtype}{y.shape}"
        if x.tobytes() == y.tobytes():
            continue
        if x.dtype.kind in "fiu":
            ux, uy = x.reshape(x.shape[0], -1), y.reshape(y.shape[0], -1)
            rows = np.flatnonzero((ux.view(f"u{x.itemsize}") != uy.view(f"u{y.itemsize}")).any(axis=1))
            r = int(rows[0])
            text = f"{key}: {len(rows)} of {len(x)} points differ, first point {r}: A {x[r].tolist()} | B {y[r].tolist()}"
            if x.dtype.kind == "f":
                with np.errstate(invalid="ignore"):
                    d = np.abs(x.astype(float) - y.astype(float))
                text += f", max |A - B| {np.nanmax(d):.3e}"
            return text
        return f"{key}: A {_short(str(x))} | B {_short(str(y))}"
    return None


def diff_vtu(pa: Path, pb: Path) -> str | None:
    ba, bb = pa.read_bytes(), pb.read_bytes()
    if ba == bb:
        return None
    try:
        d = diff_arrays(read_vtu(pa), read_vtu(pb))
    except (ValueError, KeyError, IndexError) as e:
        return f"{diff_bytes(ba, bb)} (not decodable: {e})"
    return d or f"data arrays the same, the XML differs: {diff_bytes(ba, bb)}"


def diff_npz(pa: Path, pb: Path) -> str | None:
    with np.load(pa, allow_pickle=False) as za, np.load(pb, allow_pickle=False) as zb:
        a = {k: za[k] for k in za.files}
        b = {k: zb[k] for k in zb.files}
    if "meta" in a and "meta" in b:
        d = diff_json_fields(
            json.loads(str(a.pop("meta"))), json.loads(str(b.pop("meta"))), CHECKPOINT_META_SKIP
        )
        if d:
            return f"meta {d}"
    for key in dict.fromkeys([*a, *b]):
        if key not in a or key not in b:
            return f"{key}: only in {'B' if key not in a else 'A'}"
        x, y = a[key], b[key]
        if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
            return f"member {key} differs"
    return None


def diff_resolved_case(pa: Path, pb: Path) -> str | None:
    """case.resolved.toml: the text less its "# Resolved by Peripoint VERSION on DATE from PATH"
    line; where the text differs but the TOML values are the same (another TOML writer), that
    is no difference of the run's inputs: `same values`, with the first differing line."""

    def strip(p):
        return "".join(
            line for line in p.read_text().splitlines(True) if not line.startswith("# Resolved by")
        )

    ta, tb = strip(pa), strip(pb)
    d = diff_text(ta, tb)
    if d is None:
        return None
    try:
        va, vb = tomllib.loads(ta), tomllib.loads(tb)
    except tomllib.TOMLDecodeError as e:
        return f"{d} (not readable as TOML: {e})"
    return diff_json_fields(va, vb, set()) or Same(f"the same values; the text differs at {d}")


def diff_file(name: str, pa: Path, pb: Path) -> str | None:
    if name == "summary.json":
        return diff_json_fields(
            json.loads(pa.read_text()), json.loads(pb.read_text()), TIMING_FIELDS | PROVENANCE_FIELDS
        )
    if name == "case.resolved.toml":
        return diff_resolved_case(pa, pb)
    if name.endswith(".vtu"):
        return diff_vtu(pa, pb)
    if name.endswith(".npz"):
        return diff_npz(pa, pb)
    ba, bb = pa.read_bytes(), pb.read_bytes()
    if ba == bb:
        return None
    if name.endswith((".csv", ".pvd", ".toml", ".txt", ".md", ".json")):
        return diff_text(ba.decode(errors="replace"), bb.decode(errors="replace"))
    return diff_bytes(ba, bb)


def compared_files(da: Path, db: Path, all_frames: bool) -> list[tuple[str, str]]:
    """(label, file name) of what to compare in two output folders: the run's files, and of each
    .vtu series the last frame (every frame with all_frames)."""
    names = sorted(
        {p.name for d in (da, db) for p in d.iterdir() if p.is_file() and not p.name.startswith(".")}
    )
    frames = [n for n in names if re.fullmatch(r".+_\d{4,}\.vtu", n)]
    others = [n for n in names if n not in frames]
    order = [n for n in FIRST_FILES if n in others] + [n for n in others if n not in FIRST_FILES]
    out = [(n, n) for n in order]
    series: dict[str, list[str]] = {}
    for n in frames:
        series.setdefault(n.rsplit("_", 1)[0], []).append(n)
    for fs in series.values():
        fs.sort(key=lambda n: int(n.rsplit("_", 1)[1][:-4]))
        chosen = fs if all_frames else fs[-1:]
        for n in chosen:
            out.append((n if all_frames else f"{n} (last VTU frame of {len(fs)})", n))
    return out


def cmd_bits(args) -> int:
    a, b = Path(args.dir_a).resolve(), Path(args.dir_b).resolve()
    cases = (
        [Path(c).resolve() for c in args.examples]
        if args.examples
        else sorted((REPO / "examples").glob("*.toml"))
    )
    work = Path(args.work).resolve() if args.work else Path(tempfile.mkdtemp(prefix="peripoint-bits-"))
    for tag, d in (("A", a), ("B", b)):
        (work / tag).mkdir(parents=True, exist_ok=True)
        where = check_isolated(d, work / tag)
        print(f"{tag}: {d} = {build_label(d)}; imports {where['_core']}")
    print(f"--set {' '.join(args.set) if args.set else '(none)'}; outputs in {work}", flush=True)
    differ = failed = False
    try:
        for case in cases:
            outs = {}
            status = {}
            for tag, dest in (("A", a), ("B", b)):
                out = work / tag / case.stem
                shutil.rmtree(out, ignore_errors=True)
                out.parent.mkdir(parents=True, exist_ok=True)
                cwd = work / tag
                status[tag] = run_once(dest, case, out, args.set, cwd)
                outs[tag] = out
            (ra, ea, wa), (rb, eb, wb) = status["A"], status["B"]
            if ra or rb:
                if ra and rb and ea == eb and ra == rb:
                    failed = True
                    print(f"{case.stem}: the run failed in both builds alike (exit {ra}): {_short(ea, 200)}")
                    continue
                differ = True
                print(
                    f"{case.stem}: runs differ: A exit {ra} {_short(ea, 120)!r} | B exit {rb} {_short(eb, 120)!r}"
                )
                continue
            if ea != eb:
                print(f"{case.stem}: note: stderr differs: A {_short(ea, 120)!r} | B {_short(eb, 120)!r}")
            for label, name in compared_files(outs["A"], outs["B"], args.all_frames):
                pa, pb = outs["A"] / name, outs["B"] / name
                if name in NOT_COMPARED:
                    print(f"{case.stem} {label}: not compared ({NOT_COMPARED[name]})")
                    continue
                if not pa.exists() or not pb.exists():
                    d = f"only in {'A' if pa.exists() else 'B'}"
                else:
                    d = diff_file(name, pa, pb)
                same = d is None or isinstance(d, Same)
                differ |= not same
                shown = d if not same else f"same ({d})" if d else "same"
                print(f"{case.stem} {label}: {shown}", flush=True)
            print(f"{case.stem}: wall A {wa:.1f} s, B {wb:.1f} s", flush=True)
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)
    print("result: " + ("DIFFERENT" if differ else "a run failed" if failed else "all the same"))
    return 1 if differ else 2 if failed else 0


# --- timing ----------------------------------------------------------------------------------------
def cmd_time(args) -> int:
    a, b = Path(args.dir_a).resolve(), Path(args.dir_b).resolve()
    case = Path(args.case).resolve()
    sets = list(args.set) + ([f"run.threads={args.threads}"] if args.threads is not None else [])
    work = Path(tempfile.mkdtemp(prefix="peripoint-time-"))
    for d in (a, b):
        check_isolated(d, work)
    runs: dict[str, list[dict]] = {"A": [], "B": []}
    commands = {}
    load_before = os.getloadavg()
    try:
        for i in range(args.runs):
            for tag, dest in (("A", a), ("B", b)):
                out = work / f"{tag}{i}"
                cmd = run_command(case, out, sets)
                commands.setdefault(tag, shown_command(dest, work, cmd))
                rc, err, wall = run_once(dest, case, out, sets, work)
                if rc:
                    print(f"run {tag}{i} failed (exit {rc}): {err}", file=sys.stderr)
                    print(shown_command(dest, work, cmd), file=sys.stderr)
                    return 2
                s = json.loads((out / "summary.json").read_text())
                loop = s.get("loop_time_s", s.get("solve_time_s"))
                runs[tag].append({"loop_time_s": loop, "wall_time_s": wall, "threads": s.get("threads")})
                print(f"run {i + 1}/{args.runs} {tag}: loop {loop:.3f} s, wall {wall:.3f} s", flush=True)
                shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    threads = sorted({r["threads"] for rs in runs.values() for r in rs})
    med = {
        tag: {k: statistics.median(r[k] for r in rs) for k in ("loop_time_s", "wall_time_s")}
        for tag, rs in runs.items()
    }
    ratio = {k: med["B"][k] / med["A"][k] for k in ("loop_time_s", "wall_time_s")}
    result = {
        "case": str(case),
        "set": sets,
        "runs_per_build": args.runs,
        "order": "interleaved A, B, A, B, ...",
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "threads": threads[0] if len(threads) == 1 else threads,
        "builds": {"A": {"dir": str(a), "rev": build_label(a)}, "B": {"dir": str(b), "rev": build_label(b)}},
        "commands": commands,
        "runs": runs,
        "median": med,
        "ratio_B_over_A": ratio,
    }
    print(f"case {case} {' '.join('--set ' + s for s in sets)}".rstrip())
    print(f"CPU: {result['cpu_model']} ({os.cpu_count()} CPUs), threads used: {result['threads']}")
    print(f"load average before {load_before[0]:.2f}, after {result['loadavg_after'][0]:.2f}")
    for tag in ("A", "B"):
        print(
            f"{tag} {result['builds'][tag]['rev']}: median loop {med[tag]['loop_time_s']:.3f} s, "
            f"median wall {med[tag]['wall_time_s']:.3f} s over {args.runs} runs"
        )
        print(f"  command: {commands[tag]}")
    print(f"B/A: loop {ratio['loop_time_s']:.4f}, wall {ratio['wall_time_s']:.4f}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        print(f"written {args.json}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("build", help="build a revision into an isolated install")
    s.add_argument("rev", help="a commit or branch, or 'worktree' (the working tree as it is now)")
    s.add_argument("dir", help="build folder: DIR/site (the install), DIR/target (cargo), DIR/build.json")
    s.set_defaults(func=cmd_build)
    for name, helptext in (("bits", "compare the outputs of two builds"), ("time", "time two builds")):
        s = sub.add_parser(name, help=helptext)
        s.add_argument("dir_a", help="build folder A (the reference)")
        s.add_argument("dir_b", help="build folder B")
        s.add_argument(
            "--set",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="case override, passed to both runs",
        )
        if name == "bits":
            s.add_argument("--examples", nargs="+", help="case files (default: every examples/*.toml)")
            s.add_argument("--work", help="keep the outputs here (default: a temporary folder, removed)")
            s.add_argument(
                "--all-frames", action="store_true", help="compare every VTU frame, not only the last"
            )
            s.set_defaults(func=cmd_bits)
        else:
            s.add_argument("--case", default=str(REPO / "examples" / "ha_bobaru_2010.toml"))
            s.add_argument("--runs", type=int, default=5, help="runs per build (default 5)")
            s.add_argument("--threads", type=int, help="run.threads (default: what the case says)")
            s.add_argument("--json", help="write the figures here")
            s.set_defaults(func=cmd_time)
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
