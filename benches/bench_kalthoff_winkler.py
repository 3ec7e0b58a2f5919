#!/usr/bin/env python3
"""The Kalthoff-Winkler plate, all PD against adaptive switching (Model II, chi = 0.6):

    python benches/bench_kalthoff_winkler.py             # 320,000 nodes, 3 rounds (about 5 minutes)
    python benches/bench_kalthoff_winkler.py --small     # dx = 0.5 mm, delta = 1.5 mm (80,000 nodes)
    python benches/bench_kalthoff_winkler.py --repeat 5  # 5 rounds

Rows: examples/kalthoff_winkler.toml as it runs (all PD at 0.8 x PD's stable step); the same
all-PD plate at the adaptive run's time step (0.8 x FPM's stable step, smaller than PD's: the
models compared at one step, as the seed's table of Models I to III is); and
examples/kalthoff_winkler_adaptive.toml. Each row prints the PD share at t = 0 and at the end,
the steps and time step, the loop and whole-run seconds (summary.json loop_time_s and
wall_time_s: setup, loop and outputs, VTU frames left out), the crack angle at each notch tip
(summary.json crack_angles_deg) and the adaptive run's speed-up over each all-PD row, the
median over the rounds of the ratio of the two runs of a round (rows run in rounds, so that a
shared machine's drift affects every row alike). Writes benches/results/bench_kalthoff_winkler.json
(`_results`: at full size, or with --results DIR).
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
SMALL = {"spacing": 0.5e-3, "horizon": 1.5e-3}  # the size of tests/test_kalthoff_winkler.py


def load(name: str, small: bool) -> dict:
    raw = tomllib.loads((EX / f"{name}.toml").read_text())
    if small:
        raw["discretization"].update(SMALL)
    raw["output"].update(vtu=False)
    return raw


def time_step_of(raw: dict) -> float:
    """The time step a case runs at (its body built, not run)."""
    engine, _, _ = peripoint.build_engine(validate(raw))
    return engine.dt


def rows(small: bool) -> list[tuple[str, dict]]:
    pd, adaptive = load("kalthoff_winkler", small), load("kalthoff_winkler_adaptive", small)
    same_step = copy.deepcopy(pd)
    same_step["time"]["dt"] = time_step_of(adaptive)
    same_step["case"]["name"] += "_same_dt"
    return [("all-PD", pd), ("all-PD, adaptive's dt", same_step), ("adaptive, chi = 0.6", adaptive)]


def run_once(raw: dict, threads: int | None) -> dict:
    raw = copy.deepcopy(raw)
    if threads:
        raw.setdefault("run", {})["threads"] = threads
    with tempfile.TemporaryDirectory() as out:
        return peripoint.run(validate(raw), out, progress=False, quiet=True)


def median_ratio(ref: list[dict], runs: list[dict], key: str) -> float:
    return statistics.median(a[key] / b[key] for a, b in zip(ref, runs))


def measure(table: list[tuple[str, dict]], threads: int | None, repeat: int) -> list[dict]:
    """Every row `repeat` times in rounds; each row its run of median loop time, and the last
    row's (the adaptive run's) speed-ups over the all-PD rows."""
    runs: list[list[dict]] = [[] for _ in table]
    for _ in range(repeat):
        for k, (_, raw) in enumerate(table):
            runs[k].append(run_once(raw, threads))
    out = []
    for (label, _), r in zip(table, runs):
        median = sorted(r, key=lambda s: s["loop_time_s"])[len(r) // 2]
        out.append({"label": label, **median, "loop_times_s": [s["loop_time_s"] for s in r]})
    adaptive = runs[-1]
    out[-1]["speedup"] = {
        ref_label: {
            "loop": median_ratio(ref, adaptive, "loop_time_s"),
            "wall": median_ratio(ref, adaptive, "wall_time_s"),
        }
        for (ref_label, _), ref in zip(table[:-1], runs[:-1])
    }
    return out


def angles(s: dict) -> str:
    return ", ".join("-" if a is None else f"{a:+.1f}" for a in s["crack_angles_deg"])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="dx = 0.5 mm, delta = 1.5 mm (80,000 nodes)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument(
        "--repeat", type=int, default=3, help="rounds of runs (default 3); each row shows its median run"
    )
    _results.add_arguments(p)
    a = p.parse_args()
    repeat = max(1, a.repeat)
    out = measure(rows(a.small), a.threads, repeat)
    print(
        f"{'run':<22} {'nodes':>7} {'PD % t=0':>8} {'PD % end':>8} {'steps':>6} {'dt ns':>6} {'loop s':>7} "
        f"{'wall s':>7} {'setup s':>7} {'init us':>7}  crack angles (deg)"
    )
    for s in out:
        print(
            f"{s['label']:<22} {s['nodes']:>7} {100 * s['pd_fraction_initial']:>8.1f} "
            f"{100 * s['pd_fraction_final']:>8.1f} {s['steps']:>6} {s['dt_s'] * 1e9:>6.1f} "
            f"{s['loop_time_s']:>7.2f} {s['wall_time_s']:>7.2f} {s['setup_time_s']:>7.2f} "
            f"{s['initiation_time_s'] * 1e6:>7.1f}  {angles(s)}",
            flush=True,
        )
    pd, adaptive = out[0], out[-1]
    print("\nadaptive against all-PD (median over the rounds of the ratio of a round's two runs):")
    for ref, x in adaptive["speedup"].items():
        print(f"  over {ref:<22} loop {x['loop']:.2f}x, whole run {x['wall']:.2f}x")
    print(
        "  crack angle difference "
        + ", ".join(f"{b - c:+.1f}" for b, c in zip(adaptive["crack_angles_deg"], pd["crack_angles_deg"]))
        + " deg"
    )
    size = f"{pd['nodes']:,} nodes, {repeat} round{'s' if repeat > 1 else ''}"
    threads = out[0]["threads"]
    _results.write(a, _results.header("bench_kalthoff_winkler", threads, size, not a.small), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
