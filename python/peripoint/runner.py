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
from .errors import CaseError
from .model import build_engine
from .output import VtuSeries, write_energy_csv, write_json, write_tip_csv
from .plot import save_damage_png, save_stress_png


def _events(steps: int, every: int) -> set[int]:
    return set(range(every, steps + 1, every)) | {steps}


def run(case: Case, out_dir: str | Path, progress: bool | None = None, quiet: bool = False) -> dict:
    """Run a validated case, write every output into `out_dir` and return the summary dict."""
    wall0 = _time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = _time.perf_counter()
    engine, grid, derived = build_engine(case)
    setup_time = _time.perf_counter() - t0
    if case["run"]["kind"] == "static":
        return _run_static(case, out, engine, grid, derived, setup_time, wall0)
    return _run_dynamic(case, out, engine, grid, derived, setup_time, wall0, progress, quiet)


def _common_summary(case: Case, engine, derived: dict) -> dict:
    keys = (
        "switching_chi",
        "switching_buffer_m",
        "switching_measure",
        "micromodulus_N_per_m6",
        "critical_stretch",
        "horizon_m",
        "fpm_cloud_size",
        "fpm_q",
        "fpm_beta",
        "fpm_worst_condition",
        "fpm_worst_condition_at_m",
        "boundary_faces",
        "spacing_m",
    )
    return {
        "case": case.name,
        "model": case["model"]["kind"],
        "analysis": case["run"]["kind"],
        "peripoint_version": _version(),
        "case_file": str(case.source) if getattr(case, "source", None) else None,
        "material": dict(case["material"]),
        "nodes": engine.nodes,
        "bonds": engine.bonds,
        **{k: derived[k] for k in keys if k in derived},
    }


def solve_static(engine) -> tuple[np.ndarray, float]:
    """Solve the FPM elastostatic system with a sparse direct solver (SuperLU via scipy);
    returns the displacement (N, 2) and the relative residual."""
    import scipy.sparse
    import scipy.sparse.linalg

    ptr, idx, val, rhs = engine.static_system()
    n = len(rhs)
    a = scipy.sparse.csr_matrix((val, idx.astype(np.int64), ptr.astype(np.int64)), shape=(n, n))
    # Row equilibration: Navier rows scale as E/h^2, traction rows as E/h and prescribed rows as
    # 1; unscaled, partial pivoting would see a condition number of ~1e15 from scaling alone.
    row_max = np.maximum(abs(a).max(axis=1).toarray().ravel(), 1e-300)
    scale = scipy.sparse.diags(1.0 / row_max)
    a, rhs = (scale @ a).tocsc(), rhs / row_max
    try:
        u = scipy.sparse.linalg.splu(a).solve(rhs)
    except RuntimeError:
        u = np.full(n, np.nan)
    ref = max(np.abs(rhs).max(), 1e-300)
    residual = float(np.abs(a @ u - rhs).max() / ref) if np.isfinite(u).all() else float("inf")
    if not residual < 1e-6:
        raise CaseError(
            "constraint: the static system is singular; the constraints must remove every rigid-body "
            "motion (fix both components somewhere and one more component away from it)"
        )
    return u.reshape(-1, 2), residual


def _run_static(case, out, engine, grid, derived, setup_time, wall0) -> dict:
    if not case["constraint"]:
        raise CaseError("constraint: a static solve needs [[constraint]] regions that hold the body in place")
    t0 = _time.perf_counter()
    u, residual = solve_static(engine)
    engine.set_displacement(u)
    solve_time = _time.perf_counter() - t0
    t0 = _time.perf_counter()
    o = case["output"]
    stress = engine.stresses()
    if o["vtu"]:
        series = VtuSeries(out, case.name, grid.positions, engine.node_kind())
        series.write(0.0, u, np.zeros_like(u), engine.damage(), {"stress": stress})
    if o["damage_png"]:
        sp = math.sqrt(grid.spacing[0] * grid.spacing[1])
        save_stress_png(out / "stress.png", grid.positions, stress, u, sp, f"{case.name}: static solution")
    hist = engine.take_energy_history()
    elastic = float(hist[-1, 3])
    # Quasi-static loading from zero: the loads do half the work of the full loads on the final
    # displacement, which equals the strain energy (Clapeyron) when the discretisation is
    # energy-consistent; the balance column shows how far it is from that.
    work = 0.5 * engine.load_work(math.inf)
    write_energy_csv(out / "energy.csv", np.array([[0, 0.0, 0.0, elastic, work, 0.0]]))
    output_time = _time.perf_counter() - t0
    summary = {
        **_common_summary(case, engine, derived),
        "setup_time_s": setup_time,
        "solve_time_s": solve_time,
        "output_time_s": output_time,
        "wall_time_s": _time.perf_counter() - wall0,
        "threads": engine.threads,
        "residual_relative": residual,
        "max_displacement_m": float(np.abs(u).max()),
        "elastic_energy_J": elastic,
        "load_work_half_J": work,
        "max_von_mises_Pa": float(
            np.sqrt(
                stress[:, 0] ** 2 - stress[:, 0] * stress[:, 1] + stress[:, 1] ** 2 + 3 * stress[:, 2] ** 2
            ).max()
        ),
    }
    write_json(out / "summary.json", summary)
    return summary


def _run_dynamic(case, out, engine, grid, derived, setup_time, wall0, progress, quiet) -> dict:
    o = case["output"]
    kind = case["model"]["kind"]
    has_pd, has_fpm = kind in ("pd", "coupled"), kind in ("fpm", "coupled")
    node_kind = engine.node_kind()
    pd_fraction = float((node_kind == 0).mean())
    adaptive = case["switching"]["enabled"]
    steps = derived["steps"]
    dt = engine.dt
    spacing = math.sqrt(grid.spacing[0] * grid.spacing[1])
    notches = [(*n["start"], *n["end"]) for n in case["notch"]]
    threshold = o["damage_threshold"]
    min_branch = o["min_branch_length"] or 2.0 * derived.get("horizon_m", 0.0)
    frame_every = o["every"] or max(1, round(steps / o["frames"]))
    frame_steps = _events(steps, frame_every)
    tip_steps = _events(steps, o["tip_every"])

    output_time = 0.0
    loop_time = 0.0
    series = None
    if o["vtu"]:
        series = VtuSeries(out, case.name, grid.positions, engine.node_kind())
    first_damage_time = np.full(grid.nodes, np.inf)
    clear = crack.clear_of_notches(grid.positions, spacing, notches)
    tip_samples: list[tuple[float, list[tuple[float, float]]]] = []
    initiation_time = None

    sample_times: list[float] = []
    pd_fractions: list[float] = []

    def sample_tips(t: float):
        nonlocal initiation_time
        sample_times.append(t)
        pd_fractions.append(float((engine.node_kind() == 0).mean()) if kind == "coupled" else pd_fraction)
        if not has_pd:
            return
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
            extra = {"stress": engine.stresses()} if has_fpm else None
            kinds = engine.node_kind() if adaptive else None
            series.write(engine.time, engine.displacement(), engine.velocity(), engine.damage(), extra, kinds)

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
    with open(out / "pd_fraction.csv", "w") as f:
        f.write("time_s,pd_fraction\n")
        for t, fr in zip(sample_times, pd_fractions):
            f.write(f"{t:.9e},{fr:.6f}\n")
    switched, late, blocked = engine.switch_counts()
    if late and not quiet:
        print(
            f"warning: {late} node(s) switched only after a bond to them broke; switching.chi = "
            f"{case['switching']['chi']} is too high for this loading, lower it",
            file=sys.stderr,
        )
    if o["damage_png"] and has_pd:
        title = f"{case.name}: damage at t = {engine.time * 1e6:.1f} µs"
        save_damage_png(
            out / "damage.png", grid.positions, damage, spacing, title, final.tips, final.branch_point
        )
    elif o["damage_png"]:
        title = f"{case.name}: t = {engine.time * 1e6:.1f} µs"
        save_stress_png(
            out / "stress.png", grid.positions, engine.stresses(), engine.displacement(), spacing, title
        )
    output_time += _time.perf_counter() - t0

    bond_updates = engine.directed_bonds * steps
    summary = {
        **_common_summary(case, engine, derived),
        "broken_bonds": engine.broken_bonds,
        "pd_fraction_initial": pd_fraction,
        "pd_fraction_final": float((engine.node_kind() == 0).mean()),
        "pd_fraction_mean": float(np.mean(pd_fractions)) if pd_fractions else pd_fraction,
        "switching": {
            "enabled": adaptive,
            "switched_nodes": switched,
            "late_switches": late,
            "blocked_triggers": blocked,
        },
        "steps": steps,
        "dt_s": dt,
        "dt_stable_s": engine.dt_stable,
        "dt_stable_pd_s": engine.dt_stable_pd,
        "dt_stable_fpm_s": engine.dt_stable_fpm,
        "end_time_s": engine.time,
        "setup_time_s": setup_time,
        "loop_time_s": loop_time,
        # Where the loop's time went (thread 0): integration, traction solve, force chunks,
        # switching check, per-step bookkeeping, waiting at barriers.
        "loop_phases_s": engine.phase_seconds(),
        "output_time_s": output_time,
        "wall_time_s": _time.perf_counter() - wall0,
        "threads": engine.threads,
        "bond_updates_per_s": bond_updates / loop_time if loop_time > 0 and bond_updates else None,
        "bytes_per_bond": engine.bytes_per_bond,
        "peak_memory_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "damage_threshold": threshold,
        "initiation_time_s": initiation_time,
        "branching_time_s": t_branch,
        "branching_x_m": final.branch_point[0] if final.branch_point else None,
        "branching_y_m": final.branch_point[1] if final.branch_point else None,
        "tips_final": [list(t) for t in final.tips],
        "energy_final_J": dict(
            zip(("kinetic", "elastic", "external_work", "dissipated"), history[-1, 2:].tolist())
        )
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
    if s.get("analysis") == "static":
        return (
            f"{s['case']}: {s['nodes']} FPM nodes, static solve {s['solve_time_s']:.2f} s (residual "
            f"{s['residual_relative']:.1e}), max |u| = {s['max_displacement_m'] * 1e6:.3g} um, max von Mises "
            f"{s['max_von_mises_Pa'] / 1e6:.3g} MPa -> {out_dir}"
        )
    parts = [
        f"{s['case']}: {s['nodes']} nodes, {s['bonds']} bonds, {s['steps']} steps",
        f"loop {s['loop_time_s']:.2f} s, total {s['wall_time_s']:.2f} s on {s['threads']} threads",
    ]
    if s.get("model") == "fpm":
        parts.append(f"dt = {s['dt_s'] * 1e9:.1f} ns (FPM stable {s['dt_stable_fpm_s'] * 1e9:.1f} ns)")
    elif s["branching_x_m"] is not None:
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
