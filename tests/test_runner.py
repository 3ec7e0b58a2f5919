"""End-to-end runs: the coarse Ha & Bobaru benchmark reproduces the reference crack pattern
(SPEC 4.4, run d3m3) and writes every output."""

import csv
import json
import math
import xml.etree.ElementTree as ET

import matplotlib.image
import meshio
import numpy as np
import pytest

import peripoint
from conftest import EXAMPLES
from peripoint.case import load_case


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def coarse_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("coarse")
    summary = peripoint.run(load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml"), out, progress=False)
    return out, summary


def test_coarse_benchmark_branches_like_the_reference(coarse_run):
    _, s = coarse_run
    # SPEC 4.4 (d3m3, notch tip at x = 50 mm): branching 20-21 mm right of the tip at 26-28 us;
    # branch tips at 46 us at x = 43.5 +- 3 mm right of the centre, |y| = 14.5 +- 3 mm.
    assert 7e-6 <= s["initiation_time_s"] <= 14e-6
    assert abs(s["branching_x_m"] - 0.070) <= 0.004
    assert abs(s["branching_y_m"] - 0.020) <= 0.001
    assert abs(s["branching_time_s"] - 26e-6) <= 3e-6
    tips = sorted(s["tips_final"], key=lambda t: -t[1])
    assert len(tips) == 2
    for x, y in tips:
        assert abs(x - 0.0935) <= 0.003
        assert abs(abs(y - 0.02) - 0.0145) <= 0.003
    # symmetric about the notch line within one spacing
    assert abs((tips[0][1] - 0.02) + (tips[1][1] - 0.02)) <= 1e-3 + 1e-12
    assert abs(tips[0][0] - tips[1][0]) <= 1e-3 + 1e-12


def test_tip_speed_stays_below_the_rayleigh_speed(coarse_run):
    out, s = coarse_run
    rows = _rows(out / "crack_tip.csv")
    t = np.array([float(r["time_s"]) for r in rows if r["tip"] == "0"])
    x = np.array([float(r["x_m"]) for r in rows if r["tip"] == "0"])
    before = t < s["branching_time_s"]
    # mean speed from initiation + 2 us to branching (SPEC: 1400 +- 200 m/s, < 0.6 c_R)
    a = np.searchsorted(t, s["initiation_time_s"] + 2e-6)
    b = np.nonzero(before)[0][-1]
    speed = (x[b] - x[a]) / (t[b] - t[a])
    assert 1000 < speed < 0.6 * 3036, speed


def test_energy_balance_closes_with_the_fracture_energy(coarse_run):
    """kinetic + elastic + dissipated = work of the loads (to the Verlet error), and the energy
    dissipated by broken bonds is of the order of G0 times the crack area (the PD damage band
    is a few bonds wide, so somewhat more)."""
    out, s = coarse_run
    rows = _rows(out / "energy.csv")
    work = max(float(r["external_work_J"]) for r in rows)
    worst = max(abs(float(r["balance_error_J"])) for r in rows) / work
    print(f"energy balance error: {worst:.2%} of the work")
    assert worst < 0.01
    (bx, by), tips = (s["branching_x_m"], s["branching_y_m"]), s["tips_final"]
    length = (bx - 0.05) + sum(math.dist((bx, by), t) for t in tips)
    fracture = 204.0 * 1e-3 * length  # G0 * thickness * crack length
    ratio = float(rows[-1]["dissipated_J"]) / fracture
    print(f"dissipated {float(rows[-1]['dissipated_J']):.4f} J = {ratio:.2f} x G0 x crack area")
    assert 0.8 < ratio < 2.5, ratio


def test_outputs_are_complete_and_readable(coarse_run):
    out, s = coarse_run
    for key in (
        "nodes",
        "bonds",
        "steps",
        "dt_s",
        "dt_stable_s",
        "setup_time_s",
        "loop_time_s",
        "output_time_s",
        "threads",
        "initiation_time_s",
        "branching_time_s",
        "branching_x_m",
        "branching_y_m",
        "tips_final",
    ):
        assert key in s, key
    assert json.loads((out / "summary.json").read_text())["nodes"] == 4000
    frames = ET.parse(out / "ha_bobaru_2010_coarse.pvd").getroot().findall(".//DataSet")
    assert len(frames) == 47  # t = 0 and 46 frames
    times = [float(f.get("timestep")) for f in frames]
    assert times[0] == 0 and abs(times[-1] - 46e-6) < 1e-12 and times == sorted(times)
    last = meshio.read(out / frames[-1].get("file"))
    assert last.points.shape == (4000, 3)
    for name in ("displacement", "velocity", "damage", "node_kind"):
        assert name in last.point_data
    assert last.point_data["damage"].max() > 0.5
    img = matplotlib.image.imread(out / "damage.png")
    assert img.ndim == 3 and img.std() > 0.05
    with open(out / "energy.csv") as f:
        assert next(csv.reader(f)) == [
            "step",
            "time_s",
            "kinetic_J",
            "elastic_J",
            "external_work_J",
            "dissipated_J",
            "balance_error_J",
        ]


@pytest.mark.parametrize(
    "grid",
    [
        # 100 x 40 nodes: slices of 8 straddle the rows, a mix of stencil and general slices.
        {},
        # 200 x 80 nodes (dx = 0.5 mm, m = 4): every slice is a stencil slice.
        {"discretization.spacing": 0.5e-3, "discretization.horizon": 2e-3, "time.dt": 50e-9},
    ],
    ids=["mixed-slices", "stencil-slices"],
)
def test_same_damage_on_one_and_two_threads_and_from_run_to_run(grid):
    """Determinism: the damage and displacement fields are bit-identical on 1 and 2 threads and
    between two runs on 2 threads (the kernel sums each node's bonds in a fixed order)."""
    runs = []
    for threads in (1, 2, 2):
        settings = {
            "run.threads": threads,
            "time.end": 30e-6,
            "output.vtu": False,
            "output.damage_png": False,
        }
        case = load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml", **settings, **grid)
        engine, _grid, d = peripoint.build_engine(case)
        engine.run(d["steps"])
        runs.append((engine.damage(), engine.displacement()))
    for damage, displacement in runs[1:]:
        assert np.array_equal(runs[0][0], damage)
        assert np.array_equal(runs[0][1], displacement)
    assert runs[0][0].max() > 0.5


def test_a_run_in_pieces_gives_the_bits_of_one_run():
    """After the first step of a call, the force items also drift their nodes for the next step
    into a second buffer (team_loop); the first step of every call drifts in a phase of its own.
    An adaptive run with tractions, body loads, breaking and switches, done in one call and in
    pieces of 1, 7 and 50 steps, must agree bit for bit."""
    settings = {"time.end": 20e-6, "output.vtu": False, "output.damage_png": False}
    case = load_case(EXAMPLES / "ha_bobaru_2010_model2.toml", **settings)
    runs = []
    for pieces in ([None], [1, 7, 50, None]):
        engine, _grid, d = peripoint.build_engine(case)
        done = 0
        for k in pieces:
            k = d["steps"] - done if k is None else k
            engine.run(k)
            done += k
        runs.append((engine.displacement(), engine.velocity(), engine.damage(), engine.switch_counts()))
    for a, b in zip(*runs):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert runs[0][3][0] > 0, "nodes switched"
    assert runs[0][2].max() > 0.3, "bonds broke"


@pytest.mark.slow
def test_full_benchmark_reproduces_the_reference_pattern(tmp_path):
    """The 64,000-node Ha & Bobaru run (about 12 s): SPEC 4.4 d1m4 and the LAMMPS run."""
    s = peripoint.run(load_case(EXAMPLES / "ha_bobaru_2010.toml"), tmp_path, progress=False)
    assert 7e-6 <= s["initiation_time_s"] <= 11e-6
    assert abs(s["branching_x_m"] - 0.068) <= 0.003
    assert abs(s["branching_time_s"] - 23e-6) <= 3e-6
    assert len(s["tips_final"]) == 2
    for x, y in s["tips_final"]:
        assert abs(x - 0.094) <= 0.003
        assert abs(abs(y - 0.02) - 0.015) <= 0.003


def test_the_largest_von_mises_stress_does_not_overflow_for_absurd_stresses():
    """A static case with absurd moduli gives stresses past 1e154 Pa: the summary's von Mises
    figure must still be the right number, without an overflow warning."""
    import warnings

    from peripoint.runner import _max_von_mises

    stress = np.array([[1.0e3, -2.0e3, 5.0e2], [0.0, 0.0, 0.0]])
    exact = np.sqrt(1.0e6 + 2.0e6 + 4.0e6 + 3 * 2.5e5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _max_von_mises(stress) == pytest.approx(exact, rel=1e-15)
        assert _max_von_mises(stress * 1e200) == pytest.approx(exact * 1e200, rel=1e-15)
        assert _max_von_mises(np.zeros((0, 3))) == 0.0
