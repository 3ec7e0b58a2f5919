"""Bodies from meshes (`[geometry] mesh`): one node per cell at its centroid with the cell's
area x thickness (volume in 3D); physical groups as node sets; tractions on boundary groups as
b = t L / A; the same answers as the grid where the mesh's cells are the grid's cells; bad
meshes as one line naming the key."""

import copy
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import EXAMPLES, ROOT
from peripoint import crack, mesh, model
from peripoint.case import load_case, validate
from peripoint.errors import CaseError
from peripoint.picture import damage_raster

DATA = ROOT / "tests" / "data"
THICKNESS = 2e-3
MATERIAL = {"E": 65e9, "density": 2235.0, "G0": 204.0}


def _mesh_case(name, **extra):
    raw = {
        "geometry": {"mesh": str(DATA / name), "thickness": THICKNESS},
        "discretization": {"horizon_factor": 3.0},
        "material": dict(MATERIAL),
        "time": {"steps": 3},
    }
    raw.update(extra)
    return raw


def test_a_triangle_mesh_of_a_rectangle_has_its_area_and_the_grids_mass():
    """The rule: a node per triangle, at its centroid, volume = area x thickness. The areas of a
    mesh tiling the rectangle sum to its area (exact up to the rounding of each cell's shoelace
    sum: 484 cells, relative 1e-12 is some 50 times the worst case 484 x 4 eps); every centroid
    lies inside the rectangle (and inside its own triangle); the mass is the grid's."""
    case = validate(_mesh_case("rect_tri_m.msh"))
    body = model.body_of(case)
    assert isinstance(body, model.MeshBody) and body.dim == 2 and body.nodes == 484
    area = 0.02 * 0.01
    assert abs(body.volumes.sum() - area * THICKNESS) <= 1e-12 * area * THICKNESS
    x, y = body.positions.T
    assert (x > 0).all() and (x < 0.02).all() and (y > 0).all() and (y < 0.01).all()
    m = case.geometry.mesh_body
    for c, p in zip(m.corners, body.positions):  # barycentric coordinates all positive
        a, b, d = m.points[c, :2]
        lam = np.linalg.solve(np.column_stack([b - a, d - a]), p - a)
        assert lam.min() > 0 and lam.sum() < 1
    grid_raw = {
        "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01], "thickness": THICKNESS},
        "discretization": {"spacing": 5e-4, "horizon_factor": 3.0},
        "material": dict(MATERIAL),
        "time": {"steps": 3},
    }
    grid = model.Grid(validate(grid_raw))
    density = MATERIAL["density"]
    assert (
        abs(density * body.volumes.sum() - density * grid.volumes.sum()) <= 1e-12 * density * area * THICKNESS
    )
    # The mean cell size: sqrt of the mean area.
    assert body.mean_spacing == pytest.approx(np.sqrt(area / 484), rel=1e-12)


def test_geometry_scale_takes_a_mesh_drawn_in_mm_to_the_same_nodes():
    """rect_tri_mm.msh is rect_tri_m.msh in mm (tests/data/make_meshes.py): with scale = 1e-3
    it gives the same nodes and volumes, to the rounding of x 1e-3 (a few ulps)."""
    in_m = model.body_of(validate(_mesh_case("rect_tri_m.msh")))
    raw = _mesh_case("rect_tri_mm.msh")
    raw["geometry"]["scale"] = 1e-3
    in_mm = model.body_of(validate(raw))
    np.testing.assert_allclose(in_mm.positions, in_m.positions, rtol=0, atol=1e-15 * 0.02)
    np.testing.assert_allclose(in_mm.volumes, in_m.volumes, rtol=1e-13)
    # Unscaled, the mm mesh's cells are a thousand times too large for a horizon in m.
    raw["geometry"]["scale"] = 1.0
    raw["discretization"] = {"horizon": 2e-3}
    with pytest.raises(
        CaseError, match=r"^geometry\.scale: .*check geometry\.scale \(1e-3 for a mesh drawn in mm\)"
    ):
        validate(raw)


def _sorted(body, spacing):
    """Node order by position (x, then y, then z; to a millionth of the spacing, as centroids
    carry round-off), to compare a mesh's cells with a grid's."""
    return np.lexsort(np.rint(body.positions / (1e-6 * spacing)).T[::-1])


def _run(case, steps):
    engine, body, _ = model.build_engine(case)
    engine.run(steps)
    return body, engine.displacement()


@pytest.mark.parametrize("dim", [2, 3])
def test_a_structured_mesh_is_the_grid_and_gives_its_answer(dim):
    """A mesh of the grid's own cells (structured quads of 0.5 mm, hexes of 1 mm) has the grid's
    nodes and volumes, and a traction on its boundary group 'right' is b = t L / A = t h / h^2
    = t / h, the grid's on edge 'right'; 'left' holds the first column as the grid's edge does.
    So the runs are the same problem in another node order: after N steps the displacements
    agree to round-off (sums of the same terms in another order, relative ~ N x family x eps
    ~ 1e-12), asserted at 1e-9 of the largest, while the load moved the end by ~1e-7 m."""
    steps = 40
    if dim == 2:
        mesh_raw = _mesh_case("bar_quad.msh")
        grid_geometry = {"x": [0.0, 0.02], "y": [0.0, 0.005], "thickness": THICKNESS}
        spacing, value = 5e-4, [2e6, 0.0]
    else:
        mesh_raw = _mesh_case("box_hex.msh")
        del mesh_raw["geometry"]["thickness"]
        grid_geometry = {"x": [0.0, 0.01], "y": [0.0, 0.005], "z": [0.0, 0.002]}
        spacing, value = 1e-3, [2e6, 0.0, 0.0]
    mesh_raw.update(
        traction=[{"group": "right", "value": value}],
        constraint=[{"group": "left", "displacement": 0.0}],
        time={"steps": steps},
    )
    grid_raw = copy.deepcopy(mesh_raw)
    grid_raw["geometry"] = grid_geometry
    grid_raw["discretization"] = {"spacing": spacing, "horizon_factor": 3.0}
    grid_raw["traction"] = [{"edge": "right", "value": value}]
    grid_raw["constraint"] = [{"edge": "left", "displacement": 0.0}]
    mesh_body, u_mesh = _run(validate(mesh_raw), steps)
    grid, u_grid = _run(validate(grid_raw), steps)
    a, b = _sorted(mesh_body, spacing), _sorted(grid, spacing)
    np.testing.assert_allclose(mesh_body.positions[a], grid.positions[b], rtol=0, atol=1e-12 * spacing)
    np.testing.assert_allclose(mesh_body.volumes[a], grid.volumes[b], rtol=1e-12)
    assert mesh_body.mean_spacing == pytest.approx(spacing, rel=1e-12)
    scale = np.abs(u_grid).max()
    assert scale > 1e-9  # the load did move the bar
    np.testing.assert_allclose(u_mesh[a], u_grid[b], rtol=0, atol=1e-9 * scale)


def test_an_abaqus_inp_reads_with_its_element_and_node_sets():
    """Two 1 mm quads (tests/data/two_quads.inp): two nodes at the cell centres with 1 mm^2 x
    thickness each; the *ELSET 'strip' is both cells, the *NSET 'right' the cell with a side in
    it, and a traction on it acts on that side: b = t L / A = t / 1 mm."""
    raw = _mesh_case("two_quads.inp", discretization={"horizon": 2.5e-3})
    raw["traction"] = [{"group": "right", "value": [1e6, 0.0]}]
    case = validate(raw)
    body = model.body_of(case)
    np.testing.assert_allclose(body.positions, [[5e-4, 5e-4], [1.5e-3, 5e-4]], rtol=0, atol=1e-18)
    np.testing.assert_allclose(body.volumes, [1e-6 * THICKNESS] * 2, rtol=1e-12)
    m = case.geometry.mesh_body
    assert mesh.group_cells(m, "strip").tolist() == [0, 1]
    assert mesh.group_cells(m, "right").tolist() == [1]
    cells, factor = body.boundary_load("traction[0]", "right")
    assert cells.tolist() == [1] and factor == pytest.approx([1e3], rel=1e-12)


def _message(raw) -> str:
    with pytest.raises(CaseError) as err:
        validate(raw)
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def _degenerate(tmp_path):
    import meshio

    points = np.array([[0, 0, 0], [1e-3, 0, 0], [1e-3, 1e-3, 0], [0, 1e-3, 0], [2e-3, 0, 0]], dtype=float)
    cells = [("triangle", np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4]]))]  # the last on a line
    path = tmp_path / "flat.msh"
    meshio.write(path, meshio.Mesh(points, cells), file_format="gmsh22", binary=False)
    return path


def _lines_only(tmp_path):
    import meshio

    path = tmp_path / "lines.msh"
    points = np.array([[0, 0, 0], [1e-3, 0, 0]], dtype=float)
    meshio.write(
        path, meshio.Mesh(points, [("line", np.array([[0, 1]]))]), file_format="gmsh22", binary=False
    )
    return path


def _garbage(tmp_path):
    path = tmp_path / "garbage.msh"
    path.write_text("this is no mesh\n")
    return path


BAD_MESHES = [
    # (edit of the raw case, or a function of tmp_path giving the mesh file; the message's start, a part of it)
    (
        {"geometry": {"mesh": "/nonexistent/specimen.msh"}},
        "geometry.mesh: cannot read '/nonexistent/specimen.msh': No such file or directory",
        "relative path is taken from the case file's folder",
    ),
    (_garbage, "geometry.mesh: cannot read ", "give a gmsh .msh or Abaqus .inp file"),
    (
        {"geometry": {"mesh": str(DATA / "make_meshes.py")}},
        "geometry.mesh: ",
        "is not a gmsh .msh or Abaqus .inp file",
    ),
    (_lines_only, "geometry.mesh: ", "holds no cells of area or volume"),
    (
        _degenerate,
        "geometry.mesh: ",
        "1 cell(s) of no area, e.g. cell 2 (triangle at (0.001, 0) m), whose corners lie on a line; remove them or remesh",
    ),
    (
        {"constraint": [{"group": "pins", "displacement": 0.0}]},
        "constraint[0].group: no physical group 'pins' in the mesh; it has 'left', 'plate'",
        "",
    ),
    (
        {"discretization": {"horizon": 1.0}},
        "geometry.scale: the mesh's mean cell size is 0.0006428 m (at scale 1), 1.56e+03 of them in the horizon 1 m, outside (1, 20]; check geometry.scale (1e-3 for a mesh drawn in mm) or discretization.horizon",
        "",
    ),
    (
        {"geometry": {"x": [0.0, 0.02]}},
        "geometry.mesh: give either a mesh or shape keys (x), not both: a mesh body is its cells",
        "",
    ),
    (
        {"discretization": {"spacing": 5e-4}},
        "discretization.spacing: a mesh body's nodes are its cells (geometry.mesh); remove the key",
        "",
    ),
    (
        {"constraint": [{"edge": "left", "displacement": 0.0}]},
        "constraint[0].edge: a mesh body has no rows of nodes at an edge; name a physical group",
        "",
    ),
    (
        {"traction": [{"y": [0.0, 0.001], "value": [1e6, 0.0]}]},
        'traction[0]: on a mesh body a traction acts on a physical group of boundary sides; give group = "NAME"',
        "",
    ),
    (
        {"traction": [{"group": "plate", "value": [1e6, 0.0]}]},
        "traction[0].group: 'plate' holds no lines of the boundary; a traction acts on a group of boundary lines",
        "",
    ),
    (
        {"traction": [{"group": "left", "edge": "left", "value": [1e6, 0.0]}]},
        "traction[0].group: give either a group or an edge and rectangle (x, y), not both",
        "",
    ),
    (
        {"notch": [{"start": [0.01, 0.005], "end": [0.03, 0.005]}]},
        "notch[0]: reaches outside the body at (0.02, 0.005) m; keep the notch within the body",
        "",
    ),
]


@pytest.mark.parametrize(
    "edit,start,part", BAD_MESHES, ids=[b[1].split(":")[0] + f"-{k}" for k, b in enumerate(BAD_MESHES)]
)
def test_a_bad_mesh_is_one_line_naming_the_key_and_the_fix(edit, start, part, tmp_path):
    raw = _mesh_case("rect_tri_m.msh")
    if callable(edit):
        raw["geometry"]["mesh"] = str(edit(tmp_path))
    else:
        for section, value in edit.items():  # geometry keys join the mesh's; a section is replaced
            raw[section] = {**raw["geometry"], **value} if section == "geometry" else value
    msg = _message(raw)
    assert msg.startswith(start), msg
    assert part in msg, msg


def test_a_group_on_a_grid_body_is_refused():
    raw = {
        "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01]},
        "discretization": {"spacing": 1e-3, "horizon_factor": 3.0},
        "material": dict(MATERIAL),
        "time": {"steps": 3},
        "no_fail": [{"group": "left"}],
    }
    assert _message(raw) == (
        "no_fail[0].group: physical groups name parts of a mesh body (geometry.mesh); give edge or x, y"
    )


def test_the_cli_refuses_a_missing_mesh_in_one_line_with_status_2(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(
        '[geometry]\nmesh = "specimen.msh"\n[discretization]\nhorizon_factor = 3.0\n'
        "[material]\nE = 65e9\ndensity = 2235.0\nG0 = 204.0\n[time]\nsteps = 3\n"
    )
    r = subprocess.run(
        [sys.executable, "-m", "peripoint.cli", "run", str(case)], capture_output=True, text=True
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    # The path is the case file's folder's: relative meshes are found beside the case.
    assert len(lines) == 1 and lines[0].startswith(
        f"peripoint: error: geometry.mesh: cannot read '{tmp_path / 'specimen.msh'}'"
    ), r.stderr


def test_the_resolved_case_names_the_mesh_by_its_absolute_path():
    """So that case.resolved.toml and a checkpoint's case find the mesh from anywhere."""
    case = load_case(EXAMPLES / "compact_tension" / "ct_pd.toml")
    assert case.geometry.mesh == str((EXAMPLES / "compact_tension" / "ct.msh").absolute())


def test_damage_png_of_scattered_nodes_is_a_raster_of_the_nearest_node():
    """Cell centroids lie on no lattice: damage_raster falls back to pixels of half the mean
    size, each the nearest node's damage; pixels at a node show that node's value, and the
    picture is a few pixels per node, not one per distinct coordinate."""
    body = model.body_of(validate(_mesh_case("rect_tri_m.msh")))
    damage = np.linspace(0.0, 1.0, body.nodes)
    img, (x0, y0), (dx, dy) = damage_raster(body.positions, damage, body.mean_spacing)
    assert dx == dy == pytest.approx(0.5 * body.mean_spacing)
    assert img.size <= 16 * body.nodes and np.isfinite(img).mean() > 0.95
    # The nearest pixel centre of each node lies within dx / sqrt(2) of it, closer than the
    # node's nearest neighbour (> 0.5 h here), so it shows that node's damage in most cases.
    ix = np.minimum(np.rint((body.positions[:, 0] - x0) / dx).astype(int), img.shape[1] - 1)
    iy = (
        img.shape[0] - 1 - np.minimum(np.rint((body.positions[:, 1] - y0) / dy).astype(int), img.shape[0] - 1)
    )
    assert np.mean(img[iy, ix] == damage) > 0.8


def test_the_compact_tension_crack_runs_along_the_ligament(tmp_path):
    """The example's C(T) specimen on the coarse mesh (tests/data/ct_coarse.msh: ct.geo at
    lc = 3 mm, mean cell size 1.76 mm): loaded symmetrically about y = 0 by its pins, the crack
    leaves the notch tip (x = 25 mm) along the ligament and its nodes stay within two mean cell
    sizes of the symmetry line, while reaching at least half-way to the back face (x = 50 mm).
    Two sizes: the centroids next to a straight crack lie up to about one size off it, on
    either side, on an unstructured mesh."""
    case = load_case(
        EXAMPLES / "compact_tension" / "ct_pd.toml",
        **{"geometry.mesh": str(DATA / "ct_coarse.msh"), "time.end": 100e-6},
    )
    engine, body, derived = model.build_engine(case)
    engine.run(derived["steps"])
    h = body.mean_spacing
    state = crack.analyse(
        body.positions,
        engine.damage(),
        0.35,
        h,
        [s for n in case.notch for s in n.segments],
        2 * derived["horizon_m"],
    )
    nodes = body.positions[state.crack_nodes]
    assert len(nodes) > 5
    assert np.abs(nodes[:, 1]).max() <= 2 * h, np.abs(nodes[:, 1]).max() / h
    assert nodes[:, 0].min() < 0.025 + 3 * h and nodes[:, 0].max() > 0.0375


# --- FPM on 2D meshes: boundary nodes on the boundary sides (model._fit_mesh_boundary) ---------
def _fpm_mesh_case(name, **extra):
    raw = {
        "model": {"kind": "fpm"},
        "run": {"kind": "static"},
        "geometry": {"mesh": str(DATA / name), "thickness": THICKNESS},
        "discretization": {},
        "material": {"E": 70e9, "nu": 0.3, "density": 2700.0},
    }
    raw.update(extra)
    return validate(raw)


def test_an_fpm_bar_meshed_in_quads_carries_a_uniform_stress_to_rounding(tmp_path):
    """bar_quad.msh (20 x 5 mm, 0.5 mm quads) pulled by 10 MPa on its group 'right' and held in
    x on 'left': one boundary node at the midpoint of every boundary side (100), the quads'
    centroids kept (half a cell in, FITTED_GAP), the volume the mesh's, the default cloud of a
    mesh (20); the uniform stress, which the quadratic basis holds exactly, to 1e-10. A
    constraint on 'left' holds the boundary nodes on it, not the cells along it (those, held
    too, would clamp a layer half a cell deep and give a non-uniform field)."""
    case = _fpm_mesh_case(
        "bar_quad.msh",
        traction=[{"group": "right", "value": [10e6, 0.0]}],
        constraint=[
            {"group": "left", "component": "x", "displacement": 0.0},
            {"x": [0.0, 0.0], "y": [0.0, 3e-4], "component": "y", "displacement": 0.0},
        ],
        output={"vtu": False},
    )
    assert case.fpm.cloud_size == 20
    body = model.body_of(case)
    assert len(body.fitted) == 100 and body.nodes == 500
    assert np.isclose(body.volumes.sum(), body.mesh.measures.sum() * THICKNESS, rtol=1e-12)
    left = body.group_nodes("constraint[0]", "left")
    assert len(left) == 10 and (body.positions[left, 0] == 0).all()
    import peripoint

    summary = peripoint.run(case, tmp_path / "bar", progress=False, quiet=True)
    assert summary["status"] == "complete" and summary["boundary_node_stress"]["nodes"] == 100
    engine, _, _ = model.build_engine(case, body)
    from peripoint.runner import solve_static

    u, _ = solve_static(engine, 2)
    engine.set_displacement(u)
    s = engine.stresses()
    assert np.abs(s[:, 0] / 10e6 - 1).max() < 1e-10 and np.abs(s[:, 1:]).max() < 1e-10 * 10e6


def test_fpm_rows_on_a_triangle_mesh_are_exact_for_quadratic_fields():
    """rect_tri_m.msh (unstructured triangles, 1 mm): every FPM row away from the boundary (no
    face) gives the exact Navier force of a quadratic field, to 1e-9 of it; the boundary nodes'
    normals are the sides' (unit, outward: away from their cell's centroid)."""
    case = _fpm_mesh_case("rect_tri_m.msh", constraint=[{"group": "left", "displacement": 0.0}])
    body = model.body_of(case)
    engine, _, _ = model.build_engine(case, body)
    faces, _ = model.boundary_faces(body, [])
    p = body.positions
    rows = ~np.isin(np.arange(body.nodes), faces[:, 0].astype(int))
    assert rows.sum() > 300 and len(body.fitted) == len(faces)
    lo, hi = p.min(axis=0), p.max(axis=0)
    n = body.fitted.normals
    first = body.nodes - len(n)
    outward = np.where(np.abs(p[first:, 0] - lo[0]) < 1e-9, -1, 0)  # the left side's normal is -x
    assert np.allclose(n[outward == -1], [-1.0, 0.0])
    a = 1e-3
    u = np.column_stack([a * p[:, 0] ** 2, a * p[:, 0] * p[:, 1]])
    nu, E = case.material.nu, case.material.E
    c11, c12, c66 = E / (1 - nu**2), nu * E / (1 - nu**2), E / (2 * (1 + nu))
    exact = np.array([c11 * 2 * a + (c12 + c66) * a, 0.0])
    f = engine.internal_force(u)
    assert np.abs(f[rows] - exact).max() < 1e-9 * np.abs(exact).max()
    assert hi[0] > 0.0199


def test_the_lame_ring_on_a_triangle_mesh_converges():
    """The Lamé ring (`verification.lame_annulus`) on unstructured triangles (Delaunay, cells of
    a / 10 and a / 20): the L2 error of the displacement (less its rigid motion) 1.5 % and
    0.45 % (order 1.8), the hoop stress at the bore 6.0 % and 1.9 %; bounds twice those. With
    13-node clouds, the 2D default off meshes, the errors are 3.9 % and 2.0 %: why a mesh's
    default is 20."""
    from peripoint import verification

    coarse, fine = (verification.lame_annulus(n, body="triangles") for n in (10, 20))
    assert coarse["error_l2"] < 0.03 and fine["error_l2"] < 0.009, (coarse, fine)
    assert coarse["hoop_error"] < 0.12 and fine["hoop_error"] < 0.04, (coarse, fine)
    assert math.log2(coarse["error_l2"] / fine["error_l2"]) > 1.4


def test_fpm_on_a_mesh_is_static_and_2d_so_far():
    """A dynamic FPM or coupled run on a mesh (boundary nodes on its sides) is refused naming
    run.kind; FPM on a 3D mesh naming model.kind."""
    for extra in (
        {"model": {"kind": "fpm"}},
        {"model": {"kind": "coupled"}, "pd_zone": [{"x": [0.0, 0.01]}]},
    ):
        with pytest.raises(
            CaseError, match=r"^run\.kind: FPM boundary nodes lie on .* a mesh's boundary .*'static'"
        ):
            model.build_engine(validate(_mesh_case("rect_tri_m.msh", **extra)))
    raw = _mesh_case("box_hex.msh", model={"kind": "fpm"})
    raw["geometry"].pop("thickness")
    with pytest.raises(CaseError, match=r"^model\.kind: 'fpm' takes 2D meshes so far"):
        validate(raw)
