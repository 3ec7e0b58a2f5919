#!/usr/bin/env python3
"""One body on one process against the same body over MPI ranks (`mpiexec -n N peripoint run`),
whole process and loop, and where the ranks' loop time goes.

    python benches/bench_mpi.py              # the main job, 1 rank x 2 threads against 2 ranks x 1 thread, 3 rounds
    python benches/bench_mpi.py --small      # the coarse 4,000-node plate, 1 round (CI)

Per configuration (median over interleaved rounds): the wall time of `peripoint run` from here
(with mpiexec's start), summary.json's setup, loop and output seconds, and for the runs over
ranks summary.json's `mpi`: halo nodes, messages and bytes per step, each rank's seconds in its
part of the steps and in the exchange (which includes waiting for the slowest rank), and the
load imbalance (the most compute seconds of a rank over the mean). The damage of the last frame
is checked to be the single process's bit for bit.

Writes benches/results/bench_mpi.json (`_results`: at full size, or with --results).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _results
import meshio
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"

# (label, ranks, threads per rank)
CONFIGURATIONS = [("1 rank x 2 threads", 1, 2), ("2 ranks x 1 thread", 2, 1), ("2 ranks x 2 threads", 2, 2)]


def mpiexec() -> str:
    found = shutil.which(
        "mpiexec", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ["PATH"]])
    )
    if found is None:
        raise SystemExit('bench_mpi: no mpiexec; install the mpi extra: python -m pip install ".[mpi]"')
    return found


def run_once(case: Path, sets: list[str], ranks: int, threads: int, out: Path) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "peripoint.cli",
        "run",
        str(case),
        "--out",
        str(out),
        "--quiet",
        "--overwrite",
    ]
    for s in [*sets, f"run.threads={threads}"]:
        cmd += ["--set", s]
    if ranks > 1:
        cmd = [mpiexec(), "-n", str(ranks), *cmd]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    s = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    frames = sorted(f for f in os.listdir(out) if f.endswith(".vtu"))
    return {
        "wall_s": wall,
        "setup_s": s["setup_time_s"],
        "loop_s": s["loop_time_s"],
        "output_s": s["output_time_s"],
        "nodes": s["nodes"],
        "steps": s["steps_done"],
        "mpi": s.get("mpi"),
        "damage": meshio.read(out / frames[-1]).point_data["damage"],
        "branching_x_m": s.get("branching_x_m"),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="the coarse 4,000-node plate, one round")
    p.add_argument("--rounds", type=int, default=None, help="interleaved rounds (default 3; 1 with --small)")
    _results.add_arguments(p)
    a = p.parse_args()
    rounds = a.rounds or (1 if a.small else 3)
    if a.small:
        case, sets = EX / "ha_bobaru_2010_coarse.toml", ["time.dt=5e-8", "time.end=20e-6", "output.frames=2"]
    else:
        case, sets = EX / "ha_bobaru_2010.toml", []
    readings: dict[str, list[dict]] = {label: [] for label, _, _ in CONFIGURATIONS}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            for label, ranks, threads in CONFIGURATIONS:
                readings[label].append(
                    run_once(case, sets, ranks, threads, Path(tmp) / f"r{ranks}t{threads}")
                )
    reference = readings[CONFIGURATIONS[0][0]][-1]
    table = []
    for label, ranks, threads in CONFIGURATIONS:
        rs = readings[label]
        row = {"configuration": label, "ranks": ranks, "threads": threads, "rounds": len(rs)}
        for key in ("wall_s", "setup_s", "loop_s", "output_s"):
            row[key] = statistics.median(r[key] for r in rs)
        row["nodes"], row["steps"] = rs[-1]["nodes"], rs[-1]["steps"]
        row["damage_as_one_process"] = bool(np.array_equal(rs[-1]["damage"], reference["damage"]))
        m = rs[-1]["mpi"]
        if m is not None:
            row["halo_nodes"] = m["halo_nodes"]
            row["messages_per_step"] = m["messages_per_step"]
            row["halo_bytes_per_step"] = m["halo_bytes_per_step"]
            row["compute_s"] = m["compute_s"]
            row["exchange_s"] = m["exchange_s"]
            row["load_imbalance"] = m["load_imbalance"]
        table.append(row)
    print(f"{case.name}: {table[0]['nodes']} nodes, {table[0]['steps']} steps, median of {rounds} rounds")
    print(
        "| configuration | wall | loop | halo per step | exchange (per rank) | imbalance | damage as 1 process |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in table:
        halo = (
            f"{r['messages_per_step']} msgs, {r['halo_bytes_per_step'] / 1e3:.1f} kB"
            if "halo_nodes" in r
            else ""
        )
        exchange = ", ".join(f"{x:.2f} s" for x in r.get("exchange_s", []))
        imbalance = f"{r['load_imbalance']:.3f}" if r.get("load_imbalance") else ""
        print(
            f"| {r['configuration']} | {r['wall_s']:.2f} s | {r['loop_s']:.2f} s | {halo} | {exchange} "
            f"| {imbalance} | {'yes' if r['damage_as_one_process'] else 'NO'} |"
        )
    full = not a.small and rounds >= 3
    size = f"{case.name}, {len(CONFIGURATIONS)} configurations, median of {rounds} interleaved rounds"
    _results.write(a, _results.header("bench_mpi", None, size, full), {"runs": table})
    return 0


if __name__ == "__main__":
    sys.exit(main())
