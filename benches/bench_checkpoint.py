#!/usr/bin/env python3
"""Checkpoints of the Ha & Bobaru benchmark: their size against the raw state arrays, the time
to write one, and what writing one every 200 steps costs the run:

    python benches/bench_checkpoint.py            # the 64,000-node benchmark (about a minute)
    python benches/bench_checkpoint.py --small    # the 4,000-node coarse case (seconds)

Runs the case as it is (its VTU frames, crack-tip samples and damage.png) with
`output.checkpoint_every = 200` and without checkpoints, alternating, --repeat times each
(--no-output: without VTU frames and picture). Prints the checkpoint's size and the raw state
bytes (the sum of `nbytes` of the arrays of `engine.state()` at the last step), the size of a
checkpoint with the bond arrays stored whole, the seconds per write, the write cost (seconds
spent writing checkpoints over the wall time of the same run, and over its loop time) and the
wall time of both runs, and writes them to benches/results/bench_checkpoint.json (`_results`: at
full size, or with --results DIR).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import _results
import numpy as np

import peripoint
from peripoint import checkpoint
from peripoint.case import load_case

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"


def state_bytes(state: dict) -> int:
    return sum(
        sum(a.nbytes for a in v) if isinstance(v, list) else np.asarray(v).nbytes for v in state.values()
    )


def one_run(
    case_path: Path, every: int | None, threads: int | None, output: bool
) -> tuple[dict, dict | None]:
    sets = {} if output else {"output.vtu": False, "output.damage_png": False}
    if every:
        sets["output.checkpoint_every"] = every
    if threads:
        sets["run.threads"] = threads
    case = load_case(case_path, **sets)
    with tempfile.TemporaryDirectory() as out:
        s = peripoint.run(case, out, progress=False, quiet=True)
        files = None
        if every:
            path = Path(out) / checkpoint.FILE_NAME
            ck = checkpoint.load(path)
            fresh = peripoint.build_engine(case)[0].state()
            state = ck.engine_state(fresh)
            # The same checkpoint with the bond arrays whole (what a run without a kept
            # reference, e.g. one interrupted before its first checkpoint, writes).
            members = {k: v for k, v in ck.members.items() if not k.startswith("engine.bond_")}
            for k in checkpoint.BOND_ARRAYS:
                members[f"engine.{k}"] = state[k]
            t0 = time.perf_counter()
            full = checkpoint.save(Path(out) / "full.npz", members)
            full_s = time.perf_counter() - t0
            files = {
                "checkpoint_bytes": path.stat().st_size,
                "state_bytes": state_bytes(state),
                "full_checkpoint_bytes": full,
                "full_write_s": full_s,
                "step": ck.step,
            }
    return s, files


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="the 4,000-node coarse case")
    p.add_argument("--every", type=int, default=200, help="steps between checkpoints (default 200)")
    p.add_argument("--repeat", type=int, default=None, help="runs of each kind (default 2, --small 1)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--no-output", action="store_true", help="no VTU frames and no picture")
    _results.add_arguments(p)
    a = p.parse_args()
    case = EX / ("ha_bobaru_2010_coarse.toml" if a.small else "ha_bobaru_2010.toml")
    repeat = a.repeat or (1 if a.small else 2)

    with_ck, without, files = [], [], None
    for _ in range(repeat):
        s, files = one_run(case, a.every, a.threads, not a.no_output)
        with_ck.append(s)
        without.append(one_run(case, None, a.threads, not a.no_output)[0])

    def med(runs, key):
        return statistics.median(r[key] for r in runs)

    n = with_ck[0]["checkpoints_written"]
    write_s = med(with_ck, "checkpoint_time_s") / n
    cost = statistics.median(r["checkpoint_time_s"] / r["wall_time_s"] for r in with_ck)
    cost_loop = statistics.median(r["checkpoint_time_s"] / r["loop_time_s"] for r in with_ck)
    wall_with, wall_without = med(with_ck, "wall_time_s"), med(without, "wall_time_s")
    fig = {
        "case": with_ck[0]["case"],
        "nodes": with_ck[0]["nodes"],
        "bonds": with_ck[0]["bonds"],
        "steps": with_ck[0]["steps"],
        "threads": with_ck[0]["threads"],
        "checkpoint_every": a.every,
        "checkpoints_written": n,
        **files,
        "size_ratio": files["checkpoint_bytes"] / files["state_bytes"],
        "full_size_ratio": files["full_checkpoint_bytes"] / files["state_bytes"],
        "write_s": write_s,
        "write_cost": cost,
        "write_cost_of_loop": cost_loop,
        "wall_with_checkpoints_s": wall_with,
        "wall_without_checkpoints_s": wall_without,
        "loop_with_checkpoints_s": med(with_ck, "loop_time_s"),
        "loop_without_checkpoints_s": med(without, "loop_time_s"),
        "outputs": not a.no_output,
        "repeat": repeat,
    }
    mb = 1e6
    print(
        f"{fig['case']}: {fig['nodes']} nodes, {fig['bonds']} bonds, {fig['steps']} steps, {fig['threads']} threads"
    )
    print(f"raw state arrays at step {files['step']}: {files['state_bytes'] / mb:.2f} MB")
    print(
        f"checkpoint: {files['checkpoint_bytes'] / mb:.2f} MB = {fig['size_ratio']:.3f} x the raw state "
        f"(bond arrays as changes since the fresh body)"
    )
    print(
        f"checkpoint with whole bond arrays: {files['full_checkpoint_bytes'] / mb:.2f} MB = "
        f"{fig['full_size_ratio']:.3f} x, written in {files['full_write_s']:.3f} s"
    )
    print(f"write: {write_s * 1e3:.1f} ms per checkpoint ({n} in the run, every {a.every} steps)")
    print(
        f"write cost: {100 * cost:.2f} % of the run's wall time, {100 * cost_loop:.2f} % of its loop time "
        f"(checkpoint seconds over the run's seconds, median of {repeat})"
    )
    print(
        f"run with checkpoints {wall_with:.2f} s, without {wall_without:.2f} s "
        f"({100 * (wall_with / wall_without - 1):+.1f} %, includes the run-to-run noise)"
    )
    size = f"{fig['nodes']:,} nodes, {fig['steps']:,} steps, checkpoints every {a.every}, median of {repeat}"
    full = not a.small and a.every == 200 and not a.no_output
    _results.write(a, _results.header("bench_checkpoint", fig["threads"], size, full), fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
