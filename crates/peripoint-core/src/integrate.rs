//! Velocity Verlet (explicit, second order, symplectic; SPEC 1.5):
//!   v^{n+1/2} = v^n + dt/2 a^n,  u^{n+1} = u^n + dt v^{n+1/2},
//!   [break bonds, compute f^{n+1}],  v^{n+1} = v^{n+1/2} + dt/2 a^{n+1}.
//! The node loops are element-wise, so their results do not depend on the thread count.

use rayon::prelude::*;

const CHUNK: usize = 4096;

/// First half kick and drift: v += dt/2 a, u += dt v, over the first `n` nodes.
pub fn kick_drift<const D: usize>(
    u: &mut [Vec<f64>; D],
    v: &mut [Vec<f64>; D],
    a: &[Vec<f64>; D],
    dt: f64,
    n: usize,
) {
    for d in 0..D {
        u[d][..n]
            .par_chunks_mut(CHUNK)
            .zip(v[d][..n].par_chunks_mut(CHUNK))
            .zip(a[d][..n].par_chunks(CHUNK))
            .for_each(|((u, v), a)| {
                for ((u, v), a) in u.iter_mut().zip(v.iter_mut()).zip(a) {
                    *v += 0.5 * dt * a;
                    *u += dt * *v;
                }
            });
    }
}

/// a = f / rho - damping v (body forces are added by the caller on their few nodes). The
/// damping uses the half-step velocity, which keeps the scheme explicit.
pub fn acceleration<const D: usize>(
    a: &mut [Vec<f64>; D],
    f: &[Vec<f64>; D],
    v: &[Vec<f64>; D],
    inv_rho: f64,
    damping: f64,
    n: usize,
) {
    for d in 0..D {
        a[d][..n]
            .par_chunks_mut(CHUNK)
            .zip(f[d][..n].par_chunks(CHUNK))
            .zip(v[d][..n].par_chunks(CHUNK))
            .for_each(|((a, f), v)| {
                for ((a, f), v) in a.iter_mut().zip(f).zip(v) {
                    *a = f * inv_rho - damping * v;
                }
            });
    }
}

/// Second half kick v += dt/2 a; returns false if any velocity is not finite.
pub fn kick<const D: usize>(v: &mut [Vec<f64>; D], a: &[Vec<f64>; D], dt: f64, n: usize) -> bool {
    let mut finite = true;
    for d in 0..D {
        finite &= v[d][..n]
            .par_chunks_mut(CHUNK)
            .zip(a[d][..n].par_chunks(CHUNK))
            .all(|(v, a)| {
                let mut ok = true;
                for (v, a) in v.iter_mut().zip(a) {
                    *v += 0.5 * dt * a;
                    ok &= v.is_finite();
                }
                ok
            });
    }
    finite
}
