"""Checkpoints: the complete evolving state of a dynamic run in one file, written atomically,
from which `peripoint run CASE --restart FILE` continues as if never stopped.

Format (version 1): a NumPy ``.npz`` archive (a zip of ``.npy`` members, stored uncompressed)
read with ``numpy.load(path, allow_pickle=False)``. Why .npz: NumPy alone reads it (no HDF5
library to install), every member carries a CRC-32 that the zip reader checks, so a truncated or
damaged file is an error rather than wrong numbers, and the whole checkpoint is one file that can
be replaced in one rename. Members:

- ``format`` ("peripoint-checkpoint"), ``format_version`` (1), ``meta``: JSON with the
  Peripoint version, git commit, case name, step, time, host, the times spent so far and the
  runner's scalars (crack initiation time, frame list, restarts);
- ``case``: the validated case as TOML text, every default filled in;
- ``positions``: reference node positions (N, 2) [m];
- ``engine.*``: the engine state of `Simulation2D.state()`: step, time, external_work,
  initial_energy, displacement / velocity / acceleration (N, 2), reaction and reaction_old
  (``engine.reaction.count`` arrays ``engine.reaction.K``), pd_node (the node kinds), the bond
  arrays bond_weight and bond_break_length2, per-node broken, broken_to_fpm, dissipated, and
  switch_counts. A bond array is stored either whole (``engine.bond_weight``) or, when the run
  kept the fresh body's arrays, as the entries that differ from them
  (``engine.bond_weight.index`` / ``.value``: the broken bonds, the switched nodes' lanes) with
  ``engine.bond_weight.crc32`` of the fresh array, so that a restart on a build that sets the
  body up differently is refused instead of continuing from wrong bonds;
- ``runner.*``: what the outputs accumulate: the energy history (K, 6), crack-tip samples
  (``tip_times``, ``tip_counts``, ``tip_xy``), ``sample_times`` and ``pd_fractions``, each node's
  ``first_damage_time``, and the VTU frames so far (``frame_times``, ``frame_files``).

The file is written to ``NAME.tmp`` in the same folder, flushed to disk (fsync) and renamed over
``NAME``: a crash or a full disk during the write leaves the previous checkpoint as it was.

A run over MPI ranks (`peripoint.parallel`) writes in parallel (format version 2): every rank
its piece, ``checkpoint.stepSSSSSSSSSS.rankRofN.npz``, with the rows of its own nodes of every
per-node array, its bond entries that changed (or its share of the bond arrays), its partial
sum of the external work and its reactions (with ``engine.reaction.owned.K``, which of them
are its own nodes'); then, once every piece is on disk, rank 0 writes ``checkpoint.npz``
(atomically, as above) with what all ranks share and the names of the pieces (``pieces``), and
removes the pieces of earlier checkpoints. Until that rename the previous checkpoint and its
pieces stay valid. `load` reads the pieces back into the members of a single file, so a
restart runs on any number of ranks, one included.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import platform
import re
import signal
import sys
import threading
import time
import tomllib
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .case import SECTIONS, Case, validate
from .errors import CaseError, PeripointError

FORMAT = "peripoint-checkpoint"
FORMAT_VERSION = 1
PIECES_VERSION = 2  # a checkpoint in pieces, one per rank
FILE_NAME = "checkpoint.npz"
# A piece, or what a rank that died while writing one left of it.
PIECE_PATTERN = re.compile(r"checkpoint\.step\d+\.rank\d+of\d+\.npz(\.tmp)?")
BOND_ARRAYS = ("bond_weight", "bond_break_length2")
SCALARS = ("step", "time", "external_work", "initial_energy")
NODE_ARRAYS = (
    "displacement",
    "velocity",
    "acceleration",
    "pd_node",
    "broken",
    "broken_to_fpm",
    "dissipated",
    "switch_counts",
)
LISTS = ("reaction", "reaction_old")
# What a restart may change: the outputs, the thread count (results do not depend on it), the
# progress bar, the description, and the end of the run (to extend it).
MAY_CHANGE = {
    ("run", "threads"),
    ("run", "progress"),
    ("case", "description"),
    ("time", "end"),
    ("time", "steps"),
}


class CheckpointError(PeripointError):
    """A checkpoint cannot be read, or does not belong to the case it is restarted with."""


class RunInterrupted(PeripointError):
    """SIGINT or SIGTERM stopped a run after a step; the checkpoint and the outputs so far are
    written. `exit_status` is 128 + the signal number (130 for Ctrl-C, 143 for SIGTERM)."""

    def __init__(self, signum: int, step: int, steps: int, time: float, checkpoint: Path, out: Path):
        self.signum, self.step, self.steps, self.time = signum, step, steps, time
        self.checkpoint, self.out = Path(checkpoint), Path(out)
        self.exit_status = 128 + signum
        super().__init__(
            f"interrupted by {signal.Signals(signum).name} at step {step} of {steps} "
            f"(t = {time * 1e6:.4g} us); checkpoint {checkpoint}; resume with --restart {checkpoint} "
            f"(from Python: peripoint.run(case, out, restart='{checkpoint}'))"
        )


def _crc(a: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(a).view(np.uint8))


class Reference:
    """What a checkpoint needs of the freshly built body to store only the bond entries that
    changed since (a few thousand broken bonds instead of 2 x 34 MB on the 64,000-node
    benchmark): the engine keeps a copy of the fresh bond arrays (`keep_fresh_bonds`) and hands
    over the changed entries itself (`bond_changes`), so a checkpoint copies no bond array out
    of the engine. The CRC and size of the fresh arrays go into the file (a restart checks them)."""

    def __init__(self, engine, fresh_state: dict):
        self.engine = engine
        self.crc = {k: _crc(np.asarray(fresh_state[k])) for k in BOND_ARRAYS}
        self.size = {k: int(np.asarray(fresh_state[k]).size) for k in BOND_ARRAYS}
        engine.keep_fresh_bonds()

    def changes(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per bond array: the indices (uint32 where they fit) and values of the entries that
        differ from the fresh body's."""
        found = self.engine.bond_changes() or {k: (np.zeros(0, np.uint64), np.zeros(0)) for k in BOND_ARRAYS}
        out = {}
        for k in BOND_ARRAYS:
            idx, val = found[k]
            if self.size[k] < 2**32:
                idx = idx.astype(np.uint32)
            out[k] = (idx, val)
        return out


class StateMemory:
    """Keeps the memory of `engine.state()` between checkpoints (glibc only; elsewhere a no-op).

    `state()` hands over tens of MB of new arrays on a large body (73 MB on the 64,000-node
    one). glibc serves each array above 32 MB with a fresh mmap, and the kernel faults in and
    zeroes every page of it, a large part of what a checkpoint costs. While a run writes
    checkpoints, `state()` is called with mmap off (the arrays come from the heap), and freed
    heap memory is kept up to 1 GiB, so each checkpoint reuses the pages of the one before
    instead of faulting in fresh ones. The settings go back to glibc's defaults when the run
    ends, and the memory kept is returned. The engine's own allocations are left alone. Results
    do not depend on any of this."""

    M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4
    DEFAULT_TRIM_THRESHOLD, DEFAULT_MMAP_MAX = 128 * 1024, 65536

    def __init__(self):
        self.libc = None
        if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
            try:
                libc = ctypes.CDLL(None)
                libc.mallopt, libc.malloc_trim  # noqa: B018 - both must exist
                self.libc = libc
            except (OSError, AttributeError):
                pass

    def __enter__(self):
        if self.libc is not None:
            self.libc.mallopt(self.M_TRIM_THRESHOLD, 1 << 30)
        return self

    def state(self, engine, bonds: bool = True) -> dict:
        if self.libc is None:
            return engine.state(bonds)
        self.libc.mallopt(self.M_MMAP_MAX, 0)
        try:
            return engine.state(bonds)
        finally:
            self.libc.mallopt(self.M_MMAP_MAX, self.DEFAULT_MMAP_MAX)

    def __exit__(self, *exc):
        if self.libc is not None:
            self.libc.mallopt(self.M_TRIM_THRESHOLD, self.DEFAULT_TRIM_THRESHOLD)
            self.libc.malloc_trim(0)
        return False


def _fsync_dir(folder: Path):
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: Path, write) -> int:
    """Call `write(file)` on ``path.tmp``, fsync, rename over `path`; returns the bytes written.
    On any error the temporary file is removed and `path` keeps its previous content."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
            size = f.tell()
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)
    return size


def encode(
    engine_state: dict,
    reference: Reference | None,
    runner: dict,
    case_text: str,
    positions: np.ndarray,
    meta: dict,
    pieces: list[str] | None = None,
) -> dict[str, np.ndarray]:
    """The members of a checkpoint file (see the module docstring); with `pieces`, those of
    the file that names them: what the ranks share, the rest being in the pieces
    (`encode_piece`)."""
    m: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "format_version": np.array(FORMAT_VERSION if pieces is None else PIECES_VERSION),
        "meta": np.array(json.dumps(meta)),
        "case": np.array(case_text),
        "positions": np.asarray(positions),
    }
    for k in SCALARS:
        if pieces is None or k != "external_work":
            m[f"engine.{k}"] = np.array(engine_state[k])
    m["engine.switch_counts"] = np.asarray(engine_state["switch_counts"])
    if pieces is not None:
        m["pieces"] = np.array(pieces, dtype=str)
    else:
        for k in NODE_ARRAYS:
            m[f"engine.{k}"] = np.asarray(engine_state[k])
        for k in LISTS:
            m[f"engine.{k}.count"] = np.array(len(engine_state[k]))
            for j, a in enumerate(engine_state[k]):
                m[f"engine.{k}.{j}"] = np.asarray(a)
    changes = reference.changes() if reference is not None and pieces is None else {}
    for k in BOND_ARRAYS:
        if reference is None:
            if pieces is None:
                m[f"engine.{k}"] = np.asarray(engine_state[k])
            continue
        if pieces is None:
            m[f"engine.{k}.index"], m[f"engine.{k}.value"] = changes[k]
        m[f"engine.{k}.size"] = np.array(reference.size[k])
        m[f"engine.{k}.crc32"] = np.array(reference.crc[k], dtype=np.uint64)
    for k, a in runner.items():
        m[f"runner.{k}"] = np.asarray(a)
    return m


def piece_name(step: int, rank: int, ranks: int) -> str:
    """The file name of rank `rank`'s piece of the checkpoint at `step`."""
    return f"checkpoint.step{step:010d}.rank{rank}of{ranks}.npz"


def encode_piece(
    engine_state: dict,
    reference: Reference | None,
    rank: int,
    ranks: int,
    nodes: tuple[int, int],
    entries: tuple[int, int],
    prescribed_nodes: list[np.ndarray],
) -> dict[str, np.ndarray]:
    """The members of one rank's piece (module docstring): the rows `nodes` of the per-node
    arrays of `engine_state` (a whole body's arrays, of which this rank keeps those rows up
    to date), its bond entries `entries`, its external work, its reactions."""
    lo, hi = nodes
    e0, e1 = entries
    info = {"rank": rank, "ranks": ranks, "step": int(engine_state["step"]), "nodes": [lo, hi]}
    m: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "format_version": np.array(PIECES_VERSION),
        "piece": np.array(json.dumps({**info, "entries": [e0, e1]})),
        "engine.external_work": np.array(engine_state["external_work"]),
    }
    for k in NODE_ARRAYS:
        if k != "switch_counts":
            m[f"engine.{k}"] = np.asarray(engine_state[k])[lo:hi]
    for k in LISTS:
        m[f"engine.{k}.count"] = np.array(len(engine_state[k]))
        for j, (a, at) in enumerate(zip(engine_state[k], prescribed_nodes)):
            m[f"engine.{k}.{j}"] = np.asarray(a)
            m[f"engine.{k}.owned.{j}"] = (lo <= at) & (at < hi)
    changes = reference.changes() if reference is not None else {}
    for k in BOND_ARRAYS:
        if reference is None:
            m[f"engine.{k}.share"] = np.asarray(engine_state[k])[e0:e1]
            continue
        idx, val = changes[k]
        mine = (idx >= e0) & (idx < e1)
        m[f"engine.{k}.index"], m[f"engine.{k}.value"] = idx[mine], val[mine]
    return m


def remove_stale_pieces(folder: Path, keep: set[str] = frozenset()) -> None:
    """Remove the pieces of earlier checkpoints from `folder` (all but those in `keep`)."""
    with contextlib.suppress(OSError):
        for f in Path(folder).iterdir():
            if PIECE_PATTERN.fullmatch(f.name) and f.name not in keep:
                with contextlib.suppress(OSError):
                    f.unlink()


class BackgroundSave:
    """`save` in a thread: the time loop goes on while the file is written and fsynced (the
    engine releases the GIL while it runs). `result()` waits, then returns the size or raises
    the write's error; until then the previous checkpoint file stays in place (atomic_write)."""

    def __init__(self, path: Path, members: dict[str, np.ndarray]):
        self._size: int | None = None
        self._error: BaseException | None = None
        self.seconds = 0.0

        def work():
            t0 = time.perf_counter()
            try:
                self._size = save(path, members)
            except BaseException as e:  # handed to the caller by result()
                self._error = e
            self.seconds = time.perf_counter() - t0

        self._thread = threading.Thread(target=work, name="peripoint-checkpoint")
        self._thread.start()

    def result(self) -> int:
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._size is not None
        return self._size


def save(path: Path, members: dict[str, np.ndarray]) -> int:
    """Write a checkpoint atomically; returns its size in bytes."""
    return atomic_write(path, lambda f: np.savez(f, **members))


@dataclass
class Checkpoint:
    """A checkpoint read back: `members` maps every member name to its array."""

    path: Path
    members: dict[str, np.ndarray]
    meta: dict

    @property
    def step(self) -> int:
        return int(self.members["engine.step"])

    @property
    def time(self) -> float:
        return float(self.members["engine.time"])

    @property
    def case_text(self) -> str:
        return str(self.members["case"])

    def case(self) -> Case:
        return validate(tomllib.loads(self.case_text))

    def runner(self) -> dict[str, np.ndarray]:
        return {k[7:]: v for k, v in self.members.items() if k.startswith("runner.")}

    def get(self, name: str) -> np.ndarray:
        try:
            return self.members[name]
        except KeyError:
            raise CheckpointError(
                f"checkpoint {self.path}: member '{name}' is missing; the file is not a complete "
                "Peripoint checkpoint"
            ) from None

    def engine_state(self, fresh_state: dict) -> dict:
        """The state dict for `Simulation2D.set_state`, the bond arrays rebuilt from the fresh
        body's (`fresh_state`, from `state()` of an engine just built from the same case)."""
        s = {}
        for k in SCALARS:
            v = self.get(f"engine.{k}")
            s[k] = int(v) if k == "step" else float(v)
        if "engine.parts.nodes" in self.members:
            # Written in pieces: each rank's sum of the external work over its own nodes, for
            # a restart on the same parts (`parallel.RankEngine.set_state`).
            s["parts.nodes"] = self.members["engine.parts.nodes"]
            s["external_work.parts"] = self.members["engine.external_work.parts"]
        for k in NODE_ARRAYS:
            s[k] = self.get(f"engine.{k}")
        for k in LISTS:
            s[k] = [self.get(f"engine.{k}.{j}") for j in range(int(self.get(f"engine.{k}.count")))]
        for k in BOND_ARRAYS:
            if f"engine.{k}" in self.members:
                s[k] = self.members[f"engine.{k}"]
                continue
            base = np.array(fresh_state[k])
            if base.size != int(self.get(f"engine.{k}.size")) or _crc(base) != int(
                self.get(f"engine.{k}.crc32")
            ):
                raise CheckpointError(
                    f"checkpoint {self.path}: this build of Peripoint sets up the bonds of the case "
                    f"differently from the one that wrote the checkpoint (Peripoint "
                    f"{self.meta.get('peripoint_version')}, git {self.meta.get('git_commit')}); "
                    "restart with that version, or run the case again from the start"
                )
            idx = self.get(f"engine.{k}.index")
            if idx.size and not (idx.dtype.kind in "iu" and idx.min() >= 0 and idx.max() < base.size):
                raise CheckpointError(f"checkpoint {self.path}: engine.{k}.index is out of range")
            base[idx] = self.get(f"engine.{k}.value")
            s[k] = base
        return s


def load(path: str | Path) -> Checkpoint:
    """Read and check a checkpoint; a missing, truncated, damaged or foreign file is a
    `CheckpointError` naming it."""
    path = Path(path)
    bad = _bad(path)
    members = _read(path)
    if "pieces" in members:
        _assemble(path, members)
    try:
        meta = json.loads(str(members["meta"]))
        ck = Checkpoint(path, members, meta)
        ck.case()
    except (KeyError, ValueError, tomllib.TOMLDecodeError, CaseError) as e:
        raise CheckpointError(bad.format(f"meta or case unreadable: {e}")) from None
    ck.get("engine.step")
    ck.get("engine.time")
    return ck


def _bad(path: Path) -> str:
    return (
        f"checkpoint {path}: not a readable Peripoint checkpoint (truncated or damaged: {{}}); "
        "restart from an earlier copy or run the case again from the start"
    )


def _read(path: Path) -> dict[str, np.ndarray]:
    """Every member of a checkpoint file or piece, its format mark and version checked."""
    bad = _bad(path)
    try:
        # The file is opened here: np.load leaves its own handle open when the archive is bad.
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            # Reading every member checks its CRC-32.
            members = {name: z[name] for name in z.files}
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path}: no such file") from None
    except IsADirectoryError:
        raise CheckpointError(f"checkpoint {path}: is a folder; give the checkpoint file in it") from None
    except PermissionError as e:
        raise CheckpointError(f"checkpoint {path}: cannot read it: {e.strerror}") from None
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError, zlib.error) as e:
        raise CheckpointError(bad.format(str(e) or type(e).__name__)) from None
    if "format" not in members or str(members["format"]) != FORMAT:
        raise CheckpointError(bad.format("no Peripoint checkpoint format mark"))
    version = int(members.get("format_version", -1))
    if version > PIECES_VERSION:
        raise CheckpointError(
            f"checkpoint {path}: written in format version {version} by a newer Peripoint; this one "
            f"reads up to version {PIECES_VERSION}"
        )
    if version < 1:
        raise CheckpointError(bad.format(f"format version {version}"))
    return members


def _assemble(path: Path, members: dict[str, np.ndarray]) -> None:
    """Read the pieces `members` names (a run over ranks) into `members`, as if one process
    had written them: the per-node arrays in node order, the bond entries of all pieces, the
    external work summed (and each piece's kept with its nodes), each reaction from the piece
    that owns its node."""
    names = [str(x) for x in np.atleast_1d(members["pieces"])]
    step = int(members.get("engine.step", -1))
    pieces, spans = [], []
    for rank, name in enumerate(names):
        piece_path = path.parent / name
        try:
            p = _read(piece_path)
        except CheckpointError as e:
            raise CheckpointError(
                f"{e}; it is piece {rank} of the {len(names)} of {path}, written by rank {rank}"
            ) from None
        try:
            info = json.loads(str(p["piece"]))
            ok = (info["rank"], info["ranks"], info["step"]) == (rank, len(names), step)
        except (KeyError, ValueError, TypeError):
            ok = False
        if not ok:
            raise CheckpointError(
                f"checkpoint {piece_path}: is not piece {rank} of {len(names)} at step {step} of "
                f"{path}; restart from a complete checkpoint"
            )
        pieces.append(p)
        spans.append(tuple(info["nodes"]))
    n = len(members["positions"])
    if [a for a, _ in spans] != [0, *[b for _, b in spans[:-1]]] or spans[-1][1] != n:
        raise CheckpointError(f"checkpoint {path}: its pieces do not hold the {n} nodes once each")
    try:
        for k in NODE_ARRAYS:
            if k != "switch_counts":
                members[f"engine.{k}"] = np.concatenate([p[f"engine.{k}"] for p in pieces])
        work = np.array([float(p["engine.external_work"]) for p in pieces])
        members["engine.external_work"] = np.array(float(sum(work)))
        members["engine.external_work.parts"] = work
        members["engine.parts.nodes"] = np.array(spans, dtype=np.int64)
        for k in LISTS:
            count = int(pieces[0][f"engine.{k}.count"])
            members[f"engine.{k}.count"] = np.array(count)
            for j in range(count):
                value = np.array(pieces[0][f"engine.{k}.{j}"], dtype=float)
                for p in pieces[1:]:
                    own = p[f"engine.{k}.owned.{j}"]
                    value[own] = p[f"engine.{k}.{j}"][own]
                members[f"engine.{k}.{j}"] = value
        for k in BOND_ARRAYS:
            if f"engine.{k}.share" in pieces[0]:
                members[f"engine.{k}"] = np.concatenate([p[f"engine.{k}.share"] for p in pieces])
            else:
                for part in ("index", "value"):
                    members[f"engine.{k}.{part}"] = np.concatenate([p[f"engine.{k}.{part}"] for p in pieces])
    except (KeyError, ValueError, IndexError) as e:
        raise CheckpointError(_bad(path).format(f"its pieces do not fit together: {e}")) from None


def check_case(ck: Checkpoint, case: Case):
    """A restart needs the case the checkpoint was written with, up to MAY_CHANGE and the
    [output] section; the first difference is an error naming its key."""
    old = ck.case().data
    for sec in old:
        if sec == "output":
            continue
        if sec not in SECTIONS:
            if old[sec] != case.data[sec]:
                raise CheckpointError(
                    f"{sec}: the [[{sec}]] entries differ from those the checkpoint {ck.path} was "
                    "written with; restart with the same case"
                )
            continue
        for key, was in old[sec].items():
            now = case.data[sec][key]
            if was != now and (sec, key) not in MAY_CHANGE:
                raise CheckpointError(
                    f"{sec}.{key}: the checkpoint {ck.path} was written with {was!r}, this case has "
                    f"{now!r}; restart with the same case (only [output], run.threads, time.end and "
                    "time.steps may change)"
                )
