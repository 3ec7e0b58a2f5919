#!/usr/bin/env python3
"""Side by side: LAMMPS peri/pmb and Peripoint on the Ha & Bobaru case, in one invocation.

    python benches/bench_lammps.py                 # 64,000 nodes, 1,840 steps, mpirun -np 2
    python benches/bench_lammps.py --dx 1.0        # 4,000 nodes (a quick look)
    python benches/bench_lammps.py --no-install    # never call apt-get (CI)

Both sides run as whole processes, timed from outside: LAMMPS with the deck of
``../shared/peers/lammps`` (``gen_hb.py`` writes the particles, ``in.hb`` runs them; one layer of
particles with the plane-stress constants, no partial volumes), Peripoint with
``peripoint run examples/ha_bobaru_2010.toml`` at the same spacing, horizon, time step and step
count, on the same number of cores (``--np`` MPI ranks against as many threads). Input
generation is not timed; the Peripoint process includes its own setup and all of its outputs.

Peripoint runs twice: with the case's own outputs (47 VTU frames, damage.png, crack tips
every 10 steps, energy every 20), and with outputs matched to the LAMMPS deck, which writes
thermo lines every 184 steps and one final dump (``output.frames = 1``, no PNG, tips and
energy every 184 steps). Prints the wall times, both ratios, and each side's crack (branching
point and tips, read from the damage field with the same analysis, ``peripoint.crack``), and
writes them as JSON (--json).
Installs LAMMPS from Debian (``apt-get install -y lammps``) when ``lmp`` is missing, unless
``--no-install``; without LAMMPS it runs the Peripoint side only and says so.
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

import numpy as np

from peripoint import provenance

ROOT = Path(__file__).resolve().parents[1]
# The deck sits beside the repository (../shared/peers/lammps); --deck points elsewhere.
DECK = ROOT.parent / "shared" / "peers" / "lammps"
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


def timed(cmd: list[str], cwd: Path | None = None) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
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


def run_lammps(lmp: str, deck: Path, work: Path, dx_mm: float, delta_mm: float, ranks: int) -> dict:
    for f in ("gen_hb.py", "in.hb"):
        shutil.copy(deck / f, work / f)
    name = f"hb_dx{dx_mm:g}"
    subprocess.run(
        [sys.executable, "gen_hb.py", "--dx", str(dx_mm), "--delta", str(delta_mm), "--name", name],
        cwd=work,
        check=True,
        capture_output=True,
    )
    cmd = [lmp, "-in", "in.hb", "-var", "case", name, "-log", "log.lammps", "-screen", "none"]
    if ranks > 1:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(ranks), *cmd]
    wall = timed(cmd, cwd=work)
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
    p.add_argument("--dx", type=float, default=0.25, help="grid spacing [mm] (default 0.25: 64,000 nodes)")
    p.add_argument("--delta", type=float, default=None, help="horizon [mm] (default 4 spacings)")
    p.add_argument("--np", type=int, default=2, help="MPI ranks of LAMMPS = Peripoint threads (default 2)")
    p.add_argument("--repeat", type=int, default=1, help="runs of each side (median)")
    p.add_argument("--no-install", action="store_true", help="do not apt-get LAMMPS when missing")
    p.add_argument("--deck", type=Path, default=DECK, help="folder with gen_hb.py and in.hb")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    if a.delta is None:
        a.delta = 4.0 * a.dx

    lmp = find_lammps(not a.no_install)
    if lmp and not all((a.deck / f).is_file() for f in ("gen_hb.py", "in.hb")):
        print(f"the LAMMPS deck is not in {a.deck} (gen_hb.py, in.hb): give --deck")
        lmp = None
    if lmp and a.np > 1 and not shutil.which("mpirun"):
        print("mpirun not found: LAMMPS runs on one rank")
        a_np_lammps = 1
    else:
        a_np_lammps = a.np
    rows: dict[str, list[dict]] = {"lammps": [], "peripoint": [], "peripoint_matched": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeat):
            if lmp:
                work = Path(tmp) / f"lammps{r}"
                work.mkdir()
                rows["lammps"].append(run_lammps(lmp, a.deck, work, a.dx, a.delta, a_np_lammps))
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
    print(f"machine            {provenance.cpu_model()} ({os.cpu_count()} cpus)")
    print(f"case               Ha & Bobaru, dx = {a.dx} mm, delta = {a.delta} mm, 1840 steps")
    result = {"dx_mm": a.dx, "delta_mm": a.delta, "cores": a.np, "peripoint": pp, "peripoint_matched": pm}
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
    if a.json:
        a.json.write_text(json.dumps(result, indent=1))
    return 0


def fmt(v) -> str:
    return "none" if v is None else f"{v:.1f}"


if __name__ == "__main__":
    sys.exit(main())
