#!/usr/bin/env python3
"""The table of models of Shojaei et al. (2016) for the Ha & Bobaru benchmark, with all-PD added:

    python benches/bench_switching.py            # 4242-node and 64,000-node grids (about 10 minutes)
    python benches/bench_switching.py --small    # the 4242-node grid only
    python benches/bench_switching.py --fine     # the 64,000-node grid only
    python benches/bench_switching.py --repeat 9 # 9 rounds of runs on each grid

Models: all-PD; Model I (static partition, PD for x >= 41 mm); Models II and III (adaptive
switching, chi = 0.6 and 0.8, from 9 % PD around the notch tip), with the default bond-stretch
measure and, for comparison, Shojaei et al.'s literal relative-displacement measure
|u_j - u_i| / |x_j - x_i|. Prints PD % at t = 0 and at the end, steps, loop seconds
(summary.json loop_time_s of the median run), speed-up over all-PD, branching point and time,
and where each run's time goes (thread 0, the run of median loop time), and writes the rows to
benches/results/bench_switching.json (`_results`: at full size, or with --results DIR).

The rows of a grid run in rounds, each round running every row once, and a row's speed-up is
the median over the rounds of the all-PD loop time of the round over the row's: on a shared
virtual machine the speed drifts from minute to minute, and rows run one after the other would
compare different machines. The table also gives each row's fastest run ("best s") and the
all-PD row's fastest over it ("best x"): slowdowns from a busy host only add time, so the
fastest of several runs is the least disturbed (the estimate `timeit` uses). Without --repeat,
the 4242-node grid runs 15 rounds and the 64,000-node grid 5.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import tomllib
from pathlib import Path

import _results

import peripoint
from peripoint.case import validate

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"


def load(name: str) -> dict:
    return tomllib.loads((EX / f"ha_bobaru_2010_{name}.toml").read_text())


def on_fine_grid(raw: dict, fine: dict) -> dict:
    """The same model on the 64,000-node grid (dx = 0.25 mm, delta = 1 mm)."""
    raw = copy.deepcopy(raw)
    for key in ("discretization", "time", "no_fail", "traction", "notch", "geometry", "material"):
        raw[key] = copy.deepcopy(fine[key])
    raw["case"]["name"] += "_64k"
    return raw


def models(fine: dict | None) -> list[tuple[str, dict]]:
    pd, m1, m2, m3 = load("pd4242"), load("model1"), load("model2"), load("model3")
    rows = [("all-PD", pd), ("Model I", m1), ("Model II", m2), ("Model III", m3)]
    for label, base in (("Model II, rel. disp.", m2), ("Model III, rel. disp.", m3)):
        raw = copy.deepcopy(base)
        raw["switching"]["measure"] = "relative_displacement"
        raw["case"]["name"] += "_reldisp"
        rows.append((label, raw))
    if fine is not None:
        rows = [(label, on_fine_grid(raw, fine) if label != "all-PD" else fine) for label, raw in rows]
    return rows


def run_once(raw: dict, threads: int | None) -> dict:
    """The summary of one run, without pictures or VTU output."""
    raw = copy.deepcopy(raw)
    if threads:
        raw.setdefault("run", {})["threads"] = threads
    raw.setdefault("output", {}).update(vtu=False, damage_png=False)
    with tempfile.TemporaryDirectory() as out:
        return peripoint.run(validate(raw), out, progress=False, quiet=True)


def median_run(runs: list[dict]) -> dict:
    """The run of median loop time, with every run's loop time (in the order run) added."""
    ordered = sorted(runs, key=lambda s: s["loop_time_s"])
    return {**ordered[len(ordered) // 2], "loop_times_s": [s["loop_time_s"] for s in runs]}


def rounds(rows: list[tuple[str, dict]], threads: int | None, repeat: int) -> list[dict]:
    """Every row run `repeat` times in rounds (each round runs every row once), so that all
    rows see the machine alike: a shared virtual machine's speed drifts by tens of percent over
    a minute. Each row gets the run of median loop time and the speed-up over the first row,
    the median over the rounds of the ratio of the two loop times of a round, and the ratio of
    the two rows' fastest runs."""
    runs: list[list[dict]] = [[] for _ in rows]
    for _ in range(repeat):
        for k, (_, raw) in enumerate(rows):
            runs[k].append(run_once(raw, threads))
    ref = [s["loop_time_s"] for s in runs[0]]
    return [
        {
            **median_run(r),
            "speedup": statistics.median(a / s["loop_time_s"] for a, s in zip(ref, r)),
            "best_loop_time_s": min(s["loop_time_s"] for s in r),
            "speedup_best": min(ref) / min(s["loop_time_s"] for s in r),
        }
        for r in runs
    ]


def fmt(v, scale, spec):
    return format(v * scale, spec) if v is not None else "-"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    grid = p.add_mutually_exclusive_group()
    grid.add_argument("--small", action="store_true", help="the 4242-node grid only")
    grid.add_argument("--fine", action="store_true", help="the 64,000-node grid only")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument(
        "--repeat",
        type=int,
        default=None,
        help="rounds of runs on each grid (default 15 on the 4242-node grid, 5 on the 64,000-node one); "
        "each row shows its median run",
    )
    _results.add_arguments(p)
    a = p.parse_args()
    grids = []
    if not a.fine:
        grids.append(("4242-node grid", None, 15))
    if not a.small:
        grids.append(("64,000-node grid", tomllib.loads((EX / "ha_bobaru_2010.toml").read_text()), 5))
    head = (
        f"{'grid':<17} {'model':<22} {'PD % t=0':>8} {'PD % end':>8} {'steps':>6} {'loop s':>7} {'speed-up':>8} "
        f"{'best s':>7} {'best x':>6} "
        f"{'branch x mm':>11} {'branch t us':>11} {'switched':>8} {'late':>5}"
    )
    print(head)
    out = []
    sizes = []
    for grid, fine, default_rounds in grids:
        rows = models(fine)
        repeat = max(1, a.repeat if a.repeat is not None else default_rounds)
        sizes.append(f"{grid}, {repeat} round{'s' if repeat > 1 else ''}")
        for (label, _), s in zip(rows, rounds(rows, a.threads, repeat)):
            sw = s.get("switching", {})
            print(
                f"{grid:<17} {label:<22} {100 * s['pd_fraction_initial']:>8.1f} {100 * s['pd_fraction_final']:>8.1f} "
                f"{s['steps']:>6} {s['loop_time_s']:>7.3f} {s['speedup']:>8.2f} "
                f"{s['best_loop_time_s']:>7.3f} {s['speedup_best']:>6.2f} "
                f"{fmt(s['branching_x_m'], 1e3, '11.1f')} {fmt(s['branching_time_s'], 1e6, '11.1f')} "
                f"{sw.get('switched_nodes', 0):>8} {sw.get('late_switches', 0):>5}",
                flush=True,
            )
            out.append({**s, "grid": grid, "label": label, "rounds": repeat})
    print("\nwhere the loop time goes (thread 0, seconds):")
    names = ("integrate", "tractions", "forces", "bookkeeping", "waiting")
    print(f"{'grid':<17} {'model':<22} " + " ".join(f"{n:>12}" for n in names))
    for r in out:
        ph = r.get("loop_phases_s", {})
        print(f"{r['grid']:<17} {r['label']:<22} " + " ".join(f"{ph.get(n, 0.0):>12.3f}" for n in names))
    full = not (a.small or a.fine)
    threads = out[0]["threads"] if out else a.threads
    _results.write(a, _results.header("bench_switching", threads, "; ".join(sizes), full), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
