"""One body over MPI ranks (`peripoint.parallel`): `mpiexec -n N peripoint run CASE` gives the
single-process run's outputs bit for bit (every frame's displacement, velocity and damage, the
crack-tip samples, the summary's crack), its energies to round-off, its frames in a piece per
rank; its checkpoints, a piece per rank, resume on any number of ranks with the bits of the run
never stopped; a rank that dies stops the run, SIGINT checkpoints every rank; what it cannot do
yet is refused in one line."""

import csv
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import EXAMPLES
from peripoint.output import read_frame

mpi4py = pytest.importorskip("mpi4py")
MPIEXEC = shutil.which("mpiexec", path=os.pathsep.join([os.path.dirname(sys.executable), os.environ["PATH"]]))
pytestmark = pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec")

# The benchmark plate (64,000 nodes) to 20 us: long enough a run over ranks to stop it on the
# way. Frames every 200 steps, a checkpoint every 100.
LONG = ("ha_bobaru_2010.toml", ["time.end=20e-6", "output.every=200", "output.checkpoint_every=100"])


# The coarse Ha & Bobaru plate (4,000 nodes) through branching; a 3D plate three nodes thick.
CASES = {
    "2d": ("ha_bobaru_2010_coarse.toml", ["time.dt=5e-8", "time.end=30e-6", "output.frames=5"]),
    "3d": (
        "ha_bobaru_2010_3d_coarse.toml",
        [
            "geometry.z=[0.0,0.003]",
            "discretization.spacing=1e-3",
            "discretization.horizon=3e-3",
            "time.dt=50e-9",
            "time.end=12e-6",
            "output.frames=3",
        ],
    ),
}


def _command(case, out, ranks: int, extra=(), restart=None):
    """`case`: a key of CASES, a (file, settings) pair, or a file of examples/."""
    name, sets = case if isinstance(case, tuple) else CASES.get(case, (case, []))
    cmd = [sys.executable, "-m", "peripoint.cli", "run", str(EXAMPLES / name), "--out", str(out), "--quiet"]
    for s in [*sets, *extra]:
        cmd += ["--set", s]
    if restart is not None:
        cmd += ["--restart", str(restart)]
    if ranks > 1:
        cmd = [MPIEXEC, "-n", str(ranks), *cmd]
    return cmd


def _run(case, out, ranks: int, extra=(), restart=None):
    return subprocess.run(
        _command(case, out, ranks, extra, restart), capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    runs = {}
    for case in CASES:
        out = tmp_path_factory.mktemp(f"single_{case}")
        r = _run(case, out, 1)
        assert r.returncode == 0, r.stderr
        runs[case] = out
    return runs


def _frames(out):
    """The frames' file names without their suffix (.vtu on one process, .pvtu over ranks)."""
    return sorted(f.rsplit(".", 1)[0] for f in os.listdir(out) if f.endswith((".vtu", ".pvtu")))


def _frame(out, stem):
    """A frame's point fields, from its .vtu or from the pieces of its .pvtu."""
    path = out / f"{stem}.vtu"
    return read_frame(path if path.exists() else out / f"{stem}.pvtu")[1]


@pytest.mark.parametrize(("case", "ranks"), [("2d", 2), ("2d", 3), ("3d", 2)])
def test_a_run_over_ranks_gives_the_single_process_runs_bits(single, tmp_path, case, ranks):
    r = _run(case, tmp_path, ranks)
    assert r.returncode == 0, r.stderr
    one, many = single[case], tmp_path
    assert _frames(one) == _frames(many) and len(_frames(one)) >= 3
    for f in _frames(one):
        a, b = _frame(one, f), _frame(many, f)
        for key in ("displacement", "velocity", "damage"):
            assert np.array_equal(a[key], b[key]), f"{f}: {key}"
    final = _frame(one, _frames(one)[-1])["damage"]
    assert (final > 0.35).sum() > 50, "the run must grow a crack"
    # Over ranks each frame is a .pvtu over a piece per rank, which VTK (ParaView's reader)
    # reads as the whole body.
    last = many / f"{_frames(many)[-1]}.pvtu"
    pieces = list((many / f"{last.stem.rsplit('_', 1)[0]}_pieces").glob(f"{last.stem}_*.vtu"))
    assert last.exists() and len(pieces) == ranks
    if importlib.util.find_spec("vtk") is not None:
        import vtk
        from vtk.util.numpy_support import vtk_to_numpy

        reader = vtk.vtkXMLPUnstructuredGridReader()
        reader.SetFileName(str(last))
        reader.Update()
        grid = reader.GetOutput()
        assert grid.GetNumberOfPoints() == len(final) == grid.GetNumberOfCells()
        assert np.array_equal(vtk_to_numpy(grid.GetPointData().GetArray("damage")), final)
    assert (one / "crack_tip.csv").read_text() == (many / "crack_tip.csv").read_text()
    s1, sn = (json.loads((d / "summary.json").read_text()) for d in (one, many))
    for key in ("broken_bonds", "branching_x_m", "branching_time_s", "tips_final", "steps_done"):
        assert s1[key] == sn[key], key
    assert (s1["ranks"], sn["ranks"]) == (1, ranks)
    # The energies are sums over the ranks' nodes in another order: equal to round-off.
    e1, en = (np.array(list(csv.reader((d / "energy.csv").open()))[1:], dtype=float) for d in (one, many))
    assert e1.shape == en.shape
    scale = np.abs(e1[:, 2:]).max()
    assert np.abs(e1 - en).max() <= 1e-10 * scale


def test_what_a_run_over_ranks_cannot_do_yet_is_refused_in_one_line(tmp_path):
    r = _run("ha_bobaru_2010_model1.toml", tmp_path / "m1", 2)
    assert r.returncode == 2, r.stderr
    # Every rank says the same one line (the launcher may add its own report of the exit).
    lines = {line for line in r.stderr.splitlines() if line.startswith("peripoint:")}
    assert len(lines) == 1 and "model.kind" in lines.pop(), r.stderr


# The coarse plate with a fixed frame interval, so that a run stopped early and continued
# writes the frames of the run that was never stopped.
# Per case: its settings, the end of its first leg and of the run, and the leg's last step.
RESUMABLE = {
    "2d": (["time.dt=5e-8", "output.every=100", "output.checkpoint_every=150"], 15e-6, 30e-6, 300),
    "3d": (["output.every=40", "output.checkpoint_every=60"], 6e-6, 12e-6, 120),
}


def _same_run(one, other):
    """Every frame's displacement, velocity and damage, and the crack-tip samples, bit for bit."""
    assert _frames(one) == _frames(other) and len(_frames(one)) >= 5
    for f in _frames(one):
        a, b = _frame(one, f), _frame(other, f)
        for key in ("displacement", "velocity", "damage"):
            assert np.array_equal(a[key], b[key]), f"{f}: {key}"
    assert (one / "crack_tip.csv").read_text() == (other / "crack_tip.csv").read_text()
    s1, s2 = (json.loads((d / "summary.json").read_text()) for d in (one, other))
    for key in ("broken_bonds", "branching_x_m", "branching_time_s", "tips_final", "steps_done"):
        assert s1[key] == s2[key], key


def _pieces(folder):
    return sorted(f.name for f in folder.iterdir() if f.name.startswith("checkpoint.step"))


@pytest.fixture(scope="module")
def resumable_single(tmp_path_factory):
    runs = {}
    for case, (sets, _, end, _) in RESUMABLE.items():
        runs[case] = tmp_path_factory.mktemp(f"resumable_single_{case}")
        r = _run(case, runs[case], 1, [*sets, f"time.end={end}"])
        assert r.returncode == 0, r.stderr
    return runs


@pytest.mark.parametrize(("case", "first", "then"), [("2d", 2, 3), ("2d", 1, 2), ("2d", 3, 1), ("3d", 2, 3)])
def test_a_checkpoint_over_ranks_resumes_on_any_number_of_ranks(
    resumable_single, tmp_path, case, first, then
):
    sets, leg, end, last = RESUMABLE[case]
    out = tmp_path / "run"
    r = _run(case, out, first, [*sets, f"time.end={leg}"])
    assert r.returncode == 0, r.stderr
    # One piece per rank, of the last checkpoint only.
    assert _pieces(out) == (
        [f"checkpoint.step{last:010d}.rank{k}of{first}.npz" for k in range(first)] if first > 1 else []
    )
    if first > 1 and case == "2d":
        # Without one of its pieces the checkpoint is refused in one line naming the piece.
        broken = tmp_path / "broken"
        shutil.copytree(out, broken)
        (broken / _pieces(out)[-1]).unlink()
        r = _run(
            case, tmp_path / "elsewhere", 1, [*sets, f"time.end={end}"], restart=broken / "checkpoint.npz"
        )
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert f"piece {first - 1} of the {first}" in r.stderr and f"written by rank {first - 1}" in r.stderr
    r = _run(case, out, then, [*sets, f"time.end={end}"], restart=out / "checkpoint.npz")
    assert r.returncode == 0, r.stderr
    _same_run(resumable_single[case], out)


def _wait_for(predicate, proc, what: str, limit: float = 120.0):
    """Poll `predicate` until it holds; fail if `proc` ends first or `limit` seconds pass."""
    t0 = time.monotonic()
    while not predicate():
        assert proc.poll() is None, f"the run ended before {what}: {proc.communicate()}"
        assert time.monotonic() - t0 < limit, f"no {what} after {limit} s"
        time.sleep(0.02)


def _checkpoint_steps(out) -> list[int]:
    log = out / "run.log"
    text = log.read_text() if log.exists() else ""
    return [int(m) for m in re.findall(r"checkpoint at step (\d+)", text)]


def test_a_rank_that_dies_stops_the_run_and_a_signal_checkpoints_every_rank(tmp_path):
    single, out = tmp_path / "single", tmp_path / "run"
    assert _run(LONG, single, 1).returncode == 0
    # Rank 1 is killed after the first checkpoint: the launcher stops rank 0 within seconds
    # and names the process, which run.log names as rank 1.
    proc = subprocess.Popen(
        _command(LONG, out, 2), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    _wait_for(lambda: _checkpoint_steps(out), proc, "a checkpoint")
    pid = int(re.search(r"rank 1: pid (\d+)", (out / "run.log").read_text()).group(1))
    os.kill(pid, signal.SIGKILL)
    t0 = time.monotonic()
    report, _ = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 10.0 and proc.returncode != 0
    assert f"PID {pid}" in report, report
    # Its last checkpoint is whole: resumed on 3 ranks, which SIGINT then stops after a later
    # checkpoint (each rank writes its piece of a last one).
    first = max(_checkpoint_steps(out))
    proc = subprocess.Popen(
        _command(LONG, out, 3, restart=out / "checkpoint.npz"), stderr=subprocess.PIPE, text=True
    )
    _wait_for(lambda: max(_checkpoint_steps(out)) > first, proc, "a checkpoint after the restart")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.startswith("peripoint:")]
    assert len(lines) == 1 and "interrupted by SIGINT" in lines[0], err
    step = int(re.search(r"at step (\d+)", lines[0]).group(1))
    assert _pieces(out) == [f"checkpoint.step{step:010d}.rank{k}of3.npz" for k in range(3)]
    # Resumed on one process, the run ends with the bits of the run never stopped.
    r = _run(LONG, out, 1, restart=out / "checkpoint.npz")
    assert r.returncode == 0, r.stderr
    _same_run(single, out)
    assert json.loads((out / "summary.json").read_text())["broken_bonds"] > 1000


def test_a_rank_that_finishes_last_is_not_cut_short_by_one_that_left_before(tmp_path):
    """On one process `peripoint` leaves by `os._exit` (`cli.entry`); a rank that left so,
    without `MPI_Finalize` and the MPI library's exit handlers, would count as failed for the
    launcher, which then kills the ranks still writing (silently, or with exit 9)."""
    script = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from mpi4py import MPI\n"
        "import peripoint.cli as cli\n"
        "def main():\n"
        "    rank = MPI.COMM_WORLD.Get_rank()\n"
        "    time.sleep(1.5 * rank)\n"
        f"    Path({str(tmp_path)!r}, f'rank{{rank}}').write_text('done')\n"
        "    return 0\n"
        "cli.main = main\n"
        "cli.entry()\n"
    )
    r = subprocess.run(
        [MPIEXEC, "-n", "2", sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rank0", "rank1"]
