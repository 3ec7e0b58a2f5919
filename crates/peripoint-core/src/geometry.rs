//! Node clouds and the geometric tests the bonds need (pre-notches as crack surfaces).

use crate::error::{PeriError, Result};

/// Node positions stored as one array per coordinate (structure of arrays), the layout the
/// vectorised bond kernel reads.
#[derive(Debug, Clone)]
pub struct NodeCloud<const D: usize> {
    pub coords: [Vec<f64>; D],
    /// Node volume V = dx*dy*h in 2D [m^3].
    pub volumes: Vec<f64>,
}

impl<const D: usize> NodeCloud<D> {
    pub fn len(&self) -> usize {
        self.volumes.len()
    }
    pub fn is_empty(&self) -> bool {
        self.volumes.is_empty()
    }
    #[inline(always)]
    pub fn point(&self, i: usize) -> [f64; D] {
        std::array::from_fn(|d| self.coords[d][i])
    }

    pub fn from_points(points: &[[f64; D]], volumes: Vec<f64>) -> Result<Self> {
        if points.is_empty() {
            return Err(PeriError::input("geometry", "the node cloud is empty"));
        }
        if points.len() != volumes.len() {
            return Err(PeriError::input(
                "geometry",
                format!("{} positions but {} volumes", points.len(), volumes.len()),
            ));
        }
        for (i, p) in points.iter().enumerate() {
            if p.iter().any(|c| !c.is_finite()) {
                return Err(PeriError::input(
                    "geometry",
                    format!("node {i} has a non-finite position"),
                ));
            }
            if !(volumes[i].is_finite() && volumes[i] > 0.0) {
                return Err(PeriError::input(
                    "geometry",
                    format!("node {i} has volume {} (must be > 0)", volumes[i]),
                ));
            }
        }
        let coords = std::array::from_fn(|d| points.iter().map(|p| p[d]).collect());
        Ok(NodeCloud { coords, volumes })
    }
}

/// Where nodes sit in a regular grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Centring {
    /// Nodes at cell centres: n cells of size L/n, first node at L/(2n) (Ha & Bobaru's grid).
    Cell,
    /// Nodes on cell vertices: n nodes from edge to edge, spacing L/(n-1).
    Vertex,
}

/// A regular 2D grid over [lo, hi], `counts` nodes per axis, node volume dx*dy*thickness.
/// Node order is row-major (x fastest), which keeps bond partners close in memory.
pub fn regular_grid_2d(
    lo: [f64; 2],
    hi: [f64; 2],
    counts: [usize; 2],
    centring: Centring,
    thickness: f64,
) -> (NodeCloud<2>, [f64; 2]) {
    // The case schema checks `geometry.thickness`: positive.
    debug_assert!(thickness.is_finite() && thickness > 0.0);
    regular_grid(lo, hi, counts, centring, thickness)
}

/// A regular 3D grid over the box [lo, hi], `counts` nodes per axis, node volume dx*dy*dz.
/// Node order is x fastest, then z, then y (`NODE_ORDER_3D`).
pub fn regular_grid_3d(
    lo: [f64; 3],
    hi: [f64; 3],
    counts: [usize; 3],
    centring: Centring,
) -> (NodeCloud<3>, [f64; 3]) {
    regular_grid(lo, hi, counts, centring, 1.0)
}

/// The axes of a grid from the fastest-varying index to the slowest: x, then z, then y. A
/// row of x is contiguous, so 8 consecutive nodes share a family shape (stencil slices,
/// `crate::stencil`); with y slowest, the partners of a node lie at most delta/dy rows of
/// nx * nz nodes ahead however thick the body, so the pair loop's bands (`crate::pairs`) stay
/// short. With z slowest, as in a plate of a few layers, they would span most of the body.
pub const NODE_ORDER_3D: [usize; 3] = [0, 2, 1];

/// The grid axes of dimension D from the fastest-varying index to the slowest: in 2D x, then
/// y; in 3D `NODE_ORDER_3D`.
fn node_order(dims: usize) -> &'static [usize] {
    if dims == 3 {
        &NODE_ORDER_3D
    } else {
        &[0, 1]
    }
}

/// The grid of either dimension: node volume the product of the spacings times `depth` (the
/// thickness of a 2D plate, 1 in 3D).
fn regular_grid<const D: usize>(
    lo: [f64; D],
    hi: [f64; D],
    counts: [usize; D],
    centring: Centring,
    depth: f64,
) -> (NodeCloud<D>, [f64; D]) {
    // The case schema checks these: `geometry.x` / `geometry.y` (/ `geometry.z`) are increasing
    // ranges, `discretization.nodes` at least 2 a side (or a spacing dividing the body).
    let fewest = if centring == Centring::Vertex { 2 } else { 1 };
    debug_assert!((0..D).all(|d| hi[d] > lo[d] && counts[d] >= fewest));
    let spacing: [f64; D] = std::array::from_fn(|d| match centring {
        Centring::Cell => (hi[d] - lo[d]) / counts[d] as f64,
        Centring::Vertex => (hi[d] - lo[d]) / (counts[d] - 1) as f64,
    });
    let offset = if centring == Centring::Cell { 0.5 } else { 0.0 };
    let n: usize = counts.iter().product();
    let mut coords: [Vec<f64>; D] = std::array::from_fn(|_| Vec::with_capacity(n));
    for k in 0..n {
        // The grid index of node k along each axis, in `node_order`.
        let mut rest = k;
        for &d in node_order(D) {
            let i = rest % counts[d];
            rest /= counts[d];
            coords[d].push(lo[d] + (i as f64 + offset) * spacing[d]);
        }
    }
    let vol = spacing.iter().product::<f64>() * depth;
    (
        NodeCloud {
            coords,
            volumes: vec![vol; n],
        },
        spacing,
    )
}

/// A surface that bonds may not cross (a pre-notch or a declared crack).
pub trait CrackSurface<const D: usize>: Send + Sync {
    /// True when the straight bond from `a` to `b` crosses the surface.
    fn cuts(&self, a: [f64; D], b: [f64; D]) -> bool;
}

/// A boxed surface (the cuts of a case, of any shape) cuts as the surface does.
impl<const D: usize, T: CrackSurface<D> + ?Sized> CrackSurface<D> for Box<T> {
    fn cuts(&self, a: [f64; D], b: [f64; D]) -> bool {
        (**self).cuts(a, b)
    }
}

/// A straight 2D segment from `p` to `q`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub p: [f64; 2],
    pub q: [f64; 2],
}

#[inline]
fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

impl Segment {
    /// Distance from a point to the segment.
    pub fn distance(&self, x: [f64; 2]) -> f64 {
        let d = [self.q[0] - self.p[0], self.q[1] - self.p[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let t = if len2 > 0.0 {
            (((x[0] - self.p[0]) * d[0] + (x[1] - self.p[1]) * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let c = [self.p[0] + t * d[0] - x[0], self.p[1] + t * d[1] - x[1]];
        (c[0] * c[0] + c[1] * c[1]).sqrt()
    }
}

impl CrackSurface<2> for Segment {
    /// The bond's end points lie strictly on opposite sides of the segment's line and the
    /// crossing point lies on the closed segment, up to a relative tolerance of 1e-9 of its
    /// length. The tolerance settles, the same way for every bond, the case of a line passing
    /// exactly through an end of the segment (a notch tip between two diagonal nodes), which
    /// round-off would otherwise decide bond by bond. Nodes exactly on the segment are rejected
    /// when the cloud is built.
    fn cuts(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let o1 = orient(self.p, self.q, a);
        let o2 = orient(self.p, self.q, b);
        if !(o1 * o2 < 0.0) {
            return false;
        }
        let t = o1 / (o1 - o2);
        let x = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        let d = [self.q[0] - self.p[0], self.q[1] - self.p[1]];
        let tau =
            ((x[0] - self.p[0]) * d[0] + (x[1] - self.p[1]) * d[1]) / (d[0] * d[0] + d[1] * d[1]);
        (-1e-9..=1.0 + 1e-9).contains(&tau)
    }
}

/// A planar rectangle in 3D: the points corner + s a + t b, 0 <= s, t <= 1, with edges a and b
/// at right angles (a notch plane: through the thickness, or stopping inside the body).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rectangle {
    pub corner: [f64; 3],
    pub edges: [[f64; 3]; 2],
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

impl Rectangle {
    /// The plane's normal a x b (not normalised).
    fn normal(&self) -> [f64; 3] {
        cross(self.edges[0], self.edges[1])
    }
}

impl CrackSurface<3> for Rectangle {
    /// The bond's end points lie strictly on opposite sides of the rectangle's plane and the
    /// crossing point lies in the closed rectangle, up to a relative tolerance of 1e-9 of each
    /// edge: the rule of `Segment` (a bond through the rectangle's edge counts as cut, the
    /// same way for every bond).
    fn cuts(&self, a: [f64; 3], b: [f64; 3]) -> bool {
        let n = self.normal();
        let (da, db) = (dot(n, sub(a, self.corner)), dot(n, sub(b, self.corner)));
        if !(da * db < 0.0) {
            return false;
        }
        let t = da / (da - db);
        let x: [f64; 3] = std::array::from_fn(|d| a[d] + t * (b[d] - a[d]));
        let r = sub(x, self.corner);
        self.edges.iter().all(|&e| {
            let s = dot(r, e) / dot(e, e);
            (-1e-9..=1.0 + 1e-9).contains(&s)
        })
    }
}

/// How close to its outline a crossing point counts as on a `PlanarPolygon`, relative to the
/// polygon's size (the diagonal of its vertices' bounding box): the closed polygon, as the closed
/// rectangle of `Rectangle`, so that a bond through an edge is cut the same way for every bond
/// whatever the round-off of its crossing point.
pub const POLYGON_TOLERANCE: f64 = 1e-9;

/// A planar polygon in 3D: the region its outline encloses in its plane (a notch of any outline:
/// a penny, a triangle, an L). The plane, its in-plane axes and the outline in them are fixed at
/// construction; a bond's test is then a side test against the plane and a 2D point-in-polygon
/// test of the crossing point.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarPolygon {
    /// A point of the plane: the vertices' centroid.
    origin: [f64; 3],
    /// The plane's unit normal, by the right-hand rule of the vertex order.
    normal: [f64; 3],
    /// Unit in-plane axes u, v, with u x v = normal.
    axes: [[f64; 3]; 2],
    /// The vertices in (u, v) coordinates about `origin`, in order; the closing edge runs from
    /// the last back to the first.
    outline: Vec<[f64; 2]>,
    /// `POLYGON_TOLERANCE` x the polygon's size [m].
    tolerance: f64,
}

impl PlanarPolygon {
    /// The polygon through `vertices` in order. They are to lie in one plane and not to cross
    /// themselves (the case schema checks both); each is projected onto the plane of Newell's
    /// normal through their centroid. Refused: fewer than three vertices, a non-finite
    /// coordinate, no area (all vertices on one line).
    pub fn new(vertices: &[[f64; 3]]) -> Result<Self> {
        let refuse = |message: String| Err(PeriError::input("notch.polygon", message));
        if vertices.len() < 3 {
            return refuse(format!(
                "{} vertices; a polygon needs at least 3",
                vertices.len()
            ));
        }
        if vertices.iter().flatten().any(|c| !c.is_finite()) {
            return refuse("a vertex has a non-finite coordinate".into());
        }
        let count = vertices.len() as f64;
        let origin: [f64; 3] =
            std::array::from_fn(|d| vertices.iter().map(|v| v[d]).sum::<f64>() / count);
        let size = norm(std::array::from_fn(|d| {
            let (lo, hi) = vertices
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                    (l.min(v[d]), h.max(v[d]))
                });
            hi - lo
        }));
        // Newell's normal: the sum of the cross products of consecutive vertices (about the
        // centroid, which keeps it free of cancellation far from the origin) is twice the area
        // times the unit normal, for convex and non-convex outlines alike.
        let mut newell = [0.0; 3];
        for (k, &a) in vertices.iter().enumerate() {
            let b = vertices[(k + 1) % vertices.len()];
            let c = cross(sub(a, origin), sub(b, origin));
            newell = std::array::from_fn(|d| newell[d] + c[d]);
        }
        let twice_area = norm(newell);
        if !(twice_area > 1e-12 * size * size) {
            return refuse("its vertices lie on one line (no area)".into());
        }
        let normal = newell.map(|c| c / twice_area);
        // u across the coordinate axis the normal is least along: |e x n| >= sqrt(2/3), so u is
        // never the normalisation of a near-zero vector.
        let [nx, ny, nz] = normal.map(f64::abs);
        let least = if nx <= ny && nx <= nz {
            0
        } else if ny <= nz {
            1
        } else {
            2
        };
        let mut axis = [0.0; 3];
        axis[least] = 1.0;
        let e = cross(axis, normal);
        let u = e.map(|c| c / norm(e));
        let v = cross(normal, u);
        let outline = vertices
            .iter()
            .map(|&p| {
                let r = sub(p, origin);
                [dot(r, u), dot(r, v)]
            })
            .collect();
        Ok(PlanarPolygon {
            origin,
            normal,
            axes: [u, v],
            outline,
            tolerance: POLYGON_TOLERANCE * size,
        })
    }

    /// The outline's edges, the closing one last.
    fn edges(&self) -> impl Iterator<Item = Segment> + '_ {
        let next = self.outline.iter().cycle().skip(1);
        self.outline
            .iter()
            .zip(next)
            .map(|(&p, &q)| Segment { p, q })
    }

    /// Whether the in-plane point (u, v) lies in the closed polygon: inside by the even-odd rule
    /// (a ray from it along +u crosses the outline an odd number of times; an edge holds its
    /// lower end and not its upper one, so a ray through a vertex crosses once where the
    /// outline passes through it and an even number of times where it turns back), or within
    /// `tolerance` of an edge.
    fn holds(&self, x: [f64; 2]) -> bool {
        let crossings = self
            .edges()
            .filter(|s| {
                (s.p[1] > x[1]) != (s.q[1] > x[1])
                    && x[0] < s.p[0] + (x[1] - s.p[1]) / (s.q[1] - s.p[1]) * (s.q[0] - s.p[0])
            })
            .count();
        crossings % 2 == 1 || self.edges().any(|s| s.distance(x) <= self.tolerance)
    }
}

impl CrackSurface<3> for PlanarPolygon {
    /// The bond's end points lie strictly on opposite sides of the polygon's plane and the
    /// crossing point lies in the closed polygon (`POLYGON_TOLERANCE`): the rule of `Rectangle`,
    /// whose answers a rectangle drawn as a polygon gives. A bond with an end in the plane is
    /// not cut (nodes on a notch are refused when the body is built).
    fn cuts(&self, a: [f64; 3], b: [f64; 3]) -> bool {
        let (da, db) = (
            dot(self.normal, sub(a, self.origin)),
            dot(self.normal, sub(b, self.origin)),
        );
        if !(da * db < 0.0) {
            return false;
        }
        let t = da / (da - db);
        let r: [f64; 3] = std::array::from_fn(|d| a[d] + t * (b[d] - a[d]) - self.origin[d]);
        self.holds([dot(r, self.axes[0]), dot(r, self.axes[1])])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_grid_of_the_benchmark() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.1, 0.04], [400, 160], Centring::Cell, 1.0);
        assert_eq!(c.len(), 64_000);
        assert!((h[0] - 0.25e-3).abs() < 1e-15 && (h[1] - 0.25e-3).abs() < 1e-15);
        assert!((c.coords[0][0] - 0.125e-3).abs() < 1e-15);
        assert!((c.volumes[0] - 0.0625e-6).abs() < 1e-18);
    }

    #[test]
    fn vertex_grid_spans_the_edges() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.1, 0.04], [101, 42], Centring::Vertex, 1.0);
        assert_eq!(c.len(), 4242);
        assert!((h[1] - 0.04 / 41.0).abs() < 1e-15);
        assert!((c.coords[0][100] - 0.1).abs() < 1e-15);
        assert!((c.coords[1][4241] - 0.04).abs() < 1e-15);
    }

    #[test]
    fn box_grid_of_the_3d_benchmark() {
        // The coarse 3D plate of Ha & Bobaru: 100 x 40 x 2 mm at dx = 0.5 mm.
        let (c, h) = regular_grid_3d(
            [0.0, 0.0, 0.0],
            [0.1, 0.04, 0.002],
            [200, 80, 4],
            Centring::Cell,
        );
        assert_eq!(c.len(), 64_000);
        assert!(h.iter().all(|&s| (s - 0.5e-3).abs() < 1e-15));
        assert!((c.volumes[0] - 0.125e-9).abs() < 1e-22);
        // x fastest, then z, then y.
        assert!((c.coords[0][1] - 0.75e-3).abs() < 1e-15);
        assert!((c.coords[2][200] - 0.75e-3).abs() < 1e-15);
        assert!((c.coords[1][200 * 4] - 0.75e-3).abs() < 1e-15);
        assert!((c.coords[1][63_999] - 39.75e-3).abs() < 1e-15);
        assert!((c.coords[2][63_999] - 1.75e-3).abs() < 1e-15);
    }

    #[test]
    fn rectangle_crossing() {
        // A through-thickness notch plane y = 0.02 for x in [0, 0.05], z in [0, 0.002].
        let notch = Rectangle {
            corner: [0.0, 0.02, 0.0],
            edges: [[0.05, 0.0, 0.0], [0.0, 0.0, 0.002]],
        };
        assert!(notch.cuts([0.01, 0.019, 0.001], [0.01, 0.021, 0.001]));
        assert!(notch.cuts([0.01, 0.021, 0.0015], [0.011, 0.019, 0.0005]));
        // Past the tip, beside the plane, or not crossing it.
        assert!(!notch.cuts([0.051, 0.019, 0.001], [0.052, 0.021, 0.001]));
        assert!(!notch.cuts([0.01, 0.021, 0.001], [0.02, 0.022, 0.001]));
        // Through the tip line, whichever way round (the closed rectangle).
        assert!(notch.cuts([0.0499, 0.0199, 0.001], [0.0501, 0.0201, 0.001]));
        assert!(notch.cuts([0.0501, 0.0201, 0.001], [0.0499, 0.0199, 0.001]));
        // A notch that stops inside the thickness (z up to 1 mm) lets a bond below it pass.
        let part = Rectangle {
            corner: [0.0, 0.02, 0.0],
            edges: [[0.05, 0.0, 0.0], [0.0, 0.0, 0.001]],
        };
        assert!(part.cuts([0.01, 0.019, 0.0005], [0.01, 0.021, 0.0005]));
        assert!(!part.cuts([0.01, 0.019, 0.0015], [0.01, 0.021, 0.0015]));
    }

    /// A small xorshift generator: reproducible random numbers in [0, 1) without a dependency.
    struct Random(u64);

    impl Random {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn polygon(vertices: &[[f64; 3]]) -> PlanarPolygon {
        PlanarPolygon::new(vertices).expect("a valid polygon")
    }

    /// A bond along the axis `across` through the point `at`, 0.1 either side of it.
    fn through(at: [f64; 3], across: usize) -> ([f64; 3], [f64; 3]) {
        let (mut a, mut b) = (at, at);
        a[across] -= 0.1;
        b[across] += 0.1;
        (a, b)
    }

    #[test]
    fn a_square_polygon_cuts_as_the_rectangle() {
        // A tilted square, 0.5 a side: edges a and b at right angles, neither along an axis.
        let (c, a, b) = ([0.1, 0.2, 0.3], [0.3, 0.4, 0.0], [-0.24, 0.18, 0.4]);
        let rectangle = Rectangle {
            corner: c,
            edges: [a, b],
        };
        let at =
            |s: f64, t: f64| -> [f64; 3] { std::array::from_fn(|d| c[d] + s * a[d] + t * b[d]) };
        let square = polygon(&[at(0.0, 0.0), at(1.0, 0.0), at(1.0, 1.0), at(0.0, 1.0)]);
        let mut random = Random(0x2545_f491_4f6c_dd1d);
        let centre = at(0.5, 0.5);
        let (mut cut, mut crossing) = (0, 0);
        for _ in 0..20_000 {
            let p: [f64; 3] = std::array::from_fn(|d| centre[d] + 1.2 * (random.next() - 0.5));
            let q: [f64; 3] = std::array::from_fn(|d| centre[d] + 1.2 * (random.next() - 0.5));
            let expected = rectangle.cuts(p, q);
            assert_eq!(square.cuts(p, q), expected, "{p:?} -> {q:?}");
            let n = rectangle.normal();
            crossing += usize::from(dot(n, sub(p, c)) * dot(n, sub(q, c)) < 0.0);
            cut += usize::from(expected);
        }
        // The sample holds both kinds of plane crossing: through the square and beside it.
        assert!(
            cut > 2000 && crossing - cut > 2000,
            "{cut} cut of {crossing} crossing"
        );
        // Bonds through an edge's midpoint and through a corner: the closed polygon.
        let n = rectangle.normal();
        for x in [at(0.5, 0.0), at(1.0, 0.5), at(1.0, 1.0), at(0.0, 0.0)] {
            let (p, q) = (sub(x, n.map(|c| 0.3 * c)), sub(x, n.map(|c| -0.3 * c)));
            assert!(rectangle.cuts(p, q) && square.cuts(p, q) && square.cuts(q, p));
        }
    }

    #[test]
    fn a_triangle_cuts_the_bonds_through_it() {
        // The triangle of the plane x + y + z = 1 between the axes; normal (1, 1, 1) / sqrt(3).
        let triangle = polygon(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        let step = 0.1 / 3f64.sqrt();
        let across = |x: [f64; 3]| (x.map(|c| c - step), x.map(|c| c + step));
        let third = 1.0 / 3.0;
        for (x, cut) in [
            ([third, third, third], true),
            ([0.6, 0.2, 0.2], true),
            ([0.5, 0.5, 0.0], true), // an edge's midpoint: the closed triangle
            ([0.6, 0.6, -0.2], false),
            ([0.501, 0.501, -0.002], false), // just past that edge
            ([-0.1, 0.6, 0.5], false),
        ] {
            let (p, q) = across(x);
            assert_eq!(triangle.cuts(p, q), cut, "{x:?}");
            assert_eq!(triangle.cuts(q, p), cut, "{x:?} reversed");
        }
        // Both ends on one side, or one end in the plane: not cut.
        assert!(!triangle.cuts([0.1, 0.1, 0.1], [0.2, 0.2, 0.2]));
        assert!(!triangle.cuts([third, third, third], [0.5, 0.5, 0.5]));
    }

    #[test]
    fn an_l_shaped_polygon_keeps_the_bonds_through_its_notch() {
        // An L in the plane y = 0.5, drawn in (x, z): 2 x 2 less the square [1, 2] x [1, 2].
        let l = polygon(
            &[
                [0.0, 0.0],
                [2.0, 0.0],
                [2.0, 1.0],
                [1.0, 1.0],
                [1.0, 2.0],
                [0.0, 2.0],
            ]
            .map(|[x, z]| [x, 0.5, z]),
        );
        for ([x, z], cut) in [
            ([0.5, 0.5], true),
            ([1.5, 0.5], true),
            ([0.5, 1.5], true),
            ([1.0, 1.5], true),  // on the inner edge
            ([1.5, 1.0], true),  // on the other inner edge
            ([1.0, 1.0], true),  // at the reflex vertex
            ([1.5, 1.5], false), // the notch of the L
            ([1.2, 1.2], false),
            ([1.001, 1.8], false),
            ([2.5, 0.5], false),
            ([0.5, 2.5], false),
        ] {
            let (p, q) = through([x, 0.5, z], 1);
            assert_eq!(l.cuts(p, q), cut, "({x}, {z})");
        }
        // Oblique bonds: crossing the plane in the notch, and crossing it in the L's arm.
        assert!(!l.cuts([1.4, 0.4, 1.6], [1.6, 0.6, 1.4]));
        assert!(l.cuts([1.4, 0.4, 0.6], [1.6, 0.6, 0.4]));
        // A bond from a point of the plane: not cut, either way round.
        assert!(!l.cuts([0.5, 0.5, 0.5], [0.5, 0.6, 0.5]));
        assert!(!l.cuts([0.5, 0.4, 0.5], [0.5, 0.5, 0.5]));
    }

    #[test]
    fn a_polygon_needs_three_vertices_an_area_and_finite_coordinates() {
        assert!(PlanarPolygon::new(&[[0.0; 3], [1.0, 0.0, 0.0]]).is_err());
        assert!(PlanarPolygon::new(&[[0.0; 3], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]]).is_err());
        assert!(PlanarPolygon::new(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, f64::NAN, 0.0]]).is_err());
        // Far from the origin, a small triangle keeps its area (vertices about their centroid).
        let far = [
            [1e3, 1e3, 1e3],
            [1e3 + 1e-3, 1e3, 1e3],
            [1e3, 1e3 + 1e-3, 1e3],
        ];
        let (p, q) = through([1e3 + 2e-4, 1e3 + 2e-4, 1e3], 2);
        assert!(polygon(&far).cuts(p, q));
    }

    #[test]
    fn segment_crossing() {
        let s = Segment {
            p: [0.0, 0.0],
            q: [1.0, 0.0],
        };
        assert!(s.cuts([0.5, -0.1], [0.5, 0.1]));
        assert!(s.cuts([0.75, -0.25], [1.25, 0.25])); // crosses at x = 1.0 (closed end)
        assert!(!s.cuts([1.05, -0.1], [1.2, 0.1]));
        assert!(!s.cuts([0.5, 0.1], [0.6, 0.2]));
        // A line through the end point counts as crossing, whichever way round.
        let tip = Segment {
            p: [0.0, 0.02],
            q: [0.05, 0.02],
        };
        assert!(tip.cuts([0.049875, 0.019875], [0.050125, 0.020125]));
        assert!(tip.cuts([0.050125, 0.020125], [0.049875, 0.019875]));
        assert!((s.distance([2.0, 0.0]) - 1.0).abs() < 1e-15);
    }
}
