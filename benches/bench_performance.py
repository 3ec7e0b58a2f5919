#!/usr/bin/env python3
"""Performance of the bond kernel and the time loop: the 64,000-node benchmark and a scaling
table, each run as its own `peripoint run` process (so that peak memory is the run's own).

    python benches/bench_performance.py              # everything (about 3 minutes)
    python benches/bench_performance.py --small      # 16,000 nodes, few steps (CI: it still runs)

1. The 64,000-node Ha & Bobaru case (dx = 0.25 mm, delta = 1 mm, 1,840 steps), all-PD and the
   adaptive Model II (PD from 9 % of the plate, switching at chi = 0.6), on all cores (median
   of --repeat runs) and on one thread: loop and whole-process seconds, bond updates per
   second (directed bonds of the grid x steps / loop; for the adaptive model this counts the
   bonds of every node, PD or not, so it reads as "all-PD equivalent"), bytes per bond of the
   bond store and of what the kernel streams per step, peak memory, and the crack.
2. Scaling, all-PD at m = 4: dx = 0.5, 0.25, 0.125, 0.0625 mm (16,000 to 1,024,000 nodes),
   --scaling-steps steps each with dt scaled with dx: loop seconds per step, seconds per step
   per million bonds (flat when the cost is linear in bonds) and peak memory.

Writes the figures to benches/results/bench_performance.json (`_results`: at full size, or with
--results DIR).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import _results

from peripoint.provenance import dumps_toml

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"
QUIET_OUTPUT = {"vtu": False, "damage_png": False}


def load(name: str) -> dict:
    return tomllib.loads((EX / f"{name}.toml").read_text())


def model2_64k() -> dict:
    """Model II (examples/ha_bobaru_2010_model2.toml) on the 64,000-node grid."""
    raw, fine = load("ha_bobaru_2010_model2"), load("ha_bobaru_2010")
    for key in ("discretization", "time", "no_fail", "traction", "notch", "geometry", "material"):
        raw[key] = copy.deepcopy(fine[key])
    raw["case"]["name"] += "_64k"
    return raw


def peripoint_command(case: Path, out: Path) -> list[str]:
    """`peripoint run CASE` as a child process of this interpreter, quiet, into `out`."""
    return [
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


def run_process(raw: dict, threads: int, work: Path) -> dict:
    """One `peripoint run` child process; its summary plus wall time and peak memory."""
    case = work / f"{raw['case']['name']}_t{threads}.toml"
    raw = copy.deepcopy(raw)
    raw.setdefault("run", {})["threads"] = threads
    raw["run"]["progress"] = False
    case.write_text(dumps_toml(raw))
    out = work / case.stem
    cmd = peripoint_command(case, out)
    # ru_maxrss of RUSAGE_CHILDREN is the largest child so far: run each measured child from a
    # fresh grandparent so that the figure is this run's own.
    probe = (
        "import resource, subprocess, sys, time; t = time.perf_counter(); "
        "subprocess.run(sys.argv[1:], check=True); "
        "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    r = subprocess.run([sys.executable, "-c", probe, *cmd], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"peripoint run failed:\n{r.stderr[-3000:]}")
    wall, rss_kib = r.stdout.split()
    s = json.loads((out / "summary.json").read_text())
    s["process_wall_s"] = float(wall)
    s["peak_memory_MiB"] = int(rss_kib) / 1024.0
    return s


def row(label: str, runs: list[dict]) -> dict:
    loops = [r["loop_time_s"] for r in runs]
    mid = sorted(runs, key=lambda r: r["loop_time_s"])[len(runs) // 2]
    steps = mid["steps"]
    return {
        "model": label,
        "threads": mid["threads"],
        "runs": len(runs),
        "nodes": mid["nodes"],
        "directed_bonds": 2 * mid["bonds"],
        "steps": steps,
        "loop_s": statistics.median(loops),
        "loop_s_all": [round(v, 3) for v in loops],
        "process_wall_s": statistics.median(r["process_wall_s"] for r in runs),
        "bond_updates_per_s": 2 * mid["bonds"] * steps / statistics.median(loops),
        "bytes_per_bond_store": mid["bytes_per_bond"],
        "bytes_per_bond_streamed": mid.get("kernel_bytes_per_bond"),
        "peak_memory_MiB": max(r["peak_memory_MiB"] for r in runs),
        "pd_fraction_final": mid.get("pd_fraction_final"),
        "branching_x_mm": None if mid["branching_x_m"] is None else 1e3 * mid["branching_x_m"],
    }


def scaling_case(dx_mm: float, steps: int) -> dict:
    raw = load("ha_bobaru_2010")
    dx = dx_mm * 1e-3
    raw["discretization"].update(spacing=dx, horizon=4 * dx)
    # The stable step shrinks with the spacing at fixed m: keep 25 ns x dx / 0.25 mm.
    dt = 25e-9 * dx_mm / 0.25
    raw["time"] = {"dt": dt, "end": steps * dt}
    raw["output"] = {**QUIET_OUTPUT, "tip_every": steps, "energy_every": steps}
    raw["case"]["name"] = f"scaling_dx{dx_mm:g}"
    return raw


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="16,000 nodes and a few steps only (CI)")
    p.add_argument("--repeat", type=int, default=3, help="runs of each all-cores row (median)")
    p.add_argument("--scaling-steps", type=int, default=200)
    _results.add_arguments(p)
    a = p.parse_args()
    cores = os.cpu_count() or 1
    result: dict = {"cpus": cores, "benchmark": [], "scaling": []}

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if a.small:
            models = [("all-PD", scaling_case(0.5, 40))]
            repeat, sizes, steps = 1, [0.5], 20
        else:
            models = [("all-PD", load("ha_bobaru_2010")), ("Model II (adaptive)", model2_64k())]
            repeat, sizes, steps = a.repeat, [0.5, 0.25, 0.125, 0.0625], a.scaling_steps
        for label, raw in models:
            raw = copy.deepcopy(raw)
            raw.setdefault("output", {}).update(QUIET_OUTPUT)
            for threads in (cores, 1):
                n = repeat if threads == cores else 1
                result["benchmark"].append(row(label, [run_process(raw, threads, work) for _ in range(n)]))
        print()
        print("The benchmark (loop: median of the runs; bond updates: directed bonds x steps / loop)")
        head = f"{'model':22} {'threads':>7} {'nodes':>8} {'steps':>6} {'loop s':>7} {'process s':>9} {'G bond upd/s':>12} {'B/bond store':>12} {'B/bond read':>11} {'peak MiB':>8} {'PD % end':>8} {'branch x mm':>11}"
        print(head)
        for r in result["benchmark"]:
            streamed = r["bytes_per_bond_streamed"]
            pdf = r["pd_fraction_final"]
            print(
                f"{r['model']:22} {r['threads']:>7} {r['nodes']:>8} {r['steps']:>6} {r['loop_s']:>7.2f} "
                f"{r['process_wall_s']:>9.2f} {r['bond_updates_per_s'] / 1e9:>12.2f} {r['bytes_per_bond_store']:>12.1f} "
                f"{'-' if streamed is None else format(streamed, '.2f'):>11} {r['peak_memory_MiB']:>8.0f} "
                f"{'-' if pdf is None else format(100 * pdf, '.1f'):>8} "
                f"{'-' if r['branching_x_mm'] is None else format(r['branching_x_mm'], '.1f'):>11}"
            )
            if r["runs"] > 1:
                print(f"{'':22} loops of the {r['runs']} runs: {r['loop_s_all']} s")

        for dx in sizes:
            s = run_process(scaling_case(dx, steps), cores, work)
            per_step = s["loop_time_s"] / s["steps"]
            result["scaling"].append(
                {
                    "dx_mm": dx,
                    "nodes": s["nodes"],
                    "directed_bonds": 2 * s["bonds"],
                    "steps": s["steps"],
                    "setup_s": s["setup_time_s"],
                    "loop_s_per_step": per_step,
                    "s_per_step_per_Mbond": per_step / (2 * s["bonds"] / 1e6),
                    "peak_memory_MiB": s["peak_memory_MiB"],
                }
            )
        print()
        print(f"Scaling, all-PD, m = 4, {steps} steps each, {cores} threads")
        print(
            f"{'dx mm':>7} {'nodes':>9} {'bonds (dir.)':>13} {'setup s':>8} {'ms/step':>8} {'ms/step/Mbond':>13} {'peak MiB':>9}"
        )
        for r in result["scaling"]:
            print(
                f"{r['dx_mm']:>7g} {r['nodes']:>9} {r['directed_bonds']:>13} {r['setup_s']:>8.2f} "
                f"{1e3 * r['loop_s_per_step']:>8.2f} {1e3 * r['s_per_step_per_Mbond']:>13.3f} {r['peak_memory_MiB']:>9.0f}"
            )
    if a.small:
        size = f"all-PD 16,000 nodes, 40 steps; scaling 16,000 nodes, {steps} steps"
    else:
        size = (
            f"64,000 nodes, 1,840 steps, all-PD and Model II, median of {repeat} on {cores} threads, 1 run on 1; "
            f"scaling 16,000 to 1,024,000 nodes, {steps} steps"
        )
    _results.write(a, _results.header("bench_performance", cores, size, not a.small), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
