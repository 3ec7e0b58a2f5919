#!/usr/bin/env python3
"""Speed and memory in 3D against 2D, whole process against whole process.

    python benches/bench_3d.py               # 3 interleaved rounds, then the 512,000-node run once
    python benches/bench_3d.py --small       # reduced bodies, 1 round (CI)

Runs, each as the shell command `peripoint run CASE` with the case's own outputs:

- the 3D plate all-PD (examples/ha_bobaru_2010_3d_coarse.toml: 200 x 80 x 4 = 64,000 nodes,
  dx = 0.5 mm, delta = 2 mm, 1,840 steps) and the 2D main job (examples/ha_bobaru_2010.toml,
  64,000 nodes, delta = 4 dx as well), interleaved over the rounds; per run the medians of the
  child's wall time and of summary.json's loop time, bond updates per second per thread (a
  bond evaluated once for both ends counts as its two directed updates, in 2D as in 3D),
  bytes per bond and peak memory;
- once, the 3D plate at dx = 0.25 mm, delta = 1 mm (examples/ha_bobaru_2010_3d.toml, 512,000
  nodes): whole process, loop, peak memory against the 8 GiB of issue 22.

Prints the 3D/2D ratio of the bond updates per second per thread (at least 1 is the aim: a 3D
bond costs what a 2D one does) and of the bytes per bond, and whether the 512,000-node run fits
in 8 GiB. Then, once each, the seed's Models I and II on the 3D coarse plate
(examples/ha_bobaru_2010_3d_model1.toml, _model2.toml) and the all-PD plate with the same surface
correction: per model the branching differences, the PD share at the end and the whole-process
speed-up over all-PD. The side-by-side with LAMMPS in 3D is `python benches/bench_lammps.py
--3d`. `--small` runs 100 steps of the 3D plate at dx = 1 mm,
delta = 4 mm (8,000 nodes; delta = 2 mm for the run made once) and of the 2D job at dx = 1 mm, delta = 4 mm,
and 20 steps of each model.

Writes benches/results/bench_3d.json (`_results`: at full size, or with --results).
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import _results
import bench_performance

from peripoint.provenance import dumps_toml

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"
MEMORY_LIMIT_GIB = 8.0
FIGURES = ("wall_s", "loop_s", "updates_per_s_per_thread", "bytes_per_bond", "peak_memory_MiB")


def example(name: str, **sets) -> dict:
    """An example as a raw case table, with dotted keys overridden."""
    raw = tomllib.loads((EX / f"{name}.toml").read_text(encoding="utf-8"))
    for key, value in sets.items():
        section, k = key.split(".")
        raw.setdefault(section, {})[k] = value
    return raw


def cases(small: bool) -> tuple[dict[str, dict], dict[str, dict]]:
    """(the interleaved runs, the runs made once), by label."""
    if small:
        reduced = {"time.steps": 100, "time.end": None}
        three = example(
            "ha_bobaru_2010_3d_coarse",
            **{"discretization.spacing": 1e-3, "discretization.horizon": 4e-3},
            **reduced,
        )
        two = example(
            "ha_bobaru_2010", **{"discretization.spacing": 1e-3, "discretization.horizon": 4e-3}, **reduced
        )
        once = {
            "3D, 8,000 nodes, delta = 2 mm": example(
                "ha_bobaru_2010_3d_coarse",
                **{"discretization.spacing": 1e-3, "discretization.horizon": 2e-3},
                **reduced,
            )
        }
        return {"3D, 8,000 nodes": three, "2D, 4,000 nodes": two}, once
    interleaved = {
        "3D plate, 64,000 nodes, all-PD": example("ha_bobaru_2010_3d_coarse"),
        "2D main job, 64,000 nodes, all-PD": example("ha_bobaru_2010"),
    }
    return interleaved, {"3D plate, 512,000 nodes, all-PD": example("ha_bobaru_2010_3d")}


def models(small: bool) -> dict[str, dict]:
    """The seed's Models I and II on the 3D coarse plate and their all-PD reference, all with
    the surface correction (the examples' own setting), by label; --small: 20 steps each."""
    reduced = {"time.steps": 20, "time.end": None} if small else {}
    return {
        "3D all-PD, surface-corrected": example(
            "ha_bobaru_2010_3d_coarse", **{"discretization.surface_correction": "energy"}, **reduced
        ),
        "3D Model I": example("ha_bobaru_2010_3d_model1", **reduced),
        "3D Model II": example("ha_bobaru_2010_3d_model2", **reduced),
    }


def compare_models(readings: dict[str, dict]) -> dict:
    """Each model against the all-PD reference: branching x and time differences, the largest
    distance between paired final tips, the PD share at the end and the whole-process speed-up."""
    ref_label, *labels = readings
    ref = readings[ref_label]
    out = {}
    for label in labels:
        r = readings[label]
        row = {"pd_fraction_final": r["pd_fraction_final"], "speed_up": ref["wall_s"] / r["wall_s"]}
        if ref["branching_x_m"] is not None and r["branching_x_m"] is not None:
            row["branching_dx_m"] = r["branching_x_m"] - ref["branching_x_m"]
            row["branching_dt_s"] = r["branching_time_s"] - ref["branching_time_s"]
        a, b = sorted(map(tuple, ref["tips_final"])), sorted(map(tuple, r["tips_final"]))
        if a and len(a) == len(b):
            row["tip_distance_m"] = max(sum((p - q) ** 2 for p, q in zip(u, v)) ** 0.5 for u, v in zip(a, b))
        out[label] = row
        crack = (
            f"branching {1e3 * row['branching_dx_m']:+.1f} mm, {1e6 * row['branching_dt_s']:+.1f} us"
            if "branching_dx_m" in row
            else "no branching in one of the two"
        )
        print(
            f"{label}: {crack} against {ref_label}; PD share at the end {100 * row['pd_fraction_final']:.1f} %; "
            f"whole process {row['speed_up']:.2f}x of all-PD's speed"
        )
    return out


def run_once(raw: dict, work: Path) -> dict:
    """One `peripoint run` child process: its wall time and summary.json's figures."""
    raw = copy.deepcopy(raw)
    raw["time"] = {k: v for k, v in raw["time"].items() if v is not None}
    raw.setdefault("run", {})["progress"] = False
    case = work / f"{raw['case']['name']}.toml"
    case.write_text(dumps_toml(raw), encoding="utf-8")
    out = work / case.stem
    t0 = time.perf_counter()
    subprocess.run(bench_performance.peripoint_command(case, out), check=True, capture_output=True)
    wall = time.perf_counter() - t0
    s = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    return {
        "wall_s": wall,
        "loop_s": s["loop_time_s"],
        "updates_per_s_per_thread": s["bond_updates_per_s"] / s["threads"],
        "bytes_per_bond": s["bytes_per_bond"],
        "peak_memory_MiB": s["peak_memory_MiB"],
        "nodes": s["nodes"],
        "bonds": s["bonds"],
        "steps": s["steps_done"],
        "threads": s["threads"],
        "bond_evaluation": s["bond_evaluation"],
        "branching_x_m": s.get("branching_x_m"),
        "branching_time_s": s.get("branching_time_s"),
        "tips_final": s.get("tips_final", []),
        "pd_fraction_final": s.get("pd_fraction_final", 1.0),
    }


def row(label: str, readings: list[dict]) -> dict:
    last = readings[-1]
    keep = (
        "nodes",
        "bonds",
        "steps",
        "threads",
        "bond_evaluation",
        "branching_x_m",
        "branching_time_s",
        "tips_final",
        "pd_fraction_final",
    )
    return {
        "run": label,
        "rounds": len(readings),
        **{k: last[k] for k in keep},
        **{k: statistics.median(r[k] for r in readings) for k in FIGURES},
    }


def print_table(table: list[dict]):
    print("| run | nodes | bonds | wall | loop | updates/s/thread | bytes/bond | peak memory | branching |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in table:
        x, t = r["branching_x_m"], r["branching_time_s"]
        crack = "none" if x is None else f"{1e3 * x:.1f} mm, {1e6 * t:.1f} us"
        print(
            f"| {r['run']} | {r['nodes']:,} | {r['bonds']:,} | {r['wall_s']:.2f} s | {r['loop_s']:.2f} s "
            f"| {r['updates_per_s_per_thread'] / 1e9:.3f} G | {r['bytes_per_bond']:.2f} "
            f"| {r['peak_memory_MiB']:.0f} MiB | {crack} |"
        )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="reduced bodies, one round")
    p.add_argument("--rounds", type=int, default=None, help="interleaved rounds (default 3; 1 with --small)")
    _results.add_arguments(p)
    a = p.parse_args()
    rounds = a.rounds or (1 if a.small else 3)
    interleaved, once = cases(a.small)
    readings: dict[str, list[dict]] = {label: [] for label in (*interleaved, *once)}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            for label, raw in interleaved.items():
                readings[label].append(run_once(raw, Path(tmp)))
        for label, raw in once.items():
            readings[label].append(run_once(raw, Path(tmp)))
        coupled = {label: run_once(raw, Path(tmp)) for label, raw in models(a.small).items()}
    table = [row(label, rs) for label, rs in readings.items()]
    print_table(table)
    print_table([row(label, [r]) for label, r in coupled.items()])
    three, two, fine = table
    figures = {
        "runs": table,
        "updates_per_thread_3d_over_2d": three["updates_per_s_per_thread"] / two["updates_per_s_per_thread"],
        "bytes_per_bond_3d_over_2d": three["bytes_per_bond"] / two["bytes_per_bond"],
        "fine_peak_memory_GiB": fine["peak_memory_MiB"] / 1024.0,
        "fine_within_memory_limit": fine["peak_memory_MiB"] / 1024.0 <= MEMORY_LIMIT_GIB,
    }
    print(
        f"3D / 2D bond updates per second per thread: {figures['updates_per_thread_3d_over_2d']:.2f} "
        f"(aim: at least 1); bytes per bond: {figures['bytes_per_bond_3d_over_2d']:.2f}"
    )
    print(
        f"{fine['run']}: peak {figures['fine_peak_memory_GiB']:.2f} GiB "
        f"({'within' if figures['fine_within_memory_limit'] else 'above'} {MEMORY_LIMIT_GIB:g} GiB)"
    )
    figures["models"] = [row(label, [r]) for label, r in coupled.items()]
    figures["models_against_all_pd"] = compare_models(coupled)
    full = not a.small and rounds >= 3
    size = f"{len(table)} runs with their default outputs, median of {rounds} interleaved rounds (the 512,000-node run once)"
    _results.write(a, _results.header("bench_3d", None, size, full), figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
