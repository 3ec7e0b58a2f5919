"""Run output: a ParaView series (one .vtu per frame and a .pvd index), CSV time series and
summary.json, and the output folder itself (a folder holding another run is not overwritten)."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import re
import time as _time
from collections.abc import Callable
from dataclasses import dataclass
from html import escape
from pathlib import Path

import numpy as np

from .errors import PeripointError


class OutputError(PeripointError):
    """Writing an output file failed (a full disk, no permission); the run stopped."""


class OutputFolderInUse(PeripointError):
    """The output folder holds the results of another run."""


# Files whose presence means a folder holds a run, and every file a run writes there.
RUN_MARKERS = ("summary.json", "run.log", "case.resolved.toml", "checkpoint.npz")
RUN_FILES = (
    *RUN_MARKERS,
    "checkpoint.npz.tmp",
    "energy.csv",
    "crack_tip.csv",
    "pd_fraction.csv",
    "damage.png",
    "stress.png",
)


def previous_run(out: Path) -> str | None:
    """What of a previous run `out` holds (None: nothing), e.g. "summary.json, run.log: case
    'x', complete"."""
    out = Path(out)
    if not out.is_dir():
        return None
    found = [m for m in RUN_MARKERS if (out / m).exists()]
    if not found:
        return None
    text = ", ".join(found)
    try:
        s = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        status = s.get("status", "complete")
        if status != "complete" and s.get("steps_done") is not None:
            status += f" at step {s['steps_done']}"
        text += f": case '{s.get('case')}', {status}"
    except (OSError, ValueError, AttributeError):
        pass
    return text


def clear_run_files(out: Path):
    """Remove what a run writes into `out`: the files of RUN_FILES and each .pvd series with its
    numbered .vtu frames. Other files stay."""
    out = Path(out)
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for f in out.glob("checkpoint.step*.npz*"):  # the pieces of a checkpoint over MPI ranks
        f.unlink()
    for pvd in out.glob("*.pvd"):
        frame = re.compile(re.escape(pvd.stem) + r"_\d{4,}\.p?vtu")
        for f in out.iterdir():
            if frame.fullmatch(f.name):
                f.unlink()
        pieces = out / f"{pvd.stem}_pieces"
        if pieces.is_dir():
            piece = re.compile(re.escape(pvd.stem) + r"_\d{4,}_\d+\.vtu")
            for f in pieces.iterdir():
                if piece.fullmatch(f.name):
                    f.unlink()
            with contextlib.suppress(OSError):
                pieces.rmdir()
        pvd.unlink()


def check_folder(out: Path, overwrite: bool, restarting: bool):
    """Refuse an output folder holding another run, unless `overwrite` (its run files are then
    removed) or the run restarts from the checkpoint in it."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputFolderInUse(f"output folder {out}: is a file, not a folder; choose another --out")
    prev = previous_run(out)
    if prev is None or restarting:
        return
    if not overwrite:
        hint = ""
        if (out / "checkpoint.npz").exists():
            hint = f", --restart {out / 'checkpoint.npz'} to continue it"
        raise OutputFolderInUse(
            f"output folder {out}: holds the results of a previous run ({prev}); pass --overwrite "
            f"(Python: overwrite=True) to replace them{hint}, or choose another --out"
        )
    clear_run_files(out)


def replace_text(path: Path, text: str):
    """Write a text file through a temporary file and a rename: a reader (or a full disk) never
    sees half of it."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


_VTK_TYPES = {
    np.dtype(np.float64): "Float64",
    np.dtype(np.float32): "Float32",
    np.dtype(np.int64): "Int64",
    np.dtype(np.int32): "Int32",
    np.dtype(np.uint8): "UInt8",
}
VTK_VERTEX = 1
# The longest a .pvd collection lags behind the frames written while a run goes on [s].
PVD_EVERY_S = 1.0


def _block(a: np.ndarray) -> tuple[bytes, memoryview]:
    """One appended-data block: UInt64 byte count, then the raw little-endian values (a view of
    the array's memory where it is laid out so already: a frame is written without copies)."""
    raw = np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<"), copy=False)
    return np.uint64(raw.nbytes).tobytes(), memoryview(raw).cast("B")


@dataclass(frozen=True)
class Piece:
    """What one of several MPI ranks writes of each frame: its nodes `nodes` (first, end) as
    ``<folder>/<name>_pieces/<name>_NNNN_<rank>.vtu``, beside the ``.pvtu`` of rank 0."""

    rank: int
    ranks: int
    nodes: tuple[int, int]
    folder: Path
    # Whether a flag holds on any rank (every rank calls it together): the pieces of a frame
    # agree on their arrays' types.
    any_rank: Callable[[bool], bool] = bool

    def sources(self, name: str, stem: str) -> list[Path]:
        """Every rank's piece file of the frame `stem`, relative to the folder."""
        return [Path(f"{name}_pieces") / f"{stem}_{r}.vtu" for r in range(self.ranks)]


class VtuSeries:
    """A ParaView series: frames ``<name>_NNNN.vtu`` (VTK XML UnstructuredGrid, one VTK_VERTEX
    cell per node, raw appended binary) and ``<name>.pvd``, rewritten after every frame so that
    a run stopped early still leaves an openable series.

    The writer is ours rather than meshio's because meshio base64-encodes every array as text,
    which made output a fifth of the 64,000-node benchmark's run time; the geometry blocks are
    encoded once per series here. The tests read the files back with meshio.

    Precision: points and displacement are written as Float64 (they read back exactly);
    velocity and damage as Float32 (7 digits, plenty for pictures and plots), cell
    connectivity as Int32 and node kinds as UInt8. That is 74 bytes per node and frame
    instead of 101, and writing frames is a real part of a run's wall time. A frame whose
    velocity leaves the Float32 range (the last frame of a diverging run) writes it as Float64
    instead, so that the file shows the values rather than infinities.
    """

    def __init__(
        self,
        out_dir: Path,
        name: str,
        positions: np.ndarray,
        node_kind: np.ndarray,
        material: np.ndarray | None = None,
        piece: Piece | None = None,
    ):
        """`material`: each node's [[material]] entry (0: the body's), a point field of every
        frame of a body of several materials. `piece`: over MPI ranks, the part of the body
        this rank writes (`Piece`); the frames are then ``<name>_NNNN.pvtu`` over a piece per
        rank. The fields passed to `write` are always the whole body's."""
        self.dir = Path(out_dir)
        self.name = name
        self.piece = piece
        rows = slice(None) if piece is None else slice(*piece.nodes)
        self.rows = rows
        positions = np.asarray(positions)[rows]
        n = len(positions)
        self.n = n
        points = _three_vectors(positions, np.float64)
        self.static = [
            ("Points", None, points),
            ("Cells", "connectivity", np.arange(n, dtype=np.int32)),
            ("Cells", "offsets", np.arange(1, n + 1, dtype=np.int32)),
            ("Cells", "types", np.full(n, VTK_VERTEX, dtype=np.uint8)),
        ]
        self.static_blocks = [b"".join(_block(a)) for *_, a in self.static]
        self.node_kind = np.asarray(node_kind, dtype=np.uint8)
        self.material = None if material is None else np.asarray(material, dtype=np.uint8)
        self.frames: list[tuple[float, str]] = []
        self._pvd_at: float | None = None  # when the .pvd was last written, and with how many frames
        self._pvd_frames = 0

    def write(
        self,
        time: float,
        displacement: np.ndarray,
        velocity: np.ndarray,
        damage: np.ndarray,
        extra: dict[str, np.ndarray] | None = None,
        node_kind: np.ndarray | None = None,
    ):
        """One frame; `extra` adds point fields (e.g. stress as (N, 3): s_xx, s_yy, s_xy);
        `node_kind` (0 PD, 1 FPM) replaces the kinds given so far (adaptive switching)."""
        if node_kind is not None:
            self.node_kind = np.asarray(node_kind, dtype=np.uint8)

        velocity = np.asarray(velocity, dtype=np.float64)
        r = self.rows
        # Decided for the whole body: every piece of a frame has the same types.
        wide = _past_float32(velocity[r])
        velocity_type = np.float64 if (self.piece.any_rank(wide) if self.piece else wide) else np.float32
        fields = [
            ("displacement", _three_vectors(np.asarray(displacement)[r], np.float64)),
            ("velocity", _three_vectors(velocity[r], velocity_type)),
            ("damage", np.asarray(damage, dtype=np.float32)[r]),
            ("node_kind", self.node_kind[r]),
        ]
        if self.material is not None:
            fields.append(("material", self.material[r]))
        for name, a in (extra or {}).items():
            fields.append((name, np.ascontiguousarray(np.asarray(a)[r], dtype=np.float64)))
        stem = f"{self.name}_{len(self.frames):04d}"
        if self.piece is None:
            fname = f"{stem}.vtu"
            self._write_file(self.dir / fname, time, fields)
        else:
            fname = f"{stem}.pvtu"
            sources = self.piece.sources(self.name, stem)
            folder = self.piece.folder / sources[self.piece.rank].parent
            folder.mkdir(parents=True, exist_ok=True)
            self._write_file(self.piece.folder / sources[self.piece.rank], time, fields)
            self._write_pvtu(self.dir / fname, fields, sources)
        self.frames.append((time, fname))
        # The collection is rewritten at the first frame and then at most every PVD_EVERY_S
        # (each rewrite is an atomic rename, a millisecond or more on slow file systems, for
        # a run's dozens of frames); `flush` writes the rest when the run ends.
        if self._pvd_at is None or _time.monotonic() - self._pvd_at >= PVD_EVERY_S:
            self._write_pvd()

    def flush(self):
        """Bring the .pvd collection up to date with every frame written (the runner calls this
        when a run ends, however it ends)."""
        if self._pvd_frames != len(self.frames):
            self._write_pvd()

    def _write_file(self, path: Path, time: float, fields):
        blocks = list(self.static_blocks) + [part for _, a in fields for part in _block(a)]
        sizes = [len(b) for b in self.static_blocks] + [8 + a.nbytes for _, a in fields]
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])

        def array(a, name, offset):
            comps = f' NumberOfComponents="{a.shape[1]}"' if a.ndim == 2 else ""
            nm = f' Name="{name}"' if name else ""
            return f'<DataArray type="{_VTK_TYPES[a.dtype]}"{nm}{comps} format="appended" offset="{offset}"/>'

        st = [array(a, nm, o) for (_, nm, a), o in zip(self.static, offsets)]
        pd = [array(a, nm, o) for (nm, a), o in zip(fields, offsets[len(self.static) :])]
        header = (
            '<?xml version="1.0"?>\n'
            '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
            "<UnstructuredGrid>\n"
            f'<FieldData><DataArray type="Float64" Name="TimeValue" NumberOfTuples="1" format="ascii">'
            f"{time:.9e}</DataArray></FieldData>\n"
            f'<Piece NumberOfPoints="{self.n}" NumberOfCells="{self.n}">\n'
            f"<Points>{st[0]}</Points>\n<Cells>{''.join(st[1:])}</Cells>\n"
            f"<PointData>{''.join(pd)}</PointData>\n"
            "</Piece>\n</UnstructuredGrid>\n"
            '<AppendedData encoding="raw">\n_'
        )
        with open(path, "wb") as f:
            f.write(header.encode())
            f.writelines(blocks)
            f.write(b"\n</AppendedData>\n</VTKFile>\n")

    def _write_pvtu(self, path: Path, fields, sources: list[Path]):
        """The frame over all ranks' pieces (VTK's parallel unstructured grid): the arrays'
        names and types, and the piece files."""

        def array(a, name):
            comps = f' NumberOfComponents="{a.shape[1]}"' if a.ndim == 2 else ""
            nm = f' Name="{name}"' if name else ""
            return f'<PDataArray type="{_VTK_TYPES[a.dtype]}"{nm}{comps}/>'

        st = [array(a, nm) for _, nm, a in self.static]
        pd = [array(a, nm) for nm, a in fields]
        text = (
            '<?xml version="1.0"?>\n'
            '<VTKFile type="PUnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
            '<PUnstructuredGrid GhostLevel="0">\n'
            f"<PPoints>{st[0]}</PPoints>\n<PCells>{''.join(st[1:])}</PCells>\n"
            f"<PPointData>{''.join(pd)}</PPointData>\n"
            + "".join(f'<Piece Source="{escape(src.as_posix())}"/>\n' for src in sources)
            + "</PUnstructuredGrid>\n</VTKFile>\n"
        )
        path.write_text(text, encoding="utf-8")

    def _write_pvd(self):
        rows = "\n".join(
            f'    <DataSet timestep="{t:.9e}" group="" part="0" file="{escape(f)}"/>' for t, f in self.frames
        )
        text = (
            '<?xml version="1.0"?>\n'
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n"
        )
        tmp = self.dir / f".{self.name}.pvd.tmp"
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(self.dir / f"{self.name}.pvd")
        self._pvd_at, self._pvd_frames = _time.monotonic(), len(self.frames)


def read_frame(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The points (N, 3) and point fields of a frame: a .vtu, or a .pvtu whose pieces (in
    node order) are joined."""
    import meshio

    path = Path(path)
    if path.suffix != ".pvtu":
        m = meshio.read(path)
        return m.points, dict(m.point_data)
    import xml.etree.ElementTree as ET

    pieces = [meshio.read(path.parent / p.get("Source")) for p in ET.parse(path).getroot().iter("Piece")]
    points = np.concatenate([m.points for m in pieces])
    fields = {k: np.concatenate([m.point_data[k] for m in pieces]) for k in pieces[0].point_data}
    return points, fields


def _past_float32(a: np.ndarray) -> bool:
    """Whether a finite value of `a` lies outside the Float32 range (its largest magnitude
    first: one pass over the array when, as in every run that does not diverge, none does)."""
    size = np.abs(a)
    if size.size == 0 or size.max() <= np.finfo(np.float32).max:
        return False
    return bool((size[np.isfinite(size)] > np.finfo(np.float32).max).any())


def _three_vectors(a: np.ndarray, dtype) -> np.ndarray:
    """(N, 2) or (N, 3) vectors as (N, 3) of `dtype`: ParaView wants 3-vectors (z = 0 in 2D)."""
    a = np.asarray(a)
    out = np.zeros((len(a), 3), dtype=dtype)
    out[:, : a.shape[1]] = a
    return out


def write_energy_csv(path: Path, history: np.ndarray):
    """Columns: step, time [s], kinetic, elastic, external work, dissipated by broken bonds and
    the balance error kinetic + elastic + dissipated - work [J] (zero up to the time-stepping
    and discretisation error)."""
    with _CsvFile(path) as f:
        w = csv.writer(f)
        w.writerow(
            ["step", "time_s", "kinetic_J", "elastic_J", "external_work_J", "dissipated_J", "balance_error_J"]
        )
        for step, t, ke, el, wext, diss in history:
            w.writerow(
                [
                    int(step),
                    f"{t:.9e}",
                    f"{ke:.9e}",
                    f"{el:.9e}",
                    f"{wext:.9e}",
                    f"{diss:.9e}",
                    f"{ke + el + diss - wext:.9e}",
                ]
            )


def write_tip_csv(path: Path, samples: list[tuple[float, list[tuple[float, float]]]]):
    """One row per tip per sample: time [s], tip number, x, y [m] (tips sorted by y, top first)."""
    with _CsvFile(path) as f:
        w = csv.writer(f)
        w.writerow(["time_s", "tip", "x_m", "y_m"])
        for t, tips in samples:
            for k, (x, y) in enumerate(tips):
                w.writerow([f"{t:.9e}", k, f"{x:.6e}", f"{y:.6e}"])


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (np.floating, np.integer)):
        return _clean(v.item())
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def write_pd_fraction_csv(path: Path, times, fractions):
    """time [s], share of PD nodes."""
    with _CsvFile(path) as f:
        f.write("time_s,pd_fraction\n")
        for t, fr in zip(times, fractions):
            f.write(f"{t:.9e},{fr:.6f}\n")


class _CsvFile(io.StringIO):
    """A text buffer that replaces `path` on a clean exit (see replace_text)."""

    def __init__(self, path: Path):
        super().__init__(newline="")
        self.path = path

    def __exit__(self, kind, *rest):
        if kind is None:
            replace_text(self.path, self.getvalue())
        return super().__exit__(kind, *rest)


def write_json(path: Path, data: dict):
    replace_text(path, json.dumps(_clean(data), indent=2) + "\n")
