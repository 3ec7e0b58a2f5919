//! Fixed weighted least squares on a cloud (Oñate, Perazzo & Miquel 2001): the complete
//! quadratic p in coordinates scaled by the spacing, fitted with the normalised Gaussian weight;
//! p = (1, x, y, x^2, xy, y^2) in 2D and (1, x, y, z, x^2, xy, xz, y^2, yz, z^2) in 3D. The
//! weight is fixed per cloud (FLS, not MLS), so derivatives act on p only and the rows at the
//! star are exact for every quadratic field.

use super::clouds::{position, Clouds};
use crate::error::{PeriError, Result};
use crate::geometry::NodeCloud;
use nalgebra::DMatrix;
use rayon::prelude::*;
use std::fmt::Debug;

/// The complete quadratic basis in D dimensions: 1, the D coordinates, then the products
/// x_a x_b (a <= b) in lexicographic order of (a, b). A derivative row holds the weights of one
/// member in the D first derivatives d/dx_a at the star, then the D(D+1)/2 second derivatives
/// d2/dx_a dx_b in the same (a, b) order as the products:
/// 2D (d/dx, d/dy, d2/dx2, d2/dxdy, d2/dy2);
/// 3D (d/dx, d/dy, d/dz, d2/dx2, d2/dxdy, d2/dxdz, d2/dy2, d2/dydz, d2/dz2).
/// The fit is written once for every D; only the row's array length is named per dimension,
/// since stable Rust cannot compute an array length from D.
pub trait Basis<const D: usize> {
    /// Terms m of the basis: 6 in 2D, 10 in 3D.
    const TERMS: usize = 1 + D + D * (D + 1) / 2;
    /// `[f64; TERMS - 1]`.
    type Row: Copy + Default + Debug + PartialEq + Send + Sync + AsRef<[f64]> + AsMut<[f64]>;
}

/// The quadratic basis (the only one: the FPM of Oñate et al. is quadratic).
#[derive(Debug, Clone, Copy)]
pub struct Quadratic;

impl Basis<2> for Quadratic {
    type Row = [f64; 5];
}

impl Basis<3> for Quadratic {
    type Row = [f64; 9];
}

/// The derivative row of a fit in D dimensions.
pub type Row<const D: usize> = <Quadratic as Basis<D>>::Row;

/// The products x_a x_b of the basis, a <= b, in their order.
fn products<const D: usize>() -> impl Iterator<Item = (usize, usize)> {
    (0..D).flat_map(|a| (a..D).map(move |b| (a, b)))
}

/// Term `col` of the basis at the local coordinates x.
fn term<const D: usize>(x: [f64; D], col: usize) -> f64 {
    match col {
        0 => 1.0,
        c if c <= D => x[c - 1],
        c => {
            let (a, b) = products::<D>().nth(c - 1 - D).expect("a basis term");
            x[a] * x[b]
        }
    }
}

/// The derivatives at the star from the coefficients `alpha` of the fit in coordinates scaled
/// by h: d/dx_a = alpha_a / h, and d2/dx_a dx_b of alpha x_a x_b is 2 alpha / h^2 on the
/// diagonal, alpha / h^2 off it.
fn row<const D: usize>(alpha: impl Fn(usize) -> f64, h: f64) -> Row<D>
where
    Quadratic: Basis<D>,
{
    let mut g = Row::<D>::default();
    let out = g.as_mut();
    debug_assert_eq!(out.len() + 1, <Quadratic as Basis<D>>::TERMS);
    for a in 0..D {
        out[a] = alpha(1 + a) / h;
    }
    for (t, (a, b)) in products::<D>().enumerate() {
        let c = alpha(1 + D + t);
        out[D + t] = if a == b {
            2.0 * c / (h * h)
        } else {
            c / (h * h)
        };
    }
    g
}

/// Weight parameters: support radius r = q * (largest star distance), c = beta * r.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightParams {
    pub q: f64,
    pub beta: f64,
}

impl Default for WeightParams {
    /// q = 1.1, beta = 0.25: the "concentrated" weight. A Fourier (symbol) analysis of the
    /// assembled interior Navier operator on a uniform grid gives real eigenvalues of the right
    /// sign for 9- and 13-node clouds, so the explicit scheme is stable; flatter weights
    /// (q = 2, beta = 0.5) give wrong-sign modes.
    fn default() -> Self {
        WeightParams { q: 1.1, beta: 0.25 }
    }
}

/// Derivative rows at each star: for cloud member m, the weights of u_m in the derivatives at
/// the star, in the order of [`Basis`] (`[f64; 5]` in 2D, `[f64; 9]` in 3D). Same CSR layout
/// as the clouds.
#[derive(Debug, Clone)]
pub struct DerivativeRows<R = [f64; 5]> {
    pub weights: Vec<R>,
    /// Largest cond(A) over the clouds (2-norm, A = C^T W C) and where it occurs.
    pub worst_condition: f64,
    pub worst_node: u32,
}

/// Largest cond(A) accepted; beyond it the fit loses more than ~6 of 16 digits.
pub const MAX_CONDITION: f64 = 1e10;

/// Normalised Gaussian weight of Oñate, Perazzo & Miquel (2001):
/// w(d) = [exp(-(d/c)^2) - exp(-(r/c)^2)] / [1 - exp(-(r/c)^2)] for d <= r, 0 beyond.
#[inline]
pub fn weight(d: f64, r: f64, c: f64) -> f64 {
    if d > r {
        return 0.0;
    }
    let er = (-(r / c).powi(2)).exp();
    ((-(d / c).powi(2)).exp() - er) / (1.0 - er)
}

pub fn derivative_rows<const D: usize>(
    cloud: &NodeCloud<D>,
    clouds: &Clouds,
    params: WeightParams,
    spacing: f64,
) -> Result<DerivativeRows<Row<D>>>
where
    Quadratic: Basis<D>,
{
    // `fpm.q` >= 1 and `fpm.beta` > 0: the case schema checks them.
    debug_assert!(params.q >= 1.0 && params.beta > 0.0);
    let h = spacing;
    // Clouds of the same shape have the same rows: the fit depends on the members' offsets
    // from the star only. On a grid most stars share a few shapes (interior, faces, edges,
    // corners, the notch faces), so each shape is fitted once, at its first star.
    let shapes: Vec<Option<Vec<[i64; D]>>> = (0..clouds.stars.len())
        .into_par_iter()
        .map(|k| lattice_shape(cloud, clouds, k, h))
        .collect();
    let mut fitted_at = vec![0usize; clouds.stars.len()];
    let mut first_of: std::collections::HashMap<&[[i64; D]], usize> = Default::default();
    for (k, shape) in shapes.iter().enumerate() {
        fitted_at[k] = match shape {
            Some(shape) => *first_of.entry(shape.as_slice()).or_insert(k),
            None => k,
        };
    }
    let fits: Vec<usize> = (0..clouds.stars.len())
        .filter(|&k| fitted_at[k] == k)
        .collect();
    let fitted: Vec<Result<(Vec<Row<D>>, f64)>> = fits
        .par_iter()
        .map(|&k| fit(cloud, clouds, k, params, h))
        .collect();
    let mut slot = vec![usize::MAX; clouds.stars.len()];
    for (f, &k) in fits.iter().enumerate() {
        slot[k] = f;
    }
    let mut weights = Vec::with_capacity(clouds.members.len());
    let (mut worst, mut worst_node) = (0.0f64, 0u32);
    for k in 0..clouds.stars.len() {
        let (rows, cond) = match &fitted[slot[fitted_at[k]]] {
            Ok(fit) => fit,
            Err(e) => return Err(e.clone()),
        };
        if *cond > worst {
            worst = *cond;
            worst_node = clouds.stars[k];
        }
        weights.extend_from_slice(rows);
    }
    Ok(DerivativeRows {
        weights,
        worst_condition: worst,
        worst_node,
    })
}

/// The offsets of cloud k's members from its star in whole spacings, when every member sits on
/// the star's lattice to round-off (1e-9 h); None otherwise.
fn lattice_shape<const D: usize>(
    cloud: &NodeCloud<D>,
    clouds: &Clouds,
    k: usize,
    h: f64,
) -> Option<Vec<[i64; D]>> {
    let xs = cloud.point(clouds.stars[k] as usize);
    clouds
        .of(k)
        .iter()
        .map(|&m| {
            let p = cloud.point(m as usize);
            let local: [f64; D] = std::array::from_fn(|d| (p[d] - xs[d]) / h);
            let whole = local.map(f64::round);
            let on_lattice = (0..D).all(|d| (local[d] - whole[d]).abs() < 1e-9);
            on_lattice.then(|| whole.map(|w| w as i64))
        })
        .collect()
}

/// The derivative rows of cloud k and cond(A) of its fit.
fn fit<const D: usize>(
    cloud: &NodeCloud<D>,
    clouds: &Clouds,
    k: usize,
    params: WeightParams,
    h: f64,
) -> Result<(Vec<Row<D>>, f64)>
where
    Quadratic: Basis<D>,
{
    let terms = <Quadratic as Basis<D>>::TERMS;
    let members = clouds.of(k);
    let star = clouds.stars[k] as usize;
    let xs = cloud.point(star);
    let local: Vec<[f64; D]> = members
        .iter()
        .map(|&m| {
            let p = cloud.point(m as usize);
            std::array::from_fn(|d| (p[d] - xs[d]) / h)
        })
        .collect();
    // Weight distances (straight lines to the visible members), scaled like the coordinates.
    let dist: Vec<f64> = clouds.distance[clouds.offsets[k]..clouds.offsets[k + 1]]
        .iter()
        .map(|d| d / h)
        .collect();
    let dmax = dist.iter().copied().fold(0.0, f64::max);
    let r = params.q * dmax;
    let c = params.beta * r;
    let ws: Vec<f64> = dist.iter().map(|&d| weight(d, r, c)).collect();
    // Least squares through a QR factorisation of W^1/2 C rather than the normal equations
    // A = C^T W C: the fit then loses digits to sqrt(cond(A)), not cond(A).
    let nm = local.len();
    let wc = DMatrix::<f64>::from_fn(nm, terms, |row, col| ws[row].sqrt() * term(local[row], col));
    let sv = wc.clone().singular_values();
    let (smin, smax) = sv.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| {
        (lo.min(v), hi.max(v))
    });
    let cond = if smin > 0.0 {
        (smax / smin).powi(2)
    } else {
        f64::INFINITY
    };
    if !(cond <= MAX_CONDITION) {
        let flat = if D == 2 { "collinear" } else { "coplanar" };
        return Err(PeriError::input(
            "fpm",
            format!(
                "the cloud of FPM node {star} at {} m is ill-conditioned (cond(A) = {cond:.3e} > \
                 {MAX_CONDITION:.0e}): its nodes are (nearly) {flat} or too few, as in a part \
                 of the body a row of nodes thin; refine discretization.spacing, or use more \
                 nodes (fpm.cloud_size) or a wider weight (fpm.beta)",
                position(xs)
            ),
        ));
    }
    let qr = wc.qr();
    let (q, rr) = (qr.q(), qr.r());
    // alpha = R^-1 Q^T W^1/2 u: column m of R^-1 Q^T, scaled by sqrt(w_m), is member m's row.
    let qt_w = DMatrix::<f64>::from_fn(terms, nm, |row, col| q[(col, row)] * ws[col].sqrt());
    let al = rr.solve_upper_triangular(&qt_w).ok_or_else(|| {
        PeriError::input(
            "fpm",
            format!(
                "the cloud of FPM node {star} at {} m is singular",
                position(xs)
            ),
        )
    })?;
    let rows = (0..nm).map(|m| row::<D>(|t| al[(t, m)], h)).collect();
    Ok((rows, cond))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fpm::clouds::build_clouds;
    use crate::fpm::clouds::DEFAULT_CLOUD_SIZE_3D;
    use crate::geometry::{regular_grid_2d, regular_grid_3d, Centring, Rectangle, Segment};

    const NO_CUTS: &[Segment] = &[];

    /// On a notched grid (interior, face, edge, corner and notch-face clouds) the stars share
    /// at most `stars / ratio` shapes, and the rows a star gets from its shape's fit are its own
    /// fit's.
    fn assert_shapes_share_rows<const D: usize, C: crate::geometry::CrackSurface<D>>(
        c: &NodeCloud<D>,
        h: f64,
        size: usize,
        notch: C,
        ratio: usize,
    ) where
        Quadratic: Basis<D>,
    {
        let stars: Vec<u32> = (0..c.len() as u32).collect();
        let cl = build_clouds(c, &stars, size, h, &[notch]).unwrap();
        let params = WeightParams::default();
        let rows = derivative_rows(c, &cl, params, h).unwrap();
        let shapes: std::collections::HashSet<Vec<[i64; D]>> = (0..stars.len())
            .map(|k| lattice_shape(c, &cl, k, h).expect("a grid cloud is on the lattice"))
            .collect();
        assert!(
            shapes.len() < stars.len() / ratio,
            "{} shapes",
            shapes.len()
        );
        for k in 0..stars.len() {
            let (own, _) = fit(c, &cl, k, params, h).unwrap();
            let shared = &rows.weights[cl.offsets[k]..cl.offsets[k + 1]];
            let flat =
                |r: &[Row<D>]| -> Vec<f64> { r.iter().flat_map(|g| g.as_ref().to_vec()).collect() };
            let (own, shared) = (flat(&own), flat(shared));
            let scale = own.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for (a, b) in own.iter().zip(&shared) {
                assert!((a - b).abs() <= 1e-12 * scale, "star {k}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn clouds_of_one_shape_share_the_rows_each_would_get_on_its_own() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.03, 0.02], [30, 20], Centring::Cell, 1.0);
        let notch = Segment {
            p: [0.0, 0.01],
            q: [0.012, 0.01],
        };
        assert_shapes_share_rows(&c, h[0], 9, notch, 5);
    }

    #[test]
    fn clouds_of_one_shape_share_their_rows_in_3d() {
        let (c, h) = regular_grid_3d([0.0; 3], [0.02, 0.016, 0.01], [20, 16, 10], Centring::Cell);
        let notch = Rectangle {
            corner: [0.0, 0.008, 0.0],
            edges: [[0.01, 0.0, 0.0], [0.0, 0.0, 0.005]],
        };
        // Fewer shared: a 27-node cloud feels the faces two layers in, along three axes.
        assert_shapes_share_rows(&c, h[0], DEFAULT_CLOUD_SIZE_3D, notch, 3);
    }

    #[test]
    fn rows_are_exact_for_quadratics_on_a_perturbed_grid() {
        let (mut c, h) = regular_grid_2d([0.0, 0.0], [0.01, 0.01], [11, 11], Centring::Vertex, 1.0);
        // Deterministic pseudo-random perturbation up to 0.3 spacings.
        let mut s: u64 = 12345;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for i in 0..c.len() {
            c.coords[0][i] += 0.3 * h[0] * rnd();
            c.coords[1][i] += 0.3 * h[0] * rnd();
        }
        let stars: Vec<u32> = (0..c.len() as u32).collect();
        for size in [9, 13] {
            let cl = build_clouds(&c, &stars, size, h[0], NO_CUTS).unwrap();
            let rows = derivative_rows(&c, &cl, WeightParams::default(), h[0]).unwrap();
            let f =
                |x: f64, y: f64| 3.0 + 2.0 * x - 5.0 * y + 7e3 * x * x - 4e3 * x * y + 9e3 * y * y;
            for (k, &s) in stars.iter().enumerate() {
                let (x0, y0) = (c.coords[0][s as usize], c.coords[1][s as usize]);
                let mut d = [0.0; 5];
                for (m, w) in cl
                    .of(k)
                    .iter()
                    .zip(&rows.weights[cl.offsets[k]..cl.offsets[k + 1]])
                {
                    let v = f(c.coords[0][*m as usize], c.coords[1][*m as usize]);
                    for q in 0..5 {
                        d[q] += w[q] * v;
                    }
                }
                let exact = [
                    2.0 + 14e3 * x0 - 4e3 * y0,
                    -5.0 - 4e3 * x0 + 18e3 * y0,
                    14e3,
                    -4e3,
                    18e3,
                ];
                for q in 0..5 {
                    assert!(
                        (d[q] - exact[q]).abs() <= 1e-9 * exact[q].abs().max(20.0),
                        "size {size} node {s} d{q}: {} vs {}",
                        d[q],
                        exact[q]
                    );
                }
            }
        }
    }

    #[test]
    fn collinear_cloud_is_an_error_naming_the_node() {
        // One row of nodes: y-derivatives are undetermined.
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.02, 0.001], [20, 1], Centring::Cell, 1.0);
        let stars: Vec<u32> = (0..c.len() as u32).collect();
        let cl = build_clouds(&c, &stars, 9, h[0], NO_CUTS).unwrap();
        let e = derivative_rows(&c, &cl, WeightParams::default(), h[0])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ill-conditioned") && e.contains("FPM node 0"),
            "{e}"
        );
    }
}
