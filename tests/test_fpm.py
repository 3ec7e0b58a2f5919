"""The Finite Point Method body: exactness, static convergence, explicit dynamics, a cracked
plate, and its bad inputs (Oñate, Perazzo & Miquel 2001)."""

import itertools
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
from peripoint.case import load_case, validate
from peripoint.model import FpmInput
from peripoint.runner import solve_static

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
        fpm=FpmInput(
            youngs_modulus=E,
            poisson_ratio=NU,
            plane="stress",
            cloud_size=cloud,
            q=1.1,
            beta=0.25,
            spacing=h,
            cuts=[],
            faces=faces,
            boundary=boundary,
        ),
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


# The verification table printed by `python benches/bench_fpm_convergence.py` (and quoted in the
# README): L2 displacement error of the Timoshenko cantilever at 8, 16 and 32 cells through the
# depth, and the K_I error from the crack-opening profile at 2.5, 4.5 and 8.5 spacings per
# crack half-length.
CANTILEVER_TABLE = {8: 5.5e-2, 16: 1.3e-2, 32: 3.2e-3}
CENTRE_CRACK_TABLE = {2: 0.218, 4: 0.142, 8: 0.093}


def test_cantilever_converges_at_second_order():
    """Timoshenko cantilever: the L2 displacement error of the quadratic-basis collocation
    falls as h^2 (observed 2.03-2.05). An order of at least 1.8 between each pair of
    refinements rules out a first-order scheme, which would halve the error per refinement
    instead of quartering it; each error within 20 % of the table catches a change of the
    scheme's constant (a wrong boundary row or weight) that keeps the order."""
    errors = {k: verification.timoshenko_cantilever(k)["error_l2"] for k in CANTILEVER_TABLE}
    sizes = sorted(errors)
    orders = [math.log2(errors[a] / errors[b]) for a, b in itertools.pairwise(sizes)]
    print(f"cantilever L2 errors {errors}, observed orders {orders}")
    assert min(orders) >= 1.8, (errors, orders)
    for k, ref in CANTILEVER_TABLE.items():
        assert abs(errors[k] / ref - 1) < 0.2, (k, errors[k], ref)


def test_centre_crack_stress_intensity_from_the_opening():
    """K_I of a centre crack from the crack-opening profile: the FPM tip region is too
    compliant (the visibility rule cuts the clouds there), so K is overestimated and the error
    falls as the tip region shrinks with the spacing. Asserted: the error is positive at every
    size, falls with each refinement, and stays within 20 % of the table; the crack faces are
    traction free to round-off (they are collocation rows: a residual above 1e-10 of the applied
    stress means a face row is not imposed)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = {c: verification.centre_crack_plate(c) for c in CENTRE_CRACK_TABLE}
    errors = [results[c]["K_error"] for c in sorted(results)]
    print(f"K_I errors {errors}")
    assert all(e > 0 for e in errors), errors
    assert all(b < a for a, b in itertools.pairwise(errors)), errors
    for c, ref in CENTRE_CRACK_TABLE.items():
        assert abs(results[c]["K_error"] / ref - 1) < 0.2, (c, results[c]["K_error"], ref)
        assert results[c]["face_traction_residual"] < 1e-10, results[c]


def _explicit_operator(engine, n):
    """Dense M^-1 K of an FPM body over the dofs with mass: the columns of the force operator
    (internal_force of unit displacements), with the massless boundary dofs eliminated through
    their traction rows (static_system), u_B = -A_BB^-1 A_BI u_I, as the time loop does."""
    import scipy.sparse

    dofs = 2 * n
    k = np.zeros((dofs, dofs))
    for j in range(dofs):
        u = np.zeros((n, 2))
        u[j // 2, j % 2] = 1.0
        k[:, j] = engine.internal_force(u).ravel()
    ptr, idx, val, _ = engine.static_system()
    a = scipy.sparse.csr_matrix((val, idx.astype(np.int64), ptr.astype(np.int64)), shape=(dofs, dofs))
    a = a.toarray()
    massless = np.flatnonzero(~k.any(axis=1))  # rows without an equation of motion
    free = np.setdiff1d(np.arange(dofs), massless)
    follow = -np.linalg.solve(a[np.ix_(massless, massless)], a[np.ix_(massless, free)])
    return (k[np.ix_(free, free)] + k[np.ix_(free, massless)] @ follow) / 2235.0, len(massless)


@pytest.mark.parametrize("nodes", [[21, 9], [31, 13]])
def test_stable_step_is_that_of_the_dense_eigenvalues(nodes):
    """The engine's stable step 2 / sqrt(|lambda|_max) comes from restarted Arnoldi (crate
    krylov); here the eigenvalues of the same explicit operator come from a dense solve
    (LAPACK). On bodies this small the Krylov space holds the top of the spectrum and the
    estimate converges: the steps agree to 1e-8 (400 power iterations, the method before,
    missed by up to 1e-6). The spectrum has no growing mode (no eigenvalue with a positive real
    part beyond round-off) and is real to 1e-3 of its radius, so Verlet's bound for real
    eigenvalues applies."""
    case = load_case(EXAMPLES / "fpm_plate_dynamic.toml", **{"discretization.nodes": nodes})
    engine, grid, d = peripoint.build_engine(case)
    op, massless = _explicit_operator(engine, len(grid.positions))
    assert massless == 2 * (2 * nodes[0] + 2 * nodes[1] - 4)  # every edge node is massless
    lam = np.linalg.eigvals(op)
    radius = np.abs(lam).max()
    dense = 2.0 / math.sqrt(radius)
    print(f"{nodes}: dt_stable {d['dt_stable_fpm_s'] * 1e9:.3f} ns, dense eigen-solve {dense * 1e9:.3f} ns")
    assert lam.real.max() < 1e-12 * radius
    assert np.abs(lam.imag).max() < 1e-3 * radius
    assert abs(d["dt_stable_fpm_s"] / dense - 1) < 1e-8


@pytest.mark.parametrize("dim", [2, 3])
def test_an_asked_step_is_proven_stable_by_the_bound_where_its_solves_are_cheap(dim):
    """With time.dt the FPM step comes from the rigorous row-sum bound when the traction
    system's band is narrow (2D: a lower bound of the Arnoldi step), and from Arnoldi when it
    is wide (3D, whose boundary nodes cover whole faces): summary.json says which. The same
    band decides how the traction conditions are solved: a banded LU in 2D, GMRES in 3D."""
    box = {"x": [0.0, 0.01], "y": [0.0, 0.005]} | ({"z": [0.0, 0.002]} if dim == 3 else {})
    common = {
        "model": {"kind": "fpm"},
        "geometry": box,
        "discretization": {"spacing": 0.5e-3},
        "material": {"E": 65e9, "density": 2235.0},
        "traction": [{"edge": "top", "value": [0.0, 12e6, 0.0][:dim]}],
    }
    asked = validate({**common, "time": {"dt": 1e-9, "steps": 1}})
    free = validate({**common, "time": {"steps": 1}})
    _, _, bound = peripoint.build_engine(asked)
    _, _, estimate = peripoint.build_engine(free)
    assert estimate["dt_stable_fpm_from"] == "estimate"
    assert estimate["fpm_traction_solver"] == ("banded" if dim == 2 else "iterative")
    if dim == 2:
        assert bound["dt_stable_fpm_from"] == "bound"
        assert 0.3 < bound["dt_stable_fpm_s"] / estimate["dt_stable_fpm_s"] < 1.0
    else:
        assert bound["dt_stable_fpm_from"] == "estimate"
        assert bound["dt_stable_fpm_s"] == estimate["dt_stable_fpm_s"]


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
    # The energy error of the (non-symmetric) collocation scheme does not grow: it is 2.4 % of
    # the work within the first 2,000 steps and stays there.
    assert np.abs(balance[-fifth:]).max() <= np.abs(balance[fifth : 2 * fifth]).max() + 1e-3
    assert np.abs(balance).max() < 0.03


def _energy_imbalance(dim: int, spacing: float) -> float:
    """max |K + U - W| over 8 us of an 8 x 6 mm FPM box (2 mm thick in 3D) pulled by 10 MPa on
    its top and bottom faces, ramped over 2 us, relative to the final work."""
    geometry = {"x": [0.0, 0.008], "y": [0.0, 0.006], **({"z": [0.0, 0.002]} if dim == 3 else {})}
    dt = 2e-8 * spacing / 0.5e-3
    case = validate(
        {
            "model": {"kind": "fpm"},
            "geometry": geometry,
            "discretization": {"spacing": spacing},
            "material": {"E": 65e9, "density": 2235.0, "G0": 204.0, **({"nu": 1 / 3} if dim == 2 else {})},
            "traction": [
                {"edge": edge, "value": [0.0, sign * 10e6, 0.0][:dim], "amplitude": "ramp", "rise_time": 2e-6}
                for edge, sign in (("top", 1), ("bottom", -1))
            ],
            "time": {"dt": dt, "steps": 1},
            "output": {"energy_every": 1},
        }
    )
    engine, _, _ = peripoint.build_engine(case)
    engine.run(round(8e-6 / dt))
    h = engine.take_energy_history()
    return float(np.abs(h[:, 2] + h[:, 3] - h[:, 4]).max() / h[-1, 4])


@pytest.mark.parametrize("dim, spacings", [(2, (0.5e-3, 0.25e-3, 0.125e-3)), (3, (0.5e-3, 0.25e-3))])
def test_the_energy_balance_with_massless_faces_converges_with_the_spacing(dim, spacings):
    """The collocation scheme is not the gradient of a discrete energy, so K + U - W closes only
    to the discretisation error; with the massless traction faces it must still converge.
    Measured: 2D 2.0 %, 1.24 %, 0.68 %; 3D 3.9 %, 2.2 % (order 0.7 to 0.9). A work of the faces
    off by a factor (another face area than 2 V / h_f, say) leaves an imbalance of the size of
    that factor at every spacing: the balance must fall by at least 1.4 (order 0.5) per halving
    of the spacing, and below 1 % (2D) or 2.5 % (3D) at the finest. A step load is
    not used: its jump of the massless layer at t = 0 is a high-frequency event the scheme does
    not resolve (2D: 7.7 %, 0.6 %, 1.1 % at the end, not converging monotonically)."""
    errors = [_energy_imbalance(dim, h) for h in spacings]
    print(f"{dim}D energy imbalance over the work: " + ", ".join(f"{e:.2%}" for e in errors))
    assert all(coarse >= 1.4 * fine for coarse, fine in itertools.pairwise(errors)), errors
    assert errors[-1] < (0.01 if dim == 2 else 0.025), errors


def test_wave_runs_at_the_plane_stress_speed_and_damping_gives_the_static_stress(plate):
    """The step front from the bottom edge passes four stations on the centre line, 4 mm apart:
    the slope of their half-amplitude (6 MPa) crossing times is the front speed, whatever the
    boundary delays it by at the start. Plane stress with nu = 1/3 gives
    c_d = sqrt(E / (rho (1 - nu^2))) = 5720 m/s; measured -1.5 %: the dispersive lattice
    spreads the front as it runs, so its half-amplitude point falls a little further behind at
    each station. The 2.5 % window excludes plane strain (+15 %) and nu = 1/4 in plane stress
    (-2.6 %, -4 % in all with the lattice's own lag). Damped, the plate settles at the static
    solution, a uniform sigma_yy = 12 MPa that the quadratic basis represents exactly: the
    transient decays by about 300 per 50 us, to 4e-9 at 200 us."""
    engine, grid, _ = peripoint.build_engine(plate)
    p = grid.positions
    stations = [int(np.argmin(np.linalg.norm(p - [0.05, y], axis=1))) for y in (0.004, 0.008, 0.012, 0.016)]
    times, syy = [0.0], [np.zeros(len(stations))]
    while engine.time < 4.2e-6:  # the front from the top edge reaches y = 16 mm at 4.2 us
        engine.run(1)
        times.append(engine.time)
        syy.append(engine.stresses()[stations, 1])
    times, syy = np.array(times), np.array(syy)
    crossings = []
    for k in range(len(stations)):
        j = int(np.argmax(syy[:, k] > 6e6))
        f = (6e6 - syy[j - 1, k]) / (syy[j, k] - syy[j - 1, k])
        crossings.append(times[j - 1] + f * (times[j] - times[j - 1]))
    speed = np.polyfit(crossings, p[stations, 1], 1)[0]
    cd = math.sqrt(65e9 / (2235 * (1 - 1 / 9)))
    print(f"front speed {speed:.0f} m/s, plane-stress c_d {cd:.0f} m/s ({speed / cd - 1:+.2%})")
    assert abs(speed / cd - 1) < 0.025, (speed, cd)
    case = load_case(EXAMPLES / "fpm_plate_dynamic.toml", **{"time.damping": 2e5, "time.end": 200e-6})
    engine, _, d = peripoint.build_engine(case)
    engine.run(d["steps"])
    s = engine.stresses()
    print(f"damped: max |sigma_yy / 12 MPa - 1| = {np.abs(s[:, 1] / 12e6 - 1).max():.1e}")
    assert np.abs(s[:, 1] / 12e6 - 1).max() < 1e-6
    assert np.abs(s[:, [0, 2]]).max() < 1e-6 * 12e6


def test_fic_boundary_rows_grow_without_damping(plate):
    """Why collocation is the default: the FIC boundary equation of motion (Oñate, Perazzo & Miquel 2001) has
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
        # Fourier analysis of the interior operator of 13-node clouds (q = 1.1, beta = 0.25) on a
        # 1 mm grid gives a stable step of 163 ns, quoted to 3 digits (+-0.3 %); the boundary
        # rows of the plate do not lower it.
        assert abs(s["dt_stable_fpm_s"] / 163e-9 - 1) < 4e-3
        # One traction solve a step, by the banded LU (no iterations).
        assert s["fpm_traction_solver"] == "banded"
        assert s["fpm_traction_solves"] == {"solves": s["steps_done"], "iterations": 0, "max_iterations": 0}
    else:  # Clapeyron: strain energy = half the work of the full loads, to the discretisation error
        assert abs(s["elastic_energy_J"] / s["load_work_half_J"] - 1) < 0.05
        assert (tmp_path / "energy.csv").exists()


def test_a_3d_bar_in_tension_is_solved_exactly(tmp_path):
    """The 3D patch test: a box 10 x 4 x 4 mm pulled by sigma on its right face, held by
    symmetry planes (u_x = 0 on the left, u_y = 0 at the bottom, u_z = 0 at the back) and free
    elsewhere. The exact solution is affine, u = sigma/E (x, -nu y, -nu z), which the quadratic
    FPM rows reproduce exactly: the static solution must equal it to round-off (1e-9 of its
    size, far below the O(h^2) error of any wrong row)."""
    E, nu, sigma = 200e9, 0.3, 50e6
    case = validate(
        {
            "case": {"name": "bar3d"},
            "model": {"kind": "fpm"},
            "geometry": {"x": [0.0, 0.01], "y": [0.0, 0.004], "z": [0.0, 0.004]},
            "discretization": {"nodes": [11, 5, 5], "centring": "vertex"},
            "material": {"E": E, "nu": nu, "density": 7800.0},
            "constraint": [
                {"edge": "left", "component": "x", "displacement": 0.0},
                {"edge": "bottom", "component": "y", "displacement": 0.0},
                {"edge": "back", "component": "z", "displacement": 0.0},
            ],
            "traction": [{"edge": "right", "value": [sigma, 0.0, 0.0]}],
            "run": {"kind": "static"},
            "output": {"damage_png": False},
        }
    )
    summary = peripoint.run(case, tmp_path / "bar")
    engine, grid, _ = peripoint.build_engine(case)
    u, _ = solve_static(engine, 3)
    exact = sigma / E * grid.positions * np.array([1.0, -nu, -nu])
    assert np.abs(u - exact).max() < 1e-9 * np.abs(exact).max()
    assert summary["max_displacement_m"] == pytest.approx(np.abs(exact).max(), rel=1e-9)
    # Uniaxial stress everywhere: s_xx = sigma, the other five components zero.
    engine.set_displacement(u)
    s = engine.stresses()
    assert np.abs(s[:, 0] / sigma - 1).max() < 1e-8 and np.abs(s[:, 1:]).max() < 1e-8 * sigma


def test_an_l_shaped_plate_in_tension_is_solved_exactly(tmp_path):
    """The patch test on a shape: an L-shaped plate (a polygon along the grid's axes) pulled by
    sigma on both faces that look along +x, the lower arm's (edge = 'right') and the upper
    arm's, inside the bounding box (a rectangle region: the traction acts on the boundary nodes
    in it), held by symmetry planes. The exact solution is the affine u = sigma/E (x, -nu y),
    which the quadratic rows reproduce: the static solution equals it to 1e-9 of its size. A
    face missing at the L's convex corners, a normal or an edge name wrong, or a traction on the
    wrong nodes leaves O(1) of it."""
    E, nu, sigma = 70e9, 0.3, 20e6
    case = validate(
        {
            "model": {"kind": "fpm"},
            "run": {"kind": "static"},
            "geometry": {"polygon": [[0, 0], [0.02, 0], [0.02, 0.01], [0.01, 0.01], [0.01, 0.02], [0, 0.02]]},
            "discretization": {"spacing": 1e-3, "centring": "vertex"},
            "material": {"E": E, "nu": nu, "density": 2700.0},
            "traction": [
                {"edge": "right", "value": [sigma, 0.0]},
                {"x": [0.01, 0.01], "y": [0.0105, 0.02], "value": [sigma, 0.0]},
            ],
            "constraint": [
                {"edge": "left", "component": "x", "displacement": 0.0},
                {"edge": "bottom", "component": "y", "displacement": 0.0},
            ],
            "output": {"vtu": False},
        }
    )
    summary = peripoint.run(case, tmp_path / "l")
    engine, grid, _ = peripoint.build_engine(case)
    u, _ = solve_static(engine, 2)
    exact = sigma / E * grid.positions * np.array([1.0, -nu])
    print(f"max |u - exact| / max |exact| = {np.abs(u - exact).max() / np.abs(exact).max():.1e}")
    assert np.abs(u - exact).max() < 1e-9 * np.abs(exact).max()
    assert summary["max_displacement_m"] == pytest.approx(np.abs(exact).max(), rel=1e-9)


def test_boundary_nodes_held_in_one_component_keep_their_traction_condition_in_the_other():
    """A strip held at u_y = 0 on every node (uniaxial strain) and at u_x = 0 on its left edge,
    pulled by t = 1 MPa on its right edge, damped to rest: every boundary node is held in a
    component, so each is massless in its free one, which follows its traction condition (the
    load enters through them). The static state is sigma_xx = t and, with eps_yy = 0 in plane
    stress, sigma_yy = nu t, uniform: both to 1e-6. Boundary nodes that integrated their free
    component from a dynamic row instead never took the load in and diverged."""
    raw = {
        "model": {"kind": "fpm"},
        "geometry": {"x": [0.0, 0.04], "y": [0.0, 0.01], "thickness": 1e-3},
        "discretization": {"spacing": 1e-3},
        "material": {"E": 72e9, "density": 2440.0, "nu": 0.25},
        "constraint": [
            {"x": [0.0, 0.04], "component": "y", "displacement": 0.0},
            {"edge": "left", "component": "x", "displacement": 0.0},
        ],
        "traction": [{"edge": "right", "value": [1e6, 0.0]}],
        "time": {"end": 300e-6, "damping": 1e5},
    }
    engine, _, derived = peripoint.build_engine(validate(raw))
    engine.run(derived["steps"])
    s = engine.stresses()
    print(
        f"max |sigma_xx / t - 1| {np.abs(s[:, 0] / 1e6 - 1).max():.1e}, |sigma_yy / (nu t) - 1| {np.abs(s[:, 1] / 0.25e6 - 1).max():.1e}"
    )
    assert np.abs(s[:, 0] / 1e6 - 1).max() < 1e-6
    assert np.abs(s[:, 1] / 0.25e6 - 1).max() < 1e-6
