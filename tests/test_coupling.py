"""Coupled PD-FPM bodies with a fixed partition (Shojaei et al. 2016): ghost forces, the seed's static
test, a wave through the interface, and Model I of the benchmark against all-PD."""

import csv
import json
import math
import tomllib

import numpy as np
import pytest

import peripoint
from conftest import EXAMPLES
from peripoint.case import load_case, validate

PLATE = """
[model]
kind = "coupled"
[geometry]
x = [0.0, 0.06]
y = [0.0, 0.04]
[discretization]
nodes = [61, 41]
centring = "vertex"
horizon = 3.0e-3
[material]
E = 65.0e9
density = 2235.0
G0 = 204.0
[time]
steps = 1
"""


def coupled(zones: list[dict], extra: str = "") -> peripoint.Case:
    raw = tomllib.loads(PLATE + extra)
    raw["pd_zone"] = zones
    return validate(raw)


PARTITIONS = {
    "PD island": [{"x": [0.02, 0.04], "y": [0.012, 0.028]}],
    "PD strip touching the free edges": [{"x": [0.025, 0.035]}],
    "PD band around a segment": [{"segment": [0.01, 0.02, 0.05, 0.02], "distance": 0.006}],
}


@pytest.mark.parametrize("name", PARTITIONS)
def test_rigid_and_affine_fields_give_no_ghost_forces(name):
    engine, grid, d = peripoint.build_engine(coupled(PARTITIONS[name]))
    p = grid.positions
    kind = engine.node_kind()
    delta, h = d["horizon_m"], 1e-3
    lo, hi = p.min(axis=0), p.max(axis=0)
    edge_dist = np.minimum(p - lo, hi - p).min(axis=1)
    complete_pd = (kind == 0) & (edge_dist > delta + 0.5 * h)  # full horizon
    fpm_rows = (kind == 1) & (edge_dist > 0.5 * h)  # FPM nodes with an equation of motion
    assert complete_pd.sum() > 50 and fpm_rows.sum() > 200
    # Interface nodes exist on both sides (the test would be empty otherwise).
    near_fpm = np.array([(kind[np.linalg.norm(p - q, axis=1) < delta] == 1).any() for q in p])
    assert (complete_pd & near_fpm).sum() > 10
    eps = 1e-4
    scale = 65e9 * eps / h  # force density of a strain changing by eps over one spacing
    fields = {
        "translation": np.tile([3e-5, -2e-5], (len(p), 1)),
        "affine": p @ np.array([[eps, 0.4 * eps], [0.4 * eps, -0.3 * eps]]).T,
    }
    for fname, u in fields.items():
        f = np.linalg.norm(engine.internal_force(u), axis=1) / scale
        assert f[complete_pd].max() < 1e-10, (name, fname, "PD", f[complete_pd].max())
        assert f[fpm_rows].max() < 1e-10, (name, fname, "FPM", f[fpm_rows].max())
        # Reported separately: the PD surface effect at the outer free boundary.
        surface = (kind == 0) & ~complete_pd
        if surface.any():
            print(f"{name}, {fname}: PD nodes at the free edge, max |f|/scale = {f[surface].max():.2e}")
    # A quadratic field gives the FPM rows the exact Navier force.
    a = 1e-3
    u = np.column_stack([a * p[:, 0] ** 2, a * p[:, 0] * p[:, 1]])  # u_x = a x^2, u_y = a x y
    nu, E = 1 / 3, 65e9
    c11, c12, c66 = E / (1 - nu**2), nu * E / (1 - nu**2), E / (2 * (1 + nu))
    exact = np.array([c11 * 2 * a + (c12 + c66) * a, 0.0])  # f_x = c11 u_x,xx + (c12+c66) u_y,xy
    f = engine.internal_force(u)
    assert np.abs(f[fpm_rows] - exact).max() < 1e-9 * np.abs(exact).max()


def rigid_and_affine_fields(p, eps=1e-4):
    """A translation and an affine field (strain of order eps) on the positions p."""
    return {
        "translation": np.tile([3e-5, -2e-5], (len(p), 1)),
        "affine": p @ np.array([[eps, 0.4 * eps], [0.4 * eps, -0.3 * eps]]).T,
    }


def assert_no_ghost_forces(engine, p, h, complete_pd, fpm_rows, eps=1e-4):
    """Translation and affine fields give no force, to 1e-10 of the force density 65 GPa x eps / h
    of the strain, at the complete PD nodes and the FPM rows."""
    for fname, u in rigid_and_affine_fields(p, eps).items():
        f = np.linalg.norm(engine.internal_force(u), axis=1) / (65e9 * eps / h)
        assert f[complete_pd].max() < 1e-10, (fname, "PD", f[complete_pd].max())
        assert f[fpm_rows].max() < 1e-10, (fname, "FPM", f[fpm_rows].max())


def test_a_plate_with_a_hole_and_a_pd_zone_around_it_has_no_ghost_forces():
    """The ghost-force test on an irregular body: the plate with a hole off the grid lines
    (r = 5.3 mm on the 1 mm grid: cut cells of every kind), PD in a square around the hole,
    FPM outside it with its faces on the plate's edges. Translation and affine fields give no
    force, to 1e-10 of the force density of the strain, at every PD node whose family is whole:
    farther from the hole and the edges than the partial-volume rule's reach delta + h/2 plus
    h/sqrt(2), within which the boundary cuts a partner's cell and so its volume
    (`shapes.clip_grid`); and at every FPM row. The PD surface effect at the hole is of order 1
    on that scale (printed)."""
    import shapely

    raw = tomllib.loads(PLATE)
    raw["geometry"]["cut"] = [{"centre": [0.03, 0.02], "radius": 0.0053}]
    raw["pd_zone"] = [{"x": [0.019, 0.041], "y": [0.009, 0.031]}]
    case = validate(raw)
    engine, grid, d = peripoint.build_engine(case)
    p = grid.positions
    kind = engine.node_kind()
    delta, h = d["horizon_m"], 1e-3
    depth = shapely.distance(case.geometry.body.boundary, shapely.points(p))
    faces, _ = peripoint.model.boundary_faces(grid, [])
    complete_pd = (kind == 0) & (depth > delta + 0.5 * h + h / math.sqrt(2))
    fpm_rows = (kind == 1) & ~np.isin(np.arange(len(p)), faces[:, 0].astype(int))
    near_hole = (kind == 0) & (np.hypot(*(p - [0.03, 0.02]).T) < 0.0053 + 2 * delta) & complete_pd
    assert complete_pd.sum() > 100 and fpm_rows.sum() > 1000 and near_hole.sum() > 50
    assert_no_ghost_forces(engine, p, h, complete_pd, fpm_rows)
    for fname, u in rigid_and_affine_fields(p).items():
        f = np.linalg.norm(engine.internal_force(u), axis=1) / (65e9 * 1e-4 / h)
        print(
            f"{fname}: PD at the hole {f[(kind == 0) & (depth < h)].max():.2e} of the strain's force density"
        )


def test_a_coupled_plate_with_fpm_nodes_on_its_hole_has_no_ghost_forces():
    """The ghost-force test with the curved boundary on the FPM side: the plate with the hole
    off the grid lines (r = 5.3 mm on the 1 mm grid), its edge carrying FPM boundary nodes on
    the circle (`model._fit_fpm_boundaries`), PD in a strip along the left edge. Translation
    and affine fields give no force, to 1e-10 of the force density of the strain, at every PD
    node whose family is whole and at every FPM row (the rows next to the hole hold its
    boundary nodes in their clouds); the rows are exact for a quadratic field too."""
    raw = tomllib.loads(PLATE)
    raw["geometry"]["cut"] = [{"centre": [0.03, 0.02], "radius": 0.0053}]
    raw["pd_zone"] = [{"x": [0.0, 0.015]}]
    raw["run"] = {"kind": "static"}
    del raw["time"]
    case = validate(raw)
    engine, grid, d = peripoint.build_engine(case)
    p = grid.positions
    kind = engine.node_kind()
    delta, h = d["horizon_m"], 1e-3
    assert len(grid.fitted) == 32 and (kind[-32:] == 1).all()
    faces, _ = peripoint.model.boundary_faces(grid, [])
    lo, hi = p.min(axis=0), p.max(axis=0)
    edge_dist = np.minimum(p - lo, hi - p).min(axis=1)
    complete_pd = (kind == 0) & (edge_dist > delta + 0.5 * h)
    fpm_rows = (kind == 1) & ~np.isin(np.arange(len(p)), faces[:, 0].astype(int))
    near_hole = fpm_rows & (np.hypot(*(p - [0.03, 0.02]).T) < 0.0053 + 2 * h)
    near_pd = np.array([(kind[np.linalg.norm(p - q, axis=1) < delta] == 0).any() for q in p])
    assert complete_pd.sum() > 50 and near_hole.sum() > 40 and (fpm_rows & near_pd).sum() > 30
    assert_no_ghost_forces(engine, p, h, complete_pd, fpm_rows)
    a = 1e-3
    u = np.column_stack([a * p[:, 0] ** 2, a * p[:, 0] * p[:, 1]])
    nu, E = case.material.nu, 65e9
    c11, c12, c66 = E / (1 - nu**2), nu * E / (1 - nu**2), E / (2 * (1 + nu))
    exact = np.array([c11 * 2 * a + (c12 + c66) * a, 0.0])
    f = engine.internal_force(u)
    assert np.abs(f[fpm_rows] - exact).max() < 1e-9 * np.abs(exact).max()


def test_seed_static_ghost_force_test():
    """The seed's static test with an affine field: u = u0 + F x (stretch, shear and rotation
    parts) held on the three outer node rows of every edge of a plate with a PD strip, solved
    statically. The affine field is then the exact discrete solution: every free PD node has its
    whole horizon (the held rows are as deep as the horizon), the PD rows of a complete horizon
    vanish for any affine field, and the FPM rows are exact for linear fields. So the solution
    equals the affine field to round-off in the PD layers a, b and the FPM layers c, d on both
    sides of each interface. For scale: held on one row only, the PD nodes near the top and
    bottom edges miss part of their horizon, and that surface effect alone moves layer a off
    the affine field by 2e-3 of the largest displacement."""
    extra = '[run]\nkind = "static"\n' + "".join(
        f'[[constraint]]\nedge = "{e}"\nrows = 3\ncomponent = "both"\ndisplacement = 0.0\n'
        for e in ("top", "bottom", "left", "right")
    )
    case = coupled([{"x": [0.02, 0.04]}], extra)
    engine, grid, _ = peripoint.build_engine(case)
    from peripoint.runner import solve_static

    p = grid.positions
    eps = 1e-4
    affine = np.array([2e-6, -1e-6]) + p @ np.array([[eps, 0.7 * eps], [-0.2 * eps, -0.3 * eps]]).T

    class Held:
        """The engine's static system with the held values of the affine field."""

        @staticmethod
        def static_system():
            ptr, idx, val, rhs = engine.static_system()
            for dof in range(len(rhs)):
                row = slice(int(ptr[dof]), int(ptr[dof + 1]))
                if ptr[dof + 1] - ptr[dof] == 1 and idx[row][0] == dof and val[row][0] == 1.0:
                    rhs[dof] = affine.ravel()[dof]  # an identity row: a held dof
            return ptr, idx, val, rhs

    u, _ = solve_static(Held, 2)
    x, kind, h = p[:, 0], engine.node_kind(), 1e-3
    held = np.isin(np.arange(len(p)), np.concatenate([grid.edge_rows(e, 3) for e in ("top", "bottom")]))
    # Interfaces at x = 20 and 40 mm: PD rows at 20, 21 (a, b) and 40, 39; FPM rows 19, 18 (c, d) and 41, 42.
    layers = {"a": [0.020, 0.040], "b": [0.021, 0.039], "c": [0.019, 0.041], "d": [0.018, 0.042]}
    scale = eps * np.abs(p).max()
    for name, xs in layers.items():
        sel = np.isin(np.round(x / h), np.round(np.array(xs) / h)) & ~held
        assert sel.sum() == 2 * 35, name
        assert (kind[sel] == (0 if name in "ab" else 1)).all(), name
        err = np.abs(u[sel] - affine[sel]).max() / scale
        print(f"layer {name}: max |u - (u0 + F x)| = {err:.1e} of the largest displacement")
        assert err < 1e-10, (name, err)
    assert np.abs(u - affine).max() / scale < 1e-10


def test_longitudinal_wave_passes_the_interface_without_reflection():
    """A Gaussian pulse in u_x (u_y = 0 everywhere: uniaxial strain) runs from the PD half into
    the FPM half of a strip; the wave reflected at the interface stays below 2 % of the
    incident amplitude (measured 1.2 %). An impedance step reflects (Z2 - Z1) / (Z2 + Z1), about
    a quarter of the relative modulus step: the PD modulus of a 3-spacing horizon is 3.3 % above
    the continuum one the FPM side has (partial volumes, uniaxial strain), which accounts for
    0.8 %, and PD dispersion behind the pulse for the rest. An FPM modulus 5 % off (nu = 1/4
    instead of 1/3) would add 1.3 %, and a ghost force at the interface reflects on its own."""
    text = """
[model]
kind = "coupled"
[[pd_zone]]
x = [0.0, 0.15]
[geometry]
x = [0.0, 0.3]
y = [0.0, 0.03]
[discretization]
nodes = [301, 31]
centring = "vertex"
horizon = 3.0e-3
[material]
E = 65.0e9
density = 2235.0
G0 = 204.0
[time]
dt = 80.0e-9
steps = 1
[run]
breaking = false
[[constraint]]
x = [0.0, 0.3]
component = "y"
displacement = 0.0
"""
    engine, grid, _ = peripoint.build_engine(validate(tomllib.loads(text)))
    p = grid.positions
    amp, x0, w = 1e-6, 0.075, 0.01
    u0 = np.column_stack([amp * np.exp(-(((p[:, 0] - x0) / w) ** 2)), np.zeros(len(p))])
    engine.set_displacement(u0)
    cd = math.sqrt(65e9 / (2235 * (1 - 1 / 9)))
    t_end = (0.215 - x0) / cd  # the right-going pulse is well inside the FPM half
    engine.run(round(t_end / engine.dt))
    u = engine.displacement()[:, 0]
    mid = np.abs(p[:, 1] - 0.015) < 0.006
    incident = amp / 2
    transmitted = np.abs(u[mid & (p[:, 0] > 0.17)]).max()
    reflected = np.abs(u[mid & (p[:, 0] > 0.105) & (p[:, 0] < 0.148)]).max()
    print(
        f"transmitted {transmitted / incident:.3f}, reflected {reflected / incident:.4f} of the incident pulse"
    )
    assert transmitted > 0.85 * incident  # went through: 0.90 measured, the peak spreads by dispersion
    assert reflected < 0.02 * incident


@pytest.fixture(scope="module")
def model1_and_pd(tmp_path_factory):
    out = {}
    for name in ("pd4242", "model1"):
        d = tmp_path_factory.mktemp(name)
        out[name] = (d, peripoint.run(load_case(EXAMPLES / f"ha_bobaru_2010_{name}.toml"), d, progress=False))
    return out


def test_model1_reproduces_the_all_pd_crack(model1_and_pd):
    (_, pd), (out, m1) = model1_and_pd["pd4242"], model1_and_pd["model1"]
    assert (
        abs(m1["pd_fraction_initial"] - 0.59) < 0.01 and m1["pd_fraction_final"] == m1["pd_fraction_initial"]
    )
    # The crack of all-PD on the same grid (Shojaei et al.: the coupled models reproduce it):
    # the branching point and the final tips within one spacing, the branching time within 1 us.
    # Crack positions are node positions, so one spacing is the resolution of the comparison.
    spacing = 1e-3
    print(
        f"Model I: branching {m1['branching_x_m'] * 1e3:.1f} mm at {m1['branching_time_s'] * 1e6:.1f} us, "
        f"all-PD {pd['branching_x_m'] * 1e3:.1f} mm at {pd['branching_time_s'] * 1e6:.1f} us"
    )
    assert abs(m1["branching_x_m"] - pd["branching_x_m"]) <= spacing + 1e-9
    assert abs(m1["branching_time_s"] - pd["branching_time_s"]) <= 1e-6 + 1e-12
    assert len(m1["tips_final"]) == len(pd["tips_final"]) == 2
    for a, b in zip(sorted(m1["tips_final"]), sorted(pd["tips_final"])):
        assert math.dist(a, b) <= spacing + 1e-9
    with open(out / "pd_fraction.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 10 and all(
        abs(float(r["pd_fraction"]) - m1["pd_fraction_initial"]) < 1e-6 for r in rows
    )
    assert json.loads((out / "summary.json").read_text())["model"] == "coupled"


def test_a_crack_reaching_the_fpm_zone_stops_the_run(tmp_path):
    case = load_case(EXAMPLES / "ha_bobaru_2010_model1.toml", **{"pd_zone.0.x": [0.041, 0.06]})
    with pytest.raises(peripoint.PeripointError, match="crack reached the FPM zone"):
        peripoint.run(case, tmp_path, progress=False)


BOX = """
[model]
kind = "coupled"
[geometry]
x = [0.0, 0.03]
y = [0.0, 0.02]
z = [0.0, 0.008]
[discretization]
nodes = [31, 21, 9]
centring = "vertex"
horizon = 2.5e-3
[material]
E = 65.0e9
density = 2235.0
G0 = 204.0
[time]
steps = 1
"""

PARTITIONS_3D = {
    "PD island": [{"x": [0.008, 0.022], "y": [0.004, 0.016], "z": [0.0005, 0.0075]}],
    "PD slab touching the free faces": [{"x": [0.012, 0.018]}],
    "PD band around a notch front": [{"segment": [0.0, 0.01, 0.016, 0.01], "distance": 0.005}],
}


@pytest.mark.parametrize("name", PARTITIONS_3D)
def test_3d_rigid_and_affine_fields_give_no_ghost_forces(name):
    """The 2D ghost-force test in 3D, on the three partitions of issue 22: a translation and an
    affine field give internal forces at most 1e-10 of a strain's force scale at every PD node
    with its whole horizon and every FPM node with an equation of motion (the PD rows of a
    complete horizon vanish for any affine field; the FPM rows are exact for quadratics)."""
    raw = tomllib.loads(BOX)
    raw["pd_zone"] = PARTITIONS_3D[name]
    if name.startswith("PD band"):
        raw["notch"] = [{"start": [0.0, 0.0105], "end": [0.012, 0.0105]}]
    engine, grid, d = peripoint.build_engine(validate(raw))
    p = grid.positions
    kind = engine.node_kind()
    delta, h = d["horizon_m"], 1e-3
    lo, hi = p.min(axis=0), p.max(axis=0)
    edge_dist = np.minimum(p - lo, hi - p).min(axis=1)
    complete_pd = (kind == 0) & (edge_dist > delta + 0.5 * h)
    fpm_rows = (kind == 1) & (edge_dist > 0.5 * h)
    if "notch" in raw:  # nodes whose horizon or cloud the notch cuts feel it, as they should
        from peripoint.crack import segment_distance

        away = segment_distance(p[:, :2], (0.0, 0.0105, 0.012, 0.0105)) > delta + 0.5 * h
        complete_pd &= away
        fpm_rows &= away
    assert fpm_rows.sum() > 200 and complete_pd.sum() > 10
    eps = 1e-4
    scale = 65e9 * eps / h
    grad = eps * np.array([[1.0, 0.4, -0.2], [0.4, -0.3, 0.1], [-0.2, 0.1, 0.5]])
    fields = {"translation": np.tile([3e-5, -2e-5, 1e-5], (len(p), 1)), "affine": p @ grad.T}
    for fname, u in fields.items():
        f = np.linalg.norm(engine.internal_force(u), axis=1) / scale
        assert f[complete_pd].max() < 1e-10, (name, fname, "PD", f[complete_pd].max())
        assert f[fpm_rows].max() < 1e-10, (name, fname, "FPM", f[fpm_rows].max())
