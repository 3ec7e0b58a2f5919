//! The bond-based PD force kernel (PMB), over the SELL-C bond store.
//!
//! Discrete equation of motion (Silling & Askari 2005; SPEC 1.1):
//!   rho u_i'' = sum_j c s_ij mu_ij beta_ij V_j e_ij + b_i,  e_ij = (xi+eta)/|xi+eta|.
//! With w = c beta V_j mu and s = r/|xi| - 1 the bond term is w (1/|xi| - 1/r) (xi+eta): one
//! reciprocal square root per bond (`inv_sqrt`). Stencil slices (`crate::stencil`) take the
//! contiguous-load kernel; the others gather their partners. Bond energy (`Pmb::bond_energy`):
//! the node's strain-energy density is W_i = 1/2 sum_j (c s^2 |xi| / 2) beta V_j
//! = 1/4 sum_j w s^2 |xi|.

use crate::bonds::{BondStore, LANES};
use crate::stencil::GENERAL;
use rayon::prelude::*;

/// Raw views for the writes of one kernel call. Each slice of the store (and its C nodes) is
/// owned by exactly one task, so the writes never alias.
struct Writes<const D: usize> {
    weight: *mut f64,
    break_length2: *mut f64,
    broken: *mut u32,
    broken_to_fpm: *mut u32,
    slice_broke_to_fpm: *mut u8,
    dissipated: *mut f64,
    intact: *mut u8,
    force: [*mut f64; D],
    energy: *mut f64,
}
unsafe impl<const D: usize> Sync for Writes<D> {}
unsafe impl<const D: usize> Send for Writes<D> {}

/// What the kernel should do besides computing the force.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct KernelMode {
    /// Break bonds whose stretch exceeds s0 (the time loop); false leaves the bonds untouched.
    pub break_bonds: bool,
    /// Write each node's strain-energy density W_i into `energy`.
    pub energy: bool,
}

/// Force density f_i (N/m^3) of every node from the current displacement `u`, over padded
/// arrays (`store.padded_nodes()` long). Runs on the current rayon pool.
pub fn bond_forces<const D: usize>(
    store: &mut BondStore,
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    force: &mut [Vec<f64>; D],
    energy: &mut [f64],
    mode: KernelMode,
) {
    match (mode.break_bonds, mode.energy) {
        (true, false) => run::<D, true, false>(store, x, u, force, energy),
        (true, true) => run::<D, true, true>(store, x, u, force, energy),
        (false, false) => run::<D, false, false>(store, x, u, force, energy),
        (false, true) => run::<D, false, true>(store, x, u, force, energy),
    }
}

fn run<const D: usize, const BREAK: bool, const ENERGY: bool>(
    store: &mut BondStore,
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    force: &mut [Vec<f64>; D],
    energy: &mut [f64],
) {
    let kernel = SliceKernel::new(store, force, energy);
    let slices = kernel.slices();
    (0..slices).into_par_iter().with_min_len(64).for_each(|s| {
        // SAFETY: every slice is handed to exactly one task.
        unsafe { kernel.slice::<BREAK, ENERGY>(x, u, s) }
    });
}

/// The bond loop over chosen slices, for callers that split the slices among threads
/// themselves (the time loop of `simulation`). Holds raw views of the store and of the force
/// and energy arrays, valid while those are neither moved nor resized.
pub struct SliceKernel<const D: usize> {
    store: *const BondStore,
    writes: Writes<D>,
    padded: usize,
}
unsafe impl<const D: usize> Sync for SliceKernel<D> {}
unsafe impl<const D: usize> Send for SliceKernel<D> {}

impl<const D: usize> SliceKernel<D> {
    pub fn new(store: &mut BondStore, force: &mut [Vec<f64>; D], energy: &mut [f64]) -> Self {
        let padded = store.padded_nodes();
        for d in 0..D {
            assert!(force[d].len() == padded);
        }
        assert!(energy.len() == padded || energy.is_empty());
        SliceKernel {
            writes: Writes::<D> {
                weight: store.weight.as_mut_ptr(),
                break_length2: store.break_length2.as_mut_ptr(),
                broken: store.broken.as_mut_ptr(),
                broken_to_fpm: store.broken_to_fpm.as_mut_ptr(),
                slice_broke_to_fpm: store.slice_broke_to_fpm.as_mut_ptr(),
                dissipated: store.dissipated.as_mut_ptr(),
                intact: store.stencils.intact.as_mut_ptr(),
                force: std::array::from_fn(|d| force[d].as_mut_ptr()),
                energy: energy.as_mut_ptr(),
            },
            store: store as *const BondStore,
            padded,
        }
    }

    pub fn slices(&self) -> usize {
        // SAFETY: the store outlives the kernel (see the type's doc).
        unsafe { (*self.store).slices() }
    }

    /// Bond forces (and breaking, energy as asked) of the nodes of slice `s`.
    ///
    /// # Safety
    /// No other thread may process slice `s` at the same time; `x` and `u` must be padded
    /// arrays; with ENERGY the kernel must have been built with an energy array.
    pub unsafe fn slice<const BREAK: bool, const ENERGY: bool>(
        &self,
        x: &[Vec<f64>; D],
        u: &[Vec<f64>; D],
        s: usize,
    ) {
        // The hand-vectorised stencil kernel (2D, AVX-512 builds); other targets take the
        // portable form of the same arithmetic.
        #[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
        if D == 2 {
            let store = &*self.store;
            let stencil = *store.stencils.of_slice.get_unchecked(s);
            if stencil != GENERAL {
                let first = *store.lane_node.get_unchecked(s * LANES) as usize;
                // SAFETY of the casts: D == 2, so these are the same types.
                let u2 = &*(u as *const [Vec<f64>; D] as *const [Vec<f64>; 2]);
                let w2 = &*(&self.writes as *const Writes<D> as *const Writes<2>);
                return avx512::stencil_kernel_2d::<BREAK, ENERGY>(
                    store, u2, w2, s, first, stencil,
                );
            }
        }
        debug_assert!(x[0].len() == self.padded && u[0].len() == self.padded);
        let store = &*self.store;
        // Slice s owns bond entries slice_start[s]..slice_start[s+1] and the distinct nodes
        // lane_node[s*LANES..(s+1)*LANES]. Partner indices were validated against the padded
        // node count when the store was built.
        let first = *store.lane_node.get_unchecked(s * LANES) as usize;
        let stencil = *store.stencils.of_slice.get_unchecked(s);
        if stencil != GENERAL {
            stencil_kernel::<D, BREAK, ENERGY>(store, x, u, &self.writes, s, first, stencil)
        } else if *store.slice_contiguous.get_unchecked(s) {
            slice_kernel::<D, BREAK, ENERGY>(store, x, u, &self.writes, s, |l| first + l)
        } else {
            slice_kernel::<D, BREAK, ENERGY>(store, x, u, &self.writes, s, |l| {
                *store.lane_node.get_unchecked(s * LANES + l) as usize
            })
        }
    }

    /// `slice` with the mode chosen at run time.
    ///
    /// # Safety
    /// As for `slice`.
    pub unsafe fn slice_in_mode(
        &self,
        x: &[Vec<f64>; D],
        u: &[Vec<f64>; D],
        s: usize,
        mode: KernelMode,
    ) {
        match (mode.break_bonds, mode.energy) {
            (true, false) => self.slice::<true, false>(x, u, s),
            (true, true) => self.slice::<true, true>(x, u, s),
            (false, false) => self.slice::<false, false>(x, u, s),
            (false, true) => self.slice::<false, true>(x, u, s),
        }
    }
}

/// Reference positions and displacements of the 8 lane nodes, as vector-lane arrays.
///
/// # Safety
/// The node indices must be valid for `x` and `u`.
#[inline(always)]
pub(crate) unsafe fn lane_positions<const D: usize>(
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    nodes: &[usize; LANES],
) -> ([[f64; LANES]; D], [[f64; LANES]; D]) {
    let mut own_x = [[0.0f64; LANES]; D];
    let mut own_u = [[0.0f64; LANES]; D];
    for d in 0..D {
        for l in 0..LANES {
            own_x[d][l] = *x[d].get_unchecked(nodes[l]);
            own_u[d][l] = *u[d].get_unchecked(nodes[l]);
        }
    }
    (own_x, own_u)
}

/// 1/sqrt(r2) of 8 lanes. With AVX-512 (the build targets the host CPU): the 14-bit estimate
/// of `vrsqrt14pd` and two Newton steps y <- y (3/2 - r2 y^2 / 2), which square the relative
/// error each (2^-14 -> 2^-28 -> below 2^-52, then a few ulp of round-off): about a quarter of
/// the cost of a square root and a division. The bond force w (1/|xi| - 1/r) then carries a
/// relative error of a few ulp / s, about 1e-12 at the smallest stretches that matter, far below
/// the discretisation error; it is the same operation on every thread count, so the results
/// stay deterministic.
#[inline(always)]
pub(crate) fn inv_sqrt(r2: &[f64; LANES]) -> [f64; LANES] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
    // SAFETY: the build enables AVX-512F (cfg above); loads and stores are of 8-double arrays.
    unsafe {
        use std::arch::x86_64::*;
        let mut out = [0.0; LANES];
        _mm512_storeu_pd(
            out.as_mut_ptr(),
            avx512::inv_sqrt(_mm512_loadu_pd(r2.as_ptr())),
        );
        out
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
    {
        std::array::from_fn(|l| 1.0 / r2[l].sqrt())
    }
}

/// One slice: `node(l)` is the node of lane l (first + l for the usual contiguous slice, which
/// keeps the own-node loads and force stores contiguous).
#[inline(always)]
unsafe fn slice_kernel<const D: usize, const BREAK: bool, const ENERGY: bool>(
    store: &BondStore,
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    w_out: &Writes<D>,
    s: usize,
    node: impl Fn(usize) -> usize,
) {
    let nodes: [usize; LANES] = std::array::from_fn(node);
    let start = *store.slice_start.get_unchecked(s);
    let width = *store.slice_width.get_unchecked(s) as usize;
    let (own_x, own_u) = lane_positions(x, u, &nodes);
    let mut acc = [[0.0f64; LANES]; D];
    let mut energy = [0.0f64; LANES];
    let mut newly = [0u32; LANES];
    let partner = store.partner.as_ptr().add(start);
    let inv_len = store.inv_length.as_ptr().add(start);
    let weight = w_out.weight.add(start);
    let brk2 = w_out.break_length2.add(start);
    for k in 0..width {
        let o = k * LANES;
        let mut y = [[0.0f64; LANES]; D];
        let mut r2 = [0.0f64; LANES];
        for l in 0..LANES {
            let j = *partner.add(o + l) as usize;
            for d in 0..D {
                // xi + eta formed as (x_j - x_i) + (u_j - u_i): a rigid translation gives
                // eta = 0 exactly, hence zero stretch and zero force to round-off.
                let v =
                    (x[d].get_unchecked(j) - own_x[d][l]) + (u[d].get_unchecked(j) - own_u[d][l]);
                y[d][l] = v;
                r2[l] += v * v;
            }
        }
        let mut w = [0.0f64; LANES];
        for l in 0..LANES {
            w[l] = *weight.add(o + l);
        }
        if BREAK {
            let mut any = false;
            for l in 0..LANES {
                any |= r2[l] > *brk2.add(o + l);
            }
            if any {
                for l in 0..LANES {
                    if r2[l] > *brk2.add(o + l) {
                        // The bond's share of the node's strain-energy density is lost with it.
                        let il = *inv_len.add(o + l);
                        let st = r2[l].sqrt() * il - 1.0;
                        *w_out.dissipated.add(nodes[l]) += 0.25 * w[l] * st * st / il;
                        *weight.add(o + l) = 0.0;
                        *brk2.add(o + l) = f64::INFINITY;
                        *w_out.intact.add((start + o) / LANES) &= !(1u8 << l);
                        w[l] = 0.0;
                        newly[l] += 1;
                        if *store.fpm_node.get_unchecked(*partner.add(o + l) as usize) {
                            *w_out.broken_to_fpm.add(nodes[l]) += 1;
                            *w_out.slice_broke_to_fpm.add(s) = 1;
                        }
                    }
                }
            }
        }
        let inv_r = inv_sqrt(&r2);
        for l in 0..LANES {
            let il = *inv_len.add(o + l);
            let fs = w[l] * (il - inv_r[l]);
            for d in 0..D {
                acc[d][l] += fs * y[d][l];
            }
            if ENERGY {
                let st = r2[l] * inv_r[l] * il - 1.0;
                energy[l] += 0.25 * w[l] * st * st / il;
            }
        }
    }
    write_lanes::<D, BREAK, ENERGY>(store, w_out, s, &nodes, &acc, &energy, &newly);
}

/// Store the slice's sums. Lanes of FPM nodes (adaptive switching) are computed but not
/// written: their FPM rows own those entries. Their bonds cannot break, so `newly` is zero there.
#[inline(always)]
unsafe fn write_lanes<const D: usize, const BREAK: bool, const ENERGY: bool>(
    store: &BondStore,
    w_out: &Writes<D>,
    s: usize,
    nodes: &[usize; LANES],
    acc: &[[f64; LANES]; D],
    energy: &[f64; LANES],
    newly: &[u32; LANES],
) {
    let active = *store.lane_active.get_unchecked(s);
    if active == u8::MAX {
        for d in 0..D {
            for l in 0..LANES {
                *w_out.force[d].add(nodes[l]) = acc[d][l];
            }
        }
        if ENERGY {
            for l in 0..LANES {
                *w_out.energy.add(nodes[l]) = energy[l];
            }
        }
    } else {
        for l in (0..LANES).filter(|l| active & (1 << l) != 0) {
            for d in 0..D {
                *w_out.force[d].add(nodes[l]) = acc[d][l];
            }
            if ENERGY {
                *w_out.energy.add(nodes[l]) = energy[l];
            }
        }
    }
    if BREAK {
        for l in 0..LANES {
            *w_out.broken.add(nodes[l]) += newly[l];
        }
    }
}

/// A stencil slice (`stencil`): lanes are the nodes first..first+8, slot k's partners the nodes
/// first+offset_k.. (contiguous loads), and slot data shared by the lanes, the reference bond
/// vector xi among them; the intact byte of the slot says which lanes' bonds still carry force.
/// The bond is formed as xi + (u_j - u_i), so the partners' positions are never loaded. This is
/// the portable form; AVX-512 builds run `avx512::stencil_kernel_2d`, which fuses multiply-adds.
#[inline(always)]
unsafe fn stencil_kernel<const D: usize, const BREAK: bool, const ENERGY: bool>(
    store: &BondStore,
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    w_out: &Writes<D>,
    s: usize,
    first: usize,
    stencil: u32,
) {
    let nodes: [usize; LANES] = std::array::from_fn(|l| first + l);
    let st = &store.stencils;
    let table = *st.start.get_unchecked(stencil as usize);
    let start = *store.slice_start.get_unchecked(s);
    let width = *store.slice_width.get_unchecked(s) as usize;
    let (_, own_u) = lane_positions(x, u, &nodes);
    let active = *store.lane_active.get_unchecked(s);
    let mut acc = [[0.0f64; LANES]; D];
    let mut energy = [0.0f64; LANES];
    let mut newly = [0u32; LANES];
    let intact = w_out.intact.add(start / LANES);
    for k in 0..width {
        let t = table + k;
        let j0 = (first as isize).wrapping_add(*st.offset.get_unchecked(t)) as usize;
        let il = *st.inv_length.get_unchecked(t);
        let wk = *st.weight.get_unchecked(t);
        let mut bits = *intact.add(k);
        let eta = crate::stencil::slot_eta(u, j0, bits, &own_u);
        let mut y = [[0.0f64; LANES]; D];
        let mut r2 = [0.0f64; LANES];
        for d in 0..D {
            let xi = *st.bond_vector.get_unchecked(t * D + d);
            for l in 0..LANES {
                let v = xi + eta[d][l];
                y[d][l] = v;
                r2[l] += v * v;
            }
        }
        if BREAK {
            let brk2 = *st.break_length2.get_unchecked(t);
            let mut over = 0u8;
            for l in 0..LANES {
                over |= ((r2[l] > brk2) as u8) << l;
            }
            over &= bits & active;
            if over != 0 {
                for l in (0..LANES).filter(|l| over & (1 << l) != 0) {
                    let e = start + k * LANES + l;
                    let st2 = r2[l].sqrt() * il - 1.0;
                    *w_out.dissipated.add(nodes[l]) += 0.25 * wk * st2 * st2 / il;
                    *w_out.weight.add(e) = 0.0;
                    *w_out.break_length2.add(e) = f64::INFINITY;
                    newly[l] += 1;
                    if *store.fpm_node.get_unchecked(j0 + l) {
                        *w_out.broken_to_fpm.add(nodes[l]) += 1;
                        *w_out.slice_broke_to_fpm.add(s) = 1;
                    }
                }
                bits &= !over;
                *intact.add(k) = bits;
            }
        }
        let mut w = [0.0f64; LANES];
        for l in 0..LANES {
            w[l] = if bits & (1 << l) != 0 { wk } else { 0.0 };
        }
        let inv_r = inv_sqrt(&r2);
        for l in 0..LANES {
            let fs = w[l] * (il - inv_r[l]);
            for d in 0..D {
                acc[d][l] += fs * y[d][l];
            }
            if ENERGY {
                let st2 = r2[l] * inv_r[l] * il - 1.0;
                energy[l] += 0.25 * w[l] * st2 * st2 / il;
            }
        }
    }
    write_lanes::<D, BREAK, ENERGY>(store, w_out, s, &nodes, &acc, &energy, &newly);
}

/// The 2D stencil kernel in AVX-512 intrinsics: one register per lane array, the intact byte
/// used directly as the mask of the forces and of the breaking test, fused multiply-adds for
/// |y|^2 and the sums. Its results differ from the general kernel's by round-off only (tested).
#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
mod avx512 {
    use super::{write_lanes, Writes};
    use crate::bonds::{BondStore, LANES};
    use std::arch::x86_64::*;

    /// See `super::inv_sqrt`.
    #[inline(always)]
    pub(super) unsafe fn inv_sqrt(x: __m512d) -> __m512d {
        let half_x = _mm512_mul_pd(x, _mm512_set1_pd(0.5));
        let three_halves = _mm512_set1_pd(1.5);
        let mut y = _mm512_rsqrt14_pd(x);
        for _ in 0..2 {
            let t = _mm512_fnmadd_pd(half_x, _mm512_mul_pd(y, y), three_halves);
            y = _mm512_mul_pd(y, t);
        }
        y
    }

    /// # Safety
    /// As for `super::stencil_kernel`.
    #[inline(always)]
    pub(super) unsafe fn stencil_kernel_2d<const BREAK: bool, const ENERGY: bool>(
        store: &BondStore,
        u: &[Vec<f64>; 2],
        w_out: &Writes<2>,
        s: usize,
        first: usize,
        stencil: u32,
    ) {
        let st = &store.stencils;
        let table = *st.start.get_unchecked(stencil as usize);
        let start = *store.slice_start.get_unchecked(s);
        let width = *store.slice_width.get_unchecked(s) as usize;
        let active: __mmask8 = *store.lane_active.get_unchecked(s);
        let (u0, u1) = (u[0].as_ptr(), u[1].as_ptr());
        let own_u0 = _mm512_loadu_pd(u0.add(first));
        let own_u1 = _mm512_loadu_pd(u1.add(first));
        let mut acc0 = _mm512_setzero_pd();
        let mut acc1 = _mm512_setzero_pd();
        let mut energy = _mm512_setzero_pd();
        let mut newly = [0u32; LANES];
        let intact = w_out.intact.add(start / LANES);
        let offset = st.offset.as_ptr().add(table);
        let xi = st.bond_vector.as_ptr().add(2 * table);
        let inv_length = st.inv_length.as_ptr().add(table);
        let weight = st.weight.as_ptr().add(table);
        let break_length2 = st.break_length2.as_ptr().add(table);
        for k in 0..width {
            let j0 = (first as isize).wrapping_add(*offset.add(k)) as usize;
            // xi + eta with eta = u_j - u_i: a rigid translation gives eta = 0 exactly.
            let mut bits: __mmask8 = *intact.add(k);
            // Only intact bonds load their partner: at a grid edge, a lane without the bond may
            // point outside the arrays, and a masked-off element of a masked load never faults.
            let y0 = _mm512_add_pd(
                _mm512_set1_pd(*xi.add(2 * k)),
                _mm512_sub_pd(_mm512_maskz_loadu_pd(bits, u0.wrapping_add(j0)), own_u0),
            );
            let y1 = _mm512_add_pd(
                _mm512_set1_pd(*xi.add(2 * k + 1)),
                _mm512_sub_pd(_mm512_maskz_loadu_pd(bits, u1.wrapping_add(j0)), own_u1),
            );
            let r2 = _mm512_fmadd_pd(y1, y1, _mm512_mul_pd(y0, y0));
            let il = *inv_length.add(k);
            let wk = *weight.add(k);
            if BREAK {
                let brk2 = _mm512_set1_pd(*break_length2.add(k));
                let over = _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(bits & active, r2, brk2);
                if over != 0 {
                    let mut r2_lanes = [0.0f64; LANES];
                    _mm512_storeu_pd(r2_lanes.as_mut_ptr(), r2);
                    for l in (0..LANES).filter(|l| over & (1 << l) != 0) {
                        let e = start + k * LANES + l;
                        let stretch = r2_lanes[l].sqrt() * il - 1.0;
                        *w_out.dissipated.add(first + l) += 0.25 * wk * stretch * stretch / il;
                        *w_out.weight.add(e) = 0.0;
                        *w_out.break_length2.add(e) = f64::INFINITY;
                        newly[l] += 1;
                        if *store.fpm_node.get_unchecked(j0 + l) {
                            *w_out.broken_to_fpm.add(first + l) += 1;
                            *w_out.slice_broke_to_fpm.add(s) = 1;
                        }
                    }
                    bits &= !over;
                    *intact.add(k) = bits;
                }
            }
            // Broken and cut bonds: the mask zeroes their force whatever the lane computed.
            let inv_r = inv_sqrt(r2);
            let fs = _mm512_maskz_mul_pd(
                bits,
                _mm512_set1_pd(wk),
                _mm512_sub_pd(_mm512_set1_pd(il), inv_r),
            );
            acc0 = _mm512_fmadd_pd(fs, y0, acc0);
            acc1 = _mm512_fmadd_pd(fs, y1, acc1);
            if ENERGY {
                // W_i += w s^2 |xi| / 4 with s = r/|xi| - 1 (module doc).
                let stretch = _mm512_fmsub_pd(
                    _mm512_mul_pd(r2, inv_r),
                    _mm512_set1_pd(il),
                    _mm512_set1_pd(1.0),
                );
                let term = _mm512_maskz_mul_pd(
                    bits,
                    _mm512_mul_pd(stretch, stretch),
                    _mm512_set1_pd(0.25 * wk / il),
                );
                energy = _mm512_add_pd(energy, term);
            }
        }
        let mut acc = [[0.0f64; LANES]; 2];
        _mm512_storeu_pd(acc[0].as_mut_ptr(), acc0);
        _mm512_storeu_pd(acc[1].as_mut_ptr(), acc1);
        let mut e = [0.0f64; LANES];
        _mm512_storeu_pd(e.as_mut_ptr(), energy);
        let nodes: [usize; LANES] = std::array::from_fn(|l| first + l);
        write_lanes::<2, BREAK, ENERGY>(store, w_out, s, &nodes, &acc, &e, &newly);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bonds::BondSpec;
    use crate::geometry::{regular_grid_2d, Centring};
    use crate::neighbours::find_families;

    /// The portable stencil kernel (what builds without AVX-512 run) against the general
    /// kernel, breaking and energies included; `tests/stencil.rs` checks the AVX-512 one.
    #[test]
    fn portable_stencil_kernel_matches_the_general_kernel() {
        let dx = 0.25e-3;
        let (cloud, _) = regular_grid_2d(
            [0.0, 0.0],
            [48.0 * dx, 16.0 * dx],
            [48, 16],
            Centring::Cell,
            1.0,
        )
        .unwrap();
        let n = cloud.len();
        let families = find_families(&cloud, 4.5 * dx);
        let no_fail = vec![false; n];
        let spec = BondSpec {
            micromodulus: 1e20,
            critical_stretch: 1e-3,
            horizon: 4.0 * dx,
            spacing: dx,
            cuts: &[],
            no_fail: &no_fail,
            breaking: true,
            pd_nodes: None,
            active: None,
        };
        let (mut fast, x) = BondStore::build(&cloud, &families, &spec).unwrap();
        assert_eq!(fast.stencils.stencil_slices(), fast.slices());
        let mut general = fast.clone();
        general.stencils.of_slice.fill(GENERAL);
        let p = fast.padded_nodes();
        // Strain 1e-4 plus a bump that breaks bonds around x = 6 mm.
        let u: [Vec<f64>; 2] = [
            x[0].iter().map(|&v| 1e-4 * v).collect(),
            x[0].iter()
                .map(|&v| 2e-6 * (-((v - 0.006) / 5e-4).powi(2)).exp())
                .collect(),
        ];
        let run = |store: &mut BondStore, portable: bool| {
            let mut f = [vec![0.0; p], vec![0.0; p]];
            let mut e = vec![0.0; p];
            let k = SliceKernel::new(store, &mut f, &mut e);
            for s in 0..k.slices() {
                let st = unsafe { &*k.store };
                let t = st.stencils.of_slice[s];
                unsafe {
                    if portable && t != GENERAL {
                        let first = st.lane_node[s * LANES] as usize;
                        stencil_kernel::<2, true, true>(st, &x, &u, &k.writes, s, first, t);
                    } else {
                        k.slice::<true, true>(&x, &u, s);
                    }
                }
            }
            (f, e)
        };
        let (fa, ea) = run(&mut fast, true);
        let (fb, eb) = run(&mut general, false);
        assert!(fast.broken_bonds() > 100, "the bump must break bonds");
        assert_eq!(fast.broken, general.broken);
        for (a, b) in fa.iter().chain([&ea]).zip(fb.iter().chain([&eb])) {
            let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let worst = a
                .iter()
                .zip(b)
                .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
            assert!(worst <= 1e-9 * scale, "{worst:e} of {scale:e}");
        }
    }
}
