//! Velocity Verlet (explicit, second order, symplectic; Verlet 1967, in the velocity form of
//! Swope et al. 1982), the time integrator of both PD and FPM nodes:
//!   v^{n+1/2} = v^n + dt/2 a^n,  u^{n+1} = u^n + dt v^{n+1/2},
//!   [break bonds, compute f^{n+1}],  a^{n+1} = f^{n+1} / rho - damping v^{n+1/2},
//!   v^{n+1} = v^{n+1/2} + dt/2 a^{n+1}.
//! The three formulas are `half_kick`, `drift` and `acceleration`, written once and used by
//! every node loop, scalar or vector, so that every executor gets the same bits. The node
//! loops are element-wise, so their results do not depend on the thread count.

use std::ops::{Add, Mul, Sub};

/// v + dt/2 a, with `half_dt` = 0.5 dt.
#[inline(always)]
pub fn half_kick<T: Copy + Add<Output = T> + Mul<Output = T>>(v: T, a: T, half_dt: T) -> T {
    v + half_dt * a
}

/// u + dt v (v the half-step velocity).
#[inline(always)]
pub fn drift<T: Copy + Add<Output = T> + Mul<Output = T>>(u: T, v_half: T, dt: T) -> T {
    u + dt * v_half
}

/// a = f / rho - damping v: mass-proportional damping on the half-step velocity, which keeps
/// the scheme explicit (body forces are added by the caller on their few nodes).
#[inline(always)]
pub fn acceleration<T: Copy + Mul<Output = T> + Sub<Output = T>>(
    f: T,
    v: T,
    inv_rho: T,
    damping: T,
) -> T {
    f * inv_rho - damping * v
}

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

/// `acceleration` of nodes 0..n (1/rho per node in `inv_rho`), on the current rayon pool.
pub fn accelerations<const D: usize>(
    a: &mut [Vec<f64>; D],
    f: &[Vec<f64>; D],
    v: &[Vec<f64>; D],
    inv_rho: &[f64],
    damping: f64,
    n: usize,
) {
    let aa = Views::<D>(std::array::from_fn(|d| a[d].as_mut_ptr()));
    for_chunks(n, |r| {
        for d in 0..D {
            // SAFETY: each chunk owns nodes r of every component.
            let a = unsafe { aa.range(d, &r) };
            let (f, v, inv_rho) = (&f[d][r.clone()], &v[d][r.clone()], &inv_rho[r.clone()]);
            for (((a, f), v), inv_rho) in a.iter_mut().zip(f).zip(v).zip(inv_rho) {
                *a = acceleration(*f, *v, *inv_rho, damping);
            }
        }
    });
}

/// Raw views of the state a team thread updates over its own node range.
#[derive(Clone, Copy)]
pub struct RangeViews<const D: usize> {
    pub u: [*mut f64; D],
    pub v: [*mut f64; D],
    pub a: [*mut f64; D],
    pub f: [*const f64; D],
    /// 1/rho per node (the body's, read only).
    pub inv_rho: *const f64,
}
unsafe impl<const D: usize> Sync for RangeViews<D> {}
unsafe impl<const D: usize> Send for RangeViews<D> {}

impl<const D: usize> RangeViews<D> {
    /// First half kick and drift over nodes `r`.
    ///
    /// # Safety
    /// The arrays must cover `r` and no other thread may touch these entries meanwhile.
    pub unsafe fn kick_drift(&self, dt: f64, r: std::ops::Range<usize>) {
        for d in 0..D {
            let u = std::slice::from_raw_parts_mut(self.u[d].add(r.start), r.len());
            let v = std::slice::from_raw_parts_mut(self.v[d].add(r.start), r.len());
            let a = std::slice::from_raw_parts(self.a[d].add(r.start), r.len());
            for ((u, v), a) in u.iter_mut().zip(v.iter_mut()).zip(a) {
                *v = half_kick(*v, *a, 0.5 * dt);
                *u = drift(*u, *v, dt);
            }
        }
    }

    /// The step's second half kick and the next step's first half kick and drift in one pass,
    /// for the 8 consecutive nodes first..first+8: with `half` (v holds v(n-1/2), the drift of
    /// this step done in place) a = f / rho - damping v, v += dt/2 a; without it (v, a hold
    /// v(n-1), a(n-1)) the first half kick of this step comes first, vh = v + dt/2 a. Then
    /// u_next = u + dt (v + dt/2 a), into the other displacement buffer; false if a velocity
    /// is not finite (body loads and prescribed dofs are corrected by the caller). The same
    /// operations, in the same order, as a separate kick and drift phase (same bits); through
    /// local lane arrays, so that LLVM vectorises it (the raw views might alias as far as it
    /// knows).
    ///
    /// # Safety
    /// As for `kick_drift`, for those nodes, and `next` must not alias `u`.
    #[inline(always)]
    pub unsafe fn kick_and_drift_lanes(
        &self,
        next: &[*mut f64; D],
        coefficients: [f64; 2],
        half: bool,
        first: usize,
    ) -> bool {
        const L: usize = crate::bonds::LANES;
        let [damping, dt] = coefficients;
        let mut ok = true;
        let mut inv_rho = [0.0f64; L];
        std::ptr::copy_nonoverlapping(self.inv_rho.add(first), inv_rho.as_mut_ptr(), L);
        for d in 0..D {
            let (mut v, mut f, mut a, mut u) = ([0.0f64; L], [0.0f64; L], [0.0f64; L], [0.0f64; L]);
            std::ptr::copy_nonoverlapping(self.v[d].add(first), v.as_mut_ptr(), L);
            std::ptr::copy_nonoverlapping(self.f[d].add(first), f.as_mut_ptr(), L);
            std::ptr::copy_nonoverlapping(self.u[d].add(first), u.as_mut_ptr(), L);
            if !half {
                std::ptr::copy_nonoverlapping(self.a[d].add(first), a.as_mut_ptr(), L);
                for l in 0..L {
                    v[l] = half_kick(v[l], a[l], 0.5 * dt);
                }
            }
            let mut un = [0.0f64; L];
            for l in 0..L {
                a[l] = acceleration(f[l], v[l], inv_rho[l], damping);
                v[l] = half_kick(v[l], a[l], 0.5 * dt);
                un[l] = drift(u[l], half_kick(v[l], a[l], 0.5 * dt), dt);
            }
            ok &= v.iter().fold(true, |k, x| k & x.is_finite());
            std::ptr::copy_nonoverlapping(a.as_ptr(), self.a[d].add(first), L);
            std::ptr::copy_nonoverlapping(v.as_ptr(), self.v[d].add(first), L);
            std::ptr::copy_nonoverlapping(un.as_ptr(), next[d].add(first), L);
        }
        ok
    }

    /// `kick_and_drift_lanes` for the lanes in `live` of the 8 nodes first.. (a slice that
    /// shares its nodes with others: the PD zone's edge, rows of switched or massless nodes);
    /// the live lanes get the bits of the scalar form. Without BLEND, masked loads and stores:
    /// the other lanes' entries are neither read nor written (other items own them). With
    /// BLEND, whole-vector loads and stores that write the other lanes' entries back unchanged,
    /// which costs about what the full kick does, where the masked stores of AVX2
    /// (`vmaskmovpd`) are slow on some processors.
    ///
    /// # Safety
    /// As for `kick_and_drift_lanes`, for the live lanes; with BLEND, no other thread may write
    /// any of the 8 nodes' entries of a, v or `next` meanwhile (the force plan keeps every item
    /// of an 8-node group on one thread, `ForcePlan`).
    #[inline(always)]
    pub unsafe fn kick_and_drift_partial<const BLEND: bool>(
        &self,
        next: &[*mut f64; D],
        coefficients: [f64; 2],
        half: bool,
        first: usize,
        live: u8,
    ) -> bool {
        use crate::simd::F64x8;
        const L: usize = crate::bonds::LANES;
        let [damping, dt] = coefficients;
        let (half_dt, dt_v) = (F64x8::splat(0.5 * dt), F64x8::splat(dt));
        let damping = F64x8::splat(damping);
        let load = |p: *const f64| {
            if BLEND {
                F64x8::load(p)
            } else {
                F64x8::maskz_load(live, p)
            }
        };
        let inv_rho = load(self.inv_rho.add(first));
        let store = |x: F64x8, old: Option<F64x8>, p: *mut f64| match old {
            Some(old) => x.select(live, old).store(p),
            None => x.mask_store(live, p),
        };
        let mut ok = true;
        for d in 0..D {
            let v_old = load(self.v[d].add(first));
            let a_old = (BLEND || !half).then(|| load(self.a[d].add(first)));
            let next_old = BLEND.then(|| F64x8::load(next[d].add(first)));
            let f = load(self.f[d].add(first));
            let u = load(self.u[d].add(first));
            let mut v = v_old;
            if !half {
                v = half_kick(v, a_old.expect("loaded when !half"), half_dt);
            }
            let a = acceleration(f, v, inv_rho, damping);
            v = half_kick(v, a, half_dt);
            let un = drift(u, half_kick(v, a, half_dt), dt_v);
            let lanes = v.to_array();
            ok &= (0..L).all(|l| live & (1 << l) == 0 || lanes[l].is_finite());
            store(a, a_old.filter(|_| BLEND), self.a[d].add(first));
            store(v, BLEND.then_some(v_old), self.v[d].add(first));
            store(un, next_old, next[d].add(first));
        }
        ok
    }

    /// `kick_and_drift_lanes` over the nodes `nodes`.
    ///
    /// # Safety
    /// As for `kick_and_drift_lanes`.
    #[inline]
    pub unsafe fn kick_and_drift_nodes(
        &self,
        next: &[*mut f64; D],
        coefficients: [f64; 2],
        half: bool,
        nodes: impl Iterator<Item = usize> + Clone,
    ) -> bool {
        let [damping, dt] = coefficients;
        let mut ok = true;
        for d in 0..D {
            for i in nodes.clone() {
                let (v, a) = (self.v[d].add(i), self.a[d].add(i));
                if !half {
                    *v = half_kick(*v, *a, 0.5 * dt);
                }
                *a = acceleration(*self.f[d].add(i), *v, *self.inv_rho.add(i), damping);
                *v = half_kick(*v, *a, 0.5 * dt);
                ok &= (*v).is_finite();
                *next[d].add(i) = drift(*self.u[d].add(i), half_kick(*v, *a, 0.5 * dt), dt);
            }
        }
        ok
    }
}

/// The next step's first half kick and drift of `nodes` into `next`, from u, v, a as they are
/// (the operations of `RangeViews::kick_drift`, without writing v).
pub fn drift_into_next<const D: usize>(
    next: &mut [Vec<f64>; D],
    u: &[Vec<f64>; D],
    v: &[Vec<f64>; D],
    a: &[Vec<f64>; D],
    dt: f64,
    nodes: impl Iterator<Item = usize> + Clone,
) {
    for d in 0..D {
        for i in nodes.clone() {
            next[d][i] = drift(u[d][i], half_kick(v[d][i], a[d][i], 0.5 * dt), dt);
        }
    }
}

/// The second half kick of `nodes` from their force density f: a = f / rho - damping v,
/// v += dt/2 a (in place; 1/rho per node in `inv_rho`); false if a velocity is not finite.
pub fn second_half_kick<const D: usize>(
    a: &mut [Vec<f64>; D],
    v: &mut [Vec<f64>; D],
    f: &[Vec<f64>; D],
    inv_rho: &[f64],
    [damping, dt]: [f64; 2],
    nodes: impl Iterator<Item = usize> + Clone,
) -> bool {
    let mut finite = true;
    for d in 0..D {
        for i in nodes.clone() {
            a[d][i] = acceleration(f[d][i], v[d][i], inv_rho[i], damping);
            v[d][i] = half_kick(v[d][i], a[d][i], 0.5 * dt);
            finite &= v[d][i].is_finite();
        }
    }
    finite
}
