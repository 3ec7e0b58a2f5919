//! Fixed weighted least squares on a cloud (Oñate, Perazzo & Miquel 2001): a quadratic
//! p = (1, x, y, x^2, xy, y^2) in coordinates scaled by the spacing, fitted with the normalised
//! Gaussian weight. The weight is fixed per cloud (FLS, not MLS), so derivatives act on p only
//! and the rows at the star are exact for every quadratic field.

use super::clouds::Clouds;
use crate::error::{PeriError, Result};
use crate::geometry::NodeCloud;
use nalgebra::DMatrix;
use rayon::prelude::*;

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

/// Derivative rows at each star: for cloud member m, the weights of u_m in
/// (d/dx, d/dy, d2/dx2, d2/dxdy, d2/dy2) at the star. Same CSR layout as the clouds.
#[derive(Debug, Clone)]
pub struct DerivativeRows {
    pub weights: Vec<[f64; 5]>,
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

pub fn derivative_rows(
    cloud: &NodeCloud<2>,
    clouds: &Clouds,
    params: WeightParams,
    spacing: f64,
) -> Result<DerivativeRows> {
    // `fpm.q` >= 1 and `fpm.beta` > 0: the case schema checks them.
    debug_assert!(params.q >= 1.0 && params.beta > 0.0);
    let h = spacing;
    // Clouds of the same shape have the same rows: the fit depends on the members' offsets
    // from the star only. On a grid most stars share a few shapes (interior, edges, corners, the
    // notch faces), so each shape is fitted once, at its first star.
    let shapes: Vec<Option<Vec<[i64; 2]>>> = (0..clouds.stars.len())
        .into_par_iter()
        .map(|k| lattice_shape(cloud, clouds, k, h))
        .collect();
    let mut fitted_at = vec![0usize; clouds.stars.len()];
    let mut first_of: std::collections::HashMap<&[[i64; 2]], usize> = Default::default();
    for (k, shape) in shapes.iter().enumerate() {
        fitted_at[k] = match shape {
            Some(shape) => *first_of.entry(shape.as_slice()).or_insert(k),
            None => k,
        };
    }
    let fits: Vec<usize> = (0..clouds.stars.len())
        .filter(|&k| fitted_at[k] == k)
        .collect();
    let fitted: Vec<Result<(Vec<[f64; 5]>, f64)>> = fits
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
fn lattice_shape(cloud: &NodeCloud<2>, clouds: &Clouds, k: usize, h: f64) -> Option<Vec<[i64; 2]>> {
    let xs = cloud.point(clouds.stars[k] as usize);
    clouds
        .of(k)
        .iter()
        .map(|&m| {
            let p = cloud.point(m as usize);
            let local = [(p[0] - xs[0]) / h, (p[1] - xs[1]) / h];
            let whole = local.map(f64::round);
            let on_lattice = (0..2).all(|d| (local[d] - whole[d]).abs() < 1e-9);
            on_lattice.then(|| whole.map(|w| w as i64))
        })
        .collect()
}

/// The derivative rows of cloud k and cond(A) of its fit.
fn fit(
    cloud: &NodeCloud<2>,
    clouds: &Clouds,
    k: usize,
    params: WeightParams,
    h: f64,
) -> Result<(Vec<[f64; 5]>, f64)> {
    let members = clouds.of(k);
    let star = clouds.stars[k] as usize;
    let xs = cloud.point(star);
    let local: Vec<[f64; 2]> = members
        .iter()
        .map(|&m| {
            let p = cloud.point(m as usize);
            [(p[0] - xs[0]) / h, (p[1] - xs[1]) / h]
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
    let wc = DMatrix::<f64>::from_fn(nm, 6, |row, col| {
        let [x, y] = local[row];
        let p = [1.0, x, y, x * x, x * y, y * y][col];
        ws[row].sqrt() * p
    });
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
        return Err(PeriError::input(
            "fpm",
            format!(
                "the cloud of FPM node {star} at ({:.6e}, {:.6e}) m is ill-conditioned (cond(A) = {cond:.3e} > \
                 {MAX_CONDITION:.0e}): its nodes are (nearly) collinear or too few; use more nodes \
                 (fpm.cloud_size) or a wider weight (fpm.beta)",
                xs[0], xs[1]
            ),
        ));
    }
    let qr = wc.qr();
    let (q, rr) = (qr.q(), qr.r());
    // alpha = R^-1 Q^T W^1/2 u: column m of R^-1 Q^T, scaled by sqrt(w_m), is member m's row.
    let qt_w = DMatrix::<f64>::from_fn(6, nm, |row, col| q[(col, row)] * ws[col].sqrt());
    let al = rr.solve_upper_triangular(&qt_w).ok_or_else(|| {
        PeriError::input(
            "fpm",
            format!(
                "the cloud of FPM node {star} at ({:.6e}, {:.6e}) m is singular",
                xs[0], xs[1]
            ),
        )
    })?;
    let rows = (0..nm)
        .map(|m| {
            [
                al[(1, m)] / h,
                al[(2, m)] / h,
                2.0 * al[(3, m)] / (h * h),
                al[(4, m)] / (h * h),
                2.0 * al[(5, m)] / (h * h),
            ]
        })
        .collect();
    Ok((rows, cond))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fpm::clouds::build_clouds;
    use crate::geometry::{regular_grid_2d, Centring};

    #[test]
    fn clouds_of_one_shape_share_the_rows_each_would_get_on_its_own() {
        // A notched grid: interior, edge, corner and notch-face clouds.
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.03, 0.02], [30, 20], Centring::Cell, 1.0);
        let notch = crate::geometry::Segment {
            p: [0.0, 0.01],
            q: [0.012, 0.01],
        };
        let stars: Vec<u32> = (0..c.len() as u32).collect();
        let cl = build_clouds(&c, &stars, 9, h[0], &[notch]).unwrap();
        let params = WeightParams::default();
        let rows = derivative_rows(&c, &cl, params, h[0]).unwrap();
        let shapes: std::collections::HashSet<Vec<[i64; 2]>> = (0..stars.len())
            .map(|k| lattice_shape(&c, &cl, k, h[0]).expect("a grid cloud is on the lattice"))
            .collect();
        assert!(shapes.len() < stars.len() / 5, "{} shapes", shapes.len());
        for k in 0..stars.len() {
            let (own, _) = fit(&c, &cl, k, params, h[0]).unwrap();
            let shared = &rows.weights[cl.offsets[k]..cl.offsets[k + 1]];
            let scale = own.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
            for (a, b) in own.iter().flatten().zip(shared.iter().flatten()) {
                assert!((a - b).abs() <= 1e-12 * scale, "star {k}: {a} vs {b}");
            }
        }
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
            let cl = build_clouds(&c, &stars, size, h[0], &[]).unwrap();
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
        let cl = build_clouds(&c, &stars, 9, h[0], &[]).unwrap();
        let e = derivative_rows(&c, &cl, WeightParams::default(), h[0])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ill-conditioned") && e.contains("FPM node 0"),
            "{e}"
        );
    }
}
