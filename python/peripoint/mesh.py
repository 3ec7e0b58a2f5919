"""Bodies read from a mesh (`[geometry] mesh = "file.msh"`: gmsh, or Abaqus .inp), through meshio.

The rule: each cell of the body's dimension (triangles and quads in 2D; tetrahedra, hexahedra
and wedges in 3D) is one PD node at the cell's centroid, with the cell's area x thickness (2D)
or volume (3D) as its volume: the sphere-mesh discretisation Peridigm builds from an Exodus
mesh (Parks et al., Peridigm Users' Guide, SAND2012-7800, "mesh input": one sphere element per
cell, at its centroid, with the cell's volume). Cells of lower dimension (lines in 2D, faces in
3D, points) give no node: they carry the physical groups that name boundaries.

The mean cell size is h = sqrt(mean cell area) in 2D and cbrt(mean cell volume) in 3D, the side
of the square (cube) of the same measure; it is the mesh body's `spacing` (for the horizon
factor and the engine's partial-volume rule), as dx is a grid's. On a mesh of squares of side
dx it is dx.

Node sets of a physical group (a gmsh physical group, an Abaqus *ELSET or *NSET) are, by
`group_cells`:
- a group of cells of the body's dimension: those cells;
- a group of lower-dimensional elements (boundary lines in 2D, faces in 3D, points): the cells
  that hold all the corner vertices of one of its elements (a boundary line's cell is the one
  cell that has that line as a side; a point's are the cells around it);
- a node set (Abaqus *NSET): the cells one of whose sides (faces in 3D) has all its vertices in
  the set.
A traction on a group acts on its boundary sides (`boundary_measure`): the group's elements, or
for a node set the boundary sides with all vertices in it.

Higher-order cells (triangle6, tetra10, ...) are read by their corner vertices: straight sides.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import os
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np

# Corner vertices of each cell type meshio reads (the VTK order: the corners come first).
_CORNERS = {
    "vertex": 1,
    "line": 2,
    "line3": 2,
    "triangle": 3,
    "triangle6": 3,
    "triangle7": 3,
    "quad": 4,
    "quad8": 4,
    "quad9": 4,
    "tetra": 4,
    "tetra10": 4,
    "hexahedron": 8,
    "hexahedron20": 8,
    "hexahedron27": 8,
    "wedge": 6,
    "wedge15": 6,
    "wedge18": 6,
}
_DIMENSION = {
    "vertex": 0,
    "line": 1,
    "line3": 1,
    "triangle": 2,
    "triangle6": 2,
    "triangle7": 2,
    "quad": 2,
    "quad8": 2,
    "quad9": 2,
    "tetra": 3,
    "tetra10": 3,
    "hexahedron": 3,
    "hexahedron20": 3,
    "hexahedron27": 3,
    "wedge": 3,
    "wedge15": 3,
    "wedge18": 3,
}
# The sides of each cell shape (its corners in VTK order): edges in 2D, faces in 3D, each face
# ordered so that every edge is walked once each way (a closed, consistently oriented surface:
# the divergence-theorem volume below needs it).
_SIDES = {
    3: [(0, 1), (1, 2), (2, 0)],
    4: [(0, 1), (1, 2), (2, 3), (3, 0)],
}
_FACES = {
    "tetra": [(0, 2, 1), (0, 1, 3), (1, 2, 3), (0, 3, 2)],
    "hexahedron": [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
    "wedge": [(0, 2, 1), (3, 4, 5), (0, 1, 4, 3), (1, 2, 5, 4), (2, 0, 3, 5)],
}
SUFFIXES = (".msh", ".inp")
# A cell whose measure is below this fraction of the mean is degenerate (its corners on a line
# or a plane to round-off): it would be a node of no mass, whose step the integrator cannot take.
DEGENERATE = 1e-9


class MeshError(ValueError):
    """A mesh that cannot be a body: the message (one line) names what is wrong and the fix."""


@dataclass
class Mesh:
    """The cells of a body read from a mesh file (lengths already scaled to m)."""

    dim: int
    points: np.ndarray  # (P, 3) mesh vertices [m]
    centroids: np.ndarray  # (N, dim) one node per cell [m]
    measures: np.ndarray  # (N,) cell areas (2D) [m^2] or volumes (3D) [m^3]
    corners: list[np.ndarray]  # per cell, its corner vertex indices
    kinds: list[str]  # per cell, its shape ('triangle', 'quad', 'tetra', 'hexahedron', 'wedge')
    groups: dict[str, list[np.ndarray]] = field(default_factory=dict)  # name -> corner lists of its elements
    cell_groups: dict[str, np.ndarray] = field(default_factory=dict)  # name -> cell indices
    node_sets: dict[str, np.ndarray] = field(default_factory=dict)  # name -> vertex indices

    @property
    def size(self) -> float:
        """The mean cell size: sqrt of the mean area (2D), cbrt of the mean volume (3D)."""
        mean = float(self.measures.mean())
        return math.sqrt(mean) if self.dim == 2 else math.cbrt(mean)

    @property
    def names(self) -> list[str]:
        return sorted({*self.groups, *self.cell_groups, *self.node_sets})

    def outline(self):
        """2D: the body as one shapely geometry, the union of its cells."""
        import shapely

        polygons = [shapely.Polygon(self.points[c, :2]) for c in self.corners]
        return shapely.union_all(polygons)


@cache
def _read_cached(path: str, stamp: tuple, scale: float) -> Mesh:
    return _build(path, scale)


def read(path: str | Path, scale: float = 1.0) -> Mesh:
    """The mesh at `path` (absolute), its lengths times `scale`; `MeshError` when it is no body.
    Read once per file version: the case validates and builds from the same Mesh."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise MeshError(
            f"{str(path)!r} is not a gmsh .msh or Abaqus .inp file; export the mesh in one of them"
        )
    try:
        st = os.stat(path)
    except OSError as e:
        raise MeshError(
            f"cannot read {str(path)!r}: {e.strerror} (a relative path is taken from the case file's folder)"
        ) from None
    return _read_cached(str(path), (st.st_mtime_ns, st.st_size), float(scale))


def _build(path: str, scale: float) -> Mesh:
    import meshio

    said = io.StringIO()
    try:
        # meshio prints what it tried and exits (SystemExit) when no reader takes the file;
        # both are caught, so that the message is one line.
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            m = meshio.read(path)
    except (Exception, SystemExit) as e:  # meshio raises many kinds (ReadError, ValueError, ...)
        why = " ".join((str(e) if not isinstance(e, SystemExit) else said.getvalue()).split())[:160]
        why = why or type(e).__name__
        raise MeshError(
            f"cannot read {path!r} as a mesh ({why}); give a gmsh .msh or Abaqus .inp file"
        ) from None
    points = np.asarray(m.points, dtype=float)
    if points.ndim != 2 or not len(points) or not np.isfinite(points).all():
        raise MeshError(f"{path!r} has no vertices or vertices that are not finite numbers; check the file")
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    points = points * scale
    blocks = [(b.type, np.asarray(b.data, dtype=np.int64)) for b in m.cells]
    dims = [_DIMENSION[t] for t, d in blocks if t in _DIMENSION and len(d)]
    dim = max(dims, default=-1)
    if dim < 2:
        raise MeshError(
            f"{path!r} holds no cells of area or volume (triangles, quads, tetrahedra, hexahedra, wedges); "
            "mesh the surface or volume, and give it a physical group (gmsh saves only the elements of "
            "physical groups when there are any)"
        )
    if any(int(d.max()) >= len(points) or int(d.min()) < 0 for _, d in blocks if len(d)):
        raise MeshError(f"{path!r}: a cell refers to a vertex that is not in the file; check the file")
    corners, kinds, first = [], [], {}
    for b, (t, d) in enumerate(blocks):
        if _DIMENSION.get(t) == dim:
            first[b] = len(corners)
            shape = t.rstrip("0123456789")
            corners += list(d[:, : _CORNERS[t]])
            kinds += [shape] * len(d)
    if dim == 2 and np.ptp(points[np.unique(np.concatenate(corners)), 2]) > 1e-9 * np.ptp(points[:, :2]):
        raise MeshError(f"{path!r}: a 2D mesh must lie in a plane z = constant; flatten it or mesh a volume")
    centroids, measures = _centroids(points, corners, kinds, dim)
    tiny = np.flatnonzero(~(measures > DEGENERATE * measures.mean()))
    if tiny.size:
        c = tiny[0]
        at = ", ".join(f"{v:.4g}" for v in centroids[c])
        raise MeshError(
            f"{path!r}: {tiny.size} cell(s) of no {'area' if dim == 2 else 'volume'}, e.g. cell {c} "
            f"({kinds[c]} at ({at}) m), whose corners lie on a {'line' if dim == 2 else 'plane'}; "
            "remove them or remesh (gmsh: Mesh > Optimize)"
        )
    mesh = Mesh(dim, points, centroids, measures, corners, kinds)
    for name, per_block in (m.cell_sets or {}).items():
        if name.startswith("gmsh:"):
            continue  # gmsh:bounding_entities, meshio's bookkeeping
        cells, elements = [], []
        for b, index in enumerate(per_block):
            if index is None or not len(index):
                continue
            t, d = blocks[b]
            if b in first:
                cells.append(first[b] + np.asarray(index, dtype=np.int64))
            elif t in _CORNERS:
                elements += list(d[np.asarray(index, dtype=np.int64), : _CORNERS[t]])
        if cells:
            mesh.cell_groups[name] = np.unique(np.concatenate(cells))
        if elements:
            mesh.groups[name] = elements
    for name, vertices in (m.point_sets or {}).items():
        mesh.node_sets[name] = np.unique(np.asarray(vertices, dtype=np.int64))
    return mesh


def _centroids(points, corners, kinds, dim):
    """Each cell's centroid and area (2D: the shoelace formula over its polygon) or volume (3D:
    the divergence theorem over its faces, each split into triangles from its first corner, as
    tetrahedra from the cell's vertex mean). Exact for cells with plane faces."""
    n = len(corners)
    centroids, measures = np.empty((n, dim)), np.empty(n)
    for shape in sorted(set(kinds)):
        rows = np.array([i for i, k in enumerate(kinds) if k == shape])
        c = np.stack([corners[i] for i in rows])
        p = points[c]  # (cells, corners, 3)
        if dim == 2:
            x, y = p[..., 0], p[..., 1]
            xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
            cross = x * yn - xn * y
            area = 0.5 * cross.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                cx = ((x + xn) * cross).sum(axis=1) / (6.0 * area)
                cy = ((y + yn) * cross).sum(axis=1) / (6.0 * area)
            centroids[rows] = np.column_stack([cx, cy])
            measures[rows] = np.abs(area)
        else:
            mid = p.mean(axis=1)
            volume = np.zeros(len(rows))
            moment = np.zeros((len(rows), 3))
            for face in _FACES[shape]:
                for a, b in itertools.pairwise(face[1:]):
                    u, v, w = p[:, face[0]] - mid, p[:, a] - mid, p[:, b] - mid
                    tet = np.einsum("ij,ij->i", u, np.cross(v, w)) / 6.0
                    volume += tet
                    moment += tet[:, None] * (mid + p[:, face[0]] + p[:, a] + p[:, b]) / 4.0
            with np.errstate(invalid="ignore", divide="ignore"):
                centroids[rows] = moment / volume[:, None]
            measures[rows] = np.abs(volume)
    # A degenerate cell (refused by `read`) is placed at its vertex mean, for the message.
    flat = ~np.isfinite(centroids).all(axis=1)
    for i in np.flatnonzero(flat):
        centroids[i] = points[corners[i], :dim].mean(axis=0)
    return centroids, measures


def _sides(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Every side of every cell (edges in 2D, faces in 3D) as sorted corner rows padded with -1,
    and the cell each belongs to."""
    rows, owner = [], []
    for i, (c, k) in enumerate(zip(mesh.corners, mesh.kinds)):
        for s in _SIDES[len(c)] if mesh.dim == 2 else _FACES[k]:
            rows.append(sorted(c[list(s)]) + [-1] * (4 - len(s)))
            owner.append(i)
    return np.array(rows, dtype=np.int64), np.array(owner, dtype=np.int64)


def _incidence(corner_lists, vertices: int):
    """Sparse (elements x vertices) 0/1 matrix of corner lists."""
    from scipy import sparse

    lengths = np.array([len(c) for c in corner_lists])
    rows = np.repeat(np.arange(len(corner_lists)), lengths)
    cols = np.concatenate(corner_lists) if len(corner_lists) else np.zeros(0, dtype=np.int64)
    return sparse.csr_matrix((np.ones(len(cols)), (rows, cols)), shape=(len(corner_lists), vertices)), lengths


def _containing(mesh: Mesh, elements) -> list[np.ndarray]:
    """For each element (corner list), the cells that hold all its corners."""
    e, size = _incidence(elements, len(mesh.points))
    c, _ = _incidence(mesh.corners, len(mesh.points))
    shared = (e @ c.T).tocsr()
    out = []
    for k in range(len(elements)):
        start, end = shared.indptr[k], shared.indptr[k + 1]
        cells, counts = shared.indices[start:end], shared.data[start:end]
        out.append(np.sort(cells[counts == size[k]]))
    return out


def _side_rows_in(mesh: Mesh, vertices: np.ndarray, boundary_only: bool):
    """The sides all of whose corners lie in `vertices`, their rows and owner cells; only the
    sides of one cell (on the boundary) when asked."""
    rows, owner = _sides(mesh)
    inside = np.isin(rows, vertices) | (rows < 0)
    keep = inside.all(axis=1)
    if boundary_only:
        _, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
        keep &= counts[inverse.reshape(-1)] == 1
    return rows[keep], owner[keep]


def boundary_sides(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """2D: the sides of the boundary (the sides of one cell each) as vertex pairs (B, 2), in the
    order of `_sides`, and the cell each belongs to."""
    rows, owner = _sides(mesh)
    _, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
    keep = counts[inverse.reshape(-1)] == 1
    return rows[keep][:, :2], owner[keep]


def group_boundary_sides(mesh: Mesh, name: str) -> np.ndarray:
    """2D: which of the boundary sides (`boundary_sides`) a physical group holds: its boundary
    lines, the boundary sides of its cells, or those with both vertices in a node set."""
    rows, owner = boundary_sides(mesh)
    held = np.zeros(len(rows), dtype=bool)
    if name in mesh.cell_groups:
        held |= np.isin(owner, mesh.cell_groups[name])
    lines = [np.sort(e[:2]) for e in mesh.groups.get(name, []) if len(e) == 2]
    if lines:
        key = rows[:, 0] * len(mesh.points) + rows[:, 1]
        wanted = np.array([a * len(mesh.points) + b for a, b in lines])
        held |= np.isin(key, wanted)
    if name in mesh.node_sets:
        held |= np.isin(rows, mesh.node_sets[name]).all(axis=1)
    return held


def group_cells(mesh: Mesh, name: str) -> np.ndarray:
    """The cells (node indices) of a physical group, by the rules of the module's doc."""
    parts = []
    if name in mesh.cell_groups:
        parts.append(mesh.cell_groups[name])
    if name in mesh.groups:
        parts += _containing(mesh, mesh.groups[name])
    if name in mesh.node_sets:
        parts.append(_side_rows_in(mesh, mesh.node_sets[name], boundary_only=False)[1])
    return np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)


def _measure(points: np.ndarray) -> float:
    """Length of a segment, area of a triangle or of a plane quad (half its diagonals' cross)."""
    if len(points) == 2:
        return float(np.linalg.norm(points[1] - points[0]))
    if len(points) == 3:
        return 0.5 * float(np.linalg.norm(np.cross(points[1] - points[0], points[2] - points[0])))
    if len(points) == 4:
        return 0.5 * float(np.linalg.norm(np.cross(points[2] - points[0], points[3] - points[1])))
    return 0.0


def boundary_measure(mesh: Mesh, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The cells a traction on a group loads and, per cell, the length (2D) or area (3D) of its
    boundary sides in the group. Raises MeshError where the group is no boundary: cells, an
    element inside the body (a side of two cells), or points."""
    side = mesh.dim - 1
    if name in mesh.node_sets:
        rows, owner = _side_rows_in(mesh, mesh.node_sets[name], boundary_only=True)
        elements = [r[r >= 0] for r in rows]
    else:
        elements = [e for e in mesh.groups.get(name, []) if len(e) > side]
        if not elements:
            raise MeshError(
                f"{name!r} holds no {'lines' if side == 1 else 'faces'} of the boundary; a traction "
                f"acts on a group of boundary {'lines' if side == 1 else 'faces'}"
            )
        holders = _containing(mesh, elements)
        inner = [k for k, h in enumerate(holders) if len(h) != 1]
        if inner:
            k = inner[0]
            at = ", ".join(f"{v:.4g}" for v in mesh.points[elements[k]].mean(axis=0)[: mesh.dim])
            where = "inside the body, a side of two cells" if len(holders[k]) > 1 else "on no cell's side"
            raise MeshError(
                f"{name!r} has {len(inner)} element(s) {where} (e.g. at ({at}) m); a traction acts on "
                "the boundary: give a group of boundary sides"
            )
        owner = np.array([h[0] for h in holders], dtype=np.int64)
    if not len(elements):
        raise MeshError(f"{name!r} holds no boundary side; a traction acts on a group of boundary sides")
    lengths = np.array([_measure(mesh.points[e][:, : mesh.dim if mesh.dim == 3 else 2]) for e in elements])
    cells, inverse = np.unique(owner, return_inverse=True)
    return cells, np.bincount(inverse.reshape(-1), weights=lengths)
