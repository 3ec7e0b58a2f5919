#!/usr/bin/env python3
"""Crack-path analysis (`peripoint.crack.analyse`) on a 64,000-node damage field, the size of
the main job, which the run driver calls at every crack-tip sample (every 10 steps):

    python benches/bench_crack.py              # 20 calls, median and fastest
    python benches/bench_crack.py --repeat 3   # fewer calls (the test suite runs that)

The field is synthetic: a cell-centred 400 x 160 grid (0.25 mm), a notch from the left edge to
the plate centre, and a trunk that forks at x = 68 mm into two branches at +-27 degrees, each
painted 16 spacings wide (about 5,000 crack nodes, a wider damage zone than a real run has).
Prints the seconds per call and writes them to benches/results/bench_crack.json (`_results`: at
the default 20 calls, or with --results DIR).
"""

from __future__ import annotations

import argparse
import statistics
import time

import _results
import numpy as np

from peripoint.crack import analyse

DX = 0.25e-3
DEFAULT_REPEAT = 20
NOTCH = (0.0, 0.02, 0.05, 0.02)


def field():
    x, y = np.meshgrid((np.arange(400) + 0.5) * DX, (np.arange(160) + 0.5) * DX, indexing="ij")
    pts = np.column_stack([x.ravel(), y.ravel()])
    damage = np.zeros(len(pts))
    tip, fork = np.array([0.05, 0.02]), np.array([0.068, 0.02])
    dy = (0.094 - fork[0]) * np.tan(np.radians(27.0))
    for a, b in ((tip, fork), (fork, fork + np.array([0.026, dy])), (fork, fork + np.array([0.026, -dy]))):
        ab = b - a
        t = np.clip((pts - a) @ ab / (ab @ ab), 0.0, 1.0)
        damage[np.linalg.norm(pts - a - t[:, None] * ab, axis=1) < 8 * DX] = 1.0
    return pts, damage


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=DEFAULT_REPEAT)
    _results.add_arguments(p)
    a = p.parse_args()
    pts, damage = field()
    state = analyse(pts, damage, 0.6, DX, [NOTCH], 2e-3)  # warm-up
    seconds = []
    for _ in range(a.repeat):
        t = time.perf_counter()
        analyse(pts, damage, 0.6, DX, [NOTCH], 2e-3)
        seconds.append(time.perf_counter() - t)
    fig = {
        "nodes": len(pts),
        "crack_nodes": len(state.crack_nodes),
        "tips": len(state.tips),
        "calls": a.repeat,
        "median_s": statistics.median(seconds),
        "fastest_s": min(seconds),
    }
    print(
        f"crack analysis, {fig['nodes']:,} nodes, {fig['crack_nodes']:,} crack nodes, {fig['tips']} tips: "
        f"median {1e3 * fig['median_s']:.1f} ms, fastest {1e3 * fig['fastest_s']:.1f} ms per call "
        f"over {a.repeat} calls"
    )
    size = f"{fig['nodes']:,} nodes, {a.repeat} calls"
    # The analysis is numpy and scipy on one thread.
    _results.write(a, _results.header("bench_crack", 1, size, a.repeat >= DEFAULT_REPEAT), fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
