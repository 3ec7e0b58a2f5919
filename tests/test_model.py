"""The body built from a case: loads, notch, rigid motion and momentum, seen from Python."""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import EXAMPLES
from peripoint import _core, model
from peripoint.case import load_case
from peripoint.errors import PeripointError
from peripoint.model import ConstraintInput, Grid, LoadInput, PdInput, SwitchingInput, build_engine


@pytest.fixture
def coarse():
    return load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml")


def test_grid_is_the_benchmark_grid(coarse):
    g = Grid(coarse)
    assert g.nodes == 4000 and g.counts == (100, 40)
    assert np.allclose(g.volumes, 1e-3 * 1e-3 * 1e-3)
    assert len(g.edge_rows("top", 1)) == 100


def test_notch_bonds_start_broken_and_only_there(coarse):
    engine, grid, _ = build_engine(coarse)
    d = engine.damage()
    x, y = grid.positions.T
    near = (np.abs(y - 0.02) < 3e-3) & (x < 0.05 + 3e-3)
    assert d[~near].max() == 0.0
    assert d[near].max() > 0.3
    # Count crossing pairs independently: j - i straddles y = 0.02 at x <= 0.05.
    p = grid.positions
    i, j = np.triu_indices(len(p), 1)
    r = np.linalg.norm(p[j] - p[i], axis=1)
    keep = r < 3e-3 + 0.5e-3
    i, j = i[keep], j[keep]
    straddle = (p[i, 1] - 0.02) * (p[j, 1] - 0.02) < 0
    t = (0.02 - p[i, 1]) / np.where(straddle, p[j, 1] - p[i, 1], 1.0)
    xc = p[i, 0] + t * (p[j, 0] - p[i, 0])
    assert engine.broken_bonds == int((straddle & (xc <= 0.05)).sum())


def test_rigid_translation_gives_zero_force(coarse):
    engine, grid, _ = build_engine(coarse)
    u = np.tile([1e-4, -3e-5], (grid.nodes, 1))
    f = engine.internal_force(u)
    scale = np.abs(engine.internal_force(grid.positions * 1e-3)).max()
    # Zero to round-off: the kernel's 1/|xi + eta| (rsqrt and Newton steps, crates pd.rs) is a
    # few ulp off the stored 1/|xi|, which leaves about 1e-16 of a bond's stiffness per bond
    # against 1e-3 of it for the strain of the scale: a few 1e-12 of the scale (measured 7e-12).
    assert np.abs(f).max() < 1e-10 * scale


def test_traction_becomes_the_edge_force_and_momentum_is_conserved(coarse, write_case):
    """Only the top traction: after one step from rest the momentum is sigma * L * h * dt
    exactly, since bond forces are pairwise equal and opposite."""
    text = (EXAMPLES / "ha_bobaru_2010_coarse.toml").read_text()
    text = text.replace('[[traction]]\nedge = "bottom"\nvalue = [0.0, -12.0e6]', "")
    engine, grid, _d = build_engine(load_case(write_case(text)))
    rho = coarse["material"]["density"]
    for steps in (1, 50):
        engine.run(1 if steps == 1 else steps - 1)
        p = rho * (engine.velocity() * grid.volumes[:, None]).sum(axis=0)
        expected = 12e6 * 0.1 * 1e-3 * engine.time
        assert abs(p[1] / expected - 1) < 1e-9
        assert abs(p[0]) < 1e-9 * expected


def test_stable_step_is_reported(coarse):
    _engine, _, d = build_engine(coarse, None)
    assert abs(d["dt_stable_s"] / 208.7e-9 - 1) < 2e-3
    assert d["dt_s"] == 50e-9 and d["steps"] == 920


def test_the_engine_takes_named_setups_and_names_a_value_it_cannot_use(coarse):
    """The bindings read each setup by field name; a value they cannot use is an error naming
    it, a missing field an AttributeError naming it, never a panic."""
    grid = Grid(coarse)
    top = grid.edge_rows("top", 1).astype(np.uint32)
    pd = PdInput(
        law="pmb",
        micromodulus=1e20,
        critical_stretch=1e-3,
        softening_ratio=1.0,
        horizon=3e-3,
        spacing=1e-3,
        notches=[],
        no_fail=np.zeros(grid.nodes, dtype=bool),
        breaking=True,
        bonds_past_horizon=True,
        surface_correction=None,
    )

    def body(**setups):
        return _core.Simulation2D(grid.positions, grid.volumes, 2235.0, pd=pd, **setups)

    load = LoadInput(nodes=top, value=[0.0, 1e9], amplitude="step", rise_time=0.0)
    assert body(loads=[load], constraints=[]).nodes == grid.nodes
    with pytest.raises(PeripointError, match=r"^loads\.amplitude: 'sudden' is not one of 'step', 'ramp'$"):
        body(loads=[replace(load, amplitude="sudden")], constraints=[])
    held = ConstraintInput(nodes=top, component=1, motion="held", value=0.0)
    with pytest.raises(PeripointError, match=r"^constraints\.motion: 'held' is not one of"):
        body(loads=[], constraints=[held])
    switching = SwitchingInput(chi=0.6, buffer=1e-3, measure="strain", check_every=1, scan_every=50)
    with pytest.raises(PeripointError, match=r"^switching\.measure: 'strain' is not one of"):
        body(loads=[], constraints=[], switching=switching)
    with pytest.raises(PeripointError, match=r"^material\.model: 'elastic' is not one of 'pmb', 'bilinear'$"):
        _core.Simulation2D(
            grid.positions, grid.volumes, 2235.0, pd=replace(pd, law="elastic"), loads=[], constraints=[]
        )
    with pytest.raises(AttributeError, match="rise_time"):
        body(loads=[SimpleNamespace(nodes=top, value=[0.0, 1.0], amplitude="step")], constraints=[])


def _branching(material, out):
    """Where and when the coarse benchmark's crack branches with the given material keys."""
    from peripoint.runner import run

    settings = {f"material.{k}": v for k, v in material.items()}
    settings.update({"output.vtu": False, "output.damage_png": False})
    case = load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml", **settings)
    s = run(case, out, progress=False)
    return s["branching_x_m"], s["branching_time_s"], case


def test_the_bilinear_bond_with_ratio_one_cracks_as_the_pmb_bond(tmp_path):
    """material.model = "bilinear" with softening_ratio = 1 is the PMB bond (s_e = s0, the
    same c and G0): the coarse benchmark branches at the same place, within one spacing, and the
    same time, within one crack-tip sample (1 us). The two runs take different kernels (the
    bilinear bond has no shared stencil weights), so they agree to round-off, not bit for bit,
    and a crack path is sensitive to round-off only over many steps."""
    x_pmb, t_pmb, _ = _branching({}, tmp_path / "pmb")
    x_bl, t_bl, case = _branching({"model": "bilinear", "softening_ratio": 1.0}, tmp_path / "bl")
    print(
        f"PMB branches at {x_pmb * 1e3:.1f} mm, {t_pmb * 1e6:.1f} us; bilinear k = 1 at {x_bl * 1e3:.1f} mm, {t_bl * 1e6:.1f} us"
    )
    assert abs(x_bl - x_pmb) <= 1e-3 + 1e-9 and abs(t_bl - t_pmb) <= 1e-6 + 1e-12
    assert case.material.model == "bilinear" and x_pmb is not None


def test_a_softening_ratio_below_one_is_refused_naming_the_key():
    from peripoint.errors import CaseError

    with pytest.raises(CaseError, match=r"^material\.softening_ratio: "):
        load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml", **{"material.softening_ratio": 0.5})


# --- 3D bodies ----------------------------------------------------------------------------------
BOX = {
    "geometry": {"x": [0.0, 0.01], "y": [0.0, 0.005], "z": [0.0, 0.003]},
    "discretization": {"spacing": 0.5e-3, "horizon": 1.5e-3},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "time": {"dt": 2.5e-8, "steps": 10},
}


def _box(**tables):
    from peripoint.case import validate

    return validate({**BOX, **tables})


def test_a_3d_grid_orders_nodes_x_fastest_then_z_and_selects_its_faces():
    g = Grid(_box())
    assert g.dim == 3 and g.counts == (20, 10, 6) and g.nodes == 1200
    assert np.allclose(g.volumes, 0.5e-3**3)
    k = 1 + 20 * 3 + 120 * 2  # i = 1, j = 2, k = 3: x fastest, then z, then y
    assert np.allclose(g.positions[k], [1.5 * 0.5e-3, 2.5 * 0.5e-3, 3.5 * 0.5e-3])
    front, back = g.edge_rows("front", 1), g.edge_rows("back", 2)
    assert len(front) == 200 and np.allclose(g.positions[front, 2], 5.5 * 0.5e-3)
    assert len(back) == 400 and g.positions[back, 2].max() < 2e-3 * 0.5
    # The columns in the plane: x fastest, then y, each at the position of its first layer.
    i, j = np.meshgrid(np.arange(20), np.arange(10))
    assert np.allclose(g.plane_positions, 0.5e-3 * (np.c_[i.ravel(), j.ravel()] + 0.5))
    # The column maximum through the thickness: layer k of column (i, j) is node i + 20 k + 120 j.
    values = np.arange(g.nodes, dtype=float) % 7
    column = i.ravel()[:, None] + 20 * np.arange(6)[None, :] + 120 * j.ravel()[:, None]
    assert np.array_equal(g.through_thickness(values), values[column].max(axis=1))


@pytest.mark.parametrize("z", [None, [0.0, 1.0e-3]])
def test_3d_notch_bonds_start_broken_exactly_where_the_rectangle_cuts_them(z):
    """A through-thickness notch and one that stops at z = 1 mm inside the 3 mm body: the bonds
    that start broken are exactly the pairs within the family radius whose segment crosses the
    plane y = 2.5 mm at x <= 5 mm and z within the notch, counted here pair by pair."""
    notch = {"start": [0.0, 0.0025], "end": [0.005, 0.0025], **({"z": z} if z else {})}
    engine, grid, _ = build_engine(_box(notch=[notch]))
    p = grid.positions
    i, j = np.triu_indices(len(p), 1)
    r = np.linalg.norm(p[j] - p[i], axis=1)
    # Families hold the pairs closer than delta + dx/2 (the partial-volume rule's reach); the
    # count checks that rule before the cut pairs are counted.
    keep = r < 1.5e-3 + 0.25e-3
    assert engine.bonds == int(keep.sum())
    i, j = i[keep], j[keep]
    straddle = (p[i, 1] - 0.0025) * (p[j, 1] - 0.0025) < 0
    t = (0.0025 - p[i, 1]) / np.where(straddle, p[j, 1] - p[i, 1], 1.0)
    xc = p[i, 0] + t * (p[j, 0] - p[i, 0])
    zc = p[i, 2] + t * (p[j, 2] - p[i, 2])
    z0, z1 = z or (0.0, 0.003)
    # The rectangle holds its edges to 1e-9 of their length (geometry::Rectangle): bonds
    # through the notch's tip line, crossing at x = 5 mm up to rounding, are cut.
    tol = 1e-9
    cut = straddle & (xc <= 0.005 * (1 + tol)) & (zc >= z0 - tol * (z1 - z0)) & (zc <= z1 + tol * (z1 - z0))
    assert engine.broken_bonds == int(cut.sum()) > 0
    if z:  # the part beyond the notch's top keeps its bonds
        d = grid.through_thickness(engine.damage())
        top_layer = engine.damage()[grid.positions[:, 2] > 2.5e-3]
        assert top_layer.max() == 0.0 and d.max() > 0.2


def test_without_the_bonds_past_the_horizon_the_families_stop_at_delta():
    """discretization.bonds_past_horizon = false (LAMMPS PERI's bond set): the bonds are the
    pairs no farther apart than delta, the grid neighbours at exactly delta = 3 dx included; the
    default keeps the pairs up to delta + dx/2 (the partial-volume rule's reach)."""
    from scipy.spatial.distance import pdist

    full, grid, _ = build_engine(_box())
    to_delta, _, _ = build_engine(_box(discretization={**BOX["discretization"], "bonds_past_horizon": False}))
    r = pdist(grid.positions)
    assert np.any(np.abs(r - 1.5e-3) < 1e-12)
    assert to_delta.bonds == int((r <= 1.5e-3 * (1 + 1e-9)).sum())
    assert full.bonds == int((r < 1.75e-3).sum()) > to_delta.bonds


@pytest.mark.parametrize("dim", [2, 3])
def test_the_surface_correction_gives_deep_nodes_the_classical_energy_of_uniaxial_strain(dim):
    """discretization.surface_correction = "energy" aims each node at the classical energy
    density of a uniaxial strain, M eps^2 / 2 with M = 9E/8 in 2D plane stress (nu = 1/3) and
    6E/5 in 3D (nu = 1/4): a node whose partners' families are complete too (two family radii,
    3.5 dx each, from every edge) stores it to the O(eps) = 1e-7 of the exact stretch, while
    the uncorrected lattice sum is off by per cents (3D: 1.0703). A wrong M (the other
    dimension's, or E alone) misses by 6 % or more. Near an edge the uncorrected node is the
    softer, and the correction lifts it."""
    from peripoint.case import validate

    dx, n = 0.5e-3, 16
    geometry = {"x": [0.0, n * dx], "y": [0.0, n * dx]}
    if dim == 3:
        geometry["z"] = [0.0, n * dx]
    case = {
        "geometry": geometry,
        "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
        "time": {"dt": 1e-9, "steps": 1},
    }
    ratios = {}
    for corr in ("none", "energy"):
        disc = {"spacing": dx, "horizon": 3 * dx, "surface_correction": corr}
        engine, grid, _ = build_engine(validate({**case, "discretization": disc}))
        x, eps = grid.positions, 1e-7
        u = np.zeros_like(x)
        u[:, 0] = eps * x[:, 0]
        modulus = 1.2 * 65e9 if dim == 3 else 1.125 * 65e9
        ratios[corr] = engine.strain_energy_density(u) / (0.5 * modulus * eps**2)
    depth = np.minimum(x, n * dx - x).min(axis=1)
    deep, edge = depth > 7.25 * dx, depth < dx
    assert deep.sum() == 2**dim
    assert np.abs(ratios["energy"][deep] - 1).max() < 1e-6
    assert np.abs(ratios["none"][deep] - 1).min() > 0.01
    assert np.all(ratios["energy"][edge] > ratios["none"][edge])


def test_3d_constants_are_the_closed_forms():
    _, _, d = build_engine(_box())
    E, G0, delta = 65e9, 204.0, 1.5e-3
    assert d["micromodulus_N_per_m6"] == pytest.approx(12 * E / (np.pi * delta**4), rel=1e-14)
    assert d["critical_stretch"] == pytest.approx(np.sqrt(5 * G0 / (6 * E * delta)), rel=1e-14)


def test_3d_rigid_translation_gives_zero_force():
    engine, grid, _ = build_engine(_box())
    f = engine.internal_force(np.tile([1e-4, -3e-5, 2e-5], (grid.nodes, 1)))
    scale = np.abs(engine.internal_force(grid.positions * 1e-3)).max()
    assert np.abs(f).max() < 1e-10 * scale  # the 2D test's bound, for the same reason


@pytest.mark.parametrize(
    "edge, value, area", [("top", [0.0, 12e6, 0.0], 0.01 * 0.003), ("front", [0.0, 0.0, 5e6], 0.01 * 0.005)]
)
def test_a_3d_traction_becomes_the_face_force_and_momentum_is_conserved(edge, value, area):
    """After n steps from rest the momentum is t A n dt exactly: bond forces are pairwise equal
    and opposite, so only the face load (b = t/h on the outer layer of cells h deep) adds any."""
    engine, grid, _ = build_engine(_box(traction=[{"edge": edge, "value": value}]))
    engine.run(7)
    p = 2235.0 * (engine.velocity() * grid.volumes[:, None]).sum(axis=0)
    expected = np.array(value) * area * engine.time
    axis = int(np.argmax(np.abs(value)))
    assert abs(p[axis] / expected[axis] - 1) < 1e-9
    assert np.abs(np.delete(p, axis)).max() < 1e-9 * abs(expected[axis])


def test_a_3d_constraint_holds_every_component_by_default():
    engine, grid, _ = build_engine(
        _box(
            constraint=[{"edge": "back", "displacement": 0.0}],
            initial_velocity=[{"z": [0.0, 0.003], "value": [1.0, 2.0, 3.0]}],
        )
    )
    engine.run(3)
    held = grid.edge_rows("back", 1)
    assert np.abs(engine.displacement()[held]).max() == 0.0
    assert np.abs(engine.displacement()[grid.edge_rows("front", 1)]).min() > 0.0


def test_a_body_too_short_for_four_pair_bands_takes_the_directed_loop():
    """Pairs need bands no shorter than the largest forward offset and at least four of them
    (crates/peripoint-core/src/pairs.rs, MIN_BANDS). With y slowest (geometry::NODE_ORDER_3D)
    the partners of a 3D plate lie a few x-z layers ahead, so a plate of many y rows has many
    bands, however few its z layers; one of few y rows has too few and takes the directed
    loop. The 2D coarse plate has many bands."""
    engine, _, _ = build_engine(_box())
    assert not engine.evaluates_pairs  # 10 rows of y, partners up to 3 rows ahead
    plate = _box(geometry={"x": [0.0, 0.01], "y": [0.0, 0.02], "z": [0.0, 0.002]})
    engine, _, _ = build_engine(plate)  # 40 rows of y, 4 layers of z
    assert engine.evaluates_pairs
    engine, _, _ = build_engine(load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml"))
    assert engine.evaluates_pairs


def test_3d_boundary_faces_are_the_box_faces_and_the_notch_rectangle():
    """FPM faces of a 3D box: one row per node of each outer layer, so an edge node has two
    faces and a corner three, each with its face's outward unit normal and layer depth; a
    notch's faces only over its z extent, normals across the notch plane."""
    from peripoint.model import boundary_faces

    case = _box(discretization={"nodes": [6, 5, 4], "horizon": 1.5e-3})
    g = Grid(case)
    faces, labels = boundary_faces(g, [])
    assert faces.shape == (2 * (5 * 4 + 6 * 4 + 6 * 5), 10)
    nodes, counts = np.unique(faces[:, 0].astype(int), return_counts=True)
    p = g.positions[nodes]
    on = sum((np.isclose(p[:, a], p[:, a].min()) | np.isclose(p[:, a], p[:, a].max())) for a in range(3))
    assert np.array_equal(counts, on)  # faces per node = the box faces it lies on
    assert (counts == 3).sum() == 8
    n = faces[:, 1:4]
    assert np.array_equal(np.abs(n).sum(axis=1), np.ones(len(n)))
    for edge, (axis, side) in model.EDGE_AXIS.items():
        rows = faces[[lb == edge for lb in labels]]
        assert np.all(rows[:, 1 + axis] == side) and np.allclose(rows[:, 4], g.spacing[axis])
    notch = [(0.0, 0.0025, 0.005, 0.0025)]
    faces, labels = boundary_faces(g, notch, [(0.0, 0.0015)])
    at = faces[[lb == "notch" for lb in labels]]
    z = g.positions[at[:, 0].astype(int), 2]
    assert len(at) > 0 and z.max() <= 0.0015 and np.all(np.abs(at[:, 2]) == 1.0)
