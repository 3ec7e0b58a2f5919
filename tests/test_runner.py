"""End-to-end runs: the coarse Ha & Bobaru benchmark reproduces the reference crack pattern
(the independent pure-PD run at delta = 3 mm, m = 3) and writes every output."""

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


# The independent reference PD run of this setup (constant micromodulus, linear partial
# volumes, cell-centred nodes, b = sigma / dx on the no-fail edge rows, velocity Verlet; delta =
# 3 mm, m = 3, dt = 50 ns), notch tip at x = 50 mm: branching 20-21 mm past the tip at 26-28 us,
# the upper branch tip at (93.5, 34.5) mm at 46 us, mean tip speed 1393 m/s from initiation +
# 2 us to branching. Crack positions are node positions, so one spacing is the resolution of a
# comparison, and tips are sampled every 0.5 us.
SPACING = 1e-3


def test_coarse_benchmark_branches_like_the_reference(coarse_run):
    _, s = coarse_run
    print(
        f"initiation {s['initiation_time_s'] * 1e6:.1f} us, branching ({s['branching_x_m'] * 1e3:.1f}, "
        f"{s['branching_y_m'] * 1e3:.1f}) mm at {s['branching_time_s'] * 1e6:.1f} us, tips {s['tips_final']}"
    )
    # Initiation: the first tip sample (every 0.5 us) with a crack node past one spacing beyond
    # the notch, at 10 us (the stress wave from the edges reaches the tip at 20 mm / c_d =
    # 3.5 us, and the tip field then builds up). The reference run gives 12 us by a criterion of
    # its own; here the tip stands two spacings past the notch at 11.5 us and three at 13 us.
    assert abs(s["initiation_time_s"] - 10e-6) <= 0.5e-6 + 1e-12
    assert 0.070 - SPACING - 1e-9 <= s["branching_x_m"] <= 0.071 + SPACING + 1e-9
    assert abs(s["branching_y_m"] - 0.020) <= SPACING / 2 + 1e-9
    assert 26e-6 - 1e-6 - 1e-12 <= s["branching_time_s"] <= 28e-6 + 1e-6 + 1e-12
    tips = sorted(s["tips_final"], key=lambda t: -t[1])
    assert len(tips) == 2
    for (x, y), ref in zip(tips, [(0.0935, 0.0345), (0.0935, 0.0055)]):
        assert math.dist((x, y), ref) <= SPACING + 1e-9, ((x, y), ref)
    # symmetric about the notch line within one spacing
    assert abs((tips[0][1] - 0.02) + (tips[1][1] - 0.02)) <= SPACING + 1e-12
    assert abs(tips[0][0] - tips[1][0]) <= SPACING + 1e-12


def test_the_3d_plate_branches_into_mirrored_arms_at_reduced_size(coarse_run, tmp_path):
    """The benchmark plate as a 3D body at the coarse run's dx = 1 mm and delta = 3 mm, 3 mm
    (three nodes) thick (12,000 nodes; the 64,000-node plate is the example and the bench).
    The load and the notch are symmetric about the notch line, so the crack must branch on it
    into two arms mirrored about it (within one spacing, the resolution of node positions), and
    the tip cannot outrun the Rayleigh wave: from initiation to branching its mean speed stays
    below c_R = 0.9194 c_s = 3135 m/s (nu = 1/4, c_s = sqrt(E / (2 (1 + nu) rho))). Measured:
    74.5 mm at 25.5 us, tips (99.5, 28.5) and (99.5, 11.5) mm, against 69.5 mm at 27.0 us in 2D
    at the same dx and delta (the third dimension's shift depends on the layers and m; at 64,000
    nodes it is +3.0 mm, -1.8 us: docs/benchmarks.md)."""
    case = load_case(
        EXAMPLES / "ha_bobaru_2010_3d_coarse.toml",
        **{
            "geometry.z": [0.0, 0.003],
            "discretization.spacing": 1e-3,
            "discretization.horizon": 3e-3,
            "time.dt": 50e-9,
            "output.vtu": False,
            "output.damage_png": False,
        },
    )
    s3, s2 = peripoint.run(case, tmp_path / "3d", progress=False), coarse_run[1]
    print(
        f"3D: branching {s3['branching_x_m']} m at {s3['branching_time_s']} s, tips {s3['tips_final']}; "
        f"2D: {s2['branching_x_m']} m at {s2['branching_time_s']} s"
    )
    assert abs(s3["branching_y_m"] - 0.020) <= SPACING / 2 + 1e-9
    tips = sorted(s3["tips_final"], key=lambda t: -t[1])
    assert len(tips) == 2
    assert abs((tips[0][1] - 0.02) + (tips[1][1] - 0.02)) <= SPACING + 1e-12
    assert abs(tips[0][0] - tips[1][0]) <= SPACING + 1e-12
    c_rayleigh = 0.9194 * math.sqrt(65e9 / (2 * 1.25 * 2235.0))
    speed = (s3["branching_x_m"] - 0.05) / (s3["branching_time_s"] - s3["initiation_time_s"])
    assert 0 < speed < c_rayleigh, speed


def _tips_from_frames(out, name, notch_tip_x=0.05):
    """(time, x) of the crack tip in every VTU frame, found here from the damage field alone:
    the farthest node along x with damage above the threshold that lies more than one spacing
    past the notch tip (NaN before the crack starts)."""
    times, xs = [], []
    for d in ET.parse(out / f"{name}.pvd").getroot().findall(".//DataSet"):
        m = meshio.read(out / d.get("file"))
        p, damage = m.points[:, :2], np.asarray(m.point_data["damage"]).ravel()
        crack = (damage > 0.35) & (p[:, 0] > notch_tip_x + SPACING)
        times.append(float(d.get("timestep")))
        xs.append(p[crack, 0].max() if crack.any() else np.nan)
    return np.array(times), np.array(xs)


def test_tip_speed_stays_below_the_rayleigh_speed(coarse_run):
    """The tip positions of crack_tip.csv against tips found in the test from the damage of
    each VTU frame (1 us apart), and the mean speed before branching from the latter: a least-
    squares line through x(t) from initiation + 2 us to branching. Reference: 1393 m/s (the
    reference run), well under 0.6 c_R. That figure is a difference of two tip positions
    quantised to a spacing (+-1 mm at each end over 14 us: +-140 m/s); the line through 15
    frames here carries +-20 m/s."""
    out, s = coarse_run
    times, xs = _tips_from_frames(out, s["case"])
    rows = _rows(out / "crack_tip.csv")
    csv_tip = {round(float(r["time_s"]) * 1e7): float(r["x_m"]) for r in rows if r["tip"] == "0"}
    before = (times < s["branching_time_s"]) & np.isfinite(xs)
    assert before.sum() > 10
    for t, x in zip(times[before], xs[before]):
        assert abs(csv_tip[round(t * 1e7)] - x) <= SPACING + 1e-9, (t, x)
    assert not np.isfinite(xs[times < s["initiation_time_s"] - 1e-12]).any()
    fit = before & (times >= s["initiation_time_s"] + 2e-6 - 1e-12)
    speed = np.polyfit(times[fit], xs[fit], 1)[0]
    print(f"mean tip speed before branching {speed:.0f} m/s (reference run 1393 m/s)")
    assert abs(speed - 1393) < 150 and speed < 0.6 * 3036, speed


def test_energy_balance_closes_with_the_fracture_energy(coarse_run):
    """kinetic + elastic + dissipated = work of the loads, to the Verlet error: below 0.4 % of
    the work at every sample (measured 0.35 %; the energy of a bond is booked as dissipated at
    the step it breaks, so breaking adds no error of its own). The energy dissipated by broken
    bonds is at least G0 times the crack area: every bond across the crack path breaks, and
    those of a unit area hold G0 at the critical stretch (s0 is defined so). It is 1.38 times
    that here (bonds beside the path break too, in a band about one bond row wide, and the
    straight segments from the branching point to the tips measure the path short). A critical
    stretch 10 % off changes the energy each broken bond holds by 20 %, out of [1.0, 1.6]."""
    out, s = coarse_run
    rows = _rows(out / "energy.csv")
    work = max(float(r["external_work_J"]) for r in rows)
    worst = max(abs(float(r["balance_error_J"])) for r in rows) / work
    print(f"energy balance error: {worst:.2%} of the work")
    assert worst < 0.004
    (bx, by), tips = (s["branching_x_m"], s["branching_y_m"]), s["tips_final"]
    length = (bx - 0.05) + sum(math.dist((bx, by), t) for t in tips)
    fracture = 204.0 * 1e-3 * length  # G0 * thickness * crack length
    ratio = float(rows[-1]["dissipated_J"]) / fracture
    print(f"dissipated {float(rows[-1]['dissipated_J']):.4f} J = {ratio:.2f} x G0 x crack area")
    assert 1.0 < ratio < 1.6, ratio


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
def test_same_damage_on_one_to_four_threads_and_from_run_to_run(grid):
    """Determinism: the damage and displacement fields are bit-identical on 1, 2, 3 and 4
    threads and between two runs on 2 threads (the kernel sums each node's bonds in a fixed
    order, whichever thread runs the slice). 3 and 4 threads may oversubscribe the cores, which
    changes the interleaving but must not change a bit."""
    runs = []
    for threads in (1, 2, 2, 3, 4):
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


def test_an_adaptive_run_is_the_same_on_one_to_four_threads():
    """Model II (adaptive switching, the traction solve of the massless FPM edge nodes, bonds
    breaking): node kinds, switch counts, damage, displacement and velocity bit for bit on 1,
    3 and 4 threads (1 against 2 is in test_switching)."""
    runs = []
    for threads in (1, 3, 4):
        settings = {"run.threads": threads, "time.end": 30e-6, "output.vtu": False}
        engine, _grid, d = peripoint.build_engine(
            load_case(EXAMPLES / "ha_bobaru_2010_model2.toml", **settings)
        )
        engine.run(d["steps"])
        assert engine.threads == threads
        runs.append(
            (
                engine.switch_counts(),
                engine.node_kind(),
                engine.damage(),
                engine.displacement(),
                engine.velocity(),
            )
        )
    for other in runs[1:]:
        assert other[0] == runs[0][0]
        for a, b in zip(runs[0][1:], other[1:]):
            assert np.array_equal(a, b)
    assert runs[0][0][0] > 100 and runs[0][2].max() > 0.3


def test_a_run_in_pieces_gives_the_bits_of_one_run():
    """After the first step of a call, the force items also drift their nodes for the next step
    into a second buffer (crate::runtime::executor); the first step of every call drifts in a phase of its own.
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
    """The 64,000-node Ha & Bobaru run (hence slow) against the independent reference run at the
    same resolution (delta = 1 mm, m = 4, dt = 25 ns): branching 18 mm past the notch tip (quoted
    to 1 mm) at 22-24 us, the upper branch tip at (93.9, 35.6) mm at 46 us. Tolerances: one
    spacing (0.25 mm) beyond the precision of the reference figures, 1 us beyond its range."""
    s = peripoint.run(load_case(EXAMPLES / "ha_bobaru_2010.toml"), tmp_path, progress=False)
    dx = 0.25e-3
    print(
        f"initiation {s['initiation_time_s'] * 1e6:.1f} us, branching {s['branching_x_m'] * 1e3:.2f} mm at "
        f"{s['branching_time_s'] * 1e6:.1f} us, tips {s['tips_final']}"
    )
    assert abs(s["initiation_time_s"] - 8e-6) <= 0.5e-6 + 1e-12  # the README's figure, sampled every 0.5 us
    assert abs(s["branching_x_m"] - 0.068) <= 0.5e-3 + dx + 1e-9
    assert 22e-6 - 1e-6 - 1e-12 <= s["branching_time_s"] <= 24e-6 + 1e-6 + 1e-12
    tips = sorted(s["tips_final"], key=lambda t: -t[1])
    assert len(tips) == 2
    for tip, ref in zip(tips, [(0.0939, 0.0356), (0.0939, 0.0044)]):
        assert math.dist(tip, ref) <= dx + 0.05e-3 + 1e-9, (tip, ref)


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
