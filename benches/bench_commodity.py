#!/usr/bin/env python3
"""The hand-written pieces of commodity code that stay, against the library that does the same
job, at our sizes. One stays: the connected components of the crack analysis
(`peripoint.crack._largest_component`), against scipy's cKDTree.query_pairs and
csgraph.connected_components.

    python benches/bench_commodity.py                        # 5 timings per call, 5 imports
    python benches/bench_commodity.py --repeat 1 --imports 1  # reduced (the tests)

The main job (examples/ha_bobaru_2010.toml) analyses the crack at every crack-tip sample and once
at the end. Its crack is replayed here on its 64,000-node grid: from initiation at 8 µs (as the
job's summary.json has it) to the end it grows at a steady pace along a trunk that forks at
x = 68 mm into two branches at +-27 degrees, about 3 nodes wide like the job's damage band
(1,000 crack nodes at the end, as in its last frame). Each call is timed both ways; scipy's
import is timed once per run, in fresh interpreters that have already imported what a run
imports (the engine, numpy, matplotlib): no run imports scipy otherwise. Prints the figures and
writes benches/results/bench_commodity.json (`_results`: at the full size, or with
--results DIR).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import _results
import numpy as np

from peripoint.case import load_case
from peripoint.crack import _LINK_RADIUS, _largest_component

DEFAULT_REPEAT = 5
DEFAULT_IMPORTS = 5
MAIN_JOB = _results.ROOT / "examples" / "ha_bobaru_2010.toml"
DX = 0.25e-3
INITIATION_S = 8e-6
HALF_WIDTH = 1.6 * DX  # the painted band: 3 to 4 nodes across, as the job's damage band
# What a run has imported by the time it analyses the crack; then the scipy modules.
IMPORT_SCIPY = """
import time
import peripoint.runner, peripoint.plot
start = time.perf_counter()
import scipy.spatial, scipy.sparse.csgraph
print(time.perf_counter() - start)
"""


def scipy_largest_component(points: np.ndarray, radius: float) -> np.ndarray:
    """`_largest_component` with scipy (the same links, round-off slack and tie-breaking)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(points)
    if n <= 1:
        return np.arange(n)
    pairs = cKDTree(points).query_pairs(radius * (1.0 + 5e-10), output_type="ndarray")
    links = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(links, directed=False)
    size = np.bincount(label)
    return np.flatnonzero(label == label[np.argmax(size[label])])


def final_crack() -> np.ndarray:
    """The crack nodes of the main job's last frame, ordered by x (the order they break in)."""
    x, y = np.meshgrid((np.arange(400) + 0.5) * DX, (np.arange(160) + 0.5) * DX, indexing="ij")
    nodes = np.column_stack([x.ravel(), y.ravel()])
    tip, fork = np.array([0.05, 0.02]), np.array([0.068, 0.02])
    rise = (0.094 - fork[0]) * np.tan(np.radians(27.0))
    on_crack = np.zeros(len(nodes), dtype=bool)
    upper, lower = fork + np.array([0.026, rise]), fork + np.array([0.026, -rise])
    for a, b in ((tip, fork), (fork, upper), (fork, lower)):
        t = np.clip((nodes - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        on_crack |= np.linalg.norm(nodes - a - t[:, None] * (b - a), axis=1) < HALF_WIDTH
    crack = nodes[on_crack]
    return crack[np.argsort(crack[:, 0], kind="stable")]


def median_seconds(call, repeat: int) -> float:
    seconds = []
    for _ in range(repeat):
        start = time.perf_counter()
        call()
        seconds.append(time.perf_counter() - start)
    return statistics.median(seconds)


def import_seconds(times: int) -> float:
    runs = [
        float(
            subprocess.run(
                [sys.executable, "-c", IMPORT_SCIPY], capture_output=True, text=True, check=True
            ).stdout
        )
        for _ in range(times)
    ]
    return statistics.median(runs)


def analysis_times(case_path) -> np.ndarray:
    """When a run of the case analyses the crack [s]: at every crack-tip sample and at the end."""
    case = load_case(case_path)
    dt, every = case["time"]["dt"], case["output"]["tip_every"]
    steps = round(case["time"]["end"] / dt)
    samples = [*range(every, steps, every), steps]  # the last step a sample, a multiple or not
    return np.array([*samples, steps]) * dt  # then the end's analysis, for the summary


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=DEFAULT_REPEAT, help="calls per per-call timing")
    p.add_argument(
        "--imports", type=int, default=DEFAULT_IMPORTS, help="fresh interpreters timing the import"
    )
    _results.add_arguments(p)
    a = p.parse_args()

    crack = final_crack()
    radius = _LINK_RADIUS * DX
    times = analysis_times(MAIN_JOB)
    grown = np.clip((times - INITIATION_S) / (times[-1] - INITIATION_S), 0.0, 1.0)
    hand_s = scipy_s = 0.0
    same = True
    scipy_largest_component(crack[:2], radius)  # the imports, timed on their own below
    for share in grown:
        points = crack[: round(share * len(crack))]
        same &= np.array_equal(_largest_component(points, radius), scipy_largest_component(points, radius))
        hand_s += median_seconds(lambda points=points: _largest_component(points, radius), a.repeat)
        scipy_s += median_seconds(lambda points=points: scipy_largest_component(points, radius), a.repeat)
    last_hand_s = median_seconds(lambda: _largest_component(crack, radius), 5 * a.repeat)
    last_scipy_s = median_seconds(lambda: scipy_largest_component(crack, radius), 5 * a.repeat)
    import_s = import_seconds(a.imports)
    fig = {
        "crack_nodes_last_frame": len(crack),
        "calls_per_run": len(times),
        "same_nodes": bool(same),
        "hand_written_s_per_run": hand_s,
        "scipy_s_per_run": scipy_s,
        "scipy_import_s": import_s,
        "scipy_extra_s_per_run": scipy_s + import_s - hand_s,
        "hand_written_s_last_frame": last_hand_s,
        "scipy_s_last_frame": last_scipy_s,
    }
    print(
        f"connected components of the main job's crack, {len(times)} calls per run (the same nodes: {same}):"
    )
    print(
        f"  last frame, {len(crack):,} crack nodes: hand-written {1e3 * last_hand_s:.2f} ms, scipy {1e3 * last_scipy_s:.2f} ms"
    )
    print(
        f"  one run: hand-written {1e3 * hand_s:.0f} ms, scipy {1e3 * scipy_s:.0f} ms + {1e3 * import_s:.0f} ms import"
    )
    print(f"  scipy over one run: {1e3 * fig['scipy_extra_s_per_run']:+.0f} ms")
    full = a.repeat >= DEFAULT_REPEAT and a.imports >= DEFAULT_IMPORTS
    size = f"the main job's crack, {a.repeat} timings per call, {a.imports} imports"
    # The components are numpy and scipy on one thread.
    _results.write(a, _results.header("bench_commodity", 1, size, full), fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
