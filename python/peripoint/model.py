"""From a validated `Case` to an engine body: the node grid, regions, loads, notches and the
derived constants (c, s0, delta, dt, steps)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from . import _core, shapes
from . import mesh as meshes
from .case import EDGES_2D, EDGES_3D, SCAN_PER_CHECKS, Case, PdZone, Region, Traction
from .crack import segment_distance
from .errors import CaseError, PeripointError

# Each edge (a face in 3D) as (axis, side) of its outward normal.
EDGE_AXIS = {
    "left": (0, -1),
    "right": (0, 1),
    "bottom": (1, -1),
    "top": (1, 1),
    "back": (2, -1),
    "front": (2, 1),
}

# Rough memory per node, per directed bond and per FPM cloud member during setup and the run, on
# the safe side: the 2D benchmark (64,000 nodes, 67 directed bonds each) peaks at 108 MiB and
# the 3D plate (64,000 nodes, 220 each) at 179 MiB, about 26 and 13 bytes per directed bond
# with everything else; a bond law with general slices only (bilinear) stores 28.5 bytes.
NODE_BYTES, BOND_BYTES, CLOUD_BYTES = 512, 32, 256
MAX_CELL_RATIO = 1000
MAX_STEPS = 10**10


# --- what `_core.Simulation2D` takes: it reads these fields by name (crates/peripoint-py) -------
@dataclass(frozen=True)
class LoadInput:
    """A body-load density on a node set."""

    nodes: np.ndarray  # uint32 node indices
    value: list[float]  # [N/m^3]
    amplitude: str  # 'step' | 'ramp'
    rise_time: float  # [s], of a ramp


@dataclass(frozen=True)
class ConstraintInput:
    """One displacement component of a node set, held or moved at a constant velocity."""

    nodes: np.ndarray  # uint32 node indices
    component: int  # 0: x, 1: y
    motion: str  # 'displacement' | 'velocity'
    value: float  # [m] or [m/s]


@dataclass(frozen=True)
class SurfaceInput:
    """A crack surface (a notch, or a cut FPM clouds may not reach across) as the engine takes
    it: its kind and its numbers [m] in the kind's order."""

    kind: str  # 'segment' (2D), 'rectangle' or 'polygon' (3D)
    numbers: tuple[float, ...]  # segment: x0, y0, x1, y1; rectangle: corner x, y, z, edge a,
    # edge b; polygon: x, y, z of each vertex in order


@dataclass(frozen=True)
class PdInput:
    """The PD part of a body."""

    law: str  # 'pmb' | 'bilinear'
    micromodulus: float  # c [N/m^6]
    critical_stretch: float  # s0: where the bond breaks (bilinear: where its force reaches 0)
    softening_ratio: float  # bilinear: s0 / s_e
    horizon: float  # delta [m]
    spacing: float  # grid spacing for the partial-volume rule [m]
    notches: list[SurfaceInput]  # bonds across them start broken
    no_fail: np.ndarray  # bool per node: its bonds never break
    breaking: bool  # False: no bond ever breaks
    bonds_past_horizon: bool  # False: no bond longer than delta (LAMMPS PERI's bond set)
    surface_correction: float | None  # M [Pa] the energy-method surface correction aims at


@dataclass(frozen=True)
class FpmInput:
    """The Finite Point Method part of a body."""

    youngs_modulus: float  # E [Pa]
    poisson_ratio: float  # nu
    plane: str  # 'stress' | 'strain'
    cloud_size: int
    q: float
    beta: float
    spacing: float  # scaling length of the local coordinates [m]
    cuts: list[SurfaceInput]  # surfaces clouds may not reach across, as the PD notches
    faces: np.ndarray  # (K, 8): node, n_x, n_y, h_f, t_x, t_y, ramp rise time (0: a step), fitted (0/1)
    boundary: str  # 'collocation' | 'fic'


@dataclass(frozen=True)
class MaterialsInput:
    """Several materials (the case's [[material]] entries, the body's first): per node its
    material, and per material its density and the constants of the models present (empty
    lists for a model that is absent)."""

    of_node: np.ndarray  # uint8 per node
    density: list[float]  # [kg/m^3]
    micromodulus: list[float]  # c [N/m^6] (PD)
    critical_stretch: list[float]  # s0 (PD)
    youngs_modulus: list[float]  # E [Pa] (FPM)
    poisson_ratio: list[float]  # nu (FPM)


@dataclass(frozen=True)
class SwitchingInput:
    """Adaptive switching FPM -> PD of a coupled body."""

    chi: float
    buffer: float  # [m]
    measure: str  # 'stretch' | 'relative_displacement'
    check_every: int  # steps
    scan_every: int  # steps (0: no strain scan)


def memory_budget() -> int:
    """Bytes a body may take: the machine's physical memory."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 40


def check_size(key: str, counts, family: int = 0, cloud: int = 0):
    """Refuse a body that cannot fit in memory (a mistyped spacing or horizon asks for billions
    of nodes or bonds) before anything is allocated."""
    nodes = math.prod(counts)
    need = nodes * (NODE_BYTES + BOND_BYTES * family + CLOUD_BYTES * cloud)
    if nodes >= 2**32 or need > memory_budget():
        what = (
            " x ".join(str(c) for c in counts)
            + f" = {nodes:.3g} nodes"
            + (f" with up to {family} bonds each" if family else "")
        )
        raise CaseError(
            f"{key}: the body would have {what}, about {need / 2**30:.3g} GiB, more than the "
            f"{memory_budget() / 2**30:.3g} GiB of memory here; use a coarser spacing, a smaller "
            "horizon or a smaller plate"
        )


class Body:
    """What the engine builder and the outputs read of a body's nodes, for a grid (`Grid`) and a
    mesh (`MeshBody`): `dim`, `positions` (N, dim) [m], `volumes` (N,) [m^3], `spacing` (one per
    axis [m]), `counts` (the grid's nodes per axis; a mesh's node count), `plane_positions` and
    `through_thickness` (the (x, y) columns the crack is read on), `regular` (the nodes lie on a
    grid: branching is measured on those only)."""

    dim: int
    positions: np.ndarray
    volumes: np.ndarray
    spacing: tuple
    counts: tuple
    regular = True
    body = None  # a 2D grid's shape (shapely), None for a box or a mesh
    fitted = None  # boundary nodes on a 2D shape's curved sides (`FittedBoundary`), the last nodes

    @property
    def mean_spacing(self) -> float:
        """The spacing of a cell of the same volume: sqrt(dx dy) in 2D, (dx dy dz)^(1/3) in 3D
        (exactly dx on cubic cells)."""
        if self.dim == 2:
            return math.sqrt(self.spacing[0] * self.spacing[1])
        if len(set(self.spacing)) == 1:
            return self.spacing[0]
        return math.cbrt(math.prod(self.spacing))

    @property
    def edges(self) -> tuple[str, ...]:
        return EDGES_3D if self.dim == 3 else EDGES_2D

    @property
    def nodes(self) -> int:
        return len(self.volumes)

    def select(self, key: str, region: Region) -> np.ndarray:
        """Node indices of a region (rectangle, edge rows or a mesh's group); empty is an error
        naming `key`."""
        if getattr(region, "group", None) is not None:
            idx = self.group_nodes(key, region.group)
        elif region.edge is not None:
            idx = self.edge_rows(region.edge, region.rows)
        else:
            tol = 1e-9 * min(self.spacing)
            mask = np.ones(self.nodes, dtype=bool)
            for axis, r in enumerate((region.x, region.y, region.z)[: self.dim]):
                if r is not None:
                    c = self.positions[:, axis]
                    mask &= (c >= r[0] - tol) & (c <= r[1] + tol)
            idx = np.nonzero(mask)[0]
        if idx.size == 0:
            raise CaseError(f"{key}: the region selects no node; enlarge it or check its coordinates (m)")
        return idx

    def group_nodes(self, key: str, name: str) -> np.ndarray:
        raise CaseError(f"{key}.group: physical groups name parts of a mesh body (geometry.mesh)")


class Grid(Body):
    """Node positions, volumes and spacing of the case's regular grid (2D, or 3D with
    geometry.z); nodes in x-fastest order, then z, then y (the engine's `NODE_ORDER_3D`). A 2D
    body of another shape than a rectangle takes the grid over its bounding box (`counts`, `lo`,
    `hi`) and keeps the nodes in it, with their share of the cells the boundary cuts
    (`shapes.clip_grid`); the order stays x fastest."""

    def __init__(self, case: Case):
        g, dz = case.geometry, case.discretization
        self.dim = g.dimension
        (x0, x1), (y0, y1) = g.bounds
        lo = [x0, y0, *([g.z[0]] if self.dim == 3 else [])]
        hi = [x1, y1, *([g.z[1]] if self.dim == 3 else [])]
        if dz.nodes is not None:
            counts = dz.nodes
            key = "discretization.nodes"
        else:
            h = dz.spacing
            extra = 1 if dz.centring == "vertex" else 0
            key = "discretization.spacing"
            cells = [(hi[d] - lo[d]) / h for d in range(self.dim)]
            if not all(math.isfinite(c) and c < 2**32 for c in cells):
                raise CaseError(
                    f"{key}: {h} m gives {' x '.join(f'{c:.3g}' for c in cells)} cells on the body "
                    f"x = {[x0, x1]}, y = {[y0, y1]}{f', z = {g.z}' if g.z else ''} m; use a coarser "
                    "spacing or a smaller body"
                )
            counts = [round(c) + extra for c in cells]
            for d, axis in enumerate("xyz"[: self.dim]):
                cells = counts[d] - extra
                if cells < 1 or abs(cells * h - (hi[d] - lo[d])) > 1e-6 * h:
                    raise CaseError(
                        f"discretization.spacing: {h} m does not divide the body's {axis} extent "
                        f"{hi[d] - lo[d]} m into whole cells; pick a divisor or give nodes = "
                        f"{'[nx, ny, nz]' if self.dim == 3 else '[nx, ny]'}"
                    )
        check_size(key, counts)
        try:
            if self.dim == 3:
                pos, vol, spacing = _core.grid_3d(lo, hi, counts, dz.centring)
            else:
                pos, vol, spacing = _core.grid_2d(lo, hi, counts, dz.centring, g.thickness)
        except PeripointError as e:
            raise CaseError(str(e)) from None
        if max(spacing) > MAX_CELL_RATIO * min(spacing):
            # Families and clouds assume cells of similar sides; the neighbour search also slows
            # steeply as the ratio grows (tens of seconds for a hundred nodes at 1e18).
            raise CaseError(
                f"{key}: the cells are {' by '.join(f'{h:.4g} m' for h in spacing)}, sides more than "
                f"{MAX_CELL_RATIO} times apart; give node counts in proportion to the body's sides"
            )
        # The body's shape (None: the whole box) and which nodes of the box's grid it keeps.
        self.body, self.kept = g.body, np.arange(len(pos))
        self.fitted = FittedBoundary()
        if g.body is not None:
            # In 3D the shape is extruded: each node keeps its cell's share of the shape's area
            # times the cell's own depth (its volume over dx dy).
            depth = g.thickness if self.dim == 2 else vol / (spacing[0] * spacing[1])
            kept, vol = shapes.clip_grid(g.body, pos, vol, spacing[:2], depth)
            if kept.size == 0:
                raise CaseError(
                    f"{key}: the body holds no node at this grid (cells {spacing[0]:.4g} by "
                    f"{spacing[1]:.4g} m over its bounding box); use a finer spacing"
                )
            pos, self.kept = pos[kept], kept
        self.positions = pos
        self.volumes = vol
        self.spacing = spacing  # (dx, dy) or (dx, dy, dz)
        self.counts = tuple(counts)
        self.lo, self.hi = lo, hi

    @property
    def plane_positions(self) -> np.ndarray:
        """(x, y) of the columns the crack is measured on: every node in 2D; in 3D the nodes of
        the first layer (every layer has the same (x, y), an extruded shape's too), x fastest."""
        if self.dim == 2:
            return self.positions
        return self.positions[self._layer() == 0, :2]

    def _layer(self) -> np.ndarray:
        """3D: each node's layer (z index) in the bounding box's grid (x fastest, then z, then y)."""
        nx, _, nz = self.counts
        return (self.kept // nx) % nz

    def _column(self) -> np.ndarray:
        """3D: each node's column, its position among the first layer's nodes."""
        nx, _, nz = self.counts
        column = (self.kept // (nx * nz)) * nx + self.kept % nx
        first = np.sort(column[self._layer() == 0])
        return np.searchsorted(first, column)

    def through_thickness(self, values: np.ndarray) -> np.ndarray:
        """A per-node field on `plane_positions`: itself in 2D, in 3D the largest value over
        each column's layers (a crack through part of the thickness counts where it is)."""
        if self.dim == 2:
            return values
        nx, ny, nz = self.counts
        if self.body is None:
            return np.asarray(values).reshape(ny, nz, nx).max(axis=1).reshape(-1)
        largest = np.full(int((self._layer() == 0).sum()), -np.inf)
        np.maximum.at(largest, self._column(), np.asarray(values, dtype=float))
        return largest

    def edge_rows(self, edge: str, rows: int) -> np.ndarray:
        axis, side = EDGE_AXIS[edge]
        c = self.positions[:, axis]
        h = self.spacing[axis]
        if side > 0:
            return np.nonzero(c >= c.max() - (rows - 0.5) * h)[0]
        return np.nonzero(c <= c.min() + (rows - 0.5) * h)[0]


class MeshBody(Body):
    """A body of mesh cells (`[geometry] mesh`, read by `mesh.read`): one node per cell at its
    centroid, volume = area x thickness (2D) or the cell's volume (3D), in the mesh's cell order;
    `spacing` is the mean cell size h on every axis (`mesh.Mesh.size`), which the horizon factor
    and the engine's partial-volume rule take as a grid's dx. 3D: the crack is read on columns,
    the squares of side h of a lattice over (x, y) (`plane_positions`), each the largest damage
    of the nodes in it; on a hex mesh of a box they are the grid's columns."""

    regular = False

    def __init__(self, case: Case):
        g = case.geometry
        self.mesh = g.mesh_body
        self.dim = self.mesh.dim
        check_size("geometry.mesh", (len(self.mesh.measures),))
        self.positions = np.ascontiguousarray(self.mesh.centroids, dtype=float)
        self.volumes = self.mesh.measures * (g.thickness if self.dim == 2 else 1.0)
        self.spacing = (self.mesh.size,) * self.dim
        self.counts = (len(self.volumes),)
        self.lo, self.hi = self.positions.min(axis=0).tolist(), self.positions.max(axis=0).tolist()
        # Each cell's node (-1: given way to the boundary nodes, `_fit_mesh_boundary`) and each
        # boundary side's node (`mesh.boundary_sides`; -1: none on it).
        self.cell_node = np.arange(len(self.volumes))
        self.side_node = np.zeros(0, dtype=np.int64)
        self.fitted = FittedBoundary()
        self._columns = None
        if self.dim == 3:
            xy = self.positions[:, :2]
            cell = np.rint((xy - xy.min(axis=0)) / self.mesh.size).astype(np.int64)
            keys, self._columns = np.unique(cell, axis=0, return_inverse=True)
            self._columns = self._columns.reshape(-1)
            self._plane = xy.min(axis=0) + keys * self.mesh.size

    @property
    def plane_positions(self) -> np.ndarray:
        return self.positions if self.dim == 2 else self._plane

    def through_thickness(self, values: np.ndarray) -> np.ndarray:
        if self.dim == 2:
            return values
        largest = np.full(len(self._plane), -np.inf)
        np.maximum.at(largest, self._columns, np.asarray(values, dtype=float))
        return largest

    def edge_rows(self, edge: str, rows: int) -> np.ndarray:
        raise CaseError(f"{edge}: a mesh body has no rows of nodes at an edge; name a physical group")

    def group_nodes(self, key: str, name: str) -> np.ndarray:
        """The nodes of a physical group (`mesh.group_cells`) and the boundary nodes on its
        boundary sides. Where boundary nodes stand on a group of boundary lines (or a node set's
        boundary sides), they are its nodes there, not the cells along it: a constraint on an
        edge holds the edge."""
        cells = meshes.group_cells(self.mesh, name)
        on_sides = self.group_boundary_nodes(name)
        if len(on_sides) and name not in self.mesh.cell_groups:
            _, owner = meshes.boundary_sides(self.mesh)
            held = meshes.group_boundary_sides(self.mesh, name) & (self.side_node >= 0)
            cells = np.setdiff1d(cells, owner[held])
        nodes = self.cell_node[cells]
        return np.unique(np.r_[nodes[nodes >= 0], on_sides])

    def group_boundary_nodes(self, name: str) -> np.ndarray:
        """The boundary nodes on the boundary sides a physical group holds (none before
        `_fit_mesh_boundary` put nodes on them)."""
        if not len(self.side_node):
            return np.zeros(0, dtype=np.int64)
        nodes = self.side_node[meshes.group_boundary_sides(self.mesh, name)]
        return nodes[nodes >= 0]

    def boundary_load(self, key: str, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The cells a traction on a boundary group loads, and per cell L / A (2D: the length
        of its sides in the group over its area) or A / V (3D: their area over its volume): the
        body force b = t x that spreads the traction's force on the cell, t L h (h the thickness;
        3D: t A), over its volume A h (V). On a row of square cells of side h it is today's t/h."""
        try:
            cells, side = meshes.boundary_measure(self.mesh, name)
        except meshes.MeshError as e:
            raise CaseError(f"{key}.group: {e}") from None
        nodes = self.cell_node[cells]
        kept = nodes >= 0
        return nodes[kept], (side / self.mesh.measures[cells])[kept]


def body_of(case: Case) -> Body:
    """The nodes of the case's body: its mesh's cells, or the grid (with boundary nodes on the
    curved and slanted sides that FPM nodes reach, `_fit_fpm_boundaries`)."""
    if case.geometry.mesh_body is not None:
        body = MeshBody(case)
        _fit_mesh_boundary(case, body)
        return body
    grid = Grid(case)
    _fit_fpm_boundaries(case, grid)
    return grid


@dataclass(frozen=True)
class FittedBoundary:
    """Boundary nodes placed on a 2D body's curved and slanted sides (the grid's last nodes):
    their outward normals and the ids of the sides they lie on (`shapes._boundary_segments`)."""

    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    sides: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def __len__(self) -> int:
        return len(self.normals)


def _boundary_node_volumes(kept_pos, kept_vol, ring, lengths, depth, dropped_pos, dropped_vol):
    """Volumes for boundary nodes placed on the boundary: each takes the material of the nodes
    that gave way nearest to it, and the strip of the boundary a quarter of a spacing deep along
    its length `lengths` (x `depth`, the thickness) from the kept node nearest to it (at most
    half of that node's volume), so that none is empty and the body's volume stays the same.
    Returns the kept nodes' new volumes and the boundary nodes'."""
    from scipy.spatial import cKDTree

    share = np.zeros(len(ring))
    if len(dropped_pos):
        np.add.at(share, cKDTree(ring).query(dropped_pos)[1], dropped_vol)
    giver = cKDTree(kept_pos).query(ring)[1]
    strip = 0.25 * lengths * lengths * depth  # l x l/4: a node a spacing l apart along the side
    owed = np.bincount(giver, weights=strip, minlength=len(kept_pos))
    scale = np.minimum(1.0, 0.5 * kept_vol / np.maximum(owed, 1e-300))
    taken = strip * scale[giver]
    kept_vol = kept_vol - np.bincount(giver, weights=taken, minlength=len(kept_pos))
    return kept_vol, share + taken


def _fit_mesh_boundary(case: Case, body: MeshBody):
    """Put FPM boundary nodes on a 2D mesh's boundary: one at the midpoint of each boundary side
    of an FPM cell, with the side's outward normal; the cells whose centroid lies nearer to
    those sides than FITTED_GAP mean cell sizes give way (a triangle's centroid lies a third of
    its height in; `_boundary_node_volumes` gives their volume to the boundary nodes). As on a grid's curved side
    (`_fit_fpm_boundaries`): a mesh's boundary cells leave their centroids half a cell inside it
    at irregular depths, where collocated traction conditions are unstable."""
    if body.dim != 2 or case.model.kind == "pd":
        return
    import shapely

    rows, owner = meshes.boundary_sides(body.mesh)
    fit = np.ones(len(rows), dtype=bool) if case.model.kind == "fpm" else ~pd_mask(case, body)[owner]
    if not fit.any():
        return
    pts = body.mesh.points[:, :2]
    a, b = pts[rows[fit, 0]], pts[rows[fit, 1]]
    middle = 0.5 * (a + b)
    d = b - a
    normals = np.column_stack([d[:, 1], -d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
    inward = ((middle - body.positions[owner[fit]]) * normals).sum(axis=1) < 0
    normals[inward] *= -1.0
    depth = shapely.distance(
        shapely.multilinestrings(np.stack([a, b], axis=1)), shapely.points(body.positions)
    )
    drop = depth < shapes.FITTED_GAP * body.mesh.size * (1 - 1e-9)  # a quad's centroid stays
    kept_vol, share = _boundary_node_volumes(
        body.positions[~drop],
        body.volumes[~drop],
        middle,
        np.hypot(d[:, 0], d[:, 1]),
        case.geometry.thickness,
        body.positions[drop],
        body.volumes[drop],
    )
    kept = int((~drop).sum())
    body.cell_node = np.full(len(drop), -1)
    body.cell_node[~drop] = np.arange(kept)
    body.side_node = np.full(len(rows), -1)
    body.side_node[fit] = kept + np.arange(int(fit.sum()))
    body.positions = np.ascontiguousarray(np.r_[body.positions[~drop], middle])
    body.volumes = np.r_[kept_vol, share]
    body.counts = (len(body.volumes),)
    body.fitted = FittedBoundary(normals, np.nonzero(fit)[0])


def _fit_fpm_boundaries(case: Case, grid: Grid):
    """Put FPM boundary nodes on the body's curved and slanted sides (shapes.FITTED_GAP): on a
    2D grid clipped to a shape, every such side that an FPM node lies within a spacing of gets
    nodes on it a spacing apart (`shapes.nodes_on_sides`), appended after the grid's nodes, and
    loses the grid nodes nearer to it than FITTED_GAP spacings, whose volume goes to the new
    nodes (`_boundary_node_volumes`: the body's volume stays that of the clipped grid). Sides
    along the axes keep their grid rows, and so does a side that only PD nodes reach (PD takes
    any node set; a PD-only body is never refitted)."""
    if grid.dim != 2 or grid.body is None or case.model.kind == "pd":
        return
    import shapely

    sides = shapes.off_axis_sides(grid.body)
    h = grid.mean_spacing
    points = shapely.points(grid.positions)
    if sides.size and case.model.kind == "coupled":
        fpm = ~pd_mask(case, grid)
        sides = np.array(
            [
                s
                for s in sides
                if (shapely.distance(shapes.side_lines(grid.body, [s]), points[fpm]) < h).any()
            ],
            dtype=int,
        )
    if not sides.size:
        return
    ring, normals, side_of = shapes.nodes_on_sides(grid.body, sides, h)
    drop = shapely.distance(shapes.side_lines(grid.body, sides), points) < shapes.FITTED_GAP * h * (1 - 1e-9)
    length = np.zeros(len(ring))  # each node's part of its side's length
    for s in sides:
        on = side_of == s
        length[on] = shapes.side_lines(grid.body, [s]).length / on.sum()
    kept_vol, share = _boundary_node_volumes(
        grid.positions[~drop],
        grid.volumes[~drop],
        ring,
        length,
        case.geometry.thickness,
        grid.positions[drop],
        grid.volumes[drop],
    )
    grid.positions = np.ascontiguousarray(np.r_[grid.positions[~drop], ring])
    grid.volumes = np.r_[kept_vol, share]
    grid.kept = grid.kept[~drop]
    grid.fitted = FittedBoundary(normals, sides)


def material_constants(case: Case, horizon: float, material=None) -> tuple[float, float]:
    """Plane-stress micromodulus c = 9E/(pi h delta^3) [N/m^6] and critical stretch s0 of the
    bond law (Ha & Bobaru 2010) of `material` (default: the body's): from G0, or as given. The
    bilinear bond of the same G0 breaks at s0 = s0_PMB sqrt(k), k the softening ratio (crate
    material::bilinear)."""
    m, h = material or case.material, case.geometry.thickness
    if case.geometry.dimension == 3:
        # 3D (nu = 1/4): c = 18K/(pi delta^4), s0 = sqrt(5 G0/(9 K delta)) (Silling & Askari 2005).
        if m.s0 is not None:
            c, s0 = _core.pmb_3d_with_s0(m.E, m.s0, horizon)
        elif m.model == "bilinear":
            c, s0 = _core.bilinear_3d(m.E, m.G0, horizon, m.softening_ratio)
        else:
            c, s0 = _core.pmb_3d(m.E, m.G0, horizon)
    elif m.s0 is not None:
        c, s0 = _core.pmb_plane_stress_with_s0(m.E, m.s0, h, horizon)
    elif m.model == "bilinear":
        c, s0 = _core.bilinear_plane_stress(m.E, m.G0, h, horizon, m.softening_ratio)
    else:
        c, s0 = _core.pmb_plane_stress(m.E, m.G0, h, horizon)
    if not (0 < c < math.inf and 0 < s0 < math.inf):
        # Extreme moduli, horizons or thicknesses over- or underflow the constants.
        raise CaseError(
            f"material.E: with horizon {horizon:.4g} m and thickness {h:.4g} m it gives the "
            f"micromodulus c = {c:.4g} N/m^6 and critical stretch s0 = {s0:.4g}, which must be "
            "positive and finite; check material.E, material.G0 or s0, discretization.horizon "
            "and geometry.thickness"
        )
    return c, s0


def uniaxial_strain_modulus(case: Case) -> float:
    """M = sigma_xx / eps_xx [Pa] under a uniaxial strain of the classical body that bond-based
    PD matches: lambda + 2 mu = 6E/5 in 3D (nu = 1/4), E / (1 - nu^2) = 9E/8 in 2D plane stress
    (nu = 1/3). The surface correction scales the bonds to it (crate surface)."""
    youngs = case.material.E
    return 1.2 * youngs if case.geometry.dimension == 3 else 1.125 * youngs


def horizon_of(case: Case, grid: Grid) -> float:
    dz = case.discretization
    if dz.horizon is not None:
        return dz.horizon
    return dz.horizon_factor * max(grid.spacing)


def traction_nodes(grid: Grid, key: str, t: Traction, faces=None, labels=None) -> tuple[np.ndarray, str]:
    """The boundary nodes a traction acts on, and their edge. A rectangle that reaches off the
    boundary is an error: a traction is a boundary condition. On a 2D body of another shape
    than a box (`faces` given), a rectangle off the bounding box's edges loads the FPM nodes of
    the other boundary faces (labelled 'boundary', `_shape_faces`) in it."""
    tol = 1e-9 * min(grid.spacing)
    idx = grid.edge_rows(t.edge, 1) if t.edge else np.arange(grid.nodes)
    for axis, r in enumerate((t.x, t.y, t.z)[: grid.dim]):
        if r is not None:
            c = grid.positions[idx, axis]
            idx = idx[(c >= r[0] - tol) & (c <= r[1] + tol)]
    if idx.size == 0:
        raise CaseError(f"{key}: the region selects no node; enlarge it or check its coordinates (m)")
    if t.edge:
        return idx, t.edge
    for edge in grid.edges:
        if np.isin(idx, grid.edge_rows(edge, 1)).all():
            return idx, edge
    if faces is not None and grid.body is not None:
        other = faces[[lb == "boundary" for lb in labels], 0].astype(int)
        on = idx[np.isin(idx, other)]
        if on.size:
            return on, "boundary"
    off = idx[~np.isin(idx, np.concatenate([grid.edge_rows(e, 1) for e in grid.edges]))]
    p = grid.positions[off[0]] if off.size else grid.positions[idx[0]]
    at = ", ".join(f"{v:.4g}" for v in p)
    raise CaseError(
        f"{key}: the region holds {max(off.size, 1)} node(s) off a single boundary edge (e.g. at "
        f"({at}) m); a traction acts on boundary nodes: give edge = 'top' ... "
        "or a rectangle on one edge"
    )


def boundary_faces(
    grid: Grid, notches: list, notch_z: list | None = None, polygons: list | None = None
) -> tuple[np.ndarray, list[str]]:
    """FPM traction faces as rows (node, n (D components), h_f, t (D components), rise time,
    fitted: 1 on a fitted side, `Grid.fitted`) with t = 0, and the edge (or face) each belongs to: on a box, every node of the outermost
    rows of each edge (corners get two faces; in 3D edges two and corners three); on a 2D body
    of another shape, the nodes along its boundary with the normals of its geometry
    (`_shape_faces`); and the nodes next to each notch face, with the normal pointing out of the
    material into the notch (the finite-calculus traction boundary of Oñate, Perazzo & Miquel
    2001; the notch faces are traction free). In 3D a notch segment spans its z extent
    (`notch_z`, one [z0, z1] per segment), and a polygon notch (`polygons`, each a
    `shapes.PlanarPolygon`) faces the nodes within a spacing of its plane whose foot on it lies
    inside it."""
    dim = grid.dim
    if isinstance(grid, MeshBody):
        rows, labels = _mesh_faces(grid)
    else:
        rows, labels = _shape_faces(grid) if grid.body is not None else _box_faces(grid)
    p = grid.positions

    def face(i, normal, h):
        rows.append((i, *normal, h, *[0.0] * dim, 0.0, 0.0))
        labels.append("notch")

    for k, seg in enumerate(notches):
        a, b = np.array(seg[:2]), np.array(seg[2:])
        d = (b - a) / np.linalg.norm(b - a)
        nrm = np.array([-d[1], d[0], *[0.0] * (dim - 2)])
        h = face_spacing(grid, nrm)
        t = (p[:, :2] - a) @ d / np.linalg.norm(b - a)
        side = (p[:, :2] - a) @ nrm[:2]
        near = (t >= 0) & (t <= 1) & (np.abs(side) < h)
        if dim == 3:
            z0, z1 = notch_z[k]
            near &= (p[:, 2] >= z0) & (p[:, 2] <= z1)
        for i in np.nonzero(near)[0]:
            face(i, nrm if side[i] < 0 else -nrm, h)
    for polygon in polygons or []:
        h = face_spacing(grid, polygon.normal)
        side = polygon.heights(p)
        near = (np.abs(side) < h) & polygon.covers(p)
        for i in np.nonzero(near)[0]:
            face(i, polygon.normal if side[i] < 0 else -polygon.normal, h)
    return np.array(rows, dtype=float).reshape(-1, 2 * dim + 4), labels


def face_spacing(grid: Grid, normal) -> float:
    """h_f of a face, the nodal spacing along its normal n: |n_x| dx + |n_y| dy (+ |n_z| dz), the
    spacing of the node rows it faces on an axis, and on a slanted face the depth of the strip
    of cells it bounds measured along the axes (it scales only the FIC boundary term
    (2/h_f)(t - sigma n), Oñate, Perazzo & Miquel 2001)."""
    return float(sum(abs(n) * h for n, h in zip(normal, grid.spacing)))


def _box_faces(grid: Grid) -> tuple[list, list[str]]:
    """The faces of a box: the outermost rows of each edge (face in 3D), normal along its axis."""
    dim = grid.dim
    rows, labels = [], []
    for edge in grid.edges:
        axis, side = EDGE_AXIS[edge]
        normal = [float(side) if d == axis else 0.0 for d in range(dim)]
        for i in grid.edge_rows(edge, 1):
            rows.append((i, *normal, grid.spacing[axis], *[0.0] * dim, 0.0, 0.0))
            labels.append(edge)
    return rows, labels


def _mesh_faces(body: MeshBody) -> tuple[list, list[str]]:
    """The faces of a 2D mesh body: its boundary nodes (`_fit_mesh_boundary`), labelled
    'boundary' (tractions name the mesh's groups)."""
    first = body.nodes - len(body.fitted)
    h = body.mesh.size
    rows = [(first + k, *n, h, 0.0, 0.0, 0.0, 1.0) for k, n in enumerate(body.fitted.normals)]
    return rows, ["boundary"] * len(rows)


def _shape_faces(grid: Grid) -> tuple[list, list[str]]:
    """The faces of a 2D body of any shape (`shapes.boundary_faces`: the nodes along the
    boundary and the normals of its geometry; on curved and slanted sides the boundary nodes on
    them, `Grid.fitted`). A face on an edge of the bounding box, with that edge's normal, is
    named after it, so that a traction on an edge (edge = 'top') loads it as on a rectangle; the
    others are 'boundary'. In the order of a box's faces (edge by edge, nodes ascending), the
    others after: a rectangle traced as a polygon gives the box's faces."""
    fitted = grid.fitted
    first = grid.nodes - len(fitted)  # the boundary nodes on fitted sides come last
    nodes, normals, side = shapes.boundary_faces(
        grid.body, grid.positions[:first], grid.kept, grid.counts, grid.spacing
    )
    grid_rows = ~np.isin(side, fitted.sides)  # a fitted side's grid rows are no boundary
    nodes = np.r_[nodes[grid_rows], np.arange(first, grid.nodes)]
    normals = np.r_[normals[grid_rows], fitted.normals]
    label = np.full(len(nodes), len(grid.edges))
    for k, edge in enumerate(grid.edges):
        axis, side = EDGE_AXIS[edge]
        on = np.isin(nodes, grid.edge_rows(edge, 1)) & (np.abs(normals[:, axis] - side) < 1e-9)
        label[on & (label == len(grid.edges))] = k
    order = np.lexsort((nodes, label))
    names = [*grid.edges, "boundary"]
    fitted_face = nodes >= first
    rows = [
        (nodes[k], *normals[k], face_spacing(grid, normals[k]), 0.0, 0.0, 0.0, float(fitted_face[k]))
        for k in order
    ]
    return rows, [names[label[k]] for k in order]


def pd_mask(case: Case, grid: Grid) -> np.ndarray:
    """Which nodes are PD: all (kind 'pd'), none ('fpm'), or those in any [[pd_zone]]."""
    kind = case.model.kind
    if kind != "coupled":
        return np.full(grid.nodes, kind == "pd")
    tol = 1e-9 * min(grid.spacing)
    mask = np.zeros(grid.nodes, dtype=bool)
    for k, zone in enumerate(case.pd_zone):
        inside = _zone_nodes(zone, grid.positions, tol)
        if not inside.any():
            raise CaseError(
                f"pd_zone[{k}]: the region selects no node; enlarge it or check its coordinates (m)"
            )
        mask |= inside
    if mask.all():
        raise CaseError("pd_zone: the PD zones cover every node; use model.kind = 'pd'")
    return mask


def _zone_nodes(zone: PdZone, p: np.ndarray, tol: float) -> np.ndarray:
    """Which of the positions `p` lie in a PD zone (its polygon, band or rectangle), to `tol`."""
    # In 3D a polygon or a band is a prism over the z extent (the whole thickness by default).
    inside = np.ones(len(p), dtype=bool)
    if p.shape[1] == 3 and zone.z is not None:
        inside &= (p[:, 2] >= zone.z[0] - tol) & (p[:, 2] <= zone.z[1] + tol)
    xy = p[:, :2]
    if zone.polygon is not None:
        # matplotlib's point-in-polygon test; imported here, as the other shapes need none of it.
        from matplotlib.path import Path as PolygonPath

        polygon = PolygonPath(zone.polygon)
        return inside & (polygon.contains_points(xy, radius=tol) | polygon.contains_points(xy, radius=-tol))
    if zone.segment is not None:
        return inside & (segment_distance(xy, zone.segment) <= zone.distance + tol)
    for axis, r in enumerate((zone.x, zone.y)):
        if r is not None:
            inside &= (p[:, axis] >= r[0] - tol) & (p[:, axis] <= r[1] + tol)
    return inside


def _switch_check_interval(case: Case, spacing: float) -> int:
    """Steps between switching checks: a crack runs at most at the Rayleigh speed, so checking
    every time it could have advanced half a grid spacing keeps the PD zone ahead of it.
    Rayleigh speed from the shear speed by Viktorov's fit c_R = c_s (0.862 + 1.14 nu)/(1 + nu)."""
    m, dt = case.material, case.time.dt
    if dt is None:
        return 1
    c_s = math.sqrt(m.E / (2.0 * (1.0 + m.nu) * m.density))
    c_r = c_s * (0.862 + 1.14 * m.nu) / (1.0 + m.nu)
    if not 0 < c_r * dt < math.inf:
        return 1
    return int(max(1.0, min(0.5 * spacing / (c_r * dt), 2.0**32)))


def build_engine(case: Case, grid: Grid | None = None):
    """Construct the engine body; returns (engine, grid, derived constants)."""
    grid = grid or body_of(case)
    kind = case.model.kind
    pd_nodes = pd_mask(case, grid)
    has_pd, has_fpm = kind in ("pd", "coupled"), kind in ("fpm", "coupled")
    _fitted_boundaries_are_static(case, grid)
    spacing = grid.mean_spacing
    _check_body_size(case, grid, has_pd, has_fpm)
    notches = _notch_segments(case, grid, spacing)
    polygons = _notch_polygons(case, grid, spacing)
    surfaces = _crack_surfaces(case, grid, notches, polygons)

    faces, labels = None, None
    if has_fpm:
        # Faces belong to FPM nodes only; the PD-FPM interface is no boundary.
        faces, labels = boundary_faces(grid, notches, _segment_z(case) if grid.dim == 3 else None, polygons)
        keep = ~pd_nodes[faces[:, 0].astype(int)]
        faces, labels = faces[keep], [lb for lb, k in zip(labels, keep) if k]
    loads = _tractions(case, grid, pd_nodes, faces, labels) + [
        LoadInput(
            grid.select(f"body_force[{k}]", bf).astype(np.uint32),
            list(bf.value),
            bf.amplitude,
            _rise_time(bf),
        )
        for k, bf in enumerate(case.body_force)
    ]

    derived: dict = {}
    pd = fpm = switching = None
    if has_pd:
        pd = _pd_input(case, grid, spacing, surfaces)
        derived.update(
            micromodulus_N_per_m6=pd.micromodulus,
            critical_stretch=pd.critical_stretch,
            horizon_m=pd.horizon,
            no_fail_nodes=int(pd.no_fail.sum()),
        )
    if has_fpm:
        m, f = case.material, case.fpm
        fpm = FpmInput(
            youngs_modulus=m.E,
            poisson_ratio=m.nu,
            plane=m.plane or "stress",  # the engine reads it in 2D only
            cloud_size=f.cloud_size,
            q=f.q,
            beta=f.beta,
            spacing=spacing,
            cuts=surfaces,
            faces=faces,
            boundary=f.boundary,
        )
        derived.update(fpm_cloud_size=f.cloud_size, fpm_q=f.q, fpm_beta=f.beta, boundary_faces=len(faces))
    if case.switching.enabled:
        switching = _switching_input(case, spacing)
        derived.update(
            switching_chi=switching.chi,
            switching_buffer_m=switching.buffer,
            switching_measure=switching.measure,
            switching_check_every=switching.check_every,
            switching_scan_every=switching.scan_every,
        )

    materials = _materials_input(case, grid, pd)
    if materials is not None and kind == "coupled":
        _pd_zone_clear_of_interfaces(case, grid, pd_nodes, materials.of_node, pd.horizon + 0.5 * spacing)
    if materials is not None:
        counts = np.bincount(materials.of_node, minlength=len(case.materials))
        derived.update(material_nodes={_material_name(case, k): int(c) for k, c in enumerate(counts)})
    t = case.time
    try:
        simulation = _core.Simulation3D if grid.dim == 3 else _core.Simulation2D
        engine = simulation(
            grid.positions,
            grid.volumes,
            case.material.density,
            loads,
            _constraints(case, grid),
            pd=pd,
            fpm=fpm,
            fpm_nodes=np.nonzero(~pd_nodes)[0].astype(np.uint32) if kind == "coupled" else None,
            initial_velocity=_initial_velocity(case, grid),
            dt=t.dt,
            safety_factor=t.safety_factor,
            damping=t.damping,
            threads=case.run.threads,
            energy_every=case.output.energy_every,
            switching=switching,
            materials=materials,
        )
    except _core.DivergenceError:
        raise
    except PeripointError as e:
        raise CaseError(str(e)) from None
    steps = _step_count(case, engine)
    derived.update(
        spacing_m=list(grid.spacing),
        grid_nodes=list(grid.counts),
        dt_s=engine.dt,
        dt_stable_s=engine.dt_stable,
        dt_stable_pd_s=engine.dt_stable_pd,
        dt_stable_fpm_s=engine.dt_stable_fpm,
        dt_stable_fpm_from=engine.dt_stable_fpm_from,
        steps=steps,
        end_time_s=steps * engine.dt,
        nodes=engine.nodes,
        bonds=engine.bonds,
        pd_nodes=int(pd_nodes.sum()),
        pd_fraction=float(pd_nodes.mean()),
    )
    if engine.traction_solver is not None:
        derived.update(fpm_traction_solver=engine.traction_solver)
    if engine.fpm_condition is not None:
        cond, node = engine.fpm_condition
        derived.update(fpm_worst_condition=cond, fpm_worst_condition_at_m=grid.positions[node].tolist())
    return engine, grid, derived


# Explicit dynamics on FPM boundary nodes placed on a curved side is unstable: the collocated
# traction conditions of nodes off the grid make the condensed operator non-symmetric, and modes
# of a third to a half of the highest frequency grow, 0.15 e-folds per time a P wave takes to
# cross a 30 mm plate with a 5 mm hole at 1 mm spacing and 0.3 at 0.625 mm (the eigenvalues of
# the condensed operator; a box's grow by less than 0.003). Static solves have no such modes.
def _fitted_boundaries_are_static(case: Case, grid: Body):
    """Refuse a dynamic run of a body with FPM boundary nodes on a curved or slanted side or on
    a mesh's boundary."""
    if case.run.kind == "static" or not len(grid.fitted or ()):
        return
    at = ", ".join(f"{v:.4g}" for v in grid.positions[grid.nodes - len(grid.fitted)])
    raise CaseError(
        f"run.kind: FPM boundary nodes lie on a curved or slanted boundary or a mesh's boundary "
        f"(the first at ({at}) m), where explicit FPM dynamics is not stable yet; solve it with "
        "run.kind = 'static', or cover that boundary with a [[pd_zone]] (model.kind = 'coupled')"
    )


def _check_body_size(case: Case, grid: Grid, has_pd: bool, has_fpm: bool):
    if has_pd:
        family = _family_bound(grid, horizon_of(case, grid))
        given = "horizon" if case.discretization.horizon is not None else "horizon_factor"
        check_size(f"discretization.{given}", grid.counts, family, case.fpm.cloud_size if has_fpm else 0)
    elif has_fpm:
        check_size("fpm.cloud_size", grid.counts, 0, case.fpm.cloud_size)


def _family_bound(grid: Grid, delta: float) -> int:
    """The most nodes a family can hold: the grid offsets within delta + dx/2 (the reach of the
    partial-volume rule) of an interior node, counted, each axis capped by the grid's extent.
    A spacing or horizon typed wrong asks for far too many: only the count along each axis,
    at most 2m + 2 with m = delta/dx, is enumerated when that is small enough. A mesh body:
    the mean family, its nodes within that reach of each node counted (scipy's k-d tree), when
    the estimate pi r^2 / h^2 (4/3 pi r^3 / h^3) per node is few enough to count."""
    reach = delta + 0.5 * max(grid.spacing)
    if not grid.regular:
        h = grid.mean_spacing
        ratio = reach / h
        estimate = (
            (math.pi * ratio**2 if grid.dim == 2 else 4.0 / 3.0 * math.pi * ratio**3)
            if ratio < 1e9
            else math.inf
        )
        if not estimate * grid.nodes < 1e9:
            return int(min(estimate, 2**63))
        from scipy.spatial import cKDTree

        within = cKDTree(grid.positions).query_ball_point(grid.positions, reach, return_length=True)
        return math.ceil(within.mean()) - 1
    if not reach / min(grid.spacing) < 1e9:
        # A horizon typed 1e300 m: more bonds than any memory holds (and reach^2 overflows).
        return 2**63
    half = [min(n - 1, math.floor(reach / h)) for n, h in zip(grid.counts, grid.spacing)]
    if math.prod(2 * k + 1 for k in half) > 10**7:
        return math.prod(2 * k + 1 for k in half)
    axes = [np.arange(-k, k + 1) * h for k, h in zip(half, grid.spacing)]
    r2 = sum(a**2 for a in np.meshgrid(*axes, indexing="ij", sparse=True))
    return int((r2 < reach**2).sum()) - 1


def _notch_segments(case: Case, grid: Grid, spacing: float) -> list[tuple]:
    """The notches' segments (x0, y0, x1, y1) in the (x, y) plane (one per segment of a
    polyline, in order); one through a node is an error, as which side that node lies on is
    undefined. In 3D a notch spans its z extent (the whole thickness by default): a node counts
    as on it when its (x, y) is and its z lies in that extent."""
    notches = []
    for k, nt in enumerate(case.notch):
        for seg in nt.segments:
            d = segment_distance(grid.positions[:, :2], seg)
            if grid.dim == 3:
                z0, z1 = _notch_z(case, nt)
                z = grid.positions[:, 2]
                d = np.where((z >= z0 - 1e-6 * spacing) & (z <= z1 + 1e-6 * spacing), d, np.inf)
            if d.min() < 1e-6 * spacing:
                raise CaseError(
                    f"notch[{k}]: passes through node(s) at {grid.positions[np.argmin(d)].tolist()}; "
                    "shift it between node rows (by half a spacing)"
                )
            notches.append(seg)
    return notches


def _notch_z(case: Case, notch) -> tuple[float, float]:
    return tuple(notch.z) if notch.z is not None else tuple(case.geometry.z_range)


def _segment_z(case: Case) -> list[tuple[float, float]]:
    """3D: the z extent of each notch segment (`_notch_segments`' order), its notch's."""
    return [_notch_z(case, nt) for nt in case.notch for _ in nt.segments]


def _notch_polygons(case: Case, grid: Grid, spacing: float) -> list[shapes.PlanarPolygon]:
    """The polygon notches (3D), in case order; one through a node is an error, as for a
    segment: a node within 1e-6 spacings of the plane and of the polygon."""
    polygons = []
    for k, nt in enumerate(case.notch):
        if nt.polygon is None:
            continue
        polygon = nt.plane
        tol = 1e-6 * spacing
        on = (np.abs(polygon.heights(grid.positions)) < tol) & polygon.covers(grid.positions, tol)
        if on.any():
            raise CaseError(
                f"notch[{k}].polygon: passes through node(s) at {grid.positions[np.argmax(on)].tolist()}; "
                "shift it between node layers (by half a spacing)"
            )
        polygons.append(polygon)
    return polygons


def _crack_surfaces(case: Case, grid: Grid, notches: list[tuple], polygons: list) -> list[SurfaceInput]:
    """The notches as the engine takes them: 2D segments; 3D rectangles (corner, edge along the
    segment, edge along z), each over its notch's z extent, and the polygons by their vertices."""
    if grid.dim == 2:
        return [SurfaceInput("segment", tuple(seg)) for seg in notches]
    surfaces = [
        SurfaceInput("rectangle", (x0, y0, z0, x1 - x0, y1 - y0, 0.0, 0.0, 0.0, z1 - z0))
        for (x0, y0, x1, y1), (z0, z1) in zip(notches, _segment_z(case))
    ]
    return surfaces + [SurfaceInput("polygon", tuple(p.vertices.ravel().tolist())) for p in polygons]


def _rise_time(load) -> float:
    return load.rise_time if load.amplitude == "ramp" else 0.0


def _tractions(case: Case, grid: Grid, pd_nodes, faces, labels) -> list[LoadInput]:
    """The tractions: body loads on their PD nodes, returned; on FPM faces, added to `faces`
    (a pressure p as t = -p n with each face's outward normal n)."""
    loads = []
    dim = grid.dim

    def load_faces(on, t):
        t_cols = slice(2 + dim, 2 + 2 * dim)
        if t.pressure is not None:
            faces[on, t_cols] -= t.pressure * faces[on, 1 : 1 + dim]
        else:
            faces[on, t_cols] += t.value
        faces[on, 2 + 2 * dim] = _rise_time(t)

    for k, t in enumerate(case.traction):
        key = f"traction[{k}]"
        if t.group is not None:
            if t.pressure is not None and pd_nodes[grid.boundary_load(key, t.group)[0]].any():
                _pressure_needs_normals(key, "the PD cells along a mesh group")
            loads += _group_traction(grid, key, t, pd_nodes)
            if faces is not None:
                load_faces(np.isin(faces[:, 0].astype(int), grid.group_boundary_nodes(t.group)), t)
            continue
        idx, edge = traction_nodes(grid, key, t, faces, labels)
        # The traction acts on whichever node kind sits on the edge. PD: a body force on the
        # outermost row, b = t/h (the traction spread over the depth h of that row's cells).
        # FPM: the traction of that edge's faces (the finite-calculus boundary of Oñate et al. 2001).
        on_pd = idx[pd_nodes[idx]]
        if on_pd.size:
            if edge not in EDGE_AXIS:
                _pressure_needs_normals(key, "PD nodes off the bounding box's edges")
            axis, side = EDGE_AXIS[edge]
            h = grid.spacing[axis]
            value = t.value if t.pressure is None else [-t.pressure * side * (d == axis) for d in range(dim)]
            b = [v / h for v in value]
            if not all(math.isfinite(v) for v in b):
                raise CaseError(
                    f"{key}.value: {value} Pa over the row spacing {h:.4g} m is a body "
                    "force beyond floating point; give a traction in Pa of a physical size"
                )
            loads.append(LoadInput(on_pd.astype(np.uint32), b, t.amplitude, _rise_time(t)))
        if faces is not None:
            load_faces(
                np.array([lb == edge for lb in labels], dtype=bool) & np.isin(faces[:, 0].astype(int), idx), t
            )
    return loads


def _pressure_needs_normals(key: str, where: str):
    raise CaseError(
        f"{key}.pressure: {where} have no boundary normal for it; load them with a traction "
        "vector (value = [tx, ty]), or make them FPM nodes"
    )


def _group_traction(grid: MeshBody, key: str, t: Traction, pd_nodes) -> list[LoadInput]:
    """A traction on a mesh's boundary group on its PD cells: b = t L / A per cell
    (`MeshBody.boundary_load`), one engine load per distinct L / A (the engine's loads are
    uniform on their node sets; a structured mesh has one). FPM boundary nodes take it as
    their faces' traction (`_tractions`)."""
    cells, factor = grid.boundary_load(key, t.group)
    on_pd = pd_nodes[cells]
    cells, factor = cells[on_pd], factor[on_pd]
    loads = []
    for f in np.unique(factor):
        b = [v * float(f) for v in t.value]
        if not all(math.isfinite(v) for v in b):
            raise CaseError(
                f"{key}.value: {t.value} Pa over the cells along {t.group!r} is a body force beyond "
                "floating point; give a traction in Pa of a physical size"
            )
        loads.append(LoadInput(cells[factor == f].astype(np.uint32), b, t.amplitude, _rise_time(t)))
    return loads


def _constraints(case: Case, grid: Grid) -> list[ConstraintInput]:
    constraints = []
    for k, cs in enumerate(case.constraint):
        idx = grid.select(f"constraint[{k}]", cs).astype(np.uint32)
        if cs.displacement is not None:
            motion, value = "displacement", cs.displacement
        else:
            motion, value = "velocity", cs.velocity
        components = {"x": [0], "y": [1], "z": [2], "both": [0, 1], "all": list(range(grid.dim))}
        for component in components[cs.component]:
            constraints.append(ConstraintInput(idx, component, motion, value))
    return constraints


def _initial_velocity(case: Case, grid: Grid) -> np.ndarray | None:
    if not case.initial_velocity:
        return None
    v0 = np.zeros((grid.nodes, grid.dim))
    for k, iv in enumerate(case.initial_velocity):
        v0[grid.select(f"initial_velocity[{k}]", iv)] = iv.value
    return v0


def _pd_input(case: Case, grid: Grid, spacing: float, notches: list[SurfaceInput]) -> PdInput:
    delta = horizon_of(case, grid)
    if not delta > spacing:
        raise CaseError(
            f"discretization.horizon: {delta} m is not larger than the grid spacing {spacing:.4g} m; "
            "use 3 to 4 spacings"
        )
    c, s0 = material_constants(case, delta)
    no_fail = np.zeros(grid.nodes, dtype=bool)
    for k, r in enumerate(case.no_fail):
        no_fail[grid.select(f"no_fail[{k}]", r)] = True
    return PdInput(
        law=case.material.model,
        micromodulus=c,
        critical_stretch=s0,
        softening_ratio=case.material.softening_ratio,
        horizon=delta,
        spacing=spacing,
        notches=notches,
        no_fail=no_fail,
        breaking=case.run.breaking,
        bonds_past_horizon=case.discretization.bonds_past_horizon,
        surface_correction=(
            uniaxial_strain_modulus(case) if case.discretization.surface_correction == "energy" else None
        ),
    )


def _material_name(case: Case, k: int) -> str:
    """Entry k of [[material]] as outputs call it."""
    name = getattr(case.materials[k], "name", "")
    return name or f"material {k}"


def material_of_nodes(case: Case, grid: Body) -> np.ndarray:
    """Per node its [[material]] entry (0: the body's): each further entry takes the nodes of
    its region, a later one over an earlier one."""
    of_node = np.zeros(grid.nodes, dtype=np.uint8)
    for k, m in enumerate(case.more_materials, start=1):
        of_node[grid.select(f"material[{k}]", m.region)] = k
    return of_node


def _pd_zone_clear_of_interfaces(
    case: Case, grid: Body, pd_nodes: np.ndarray, of_node: np.ndarray, reach: float
):
    """Refuse a PD node bonded to an FPM node of another material: a PD zone that ends at a
    material interface reflects waves as a stiffer interface would (the PD bonds across it and
    the FPM interface layer's traction condition both act there; tests/test_materials.py), so
    the PD zone must reach a horizon past the interface or stop a horizon short of it."""
    from scipy.spatial import cKDTree

    fpm = np.nonzero(~pd_nodes)[0]
    pd = np.nonzero(pd_nodes)[0]
    if fpm.size == 0 or pd.size == 0:
        return
    near = cKDTree(grid.positions[fpm]).query_ball_point(grid.positions[pd], reach)
    for i, partners in zip(pd, near):
        other = [j for j in fpm[partners] if of_node[j] != of_node[i]]
        if other:
            j = other[0]
            raise CaseError(
                f"pd_zone: the PD node at {grid.positions[i].tolist()} m ({_material_name(case, of_node[i])}) "
                f"bonds to the FPM node at {grid.positions[j].tolist()} m ({_material_name(case, of_node[j])}); "
                "a PD zone may not end at a material interface: extend it a horizon past the interface "
                "or stop it a horizon short of it"
            )


def _materials_input(case: Case, grid: Body, pd: PdInput | None) -> MaterialsInput | None:
    """The engine's materials of a body of several (None for one)."""
    if not case.more_materials:
        return None
    if len(case.materials) > 256:
        raise CaseError("material: at most 256 [[material]] entries")
    constants = [material_constants(case, pd.horizon, m) for m in case.materials] if pd else []
    return MaterialsInput(
        of_node=material_of_nodes(case, grid),
        density=[m.density for m in case.materials],
        micromodulus=[c for c, _ in constants],
        critical_stretch=[s0 for _, s0 in constants],
        youngs_modulus=[m.E for m in case.materials],
        poisson_ratio=[m.nu for m in case.materials],
    )


def _switching_input(case: Case, spacing: float) -> SwitchingInput:
    sw = case.switching
    buffer = spacing if sw.buffer is None else sw.buffer
    check_every = sw.check_every or _switch_check_interval(case, spacing)
    scan_every = SCAN_PER_CHECKS * check_every if sw.scan_every is None else sw.scan_every
    return SwitchingInput(sw.chi, buffer, sw.measure, check_every, scan_every)


def _step_count(case: Case, engine) -> int:
    """The steps of the run: time.steps, or time.end in whole time steps (0 for a static solve).
    Refused: a time step that is not positive and finite, and runs beyond MAX_STEPS."""
    t, static = case.time, case.run.kind == "static"
    if not 0 < engine.dt < math.inf and not static:
        raise CaseError(
            f"time.dt: the time step is {engine.dt:.4g} s (stable step {engine.dt_stable:.4g} s); "
            "check material.E, material.density and the spacing"
        )
    if static:
        steps = 0
    elif t.steps is not None:
        steps = t.steps
    else:
        n = t.end / engine.dt
        if n < 1 - 1e-9:
            # Less than one step: rounded down the run computes nothing, rounded up it ends
            # later than asked by more than its own length.
            raise CaseError(
                f"time.end: {t.end:.4g} s is shorter than one time step ({engine.dt:.4g} s); give "
                f"time.end of at least {engine.dt:.4g} s, or time.steps"
            )
        steps = math.ceil(n - 1e-9) if n < MAX_STEPS else MAX_STEPS + 1
    if steps > MAX_STEPS:
        key = "time.steps" if t.steps is not None else "time.end"
        raise CaseError(
            f"{key}: more than {MAX_STEPS:.0e} steps of {engine.dt:.4g} s; shorten the run or check time.dt"
        )
    return steps
