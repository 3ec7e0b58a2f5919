"""The run loop driver: builds the body, advances the engine between output events, and
writes the outputs and summary. The time loop itself runs inside the engine (no Python per step)."""

from __future__ import annotations

import math
import os
import platform
import resource
import sys
import time as _time
from pathlib import Path

import numpy as np

from . import crack
from .case import Case
from .model import build_engine
from .output import VtuSeries, write_energy_csv, write_json, write_tip_csv
from .plot import save_damage_png

NODE_KIND_PD = 0  # node_kind in the VTU files: 0 = PD (FPM = 1 once it exists)


def _events(steps: int, every: int) -> set[int]:
    return set(range(every, steps + 1, every)) | {steps}


def run(case: Case, out_dir: str | Path, progress: bool | None = None, quiet: bool = False) -> dict:
    """Run a validated case, write every output into `out_dir` and return the summary dict."""
    wall0 = _time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    o = case["output"]

    t0 = _time.perf_counter()
    engine, grid, derived = build_engine(case)
    setup_time = _time.perf_counter() - t0
    steps = derived["steps"]
    dt = engine.dt
    spacing = math.sqrt(grid.spacing[0] * grid.spacing[1])
    notches = [(*n["start"], *n["end"]) for n in case["notch"]]
    threshold = o["damage_threshold"]
    min_branch = o["min_branch_length"] or 2.0 * derived["horizon_m"]
    frame_every = o["every"] or max(1, round(steps / o["frames"]))
    frame_steps = _events(steps, frame_every)
    tip_steps = _events(steps, o["tip_every"])

    output_time = 0.0
    loop_time = 0.0
    series = None
    if o["vtu"]:
        series = VtuSeries(out, case.name, grid.positions, np.full(grid.nodes, NODE_KIND_PD))
    first_damage_time = np.full(grid.nodes, np.inf)
    clear = crack.clear_of_notches(grid.positions, spacing, notches)
    tip_samples: list[tuple[float, list[tuple[float, float]]]] = []
    initiation_time = None

    def sample_tips(t: float):
        nonlocal initiation_time
        dmg = engine.damage()
        mask = crack.crack_nodes(grid.positions, dmg, threshold, spacing, notches, clear)
        newly = mask & ~np.isfinite(first_damage_time)
        first_damage_time[newly] = t
        if initiation_time is None and mask.any():
            initiation_time = t
        state = crack.analyse(grid.positions, dmg, threshold, spacing, notches, min_branch, clear)
        tip_samples.append((t, state.tips))

    def write_frame():
        if series is not None:
            series.write(engine.time, engine.displacement(), engine.velocity(), engine.damage())

    t0 = _time.perf_counter()
    write_frame()
    sample_tips(0.0)
    output_time += _time.perf_counter() - t0

    show = progress if progress is not None else case["run"]["progress"] and sys.stderr.isatty() and not quiet
    bar = None
    if show:
        from tqdm import tqdm

        bar = tqdm(total=steps, unit="step", desc=case.name, dynamic_ncols=True, leave=False)
    stops = sorted(frame_steps | tip_steps)
    done = 0
    try:
        for stop in stops:
            t0 = _time.perf_counter()
            engine.run(stop - done)
            loop_time += _time.perf_counter() - t0
            if bar is not None:
                bar.update(stop - done)
                bar.set_postfix_str(f"t = {engine.time * 1e6:.2f} us")
            done = stop
            t0 = _time.perf_counter()
            if stop in tip_steps:
                sample_tips(engine.time)
            if stop in frame_steps:
                write_frame()
            output_time += _time.perf_counter() - t0
    finally:
        if bar is not None:
            bar.close()

    t0 = _time.perf_counter()
    damage = engine.damage()
    final = crack.analyse(grid.positions, damage, threshold, spacing, notches, min_branch, clear)
    t_branch = crack.branching_time(grid.positions, first_damage_time, final, spacing)
    history = engine.take_energy_history()
    write_energy_csv(out / "energy.csv", history)
    write_tip_csv(out / "crack_tip.csv", tip_samples)
    if o["damage_png"]:
        title = f"{case.name}: damage at t = {engine.time * 1e6:.1f} µs"
        save_damage_png(
            out / "damage.png", grid.positions, damage, spacing, title, final.tips, final.branch_point
        )
    output_time += _time.perf_counter() - t0

    bond_updates = engine.directed_bonds * steps
    summary = {
        "case": case.name,
        "peripoint_version": _version(),
        "nodes": engine.nodes,
        "bonds": engine.bonds,
        "broken_bonds": engine.broken_bonds,
        "steps": steps,
        "dt_s": dt,
        "dt_stable_s": engine.dt_stable,
        "end_time_s": engine.time,
        "setup_time_s": setup_time,
        "loop_time_s": loop_time,
        "output_time_s": output_time,
        "wall_time_s": _time.perf_counter() - wall0,
        "threads": engine.threads,
        "bond_updates_per_s": bond_updates / loop_time if loop_time > 0 else None,
        "bytes_per_bond": engine.bytes_per_bond,
        "peak_memory_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "micromodulus_N_per_m6": derived["micromodulus_N_per_m6"],
        "critical_stretch": derived["critical_stretch"],
        "horizon_m": derived["horizon_m"],
        "spacing_m": derived["spacing_m"],
        "damage_threshold": threshold,
        "initiation_time_s": initiation_time,
        "branching_time_s": t_branch,
        "branching_x_m": final.branch_point[0] if final.branch_point else None,
        "branching_y_m": final.branch_point[1] if final.branch_point else None,
        "tips_final": [list(t) for t in final.tips],
        "energy_final_J": dict(zip(("kinetic", "elastic", "external_work"), history[-1, 2:].tolist()))
        if len(history)
        else None,
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
    }
    write_json(out / "summary.json", summary)
    return summary


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("peripoint")
    except Exception:
        return "unknown"


def one_line(summary: dict, out_dir) -> str:
    """The report printed at the end of a CLI run."""
    s = summary
    parts = [
        f"{s['case']}: {s['nodes']} nodes, {s['bonds']} bonds, {s['steps']} steps",
        f"loop {s['loop_time_s']:.2f} s, total {s['wall_time_s']:.2f} s on {s['threads']} threads",
    ]
    if s["branching_x_m"] is not None:
        parts.append(
            f"branching at x = {s['branching_x_m'] * 1e3:.1f} mm, t = {s['branching_time_s'] * 1e6:.1f} us"
        )
    elif s["initiation_time_s"] is not None:
        parts.append(f"crack initiated at t = {s['initiation_time_s'] * 1e6:.1f} us, no branching")
    else:
        parts.append("no crack")
    if s["tips_final"]:
        parts.append("tips " + " ".join(f"({x * 1e3:.1f}, {y * 1e3:.1f}) mm" for x, y in s["tips_final"]))
    return "; ".join(parts) + f" -> {out_dir}"
