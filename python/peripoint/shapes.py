"""2D bodies of any shape: the case's primitives as shapely geometry, and the node grid clipped
to the body.

A body is its base shape (`[geometry]`: a rectangle x, y, a polygon with holes, or a circle),
united with every `[[geometry.add]]` and less every `[[geometry.cut]]`:
body = (base ∪ add[0] ∪ ...) \\ (cut[0] ∪ ...). shapely is imported here only, so that a plain
rectangle (the grid of today, no clipping) never loads it.
"""

from __future__ import annotations

import math

import numpy as np

from .crack import inside_polygon, segment_distance

# A circle is the regular polygon of 4 x CIRCLE_QUAD_SEGMENTS sides inscribed in it (shapely's
# buffer): its sides lie at most r (1 - cos(pi / 256)) = 7.5e-5 r inside the circle and its area
# is short by (2 pi / 256)^2 / 6 = 1.0e-4 of pi r^2, far below what a grid of spacing h >= r / 100
# resolves (a cell cut by the boundary is off by up to h / r of the circle's area).
CIRCLE_QUAD_SEGMENTS = 64


def primitive(shape):
    """One primitive of the case (a `case.Shape` or the base keys of `[geometry]`) as a shapely
    polygon: the rectangle x, y, the polygon with its holes, or the circle."""
    import shapely

    if shape.polygon is not None:
        return shapely.Polygon(shape.polygon, shape.holes or None)
    if shape.centre is not None:
        return shapely.Point(shape.centre).buffer(shape.radius, quad_segs=CIRCLE_QUAD_SEGMENTS)
    (x0, x1), (y0, y1) = shape.x, shape.y
    return shapely.box(x0, y0, x1, y1)


def invalid_reason(shape) -> tuple[str, str] | None:
    """Why a primitive's polygon is no area (None: it is one), and the key to name: 'polygon'
    for its outline, 'holes' for a hole. shapely's reason names the point, e.g.
    'Self-intersection[0.5 0.5]'."""
    if shape.polygon is None:
        return None  # rectangles and circles are valid by their keys' bounds
    import shapely

    outline = shapely.Polygon(shape.polygon)
    if not outline.is_valid or outline.area == 0:
        return "polygon", _reason(outline)
    for k, hole in enumerate(shape.holes or []):
        ring = shapely.Polygon(hole)
        if not ring.is_valid or ring.area == 0:
            return "holes", f"hole {k}: {_reason(ring)}"
    whole = primitive(shape)
    if not whole.is_valid:
        return "holes", _reason(whole)
    return None


def _reason(polygon) -> str:
    import shapely

    if polygon.convex_hull.area == 0:
        return "its points lie on one line (no area)"
    return shapely.is_valid_reason(polygon).replace("[", " at [", 1)


def where(geometry) -> str:
    """A short place for messages: the centre of a geometry's bounding box in m."""
    x0, y0, x1, y1 = geometry.bounds
    return f"({0.5 * (x0 + x1):.4g}, {0.5 * (y0 + y1):.4g}) m"


def outside(body, points) -> str | None:
    """Where a polyline leaves the body (None: it lies in it, boundary included): a point of the
    part outside, in m. Parts shorter than 1e-4 of the body's size count as in: a notch drawn
    from a point of a circular hole's edge starts up to 7.5e-5 r off the polygon standing for the
    circle (CIRCLE_QUAD_SEGMENTS), and cuts no bond there, a grid being far coarser than that."""
    import shapely

    line = shapely.LineString(points)
    x0, y0, x1, y1 = body.bounds
    out = line.difference(body)
    if out.is_empty or out.length <= 1e-4 * max(x1 - x0, y1 - y0):
        return None
    x, y = shapely.get_coordinates(out)[0]
    return f"({x:.4g}, {y:.4g}) m"


def clip_grid(
    body, positions: np.ndarray, volumes: np.ndarray, spacing, thickness
) -> tuple[np.ndarray, np.ndarray]:
    """The nodes of a bounding-box grid that the body keeps, and their volumes.

    The rule: a node is kept when it lies in the body (inside or on its boundary), and its
    volume is the part of its cell inside the body, area(cell ∩ body) x thickness (the cell is
    the dx x dy square centred on the node). Why: a node stands for the material around it, so
    a node outside the body would put material where there is none, and a cut cell keeps the
    mass and stiffness it really has. A node on a straight edge of a vertex-centred grid keeps
    half a cell (a corner a quarter), where the plain box of `_core.grid_2d` gives its edge
    nodes whole cells: a rectangle traced as a polygon has the box's nodes, not all its
    volumes. What this drops is the material of
    cells whose node lies outside: every point of it lies within half a cell diagonal,
    w = sqrt(dx^2 + dy^2) / 2, of the boundary, so the volumes sum to the body's area less at
    most its inner strip of width w (about the boundary's length x w), and never to more.

    Only cells that the boundary crosses are intersected (shapely's vectorised functions on the
    array of cells); the others keep the grid's volume (`volumes`, dx dy x thickness). In 3D
    (an extruded shape) `positions` are the nodes of every layer and `thickness` each node's
    cell depth: the prism's cut cells keep area(cell ∩ body) x depth."""
    import shapely

    x, y = positions[:, 0], positions[:, 1]
    shapely.prepare(body)
    keep = shapely.intersects_xy(body, x, y)
    index = np.nonzero(keep)[0]
    dx, dy = spacing
    cells = shapely.box(x[index] - 0.5 * dx, y[index] - 0.5 * dy, x[index] + 0.5 * dx, y[index] + 0.5 * dy)
    boundary = body.boundary
    shapely.prepare(boundary)
    cut = shapely.intersects(boundary, cells)
    kept = volumes[index].copy()
    depth = np.broadcast_to(thickness, volumes.shape)[index]
    kept[cut] = shapely.area(shapely.intersection(cells[cut], body)) * depth[cut]
    return index, kept


# A ring vertex where the boundary turns by more than this is a corner: the boundary nodes near
# it take one face per side, as a rectangle's corner nodes take two. The polygon standing for a
# circle turns by 360 / 256 = 1.4 degrees at each vertex and a polygon drawn by hand turns by
# tens of degrees at its corners; 20 degrees (a regular polygon of 18 sides) lies between.
CORNER_ANGLE = np.radians(20.0)


def boundary_faces(body, positions, kept, counts, spacing) -> tuple[np.ndarray, np.ndarray]:
    """The FPM traction faces of a grid clipped to `body`: their nodes (indices into
    `positions`, the kept nodes; `kept` are their indices in the bounding-box grid of `counts`
    nodes, x fastest) and outward unit normals n.

    Which nodes: those with a missing axis neighbour, i.e. a grid neighbour at +-dx or +-dy
    that the body does not keep. These are the nodes whose clouds are one-sided, the rows that
    bound the discrete body: each lies less than one spacing from the boundary, along the axis
    of its missing neighbour. The nodes whose cell the boundary cuts would miss a whole edge
    where it runs just past half a cell beyond a row (the row is then the outermost one, but
    its cells are whole), and nodes missing only a diagonal neighbour lie up to sqrt(2) spacings
    in, where a traction condition would stand in for the boundary at too great a depth.

    Which faces: one per side of the boundary (a ring's part between corners, CORNER_ANGLE)
    that a segment from the node to a missing neighbour leaves the body through; a node near a
    convex corner of a polygon takes two, as a rectangle's corner nodes do. The normal of a face
    is the side's at the point of the side nearest the node, interpolated between the vertex
    normals (the bisectors of the segments meeting there) along the segment, so that on the
    polygon standing for a circle it is the circle's radial normal (to 1e-4 rad) rather than a
    segment's, up to 0.7 degrees off it. Holes are rings too: their normals point into the hole."""
    import shapely

    segments = _boundary_segments(body)
    a, b, seg_normal, side, _ = segments
    nx, ny = counts
    present = np.zeros(nx * ny, dtype=bool)
    present[kept] = True
    i, j = kept % nx, kept // nx
    rays_node, rays_dir = [], []
    for direction, (di, dj) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
        ni, nj = i + di, j + dj
        inside_grid = (ni >= 0) & (ni < nx) & (nj >= 0) & (nj < ny)
        missing = ~inside_grid
        missing[inside_grid] = ~present[(nj * nx + ni)[inside_grid]]
        rays_node.append(np.nonzero(missing)[0])
        rays_dir.append(np.full(missing.sum(), direction))
    rays_node, rays_dir = np.concatenate(rays_node), np.concatenate(rays_dir)
    unit = np.array([(-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0)])[rays_dir]
    length = np.where(rays_dir < 2, spacing[0], spacing[1])
    start = positions[rays_node]
    end = start + unit * length[:, None]
    tree = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
    ray_of, seg_of = tree.query(shapely.linestrings(np.stack([start, end], axis=1)), predicate="intersects")
    t = _exit_distance(start[ray_of], unit[ray_of], length[ray_of], a[seg_of], b[seg_of], seg_normal[seg_of])
    ok = t >= 0
    ray_of, seg_of = ray_of[ok], seg_of[ok]
    # Per ray the first crossing; at a vertex (crossings within 1e-9 of the ray's length) the
    # segment it leaves through most squarely.
    first_t = np.round(t[ok] / length[ray_of] * 1e9)
    order = np.lexsort((-(seg_normal[seg_of] * unit[ray_of]).sum(axis=1), first_t, ray_of))
    ray_of, seg_of = ray_of[order], seg_of[order]
    first = np.r_[True, ray_of[1:] != ray_of[:-1]]
    node_side = np.unique(np.column_stack([rays_node[ray_of[first]], side[seg_of[first]]]), axis=0)
    normals = _side_normals(positions[node_side[:, 0]], node_side[:, 1], segments)
    return node_side[:, 0], normals, node_side[:, 1]


def _boundary_segments(body):
    """The boundary as segments a -> b with the material on their left (shapely's orientation:
    exteriors counter-clockwise, holes clockwise), their outward normals, the side each belongs
    to (the rings cut at their corners) and the outward normals at their two ends: the
    bisector of the two segments' normals at a vertex within a side, the segment's own at a
    corner."""
    import shapely

    a, b, normals, side, n_start, n_end = [], [], [], [], [], []
    sides = 0
    for polygon in shapely.get_parts(shapely.orient_polygons(body)):
        for ring in (polygon.exterior, *polygon.interiors):
            pts = np.asarray(ring.coords)[:-1]
            pts = pts[np.any(np.roll(pts, -1, axis=0) != pts, axis=1)]  # no repeated points
            d = np.roll(pts, -1, axis=0) - pts
            normal = np.column_stack([d[:, 1], -d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
            before = np.roll(d, 1, axis=0)  # the segment ending at each one's start
            turn = np.arctan2(before[:, 0] * d[:, 1] - before[:, 1] * d[:, 0], (before * d).sum(axis=1))
            corner = np.abs(turn) > CORNER_ANGLE
            # Side k runs from corner k to the next one; a ring without corners is one side.
            ring_side = np.cumsum(corner) - 1 if corner.any() else np.zeros(len(pts), dtype=int)
            ring_side[ring_side < 0] = ring_side.max()  # the part before the first corner: the last side
            bisector = normal + np.roll(normal, 1, axis=0)
            bisector /= np.hypot(bisector[:, 0], bisector[:, 1])[:, None]
            start_normal = np.where(corner[:, None], normal, bisector)
            end_normal = np.where(np.roll(corner, -1)[:, None], normal, np.roll(bisector, -1, axis=0))
            a.append(pts)
            b.append(np.roll(pts, -1, axis=0))
            normals.append(normal)
            side.append(ring_side + sides)
            n_start.append(start_normal)
            n_end.append(end_normal)
            sides += ring_side.max() + 1
    joined = [np.concatenate(x) for x in (a, b, normals, side, n_start, n_end)]
    return (*joined[:4], tuple(joined[4:]))


def _cross(u, v):
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]


def _exit_distance(p, e, length, a, b, normal):
    """Where the rays p + t e (0 <= t <= length) leave the body through the segments a -> b
    (outward `normal`): t, or -1 where a ray runs along a segment or enters through it."""
    d = b - a
    denom = _cross(e, d)
    tol = 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(a - p, d) / denom
        s = _cross(a - p, e) / denom
    hit = (np.abs(denom) > tol * np.hypot(d[:, 0], d[:, 1])) & ((normal * e).sum(axis=1) > tol)
    hit &= (t >= -tol * length) & (t <= (1 + tol) * length) & (s >= -tol) & (s <= 1 + tol)
    return np.where(hit, np.maximum(t, 0.0), -1.0)


def _side_normals(points, sides, segments):
    """The outward normal of side `sides[k]` at its point nearest `points[k]`: the end normals
    of the nearest segment interpolated linearly to that point, normalised."""
    a, b, _, side, (n_start, n_end) = segments
    out = np.empty_like(points)
    for s in np.unique(sides):
        at = np.nonzero(sides == s)[0]
        seg = np.nonzero(side == s)[0]
        d = b[seg] - a[seg]
        rel = points[at, None, :] - a[seg][None, :, :]
        u = np.clip((rel * d).sum(axis=2) / (d * d).sum(axis=1), 0.0, 1.0)
        gap = rel - u[:, :, None] * d[None, :, :]
        near = np.argmin((gap * gap).sum(axis=2), axis=1)
        w = u[np.arange(len(at)), near][:, None]
        n = (1.0 - w) * n_start[seg][near] + w * n_end[seg][near]
        out[at] = n / np.hypot(n[:, 0], n[:, 1])[:, None]
    return out


# --- FPM boundary nodes on curved and slanted boundaries --------------------------------------
# Where the grid clipped to a curved or slanted side leaves its outermost nodes in an irregular
# staircase up to a spacing inside the boundary, the collocated traction rows make the FPM
# system unstable: on a plate with a circular hole in tension the peak hoop stress jumped
# between 0.5 and 43 times the load from one spacing to the next. With the boundary nodes on
# the boundary itself, a spacing apart along it, and no grid node closer to it than FITTED_GAP
# spacings, the same problem converges monotonically to Howland's factor (tests/test_shapes.py,
# benches/bench_fpm_convergence.py), as collocation methods put the nodes that carry a boundary
# condition on the boundary (Oñate, Idelsohn, Zienkiewicz & Taylor 1996).
# The gap: a grid node nearer the boundary than about half a spacing would sit between the
# boundary node and the next row, the cloud of each nearly collinear with its neighbours'.
FITTED_GAP = 0.5


def off_axis_sides(body) -> np.ndarray:
    """The sides of the body's boundary (`_boundary_segments`) that are curved or slanted: some
    segment's normal is not along x or y (to 1e-9). The others, straight along an axis, keep the
    grid's rows as their boundary nodes, as a box's edges do."""
    _, _, normal, side, _ = _boundary_segments(body)
    along = np.abs(np.abs(normal).max(axis=1) - 1.0) <= 1e-9
    off = np.zeros(side.max() + 1, dtype=bool)
    np.logical_or.at(off, side, ~along)
    return np.nonzero(off)[0]


def nodes_on_sides(body, sides, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boundary nodes along the given sides of the body (ids of `_boundary_segments`): points
    on the side about `spacing` apart along it (a closed ring, a hole's edge, in a multiple of 4
    nodes from its rightmost vertex, so that a circle's nodes are symmetric about both axes through
    its centre; an open side between two corners at the midpoints of equal parts, clear of the
    corners, whose normals are two), with the side's outward normal there (interpolated
    between the vertex normals, `_side_normals`). Returns points (m, 2), normals (m, 2) and the
    side of each."""
    a, b, _, side, (n_start, n_end) = _boundary_segments(body)
    points, normals, side_of = [], [], []
    for s in sides:
        seg = _chained(a, b, np.nonzero(side == s)[0])
        closed = np.allclose(b[seg[-1]], a[seg[0]], rtol=0.0, atol=1e-12 * max(1.0, np.abs(a).max()))
        length = np.hypot(*(b[seg] - a[seg]).T)
        ends = np.r_[0.0, np.cumsum(length)]
        total = ends[-1]
        if closed:
            n = 4 * max(1, round(total / (4 * spacing)))
            start = ends[np.lexsort((a[seg, 1], -a[seg, 0]))[0]]  # the rightmost vertex
            at = np.mod(start + total * np.arange(n) / n, total)
        else:
            n = max(1, round(total / spacing))
            at = total * (np.arange(n) + 0.5) / n
        j = np.clip(np.searchsorted(ends, at, side="right") - 1, 0, len(seg) - 1)
        w = ((at - ends[j]) / length[j])[:, None]
        k = seg[j]
        points.append(a[k] + w * (b[k] - a[k]))
        nrm = (1.0 - w) * n_start[k] + w * n_end[k]
        normals.append(nrm / np.hypot(nrm[:, 0], nrm[:, 1])[:, None])
        side_of.append(np.full(n, s))
    if not points:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=int)
    return np.concatenate(points), np.concatenate(normals), np.concatenate(side_of)


def _chained(a, b, seg) -> np.ndarray:
    """The segments of one side in their order along it (a side's segments are contiguous along
    its ring, but the side through a ring's first vertex is split in the arrays)."""
    if len(seg) == 1:
        return seg
    starts = {tuple(a[k]): k for k in seg}
    ends = {tuple(b[k]) for k in seg}
    first = next((k for k in seg if tuple(a[k]) not in ends), seg[0])
    out = [first]
    while len(out) < len(seg):
        out.append(starts[tuple(b[out[-1]])])
    return np.array(out)


def side_lines(body, sides):
    """The given sides of the body as one shapely geometry of lines (for distances to them)."""
    import shapely

    a, b, _, side, _ = _boundary_segments(body)
    keep = np.isin(side, sides)
    return shapely.multilinestrings(np.stack([a[keep], b[keep]], axis=1))


# --- planar polygons in 3D (polygon notches) ----------------------------------------------------
# How far a polygon notch's vertices may lie off their plane, relative to its size (the diagonal
# of their bounding box): room for coordinates typed to six digits, and far below any spacing
# the polygon could be drawn on (a node would have to lie within 1e-6 of its size of the plane
# for the leftover to decide a bond).
PLANAR_TOLERANCE = 1e-6


class PlanarPolygon:
    """A polygon in 3D and the plane it lies in: the plane that fits its vertices best (through
    their centroid, its normal the direction they spread least along), two unit axes in it and
    the vertices' coordinates on them. The engine's `geometry::PlanarPolygon` cuts bonds with
    the same polygon; this one checks a case's polygon and finds the nodes at it."""

    def __init__(self, vertices):
        self.vertices = np.asarray(vertices, dtype=float).reshape(-1, 3)
        with np.errstate(over="ignore", invalid="ignore"):
            self.origin = self.vertices.mean(axis=0)
            centred = self.vertices - self.origin
            span = float(np.abs(centred).max())
            # hypot: no square to overflow however far apart the vertices are.
            self.size = float(np.hypot.reduce(np.ptp(self.vertices, axis=0)))
        if not (math.isfinite(span) and math.isfinite(self.size)):
            raise ValueError(f"the vertices {vertices} lie too far apart to place a plane through them")
        # The right singular vectors of the centred vertices (in units of the largest offset):
        # the two of the largest spread span the plane and the third is its normal; a bow-tie
        # gets its plane as a square does.
        _, _, basis = np.linalg.svd(centred / span if span > 0 else centred)
        self.axes, self.normal = basis[:2], basis[2]
        self.outline = centred @ self.axes.T

    def heights(self, points) -> np.ndarray:
        """Each point's signed distance from the plane, along the normal [m]."""
        return (np.asarray(points, dtype=float) - self.origin) @ self.normal

    def off_plane(self) -> tuple[int, float]:
        """The vertex farthest from the plane and its distance from it [m]."""
        d = np.abs(self.heights(self.vertices))
        k = int(np.argmax(d))
        return k, float(d[k])

    @property
    def area(self) -> float:
        """The area its outline encloses in the plane (shoelace; a bow-tie's lobes cancel)."""
        return _shoelace(self.outline)

    def is_simple(self) -> bool:
        """No two edges of the outline cross or touch but neighbours at their shared vertex."""
        import shapely

        return shapely.Polygon(self.outline).is_valid

    def covers(self, points, margin: float = 0.0) -> np.ndarray:
        """Whether each point's foot on the plane lies inside the polygon, or within `margin` [m]
        of its outline."""
        feet = (np.asarray(points, dtype=float) - self.origin) @ self.axes.T
        near = inside_polygon(feet, self.outline)
        if margin > 0.0:
            for a, b in zip(self.outline, np.roll(self.outline, -1, axis=0)):
                near |= segment_distance(feet, (*a, *b)) <= margin
        return near

    def area_within(self, lo, hi) -> float:
        """The area of its part inside the box [lo, hi]: the outline clipped by each of the box's
        six half-spaces in turn (Sutherland-Hodgman, exact for a convex clip region whatever
        the outline)."""
        points = self.vertices
        for axis in range(3):
            for bound, side in ((lo[axis], 1.0), (hi[axis], -1.0)):
                depth = side * (points[:, axis] - bound)  # >= 0 on the box's side
                kept = []
                for k in range(len(points)):
                    a, b = points[k], points[(k + 1) % len(points)]
                    da, db = depth[k], depth[(k + 1) % len(points)]
                    if da >= 0:
                        kept.append(a)
                    if (da >= 0) != (db >= 0):
                        kept.append(a + da / (da - db) * (b - a))
                if not kept:
                    return 0.0
                points = np.array(kept)
        # About its own centroid: the part lies in the box, however far off the polygon reaches.
        return _shoelace((points - points.mean(axis=0)) @ self.axes.T)


def _shoelace(outline: np.ndarray) -> float:
    x, y = outline[:, 0], outline[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))
