#!/usr/bin/env python3
"""One body on one process against the same body over MPI ranks (`mpiexec -n N peripoint run`),
whole process and loop, where the ranks' loop time goes, weak scaling at 2 ranks, and the cost
per step projected to 64 and 512 ranks.

    python benches/bench_mpi.py              # the main job and the 512,000-node 3D plate, 3 rounds
    python benches/bench_mpi.py --body 2d    # the main job only
    python benches/bench_mpi.py --small      # the coarse 4,000-node plate and a 12,000-node 3D plate, 1 round (CI)

Bodies: the main job (64,000 nodes, the whole run) and the 3D plate of
`examples/ha_bobaru_2010_3d.toml` (512,000 nodes, its first 100 steps: the loop per step is
what scales, and the whole run takes an hour on 2 cores). Per body and configuration (median
over interleaved rounds): the wall time of `peripoint run` from here (with mpiexec's start),
summary.json's setup, loop and output seconds, the largest resident memory of a process, and for
the runs over ranks summary.json's `mpi`: halo nodes, messages and bytes per step, each rank's
seconds in its part of the steps and in the exchange (which includes waiting for the slowest
rank), and the load imbalance (the most compute seconds of a rank over the mean). The damage of
the last frame is checked to be the single process's bit for bit.

Weak scaling: one rank of one thread on half the body (x from 0 to half the length, the notch
half as long) against two ranks of one thread on the whole: the same nodes per rank, so a loop
time per step that stays the same is perfect weak scaling (efficiency 1).

Projection (`project`): a step on a rank costs a fixed part (the driver's calls and requests)
and a part per node it evaluates (its own and the band before), both fitted to the slowest
rank's compute seconds per step of two runs over 2 ranks of one thread, on the whole body and
on half of it, plus its exchange: a message of latency ALPHA_S per neighbour and its halo bytes
over a link of BETA_BYTES_PER_S, not overlapped (an upper bound: the exchange runs beside the
interior bands). Two cuts into 2, 64 and 512 parts: the engine's own into pair bands (`split`,
no run: each part's evaluated nodes and halo), which cannot cut a body into more parts than it
has bands, and a cut into boxes, the shape recursive coordinate bisection gives (the engine does
not cut so yet), with the halo of an inner box (`reach` layers beyond each face it shares) and a
message to each of its neighbours, diagonal ones included.

Writes benches/results/bench_mpi.json (`_results`: at full size, or with --results).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _results
import bench_performance
import numpy as np

from peripoint import load_case
from peripoint.case import parse_value
from peripoint.model import build_engine
from peripoint.output import read_frame

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"

# (label, ranks, threads per rank)
CONFIGURATIONS = [("1 rank x 2 threads", 1, 2), ("2 ranks x 1 thread", 2, 1), ("2 ranks x 2 threads", 2, 2)]
WEAK = ("weak: 1 rank x 1 thread, half the body", 1, 1)
HALF = ("2 ranks x 1 thread, half the body", 2, 1)

# The network of the projection: a 100 Gb/s InfiniBand (HDR) or Omni-Path link, its latency for
# a small message and its bandwidth for a large one, less the protocol's share.
ALPHA_S = 2e-6
BETA_BYTES_PER_S = 10e9
PROJECTED_RANKS = (2, 64, 512)

# (key, label, case file, settings, the settings of half the body)
BODIES = {
    "2d": (
        "the main job (64,000 nodes)",
        "ha_bobaru_2010.toml",
        [],
        ["geometry.x=[0.0,0.05]", "notch.0.end=[0.025,0.02]"],
    ),
    "3d": (
        "the 3D plate (512,000 nodes), its first 100 steps",
        "ha_bobaru_2010_3d.toml",
        ["time.end=2.5e-6", "output.frames=1"],
        ["geometry.x=[0.0,0.05]", "notch.0.end=[0.025,0.02]"],
    ),
}
SMALL = {
    "2d": (
        "the coarse plate (4,000 nodes)",
        "ha_bobaru_2010_coarse.toml",
        ["time.dt=5e-8", "time.end=20e-6", "output.frames=2"],
        ["geometry.x=[0.0,0.05]", "notch.0.end=[0.025,0.02]"],
    ),
    "3d": (
        "a 3D plate (12,000 nodes)",
        "ha_bobaru_2010_3d_coarse.toml",
        [
            "geometry.z=[0.0,0.003]",
            "discretization.spacing=1e-3",
            "discretization.horizon=3e-3",
            "time.dt=50e-9",
            "time.end=2e-6",
            "output.frames=1",
        ],
        ["geometry.x=[0.0,0.05]", "notch.0.end=[0.025,0.02]"],
    ),
}

# Runs a command and reports the largest resident memory of its processes (the ranks are
# children of mpiexec's proxies; RUSAGE_CHILDREN covers every descendant that was waited for).
_PEAK = (
    "import resource, subprocess, sys\n"
    "r = subprocess.run(sys.argv[1:], capture_output=True)\n"
    "sys.stderr.buffer.write(r.stderr)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
    "sys.exit(r.returncode)\n"
)


def mpiexec() -> str:
    found = shutil.which(
        "mpiexec", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ["PATH"]])
    )
    if found is None:
        raise SystemExit('bench_mpi: no mpiexec; install the mpi extra: python -m pip install ".[mpi]"')
    return found


def run_once(case: Path, sets: list[str], ranks: int, threads: int, out: Path) -> dict:
    cmd = bench_performance.peripoint_command(case, out)
    for s in [*sets, f"run.threads={threads}"]:
        cmd += ["--set", s]
    if ranks > 1:
        cmd = [mpiexec(), "-n", str(ranks), *cmd]
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _PEAK, *cmd], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"bench_mpi: {' '.join(cmd)} failed:\n{r.stderr}")
    s = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    frames = sorted(f for f in os.listdir(out) if f.endswith((".vtu", ".pvtu")))
    return {
        "wall_s": wall,
        "setup_s": s["setup_time_s"],
        "loop_s": s["loop_time_s"],
        "output_s": s["output_time_s"],
        "max_rss_mb": int(r.stdout.split()[-1]) / 1024,
        "nodes": s["nodes"],
        "bonds": s["bonds"],
        "steps": s["steps_done"],
        "mpi": s.get("mpi"),
        "damage": read_frame(out / frames[-1])[1]["damage"],
    }


def project(case: Path, sets: list[str], half: list[str], two: dict, two_half: dict) -> dict:
    """The cost per step at PROJECTED_RANKS (module docstring): for the engine's own cut of the
    body into pair bands where it can be cut that far, and for a cut into boxes (recursive
    coordinate bisection, which the engine does not do yet) from the box's halo."""

    def body(extra):
        c = load_case(case, **{k: parse_value(v) for k, _, v in (s.partition("=") for s in [*sets, *extra])})
        engine, grid, _ = build_engine(c)
        return c, engine, grid

    def evaluated(engine, p):
        return max(hi - rlo for lo, hi, rlo, _ in engine.split(p, 0))

    # A step's cost on a rank: a fixed part (the driver's calls and requests) and a part per
    # node it evaluates, from the compute seconds per step of the 2-rank runs on the whole
    # body and on half of it.
    n1 = evaluated(body(half)[1], 2)
    c, engine, grid = body([])
    n2 = evaluated(engine, 2)
    t1, t2 = (max(r["compute_s"]) / r["steps"] for r in (two_half, two))
    per_node = (t2 - t1) / (n2 - n1)
    if per_node <= 0:  # a noisy reading of a small body: all of it per node
        per_node = t2 / n2
    fixed = max(0.0, t2 - per_node * n2)
    positions = np.asarray(grid.positions)
    dim = positions.shape[1]
    counts = [len(np.unique(np.round(positions[:, d], 12))) for d in range(dim)]
    reach = math.ceil(c["discretization"]["horizon"] / min(grid.spacing) - 1e-9)

    def cost(evaluated: int, halo: int, messages: int) -> dict:
        compute = fixed + per_node * evaluated
        exchange = messages * ALPHA_S + halo * dim * 8 / BETA_BYTES_PER_S
        return {
            "halo_nodes": halo,
            "messages": messages,
            "compute_s_per_step": compute,
            "exchange_s_per_step": exchange,
            "step_s": compute + exchange,
            "exchange_share": exchange / (compute + exchange),
        }

    bands, boxes = [], []
    for p in PROJECTED_RANKS:
        try:
            parts = engine.split(p, 0)
        except Exception as e:
            bands.append({"ranks": p, "cut": False, "why": str(e)})
        else:
            halo = max((lo - rlo) + (rhi - hi) for lo, hi, rlo, rhi in parts)
            evaluated = max(hi - rlo for lo, hi, rlo, _ in parts)
            bands.append(
                {
                    "ranks": p,
                    "cut": True,
                    "nodes_per_rank": max(hi - lo for lo, hi, _, _ in parts),
                    **cost(evaluated, halo, 2),
                }
            )
        shape = _box_grid(p, counts)
        side = [n / q for n, q in zip(counts, shape)]
        own = math.prod(side)
        # An inner box reads `reach` layers beyond each face it shares (its worst case), and
        # evaluates the pairs across its faces once more (half its halo's bonds).
        halo = math.prod(s + 2 * reach * (q > 1) for s, q in zip(side, shape)) - own
        messages = 3 ** sum(q > 1 for q in shape) - 1
        boxes.append(
            {
                "ranks": p,
                "boxes": shape,
                "nodes_per_rank": round(own),
                **cost(round(own + halo / 2), round(halo), messages),
            }
        )
    for rows in (bands, boxes):
        base = rows[0]["step_s"]
        for r in rows:
            if r.get("cut", True):
                r["efficiency_over_2_ranks"] = base / r["step_s"] * PROJECTED_RANKS[0] / r["ranks"]
    return {
        "network": {"alpha_s": ALPHA_S, "beta_bytes_per_s": BETA_BYTES_PER_S},
        "grid": counts,
        "reach_nodes": reach,
        "fixed_s_per_step": fixed,
        "s_per_node_and_step": per_node,
        "bands": bands,
        "boxes": boxes,
    }


def _box_grid(p: int, counts: list[int]) -> list[int]:
    """The split of `p` ranks over the axes (a product equal to p) whose boxes have the least
    surface for the nodes `counts` along each axis: recursive coordinate bisection's shape."""
    best, best_surface = None, math.inf
    for shape in _factorisations(p, len(counts)):
        if any(q > n for q, n in zip(shape, counts)):
            continue
        side = [n / q for n, q in zip(counts, shape)]
        surface = sum(math.prod(side) / s for s, q in zip(side, shape) if q > 1)
        if surface < best_surface:
            best, best_surface = shape, surface
    return best or [p, *[1] * (len(counts) - 1)]


def _factorisations(p: int, axes: int):
    if axes == 1:
        yield [p]
        return
    for q in range(1, p + 1):
        if p % q == 0:
            for rest in _factorisations(p // q, axes - 1):
                yield [q, *rest]


def bench_body(key: str, body, rounds: int, tmp: Path) -> dict:
    label, name, sets, half = body
    case = EX / name
    configurations = [*CONFIGURATIONS, WEAK, HALF]
    halves = (WEAK[0], HALF[0])
    readings: dict[str, list[dict]] = {c[0]: [] for c in configurations}
    for _ in range(rounds):
        for c, ranks, threads in configurations:
            these = [*sets, *half] if c in halves else sets
            readings[c].append(run_once(case, these, ranks, threads, tmp / f"{key}r{ranks}t{threads}"))
    reference = readings[CONFIGURATIONS[0][0]][-1]
    table = []
    for c, ranks, threads in configurations:
        rs = readings[c]
        row = {"configuration": c, "ranks": ranks, "threads": threads, "rounds": len(rs)}
        for k in ("wall_s", "setup_s", "loop_s", "output_s", "max_rss_mb"):
            row[k] = statistics.median(r[k] for r in rs)
        row["nodes"], row["bonds"], row["steps"] = rs[-1]["nodes"], rs[-1]["bonds"], rs[-1]["steps"]
        if c not in halves:
            row["damage_as_one_process"] = bool(np.array_equal(rs[-1]["damage"], reference["damage"]))
        m = rs[-1]["mpi"]
        if m is not None:
            for k in ("halo_nodes", "messages_per_step", "halo_bytes_per_step", "load_imbalance"):
                row[k] = m[k]
            # Per rank, medians over the rounds.
            for k in ("compute_s", "exchange_s"):
                row[k] = [statistics.median(r["mpi"][k][q] for r in rs) for q in range(ranks)]
        table.append(row)
    two, weak, two_half = table[1], table[3], table[4]
    weak_efficiency = (weak["loop_s"] / weak["steps"]) / (two["loop_s"] / two["steps"])
    return {
        "body": label,
        "case": f"examples/{name}",
        "settings": sets,
        "runs": table,
        "weak_scaling_efficiency": weak_efficiency,
        "projection": project(case, sets, half, two, two_half),
    }


def report(result: dict, rounds: int) -> None:
    runs = result["runs"]
    print(
        f"\n{result['body']}: {runs[0]['nodes']} nodes, {runs[0]['bonds']} bonds, {runs[0]['steps']} steps, "
        f"median of {rounds} rounds"
    )
    print(
        "| configuration | wall | loop | memory | halo per step | exchange (per rank) | imbalance | damage as 1 process |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in runs:
        halo = (
            f"{r['messages_per_step']} msgs, {r['halo_bytes_per_step'] / 1e3:.1f} kB"
            if "halo_nodes" in r
            else ""
        )
        exchange = ", ".join(f"{x:.2f} s" for x in r.get("exchange_s", []))
        imbalance = f"{r['load_imbalance']:.3f}" if r.get("load_imbalance") else ""
        same = {True: "yes", False: "NO", None: ""}[r.get("damage_as_one_process")]
        print(
            f"| {r['configuration']} | {r['wall_s']:.2f} s | {r['loop_s']:.2f} s | {r['max_rss_mb']:.0f} MB "
            f"| {halo} | {exchange} | {imbalance} | {same} |"
        )
    print(
        f"weak scaling at 2 ranks (loop per step, half the body on 1 rank over the whole on 2): "
        f"efficiency {result['weak_scaling_efficiency']:.2f}"
    )
    pr = result["projection"]
    print(
        f"projected cost per step ({pr['fixed_s_per_step'] * 1e6:.0f} us fixed + "
        f"{pr['s_per_node_and_step'] * 1e9:.1f} ns per node evaluated; network "
        f"{pr['network']['alpha_s'] * 1e6:.0f} us latency, {pr['network']['beta_bytes_per_s'] / 1e9:.0f} GB/s)"
    )
    print(
        "| cut | ranks | nodes per rank | halo nodes | messages | compute | exchange | step | efficiency over 2 ranks |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for cut, rows in (("pair bands (the engine)", pr["bands"]), ("boxes (model)", pr["boxes"])):
        for r in rows:
            if not r.get("cut", True):
                print(f"| {cut} | {r['ranks']} | cannot be cut: {r['why']} | | | | | | |")
                continue
            print(
                f"| {cut} | {r['ranks']} | {r['nodes_per_rank']} | {r['halo_nodes']} | {r['messages']} "
                f"| {r['compute_s_per_step'] * 1e3:.3f} ms | {r['exchange_s_per_step'] * 1e3:.3f} ms "
                f"| {r['step_s'] * 1e3:.3f} ms | {r['efficiency_over_2_ranks']:.2f} |"
            )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="the reduced bodies, one round")
    p.add_argument("--body", choices=("2d", "3d", "all"), default="all", help="which body (default: both)")
    p.add_argument("--rounds", type=int, default=None, help="interleaved rounds (default 3; 1 with --small)")
    _results.add_arguments(p)
    a = p.parse_args()
    rounds = a.rounds or (1 if a.small else 3)
    bodies = SMALL if a.small else BODIES
    keys = ["2d", "3d"] if a.body == "all" else [a.body]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for key in keys:
            results.append(bench_body(key, bodies[key], rounds, Path(tmp)))
            report(results[-1], rounds)
    full = not a.small and rounds >= 3 and a.body == "all"
    size = (
        f"{' and '.join(r['body'] for r in results)}; {len(CONFIGURATIONS) + 2} configurations each, "
        f"median of {rounds} interleaved rounds"
    )
    _results.write(a, _results.header("bench_mpi", None, size, full), {"bodies": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
