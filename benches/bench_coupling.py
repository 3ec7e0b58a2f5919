#!/usr/bin/env python3
"""All-PD against the coupled Model I (PD for x >= 41 mm, FPM elsewhere) on the 4242-node
grid of Shojaei et al. (2016) and on the 64,000-node grid (dx = 0.25 mm, delta = 1 mm, same partition):

    python benches/bench_coupling.py            # both grids (about a minute)
    python benches/bench_coupling.py --small    # the 4242-node grid only

Prints the PD fraction at t = 0 and at the end, steps, loop seconds, the speed-up of Model I
over all-PD and the crack figures of both, and writes them to benches/results/bench_coupling.json
(`_results`: at full size, or with --results DIR).
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import tomllib
from pathlib import Path

import _results

import peripoint
from peripoint.case import validate

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"


def coupled_variant(path: Path) -> dict:
    """The same case with the Model I partition."""
    raw = tomllib.loads(path.read_text())
    raw = copy.deepcopy(raw)
    raw["model"] = {"kind": "coupled"}
    raw["pd_zone"] = [{"x": [0.041, 0.1]}]
    raw.setdefault("fpm", {})["cloud_size"] = 9
    raw["case"]["name"] += "_model1"
    return raw


def run(raw: dict, threads: int | None) -> dict:
    if threads:
        raw = copy.deepcopy(raw)
        raw.setdefault("run", {})["threads"] = threads
    raw.setdefault("output", {}).update(vtu=False, damage_png=False)
    with tempfile.TemporaryDirectory() as out:
        return peripoint.run(validate(raw), out, progress=False)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true")
    p.add_argument("--threads", type=int, default=None)
    _results.add_arguments(p)
    a = p.parse_args()
    grids = [
        (
            "4242-node grid",
            tomllib.loads((EX / "ha_bobaru_2010_pd4242.toml").read_text()),
            tomllib.loads((EX / "ha_bobaru_2010_model1.toml").read_text()),
        )
    ]
    if not a.small:
        fine = EX / "ha_bobaru_2010.toml"
        grids.append(("64,000-node grid", tomllib.loads(fine.read_text()), coupled_variant(fine)))
    rows = []
    head = (
        f"{'grid':<18} {'model':<8} {'PD % t=0':>9} {'PD % end':>9} {'steps':>6} {'loop s':>8} {'speed-up':>9} "
        f"{'branch x mm':>12} {'branch t us':>12}"
    )
    print(head)
    for name, pd_raw, m1_raw in grids:
        pd = run(pd_raw, a.threads)
        m1 = run(m1_raw, a.threads)
        for label, s in (("all-PD", pd), ("Model I", m1)):
            speed = pd["loop_time_s"] / s["loop_time_s"]
            bx = s["branching_x_m"] * 1e3 if s["branching_x_m"] is not None else float("nan")
            bt = s["branching_time_s"] * 1e6 if s["branching_time_s"] is not None else float("nan")
            print(
                f"{name:<18} {label:<8} {100 * s['pd_fraction_initial']:>9.1f} {100 * s['pd_fraction_final']:>9.1f} "
                f"{s['steps']:>6} {s['loop_time_s']:>8.2f} {speed:>9.2f} {bx:>12.1f} {bt:>12.1f}"
            )
            rows.append(
                {
                    "grid": name,
                    "model": label,
                    "speedup": speed,
                    **{
                        k: s[k]
                        for k in (
                            "pd_fraction_initial",
                            "pd_fraction_final",
                            "steps",
                            "loop_time_s",
                            "threads",
                            "nodes",
                            "bonds",
                            "branching_x_m",
                            "branching_time_s",
                            "tips_final",
                        )
                    },
                }
            )
    size = "; ".join(f"{name}, one run each" for name, *_ in grids)
    threads = rows[0]["threads"] if rows else a.threads
    _results.write(a, _results.header("bench_coupling", threads, size, not a.small), rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
