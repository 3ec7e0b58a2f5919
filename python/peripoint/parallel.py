"""One body over several MPI ranks: `mpiexec -n N peripoint run CASE.toml`.

Each rank builds the body and advances one part of it (`peripoint_core::step::part`): whole
pair bands of consecutive nodes, with about equal numbers of bond slices. A step is the first
half of the velocity-Verlet step of the rank's part (kick, drift, prescribed motion), the halo
exchange (every rank sends the new displacements of its nodes that another rank's bonds reach,
and receives those of its halo; meanwhile it runs the forces of its bands that read no halo),
and the second half (the other forces, kick, bookkeeping). Every node
then has the bits of the single-process run: damage, displacement and velocity are the same.

The outputs are the single-process run's: every rank runs the same driver, rank 0 on the
fields gathered from all (the crack analysis included), the others on their own rows; each rank
writes its nodes' piece of every VTU frame and rank 0 the .pvtu over them and the other
outputs. Checkpoints are written in parallel, a piece per rank (`peripoint.checkpoint`), and
a restart reads them on any number of ranks. The ranks agree, between engine calls, on how
many steps the next call runs and on whether a signal arrived on any of them: Ctrl-C or
SIGTERM (mpiexec passes them on to every rank) stop all ranks after the same step with a
checkpoint. So far the ranks share the work and
the exchange but each holds the whole body's arrays, and only all-PD bodies can be cut.

MPI comes from mpi4py with an MPI from the package index (`python -m pip install ".[mpi]"`
installs mpi4py and MPICH); mpi4py is imported only when a launcher started this process as
one of several ranks, so a run without mpiexec never loads MPI."""

from __future__ import annotations

import errno
import os
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from . import checkpoint, output
from .errors import CaseError, DivergenceError, PeripointError

# The variables MPI launchers set to the number of ranks: MPICH's Hydra (and Intel MPI), Open
# MPI's mpirun, Slurm's srun (a job step's; a batch script's SLURM_NTASKS is not a launch).
_SIZE_VARIABLES = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "SLURM_STEP_NUM_TASKS")


def launched_ranks() -> int:
    """The number of ranks the launcher started, from its environment (1 without one)."""
    for name in _SIZE_VARIABLES:
        value = os.environ.get(name, "")
        if value.isdigit() and int(value) > 0:
            return int(value)
    return 1


def launched_rank() -> int:
    """This process's rank as the launcher numbered it, from its environment (0 without one)."""
    for name in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "SLURM_PROCID"):
        value = os.environ.get(name, "")
        if value.isdigit():
            return int(value)
    return 0


def world():
    """mpi4py's COMM_WORLD where this process is one of several ranks, else None."""
    if launched_ranks() <= 1:
        return None
    try:
        from mpi4py import MPI
    except ImportError:
        raise CaseError(
            "run: started as one of several MPI ranks but mpi4py is not installed; "
            'install it with python -m pip install ".[mpi]", or run on one rank'
        ) from None
    comm = MPI.COMM_WORLD
    return comm if comm.Get_size() > 1 else None


def check_case(case) -> None:
    """What a run over ranks cannot do yet, refused with the key to change."""
    if case.model.kind != "pd":
        raise CaseError(
            f"model.kind: a run over MPI ranks takes an all-PD body so far (this case is "
            f"'{case.model.kind}'); run it on one rank"
        )
    if case["run"]["kind"] == "static":
        raise CaseError("run.kind: a static solve runs on one rank; run it without mpiexec")


class RankEngine:
    """The engine of one rank: advances its part, exchanges the halo every step, and answers
    for the whole body where the driver reads the state (fields gathered to rank 0, counts and
    energies summed on every rank, which all take the same decisions from them). Everything
    else is the local engine's."""

    def __init__(self, engine, comm):
        self._engine, self._comm = engine, comm
        self.rank, self.ranks = comm.Get_rank(), comm.Get_size()
        try:
            parts = engine.split(self.ranks, self.rank)
        except Exception as e:
            raise CaseError(f"run: the body cannot be cut into {self.ranks} parts: {e}") from None
        self._parts = parts
        lo, hi, read_lo, read_hi = parts[self.rank]
        self._own = (lo, hi)
        # What goes to and comes from each other rank: the overlaps of its halo with our nodes,
        # and of our halo with its nodes.
        self._sends, self._receives = [], []
        for q, (qlo, qhi, qread_lo, qread_hi) in enumerate(parts):
            if q == self.rank:
                continue
            for a, b in ((qread_lo, qlo), (qhi, qread_hi)):
                a, b = max(a, lo), min(b, hi)
                if a < b:
                    self._sends.append((q, a, b))
            for a, b in ((read_lo, lo), (hi, read_hi)):
                a, b = max(a, qlo), min(b, qhi)
                if a < b:
                    self._receives.append((q, a, b))
        self._entries = engine.bond_entries_of(lo, hi)
        self._dim = engine.displacement_rows(0, 0).shape[1]
        self._first_history = True
        self._history: list[np.ndarray] = []
        self._budget: float | None = None
        # Seconds in this rank's part of the steps and in the exchange, and the steps run.
        self._seconds, self._steps = [0.0, 0.0], 0

    def processes(self) -> str:
        """Which process is which rank (every rank calls this together): the launcher names a
        rank that dies by its process id and host."""
        me = (os.getpid(), socket.gethostname())
        return "; ".join(
            f"rank {r}: pid {pid} on {host}" for r, (pid, host) in enumerate(self._comm.allgather(me))
        )

    def __getattr__(self, name):
        return getattr(self._engine, name)

    # --- the time loop ------------------------------------------------------------------------
    def run(self, steps: int) -> None:
        """Advance `steps` steps. An error of this rank's engine (a velocity that is not
        finite) stops every rank: the others wait for its halo. The runaway check of the
        energies runs here, on their sums over the ranks (`_check_energies`)."""
        e, clock = self._engine, time.perf_counter
        try:
            for _ in range(int(steps)):
                t0 = clock()
                e.begin_part_step()
                t1 = clock()
                requests, buffers = self._post_halo()
                t2 = clock()
                e.interior_part_forces()  # while the halo is on its way
                t3 = clock()
                self._receive_halo(requests, buffers)
                t4 = clock()
                e.finish_part_step(True)
                self._seconds[0] += (t1 - t0) + (t3 - t2) + (clock() - t4)
                self._seconds[1] += (t2 - t1) + (t4 - t3)
            self._steps += int(steps)
        except PeripointError as err:
            sys.stderr.write(f"peripoint: error on rank {self.rank} of {self.ranks}: {err}\n")
            sys.stderr.flush()
            self._comm.Abort(2)
        self._check_energies()

    def agree(self, steps: int, signum: int | None) -> tuple[int, int | None]:
        """The steps every rank's next engine call runs (the fewest any rank asks for: each
        sizes its calls by its own clock) and the signal they stop for (any rank's)."""
        from mpi4py import MPI

        mine = np.array([steps, -(signum or 0)], dtype=np.int64)
        both = np.empty_like(mine)
        self._comm.Allreduce(mine, both, op=MPI.MIN)
        return int(both[0]), (int(-both[1]) or None)

    def _check_energies(self) -> None:
        """The engine's runaway check (kinetic + elastic energy above ten times the energy at
        t = 0 plus the work put in) on the samples summed over the ranks."""
        new = self._summed(self._engine.take_energy_history())
        self._history.append(new)
        if self._budget is None and len(new):
            self._budget = float(new[0, 2] + new[0, 3])
        for step, t, kinetic, elastic, work, _ in new:
            budget = (self._budget or 0.0) + abs(work)
            if not (kinetic + elastic <= 10.0 * budget + 1e-300):
                raise DivergenceError(
                    f"run diverged at step {int(step)} (t = {t:.4e} s): kinetic + elastic energy "
                    f"{kinetic + elastic:.3e} J exceeds ten times the energy put in ({budget:.3e} J); "
                    "check time.dt, the loads and the material constants"
                )

    def _post_halo(self):
        """Post the receives of this rank's halo and the sends of its nodes in the others'."""
        comm, e = self._comm, self._engine
        buffers, requests = [], []
        for q, a, b in self._receives:
            buf = np.empty((b - a, self._dim))
            buffers.append((a, buf))
            requests.append(comm.Irecv(buf, source=q, tag=0))
        for q, a, b in self._sends:
            rows = np.ascontiguousarray(e.displacement_rows(a, b))
            buffers.append((None, rows))  # alive until the send is done
            requests.append(comm.Isend(rows, dest=q, tag=0))
        return requests, buffers

    def _receive_halo(self, requests, buffers) -> None:
        """Wait for the halo and copy it in."""
        _wait_all(requests)
        for a, buf in buffers:
            if a is not None:
                self._engine.set_displacement_rows(a, buf)

    def mpi_summary(self) -> dict:
        """summary.json's "mpi": the parts, the halo traffic per step, and where the ranks'
        loop time went (the exchange includes waiting for the slowest rank's halo)."""
        compute, exchange = (self._comm.allgather(x) for x in self._seconds)
        sent = [(b - a) * self._dim * 8 for _, a, b in self._sends]
        mean = sum(compute) / len(compute)
        return {
            "ranks": self.ranks,
            "part_nodes": [hi - lo for lo, hi, _, _ in self._parts],
            "halo_nodes": [(lo - rlo) + (rhi - hi) for lo, hi, rlo, rhi in self._parts],
            "messages_per_step": self._comm.allreduce(len(self._sends)),
            "halo_bytes_per_step": self._comm.allreduce(sum(sent)),
            "compute_s": compute,
            "exchange_s": exchange,
            "load_imbalance": max(compute) / mean if mean > 0 else None,
            "steps": self._steps,
        }

    def piece(self, folder: Path) -> output.Piece:
        """The piece of every VTU frame this rank writes into `folder`: its own nodes."""
        return output.Piece(self.rank, self.ranks, self._own, Path(folder), self._any_rank)

    def _any_rank(self, flag: bool) -> bool:
        return bool(self._comm.allreduce(bool(flag), op=_mpi().LOR))

    # --- checkpoints --------------------------------------------------------------------------
    def save_checkpoint(self, path: Path, state: dict, reference, main: Callable[[list[str]], dict]):
        """Write this rank's piece of the checkpoint `path` (`checkpoint.encode_piece`) beside
        the loop; the returned job's `result()` then commits it on every rank together."""
        step = int(state["step"])
        names = [checkpoint.piece_name(step, r, self.ranks) for r in range(self.ranks)]
        piece = checkpoint.encode_piece(
            state,
            reference,
            self.rank,
            self.ranks,
            self._own,
            self._entries,
            self._engine.prescribed_nodes(),
        )
        members = main(names) if self.rank == 0 else None
        return _PieceSave(self._comm, Path(path), path.parent / names[self.rank], piece, members, names)

    def set_state(self, state: dict) -> None:
        """The whole body's state (a restart). The external work is kept per rank, as a sum
        over its own nodes: restarted on the parts that wrote the checkpoint, each rank takes
        its own; otherwise rank 0 takes the sum."""
        state = dict(state)
        parts, work = state.pop("parts.nodes", None), state.pop("external_work.parts", None)
        mine = [(lo, hi) for lo, hi, _, _ in self._parts]
        if parts is not None and [tuple(int(x) for x in p) for p in parts] == mine:
            state["external_work"] = float(work[self.rank])
        elif self.rank != 0:
            state["external_work"] = 0.0
        self._engine.set_state(state)

    # --- the whole body's state ---------------------------------------------------------------
    def _gather(self, values: np.ndarray) -> np.ndarray:
        """The whole body's field on rank 0, gathered from every rank's own rows; on the other
        ranks their own arrays, in which only their own rows are current. Only rank 0 keeps
        what needs the whole body (the frames' .pvtu, the crack analysis, the summary, the
        checkpoint's shared file); every rank writes its own rows of a frame."""
        lo, hi = self._own
        parts = self._comm.gather(np.ascontiguousarray(values[lo:hi]), root=0)
        return np.concatenate(parts) if self.rank == 0 else values

    def displacement(self) -> np.ndarray:
        return self._gather(self._engine.displacement())

    def velocity(self) -> np.ndarray:
        return self._gather(self._engine.velocity())

    def damage(self) -> np.ndarray:
        return self._gather(self._engine.damage())

    @property
    def broken_bonds(self) -> int:
        return self._comm.allreduce(self._engine.broken_entries_of(*self._own)) // 2

    def take_energy_history(self) -> np.ndarray:
        """The energy samples since the last call, summed over the ranks."""
        self._check_energies()
        out = np.concatenate(self._history) if self._history else np.zeros((0, 6))
        self._history = []
        return out

    def _summed(self, history) -> np.ndarray:
        """A rank's samples (each over its nodes) summed over the ranks; the sample at step 0,
        taken when the body was built, is the whole body's on every rank and counts once."""
        h = np.array(history, dtype=float).reshape(-1, 6)
        if self._first_history and self.rank != 0:
            h[h[:, 0] == 0, 2:] = 0.0
        self._first_history = False
        from mpi4py import MPI

        sums = np.empty_like(h[:, 2:])
        self._comm.Allreduce(np.ascontiguousarray(h[:, 2:]), sums, op=MPI.SUM)
        return np.column_stack([h[:, :2], sums])


class _PieceSave:
    """A rank's piece of a checkpoint, written by a thread (`checkpoint.BackgroundSave`), and
    the commit every rank calls together (`result`): once all pieces are on disk, rank 0
    writes the file that names them and removes the pieces of earlier checkpoints. A rank
    whose write failed raises its error; the others raise one that names it."""

    def __init__(self, comm, path: Path, piece_path: Path, piece: dict, main: dict | None, names):
        self._comm, self._path, self._main, self._names = comm, path, main, names
        piece_path.parent.mkdir(parents=True, exist_ok=True)
        self._job = checkpoint.BackgroundSave(piece_path, piece)

    @property
    def seconds(self) -> float:
        return self._job.seconds

    def result(self) -> int:
        size, error = 0, None
        try:
            size = self._job.result()
        except OSError as e:
            error = e
        failed = [r for r, bad in enumerate(self._comm.allgather(error is not None)) if bad]
        if error is not None:
            raise error
        if failed:
            raise OSError(errno.EIO, f"rank {failed[0]} could not write its piece of the checkpoint")
        if self._main is not None:
            try:
                size += checkpoint.save(self._path, self._main)
                checkpoint.remove_stale_pieces(self._path.parent, keep=set(self._names))
            except OSError as e:
                error = e
        if not self._comm.bcast(error is None, root=0):
            if error is not None:
                raise error
            raise OSError(errno.EIO, f"rank 0 could not write {self._path}")
        return self._comm.allreduce(size)


def _mpi():
    from mpi4py import MPI

    return MPI


def _wait_all(requests) -> None:
    _mpi().Request.Waitall(requests)
