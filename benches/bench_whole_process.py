#!/usr/bin/env python3
"""The time a user waits: each run as the shell command `peripoint run CASE` with its default
outputs, from the prompt to the prompt, and where that time goes.

    python benches/bench_whole_process.py             # 5 interleaved rounds (about 3 minutes)
    python benches/bench_whole_process.py --small     # the 4242-node runs, 1 round (CI)

Runs: the main job (examples/ha_bobaru_2010.toml, 64,000 nodes, all-PD), Models II and III on
the same 64,000-node grid (benches/bench_performance.py's `model2_64k`, with chi = 0.8 for
Model III), and on the seed's 4242-node grid all-PD and Models I, II and III. Per run: the wall
time of the child process measured from here (interpreter start, imports, setup, loop, outputs,
exit), and summary.json's setup, loop and output seconds, each the median over the rounds. The
rounds are interleaved (every run once per round) so that a slow spell of the machine spreads
over all of them. Also the whole-process ratio of each adaptive model to all-PD on its grid,
and the crack (branching point and time) of the last round.

Writes benches/results/bench_whole_process.json (`_results`: at full size, or with --results).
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


def cases(small: bool) -> dict[str, dict]:
    """The runs by label, as raw case tables (each with the example's own outputs)."""

    def example(name: str) -> dict:
        return tomllib.loads((EX / f"{name}.toml").read_text(encoding="utf-8"))

    runs = {}
    if not small:
        runs["main job, all-PD, 64,000 nodes"] = example("ha_bobaru_2010")
        m2 = bench_performance.model2_64k()
        m3 = copy.deepcopy(m2)
        m3["switching"]["chi"] = example("ha_bobaru_2010_model3")["switching"]["chi"]
        m3["case"]["name"] = "ha_bobaru_2010_model3_64k"
        runs["Model II, 64,000 nodes"] = m2
        runs["Model III, 64,000 nodes"] = m3
    runs["all-PD, 4242 nodes"] = example("ha_bobaru_2010_pd4242")
    for model, name in (("I", "model1"), ("II", "model2"), ("III", "model3")):
        runs[f"Model {model}, 4242 nodes"] = example(f"ha_bobaru_2010_{name}")
    return runs


def run_once(raw: dict, work: Path) -> dict:
    """One `peripoint run` child process: its wall time and summary.json's figures."""
    raw = copy.deepcopy(raw)
    raw.setdefault("run", {})["progress"] = False
    case = work / f"{raw['case']['name']}.toml"
    case.write_text(dumps_toml(raw), encoding="utf-8")
    out = work / case.stem
    cmd = bench_performance.peripoint_command(case, out)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    s = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    return {
        "wall_s": wall,
        "setup_s": s["setup_time_s"],
        "loop_s": s["loop_time_s"],
        "output_s": s["output_time_s"],
        "nodes": s["nodes"],
        "steps": s["steps"],
        "branching_x_m": s.get("branching_x_m"),
        "branching_time_s": s.get("branching_time_s"),
    }


def measure(runs: dict[str, dict], rounds: int, work: Path) -> list[dict]:
    readings: dict[str, list[dict]] = {label: [] for label in runs}
    for _ in range(rounds):
        for label, raw in runs.items():
            readings[label].append(run_once(raw, work))
    table = []
    for label, rs in readings.items():
        row = {"run": label, "rounds": len(rs), "nodes": rs[-1]["nodes"], "steps": rs[-1]["steps"]}
        for key in ("wall_s", "setup_s", "loop_s", "output_s"):
            row[key] = statistics.median(r[key] for r in rs)
        row["branching_x_m"] = rs[-1]["branching_x_m"]
        row["branching_time_s"] = rs[-1]["branching_time_s"]
        table.append(row)
    # Whole process of each adaptive or fixed-zone model against all-PD on the same grid.
    reference = {r["nodes"]: r["wall_s"] for r in table if "all-PD" in r["run"]}
    for r in table:
        ref = reference.get(r["nodes"])
        r["faster_than_all_pd"] = None if ref is None or "all-PD" in r["run"] else ref / r["wall_s"]
    return table


def print_table(table: list[dict]):
    print("| run | wall | setup | loop | output | vs all-PD | branching |")
    print("|---|---|---|---|---|---|---|")
    for r in table:
        ratio = "" if r["faster_than_all_pd"] is None else f"{r['faster_than_all_pd']:.2f}x"
        x, t = r["branching_x_m"], r["branching_time_s"]
        crack = "none" if x is None else f"{1e3 * x:.1f} mm, {1e6 * t:.1f} us"
        print(
            f"| {r['run']} | {r['wall_s']:.2f} s | {r['setup_s']:.2f} s | {r['loop_s']:.2f} s "
            f"| {r['output_s']:.2f} s | {ratio} | {crack} |"
        )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="the 4242-node runs only, one round")
    p.add_argument("--rounds", type=int, default=None, help="interleaved rounds (default 5; 1 with --small)")
    _results.add_arguments(p)
    a = p.parse_args()
    rounds = a.rounds or (1 if a.small else 5)
    runs = cases(a.small)
    with tempfile.TemporaryDirectory() as tmp:
        table = measure(runs, rounds, Path(tmp))
    print_table(table)
    full = not a.small and rounds >= 5
    size = f"{len(runs)} runs with their default outputs, median of {rounds} interleaved rounds"
    _results.write(a, _results.header("bench_whole_process", None, size, full), {"runs": table})
    return 0


if __name__ == "__main__":
    sys.exit(main())
