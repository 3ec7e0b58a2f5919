#!/usr/bin/env python3
"""Side by side: LAMMPS peri/pmb and Peripoint on the Ha & Bobaru case, in one invocation.

    python benches/bench_lammps.py                 # 64,000 nodes, 1,840 steps, mpirun -np 2
    python benches/bench_lammps.py --dx 1.0        # 4,000 nodes (a quick look)
    python benches/bench_lammps.py --no-install    # never call apt-get (CI)

Both sides run as whole processes, timed from outside, on the same number of cores (``--np``
MPI ranks against as many threads). LAMMPS runs a deck this script writes (`write_deck`): the
plate, notch, material, load and time step of ``examples/ha_bobaru_2010.toml`` as one layer of
particles of thickness dx with the plane-stress constants c = 9E/(pi h delta^3), h = dx, and
s0 = sqrt(4 pi G0 / (9 E delta)), bonds to every particle closer than delta (no partial
volumes), the pre-notch as excluded pairs of atom types, the traction as the body force
sigma/dx on the outer rows, 25 ns steps, thermo lines every 184 steps and one final dump
(``--deck DIR`` runs the ``gen_hb.py`` and ``in.hb`` of DIR instead, to cross-check). Peripoint
runs ``peripoint run examples/ha_bobaru_2010.toml`` at the same spacing, horizon, time step and
step count. Input generation is not timed; the Peripoint process includes its own setup and all
of its outputs.

Peripoint runs twice: with the case's own outputs (47 VTU frames, damage.png, crack tips
every 10 steps, energy every 20), and with outputs matched to the LAMMPS deck
(``output.frames = 1``, no PNG, tips and energy every 184 steps). Prints the wall times, both
ratios, and each side's crack (branching point and tips, read from the damage field with the
same analysis, ``peripoint.crack``), and writes them to benches/results/bench_lammps.json
(``_results``: at the default spacing, or with --results DIR).
Installs LAMMPS from Debian (``apt-get install -y lammps``) when ``lmp`` is missing, unless
``--no-install``; without LAMMPS it runs the Peripoint side only and says so.

The newest LAMMPS that installs from the package index runs beside them: the ``lammps`` wheel
with ``mpich`` for its MPI library, in a virtual environment of its own
(``$PERIPOINT_LAMMPS_VENV``, default ``~/.cache/peripoint/lammps-pip``; created with ``pip
install lammps mpich`` unless ``--no-install``), on one rank with ``pair_style peri/pmb/omp``
on ``--np`` OpenMP threads (``-sf omp -pk omp N``), the same deck. The printed ratios are
LAMMPS' whole process over Peripoint's for each build, and against the faster of the two.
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
from pathlib import Path

import _results
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DX_MM = 0.25

# The benchmark, as examples/ha_bobaru_2010.toml has it (SI units; lengths of the plate in mm).
E, RHO, G0, SIGMA = 65e9, 2235.0, 204.0, 12e6
PLATE_MM, NOTCH_END_MM = (100.0, 40.0), 50.0
DT, STEPS, THERMO_EVERY = 25e-9, 1840, 184

# The LAMMPS input: one layer of particles (thickness dx) at z = 0, free in z; `NAME.params`
# (written with the particles) holds the constants, the load and the excluded type pairs.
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
variable        tus equal time*1e6
thermo_style    custom step v_tus c_dsum c_dmax cpu
thermo          ${{thermo_every}}
thermo_modify   norm no
timestep        ${{dt}}
run             ${{nsteps}}
write_dump      all custom ${{case}}_final.dump id type x y z c_dmg modify format float %.6g
"""


def write_deck(work: Path, name: str, dx_mm: float, delta_mm: float) -> dict:
    """The LAMMPS deck of the benchmark in `work`: `in.hb`, `NAME.data` (the particles) and
    `NAME.params` (constants, load, pre-notch); returns its counts.

    Particles sit at the cell centres of a grid of spacing dx, each of volume dx^3 (a plate of
    thickness h = dx), with the plane-stress constants of Peripoint's PMB material. LAMMPS PERI
    bonds every pair of its neighbour list closer than the cut-off, and neighbour lists honour
    `neigh_modify exclude type`: so the particles within a horizon of the notch tip get atom
    types of their own, the others one of four (below/above the notch line, before/after its
    tip), and every type pair whose bonds all cross the notch is excluded. A type pair with
    bonds on both sides of that line would cut bonds it should not, and is an error."""
    from scipy.spatial import cKDTree

    dx, delta = dx_mm * 1e-3, delta_mm * 1e-3
    nx, ny = round(PLATE_MM[0] / dx_mm), round(PLATE_MM[1] / dx_mm)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x, y = (i.ravel() + 0.5) * dx_mm, (j.ravel() + 0.5) * dx_mm  # mm
    y_notch = PLATE_MM[1] / 2
    below, before = y < y_notch, x < NOTCH_END_MM
    types = np.where(below, np.where(before, 1, 3), np.where(before, 2, 4))
    near_tip = np.flatnonzero((np.abs(x - NOTCH_END_MM) < delta_mm) & (np.abs(y - y_notch) < delta_mm))
    types[near_tip] = 5 + np.arange(len(near_tip))
    n_types = int(types.max())

    pairs = cKDTree(np.column_stack([x, y])).query_pairs(r=delta_mm * (1 + 1e-6), output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    straddle = below[a] != below[b]
    t = np.where(straddle, (y_notch - y[a]) / np.where(straddle, y[b] - y[a], 1.0), 0.0)
    crosses = straddle & (x[a] + t * (x[b] - x[a]) <= NOTCH_END_MM + 1e-12)
    key = np.minimum(types[a], types[b]) * (n_types + 1) + np.maximum(types[a], types[b])
    cut, kept = np.unique(key[crosses]), np.unique(key[~crosses])
    mixed = np.intersect1d(cut, kept)
    if mixed.size:
        raise SystemExit(f"write_deck: {mixed.size} atom-type pairs have bonds on both sides of the notch")
    excluded = [divmod(int(k), n_types + 1) for k in cut]

    c = 9 * E / (np.pi * dx * delta**3)  # h = dx
    s0 = np.sqrt(4 * np.pi * G0 / (9 * E * delta))
    cutoff = delta * (1 + 1e-6)  # the axis neighbours at exactly delta are in
    vol = dx**3
    width, height = PLATE_MM[0] * 1e-3, PLATE_MM[1] * 1e-3
    atoms = "".join(
        f"{k + 1} {types[k]} {vol:.10g} {RHO:g} {x[k] * 1e-3:.10g} {y[k] * 1e-3:.10g} 0.0\n"
        for k in range(len(x))
    )
    (work / f"{name}.data").write_text(
        f"LAMMPS data: Ha & Bobaru crack branching, dx = {dx_mm} mm, delta = {delta_mm} mm\n\n"
        f"{len(x)} atoms\n{n_types} atom types\n\n"
        f"0.0 {width:.9g} xlo xhi\n0.0 {height:.9g} ylo yhi\n{-0.5 * dx:.9g} {0.5 * dx:.9g} zlo zhi\n\n"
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
        f"neighbor        {0.5 * dx:.10g} bin",
        *(f"neigh_modify    exclude type {ti} {tj}" for ti, tj in excluded),
    ]
    (work / f"{name}.params").write_text("\n".join(params) + "\n")
    (work / "in.hb").write_text(IN_HB.format(steps=STEPS, thermo_every=THERMO_EVERY))
    return {"particles": len(x), "bonds": int((~crosses).sum()), "excluded_type_pairs": len(excluded)}


CASE = ROOT / "examples" / "ha_bobaru_2010.toml"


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


def crack_of(positions: np.ndarray, damage: np.ndarray, spacing: float, horizon: float) -> dict:
    """Branching point and tips of a damage field, as Peripoint's summary reports them."""
    from peripoint import crack

    notches = [(0.0, 0.02, 0.05, 0.02)]
    state = crack.analyse(positions, damage, 0.35, spacing, notches, 2.0 * horizon)
    return {
        "branching_x_mm": None if state.branch_point is None else 1e3 * state.branch_point[0],
        "tips_mm": [[round(1e3 * x, 1), round(1e3 * y, 1)] for x, y in state.tips],
    }


def read_lammps_dump(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Positions (current, x y) and damage of `write_dump ... id type x y z c_dmg`."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("ITEM: ATOMS")) + 1
    data = np.loadtxt(lines[start:])
    data = data[np.argsort(data[:, 0])]
    return data[:, 2:4], data[:, 5]


def run_lammps(
    lmp: str,
    deck: Path | None,
    work: Path,
    dx_mm: float,
    delta_mm: float,
    ranks: int,
    omp_env: dict | None = None,
    omp_threads: int = 1,
) -> dict:
    """One LAMMPS run of the deck: on `ranks` MPI ranks, or with `omp_env` (the pip build) on
    one rank with the OpenMP pair style on `omp_threads` threads."""
    name = f"hb_dx{dx_mm:g}"
    if deck is None:
        write_deck(work, name, dx_mm, delta_mm)
    else:
        for f in ("gen_hb.py", "in.hb"):
            shutil.copy(deck / f, work / f)
        subprocess.run(
            [sys.executable, "gen_hb.py", "--dx", str(dx_mm), "--delta", str(delta_mm), "--name", name],
            cwd=work,
            check=True,
            capture_output=True,
        )
    cmd = [lmp, "-in", "in.hb", "-var", "case", name, "-log", "log.lammps", "-screen", "none"]
    if omp_env is not None:
        cmd += ["-sf", "omp", "-pk", "omp", str(omp_threads)]
        omp_env = {**omp_env, "OMP_NUM_THREADS": str(omp_threads)}
    elif ranks > 1:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(ranks), *cmd]
    wall = timed(cmd, cwd=work, env=omp_env)
    pos, dmg = read_lammps_dump(work / f"{name}_final.dump")
    # The particles' final positions: the crack analysis wants reference positions, which
    # differ from them by well under a spacing here (displacements of a few micrometres).
    return {"wall_s": wall, "particles": len(dmg), **crack_of(pos, dmg, dx_mm * 1e-3, delta_mm * 1e-3)}


# Outputs like the LAMMPS deck's: thermo every 184 steps and the final state.
MATCHED_OUTPUT = [
    "output.frames=1",
    "output.damage_png=false",
    "output.tip_every=184",
    "output.energy_every=184",
]


def run_peripoint(work: Path, dx_mm: float, delta_mm: float, threads: int, extra: list[str]) -> dict:
    out = work / "peripoint"
    cmd = [sys.executable, "-m", "peripoint.cli", "run", str(CASE), "--out", str(out), "--quiet"]
    for setting in extra:
        cmd += ["--set", setting]
    cmd += ["--set", f"discretization.spacing={dx_mm * 1e-3!r}"]
    cmd += ["--set", f"discretization.horizon={delta_mm * 1e-3!r}"]
    cmd += ["--set", f"run.threads={threads}"]
    wall = timed(cmd)
    s = json.loads((out / "summary.json").read_text())
    tips = s.get("tips_final") or []
    return {
        "wall_s": wall,
        "loop_s": s["loop_time_s"],
        "nodes": s["nodes"],
        "branching_x_mm": None if s["branching_x_m"] is None else 1e3 * s["branching_x_m"],
        "tips_mm": [[round(1e3 * x, 1), round(1e3 * y, 1)] for x, y in tips],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--dx", type=float, default=DEFAULT_DX_MM, help="grid spacing [mm] (default 0.25: 64,000 nodes)"
    )
    p.add_argument("--delta", type=float, default=None, help="horizon [mm] (default 4 spacings)")
    p.add_argument("--np", type=int, default=2, help="MPI ranks of LAMMPS = Peripoint threads (default 2)")
    p.add_argument("--repeat", type=int, default=1, help="runs of each side (median)")
    p.add_argument("--no-install", action="store_true", help="do not apt-get LAMMPS when missing")
    p.add_argument(
        "--deck",
        type=Path,
        default=None,
        help="a folder with a gen_hb.py and an in.hb to run instead of the bench's own deck",
    )
    _results.add_arguments(p)
    a = p.parse_args()
    if a.delta is None:
        a.delta = 4.0 * a.dx

    lmp = find_lammps(not a.no_install)
    if lmp and a.deck is not None and not all((a.deck / f).is_file() for f in ("gen_hb.py", "in.hb")):
        print(f"the LAMMPS deck is not in {a.deck} (gen_hb.py, in.hb): give --deck")
        lmp = None
    if lmp and a.np > 1 and not shutil.which("mpirun"):
        print("mpirun not found: LAMMPS runs on one rank")
        a_np_lammps = 1
    else:
        a_np_lammps = a.np
    pip_lammps = find_pip_lammps(not a.no_install)
    rows: dict[str, list[dict]] = {"lammps": [], "lammps_pip": [], "peripoint": [], "peripoint_matched": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeat):
            if lmp:
                work = Path(tmp) / f"lammps{r}"
                work.mkdir()
                rows["lammps"].append(run_lammps(lmp, a.deck, work, a.dx, a.delta, a_np_lammps))
            if pip_lammps:
                work = Path(tmp) / f"lammps_pip{r}"
                work.mkdir()
                pip_lmp, env = pip_lammps
                rows["lammps_pip"].append(run_lammps(pip_lmp, a.deck, work, a.dx, a.delta, 1, env, a.np))
            for side, extra in (("peripoint", []), ("peripoint_matched", MATCHED_OUTPUT)):
                work = Path(tmp) / f"{side}{r}"
                work.mkdir()
                rows[side].append(run_peripoint(work, a.dx, a.delta, a.np, extra))

    def median(side: str) -> dict:
        runs = rows[side]
        best = sorted(runs, key=lambda s: s["wall_s"])[len(runs) // 2]
        return {**best, "walls_s": [round(s["wall_s"], 2) for s in runs]}

    pp = median("peripoint")
    pm = median("peripoint_matched")
    print(f"case               Ha & Bobaru, dx = {a.dx} mm, delta = {a.delta} mm, 1840 steps")
    result = {
        "dx_mm": a.dx,
        "delta_mm": a.delta,
        "steps": 1840,
        "cores": a.np,
        "lammps_ranks": a_np_lammps if lmp else None,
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
    print(f"  crack            branching x = {fmt(pp['branching_x_mm'])} mm, tips {pp['tips_mm']}")
    if lmp:
        lm = median("lammps")
        result["lammps"] = lm
        result["ratio"] = lm["wall_s"] / pp["wall_s"]
        result["ratio_matched_output"] = lm["wall_s"] / pm["wall_s"]
        print(
            f"LAMMPS peri/pmb    {lm['wall_s']:.2f} s whole process (mpirun -np {a_np_lammps}, "
            f"{lm['particles']} particles; runs {lm['walls_s']})"
        )
        print(f"  crack            branching x = {fmt(lm['branching_x_mm'])} mm, tips {lm['tips_mm']}")
        print(
            f"ratio              Peripoint is {result['ratio']:.1f}x faster with its own outputs, "
            f"{result['ratio_matched_output']:.1f}x with matched outputs (whole process against whole process)"
        )
    else:
        print("LAMMPS             not available (install it: apt-get install -y lammps); no ratio")
    if pip_lammps:
        lp = median("lammps_pip")
        lp["version"] = lammps_version(*pip_lammps)
        result["lammps_pip"] = lp
        result["ratio_pip"] = lp["wall_s"] / pp["wall_s"]
        print(
            f"LAMMPS (pip)       {lp['wall_s']:.2f} s whole process ({lp['version']}, peri/pmb/omp on "
            f"{a.np} threads, {lp['particles']} particles; runs {lp['walls_s']})"
        )
        print(f"  crack            branching x = {fmt(lp['branching_x_mm'])} mm, tips {lp['tips_mm']}")
        print(f"ratio (pip)        Peripoint is {result['ratio_pip']:.1f}x faster with its own outputs")
    else:
        print("LAMMPS (pip)       not available (pip install lammps mpich in $PERIPOINT_LAMMPS_VENV)")
    walls = [result[k]["wall_s"] for k in ("lammps", "lammps_pip") if k in result]
    if walls:
        result["ratio_fastest_lammps"] = min(walls) / pp["wall_s"]
        print(
            f"ratio (fastest)    Peripoint is {result['ratio_fastest_lammps']:.1f}x faster than the faster LAMMPS"
        )
    full = a.dx == DEFAULT_DX_MM and a.delta == 4.0 * DEFAULT_DX_MM
    size = f"{pp['nodes']:,} nodes, 1,840 steps, median of {a.repeat}"
    _results.write(a, _results.header("bench_lammps", a.np, size, full), result)
    return 0


def fmt(v) -> str:
    return "none" if v is None else f"{v:.1f}"


if __name__ == "__main__":
    sys.exit(main())
