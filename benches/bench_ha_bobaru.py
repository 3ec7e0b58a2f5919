#!/usr/bin/env python3
"""Benchmark: the Ha & Bobaru case as a whole `peripoint run` process, timed from outside.

    python benches/bench_ha_bobaru.py                      # 64,000 nodes, 1,840 steps, median of 3
    python benches/bench_ha_bobaru.py --case examples/ha_bobaru_2010_coarse.toml --repeat 1

Prints nodes, bonds, steps, loop and whole-process wall seconds, bond updates per second,
bytes of bond storage per bond, peak memory and the crack (branching point and time, tips), and
writes them to benches/results/bench_ha_bobaru.json (`_results`: on the default case, or with
--results DIR).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _results

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CASE = ROOT / "examples" / "ha_bobaru_2010.toml"


def one_run(case: Path, threads: int | None) -> dict:
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "peripoint.cli", "run", str(case), "--out", out, "--quiet"]
        if threads:
            cmd += ["--set", f"run.threads={threads}"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        s = json.loads((Path(out) / "summary.json").read_text())
    s["process_wall_s"] = wall
    s["peak_memory_MiB_process"] = max(peak, before) / 1024.0
    return s


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--case", type=Path, default=DEFAULT_CASE, help="case file (default: the main job)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, default=None, help="run.threads (default: all cores)")
    _results.add_arguments(p)
    a = p.parse_args()

    runs = [one_run(a.case, a.threads) for _ in range(a.repeat)]

    def med(k):
        return statistics.median(r[k] for r in runs)

    s = runs[0]
    fig = {
        "case": s["case"],
        "case_file": shown(a.case),
        "threads": s["threads"],
        "repeats": a.repeat,
        "nodes": s["nodes"],
        "bonds": s["bonds"],
        "steps": s["steps"],
        "loop_s_median": med("loop_time_s"),
        "setup_s_median": med("setup_time_s"),
        "output_s_median": med("output_time_s"),
        "process_wall_s_median": med("process_wall_s"),
        "process_wall_s_all": [round(r["process_wall_s"], 3) for r in runs],
        "bond_updates_per_s": 2 * s["bonds"] * s["steps"] / med("loop_time_s"),
        "bytes_per_bond": s["bytes_per_bond"],
        "kernel_bytes_per_bond": s.get("kernel_bytes_per_bond"),
        "peak_memory_MiB": max(r["peak_memory_MiB_process"] for r in runs),
        "initiation_time_s": s["initiation_time_s"],
        "branching_x_m": s["branching_x_m"],
        "branching_y_m": s["branching_y_m"],
        "branching_time_s": s["branching_time_s"],
        "tips_final_m": s["tips_final"],
    }
    print(
        f"case               {fig['case']}: {fig['nodes']} nodes, {fig['bonds']} bonds, {fig['steps']} steps"
    )
    print(f"loop               {fig['loop_s_median']:.2f} s (median of {a.repeat})")
    print(
        f"whole process      {fig['process_wall_s_median']:.2f} s (median; all {fig['process_wall_s_all']})"
    )
    print(f"setup / output     {fig['setup_s_median']:.2f} s / {fig['output_s_median']:.2f} s")
    print(f"bond updates       {fig['bond_updates_per_s'] / 1e6:.0f} M/s (directed bonds x steps / loop)")
    print(f"bond storage       {fig['bytes_per_bond']:.1f} bytes per directed bond (padding included)")
    if fig["kernel_bytes_per_bond"] is not None:
        print(
            f"bond data read     {fig['kernel_bytes_per_bond']:.2f} bytes per directed bond and step (kernel)"
        )
    print(f"peak memory        {fig['peak_memory_MiB']:.0f} MiB")
    print(f"crack              {crack_text(fig)}")
    full = a.case.resolve() == DEFAULT_CASE.resolve()
    size = f"{fig['nodes']:,} nodes, {fig['steps']:,} steps, median of {a.repeat}"
    _results.write(a, _results.header("bench_ha_bobaru", fig["threads"], size, full), fig)
    return 0


def shown(path: Path) -> str:
    """A path inside the repository relative to its root (the same on every checkout)."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def crack_text(fig: dict) -> str:
    if fig["branching_x_m"] is None:
        return "no branching"
    tips = " ".join(f"({1e3 * x:.1f}, {1e3 * y:.1f})" for x, y in fig["tips_final_m"] or [])
    return (
        f"branching at x = {1e3 * fig['branching_x_m']:.1f} mm, t = {1e6 * fig['branching_time_s']:.1f} us; "
        f"tips {tips} mm"
    )


if __name__ == "__main__":
    sys.exit(main())
