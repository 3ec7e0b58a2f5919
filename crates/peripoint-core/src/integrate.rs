//! Velocity Verlet (explicit, second order, symplectic; SPEC 1.5):
//!   v^{n+1/2} = v^n + dt/2 a^n,  u^{n+1} = u^n + dt v^{n+1/2},
//!   [break bonds, compute f^{n+1}],  v^{n+1} = v^{n+1/2} + dt/2 a^{n+1}.
//! The node loops are element-wise, so their results do not depend on the thread count. Each
//! loop handles every component in one parallel pass over node chunks: on small bodies the cost
//! of a parallel region, not the arithmetic, is what a step pays for.

use rayon::prelude::*;

const CHUNK: usize = 8192;

/// Raw views of D component arrays; tasks write disjoint node ranges.
struct Views<const D: usize>([*mut f64; D]);
unsafe impl<const D: usize> Sync for Views<D> {}
unsafe impl<const D: usize> Send for Views<D> {}

impl<const D: usize> Views<D> {
    /// SAFETY: the caller owns `r` of component d exclusively.
    #[allow(clippy::mut_from_ref)]
    unsafe fn range(&self, d: usize, r: &std::ops::Range<usize>) -> &mut [f64] {
        std::slice::from_raw_parts_mut(self.0[d].add(r.start), r.len())
    }
}

fn for_chunks(n: usize, body: impl Fn(std::ops::Range<usize>) + Sync) {
    let chunks = n.div_ceil(CHUNK);
    if chunks <= 1 {
        body(0..n);
    } else {
        (0..chunks)
            .into_par_iter()
            .for_each(|c| body(c * CHUNK..((c + 1) * CHUNK).min(n)));
    }
}

/// First half kick and drift: v += dt/2 a, u += dt v, over the first `n` nodes.
pub fn kick_drift<const D: usize>(
    u: &mut [Vec<f64>; D],
    v: &mut [Vec<f64>; D],
    a: &[Vec<f64>; D],
    dt: f64,
    n: usize,
) {
    let (uu, vv) = (
        Views::<D>(std::array::from_fn(|d| u[d].as_mut_ptr())),
        Views::<D>(std::array::from_fn(|d| v[d].as_mut_ptr())),
    );
    for_chunks(n, |r| {
        for d in 0..D {
            // SAFETY: each chunk owns nodes r of every component.
            let (u, v) = unsafe { (uu.range(d, &r), vv.range(d, &r)) };
            for ((u, v), a) in u.iter_mut().zip(v.iter_mut()).zip(&a[d][r.clone()]) {
                *v += 0.5 * dt * a;
                *u += dt * *v;
            }
        }
    });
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
    let aa = Views::<D>(std::array::from_fn(|d| a[d].as_mut_ptr()));
    for_chunks(n, |r| {
        for d in 0..D {
            // SAFETY: each chunk owns nodes r of every component.
            let a = unsafe { aa.range(d, &r) };
            for ((a, f), v) in a.iter_mut().zip(&f[d][r.clone()]).zip(&v[d][r.clone()]) {
                *a = f * inv_rho - damping * v;
            }
        }
    });
}

/// Second half kick v += dt/2 a; returns false if any velocity is not finite.
pub fn kick<const D: usize>(v: &mut [Vec<f64>; D], a: &[Vec<f64>; D], dt: f64, n: usize) -> bool {
    let vv = Views::<D>(std::array::from_fn(|d| v[d].as_mut_ptr()));
    let finite = std::sync::atomic::AtomicBool::new(true);
    for_chunks(n, |r| {
        let mut ok = true;
        for d in 0..D {
            // SAFETY: each chunk owns nodes r of every component.
            let v = unsafe { vv.range(d, &r) };
            for (v, a) in v.iter_mut().zip(&a[d][r.clone()]) {
                *v += 0.5 * dt * a;
                ok &= v.is_finite();
            }
        }
        if !ok {
            finite.store(false, std::sync::atomic::Ordering::Relaxed);
        }
    });
    finite.into_inner()
}
