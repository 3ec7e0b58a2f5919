"""Run output: a ParaView series (one .vtu per frame and a .pvd index), CSV time series and
summary.json. Frames are point clouds (VTK_VERTEX cells) with point data, written by meshio."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np


class VtuSeries:
    """Writes frames `<name>_NNNN.vtu` and keeps `<name>.pvd` valid after every frame, so a run
    stopped early still leaves an openable series."""

    def __init__(self, out_dir: Path, name: str, positions: np.ndarray, node_kind: np.ndarray):
        self.dir = out_dir
        self.name = name
        self.points = np.column_stack([positions, np.zeros(len(positions))])
        self.cells = [("vertex", np.arange(len(positions), dtype=np.int64)[:, None])]
        self.node_kind = node_kind.astype(np.int32)
        self.frames: list[tuple[float, str]] = []

    def write(self, time: float, displacement: np.ndarray, velocity: np.ndarray, damage: np.ndarray):
        fname = f"{self.name}_{len(self.frames):04d}.vtu"
        pad = lambda a: np.column_stack([a, np.zeros(len(a))])  # noqa: E731 - ParaView wants 3-vectors
        mesh = meshio.Mesh(
            self.points,
            self.cells,
            point_data={
                "displacement": pad(displacement),
                "velocity": pad(velocity),
                "damage": damage,
                "node_kind": self.node_kind,
            },
        )
        meshio.write(self.dir / fname, mesh, file_format="vtu", binary=True, compression=None)
        self.frames.append((time, fname))
        self._write_pvd()

    def _write_pvd(self):
        rows = "\n".join(
            f'    <DataSet timestep="{t:.9e}" group="" part="0" file={quoteattr(f)}/>' for t, f in self.frames
        )
        text = (
            '<?xml version="1.0"?>\n'
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n"
        )
        tmp = self.dir / f".{self.name}.pvd.tmp"
        tmp.write_text(text)
        tmp.replace(self.dir / f"{self.name}.pvd")


def write_energy_csv(path: Path, history: np.ndarray):
    """Columns: step, time [s], kinetic, elastic, external work, balance error [J]."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "time_s", "kinetic_J", "elastic_J", "external_work_J", "balance_error_J"])
        for step, t, ke, el, wext in history:
            w.writerow([int(step), f"{t:.9e}", f"{ke:.9e}", f"{el:.9e}", f"{wext:.9e}", f"{ke + el - wext:.9e}"])


def write_tip_csv(path: Path, samples: list[tuple[float, list[tuple[float, float]]]]):
    """One row per tip per sample: time [s], tip number, x, y [m] (tips sorted by y, top first)."""
    with open(path, "w", newline="") as f:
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


def write_json(path: Path, data: dict):
    path.write_text(json.dumps(_clean(data), indent=2) + "\n")
