"""2D bodies of any shape: the grid of a plain rectangle is today's, the volumes of a clipped
grid follow the cut-cell rule, polyline notches are their segments, and a plate with a hole
cracks where Kirsch puts the largest hoop stress."""

import copy
import itertools
import math
import pathlib

import numpy as np
import pytest
import shapely

from peripoint import _core, model
from peripoint.case import validate
from peripoint.errors import CaseError
from peripoint.picture import EMPTY, damage_raster, save_damage_png

PLATE = {
    "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01]},
    "discretization": {"spacing": 5e-4, "horizon_factor": 3.0},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "time": {"dt": 5e-8, "steps": 3},
}


def _case(**geometry):
    raw = copy.deepcopy(PLATE)
    raw["geometry"].update(geometry)
    return validate(raw)


@pytest.mark.parametrize("centring", ["cell", "vertex"])
def test_a_rectangle_with_nothing_added_or_cut_is_todays_grid(centring):
    """The engine's grid of the box, bit for bit; a polygon tracing the same rectangle, clipped,
    gives the same nodes, and with cell centring the same volumes (to rounding: the edge cells'
    areas are computed); vertex-centred nodes on its edges keep the half cell in the body."""
    raw = copy.deepcopy(PLATE)
    raw["discretization"]["centring"] = centring
    raw["geometry"] = {"x": [0.0, 0.02], "y": [0.0, 0.01], "thickness": 2e-3, "add": [], "cut": []}
    box = model.Grid(validate(raw))
    counts = [40, 20] if centring == "cell" else [41, 21]
    pos, vol, _ = _core.grid_2d([0.0, 0.0], [0.02, 0.01], counts, centring, 2e-3)
    assert box.positions.tobytes() == pos.tobytes() and box.volumes.tobytes() == vol.tobytes()
    raw["geometry"] = {"polygon": [[0.0, 0.0], [0.02, 0.0], [0.02, 0.01], [0.0, 0.01]], "thickness": 2e-3}
    traced = model.Grid(validate(raw))
    assert np.array_equal(traced.positions, box.positions)
    # The part of each node's cell in the plate: a half on an edge, a quarter at a corner.
    x, y = box.positions.T
    share = np.where(np.isclose(x, 0.0) | np.isclose(x, 0.02), 0.5, 1.0)
    share *= np.where(np.isclose(y, 0.0) | np.isclose(y, 0.01), 0.5, 1.0)
    assert np.allclose(traced.volumes, share * box.volumes, rtol=1e-12, atol=0)


@pytest.mark.parametrize("centring", ["cell", "vertex"])
def test_cut_cells_keep_their_share_and_the_volumes_sum_to_the_area(centring):
    """The rule (shapes.clip_grid): a node in the body keeps area(cell ∩ body) x thickness. So
    the kept volumes plus the body's part of the dropped cells (node outside) are the body's
    area exactly; the dropped part lies within half a cell diagonal w = h / sqrt(2) of the
    boundary, so 0 <= area - sum <= area(body within w of the boundary), for a hole of radius r
    the annulus pi ((r + w)^2 - r^2) when the plate's edges cut no cell (cell centring)."""
    h, t, r = 5e-4, 1e-3, 0.0031  # a radius off the grid lines: every kind of cut cell
    raw = copy.deepcopy(PLATE)
    raw["discretization"]["centring"] = centring
    raw["geometry"] = {
        "x": [0.0, 0.02],
        "y": [0.0, 0.01],
        "cut": [{"centre": [0.0101, 0.0049], "radius": r}],
        "add": [{"polygon": [[0.0, 0.01], [0.02, 0.01], [0.01, 0.0135]]}],  # a slanted roof
    }
    case = validate(raw)
    grid, body = model.Grid(case), case.geometry.body
    # The full grid of the bounding box, independently of the clipping.
    lo, hi = [0.0, 0.0], [0.02, body.bounds[3]]
    pos = _core.grid_2d(lo, hi, list(grid.counts), centring, t)[0]
    cells = shapely.box(pos[:, 0] - h / 2, pos[:, 1] - h / 2, pos[:, 0] + h / 2, pos[:, 1] + h / 2)
    share = shapely.area(shapely.intersection(cells, body))
    inside = shapely.intersects_xy(body, pos[:, 0], pos[:, 1])
    assert np.array_equal(grid.positions, pos[inside])
    assert np.allclose(grid.volumes, share[inside] * t, rtol=1e-12, atol=1e-12 * h * h * t)
    total = grid.volumes.sum() / t
    assert math.isclose(total + share[~inside].sum(), body.area, rel_tol=1e-12)
    w = h / math.sqrt(2)
    strip = body.intersection(body.boundary.buffer(w)).area
    assert 0.0 <= body.area - total <= strip
    if centring == "cell":
        # Only the hole and the roof cut cells: the annulus plus the roof's two edges' strips.
        roof = 2 * math.hypot(0.01, 0.0035) * w
        assert body.area - total <= math.pi * ((r + w) ** 2 - r**2) + roof
    # The polygon standing for the circle (CIRCLE_QUAD_SEGMENTS): its area is short of pi r^2 by
    # (2 pi / 256)^2 / 6 of it.
    hole = 0.02 * 0.01 + 0.5 * 0.02 * 0.0035 - body.area
    assert math.isclose(hole, math.pi * r**2 * (1 - (2 * math.pi / 256) ** 2 / 6), rel_tol=1e-6)


@pytest.mark.parametrize("centring", ["cell", "vertex"])
def test_an_extruded_shape_is_the_clipped_plane_grid_in_every_layer(centring):
    """A 3D body of a 2D shape (geometry.z) is the shape extruded: every layer holds the nodes
    the 2D rule keeps (the same (x, y), in the same order), each with the 2D cell share times
    the layer's depth dz (whole cells in z, as the box's grid gives its face layers), and the
    columns the crack is read on are those nodes."""
    h = 5e-4
    geometry = {
        "x": [0.0, 0.02],
        "y": [0.0, 0.01],
        "cut": [{"centre": [0.0101, 0.0049], "radius": 0.0031}],
        "add": [{"polygon": [[0.0, 0.01], [0.02, 0.01], [0.01, 0.0135]]}],
    }
    raw = copy.deepcopy(PLATE)
    raw["discretization"]["centring"] = centring
    raw["geometry"] = {**geometry, "thickness": 1.0}
    flat = model.Grid(validate(raw))
    raw["geometry"] = {**geometry, "z": [0.0, 4 * h]}
    prism = model.Grid(validate(raw))
    layers = 5 if centring == "vertex" else 4
    assert len(prism.positions) == layers * len(flat.positions)
    z = np.unique(prism.positions[:, 2])
    assert len(z) == layers
    for zk in z:
        on = prism.positions[:, 2] == zk
        assert np.array_equal(prism.positions[on, :2], flat.positions)
        assert np.allclose(prism.volumes[on], flat.volumes * h, rtol=1e-12, atol=0.0)
    assert np.array_equal(prism.plane_positions, flat.positions)
    column_max = prism.through_thickness(prism.positions[:, 2])
    assert np.array_equal(column_max, np.full(len(flat.positions), z[-1]))


def test_fpm_on_an_extruded_shape_is_refused_naming_the_key():
    raw = copy.deepcopy(PLATE)
    raw["model"] = {"kind": "coupled"}
    raw["pd_zone"] = [{"x": [0.0, 0.005]}]
    raw["geometry"].update(z=[0.0, 0.001], cut=[{"centre": [0.01, 0.005], "radius": 0.002}])
    with pytest.raises(CaseError, match=r"^model.kind: 'coupled' needs a box in 3D so far"):
        validate(raw)


def test_a_shape_without_nodes_at_the_spacing_is_refused():
    raw = copy.deepcopy(PLATE)
    raw["geometry"] = {
        "centre": [0.01, 0.01],
        "radius": 0.01,
        "cut": [{"centre": [0.01, 0.01], "radius": 0.008}],
    }
    raw["discretization"] = {"nodes": [2, 2], "horizon_factor": 3.0}
    with pytest.raises(CaseError, match=r"^discretization\.nodes: the body holds no node at this grid"):
        model.Grid(validate(raw))


def test_a_polyline_notch_is_its_segments():
    """Bonds broken at the start: a polyline notch breaks those of its segments given one by one."""

    def broken(notch):
        raw = copy.deepcopy(PLATE)
        raw["geometry"]["cut"] = [{"centre": [0.015, 0.005], "radius": 0.002}]
        raw["notch"] = notch
        return model.build_engine(validate(raw))[0].damage()

    points = [[0.0, 0.0051], [0.006, 0.0051], [0.0105, 0.0065]]
    polyline = broken([{"points": points}])
    segments = broken([{"start": a, "end": b} for a, b in itertools.pairwise(points)])
    assert polyline.max() > 0 and np.array_equal(polyline, segments)


def test_damage_png_draws_the_hole_empty(tmp_path):
    case = _case(cut=[{"centre": [0.01, 0.005], "radius": 0.003}])
    grid = model.Grid(case)
    img = damage_raster(grid.positions, np.zeros(grid.nodes), 5e-4)[0]
    assert img.shape == (20, 40) and np.isnan(img).sum() == 40 * 20 - grid.nodes
    assert np.isnan(img[10, 20]) and img[0, 0] == 0.0  # the hole's centre; a corner of the plate
    save_damage_png(tmp_path / "d.png", grid.positions, np.zeros(grid.nodes), 5e-4)
    from PIL import Image

    pixels = np.asarray(Image.open(tmp_path / "d.png").convert("RGB")).reshape(-1, 3)
    assert (pixels == EMPTY).all(axis=1).any()


# --- the plate with a hole (Kirsch 1898) --------------------------------------------------------
E, S0, RHO = 72e9, 1e-3, 2440.0  # glass; s0 given, so the breaking load is E s0 exactly
W, R, H = 0.04, 0.005, 5e-4  # plate side, hole radius, spacing: 6,084 nodes, m = 3
# The hoop stress at the hole's sides (xc +- r, yc) is Kt x the remote stress, Kt = 3 for an
# infinite plate (Kirsch 1898) and 3.24 for d / W = 1/4 (Howland 1930: Kt_net = 2.42 on the net
# section, Kt = Kt_net / (1 - d / W)); -1 x at its top and bottom. A bond along y there breaks at
# the stretch s0, i.e. at the remote stress E s0 / Kt; away from the hole at E s0.
KT = 3.24
LOAD = 0.5  # x E s0 at the end of the ramp: above E s0 / Kt, half the far field's breaking load
RISE = 100e-6  # s, some 14 times the time a wave needs to cross the plate (7.4 us)
# Mass-proportional damping of about the first longitudinal mode's critical value 2 omega,
# omega = pi c / W = 4.3e5 1/s (c = sqrt(E / rho)), so that the plate follows the ramp instead
# of ringing about it; the damped plate lags the ramp by damping / omega^2 = 2.2 us, i.e. the
# load at first damage is later by LOAD x 2.2 / 100 = 0.011 E s0.
DAMPING = 4e5
LAG = LOAD * DAMPING / (math.pi * math.sqrt(E / RHO) / W) ** 2 / RISE


@pytest.mark.parametrize("dim", [2, 3])
def test_a_plate_with_a_hole_cracks_first_at_the_sides_of_the_hole(dim):
    """The first broken bonds: at the hole's sides, both of them, not at its top and bottom, and
    at the remote load E s0 / Kt (plus the damped lag) within 10 %: the horizon (3 spacings, 0.3
    r) averages the peak of the hoop stress, the hole's edge nodes miss part of their family.
    In 3D the same plate three nodes thick, the hole a cylinder through it (the shape extruded
    over z), with the surface correction that gives its face layers the bulk stiffness: Kt
    holds in plane stress whatever nu (1/4 here)."""
    geometry = {"x": [0.0, W], "y": [0.0, W], "cut": [{"centre": [W / 2, W / 2], "radius": R}]}
    if dim == 3:
        geometry["z"] = [0.0, 3 * H]
    raw = {
        "geometry": geometry,
        "discretization": {
            "spacing": H,
            "horizon_factor": 3.0,
            **({"surface_correction": "energy"} if dim == 3 else {}),
        },
        "material": {"E": E, "density": RHO, "s0": S0},
        "traction": [
            {
                "edge": edge,
                "value": [0.0, sign * LOAD * E * S0, 0.0][:dim],
                "amplitude": "ramp",
                "rise_time": RISE,
            }
            for edge, sign in (("top", 1.0), ("bottom", -1.0))
        ],
        "no_fail": [{"edge": "top", "rows": 3}, {"edge": "bottom", "rows": 3}],
        "time": {"end": RISE, "damping": DAMPING},
    }
    engine, grid, derived = model.build_engine(validate(raw))
    steps, delta = derived["steps"], derived["horizon_m"]
    onset = (1 / KT + LAG) / LOAD  # the expected fraction of the ramp
    done = int(0.9 * onset * steps)
    engine.run(done)
    assert engine.damage().max() == 0.0, "bonds broke below the load the hole's concentration allows"
    while engine.damage().max() == 0.0 and done < steps:
        engine.run(1)
        done += 1
    damage = engine.damage()
    assert damage.max() > 0.0, "no bond broke at half the far field's breaking load"
    load = LOAD * done / steps
    # Measured: 2D 0.313, 3D 0.337 E s0 against 0.320 expected.
    assert abs(load - (1 / KT + LAG)) <= 0.1 / KT, load

    first = grid.positions[damage > 0][:, :2] - W / 2
    for side in (-1.0, 1.0):
        here = first[np.sign(first[:, 0]) == side]
        assert len(here), "both sides of the hole crack"
        # The broken bonds straddle the point (side r, 0): their ends centre on it within two
        # spacings, and each lies within a bond's reach (delta + h / 2, the partial-volume rule)
        # plus half a cell of it.
        assert np.hypot(*(here.mean(axis=0) - [side * R, 0.0])) <= 2 * H
        assert (np.hypot(here[:, 0] - side * R, here[:, 1]) <= delta + H).all()
    assert (np.hypot(first[:, 0], np.abs(first[:, 1]) - R) > R).all(), "nothing at the top or bottom"


# --- FPM boundary faces from the geometry (model._shape_faces, shapes.boundary_faces) -----------
FPM_PLATE = {
    "model": {"kind": "fpm"},
    "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01]},
    "discretization": {"spacing": 5e-4},
    "material": {"E": 65e9, "density": 2235.0},
    "time": {"steps": 1},
}


def _fpm_grid(centring="vertex", **geometry):
    raw = copy.deepcopy(FPM_PLATE)
    raw["discretization"]["centring"] = centring
    if geometry:
        raw["geometry"] = geometry
    return model.Grid(validate(raw))


@pytest.mark.parametrize("centring", ["cell", "vertex"])
def test_a_rectangle_traced_as_a_polygon_has_the_faces_of_the_box(centring):
    """The faces found from the geometry (nodes with a missing axis neighbour, one face per side
    they leave the body through, normals of the sides) are, on a rectangle, exactly those of the
    box's rows: the same nodes in the same order, two faces at each corner, the same normals,
    h_f and edge names. A rule that dropped corners' second faces, took the nodes whose cell the
    boundary cuts (none on the cell-centred grid, whose cells end on the edges) or pointed
    a normal inward would fail."""
    box = _fpm_grid(centring)
    traced = _fpm_grid(centring, polygon=[[0.0, 0.0], [0.02, 0.0], [0.02, 0.01], [0.0, 0.01]])
    assert traced.body is not None and box.body is None
    box_faces, box_labels = model.boundary_faces(box, [])
    faces, labels = model.boundary_faces(traced, [])
    assert labels == box_labels and np.array_equal(faces, box_faces)
    assert len(faces) == 2 * (box.counts[0] + box.counts[1])  # every edge row, corners twice


def test_the_faces_of_a_hole_point_into_it_along_the_radius():
    """Plate with a hole off the grid's lines: every node with a missing axis neighbour has a
    face, each within one spacing of the boundary; the hole's faces have the radial normal
    pointing into the hole, -(x - c) / |x - c|, to 2e-3 rad (the polygon standing for the circle
    turns by 2.5e-2 rad per side, a segment's own normal missing by up to half of that, an
    outward one by pi; the node's foot on a side lies off its radius by up to d x 1.2e-2 / r,
    1e-3 rad at d = h / 2 here); the plate's edges keep their names and axis normals."""
    c, r, h = np.array([0.0101, 0.0049]), 0.0031, 5e-4
    grid = _fpm_grid(x=[0.0, 0.02], y=[0.0, 0.01], cut=[{"centre": c.tolist(), "radius": r}])
    faces, labels = model.boundary_faces(grid, [])
    p = grid.positions
    nodes = faces[:, 0].astype(int)
    hole = np.array([lb == "boundary" for lb in labels])
    q = p[nodes[hole]] - c
    radial = -q / np.hypot(q[:, 0], q[:, 1])[:, None]
    assert hole.sum() > 30  # the ring of nodes around a hole of 2 pi r / h = 39 spacings
    assert np.abs(np.einsum("ij,ij->i", faces[hole, 1:3], radial) - 1).max() < 2e-6  # 1 - cos(2e-3)
    assert (np.hypot(q[:, 0], q[:, 1]) - r).max() < h
    body = shapely.Polygon(shapely.box(0, 0, 0.02, 0.01).exterior, [shapely.Point(c).buffer(r, 64).exterior])
    full = _core.grid_2d([0.0, 0.0], [0.02, 0.01], list(grid.counts), "vertex", 1.0)[0]
    kept = shapely.intersects_xy(body, full[:, 0], full[:, 1])
    assert np.array_equal(grid.kept, np.nonzero(kept)[0])
    nx, ny = grid.counts
    index = np.full(nx * ny, -1)
    index[grid.kept] = np.arange(grid.nodes)
    i, j = grid.kept % nx, grid.kept // nx
    missing = np.zeros(grid.nodes, dtype=bool)
    for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        ni, nj = i + di, j + dj
        off = (ni < 0) | (ni >= nx) | (nj < 0) | (nj >= ny)
        missing |= off | (index[np.clip(nj, 0, ny - 1) * nx + np.clip(ni, 0, nx - 1)] < 0)
    assert np.array_equal(np.unique(nodes), np.nonzero(missing)[0])
    for edge, (axis, side) in model.EDGE_AXIS.items():
        on = np.array([lb == edge for lb in labels])
        if edge in grid.edges:
            assert on.any() and (faces[on, 1 + axis] == side).all()


def test_a_slanted_edge_has_its_normal_and_a_convex_corner_two_faces():
    """A trapezoid with a slanted top: the nodes below it take the slanted side's normal
    (exactly, to rounding), and the node at the top right corner a face for the slanted side and
    one for the right edge, as a rectangle's corner; the bottom left corner one per edge."""
    grid = _fpm_grid(polygon=[[0.0, 0.0], [0.02, 0.0], [0.02, 0.01], [0.0, 0.006]])
    faces, labels = model.boundary_faces(grid, [])
    slant = np.array([0.004, -0.02]) / math.hypot(0.004, 0.02) * -1  # outward: up and to the left
    top = np.array([lb == "boundary" for lb in labels])
    assert top.sum() > 30 and np.abs(faces[top, 1:3] - slant).max() < 1e-12
    p = grid.positions
    for corner in ([0.02, 0.01], [0.0, 0.0]):
        k = int(np.argmin(np.hypot(*(p - corner).T)))
        assert np.allclose(p[k], corner) and (faces[:, 0] == k).sum() == 2


# --- FPM boundary nodes on curved and slanted sides (model._fit_fpm_boundaries) ---------------
def test_fpm_boundary_nodes_lie_on_a_hole_a_spacing_apart_and_keep_the_volume():
    """An FPM plate with a hole off the grid's lines: the hole's boundary nodes lie on the
    circle (to the 7.5e-5 r of the polygon standing for it), 2 pi r / h of them rounded to a
    multiple of 4, their normals radial into the hole (to 1e-4 rad between the polygon's vertex
    normals); no grid node lies nearer the circle than half a spacing; the volume is that of the
    clipped grid (what the dropped nodes held goes to the new ones); the plate's edges keep
    their grid rows and axis normals; the interior rows are exact for a quadratic field."""
    c, r, h = np.array([0.0101, 0.0049]), 0.0031, 5e-4
    geometry = {"x": [0.0, 0.02], "y": [0.0, 0.01], "cut": [{"centre": c.tolist(), "radius": r}]}
    raw = copy.deepcopy(FPM_PLATE)
    raw["geometry"] = geometry
    raw["discretization"]["centring"] = "vertex"
    raw["run"], raw.pop("time")["steps"] = {"kind": "static"}, None
    case = validate(raw)
    grid = model.body_of(case)
    clipped = model.Grid(case)
    m = len(grid.fitted)
    assert m == 4 * round(2 * math.pi * r / h / 4) == 40
    ring = grid.positions[-m:] - c
    radius = np.hypot(ring[:, 0], ring[:, 1])
    assert np.abs(radius / r - 1).max() < 7.6e-5
    radial = -ring / radius[:, None]
    assert np.abs(np.einsum("ij,ij->i", grid.fitted.normals, radial) - 1).max() < 1e-8
    inner = np.hypot(*(grid.positions[:-m] - c).T) - r
    assert inner.min() >= 0.5 * h * (1 - 1e-3) and grid.nodes - m < clipped.nodes
    assert math.isclose(grid.volumes.sum(), clipped.volumes.sum(), rel_tol=1e-12)
    faces, labels = model.boundary_faces(grid, [])
    hole = np.array([lb == "boundary" for lb in labels])
    assert np.array_equal(np.sort(faces[hole, 0].astype(int)), np.arange(grid.nodes - m, grid.nodes))
    assert (faces[hole, 7] == 1).all() and (faces[~hole, 7] == 0).all()
    assert np.abs(np.abs(faces[~hole, 1:3]).max(axis=1) - 1).max() == 0  # the edges' axis normals
    engine, _, _ = model.build_engine(case, grid)
    p = grid.positions
    a = 1e-3
    u = np.column_stack([a * p[:, 0] ** 2, a * p[:, 0] * p[:, 1]])
    nu, E = case.material.nu, case.material.E
    c11, c12, c66 = E / (1 - nu**2), nu * E / (1 - nu**2), E / (2 * (1 + nu))
    exact = np.array([c11 * 2 * a + (c12 + c66) * a, 0.0])
    rows = ~np.isin(np.arange(grid.nodes), faces[:, 0].astype(int))
    near = rows & (np.hypot(*(p - c).T) < r + 3 * h)
    assert near.sum() > 60  # rows whose clouds hold the hole's boundary nodes
    f = engine.internal_force(u)
    assert np.abs(f[rows] - exact).max() < 1e-9 * np.abs(exact).max()


def test_the_lame_ring_converges_with_fpm_nodes_on_both_circles():
    """A ring a = 10 mm <= r <= b = 20 mm under internal pressure (Lamé; the bore a concave
    boundary, the rim a convex one; `verification.lame_annulus`): the relative L2 error of the
    displacement falls from 0.77 % at 10 spacings per bore radius to 0.065 % at 40 (order 1.8),
    the hoop stress at the bore from 8.7 % to 0.8 %. The bounds are twice those. The bore's
    boundary nodes keep out of each other's clouds (`Face::fitted`): with them in each other's
    clouds (the chord between two runs through the bore) the errors are 29 %, 2.9 % and 1.2 %
    (hoop 55 %, 9 %, 4.7 %); the clipped grid's staircase of boundary nodes does not converge."""
    from peripoint import verification

    runs = [verification.lame_annulus(n) for n in (10, 20, 40)]
    for run, bound, hoop in zip(runs, (0.016, 0.0063, 0.0013), (0.18, 0.055, 0.016)):
        assert run["residual"] < 1e-10
        assert run["error_l2"] < bound, run
        assert run["hoop_error"] < hoop, run
    order = math.log(runs[0]["error_l2"] / runs[2]["error_l2"]) / math.log(4)
    assert order > 1.5, order


HOLE_EXAMPLE = pathlib.Path(__file__).parent.parent / "examples" / "plate_with_hole_static.toml"


def test_the_hoop_stress_at_a_hole_converges_to_howlands():
    """examples/plate_with_hole_static.toml (d/W = 0.1) at 5 and 10 spacings per hole radius:
    the peak hoop stress over the remote stress, 2.57 and 2.84 against Howland's 3.03, the
    error falling by 2.5 times (order 1.3; 2.97 at 20 spacings, the example's, order 1.6; the
    slow test). Bounds: within 7 % at 10 spacings, the error at least halved. The clipped grid
    with its staircase of boundary nodes gives 5.85 and 5.15 (benches/bench_fpm_convergence.py).
    The least hoop stress, at the top and bottom of the hole, tends to Kirsch's -1."""
    from peripoint import verification

    coarse, fine = (verification.plate_with_hole(HOLE_EXAMPLE, n) for n in (5, 10))
    assert fine["hole_nodes"] == 64
    assert coarse["factor"] < fine["factor"] < 3.03
    assert abs(fine["error"]) < 0.07 and abs(fine["error"]) < 0.5 * abs(coarse["error"]), (coarse, fine)
    assert -1.0 < fine["least_hoop_over_remote"] < -0.9


@pytest.mark.slow
def test_the_hoop_stress_at_a_hole_is_howlands_within_3_percent():
    """The example as it is (20 spacings per radius, 320,012 nodes): within 3 % of Howland's
    3.03 (1.9 % low)."""
    from peripoint import verification

    run = verification.plate_with_hole(HOLE_EXAMPLE, 20)
    assert abs(run["error"]) < 0.03, run


def test_dynamic_fpm_on_a_curved_boundary_is_refused_naming_run_kind():
    """Explicit FPM dynamics on boundary nodes placed on a curved side grows (the condensed
    operator's complex eigenvalues): one line naming run.kind and the two ways out."""
    raw = copy.deepcopy(FPM_PLATE)
    raw["geometry"]["cut"] = [{"centre": [0.01, 0.005], "radius": 0.002}]
    with pytest.raises(
        CaseError,
        match=r"^run\.kind: FPM boundary nodes lie on a curved or slanted boundary .*run\.kind = 'static'.*\[\[pd_zone\]\]",
    ):
        model.build_engine(validate(raw))


RING_EXAMPLE = pathlib.Path(__file__).parent.parent / "examples" / "thick_ring_pressure_static.toml"


def test_the_thick_ring_example_under_pressure_gives_lames_stresses(tmp_path):
    """examples/thick_ring_pressure_static.toml (a pressure p on the bore: t = -p n on its
    boundary nodes): the hoop stress at the bore 5p/3 within 1.5 % (0.75 % low), at the rim 2p/3
    within 2 % (1.0 % low), the bore's radial displacement within 0.5 % (0.11 %). A pressure
    with the normal's sign turned, or on the rim's nodes too, misses each by far more."""
    import peripoint
    from peripoint.case import load_case

    summary = peripoint.run(load_case(RING_EXAMPLE), tmp_path / "ring", progress=False, quiet=True)
    p, a, b, E, nu = 1e6, 0.01, 0.02, 70e9, 0.3
    big_a = p * a * a / (b * b - a * a)
    big_b = big_a * b * b
    s = summary["boundary_node_stress"]
    assert math.isclose(s["max_tangential_Pa"], big_a + big_b / a**2, rel_tol=0.015), s
    assert math.isclose(math.hypot(*s["max_at_m"]), a, rel_tol=1e-3)
    assert math.isclose(s["min_tangential_Pa"], big_a + big_b / b**2, rel_tol=0.02), s
    assert math.isclose(math.hypot(*s["min_at_m"]), b, rel_tol=1e-3)
    u_bore = ((1 - nu) * big_a * a + (1 + nu) * big_b / a) / E
    assert math.isclose(summary["max_displacement_m"], u_bore, rel_tol=0.005)


def test_a_pressure_needs_boundary_normals_and_excludes_a_vector():
    """A pressure on the PD cells along a mesh group (no normal for them), and a traction with
    both a vector and a pressure, are one line each naming the key; on a PD edge a pressure is
    the body force -p n / h of its outer row."""
    mesh_case = {
        "geometry": {"mesh": str(pathlib.Path(__file__).parent / "data" / "rect_tri_m.msh")},
        "discretization": {"horizon_factor": 3.0},
        "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
        "time": {"steps": 1},
        "traction": [{"group": "left", "pressure": 1e6}],
    }
    with pytest.raises(
        CaseError, match=r"^traction\[0\]\.pressure: the PD cells along a mesh group have no boundary normal"
    ):
        model.build_engine(validate(mesh_case))
    raw = copy.deepcopy(PLATE)
    raw["traction"] = [{"edge": "top", "pressure": 2e6}]
    pressed = model._tractions(validate(raw), model.Grid(validate(raw)), np.ones(800, dtype=bool), None, None)
    raw["traction"] = [{"edge": "top", "value": [0.0, -2e6]}]
    pulled = model._tractions(validate(raw), model.Grid(validate(raw)), np.ones(800, dtype=bool), None, None)
    assert pressed[0].value == pulled[0].value and np.array_equal(pressed[0].nodes, pulled[0].nodes)
    raw["traction"] = [{"edge": "top", "pressure": 1e6, "value": [0.0, 1e6]}]
    with pytest.raises(
        CaseError, match=r"^traction\[0\]\.value: give a traction vector value = \[tx, ty\] or a pressure"
    ):
        validate(raw)
