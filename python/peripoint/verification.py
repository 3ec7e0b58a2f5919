"""Verification problems with analytic solutions, shared by the tests (small sizes) and the
benchmarks (convergence tables): the problem definitions live in one place.

- `timoshenko_cantilever`: plane-stress cantilever under an end shear load (Timoshenko &
  Goodier 1970, art. 21): FPM static solution against the exact displacement field.
- `centre_crack_plate`: a plate with a centre crack under remote tension; the stress
  intensity factor from the crack-opening displacement against the Feddersen (1966) formula
  K_I = sigma sqrt(pi a) sqrt(sec(pi a / W)) (Tada, Paris & Irwin, Stress Analysis of Cracks
  Handbook).
- `plate_with_hole`: the long plate with a central hole in tension of
  examples/plate_with_hole_static.toml at a given number of spacings per hole radius: the peak
  hoop stress over the remote stress against Howland's 3.03 (d/W = 0.1).
- `lame_annulus`: a thick ring under internal pressure (Lamé; Timoshenko & Goodier 1970,
  art. 28), a concave and a convex circular boundary with FPM nodes on them: the displacement
  and the hoop stress at the bore against the exact ones.
"""

from __future__ import annotations

import math

import numpy as np

from . import _core
from .model import ConstraintInput, FpmInput, SurfaceInput
from .runner import solve_static


def _grid(nx: int, ny: int, x0: float, x1: float, y0: float, y1: float):
    x = np.linspace(x0, x1, nx)
    y = np.linspace(y0, y1, ny)
    xx, yy = np.meshgrid(x, y)
    return np.column_stack([xx.ravel(), yy.ravel()]), x[1] - x[0], y[1] - y[0]


def _edge_faces(pos, h, tol, traction=None):
    """Faces (node, nx, ny, h_f, tx, ty, 0) on the four edges of a rectangular vertex grid."""
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    rows = []
    for i, (x, y) in enumerate(pos):
        for normal, on in (
            ((-1, 0), x < lo[0] + tol),
            ((1, 0), x > hi[0] - tol),
            ((0, -1), y < lo[1] + tol),
            ((0, 1), y > hi[1] - tol),
        ):
            if on:
                t = traction(i, normal) if traction else (0.0, 0.0)
                rows.append((i, *normal, h, *t, 0.0))
    return rows


def _face_array(faces) -> np.ndarray:
    """Face rows (node, n, h_f, t, rise[, fitted]) as the (K, 7) or (K, 8) array `FpmInput` takes."""
    a = np.array(faces, dtype=float)
    return a.reshape(-1, a.shape[-1] if a.ndim == 2 else 7)


def fpm_static(positions, spacing, faces, fixed, youngs, poisson, cloud_size=13, q=1.1, beta=0.25, cuts=()):
    """Solve an FPM elastostatic problem given explicit faces and fixed dofs {(node, comp): value};
    `cuts` are segments (x0, y0, x1, y1) clouds may not reach across."""
    groups = [
        ConstraintInput(np.array([node], dtype=np.uint32), comp, "displacement", float(v))
        for (node, comp), v in fixed.items()
    ]
    eng = _core.Simulation2D(
        np.ascontiguousarray(positions, dtype=float),
        np.full(len(positions), spacing * spacing),
        1.0,
        [],
        groups,
        fpm=FpmInput(
            youngs_modulus=youngs,
            poisson_ratio=poisson,
            plane="stress",
            cloud_size=cloud_size,
            q=q,
            beta=beta,
            spacing=spacing,
            cuts=[SurfaceInput("segment", tuple(c)) for c in cuts],
            faces=_face_array(faces),
            boundary="collocation",
        ),
    )
    u, residual = solve_static(eng, 2)
    eng.set_displacement(u)
    return eng, u, residual


def timoshenko_cantilever(
    cells_y: int, length=0.048, depth=0.012, load=1000.0, youngs=3.0e7, poisson=0.3, cloud_size=13
) -> dict:
    """Relative L2 displacement error of the FPM solution (exact displacements on x = 0, exact
    parabolic shear traction at x = L, free top and bottom). P is per unit thickness [N/m]."""
    cells_x = 4 * cells_y
    pos, h, _ = _grid(cells_x + 1, cells_y + 1, 0.0, length, -depth / 2, depth / 2)
    inertia = depth**3 / 12.0
    E, nu, P, L, D = youngs, poisson, load, length, depth

    def exact(x, y):
        ux = -P * y / (6 * E * inertia) * ((6 * L - 3 * x) * x + (2 + nu) * (y**2 - D**2 / 4))
        uy = (
            P
            / (6 * E * inertia)
            * (3 * nu * y**2 * (L - x) + (4 + 5 * nu) * D**2 * x / 4 + (3 * L - x) * x**2)
        )
        return np.column_stack([ux, uy])

    def traction(i, normal):
        if normal == (1, 0):  # t = sigma n at x = L: (s_xx, s_xy) = (0, P/(2I)(D^2/4 - y^2))
            y = pos[i, 1]
            return (0.0, P / (2 * inertia) * (D**2 / 4 - y**2))
        return (0.0, 0.0)

    ue = exact(pos[:, 0], pos[:, 1])
    left = np.nonzero(pos[:, 0] < 1e-9 * h)[0]
    fixed = {(int(i), c): ue[i, c] for i in left for c in (0, 1)}
    faces = _edge_faces(pos, h, 1e-9 * h, traction)
    _, u, residual = fpm_static(pos, h, faces, fixed, E, nu, cloud_size)
    err = math.sqrt(((u - ue) ** 2).sum() / (ue**2).sum())
    return {
        "cells_y": cells_y,
        "nodes": len(pos),
        "spacing_m": h,
        "error_l2": err,
        "residual": residual,
        "tip_deflection_m": float(u[np.argmin(np.hypot(pos[:, 0] - L, pos[:, 1])), 1]),
        "tip_deflection_exact_m": float(ue[np.argmin(np.hypot(pos[:, 0] - L, pos[:, 1])), 1]),
    }


def centre_crack_plate(
    cells_per_a: int,
    a=0.004,
    width=0.04,
    height=0.08,
    stress=1.0e6,
    youngs=65e9,
    poisson=1.0 / 3.0,
    cloud_size=13,
) -> dict:
    """K_I of a centre crack (length 2a) in a W x H plate under remote tension sigma on the top
    and bottom edges, from the crack-opening displacement (COD) of the nodes next to the faces.

    `K_fpm` fits the Griffith opening profile COD(x) = 4 K sqrt(a^2 - x^2) / (E sqrt(pi a))
    (plane stress) by least squares over |x| <= 0.6 a, where the discretisation error of the tip
    region matters least; `K_near_tip` is the classic displacement extrapolation of
    K(r) = (E/8) COD(r) sqrt(2 pi / r) to r = 0 over 1.2 h < r < 0.6 a, which converges more
    slowly with FPM (the tip region is too compliant under the visibility rule).
    The crack lies between two node rows and its tips between two node columns: a tip exactly
    on a node column makes the visibility of the clouds there ambiguous."""
    h = a / (cells_per_a + 0.5)
    nx = round(width / h)
    nx += nx % 2 + 1  # odd node count: a column on x = 0, the symmetry line
    ny = round(height / h)
    ny += 1 - ny % 2  # odd number of cells: node rows at y = +-h/2 around the crack
    pos, _, _ = _grid(nx, ny + 1, -(nx - 1) * h / 2, (nx - 1) * h / 2, -ny * h / 2, ny * h / 2)
    width = (nx - 1) * h
    crack = (-a, 0.0, a, 0.0)
    faces = _edge_faces(pos, h, 1e-9 * h, lambda i, n: (0.0, stress * n[1]) if n[1] != 0 else (0.0, 0.0))
    near = (np.abs(pos[:, 1]) < h) & (np.abs(pos[:, 0]) < a)
    for i in np.nonzero(near)[0]:
        n = (0.0, 1.0) if pos[i, 1] < 0 else (0.0, -1.0)  # out of the material, into the crack
        faces.append((int(i), *n, h, 0.0, 0.0, 0.0))
    centre = np.nonzero(np.abs(pos[:, 0]) < 1e-9 * h)[0]
    fixed = {(int(i), 0): 0.0 for i in centre}  # symmetry line x = 0: no rotation, no x drift
    fixed[(int(centre[np.argmax(pos[centre, 1])]), 1)] = 0.0  # y drift
    eng, u, residual = fpm_static(pos, h, faces, fixed, youngs, poisson, cloud_size, cuts=[crack])
    # Crack-face traction residual at the nodes on the faces (applied: zero).
    s = eng.stresses()
    face_nodes = np.nonzero(near)[0]
    face_residual = float(np.abs(s[face_nodes][:, [1, 2]]).max() / stress)
    # COD along the right half of the crack.
    upper = np.nonzero((np.abs(pos[:, 1] - h / 2) < 1e-9 * h) & (pos[:, 0] >= 0) & (pos[:, 0] < a))[0]
    lower = np.nonzero((np.abs(pos[:, 1] + h / 2) < 1e-9 * h) & (pos[:, 0] >= 0) & (pos[:, 0] < a))[0]
    upper, lower = upper[np.argsort(pos[upper, 0])], lower[np.argsort(pos[lower, 0])]
    r = a - pos[upper, 0]
    cod = u[upper, 1] - u[lower, 1]
    k_r = youngs / 8.0 * cod * np.sqrt(2 * np.pi / r)
    # Skip the node next to the tip (r = h/2), fit out to 0.6 a (at least two points).
    sel = (r > 1.2 * h) & (r < max(0.6 * a, 2.6 * h))
    _, k_tip = np.polyfit(r[sel], k_r[sel], 1)
    x = pos[upper, 0]
    mid = x <= 0.6 * a
    shape = np.sqrt(a * a - x[mid] ** 2)
    # COD = amplitude * shape, amplitude = 4 K / (E sqrt(pi a)).
    amplitude = np.linalg.lstsq(shape[:, None], cod[mid], rcond=None)[0][0]
    k0 = youngs / 4.0 * math.sqrt(math.pi * a) * float(amplitude)
    k_ref = stress * math.sqrt(math.pi * a) * math.sqrt(1 / math.cos(math.pi * a / width))
    return {
        "cells_per_a": cells_per_a,
        "nodes": len(pos),
        "spacing_m": h,
        "K_fpm": k0,
        "K_reference": k_ref,
        "K_error": k0 / k_ref - 1,
        "K_near_tip": float(k_tip),
        "K_near_tip_error": float(k_tip / k_ref - 1),
        "face_traction_residual": face_residual,
        "residual": residual,
    }


HOWLAND_D_OVER_W_0_1 = 3.03  # Howland 1930; Pilkey & Pilkey 2008, chart 4.1 (the Heywood fit: 3.032)


def plate_with_hole(case_file, radius_spacings: int, boundary: str = "on the circle") -> dict:
    """The plate of `case_file` (a long plate with one central hole, [[geometry.cut]], pulled on
    its top and bottom edges) solved with `radius_spacings` spacings per hole radius: the peak
    hoop stress on the hole's edge over the remote stress, and its error against Howland's
    factor. `boundary`: 'on the circle', the FPM boundary nodes on the hole's edge
    (`runner.boundary_node_stress`); or 'staircase', the clipped grid's nodes next to it with
    the circle's normals, the body without `model._fit_fpm_boundaries` (the hoop stress at
    those nodes, t . sigma t with the tangent of their normal)."""
    import tomllib

    from .case import validate
    from .model import Grid, boundary_faces, build_engine
    from .runner import boundary_node_stress

    with open(case_file, "rb") as f:
        raw = tomllib.load(f)
    radius = raw["geometry"]["cut"][0]["radius"]
    raw["discretization"]["spacing"] = radius / radius_spacings
    raw.setdefault("output", {})["vtu"] = False
    case = validate(raw)
    engine, grid, _ = build_engine(case, Grid(case) if boundary == "staircase" else None)
    u, residual = solve_static(engine, 2)
    engine.set_displacement(u)
    if boundary == "staircase":
        faces, labels = boundary_faces(grid, [])
        at_hole = faces[[lb == "boundary" for lb in labels]]
        s, n = engine.stresses()[at_hole[:, 0].astype(int)], at_hole[:, 1:3]
        hoop = s[:, 0] * n[:, 1] ** 2 + s[:, 1] * n[:, 0] ** 2 - 2.0 * s[:, 2] * n[:, 0] * n[:, 1]
        peak = {"max_tangential_Pa": hoop.max(), "min_tangential_Pa": hoop.min(), "nodes": len(hoop)}
    else:
        peak = boundary_node_stress(grid, engine.stresses())
    remote = case.traction[0].value[1]
    factor = float(peak["max_tangential_Pa"]) / remote
    return {
        "radius_spacings": radius_spacings,
        "nodes": grid.nodes,
        "hole_nodes": peak["nodes"],
        "factor": factor,
        "factor_reference": HOWLAND_D_OVER_W_0_1,
        "error": factor / HOWLAND_D_OVER_W_0_1 - 1.0,
        "least_hoop_over_remote": float(peak["min_tangential_Pa"]) / remote,
        "residual": residual,
    }


def ring_triangles(path, inner: float, outer: float, size: float, seed: int = 1):
    """Write an unstructured triangle mesh of the ring inner <= r <= outer (Abaqus .inp): points
    `size` apart on both circles and a grid of spacing 0.93 size jittered by +-0.2 size between
    them, triangulated (Delaunay) and the triangles whose centroid lies in the bore dropped."""
    import meshio
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    rims = []
    for r in (inner, outer):
        n = round(2 * np.pi * r / size)
        t = 2 * np.pi * np.arange(n) / n
        rims.append(np.column_stack([r * np.cos(t), r * np.sin(t)]))
    g = np.arange(-outer, outer + size, 0.93 * size)
    x, y = np.meshgrid(g, g)
    q = np.column_stack([x.ravel(), y.ravel()]) + rng.uniform(-0.2, 0.2, (x.size, 2)) * size
    r = np.hypot(q[:, 0], q[:, 1])
    p = np.vstack([*rims, q[(r > inner + 0.4 * size) & (r < outer - 0.4 * size)]])
    tri = Delaunay(p).simplices
    rc = np.hypot(*p[tri].mean(axis=1).T)
    tri = tri[(rc > inner) & (rc < outer)]
    meshio.Mesh(np.column_stack([p, np.zeros(len(p))]), [("triangle", tri)]).write(path, file_format="abaqus")


def lame_annulus(
    radius_spacings: int,
    inner=0.01,
    outer=0.02,
    pressure=1.0e6,
    youngs=70e9,
    poisson=0.3,
    body="grid",
    apart=True,
    cloud_size=None,
) -> dict:
    """A ring a <= r <= b under internal pressure p, plane stress, FPM nodes on both circles:
    sigma_rr = A - B / r^2, sigma_tt = A + B / r^2 with A = p a^2 / (b^2 - a^2),
    B = p a^2 b^2 / (b^2 - a^2), and u_r = ((1 - nu) A r + (1 + nu) B / r) / E. The body is the
    grid clipped to the ring (body = 'grid', `model.body_of`) or a triangle mesh of it
    ('triangles', `ring_triangles`, cells of side a / radius_spacings). Returns the relative L2
    error of the displacement over all nodes (on the mesh less its best rigid motion: the
    pressure on the polygon of the bore is balanced only to the discretisation's error, which
    the three held dofs turn into a rigid motion) and the largest relative error of the hoop
    stress at the bore's nodes. The rigid motion is held by the exact displacement of one node
    on the x axis and the y component of the one opposite. apart = False lets the boundary
    nodes into each other's clouds (their faces not marked `fitted`), for comparison;
    `cloud_size` replaces the case's default (13 on a grid, 20 on a mesh)."""
    import tempfile

    from .case import validate
    from .model import body_of, boundary_faces

    h = inner / radius_spacings
    raw = {
        "model": {"kind": "fpm"},
        "run": {"kind": "static"},
        "geometry": {"centre": [0.0, 0.0], "radius": outer, "cut": [{"centre": [0.0, 0.0], "radius": inner}]},
        "discretization": {"spacing": h, "centring": "vertex"},
        "material": {"E": youngs, "nu": poisson, "density": 1.0},
        "constraint": [
            {"x": [-outer, outer], "y": [-outer, outer], "component": "both", "displacement": 0.0}
        ],
    }
    with tempfile.TemporaryDirectory() as folder:
        if body == "triangles":
            path = f"{folder}/ring.inp"
            ring_triangles(path, inner, outer, h)
            raw["geometry"], raw["discretization"] = {"mesh": path}, {}
        if cloud_size is not None:
            raw["fpm"] = {"cloud_size": cloud_size}
        case = validate(raw)
        grid = body_of(case)
    p = grid.positions
    big_a = pressure * inner**2 / (outer**2 - inner**2)
    big_b = big_a * outer**2
    r = np.hypot(p[:, 0], p[:, 1])
    u_r = ((1 - poisson) * big_a * r + (1 + poisson) * big_b / r) / youngs
    exact = p / r[:, None] * u_r[:, None]
    faces, _ = boundary_faces(grid, [])
    bore = np.hypot(*grid.positions[faces[:, 0].astype(int)].T) < 0.5 * (inner + outer)
    faces[bore, 4:6] = -pressure * faces[bore, 1:3]  # t = -p n, n out of the ring into the bore
    if not apart:
        faces[:, 7] = 0.0
    k0 = int(np.argmin(np.hypot(p[:, 0] - 0.5 * (inner + outer), p[:, 1])))
    k1 = int(np.argmin(np.hypot(p[:, 0] + 0.5 * (inner + outer), p[:, 1])))
    fixed = {(k0, 0): exact[k0, 0], (k0, 1): exact[k0, 1], (k1, 1): exact[k1, 1]}
    eng, u, residual = fpm_static(p, grid.mean_spacing, faces, fixed, youngs, poisson, case.fpm.cloud_size)
    miss = u - exact
    if body == "triangles":
        rigid = np.zeros((2 * len(p), 3))
        rigid[0::2, 0], rigid[1::2, 1], rigid[0::2, 2], rigid[1::2, 2] = 1.0, 1.0, -p[:, 1], p[:, 0]
        miss = miss.ravel() - rigid @ np.linalg.lstsq(rigid, miss.ravel(), rcond=None)[0]
    err = math.sqrt((miss**2).sum() / (exact**2).sum())
    first = grid.nodes - len(grid.fitted)
    on_bore = np.nonzero(np.hypot(*p[first:].T) < 0.5 * (inner + outer))[0] + first
    s = eng.stresses()[on_bore]
    n = p[on_bore] / np.hypot(*p[on_bore].T)[:, None]
    hoop = s[:, 0] * n[:, 1] ** 2 + s[:, 1] * n[:, 0] ** 2 - 2 * s[:, 2] * n[:, 0] * n[:, 1]
    hoop_exact = big_a + big_b / inner**2
    return {
        "radius_spacings": radius_spacings,
        "nodes": grid.nodes,
        "error_l2": err,
        "hoop_error": float(np.abs(hoop / hoop_exact - 1).max()),
        "residual": residual,
    }
