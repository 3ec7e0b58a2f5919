"""The Finite Point Method body: exactness, static convergence, explicit dynamics, a cracked
plate, and its bad inputs (SPEC 2)."""

import json
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

import peripoint
from conftest import EXAMPLES
from peripoint import _core, verification
from peripoint.case import load_case

E, NU = 65e9, 0.25


def _plate_faces(ij, nx, ny, h):
    faces = []
    for k, (i, j) in enumerate(ij):
        for normal, on in (
            ((-1, 0), i == 0),
            ((1, 0), i == nx - 1),
            ((0, -1), j == 0),
            ((0, 1), j == ny - 1),
        ):
            if on:
                faces.append((k, *normal, h, 0.0, 0.0, 0.0))
    return np.array(faces, dtype=float)


@pytest.mark.parametrize("perturbation", [0.0, 0.3])
@pytest.mark.parametrize("cloud", [9, 13])
@pytest.mark.parametrize("boundary", ["collocation", "fic"])
def test_quadratic_fields_give_exact_forces_everywhere(perturbation, cloud, boundary):
    """Navier rows, and at boundary nodes the rows of the boundary equation, are exact for every
    quadratic field: interior nodes perturbed by up to 0.3 dx, boundary nodes along their edge."""
    nx, ny, h = 21, 11, 1e-3
    rng = np.random.default_rng(7)
    ij = np.array([(i, j) for j in range(ny) for i in range(nx)])
    pos = ij * h + 0.0
    interior = (ij[:, 0] > 0) & (ij[:, 0] < nx - 1) & (ij[:, 1] > 0) & (ij[:, 1] < ny - 1)
    pos[interior] += perturbation * h * rng.uniform(-1, 1, (interior.sum(), 2))
    along_x = ~interior & (ij[:, 0] > 0) & (ij[:, 0] < nx - 1)  # bottom/top edges: slide in x
    along_y = ~interior & (ij[:, 1] > 0) & (ij[:, 1] < ny - 1)  # left/right edges: slide in y
    pos[along_x, 0] += perturbation * h * rng.uniform(-1, 1, along_x.sum())
    pos[along_y, 1] += perturbation * h * rng.uniform(-1, 1, along_y.sum())
    faces = _plate_faces(ij, nx, ny, h)
    sim = _core.Simulation2D(
        pos,
        np.full(len(pos), h * h),
        1.0,
        [],
        [],
        fpm=(E, NU, "stress", cloud, 1.1, 0.25, h, [], faces, boundary),
    )
    c11 = E / (1 - NU**2)
    c12, c66 = NU * c11, E / (2 * (1 + NU))
    for _ in range(3):
        a = rng.normal(size=(2, 6)) * 1e-6  # u_c = a0 + a1 x + a2 y + a3 x^2 + a4 xy + a5 y^2, x in mm
        x, y = pos[:, 0] / h, pos[:, 1] / h
        u = np.column_stack(
            [
                a[c, 0] + a[c, 1] * x + a[c, 2] * y + a[c, 3] * x**2 + a[c, 4] * x * y + a[c, 5] * y**2
                for c in range(2)
            ]
        )
        uxx = [2 * a[c, 3] / h**2 for c in range(2)]
        uxy = [a[c, 4] / h**2 for c in range(2)]
        uyy = [2 * a[c, 5] / h**2 for c in range(2)]
        expected = np.tile(
            [
                c11 * uxx[0] + c66 * uyy[0] + (c12 + c66) * uxy[1],
                c11 * uyy[1] + c66 * uxx[1] + (c12 + c66) * uxy[0],
            ],
            (len(pos), 1),
        )
        gx = [(a[c, 1] + 2 * a[c, 3] * x + a[c, 4] * y) / h for c in range(2)]
        gy = [(a[c, 2] + a[c, 4] * x + 2 * a[c, 5] * y) / h for c in range(2)]
        sxx, syy, sxy = c11 * gx[0] + c12 * gy[1], c12 * gx[0] + c11 * gy[1], c66 * (gy[0] + gx[1])
        f = sim.internal_force(u)
        if boundary == "fic":
            for k, n0, n1, hf, *_ in faces:
                k = int(k)
                expected[k] -= 2 / hf * np.array([sxx[k] * n0 + sxy[k] * n1, sxy[k] * n0 + syy[k] * n1])
            check = np.ones(len(pos), bool)
        else:
            check = interior  # collocation: boundary nodes are massless (no force row) ...
            stress = sim_stress(sim, u)  # ... and their gradient rows are exact as well
            for got, exact in ((stress[:, 0], sxx), (stress[:, 1], syy), (stress[:, 2], sxy)):
                assert np.abs(got - exact).max() < 1e-9 * np.abs(exact).max()
        err = np.abs(f[check] - expected[check]).max() / np.abs(expected).max()
        print(f"{boundary}, cloud {cloud}, perturbation {perturbation}: max relative force error {err:.1e}")
        assert err < 1e-9, err


def sim_stress(sim, u):
    sim.set_displacement(u)
    return sim.stresses()


def test_cantilever_converges_at_second_order():
    """Timoshenko cantilever: the L2 displacement error falls at an observed order >= 1.2
    (about 2 is seen; the full table is printed by benches/bench_fpm_convergence.py)."""
    errors = [verification.timoshenko_cantilever(k)["error_l2"] for k in (4, 8, 16)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert errors[-1] < 0.02
    assert min(orders) >= 1.2, (errors, orders)


def test_centre_crack_stress_intensity_from_the_opening():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = verification.centre_crack_plate(12)
    assert r["face_traction_residual"] < 0.01
    assert abs(r["K_error"]) < 0.10, r


@pytest.fixture(scope="module")
def plate():
    return load_case(EXAMPLES / "fpm_plate_dynamic.toml")


def test_explicit_plate_is_stable_for_10000_steps(plate):
    engine, _, d = peripoint.build_engine(plate)
    assert d["dt_s"] == pytest.approx(0.8 * d["dt_stable_fpm_s"])
    engine.run(10_000)
    h = engine.take_energy_history()
    balance = (h[:, 2] + h[:, 3] - h[:, 4]) / h[:, 4].max()
    fifth = len(h) // 5
    print(
        f"energy balance error: max {np.abs(balance).max():.2%} of the work, last fifth "
        f"{np.abs(balance[-fifth:]).max():.2%}, second fifth {np.abs(balance[fifth : 2 * fifth]).max():.2%}"
    )
    # The energy error of the (non-symmetric) collocation scheme does not grow.
    assert np.abs(balance[-fifth:]).max() <= np.abs(balance[fifth : 2 * fifth]).max() + 1e-3
    assert np.abs(balance).max() < 0.05


def test_wave_arrives_at_the_plane_stress_speed_and_damping_gives_the_static_stress(plate):
    case = load_case(EXAMPLES / "fpm_plate_dynamic.toml", **{"time.damping": 2e5, "time.end": 200e-6})
    engine, grid, d = peripoint.build_engine(case)
    centre = np.argmin(np.linalg.norm(grid.positions - [0.05, 0.02], axis=1))
    times, syy = [], []
    while engine.time < 6e-6:
        engine.run(1)
        times.append(engine.time)
        syy.append(engine.stresses()[centre, 1])
    # The fronts from both edges meet at the centre: sigma_yy passes half of its 24 MPa peak.
    arrival = times[int(np.argmax(np.array(syy) > 12e6))]
    expected = 0.02 / math.sqrt(65e9 / (2235 * (1 - 1 / 9)))
    print(f"arrival {arrival * 1e6:.3f} us, plane-stress prediction {expected * 1e6:.3f} us")
    assert abs(arrival / expected - 1) < 0.05, (arrival, expected)
    engine.run(d["steps"] - len(times))
    print(f"damped sigma_yy at the centre: {engine.stresses()[centre, 1] / 1e6:.4f} MPa")
    assert abs(engine.stresses()[centre, 1] / 12e6 - 1) < 0.005


def test_fic_boundary_rows_grow_without_damping(plate):
    """Why collocation is the default: the FIC boundary equation of motion (SPEC 2.6) has
    complex eigenvalue pairs, and an undamped run of the same plate runs away."""
    case = load_case(EXAMPLES / "fpm_plate_dynamic.toml", **{"fpm.boundary": "fic"})
    engine, _, _ = peripoint.build_engine(case)
    with pytest.raises(peripoint.DivergenceError) as err:
        engine.run(10_000)
    print(err.value)


BAD = [
    ("cloud below 6", {"fpm.cloud_size": 5}, "fpm.cloud_size"),
    ("nu at 0.5", {"material.nu": 0.5}, "material.nu"),
    ("singular cloud (two rows: y^2 undetermined)", {"discretization.nodes": [101, 2]}, "ill-conditioned"),
    ("traction off the boundary", {"traction.0.edge": None}, "traction[0]"),
]


@pytest.mark.parametrize("what,overrides,key", BAD, ids=[b[0] for b in BAD])
def test_bad_fpm_input_is_a_clear_error(what, overrides, key, write_case, tmp_path):
    text = (EXAMPLES / "fpm_plate_dynamic.toml").read_text()
    if what == "traction off the boundary":
        text = text.replace('[[traction]]\nedge = "top"', "[[traction]]\nx = [0.04, 0.06]\ny = [0.01, 0.03]")
        overrides = {}
    with pytest.raises(peripoint.CaseError) as err:
        peripoint.run(load_case(write_case(text), **overrides), tmp_path)
    assert key in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "example,files",
    [
        ("fpm_cantilever_static.toml", ["stress.png", "summary.json", "fpm_cantilever_static.pvd"]),
        ("fpm_plate_dynamic.toml", ["stress.png", "summary.json", "energy.csv", "fpm_plate_dynamic.pvd"]),
    ],
)
def test_fpm_examples_run_from_the_cli(example, files, tmp_path):
    args = ["--set", "time.end=10e-6"] if "dynamic" in example else []
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "peripoint.cli",
            "run",
            str(EXAMPLES / example),
            "--out",
            str(tmp_path),
            *args,
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    for f in files:
        assert (tmp_path / f).exists(), f
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["model"] == "fpm" and s["nodes"] > 1000
    if "dynamic" in example:
        assert s["dt_stable_fpm_s"] > 1e-7
    else:  # Clapeyron: strain energy = half the work of the full loads, to the discretisation error
        assert abs(s["elastic_energy_J"] / s["load_work_half_J"] - 1) < 0.05
        assert (tmp_path / "energy.csv").exists()
