"""The run loop driver: builds the body, advances the engine between output events, and
writes the outputs and summary. The time loop itself runs inside the engine (no Python per step).

A dynamic run can be stopped and continued: `[output] checkpoint_every` writes the complete state
to `checkpoint.npz` (see `checkpoint`), SIGINT or SIGTERM ends the run after the current step with
a checkpoint and the outputs so far, and `run(..., restart=PATH)` continues from a checkpoint with
the results the uninterrupted run gives."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import math
import os
import platform
import resource
import signal
import sys
import tempfile
import threading
import time as _time
from pathlib import Path

import numpy as np

from . import checkpoint, crack, parallel, picture, provenance
from .case import Case
from .checkpoint import CheckpointError, RunInterrupted
from .errors import CaseError, PeripointError
from .model import build_engine, material_of_nodes
from .output import (
    OutputError,
    VtuSeries,
    check_folder,
    replace_text,
    write_energy_csv,
    write_json,
    write_pd_fraction_csv,
    write_tip_csv,
)

# Longest stretch the engine runs without returning to Python, so that a signal is served soon.
CHUNK_SECONDS = 0.25


class _Every:
    """Output events every `every` steps and at the last step (no event when `every` is None)."""

    def __init__(self, steps: int, every: int | None):
        self.steps, self.every = steps, every

    def __contains__(self, step: int) -> bool:
        return self.every is not None and (step % self.every == 0 or step == self.steps)

    def after(self, step: int) -> int:
        """The first event after `step` (past the end: steps + 1)."""
        if self.every is None:
            return self.steps + 1
        return min((step // self.every + 1) * self.every, self.steps) if step < self.steps else self.steps + 1


def run(
    case: Case,
    out_dir: str | Path,
    progress: bool | None = None,
    quiet: bool = False,
    restart: str | Path | None = None,
    overwrite: bool = False,
) -> dict:
    """Run a validated case, write every output into `out_dir` and return the summary dict.

    `restart`: a checkpoint file to continue from (written by a run of the same case; only
    [output], run.threads, time.end and time.steps may differ). `overwrite`: replace the results
    of a previous run in `out_dir` (refused otherwise; a restart may write into the folder of its
    checkpoint). Raises `RunInterrupted` after SIGINT/SIGTERM (checkpoint and outputs written),
    `OutputError` when an output cannot be written (the last checkpoint is kept). Started as one
    of several MPI ranks, every rank runs the body's part it owns and rank 0 writes the outputs
    (`peripoint.parallel`)."""
    wall0 = _time.perf_counter()
    out = Path(out_dir)
    comm = parallel.world()
    if comm is not None:
        parallel.check_case(case)
        if comm.Get_rank() != 0:
            # Every rank runs the driver (rank 0 on the fields gathered from all) and writes
            # its pieces of the frames and checkpoints into the output folder; of the rest,
            # rank 0's outputs are kept.
            with tempfile.TemporaryDirectory(prefix="peripoint-rank") as scratch:
                return _run_case(
                    case,
                    Path(scratch) / "out",
                    progress=False,
                    quiet=True,
                    restart=restart,
                    overwrite=False,
                    wall0=wall0,
                    comm=comm,
                    shared_out=out,
                )
    return _run_case(case, out, progress, quiet, restart, overwrite, wall0, comm)


def _run_case(case, out, progress, quiet, restart, overwrite, wall0, comm, shared_out=None) -> dict:
    ck = None
    if restart is not None:
        if case["run"]["kind"] == "static":
            raise CaseError("run.kind: a static solve has no time loop to restart; run it without --restart")
        ck = checkpoint.load(restart)
        checkpoint.check_case(ck, case)
    own = ck is not None and out.resolve() == ck.path.resolve().parent
    try:
        check_folder(out, overwrite, restarting=own)
    except OSError as e:
        raise OutputError(_io_message(e, out, None)) from None
    t0 = _time.perf_counter()
    engine, grid, derived = build_engine(case)
    if comm is not None:
        engine = parallel.RankEngine(engine, comm)
    setup_time = _time.perf_counter() - t0
    try:
        out.mkdir(parents=True, exist_ok=True)
        log = provenance.RunLog(out)
    except OSError as e:
        raise OutputError(_io_message(e, out, None)) from None
    try:
        log.start(case, out, ck.path if ck else None)
        if comm is not None:
            log.line(f"{comm.Get_size()} MPI ranks: {engine.processes()}")
        replace_text(out / provenance.RESOLVED_NAME, provenance.resolved_case_text(case, derived))
        log.line(
            f"body: {engine.nodes} nodes ({derived['pd_nodes']} PD), {engine.bonds} bonds, dt = "
            f"{engine.dt:.6g} s, {derived['steps']} steps, {engine.threads} threads; setup "
            f"{setup_time:.3f} s"
        )
        if case["run"]["kind"] == "static":
            summary = _run_static(case, out, engine, grid, derived, setup_time, wall0)
        else:
            with _SignalFlag() as signals:
                dyn = _Dynamic(case, out, engine, grid, derived, setup_time, log, quiet, shared_out)
                summary = dyn.run(ck, signals, progress, wall0)
        log.line(
            f"finished {provenance.now()}: {summary.get('steps_done', summary.get('steps', 0))} steps, "
            f"loop {summary.get('loop_time_s', summary.get('solve_time_s', 0.0)):.3f} s, output "
            f"{summary['output_time_s']:.3f} s, wall {summary['wall_time_s']:.3f} s"
        )
        return summary
    except OSError as e:
        _log_quietly(log, f"stopped: {e}")
        raise OutputError(_io_message(e, out, None)) from None
    except (PeripointError, KeyboardInterrupt) as e:
        _log_quietly(log, f"stopped {provenance.now()}: {e or type(e).__name__}")
        raise
    finally:
        log.close()


def _log_quietly(log, text: str):
    with contextlib.suppress(OSError):
        log.line(text)


def _io_message(e: OSError, out: Path, last: tuple[Path, int] | None) -> str:
    what = e.filename or out
    why = e.strerror or str(e)
    code = f" [{errno.errorcode[e.errno]}]" if e.errno in errno.errorcode else ""
    text = f"output: cannot write {what}: {why}{code}; the run stopped"
    if last:
        path, step = last
        text += f"; the last good checkpoint is {path} (step {step}): free space or fix the folder and resume with --restart {path}"
    else:
        text += "; free space or fix the folder (or choose another --out) and run again"
    return text


class _SignalFlag:
    """SIGINT and SIGTERM set a flag that the loop checks between engine calls; a second one
    stops at once (KeyboardInterrupt / SystemExit). Only the main thread can take signals."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self._old: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum, frame):
        if self.signum is None:
            self.signum = signum
            return
        self._restore()
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)

    def _restore(self):
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def __exit__(self, *exc):
        self._restore()
        return False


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
        # "banded" (LU) or "iterative" (GMRES with ILUT; 3D bodies with wide traction bands).
        "fpm_traction_solver",
        "boundary_faces",
        "spacing_m",
        "material_nodes",
    )
    return {
        "case": case.name,
        "model": case["model"]["kind"],
        "analysis": case["run"]["kind"],
        "peripoint_version": provenance.version(),
        "case_file": str(case.source) if getattr(case, "source", None) else None,
        "material": case.material.model_dump(),  # the body's (the first [[material]])
        **({"materials": case["material"]} if case.more_materials else {}),
        "nodes": engine.nodes,
        "bonds": engine.bonds,
        **{k: derived[k] for k in keys if k in derived},
        # The engine's share of setup_time_s, part by part (bonds, fpm_operator, stable_step, ...).
        "setup_phases_s": dict(engine.setup_seconds()),
    }


def _materials_field(case, grid) -> np.ndarray | None:
    """Each node's [[material]] entry for the frames of a body of several; None for one."""
    return material_of_nodes(case, grid) if case.more_materials else None


def _banded_numbering(a) -> np.ndarray:
    """A numbering of the unknowns for the minimum-degree order: the body's own where it is
    near banded (a grid's rows: a mean |i - j| of about sqrt(n) over the entries), else reverse
    Cuthill-McKee. On a scattered numbering (a mesh's cells in the mesher's order) SuperLU's
    minimum degree slows down many times over: a 17,676-unknown triangle mesh with 20-node
    clouds took 14.8 s to factor in its own order, 1.1 s after RCM; on a grid RCM first makes
    it slower (1.4 s against 2.9 s, 30,896 unknowns)."""
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    n = a.shape[0]
    rows = np.repeat(np.arange(n), np.diff(a.indptr))
    if n == 0 or np.abs(rows - a.indices).mean() <= 8.0 * math.sqrt(n):
        return np.arange(n)
    pattern = abs(a) + abs(a.T)
    return reverse_cuthill_mckee(pattern.tocsr(), symmetric_mode=True)


def solve_static(engine, dim: int) -> tuple[np.ndarray, float]:
    """Solve the FPM elastostatic system of a `dim`-dimensional body with a sparse direct
    solver (SuperLU via scipy); returns the displacement (N, dim) and the relative residual."""
    import scipy.sparse
    import scipy.sparse.linalg

    ptr, idx, val, rhs = engine.static_system()
    n = len(rhs)
    a = scipy.sparse.csr_matrix((val, idx.astype(np.int64), ptr.astype(np.int64)), shape=(n, n))
    # Row equilibration: Navier rows scale as E/h^2, traction rows as E/h and prescribed rows as
    # 1; unscaled, partial pivoting would see a condition number of ~1e15 from scaling alone.
    row_max = np.maximum(abs(a).max(axis=1).toarray().ravel(), 1e-300)
    scale = scipy.sparse.diags(1.0 / row_max)
    a, rhs = (scale @ a).tocsr(), rhs / row_max
    order = _banded_numbering(a)
    try:
        # The minimum-degree order of A^T + A: the FPM rows are structurally symmetric (a node's
        # cloud and the nodes whose clouds hold it nearly coincide), and it fills in 30 % less
        # than the default COLAMD and factors twice as fast (the plate with a hole, 80,316 nodes:
        # 77 M against 110 M entries in L + U, 7.2 s against 13.5 s).
        lu = scipy.sparse.linalg.splu(a[order][:, order].tocsc(), permc_spec="MMD_AT_PLUS_A")
        u = np.empty(n)
        u[order] = lu.solve(rhs[order])
    except RuntimeError:
        u = np.full(n, np.nan)
    ref = max(np.abs(rhs).max(), 1e-300)
    residual = float(np.abs(a @ u - rhs).max() / ref) if np.isfinite(u).all() else float("inf")
    if not residual < 1e-6:
        raise CaseError(
            "constraint: the static system is singular; the constraints must remove every rigid-body "
            "motion (fix both components somewhere and one more component away from it)"
        )
    return u.reshape(-1, dim), residual


def _run_static(case, out, engine, grid, derived, setup_time, wall0) -> dict:
    if not case["constraint"]:
        raise CaseError("constraint: a static solve needs [[constraint]] regions that hold the body in place")
    t0 = _time.perf_counter()
    u, residual = solve_static(engine, grid.dim)
    engine.set_displacement(u)
    solve_time = _time.perf_counter() - t0
    t0 = _time.perf_counter()
    o = case["output"]
    stress = engine.stresses()
    if o["vtu"]:
        series = VtuSeries(out, case.name, grid.positions, engine.node_kind(), _materials_field(case, grid))
        series.write(0.0, u, np.zeros_like(u), engine.damage(), {"stress": stress})
    if o["damage_png"]:
        sp = math.sqrt(grid.spacing[0] * grid.spacing[1])
        from .plot import save_stress_png  # matplotlib: imported only when a picture is drawn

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
        "status": "complete",
        "setup_time_s": setup_time,
        "solve_time_s": solve_time,
        "output_time_s": output_time,
        "wall_time_s": _time.perf_counter() - wall0,
        "threads": engine.threads,
        "residual_relative": residual,
        "max_displacement_m": float(np.abs(u).max()),
        "elastic_energy_J": elastic,
        "load_work_half_J": work,
        "max_von_mises_Pa": _max_von_mises(stress),
    }
    if len(grid.fitted or ()):
        summary["boundary_node_stress"] = boundary_node_stress(grid, stress)
    write_json(out / "summary.json", summary)
    return summary


def boundary_node_stress(grid, stress: np.ndarray) -> dict:
    """The stress at the FPM boundary nodes placed on the boundary itself (`fitted`: a 2D grid's
    curved and slanted sides, a 2D mesh's boundary): the normal stress along the boundary,
    t . sigma t with t the unit tangent (at a hole, the hoop stress), its largest and smallest
    value and where they act."""
    first = grid.nodes - len(grid.fitted)
    n = grid.fitted.normals
    sxx, syy, sxy = stress[first:, 0], stress[first:, 1], stress[first:, 2]
    along = sxx * n[:, 1] ** 2 + syy * n[:, 0] ** 2 - 2.0 * sxy * n[:, 0] * n[:, 1]
    hi, lo = int(np.argmax(along)), int(np.argmin(along))
    return {
        "max_tangential_Pa": float(along[hi]),
        "max_at_m": grid.positions[first + hi].tolist(),
        "min_tangential_Pa": float(along[lo]),
        "min_at_m": grid.positions[first + lo].tolist(),
        "nodes": len(along),
    }


def _max_von_mises(stress: np.ndarray) -> float:
    """The largest von Mises stress [Pa] of the rows (plane: sxx, syy, sxy; 3D: the six
    components, `results.von_mises`), scaled by the largest component first: stresses past 1e154
    Pa (a case with absurd moduli or loads) would overflow the squares although the result fits."""
    scale = float(np.abs(stress).max()) if stress.size else 0.0
    if not np.isfinite(scale) or scale == 0.0:
        return scale
    from .results import von_mises  # the reader of finished runs: static runs alone need it here

    return scale * float(von_mises(stress / scale).max())


class _Dynamic:
    """One dynamic run, or its continuation from a checkpoint: the stops between engine calls
    (frames, crack-tip samples, checkpoints), what the outputs accumulate, and the files."""

    def __init__(self, case, out, engine, grid, derived, setup_time, log, quiet, shared_out=None):
        """`shared_out`: the run's output folder where it is not `out`: a rank but 0 of a run
        over MPI ranks writes its outputs nowhere (`out` is a scratch folder) and its pieces of
        the checkpoints and frames into `shared_out`."""
        self.shared_out = Path(shared_out or out)
        o = case["output"]
        self.case, self.out, self.engine, self.grid, self.derived = case, out, engine, grid, derived
        self.log, self.quiet = log, quiet
        kind = case["model"]["kind"]
        self.kind = kind
        self.has_pd, self.has_fpm = kind in ("pd", "coupled"), kind in ("fpm", "coupled")
        self.adaptive = case["switching"]["enabled"]
        self.pd_fraction = derived["pd_fraction"]  # of the freshly built body, also on a restart
        self.steps = derived["steps"]
        self.spacing = math.sqrt(grid.spacing[0] * grid.spacing[1])
        # The notches seen along z (`Notch.trace`, `Notch.outline`): the crack analysis leaves
        # out the nodes at them (`self.clear`) and reads the growth direction off the first
        # segment it is given (crack._growth_direction): the first notch's tip segment leads.
        trace = [s for n in case.notch for s in n.trace]
        self.notches = [case.notch[0].tip_segment, *trace] if case.notch else []
        self.threshold = o["damage_threshold"]
        self.min_branch = o["min_branch_length"] or 2.0 * derived.get("horizon_m", 0.0)
        frame_every = o["every"] or max(1, round(self.steps / o["frames"]))
        self.frame_steps = _Every(self.steps, frame_every)
        self.tip_steps = _Every(self.steps, o["tip_every"])
        self.checkpoint_every = o["checkpoint_every"]
        self.checkpoint_steps = _Every(self.steps, self.checkpoint_every)
        # The crack is measured in the (x, y) plane: in 3D on each column's largest damage
        # through the thickness (`Grid.through_thickness`).
        outlines = [n.outline for n in case.notch if n.outline is not None]
        self.clear = crack.clear_of_notches(grid.plane_positions, self.spacing, trace, outlines)
        self.growing = crack.GrowingCrack(grid.plane_positions, self.spacing) if self.has_pd else None

        # What the outputs accumulate (and a checkpoint carries).
        self.history: list[np.ndarray] = []
        self.first_damage_time = np.full(len(grid.plane_positions), np.inf)
        self.tip_samples: list[tuple[float, list[tuple[float, float]]]] = []
        self.last_crack: tuple[np.ndarray, list] | None = None  # crack nodes and tips, last sample
        self.sample_times: list[float] = []
        self.pd_fractions: list[float] = []
        self.initiation_time: float | None = None
        self.frames: list[tuple[float, str]] = []
        self.setup_time = setup_time
        self.loop_time = self.output_time = self.checkpoint_time = 0.0
        self.phases_before: dict[str, float] = {}
        self.solves_before = [0, 0, 0]
        self.wall_before = 0.0  # wall seconds of the sessions before a restart
        self.wall0 = _time.perf_counter()
        self.restarts: list[dict] = []
        self.checkpoints = 0
        self.series: VtuSeries | None = None

        self.case_text = provenance.case_toml(case)
        self.checkpoint_path = self.shared_out / checkpoint.FILE_NAME
        # Over MPI ranks: the steps of each engine call and a signal agreed between the ranks.
        self.agree = getattr(engine, "agree", lambda steps, signum: (steps, signum))
        self.last_checkpoint: tuple[Path, int] | None = None
        self.pending = None  # (checkpoint.BackgroundSave, step, time) of the file being written
        self.reference = None
        self.memory = checkpoint.StateMemory() if self.checkpoint_every else contextlib.nullcontext()
        self.chunk = 10

    # --- restart ----------------------------------------------------------------------------
    def restore(self, ck: checkpoint.Checkpoint):
        engine = self.engine
        if ck.step > self.steps:
            raise CheckpointError(
                f"time.end: the checkpoint {ck.path} is at step {ck.step} (t = {ck.time:.6g} s), past "
                f"the end of this run ({self.steps} steps); give a later time.end or time.steps"
            )
        fresh = engine.state()
        state = ck.engine_state(fresh)
        if self.checkpoint_every:
            self.reference = checkpoint.Reference(engine, fresh)
        del fresh
        engine.take_energy_history()  # the fresh body's t = 0 sample; the checkpoint has the history
        engine.set_state(state)
        r = {k: ck.get(f"runner.{k}") for k in RUNNER_ARRAYS}
        if r["first_damage_time"].shape != self.first_damage_time.shape:
            raise CheckpointError(f"checkpoint {ck.path}: runner.first_damage_time does not fit this body")
        self.history = [r["energy_history"].reshape(-1, 6)]
        self.first_damage_time = r["first_damage_time"].astype(float)
        xy = r["tip_xy"].reshape(-1, 2)
        ends = np.cumsum(r["tip_counts"])
        self.tip_samples = [
            (float(t), [(float(x), float(y)) for x, y in xy[e - c : e]])
            for t, c, e in zip(r["tip_times"], r["tip_counts"], ends)
        ]
        self.sample_times = r["sample_times"].tolist()
        self.pd_fractions = r["pd_fractions"].tolist()
        folder = ck.path.resolve().parent
        here = self.out.resolve()
        self.frames = [
            (float(t), f if folder == here else os.path.relpath(folder / f, here))
            for t, f in zip(r["frame_times"], r["frame_files"].tolist())
        ]
        m = ck.meta
        self.initiation_time = m.get("initiation_time_s")
        self.setup_time += m.get("setup_time_s", 0.0)
        self.loop_time = m.get("loop_time_s", 0.0)
        self.output_time = m.get("output_time_s", 0.0)
        self.checkpoint_time = m.get("checkpoint_time_s", 0.0)
        self.wall_before = m.get("wall_time_s", 0.0)
        self.checkpoints = m.get("checkpoints", 0)
        self.phases_before = dict(m.get("loop_phases_s", {}))
        before = m.get("fpm_traction_solves", {})
        self.solves_before = [before.get(k, 0) for k in ("solves", "iterations", "max_iterations")]
        self.restarts = [
            *m.get("restarts", []),
            {"step": ck.step, "time_s": ck.time, "checkpoint": str(ck.path)},
        ]
        # The checkpoint is this run's own where it lies in the folder this run checkpoints to
        # (the output folder; over MPI ranks the same on every rank, which must all agree).
        if folder == self.checkpoint_path.parent.resolve():
            self.last_checkpoint = (ck.path, ck.step)
        self.log.line(f"restarted at step {ck.step} (t = {ck.time:.6g} s) from {ck.path}")

    # --- the loop ---------------------------------------------------------------------------
    def run(self, ck, signals, progress, wall0) -> dict:
        try:
            with self.memory:
                try:
                    return self._run(ck, signals, progress, wall0)
                finally:
                    # Whatever stopped the run, the checkpoint being written is finished first
                    # (its own error, if the run stopped for another reason, is dropped).
                    if self.pending is not None:
                        with contextlib.suppress(OSError):
                            self.finish_checkpoint()
        except OSError as e:
            raise OutputError(_io_message(e, self.out, self.last_checkpoint)) from None

    def _run(self, ck, signals, progress, wall0) -> dict:
        engine = self.engine
        self.wall0 = wall0
        if ck is not None:
            self.restore(ck)
        elif self.checkpoint_every:
            t0 = _time.perf_counter()
            self.reference = checkpoint.Reference(engine, engine.state())
            self.checkpoint_time += _time.perf_counter() - t0  # what checkpointing costs
        if self.case["output"]["vtu"]:
            self.series = VtuSeries(
                self.out,
                self.case.name,
                self.grid.positions,
                engine.node_kind(),
                _materials_field(self.case, self.grid),
                # Over MPI ranks each writes its piece of every frame.
                engine.piece(self.shared_out) if hasattr(engine, "piece") else None,
            )
            self.series.frames = self.frames
        done = engine.step
        try:
            if ck is None:
                t0 = _time.perf_counter()
                self.write_frame()
                self.sample_tips(0.0)
                self.output_time += _time.perf_counter() - t0
            show = (
                progress
                if progress is not None
                else self.case["run"]["progress"] and sys.stderr.isatty() and not self.quiet
            )
            bar = None
            if show:
                from tqdm import tqdm

                bar = tqdm(
                    total=self.steps,
                    initial=done,
                    unit="step",
                    desc=self.case.name,
                    dynamic_ncols=True,
                    leave=False,
                )
            events = (self.frame_steps, self.tip_steps, self.checkpoint_steps)
            try:
                while done < self.steps:
                    stop = min(e.after(done) for e in events)
                    while done < stop:
                        n, signum = self.agree(min(stop - done, self.chunk), signals.signum)
                        if signum is not None:
                            raise _Stop(signum)
                        t0 = _time.perf_counter()
                        engine.run(n)
                        took = _time.perf_counter() - t0
                        self.loop_time += took
                        self.chunk = max(1, min(10_000, int(CHUNK_SECONDS * n / max(took, 1e-9))))
                        done += n
                        if bar is not None:
                            bar.update(n)
                            bar.set_postfix_str(f"t = {engine.time * 1e6:.2f} us")
                    t0 = _time.perf_counter()
                    if stop in self.tip_steps:
                        self.sample_tips(engine.time)
                    if stop in self.frame_steps:
                        self.write_frame()
                    self.output_time += _time.perf_counter() - t0
                    if stop in self.checkpoint_steps:
                        self.write_checkpoint()
            finally:
                if bar is not None:
                    bar.close()
            return self.finish("complete", wall0)
        except _Stop as stop:
            self.finish_checkpoint()
            if self.last_checkpoint is None or self.last_checkpoint[1] != engine.step:
                self.write_checkpoint()
            self.finish("interrupted", wall0)
            self.log.line(f"interrupted by {signal.Signals(stop.signum).name} at step {engine.step}")
            raise RunInterrupted(
                stop.signum, engine.step, self.steps, engine.time, self.checkpoint_path, self.out
            ) from None
        except PeripointError as e:
            # The engine stopped (divergence, a crack reaching a fixed FPM zone): the outputs up
            # to here help to see why; the error is what the caller gets.
            if not isinstance(e, (CheckpointError, OutputError)):
                with contextlib.suppress(Exception):
                    self.finish("failed", wall0, error=str(e))
            raise

    def sample_tips(self, t: float):
        engine = self.engine
        self.sample_times.append(t)
        kinds = engine.node_kind() if self.kind == "coupled" else None
        self.pd_fractions.append(float((kinds == 0).mean()) if kinds is not None else self.pd_fraction)
        if not self.has_pd:
            return
        dmg = self.grid.through_thickness(engine.damage())
        pos = self.grid.plane_positions
        mask = crack.crack_nodes(pos, dmg, self.threshold, self.spacing, self.notches, self.clear)
        newly = mask & ~np.isfinite(self.first_damage_time)
        self.first_damage_time[newly] = t
        if self.initiation_time is None and mask.any():
            self.initiation_time = t
        # The tips depend on the damage only through the crack nodes: while those stay the same
        # (before the crack starts, while it arrests) the last sample's tips are this one's.
        if self.last_crack is None or not np.array_equal(mask, self.last_crack[0]):
            state = crack.analyse(
                pos,
                dmg,
                self.threshold,
                self.spacing,
                self.notches,
                self.min_branch,
                self.clear,
                mask,
                component=self.growing.largest(mask),
                branches=False,
            )
            self.last_crack = (mask, state.tips)
        self.tip_samples.append((t, list(self.last_crack[1])))

    def crack_angles(self, damage: np.ndarray) -> dict:
        """The summary's crack angles: per [[notch]], in case order, the angle from its tip
        segment (`Notch.tip_segment`: a segment notch's last one) to the crack grown from its
        tip (`crack.crack_angle`; null where the window holds no crack), and what each line was
        fitted to."""
        window = self.case["output"]["crack_angle_window"]
        pos = self.grid.plane_positions
        mask = crack.crack_nodes(pos, damage, self.threshold, self.spacing, self.notches, self.clear)
        fits = []
        for notch in self.case.notch:
            x0, y0, x1, y1 = notch.tip_segment
            fit = crack.crack_angle(
                pos, mask, (x1, y1), (x1 - x0, y1 - y0), window, self.spacing, self.first_damage_time
            )
            none = {"angle_deg": None, "nodes": None, "time_s": None}
            fits.append({"tip_m": [x1, y1], **(dataclasses.asdict(fit) if fit else none)})
        return {
            "crack_angle_window_m": list(window),
            "crack_angles_deg": [f["angle_deg"] for f in fits],
            "crack_angle_fits": fits,
        }

    def write_frame(self):
        if self.series is not None:
            e = self.engine
            extra = {"stress": e.stresses()} if self.has_fpm else None
            kinds = e.node_kind() if self.adaptive else None
            self.series.write(e.time, e.displacement(), e.velocity(), e.damage(), extra, kinds)

    def energy_history(self) -> np.ndarray:
        new = self.engine.take_energy_history()
        if len(new):
            self.history.append(new)
        self.history = [np.concatenate(self.history).reshape(-1, 6)] if self.history else [np.zeros((0, 6))]
        return self.history[0]

    def traction_solves(self) -> dict[str, int]:
        """The FPM traction solves of the whole run (restarts included) and their GMRES
        iterations (0 for the banded LU)."""
        (solves, iterations, most), before = self.engine.traction_solves(), self.solves_before
        return {
            "solves": solves + before[0],
            "iterations": iterations + before[1],
            "max_iterations": max(most, before[2]),
        }

    def phases(self) -> dict[str, float]:
        now = self.engine.phase_seconds()
        return {k: now.get(k, 0.0) + self.phases_before.get(k, 0.0) for k in {*now, *self.phases_before}}

    # --- checkpoints ------------------------------------------------------------------------
    def runner_arrays(self) -> dict[str, np.ndarray]:
        tips = [xy for _, ts in self.tip_samples for xy in ts]
        return {
            "energy_history": self.energy_history(),
            "tip_times": np.array([t for t, _ in self.tip_samples], dtype=float),
            "tip_counts": np.array([len(ts) for _, ts in self.tip_samples], dtype=np.int64),
            "tip_xy": np.array(tips, dtype=float).reshape(-1, 2),
            "sample_times": np.array(self.sample_times, dtype=float),
            "pd_fractions": np.array(self.pd_fractions, dtype=float),
            "first_damage_time": self.first_damage_time,
            "frame_times": np.array([t for t, _ in self.frames], dtype=float),
            "frame_files": np.array([f for _, f in self.frames], dtype=str),
        }

    def write_checkpoint(self):
        t0 = _time.perf_counter()
        e = self.engine
        meta = {
            "format": checkpoint.FORMAT,
            "format_version": checkpoint.FORMAT_VERSION,
            "peripoint_version": provenance.version(),
            "git_commit": provenance.git_commit(),
            "written": provenance.now(),
            "host": platform.node(),
            "case_name": self.case.name,
            "step": e.step,
            "time_s": e.time,
            "steps_planned": self.steps,
            "initiation_time_s": self.initiation_time,
            "setup_time_s": self.setup_time,
            "loop_time_s": self.loop_time,
            "output_time_s": self.output_time,
            "checkpoint_time_s": self.checkpoint_time,
            "wall_time_s": self.wall_before + _time.perf_counter() - self.wall0,
            "checkpoints": self.checkpoints + 1,
            "loop_phases_s": self.phases(),
            "fpm_traction_solves": self.traction_solves(),
            "restarts": self.restarts,
        }
        self.finish_checkpoint()
        # With a reference the bond arrays come from `bond_changes`, not from the state.
        bonds = self.reference is None
        state = self.memory.state(e, bonds) if self.checkpoint_every else e.state(bonds)
        # Copies of the runner's arrays: the loop goes on changing them while the file is written.
        runner = {k: np.array(a, copy=True) for k, a in self.runner_arrays().items()}

        def members(pieces=None):
            positions = self.grid.positions
            return checkpoint.encode(state, self.reference, runner, self.case_text, positions, meta, pieces)

        # The file is written and fsynced by a thread while the loop goes on (most of a
        # checkpoint's time is the disk); `finish_checkpoint` collects it. Over MPI ranks each
        # writes its piece, and rank 0 the file that names them.
        if hasattr(e, "save_checkpoint"):
            job = e.save_checkpoint(self.checkpoint_path, state, self.reference, members)
        else:
            job = checkpoint.BackgroundSave(self.checkpoint_path, members())
        self.pending = (job, e.step, e.time)
        self.checkpoint_time += _time.perf_counter() - t0

    def finish_checkpoint(self):
        """Wait for the checkpoint being written, if any; log it, or raise its error."""
        if self.pending is None:
            return
        t0 = _time.perf_counter()
        job, step, time = self.pending
        self.pending = None
        size = job.result()  # raises the OSError of a failed write
        if isinstance(job, checkpoint.BackgroundSave):
            # A run over ranks that wrote into this folder before left pieces, stale now (over
            # ranks, rank 0 removes them when it commits).
            checkpoint.remove_stale_pieces(self.checkpoint_path.parent)
        self.checkpoint_time += _time.perf_counter() - t0
        self.checkpoints += 1
        self.last_checkpoint = (self.checkpoint_path, step)
        self.log.line(
            f"checkpoint at step {step} (t = {time:.6g} s): {size / 1e6:.2f} MB, written in "
            f"{job.seconds:.3f} s beside the loop -> {self.checkpoint_path.name}"
        )

    # --- the files at the end (or at an interruption) ---------------------------------------
    def finish(self, status: str, wall0: float, error: str | None = None) -> dict:
        self.finish_checkpoint()
        if self.series is not None:
            self.series.flush()
        engine, grid, case, out = self.engine, self.grid, self.case, self.out
        o = case["output"]
        t0 = _time.perf_counter()
        damage = grid.through_thickness(engine.damage())
        final = crack.analyse(
            grid.plane_positions,
            damage,
            self.threshold,
            self.spacing,
            self.notches,
            self.min_branch,
            self.clear,
        )
        if not grid.regular:
            # The crack analysis bins the nodes into columns and bands one spacing wide
            # (crack.analyse); on the scattered centroids of a mesh's cells a band of one crack
            # can split where the cells are coarser, which would read as a fork. Tips are kept
            # (the farthest crack nodes), the branch point is not claimed.
            final.branch_point, final.branches = None, []
        t_branch = crack.branching_time(grid.plane_positions, self.first_damage_time, final, self.spacing)
        angles = self.crack_angles(damage) if o["crack_angle_window"] is not None else None
        history = self.energy_history()
        write_energy_csv(out / "energy.csv", history)
        write_tip_csv(out / "crack_tip.csv", self.tip_samples)
        write_pd_fraction_csv(out / "pd_fraction.csv", self.sample_times, self.pd_fractions)
        switched, late, blocked = engine.switch_counts()
        if late and not self.quiet and status == "complete":
            print(
                f"warning: {late} node(s) switched only after a bond to them broke; switching.chi = "
                f"{case['switching']['chi']} is too high for this loading, lower it",
                file=sys.stderr,
            )
        if o["damage_png"] and self.has_pd:
            title = f"{case.name}: damage at t = {engine.time * 1e6:.1f} µs"
            if grid.dim == 3:
                title += " (largest through the thickness)"
            picture.save_damage_png(
                out / "damage.png",
                grid.plane_positions,
                damage,
                self.spacing,
                title,
                final.tips,
                final.branch_point,
            )
        elif o["damage_png"]:
            from .plot import save_stress_png  # matplotlib: imported only when a picture is drawn

            title = f"{case.name}: t = {engine.time * 1e6:.1f} µs"
            save_stress_png(
                out / "stress.png",
                grid.positions,
                engine.stresses(),
                engine.displacement(),
                self.spacing,
                title,
            )
        self.output_time += _time.perf_counter() - t0

        steps_done = engine.step
        bond_updates = engine.directed_bonds * steps_done
        summary = {
            **_common_summary(case, engine, self.derived),
            "status": status,
            **({"error": error} if error else {}),
            "broken_bonds": engine.broken_bonds,
            "pd_fraction_initial": self.pd_fraction,
            "pd_fraction_final": float((engine.node_kind() == 0).mean()),
            "pd_fraction_mean": float(np.mean(self.pd_fractions)) if self.pd_fractions else self.pd_fraction,
            "switching": {
                "enabled": self.adaptive,
                "switched_nodes": switched,
                "late_switches": late,
                "blocked_triggers": blocked,
            },
            "steps": self.steps,
            "steps_done": steps_done,
            "dt_s": engine.dt,
            "dt_stable_s": engine.dt_stable,
            "dt_stable_pd_s": engine.dt_stable_pd,
            "dt_stable_fpm_s": engine.dt_stable_fpm,
            # "bound": a proven lower bound of the FPM stable step; "estimate": Arnoldi's.
            "dt_stable_fpm_from": engine.dt_stable_fpm_from,
            "end_time_s": engine.time,
            "setup_time_s": self.setup_time,
            "loop_time_s": self.loop_time,
            # Where the loop's time went (thread 0): integration, traction solve, force chunks,
            # switching check, per-step bookkeeping, waiting at barriers.
            "loop_phases_s": self.phases(),
            "fpm_traction_solves": self.traction_solves(),
            "output_time_s": self.output_time,
            "checkpoint_every": self.checkpoint_every,
            "checkpoints_written": self.checkpoints,
            "checkpoint_time_s": self.checkpoint_time,
            "checkpoint_file": str(self.last_checkpoint[0]) if self.last_checkpoint else None,
            "restarts": self.restarts,
            "wall_time_s": self.wall_before + _time.perf_counter() - wall0,
            "threads": engine.threads,
            "ranks": getattr(engine, "ranks", 1),
            "mpi": engine.mpi_summary() if hasattr(engine, "mpi_summary") else None,
            "bond_updates_per_s": bond_updates / self.loop_time
            if self.loop_time > 0 and bond_updates
            else None,
            "bond_evaluation": "pairs" if engine.evaluates_pairs else "directed",
            "bytes_per_bond": engine.bytes_per_bond,
            "kernel_bytes_per_bond": engine.kernel_bytes_per_bond,
            "peak_memory_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "damage_threshold": self.threshold,
            # A 3D crack is read in the (x, y) plane (`Grid.through_thickness`).
            **(
                {"crack_read_on": "each (x, y) column's largest damage through the thickness"}
                if grid.dim == 3
                else {}
            ),
            "initiation_time_s": self.initiation_time,
            "branching_time_s": t_branch,
            **(
                {"branching": "not measured: the nodes of a mesh body lie on no grid (crack tips only)"}
                if not grid.regular
                else {}
            ),
            "branching_x_m": final.branch_point[0] if final.branch_point else None,
            "branching_y_m": final.branch_point[1] if final.branch_point else None,
            "tips_final": [list(t) for t in final.tips],
            **(angles or {}),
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


RUNNER_ARRAYS = (
    "energy_history",
    "tip_times",
    "tip_counts",
    "tip_xy",
    "sample_times",
    "pd_fractions",
    "first_damage_time",
    "frame_times",
    "frame_files",
)


class _Stop(Exception):
    def __init__(self, signum: int):
        self.signum = signum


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
    if "crack_angles_deg" in s:
        parts.append(
            "crack angles to the notches "
            + ", ".join("none" if a is None else f"{a:+.1f}" for a in s["crack_angles_deg"])
            + " deg"
        )
    return "; ".join(parts) + f" -> {out_dir}"
