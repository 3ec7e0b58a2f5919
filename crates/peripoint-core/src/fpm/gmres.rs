//! Restarted GMRES with right preconditioning (Saad, "Iterative Methods for Sparse Linear
//! Systems", 2nd ed., SIAM 2003, sec. 6.5 and Algorithm 9.5): the iterative traction solve of
//! the FPM boundary (`operator::TractionSolve`), preconditioned by ILUT (`fpm::ilut`, applied
//! by `block_solver`). With
//! the preconditioner on the right, the residual the iteration minimises is the true one of
//! A x = b, so the stopping test needs no second norm. Serial, every sum in a fixed order: the
//! same bits on any number of threads.

use super::ilut::SparseRows;

/// When `gmres` stops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GmresParams {
    /// Krylov dimension of a cycle before a restart.
    pub restart: usize,
    /// Iterations (matrix products) at most, over all cycles.
    pub max_iterations: usize,
    /// Converged when ||b - A x||_2 <= tol ||b||_2 (or at the rounding level of the residual,
    /// `gmres`).
    pub tol: f64,
}

/// The outcome of `gmres`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Iterations run (0: the initial guess already met the test).
    pub iterations: usize,
    /// ||b - A x||_2 / ||b||_2 of the returned x (0 for b = 0), as computed, or as the last
    /// cycle's least-squares residual where that cycle converged.
    pub residual: f64,
    pub converged: bool,
}

/// The scratch of `gmres` for n unknowns, taken from the front of a slice of at least
/// `Workspace::len` entries: the basis of a cycle and three vectors.
struct Workspace<'a> {
    basis: &'a mut [f64],
    r: &'a mut [f64],
    size: &'a mut [f64],
    z: &'a mut [f64],
}

impl<'a> Workspace<'a> {
    fn len(n: usize, restart: usize) -> usize {
        (restart + 4) * n
    }

    fn new(work: &'a mut [f64], n: usize, restart: usize) -> Self {
        let (basis, rest) = work.split_at_mut((restart + 1) * n);
        let (r, rest) = rest.split_at_mut(n);
        let (size, rest) = rest.split_at_mut(n);
        Workspace {
            basis,
            r,
            size,
            z: &mut rest[..n],
        }
    }
}

/// The scratch `gmres` needs for n unknowns.
pub fn work_len(n: usize, params: GmresParams) -> usize {
    Workspace::len(n, restart_of(n, params))
}

/// The Krylov dimension of a cycle: at most n.
fn restart_of(n: usize, params: GmresParams) -> usize {
    params.restart.clamp(1, n.max(1))
}

/// Solve A x = b by GMRES(restart) preconditioned on the right by `m` (x = M^-1 y, GMRES on
/// A M^-1 y = b; `m` overwrites its argument z with M^-1 z), from the initial guess in `x`. Each cycle starts from the residual computed
/// anew, r = b - A x, and stops it when ||r|| <= max(tol ||b||, floor): floor = gamma_m
/// || |b| + |A| |x| ||_2 with m the widest row's entries + 1 bounds the rounding of the
/// residual's own evaluation (Higham 2002, sec. 3.1), below which no iteration can show
/// progress, and where a direct solve's backward error lies too. `work`: scratch of at least
/// `work_len` entries.
pub fn gmres(
    a: &SparseRows,
    m: &mut impl FnMut(&mut [f64]),
    b: &[f64],
    x: &mut [f64],
    params: GmresParams,
    work: &mut [f64],
) -> Outcome {
    let n = a.size();
    let b_norm = norm(b);
    if b_norm == 0.0 {
        x.fill(0.0);
        return Outcome {
            iterations: 0,
            residual: 0.0,
            converged: true,
        };
    }
    let restart = restart_of(n, params);
    let mut ws = Workspace::new(work, n, restart);
    let gamma = (a.widest_row() + 1) as f64 * f64::EPSILON;
    let mut iterations = 0;
    loop {
        a.residual(b, x, ws.r, ws.size);
        let r_norm = norm(ws.r);
        let target = (params.tol * b_norm).max(gamma * norm(ws.size));
        let done = r_norm <= target;
        // A non-finite residual cannot recover (a preconditioner or a guess that overflowed).
        if done || iterations >= params.max_iterations || !r_norm.is_finite() {
            return Outcome {
                iterations,
                residual: r_norm / b_norm,
                converged: done,
            };
        }
        let steps = restart.min(params.max_iterations - iterations);
        let (taken, estimate) = cycle(a, m, x, r_norm, target, steps, &mut ws);
        iterations += taken;
        // The cycle's least-squares residual is ||b - A x|| up to the rounding of the cycle
        // (of order eps cond(A M^-1) ||b||, far below `tol` ||b||): a cycle that reached the
        // target ends the solve without another product for the residual.
        if estimate <= target {
            return Outcome {
                iterations,
                residual: estimate / b_norm,
                converged: true,
            };
        }
    }
}

/// One GMRES cycle of at most `steps` Arnoldi steps from the residual in `ws.r` (of norm
/// `r_norm`), stopping early once the least-squares residual is at `target`; x gets the
/// correction M^-1 V y. Returns the steps taken and the least-squares residual reached.
fn cycle(
    a: &SparseRows,
    m: &mut impl FnMut(&mut [f64]),
    x: &mut [f64],
    r_norm: f64,
    target: f64,
    steps: usize,
    ws: &mut Workspace,
) -> (usize, f64) {
    let n = a.size();
    let Workspace { basis, r, z, .. } = ws;
    let (basis, r, z) = (&mut **basis, &**r, &mut **z);
    for (v, ri) in basis[..n].iter_mut().zip(r.iter()) {
        *v = ri / r_norm;
    }
    // The Hessenberg matrix column by column, reduced to R by the Givens rotations (c, s) as it
    // grows, and the rotated right-hand side g = Q^T (r_norm e_1).
    let mut hess = vec![vec![0.0; steps + 1]; steps];
    let mut rotations: Vec<(f64, f64)> = Vec::with_capacity(steps);
    let mut g = vec![0.0; steps + 1];
    g[0] = r_norm;
    let mut k = 0;
    while k < steps {
        let h = &mut hess[k];
        let (done, next) = basis.split_at_mut((k + 1) * n);
        let w = &mut next[..n];
        z.copy_from_slice(&done[k * n..]);
        m(z);
        a.mul(z, w);
        // Modified Gram-Schmidt against the basis so far.
        for (j, hj) in h.iter_mut().enumerate().take(k + 1) {
            let v = &done[j * n..(j + 1) * n];
            *hj = dot(w, v);
            for (wi, vi) in w.iter_mut().zip(v) {
                *wi -= *hj * vi;
            }
        }
        h[k + 1] = norm(w);
        if h[k + 1] != 0.0 {
            let inv = 1.0 / h[k + 1];
            w.iter_mut().for_each(|wi| *wi *= inv);
        }
        let breakdown = h[k + 1] == 0.0;
        for (j, &(c, s)) in rotations.iter().enumerate() {
            (h[j], h[j + 1]) = (c * h[j] + s * h[j + 1], c * h[j + 1] - s * h[j]);
        }
        let (c, s) = givens(h[k], h[k + 1]);
        (h[k], h[k + 1]) = (c * h[k] + s * h[k + 1], 0.0);
        rotations.push((c, s));
        (g[k], g[k + 1]) = (c * g[k], -s * g[k]);
        k += 1;
        // A zero h[k + 1] means the Krylov space is invariant: the solution is in it.
        if breakdown || g[k].abs() <= target {
            break;
        }
    }
    // y = R^-1 g by back substitution, then x += M^-1 (V y).
    let estimate = g[k].abs();
    let mut y = g;
    for i in (0..k).rev() {
        let s: f64 = (i + 1..k).map(|j| hess[j][i] * y[j]).sum();
        y[i] = (y[i] - s) / hess[i][i];
    }
    z.fill(0.0);
    for (j, &yj) in y.iter().enumerate().take(k) {
        for (zi, vi) in z.iter_mut().zip(&basis[j * n..(j + 1) * n]) {
            *zi += yj * vi;
        }
    }
    m(z);
    for (xi, zi) in x.iter_mut().zip(z.iter()) {
        *xi += zi;
    }
    (k, estimate)
}

/// The rotation (c, s) that takes (a, b) to (r, 0): c a + s b = r, c b - s a = 0.
fn givens(a: f64, b: f64) -> (f64, f64) {
    if b == 0.0 {
        return (1.0, 0.0);
    }
    let r = a.hypot(b);
    (a / r, b / r)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

#[cfg(test)]
mod tests {
    use super::super::ilut::{Ilut, IlutParams};
    use super::*;

    /// A non-symmetric tridiagonal-plus matrix of condition ~10 (convection-diffusion-like).
    fn matrix(n: usize) -> SparseRows {
        let mut entries = Vec::new();
        for i in 0..n {
            entries.push((i, i, 4.0));
            if i > 0 {
                entries.push((i, i - 1, -1.5));
            }
            if i + 1 < n {
                entries.push((i, i + 1, -0.7));
            }
            entries.push((i, (i * 7 + 3) % n, 0.3));
        }
        SparseRows::from_entries(n, &entries)
    }

    #[test]
    fn it_solves_to_the_tolerance_from_any_guess_and_returns_at_once_from_the_solution() {
        let n = 300;
        let a = matrix(n);
        let b: Vec<f64> = (0..n).map(|i| ((i * 31) % 17) as f64 - 8.0).collect();
        let params = GmresParams {
            restart: 10,
            max_iterations: 200,
            tol: 1e-12,
        };
        let mut ws = vec![0.0; work_len(n, params)];
        // A weak preconditioner (no fill), so that restarts happen.
        let weak = Ilut::factor(&a, IlutParams { fill: 0, drop: 0.0 });
        let mut x = vec![1.0; n];
        let out = gmres(
            &a,
            &mut |z: &mut [f64]| weak.solve(z),
            &b,
            &mut x,
            params,
            &mut ws,
        );
        assert!(out.converged && out.residual <= 1e-12, "{out:?}");
        let (mut r, mut size) = (vec![0.0; n], vec![0.0; n]);
        a.residual(&b, &x, &mut r, &mut size);
        assert!(norm(&r) <= 1e-12 * norm(&b));
        let again = gmres(
            &a,
            &mut |z: &mut [f64]| weak.solve(z),
            &b,
            &mut x,
            params,
            &mut ws,
        );
        assert_eq!(again.iterations, 0, "{again:?}");
        // b = 0 gives x = 0 whatever the guess.
        let out = gmres(
            &a,
            &mut |z: &mut [f64]| weak.solve(z),
            &vec![0.0; n],
            &mut x,
            params,
            &mut ws,
        );
        assert!(out.converged && x.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn it_reports_failure_at_the_iteration_cap() {
        let n = 300;
        let a = matrix(n);
        let b = vec![1.0; n];
        let none = Ilut::factor(&a, IlutParams { fill: 0, drop: 0.0 });
        let params = GmresParams {
            restart: 2,
            max_iterations: 3,
            tol: 1e-14,
        };
        let mut ws = vec![0.0; work_len(n, params)];
        let out = gmres(
            &a,
            &mut |z: &mut [f64]| none.solve(z),
            &b,
            &mut vec![0.0; n],
            params,
            &mut ws,
        );
        assert!(
            !out.converged && out.iterations == 3 && out.residual > 1e-14,
            "{out:?}"
        );
    }
}
