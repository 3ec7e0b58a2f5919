"""One body over MPI ranks (`peripoint.parallel`): `mpiexec -n N peripoint run CASE` gives the
single-process run's outputs bit for bit (every frame's displacement, velocity and damage, the
crack-tip samples, the summary's crack), its energies to round-off; what it cannot do yet is
refused in one line."""

import csv
import json
import os
import shutil
import subprocess
import sys

import meshio
import numpy as np
import pytest

from conftest import EXAMPLES

mpi4py = pytest.importorskip("mpi4py")
MPIEXEC = shutil.which("mpiexec", path=os.pathsep.join([os.path.dirname(sys.executable), os.environ["PATH"]]))
pytestmark = pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec")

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


def _run(case: str, out, ranks: int, extra=()):
    name, sets = CASES.get(case, (case, []))
    cmd = [sys.executable, "-m", "peripoint.cli", "run", str(EXAMPLES / name), "--out", str(out), "--quiet"]
    for s in [*sets, *extra]:
        cmd += ["--set", s]
    if ranks > 1:
        cmd = [MPIEXEC, "-n", str(ranks), *cmd]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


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
    return sorted(f for f in os.listdir(out) if f.endswith(".vtu"))


@pytest.mark.parametrize(("case", "ranks"), [("2d", 2), ("2d", 3), ("3d", 2)])
def test_a_run_over_ranks_gives_the_single_process_runs_bits(single, tmp_path, case, ranks):
    r = _run(case, tmp_path, ranks)
    assert r.returncode == 0, r.stderr
    one, many = single[case], tmp_path
    assert _frames(one) == _frames(many) and len(_frames(one)) >= 3
    for f in _frames(one):
        a, b = meshio.read(one / f), meshio.read(many / f)
        for key in ("displacement", "velocity", "damage"):
            assert np.array_equal(a.point_data[key], b.point_data[key]), f"{f}: {key}"
    final = meshio.read(one / _frames(one)[-1]).point_data["damage"]
    assert (final > 0.35).sum() > 50, "the run must grow a crack"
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
    r = _run("2d", tmp_path / "ck", 2, ["output.checkpoint_every=100"])
    assert r.returncode == 2 and "output.checkpoint_every" in r.stderr
