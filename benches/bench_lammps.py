#!/usr/bin/env python3
"""Side by side: LAMMPS peri/pmb and Peripoint on the Ha & Bobaru case, in one invocation.

    python benches/bench_lammps.py                 # 64,000 nodes, 1,840 steps, mpirun -np 2
    python benches/bench_lammps.py --dx 1.0        # 4,000 nodes (a quick look)
    python benches/bench_lammps.py --3d            # the 3D plate: 200 x 80 x 4 = 64,000 nodes
    python benches/bench_lammps.py --3d --dx 1.0   # 100 x 40 x 2 = 8,000 nodes
    python benches/bench_lammps.py --no-install    # never call apt-get (CI)

Both sides run as whole processes, timed from outside, on the same number of cores (``--np``
MPI ranks against as many threads). LAMMPS runs a deck this script writes (`write_deck`): the
plate, notch, material, load and time step of the Peripoint case as particles at the cell
centres of its grid, each of volume dx^3, bonds to every particle closer than the cut-off
delta, the pre-notch as excluded pairs of atom types, the traction as the body
force sigma/dx on the outer rows, 25 ns steps, thermo lines every 184 steps and one final dump
(``--deck DIR`` runs the ``gen_hb.py`` and ``in.hb`` of DIR instead, to cross-check). Input
generation is not timed; the Peripoint process includes its own setup and all of its outputs.
LAMMPS has no no-fail rows: the loaded rows of its plate may break, Peripoint's may not
(``--lammps-no-fail pairs|partners`` gives them an atom type of their own whose bonds do not
break, a cross-check: peri/pmb cannot keep exactly Peripoint's set, see `NO_FAIL_MODES`). Its
partial volumes stop at the cut-off: LAMMPS PERI weighs a bond of length r within dx/2 of the
cut-off by (delta + dx/2 - r)/dx (``vfrac_scale`` in pair_peri_pmb.cpp, dx from ``lattice sc``),
Peripoint's rule (Ha & Bobaru 2010) too, but its neighbour list has no bond longer than delta,
where Peripoint keeps those up to delta + dx/2 (weights below 1/2). That is what sets the 3D
plates apart (issue 22): in 3D the bench runs Peripoint once more with LAMMPS' bond set
(``discretization.bonds_past_horizon = false``: no bond longer than delta, the weights inside
unchanged), the like-for-like run, and prints the case's own run beside it.

- 2D (default): ``examples/ha_bobaru_2010.toml``, one layer of particles of thickness h = dx
  with the plane-stress constants c = 9E/(pi h delta^3), s0 = sqrt(4 pi G0 / (9 E delta)).
- 3D (``--3d``): ``examples/ha_bobaru_2010_3d_coarse.toml``, the plate 100 x 40 x T mm (T from
  its geometry.z) with the notch through the thickness, dx = 0.5 mm and delta = 2 mm by
  default, and the 3D constants of bond-based PD (nu = 1/4, Silling & Askari 2005):
  K = E/(3(1 - 2 nu)) = 2E/3, c = 18K/(pi delta^4), s0 = sqrt(5 G0 / (9 K delta)).

Peripoint runs twice: with the case's own outputs (VTU frames, damage.png, crack tips every 10
steps, energy every 20), and with outputs matched to the LAMMPS deck (``output.frames = 1``, no
PNG, tips and energy every 184 steps). Prints the wall times, the ratios (LAMMPS' whole process
over Peripoint's, for each build and against the faster of the two), and each side's crack:
branching point and tips, read from the damage field with the same analysis
(``peripoint.crack``), in 3D on each (x, y) column's largest damage through the thickness as
Peripoint measures it (`Grid.through_thickness`). Writes them to
benches/results/bench_lammps.json, or bench_lammps_3d.json for --3d (``_results``: at the
default spacing, or with --results DIR).

The branching time (3D): one more LAMMPS run, of the faster build, dumps the ids of the
particles whose damage exceeds the threshold every ``--damage-every`` K steps (default 10, as
Peripoint's ``output.tip_every``, which is set to K in its own-output run); each column's first
sample over it, then ``crack.branching_time``, is what Peripoint's runner does with its samples.
The timed LAMMPS runs are the plain deck; the dumped run's wall time against its build's plain
run is the dumps' cost, printed. Peripoint with LAMMPS' bond set - LAMMPS in branching x and
time is held against issue 22's acceptance (within 3 mm and 3 us); the case's own run (bonds to
delta + dx/2) - LAMMPS is printed too. Peripoint's 2D plane-stress run at the same dx
and delta shows what the third dimension changes (nu = 1/4 against 1/3, a plate of finite
thickness with free faces).

Installs LAMMPS from Debian (``apt-get install -y lammps``) when ``lmp`` is missing, unless
``--no-install``; without LAMMPS it runs the Peripoint side only and says so. The newest LAMMPS
that installs from the package index runs beside it: the ``lammps`` wheel with ``mpich`` for
its MPI library, in a virtual environment of its own (``$PERIPOINT_LAMMPS_VENV``, default
``~/.cache/peripoint/lammps-pip``; created with ``pip install lammps mpich`` unless
``--no-install``), on one rank with ``pair_style peri/pmb/omp`` on ``--np`` OpenMP threads
(``-sf omp -pk omp N``), the same deck.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import _results
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "examples" / "ha_bobaru_2010.toml"
CASE_3D = ROOT / "examples" / "ha_bobaru_2010_3d_coarse.toml"
DEFAULT_DX_MM = {2: 0.25, 3: 0.5}

# The benchmark, as the example cases have it (SI units; lengths of the plate in mm).
E, RHO, G0, SIGMA = 65e9, 2235.0, 204.0, 12e6
PLATE_MM, NOTCH_END_MM = (100.0, 40.0), 50.0
NOTCHES = [(0.0, 0.02, 0.05, 0.02)]  # m, as crack.analyse takes them
DT, STEPS, THERMO_EVERY = 25e-9, 1840, 184
THRESHOLD = 0.35  # output.damage_threshold's default: a node with more broken bonds is crack
# Issue 22, point 2: the 3D plate branches where and when LAMMPS' does, within these.
ACCEPT_X_MM, ACCEPT_T_US = 3.0, 3.0

# The LAMMPS input: `NAME.params` (written with the particles) holds the constants, the load
# and the excluded type pairs; `{dump}` adds the damage history of the branching time.
IN_HB = """\
# Ha & Bobaru (2010) crack branching in Duran 50 glass: LAMMPS PERI, pair peri/pmb
variable        nsteps index {steps}
variable        thermo_every index {thermo_every}
units           si
dimension       3
boundary        s s f
atom_style      peri
atom_modify     map array
include         ${{case}}.params
velocity        all set 0.0 0.0 0.0 sum no units box
fix             1 all nve
region          rtop block INF INF ${{ytop}} INF INF INF units box
region          rbot block INF INF INF ${{ybot}} INF INF units box
group           top region rtop
group           bot region rbot
fix             ftop top addforce 0.0 ${{bforce}} 0.0
fix             fbot bot addforce 0.0 ${{mbforce}} 0.0
compute         dmg all damage/atom
compute         dsum all reduce sum c_dmg
compute         dmax all reduce max c_dmg
{dump}variable        tus equal time*1e6
thermo_style    custom step v_tus c_dsum c_dmax cpu
thermo          ${{thermo_every}}
thermo_modify   norm no
timestep        ${{dt}}
run             ${{nsteps}}
write_dump      all custom ${{case}}_final.dump id type x y z c_dmg modify format float %.6g
"""

# Every K steps the particles over the threshold, id and damage only (a few thousand lines).
DAMAGE_DUMP = """\
dump            dhist all custom {every} ${{case}}_damage.dump id c_dmg
dump_modify     dhist thresh c_dmg > {threshold} format float %.3g
"""


@dataclass(frozen=True)
class Plate:
    """The particles of a deck: the cell centres of an nx x ny x nz grid of spacing dx over the
    plate, numbered (from 1) with z fastest, so that particle id's column is (id - 1) // nz.
    2D: one layer of thickness dx centred on z = 0; 3D: nz layers filling z in [0, T]."""

    dx_mm: float
    delta_mm: float
    thickness_mm: float | None = None  # None: the 2D layer

    @property
    def dim(self) -> int:
        return 2 if self.thickness_mm is None else 3

    @property
    def counts(self) -> tuple[int, int, int]:
        nx, ny = (round(side / self.dx_mm) for side in PLATE_MM)
        return nx, ny, 1 if self.thickness_mm is None else round(self.thickness_mm / self.dx_mm)

    @property
    def z_range_m(self) -> tuple[float, float]:
        dx = self.dx_mm * 1e-3
        return (-0.5 * dx, 0.5 * dx) if self.thickness_mm is None else (0.0, self.thickness_mm * 1e-3)

    def columns_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of the particle columns, in the order of the ids."""
        nx, ny, _ = self.counts
        i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        return (i.ravel() + 0.5) * self.dx_mm, (j.ravel() + 0.5) * self.dx_mm

    def layers_m(self) -> np.ndarray:
        nz = self.counts[2]
        return np.zeros(1) if self.thickness_mm is None else (np.arange(nz) + 0.5) * self.dx_mm * 1e-3

    def pmb_constants(self) -> tuple[float, float]:
        """Micromodulus c and critical stretch s0 of Peripoint's PMB material for this body
        (Silling & Askari 2005; plane stress with h = dx in 2D, nu = 1/4 in 3D)."""
        dx, delta = self.dx_mm * 1e-3, self.delta_mm * 1e-3
        if self.dim == 2:
            return 9 * E / (np.pi * dx * delta**3), np.sqrt(4 * np.pi * G0 / (9 * E * delta))
        bulk = 2 * E / 3  # K = E / (3 (1 - 2 nu)), nu = 1/4
        return 18 * bulk / (np.pi * delta**4), np.sqrt(5 * G0 / (9 * bulk * delta))

    def describe(self) -> str:
        if self.dim == 2:
            return f"Ha & Bobaru, dx = {self.dx_mm} mm, delta = {self.delta_mm} mm, {STEPS} steps"
        nx, ny, nz = self.counts
        return (
            f"Ha & Bobaru 3D, {PLATE_MM[0]:g} x {PLATE_MM[1]:g} x {self.thickness_mm:g} mm, dx = "
            f"{self.dx_mm} mm, delta = {self.delta_mm} mm, {nx} x {ny} x {nz} particles, {STEPS} steps"
        )


def notch_types(x: np.ndarray, y: np.ndarray, delta_mm: float) -> np.ndarray:
    """Atom types of the columns for the pre-notch: one of four (below/above the notch line,
    before/after its tip), and one of its own for each column within a horizon of the tip."""
    y_notch = PLATE_MM[1] / 2
    below, before = y < y_notch, x < NOTCH_END_MM
    types = np.where(below, np.where(before, 1, 3), np.where(before, 2, 4))
    near_tip = np.flatnonzero((np.abs(x - NOTCH_END_MM) < delta_mm) & (np.abs(y - y_notch) < delta_mm))
    types[near_tip] = 5 + np.arange(len(near_tip))
    return types


def excluded_type_pairs(points: np.ndarray, types: np.ndarray, delta_mm: float) -> tuple[list, int]:
    """The type pairs whose bonds all cross the notch, and the count of bonds kept.

    LAMMPS PERI bonds every pair of its neighbour list closer than the cut-off, and neighbour
    lists honour `neigh_modify exclude type`, so the notch is cut by excluding every type pair
    of bonds crossing it (in the (x, y) plane: the notch runs through the thickness). A type
    pair with bonds on both sides of that line would cut bonds it should not, and is an error."""
    from scipy.spatial import cKDTree

    x, y = points[:, 0], points[:, 1]
    y_notch = PLATE_MM[1] / 2
    below = y < y_notch
    pairs = cKDTree(points).query_pairs(r=delta_mm * (1 + 1e-6), output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    straddle = below[a] != below[b]
    t = np.where(straddle, (y_notch - y[a]) / np.where(straddle, y[b] - y[a], 1.0), 0.0)
    crosses = straddle & (x[a] + t * (x[b] - x[a]) <= NOTCH_END_MM + 1e-12)
    n_types = int(types.max())
    key = np.minimum(types[a], types[b]) * (n_types + 1) + np.maximum(types[a], types[b])
    cut, kept = np.unique(key[crosses]), np.unique(key[~crosses])
    mixed = np.intersect1d(cut, kept)
    if mixed.size:
        raise SystemExit(f"write_deck: {mixed.size} atom-type pairs have bonds on both sides of the notch")
    return [divmod(int(k), n_types + 1) for k in cut], int((~crosses).sum())


def _coord(v: float) -> str:
    return f"{v:.10g}" if v else "0.0"


# LAMMPS stand-ins for the case's no-fail rows (`write_deck`'s `no_fail`). peri/pmb breaks a bond
# i-j when its stretch exceeds min(s0[i], s0[j]), each particle's s0 being the largest
# s00[type i][type j] over its intact partners (alpha = 0). The loaded rows get a type of their
# own, and a huge s00 on
#   "pairs":    the pairs of two loaded-row particles: only bonds inside those rows never break
#               (fewer than Peripoint's rule, which keeps every bond with an end in them);
#   "partners": every pair with a loaded-row particle: then every particle within delta of the
#               rows has a huge s0, and a bond never breaks when both its ends are such
#               particles (more than Peripoint's rule).
NO_FAIL_MODES = ("pairs", "partners")
UNBREAKABLE_S00 = 1.0e6


def write_deck(
    work: Path, name: str, plate: Plate, damage_every: int | None = None, no_fail: str | None = None
) -> dict:
    """The LAMMPS deck of `plate` in `work`: `in.hb`, `NAME.data` (the particles) and
    `NAME.params` (constants, load, pre-notch); returns its counts. `damage_every` adds the
    dump of the damage history (`DAMAGE_DUMP`); `no_fail` (one of `NO_FAIL_MODES`) makes the
    loaded rows unbreakable."""
    dx, delta = plate.dx_mm * 1e-3, plate.delta_mm * 1e-3
    nz = plate.counts[2]
    xc, yc = plate.columns_mm()
    column_types = notch_types(xc, yc, plate.delta_mm)
    if no_fail is not None:
        if no_fail not in NO_FAIL_MODES:
            raise ValueError(f"no_fail: {no_fail!r} is not one of {NO_FAIL_MODES}")
        loaded = (yc < plate.dx_mm) | (yc > PLATE_MM[1] - plate.dx_mm)  # the rows the load acts on
        column_types[loaded] = column_types.max() + 1
    types = np.repeat(column_types, nz)
    x, y = np.repeat(xc, nz), np.repeat(yc, nz)
    z = np.tile(plate.layers_m(), len(xc))
    excluded, bonds = excluded_type_pairs(np.column_stack([x, y, z * 1e3]), types, plate.delta_mm)

    c, s0 = plate.pmb_constants()
    nf = int(types.max())  # the loaded rows' type, with no_fail
    cutoff = delta * (1 + 1e-6)  # the axis neighbours at exactly delta are in
    vol = dx**3
    width, height = PLATE_MM[0] * 1e-3, PLATE_MM[1] * 1e-3
    zlo, zhi = plate.z_range_m
    atoms = "".join(
        f"{k + 1} {types[k]} {vol:.10g} {RHO:g} {_coord(x[k] * 1e-3)} {_coord(y[k] * 1e-3)} {_coord(z[k])}\n"
        for k in range(len(x))
    )
    body = "" if plate.dim == 2 else f", {plate.thickness_mm:g} mm thick"
    (work / f"{name}.data").write_text(
        f"LAMMPS data: Ha & Bobaru crack branching, dx = {plate.dx_mm} mm, delta = {plate.delta_mm} mm{body}\n\n"
        f"{len(x)} atoms\n{int(types.max())} atom types\n\n"
        f"0.0 {width:.9g} xlo xhi\n0.0 {height:.9g} ylo yhi\n{zlo:.9g} {zhi:.9g} zlo zhi\n\n"
        f"Atoms # peri\n\n{atoms}"
    )
    params = [
        f"read_data       {name}.data",
        f"lattice         sc {dx:.10g}",
        f"variable        dt equal {DT:.10g}",
        f"variable        bforce equal {SIGMA / dx:.10g}",
        f"variable        mbforce equal {-SIGMA / dx:.10g}",
        f"variable        ytop equal {height - dx:.10g}",
        f"variable        ybot equal {dx:.10g}",
        "pair_style      peri/pmb",
        f"pair_coeff      * * {c:.10g} {cutoff:.10g} {s0:.10g} 0.0",
        *(
            [f"pair_coeff      {nf} {nf} {c:.10g} {cutoff:.10g} {UNBREAKABLE_S00:g} 0.0"]
            if no_fail == "pairs"
            else [f"pair_coeff      * {nf} {c:.10g} {cutoff:.10g} {UNBREAKABLE_S00:g} 0.0"]
            if no_fail == "partners"
            else []
        ),
        f"neighbor        {0.5 * dx:.10g} bin",
        *(f"neigh_modify    exclude type {ti} {tj}" for ti, tj in excluded),
    ]
    (work / f"{name}.params").write_text("\n".join(params) + "\n")
    dump = "" if damage_every is None else DAMAGE_DUMP.format(every=damage_every, threshold=THRESHOLD)
    (work / "in.hb").write_text(IN_HB.format(steps=STEPS, thermo_every=THERMO_EVERY, dump=dump))
    return {"particles": len(x), "bonds": bonds, "excluded_type_pairs": len(excluded)}


def find_lammps(install: bool) -> str | None:
    lmp = shutil.which("lmp")
    if lmp or not install:
        return lmp
    print("lmp not found: apt-get install -y lammps (Debian's build has the PERI package)")
    r = subprocess.run(["apt-get", "install", "-y", "lammps"], capture_output=True, text=True)
    if r.returncode != 0:
        print(f"  apt-get failed ({r.returncode}): {r.stderr.strip().splitlines()[-1:]}")
    return shutil.which("lmp")


def find_pip_lammps(install: bool) -> tuple[str, dict] | None:
    """The `lmp` of the pip `lammps` wheel in its own virtual environment, and the environment
    it runs with (mpich's libraries on the loader path); None when absent and not installed."""
    venv = Path(os.environ.get("PERIPOINT_LAMMPS_VENV", Path.home() / ".cache" / "peripoint" / "lammps-pip"))
    lmp = venv / "bin" / "lmp"
    if not lmp.is_file() and install:
        print(f"pip LAMMPS not found: python -m venv {venv} && pip install lammps mpich")
        try:
            subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True)
            subprocess.run(
                [str(venv / "bin" / "pip"), "install", "-q", "lammps", "mpich"],
                check=True,
                capture_output=True,
            )
        except (OSError, subprocess.CalledProcessError) as e:
            print(f"  installing failed: {e}")
    if not lmp.is_file():
        return None
    env = {**os.environ, "LD_LIBRARY_PATH": f"{venv / 'lib'}:{os.environ.get('LD_LIBRARY_PATH', '')}"}
    return str(lmp), env


def lammps_version(lmp: str, env: dict | None = None) -> str:
    """The version line `lmp -h` prints ("Large-scale Atomic/Molecular ... - 22 Jul 2025")."""
    r = subprocess.run([lmp, "-h"], capture_output=True, text=True, env=env)
    line = next((x for x in r.stdout.splitlines() if x.startswith("Large-scale")), "")
    return line.split(" - ", 1)[-1].strip() or "unknown"


def timed(cmd: list[str], cwd: Path | None = None, env: dict | None = None) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{cmd[0]} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    return wall


def crack_of(
    plate: Plate,
    damage: np.ndarray,
    first_step: np.ndarray | None = None,
    positions: np.ndarray | None = None,
) -> dict:
    """Branching point and tips of a LAMMPS damage field (per particle, in id order), read as
    Peripoint's runner reads its own: on each column's largest damage through the thickness,
    at the columns' reference positions (or `positions`), with ``crack.analyse``; and, given
    each particle's first sampled step over the threshold (`first_damage_steps`), the branching
    time of ``crack.branching_time`` (each column's first sample over it, the final state
    counting as a sample at the last step, and the nodes within a spacing of the notch left
    out, as the runner's ``crack_nodes`` mask does)."""
    from peripoint import crack

    spacing, horizon = plate.dx_mm * 1e-3, plate.delta_mm * 1e-3
    nz = plate.counts[2]
    if positions is None:
        positions = np.column_stack(plate.columns_mm()) * 1e-3
    column = damage.reshape(-1, nz).max(axis=1)
    state = crack.analyse(positions, column, THRESHOLD, spacing, NOTCHES, 2.0 * horizon)
    figures = {
        "branching_x_mm": None if state.branch_point is None else 1e3 * state.branch_point[0],
        "tips_mm": [[round(1e3 * x, 1), round(1e3 * y, 1)] for x, y in state.tips],
    }
    if first_step is not None:
        first = first_step.reshape(-1, nz).min(axis=1)
        first[column > THRESHOLD] = np.minimum(first[column > THRESHOLD], STEPS)
        first[~crack.clear_of_notches(positions, spacing, NOTCHES)] = np.inf
        t = crack.branching_time(positions, first * DT, state, spacing)
        figures["branching_time_us"] = None if t is None else 1e6 * t
    return figures


def read_lammps_dump(path: Path, plate: Plate, initial: Path) -> tuple[np.ndarray, np.ndarray]:
    """The final (x, y) and the damage of `write_dump ... id type x y z c_dmg`, in id order.
    The ids must be this grid's: the particles of the run's data file `initial` (`read_data`,
    atom style peri: id type volume density x y z) lie at the grid's points, in id order, to
    a thousandth of a spacing. The final positions are not checked against the grid: where
    the loaded rows break off (LAMMPS has no no-fail rows), parts of the plate move by more
    than a spacing."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("ITEM: ATOMS")) + 1
    data = np.loadtxt(lines[start:])
    data = data[np.argsort(data[:, 0])]
    nz = plate.counts[2]
    xc, yc = plate.columns_mm()
    ref = np.column_stack([np.repeat(xc, nz), np.repeat(yc, nz)]) * 1e-3
    at = initial_positions(initial)
    if len(data) != len(ref) or len(at) != len(ref) or np.abs(at - ref).max() > 1e-6 * plate.dx_mm:
        raise SystemExit(f"{path.name}: its particles are not the {plate.counts} grid of this bench")
    return data[:, 2:4], data[:, 5]


def initial_positions(path: Path) -> np.ndarray:
    """The (x, y) of a LAMMPS data file's Atoms section (atom style peri), in id order."""
    lines = path.read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("Atoms")) + 1
    rows = []
    for line in lines[first:]:
        if not line.strip():
            if rows:
                break
            continue
        if line[0].isalpha() or line[0] == "#":  # the next section, or a comment
            break
        rows.append(line.split()[:6])
    atoms = np.array(rows, dtype=float)
    return atoms[np.argsort(atoms[:, 0])][:, 4:6]


def first_damage_steps(path: Path, particles: int) -> np.ndarray:
    """Per particle (id order) the first step of the damage dump (`DAMAGE_DUMP`, which holds
    only the particles over the threshold) that holds it; inf if none does. Damage never
    decreases, so that is the first sample over the threshold."""
    first = np.full(particles, np.inf)
    lines = path.read_text().splitlines()
    k = 0
    # A snapshot: ITEM: TIMESTEP, step, ITEM: NUMBER OF ATOMS, n, ITEM: BOX BOUNDS and its three
    # lines, ITEM: ATOMS id c_dmg, then n rows.
    while k < len(lines):
        step, n = int(lines[k + 1]), int(lines[k + 3])
        rows = lines[k + 9 : k + 9 + n]
        ids = np.array([int(row.split(maxsplit=1)[0]) for row in rows], dtype=np.int64) - 1
        first[ids] = np.minimum(first[ids], step)
        k += 9 + n
    return first


def run_lammps(
    lmp: str,
    deck: Path | None,
    work: Path,
    plate: Plate,
    ranks: int,
    omp_env: dict | None = None,
    omp_threads: int = 1,
    damage_every: int | None = None,
    no_fail: str | None = None,
) -> dict:
    """One LAMMPS run of the deck: on `ranks` MPI ranks, or with `omp_env` (the pip build) on
    one rank with the OpenMP pair style on `omp_threads` threads; with the damage history
    every `damage_every` steps (and the branching time from it) when given."""
    name = f"hb_dx{plate.dx_mm:g}"
    if deck is None:
        write_deck(work, name, plate, damage_every, no_fail)
    else:
        for f in ("gen_hb.py", "in.hb"):
            shutil.copy(deck / f, work / f)
        subprocess.run(
            [
                sys.executable,
                "gen_hb.py",
                "--dx",
                str(plate.dx_mm),
                "--delta",
                str(plate.delta_mm),
                "--name",
                name,
            ],
            cwd=work,
            check=True,
            capture_output=True,
        )
    cmd = [lmp, "-in", "in.hb", "-var", "case", name, "-log", "log.lammps", "-screen", "none"]
    if omp_env is not None:
        cmd += ["-sf", "omp", "-pk", "omp", str(omp_threads)]
        omp_env = {**omp_env, "OMP_NUM_THREADS": str(omp_threads)}
    elif ranks > 1:
        cmd = [mpirun_of(lmp), "--allow-run-as-root", "--oversubscribe", "-np", str(ranks), *cmd]
    wall = timed(cmd, cwd=work, env=omp_env)
    final, dmg = read_lammps_dump(work / f"{name}_final.dump", plate, work / f"{name}.data")
    first = None if damage_every is None else first_damage_steps(work / f"{name}_damage.dump", len(dmg))
    # The 2D bench reads its crack at the final positions (its committed results are read so;
    # they differ from the reference positions by a few micrometres).
    positions = final if plate.dim == 2 else None
    return {"wall_s": wall, "particles": len(dmg), **crack_of(plate, dmg, first, positions)}


# LAMMPS' bond set in Peripoint: no bond longer than delta (the bonds within dx/2 inside it keep
# the weights of the partial-volume rule, as vfrac_scale gives them in LAMMPS).
LAMMPS_BONDS = "discretization.bonds_past_horizon=false"

# Outputs like the LAMMPS deck's: thermo every 184 steps and the final state.
MATCHED_OUTPUT = [
    "output.frames=1",
    "output.damage_png=false",
    "output.tip_every=184",
    "output.energy_every=184",
]


def run_peripoint(
    case: Path, work: Path, plate: Plate, threads: int, extra: list[str], with_time: bool = False
) -> dict:
    """One Peripoint process on `case` at the plate's spacing and horizon; its figures from
    summary.json (the branching time too when `with_time`)."""
    out = work / "peripoint"
    cmd = [sys.executable, "-m", "peripoint.cli", "run", str(case), "--out", str(out), "--quiet"]
    for setting in extra:
        cmd += ["--set", setting]
    cmd += ["--set", f"discretization.spacing={plate.dx_mm * 1e-3!r}"]
    cmd += ["--set", f"discretization.horizon={plate.delta_mm * 1e-3!r}"]
    cmd += ["--set", f"run.threads={threads}"]
    wall = timed(cmd)
    s = json.loads((out / "summary.json").read_text())
    tips = s.get("tips_final") or []
    figures = {
        "wall_s": wall,
        "loop_s": s["loop_time_s"],
        "nodes": s["nodes"],
        "branching_x_mm": None if s["branching_x_m"] is None else 1e3 * s["branching_x_m"],
        "tips_mm": [[round(1e3 * x, 1), round(1e3 * y, 1)] for x, y in tips],
    }
    if with_time:
        t = s["branching_time_s"]
        figures["branching_time_us"] = None if t is None else 1e6 * t
    return figures


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--3d", dest="three_d", action="store_true", help=f"the 3D plate ({CASE_3D.name})")
    p.add_argument(
        "--dx", type=float, default=None, help="grid spacing [mm] (default 0.25, in 3D 0.5: 64,000 nodes)"
    )
    p.add_argument("--delta", type=float, default=None, help="horizon [mm] (default 4 spacings)")
    p.add_argument("--np", type=int, default=2, help="MPI ranks of LAMMPS = Peripoint threads (default 2)")
    p.add_argument("--repeat", type=int, default=1, help="runs of each side (median)")
    p.add_argument("--no-install", action="store_true", help="do not apt-get LAMMPS when missing")
    p.add_argument(
        "--deck",
        type=Path,
        default=None,
        help="a folder with a gen_hb.py and an in.hb to run instead of the bench's own deck (2D)",
    )
    p.add_argument(
        "--damage-every",
        type=int,
        default=None,
        metavar="K",
        help="3D: steps between the damage samples of the branching time, LAMMPS' dumps and "
        "Peripoint's output.tip_every (default 10; 0: no LAMMPS branching time)",
    )
    p.add_argument(
        "--lammps-no-fail",
        choices=NO_FAIL_MODES,
        default=None,
        help="make LAMMPS' loaded rows unbreakable, as the case's no-fail rows (a cross-check; "
        "see NO_FAIL_MODES: 'pairs' keeps fewer bonds than Peripoint's rule, 'partners' more)",
    )
    _results.add_arguments(p)
    a = p.parse_args()
    dim = 3 if a.three_d else 2
    if a.dx is None:
        a.dx = DEFAULT_DX_MM[dim]
    if a.delta is None:
        a.delta = 4.0 * a.dx
    if dim == 2 and a.damage_every is not None:
        p.error("--damage-every is for --3d (the 2D bench measures no LAMMPS branching time)")
    if dim == 3 and a.deck is not None:
        p.error("--deck runs a 2D gen_hb.py: leave it out with --3d")
    if a.deck is not None and a.lammps_no_fail is not None:
        p.error("--lammps-no-fail writes the bench's own deck: leave out --deck")
    if a.damage_every is None:
        a.damage_every = 10
    if a.damage_every < 0:
        p.error("--damage-every: a step count, 0 for none")
    return a


def thickness_mm(case: Path, dx_mm: float) -> float:
    """The plate's thickness (geometry.z of `case`), a whole number of spacings."""
    z0, z1 = tomllib.loads(case.read_text())["geometry"]["z"]
    thick = 1e3 * (z1 - z0)
    if abs(thick / dx_mm - round(thick / dx_mm)) > 1e-9 or round(thick / dx_mm) < 1:
        raise SystemExit(
            f"--dx {dx_mm}: the thickness {thick:g} mm of {case.name} is not a whole number of spacings"
        )
    return thick


def mpirun_of(lmp: str) -> str | None:
    """The launcher of the MPI that `lmp` was built with: the `mpirun` beside it (Debian's,
    Open MPI's), not the first on PATH, which may be another MPI's (the `mpich` package's of
    the `[mpi]` extra, whose Hydra takes none of Open MPI's options)."""
    beside = Path(lmp).resolve().parent / "mpirun"
    return str(beside) if beside.exists() else shutil.which("mpirun")


def find_builds(a: argparse.Namespace) -> tuple[str | None, int, tuple[str, dict] | None]:
    """Debian's `lmp` (None without it), its rank count, and the pip build (None without it)."""
    lmp = find_lammps(not a.no_install)
    if lmp and a.deck is not None and not all((a.deck / f).is_file() for f in ("gen_hb.py", "in.hb")):
        print(f"the LAMMPS deck is not in {a.deck} (gen_hb.py, in.hb): give --deck")
        lmp = None
    ranks = a.np
    if lmp and a.np > 1 and not mpirun_of(lmp):
        print("mpirun not found: LAMMPS runs on one rank")
        ranks = 1
    return lmp, ranks, find_pip_lammps(not a.no_install)


def median(runs: list[dict]) -> dict:
    best = sorted(runs, key=lambda s: s["wall_s"])[len(runs) // 2]
    return {**best, "walls_s": [round(s["wall_s"], 2) for s in runs]}


def own_outputs(a: argparse.Namespace) -> list[str]:
    """The settings of Peripoint's own-output runs: the case's, but in 3D the crack sampled
    every K steps, as LAMMPS' damage dumps are (the branching times then have one resolution)."""
    return [f"output.tip_every={a.damage_every}"] if a.three_d and a.damage_every else []


def main() -> int:
    a = parse_args()
    plate = Plate(a.dx, a.delta, thickness_mm(CASE_3D, a.dx) if a.three_d else None)
    case = CASE_3D if a.three_d else CASE
    own = own_outputs(a)
    lmp, ranks, pip_lammps = find_builds(a)
    rows: dict[str, list[dict]] = {"lammps": [], "lammps_pip": [], "peripoint": [], "peripoint_matched": []}
    with tempfile.TemporaryDirectory() as tmp:

        def folder(label: str) -> Path:
            work = Path(tmp) / label
            work.mkdir()
            return work

        for r in range(a.repeat):
            if lmp:
                rows["lammps"].append(
                    run_lammps(lmp, a.deck, folder(f"lammps{r}"), plate, ranks, no_fail=a.lammps_no_fail)
                )
            if pip_lammps:
                pip_lmp, env = pip_lammps
                work = folder(f"lammps_pip{r}")
                rows["lammps_pip"].append(
                    run_lammps(pip_lmp, a.deck, work, plate, 1, env, a.np, no_fail=a.lammps_no_fail)
                )
            for side, extra in (("peripoint", own), ("peripoint_matched", MATCHED_OUTPUT)):
                rows[side].append(run_peripoint(case, folder(f"{side}{r}"), plate, a.np, extra, a.three_d))
        med = {side: median(runs) for side, runs in rows.items() if runs}
        if pip_lammps:
            med["lammps_pip"]["version"] = lammps_version(*pip_lammps)
        result = report_speed(a, plate, med, ranks)
        if a.three_d:
            report_3d(a, plate, result, lmp, ranks, pip_lammps, folder)
    full = a.dx == DEFAULT_DX_MM[plate.dim] and a.delta == 4.0 * DEFAULT_DX_MM[plate.dim]
    size = f"{result['peripoint']['nodes']:,} nodes, 1,840 steps, median of {a.repeat}"
    bench = "bench_lammps_3d" if a.three_d else "bench_lammps"
    _results.write(a, _results.header(bench, a.np, size, full), result)
    return 0


def crack_line(side: dict) -> str:
    t = f", t = {fmt(side['branching_time_us'])} us" if "branching_time_us" in side else ""
    return f"  crack            branching x = {fmt(side['branching_x_mm'])} mm{t}, tips {side['tips_mm']}"


def report_speed(a: argparse.Namespace, plate: Plate, med: dict, ranks: int) -> dict:
    """Print each side's wall time and crack and the ratios; return them as the figures."""
    pp, pm = med["peripoint"], med["peripoint_matched"]
    print(f"case               {plate.describe()}")
    result = {
        "dx_mm": a.dx,
        "delta_mm": a.delta,
        "steps": STEPS,
        "cores": a.np,
        "lammps_ranks": ranks if "lammps" in med else None,
        "lammps_deck": "benches/bench_lammps.py" if a.deck is None else str(a.deck),
        "repeat": a.repeat,
        "peripoint": pp,
        "peripoint_matched": pm,
    }
    print(
        f"Peripoint          {pp['wall_s']:.2f} s whole process, the case's outputs ({a.np} threads, {pp['nodes']} nodes; "
        f"loop {pp['loop_s']:.2f} s; runs {pp['walls_s']})"
    )
    print(
        f"Peripoint          {pm['wall_s']:.2f} s whole process, outputs as the LAMMPS deck's "
        f"(loop {pm['loop_s']:.2f} s; runs {pm['walls_s']})"
    )
    print(crack_line(pp))
    if "lammps" in med:
        lm = result["lammps"] = med["lammps"]
        result["ratio"] = lm["wall_s"] / pp["wall_s"]
        result["ratio_matched_output"] = lm["wall_s"] / pm["wall_s"]
        print(
            f"LAMMPS peri/pmb    {lm['wall_s']:.2f} s whole process (mpirun -np {ranks}, "
            f"{lm['particles']} particles; runs {lm['walls_s']})"
        )
        print(crack_line(lm))
        print(
            f"ratio              Peripoint is {result['ratio']:.1f}x faster with its own outputs, "
            f"{result['ratio_matched_output']:.1f}x with matched outputs (whole process against whole process)"
        )
    else:
        print("LAMMPS             not available (install it: apt-get install -y lammps); no ratio")
    if "lammps_pip" in med:
        lp = result["lammps_pip"] = med["lammps_pip"]
        result["ratio_pip"] = lp["wall_s"] / pp["wall_s"]
        print(
            f"LAMMPS (pip)       {lp['wall_s']:.2f} s whole process ({lp['version']}, peri/pmb/omp on "
            f"{a.np} threads, {lp['particles']} particles; runs {lp['walls_s']})"
        )
        print(crack_line(lp))
        print(f"ratio (pip)        Peripoint is {result['ratio_pip']:.1f}x faster with its own outputs")
    else:
        print("LAMMPS (pip)       not available (pip install lammps mpich in $PERIPOINT_LAMMPS_VENV)")
    walls = [result[k]["wall_s"] for k in ("lammps", "lammps_pip") if k in result]
    if walls:
        result["ratio_fastest_lammps"] = min(walls) / pp["wall_s"]
        print(
            f"ratio (fastest)    Peripoint is {result['ratio_fastest_lammps']:.1f}x faster than the faster LAMMPS"
        )
    return result


def branching_difference(a: dict, b: dict) -> dict:
    """a - b in branching x [mm] and time [us] (None where either lacks it)."""
    return {k: diff(a[k], b[k]) for k in ("branching_x_mm", "branching_time_us")}


def report_3d(a, plate: Plate, result: dict, lmp, ranks: int, pip_lammps, folder) -> None:
    """The 3D figures beside the speed: LAMMPS' branching time from one more run with the
    damage history, Peripoint - LAMMPS against issue 22's acceptance, and Peripoint's 2D
    plane-stress run at the same dx and delta."""
    result["thickness_mm"] = plate.thickness_mm
    result["grid"] = list(plate.counts)
    result["damage_every_steps"] = a.damage_every or None
    pp = result["peripoint"]
    # Like for like: the case with LAMMPS' bond set (no bond longer than delta), own outputs.
    same = run_peripoint(
        CASE_3D, folder("peripoint_lammps_bonds"), plate, a.np, [*own_outputs(a), LAMMPS_BONDS], True
    )
    result["peripoint_lammps_bonds"] = same
    print(
        f"Peripoint, LAMMPS' bonds  {same['wall_s']:.2f} s whole process, the case with {LAMMPS_BONDS} "
        f"({same['nodes']} nodes)"
    )
    print(crack_line(same))
    history = lammps_history(a, plate, result, lmp, ranks, pip_lammps, folder)
    if history is not None:
        result["lammps_damage_history"] = history
        result["acceptance"] = acceptance(same, history)
        result["case_bonds_minus_lammps"] = branching_difference(pp, history)
        d = result["case_bonds_minus_lammps"]
        print(
            f"  the case's bonds Peripoint (bonds to delta + dx/2) - LAMMPS branching x "
            f"{signed(d['branching_x_mm'])} mm, t {signed(d['branching_time_us'])} us"
        )
    two_d = run_peripoint(CASE, folder("peripoint_2d"), Plate(a.dx, a.delta), a.np, own_outputs(a), True)
    result["peripoint_2d"] = two_d
    result["difference_3d_minus_2d"] = branching_difference(pp, two_d)
    d = result["difference_3d_minus_2d"]
    print(
        f"Peripoint 2D       {two_d['wall_s']:.2f} s whole process, plane stress at the same dx and delta "
        f"({two_d['nodes']} nodes, {CASE.name})"
    )
    print(crack_line(two_d))
    print(
        f"3D - 2D            branching x {signed(d['branching_x_mm'])} mm, t {signed(d['branching_time_us'])} us"
    )
    print(
        f"  what differs     3D: nu = 1/4 (2D plane stress: 1/3) and its constants, a plate "
        f"{plate.thickness_mm:g} mm thick with free front and back faces (bonds cut by them, "
        f"a thickness of {plate.counts[2]} particles), the crack read on each column's largest damage"
    )
    no_fail = (
        f"its loaded rows unbreakable (--lammps-no-fail {a.lammps_no_fail})"
        if a.lammps_no_fail
        else "no no-fail rows (its loaded rows may break)"
    )
    print(
        f"  not modelled     LAMMPS has {no_fail}; the acceptance holds Peripoint with LAMMPS' bond "
        "set against it (the case's own bonds reach delta + dx/2)"
    )


def lammps_history(a, plate: Plate, result: dict, lmp, ranks: int, pip_lammps, folder) -> dict | None:
    """One run of the faster LAMMPS build with the damage dumped every K steps: its branching
    time, and its wall time against its build's plain run (what the dumps cost)."""
    builds = [k for k in ("lammps", "lammps_pip") if k in result]
    if not a.damage_every or not builds:
        print("LAMMPS + damage    no run (no LAMMPS, or --damage-every 0): no LAMMPS branching time")
        return None
    build = min(builds, key=lambda k: result[k]["wall_s"])
    work = folder("lammps_history")
    if build == "lammps":
        run = run_lammps(lmp, None, work, plate, ranks, damage_every=a.damage_every, no_fail=a.lammps_no_fail)
    else:
        run = run_lammps(
            pip_lammps[0], None, work, plate, 1, pip_lammps[1], a.np, a.damage_every, a.lammps_no_fail
        )
    run = {"build": build, "every_steps": a.damage_every, **run}
    run["dump_cost_s"] = run["wall_s"] - result[build]["wall_s"]
    label = "Debian, mpirun" if build == "lammps" else "pip, peri/pmb/omp"
    print(
        f"LAMMPS + damage    {run['wall_s']:.2f} s whole process ({label}; ids over damage {THRESHOLD} "
        f"every {a.damage_every} steps = {1e6 * a.damage_every * DT:g} us; the dumps cost "
        f"{run['dump_cost_s']:+.2f} s over its plain run)"
    )
    print(crack_line(run))
    return run


def acceptance(pp: dict, lm: dict) -> dict:
    """Issue 22, point 2: Peripoint's 3D plate branches within 3 mm and 3 us of LAMMPS' (`pp`:
    the run with LAMMPS' bond set, the like-for-like comparison)."""
    dx_mm = diff(pp["branching_x_mm"], lm["branching_x_mm"])
    dt_us = diff(pp["branching_time_us"], lm["branching_time_us"])
    x_met = dx_mm is not None and abs(dx_mm) <= ACCEPT_X_MM
    t_met = dt_us is not None and abs(dt_us) <= ACCEPT_T_US
    verdict = {True: "met", False: "not met"}
    print(
        f"Peripoint (LAMMPS' bonds) - LAMMPS branching x {signed(dx_mm)} mm (within {ACCEPT_X_MM:g} mm: {verdict[x_met]}), "
        f"t {signed(dt_us)} us (within {ACCEPT_T_US:g} us: {verdict[t_met]}); "
        f"issue 22 point 2 {verdict[x_met and t_met]}"
    )
    return {
        "branching_x_mm": dx_mm,
        "branching_time_us": dt_us,
        "within_x_mm": ACCEPT_X_MM,
        "within_time_us": ACCEPT_T_US,
        "x_met": x_met,
        "time_met": t_met,
        "met": x_met and t_met,
    }


def diff(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def signed(v) -> str:
    return "none" if v is None else f"{v:+.1f}"


def fmt(v) -> str:
    return "none" if v is None else f"{v:.1f}"


if __name__ == "__main__":
    sys.exit(main())
