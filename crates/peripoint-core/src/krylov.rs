//! The eigenvalue of largest modulus of a large real linear operator, known only by its
//! products, by explicitly restarted Arnoldi (Saad, "Numerical Methods for Large Eigenvalue
//! Problems", 2nd ed., SIAM 2011, ch. 6). The FPM's stable time step needs it for its explicit
//! operator M^-1 K (`FpmOperator::spectral_radius`), which is not symmetric.

use nalgebra::{Complex, DMatrix, DVector, Schur};
use rayon::prelude::*;

/// Parameters of the restarted Arnoldi iteration of `largest_eigenvalue`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KrylovParams {
    /// Krylov dimension of a cycle.
    pub dim: usize,
    /// Restarts (cycles after the first) at most.
    pub max_restarts: usize,
    /// Converged when the largest |Ritz value| of a cycle differs from the previous cycle's by
    /// at most this, relative.
    pub tol: f64,
}

impl Default for KrylovParams {
    /// 30 dimensions, 3 restarts, 1e-8. Bodies of a few hundred dofs converge in two or three
    /// cycles. On large bodies the top of the spectrum is dense and the iteration stops at the
    /// cap, a little below lambda_max (~1e-4 relative on a 64,000-node plate); a cycle costs
    /// `dim` products and ~dim^2 / 2 vector updates.
    fn default() -> Self {
        KrylovParams {
            dim: 30,
            max_restarts: 3,
            tol: 1e-8,
        }
    }
}

/// The outcome of `largest_eigenvalue`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpectralEstimate {
    /// The largest |Ritz value| of the last cycle.
    pub lambda: f64,
    /// Arnoldi cycles run, and operator products in all.
    pub cycles: usize,
    pub products: usize,
    /// Whether the tolerance was met (or the Krylov space was invariant: the Ritz values exact).
    pub converged: bool,
    /// |A x - theta x| / |theta| of the last Ritz pair (x of unit norm; 0 if theta = 0).
    pub residual: f64,
}

/// The largest-modulus eigenvalue of the real linear operator `apply` (y = A x over vectors of
/// `start.len()` entries) by the explicitly restarted Arnoldi method (Saad, "Numerical Methods
/// for Large Eigenvalue Problems", 2nd ed., SIAM 2011, ch. 6): each cycle builds an orthonormal
/// basis V of the Krylov space of dimension `params.dim` of its start vector (`arnoldi`), takes
/// the Ritz value theta of largest modulus of H = V^T A V and its eigenvector y, and the next
/// cycle starts from V Re(y) (for a complex pair, the real part lies in the pair's real
/// invariant space). It stops when |theta| settles to `params.tol` or after
/// `params.max_restarts` restarts. Sums run in a fixed order, so the result does not depend on
/// the number of threads.
pub fn largest_eigenvalue(
    mut apply: impl FnMut(&[f64], &mut [f64]),
    start: Vec<f64>,
    params: KrylovParams,
) -> SpectralEstimate {
    let mut estimate = SpectralEstimate {
        lambda: 0.0,
        cycles: 0,
        products: 0,
        converged: false,
        residual: f64::INFINITY,
    };
    let dim = params.dim.clamp(1, start.len().max(1));
    let mut v = start;
    for _ in 0..=params.max_restarts {
        if normalise(&mut v) == 0.0 {
            // No dofs, or a start vector in the null space: nothing to estimate.
            estimate.converged = true;
            break;
        }
        let krylov = arnoldi(&mut apply, v, dim);
        estimate.cycles += 1;
        estimate.products += krylov.h.ncols();
        let Some((theta, y)) = dominant_ritz_pair(&krylov.h) else {
            break;
        };
        let previous = estimate.lambda;
        estimate.lambda = theta.norm();
        estimate.residual = if estimate.lambda > 0.0 {
            krylov.beta * y[y.len() - 1].norm() / estimate.lambda
        } else {
            0.0
        };
        if krylov.invariant || (estimate.lambda - previous).abs() <= params.tol * estimate.lambda {
            estimate.converged = true;
            break;
        }
        let real: Vec<f64> = y.iter().map(|c| c.re).collect();
        v = combine(&krylov.basis, &real);
    }
    estimate
}

/// An Arnoldi factorisation A V = V H + beta v e_k^T of k steps.
struct Arnoldi {
    /// The k orthonormal basis vectors.
    basis: Vec<Vec<f64>>,
    /// The k x k upper Hessenberg matrix.
    h: DMatrix<f64>,
    /// The norm of the last step's residual.
    beta: f64,
    /// Whether the basis spans an invariant space (beta at round-off of |A v_k|).
    invariant: bool,
}

/// `dim` Arnoldi steps from the unit vector v0 (fewer if the space turns out invariant). Each
/// new vector A v_j is orthogonalised by modified Gram-Schmidt; one pass leaves it orthogonal
/// to the basis to about eps |A v_j| / |w|, so a second pass follows when the first cancelled w
/// below 1e-3 |A v_j| ("twice is enough": Parlett, The Symmetric Eigenvalue Problem, 1998).
fn arnoldi(apply: &mut impl FnMut(&[f64], &mut [f64]), v0: Vec<f64>, dim: usize) -> Arnoldi {
    let n = v0.len();
    let mut basis = vec![v0];
    let mut h = DMatrix::zeros(dim + 1, dim);
    for j in 0..dim {
        let mut w = vec![0.0; n];
        apply(&basis[j], &mut w);
        let size = norm(&w);
        let mut beta = size;
        for _pass in 0..2 {
            for (i, v) in basis.iter().enumerate() {
                let c = dot(v, &w);
                h[(i, j)] += c;
                axpy(-c, v, &mut w);
            }
            beta = norm(&w);
            if beta > 1e-3 * size {
                break;
            }
        }
        h[(j + 1, j)] = beta;
        let invariant = beta <= 4.0 * f64::EPSILON * size;
        if invariant || j + 1 == dim {
            return Arnoldi {
                basis,
                h: h.view((0, 0), (j + 1, j + 1)).into_owned(),
                beta,
                invariant,
            };
        }
        w.iter_mut().for_each(|a| *a /= beta);
        basis.push(w);
    }
    unreachable!("the last step returns")
}

/// The eigenvalue of largest modulus of the small matrix h (of a conjugate pair, the one with
/// positive imaginary part) and a unit eigenvector of it; None if the QR iteration fails.
fn dominant_ritz_pair(h: &DMatrix<f64>) -> Option<(Complex<f64>, DVector<Complex<f64>>)> {
    let schur = Schur::try_new(h.clone(), f64::EPSILON, 1000 * h.nrows())?;
    let theta = schur
        .complex_eigenvalues()
        .iter()
        .copied()
        .max_by(|a, b| a.norm().total_cmp(&b.norm()).then(a.im.total_cmp(&b.im)))?;
    Some((theta, eigenvector(h, theta)))
}

/// A unit eigenvector of h for its eigenvalue theta, by inverse iteration: two solves with
/// h - sigma I, sigma = theta (1 + 1e-10) so that the matrix is regular.
fn eigenvector(h: &DMatrix<f64>, theta: Complex<f64>) -> DVector<Complex<f64>> {
    let k = h.nrows();
    let sigma = theta * (1.0 + 1e-10);
    let lu = DMatrix::from_fn(k, k, |i, j| {
        Complex::new(h[(i, j)], 0.0)
            - if i == j {
                sigma
            } else {
                Complex::new(0.0, 0.0)
            }
    })
    .lu();
    let mut y = DVector::from_element(k, Complex::new(1.0, 0.0));
    for _ in 0..2 {
        y = lu.solve(&y).unwrap_or(y);
        // Unit norm, the largest entry real and positive (so that Re(y) is not small).
        let big = y
            .iter()
            .copied()
            .max_by(|a, b| a.norm().total_cmp(&b.norm()));
        let phase = big.map_or(Complex::new(1.0, 0.0), |b| b.conj() / b.norm());
        let size = y.norm();
        y = (y * phase).unscale(size);
    }
    y
}

/// The vector sums go by blocks of this many entries: parallel over blocks, in a fixed order.
const BLOCK: usize = 4096;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    let partial: Vec<f64> = (a.par_chunks(BLOCK).zip(b.par_chunks(BLOCK)))
        .map(|(a, b)| block_dot(a, b))
        .collect();
    partial.iter().sum()
}

/// sum_i a_i b_i over one block, in 16 interleaved partial sums (independent, so they
/// vectorise), added in a fixed order.
fn block_dot(a: &[f64], b: &[f64]) -> f64 {
    const W: usize = 16;
    let (a, b) = (a.chunks_exact(W), b.chunks_exact(W));
    let tail: f64 = (a.remainder().iter().zip(b.remainder()))
        .map(|(x, y)| x * y)
        .sum();
    let mut s = [0.0; W];
    for (x, y) in a.zip(b) {
        for l in 0..W {
            s[l] += x[l] * y[l];
        }
    }
    s.iter().sum::<f64>() + tail
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// Scales a to unit norm (unless it is 0); its former norm.
fn normalise(a: &mut [f64]) -> f64 {
    let size = norm(a);
    if size > 0.0 {
        a.par_iter_mut().for_each(|x| *x /= size);
    }
    size
}

/// y += c x.
fn axpy(c: f64, x: &[f64], y: &mut [f64]) {
    (y.par_chunks_mut(BLOCK).zip(x.par_chunks(BLOCK))).for_each(|(y, x)| {
        for (y, x) in y.iter_mut().zip(x) {
            *y += c * x;
        }
    });
}

/// sum_i c_i basis_i.
fn combine(basis: &[Vec<f64>], c: &[f64]) -> Vec<f64> {
    let mut x = vec![0.0; basis[0].len()];
    for (v, &ci) in basis.iter().zip(c) {
        axpy(ci, v, &mut x);
    }
    x
}
