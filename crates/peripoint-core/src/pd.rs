//! The bond-based PD force kernels, over the SELL-C bond store.
//!
//! Discrete equation of motion (Silling & Askari 2005):
//!   rho u_i'' = sum_j w_ij s_ij e_ij + b_i,  e_ij = (xi+eta)/|xi+eta|,
//! with the bond's weight w = c beta V_j (times 1 - d for a softened bond) in the secant form
//! of the bond laws (`crate::material`). With s = r/|xi| - 1 the bond term is
//! w (1/|xi| - 1/r) (xi+eta): one reciprocal square root per bond (`F64x8::inv_sqrt`). Stencil
//! slices (`crate::stencil`) take the contiguous-load kernel; the others gather their partners.
//! The node's strain-energy density is W_i = 1/4 sum_j w s^2 |xi|. A bond whose |xi + eta|^2
//! passes its threshold goes to its law (`BondLaw::cross`): it breaks or softens.

use crate::bonds::{BondStore, LANES};
use crate::material::BondLaw;
use crate::simd::{F64x8, Lanes};
use crate::stencil::GENERAL;
use rayon::prelude::*;

/// Raw views for the writes of one kernel call. Each slice of the store (and its C nodes) is
/// owned by exactly one task, so the writes never alias. `weight` and `break_length2` are the
/// per-entry arrays of the general slices; `intact` and `breakable` the per-slot-row bytes.
struct Writes<const D: usize> {
    weight: *mut f64,
    break_length2: *mut f64,
    breakable: *mut u8,
    broken: *mut u32,
    broken_to_fpm: *mut u32,
    slice_broke_to_fpm: *mut u8,
    any_broke_to_fpm: *const crate::bonds::Flag,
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
                weight: store.state.weight.as_mut_ptr(),
                break_length2: store.state.break_length2.as_mut_ptr(),
                breakable: store.state.breakable.as_mut_ptr(),
                broken: store.broken.as_mut_ptr(),
                broken_to_fpm: store.broken_to_fpm.as_mut_ptr(),
                slice_broke_to_fpm: store.slice_broke_to_fpm.as_mut_ptr(),
                any_broke_to_fpm: &store.any_broke_to_fpm,
                dissipated: store.dissipated.as_mut_ptr(),
                intact: store.state.intact.as_mut_ptr(),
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
        debug_assert!(x[0].len() == self.padded && u[0].len() == self.padded);
        let store = &*self.store;
        // Slice s owns bond entries slice_start[s]..slice_start[s+1] (and, if general, as many
        // per-entry values from general_start[s]) and the distinct nodes
        // lane_node[s*LANES..(s+1)*LANES]. Partner indices were validated against the padded
        // node count when the store was built.
        let first = *store.lane_node.get_unchecked(s * LANES) as usize;
        let stencil = *store.stencils.of_slice.get_unchecked(s);
        if stencil != GENERAL {
            let active = *store.lane_active.get_unchecked(s);
            self.stencil::<BREAK, ENERGY, false>(u, s, stencil, 0.0, active);
        } else if *store.slice_contiguous.get_unchecked(s) {
            crate::with_law!(store.law, law => {
                slice_kernel::<D, BREAK, ENERGY, _>(law, store, x, u, &self.writes, s, |l| first + l)
            })
        } else {
            crate::with_law!(store.law, law => {
                slice_kernel::<D, BREAK, ENERGY, _>(law, store, x, u, &self.writes, s, |l| {
                    *store.lane_node.get_unchecked(s * LANES + l) as usize
                })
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

    /// `slice_in_mode` for a stencil slice (None for a general one, which the kernel leaves
    /// alone) that also runs the switching check of its lanes `lanes` (`Switching::
    /// fused_check`): returns the lanes (at least those of `lanes`) with an intact bond whose |xi + eta|^2 / |xi|^2 is at or above
    /// `limit`, before this step's breaks, as the separate check finds them. On a checking
    /// step about half the front's slices hold PD lanes: their bonds are then formed once.
    ///
    /// # Safety
    /// As for `slice`.
    pub unsafe fn stencil_slice_checked(
        &self,
        u: &[Vec<f64>; D],
        s: usize,
        mode: KernelMode,
        limit: f64,
        lanes: u8,
    ) -> Option<u8> {
        let store = &*self.store;
        let stencil = *store.stencils.of_slice.get_unchecked(s);
        if stencil == GENERAL {
            return None;
        }
        let needed = *store.lane_active.get_unchecked(s) | lanes;
        Some(match (mode.break_bonds, mode.energy) {
            (true, false) => self.stencil::<true, false, true>(u, s, stencil, limit, needed),
            (true, true) => self.stencil::<true, true, true>(u, s, stencil, limit, needed),
            (false, false) => self.stencil::<false, false, true>(u, s, stencil, limit, needed),
            (false, true) => self.stencil::<false, true, true>(u, s, stencil, limit, needed),
        })
    }

    /// The stencil kernel on slice s: on the half that holds every lane of `needed` where
    /// half-slice vectors exist (AVX2, `F64x4`) and one does, on all 8 lanes otherwise.
    #[inline(always)]
    unsafe fn stencil<const BREAK: bool, const ENERGY: bool, const CHECK: bool>(
        &self,
        u: &[Vec<f64>; D],
        s: usize,
        stencil: u32,
        limit: f64,
        needed: u8,
    ) -> u8 {
        let store = &*self.store;
        let first = *store.lane_node.get_unchecked(s * LANES) as usize;
        let w = &self.writes;
        // Only laws whose weights change only to zero have stencil slices (`Stencils::find`).
        crate::with_law!(store.law, law => {
            if let Some(off) = crate::simd::half_of(needed) {
                return stencil_kernel::<D, BREAK, ENERGY, CHECK, crate::simd::F64x4, _>(
                    law, store, u, w, s, first, stencil, limit, off,
                );
            }
            stencil_kernel::<D, BREAK, ENERGY, CHECK, F64x8, _>(
                law, store, u, w, s, first, stencil, limit, 0,
            )
        })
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

/// One slice: `node(l)` is the node of lane l (first + l for the usual contiguous slice, which
/// keeps the own-node loads and force stores contiguous).
#[inline(always)]
unsafe fn slice_kernel<const D: usize, const BREAK: bool, const ENERGY: bool, L: BondLaw>(
    law: L,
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
    let general = *store.general_start.get_unchecked(s);
    let partner = store.partner.as_ptr().add(general);
    let inv_len = store.inv_length.as_ptr().add(general);
    let weight = w_out.weight.add(general);
    let brk2 = w_out.break_length2.add(general);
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
                        let il = *inv_len.add(o + l);
                        let c =
                            law.cross(&mut *weight.add(o + l), &mut *brk2.add(o + l), r2[l], il);
                        *w_out.dissipated.add(nodes[l]) += c.dissipated;
                        w[l] = *weight.add(o + l);
                        if c.broke {
                            *w_out.intact.add((start + o) / LANES) &= !(1u8 << l);
                            newly[l] += 1;
                            if *store.fpm_node.get_unchecked(*partner.add(o + l) as usize) {
                                *w_out.broken_to_fpm.add(nodes[l]) += 1;
                                *w_out.slice_broke_to_fpm.add(s) = 1;
                                (*w_out.any_broke_to_fpm).raise();
                            }
                        }
                    }
                }
            }
        }
        let inv_r = F64x8::from_array(r2).inv_sqrt().to_array();
        for l in 0..LANES {
            let il = *inv_len.add(o + l);
            let fs = law.force_factor(w[l], il, inv_r[l]);
            for d in 0..D {
                acc[d][l] += fs * y[d][l];
            }
            if ENERGY {
                let st = r2[l] * inv_r[l] * il - 1.0;
                energy[l] += law.energy_density(w[l], st, il);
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
/// vector xi among them; the intact byte of the slot says which lanes' bonds still carry force
/// (with the slot's weight), the breakable byte which may break (at the slot's length).
/// The bond is formed as xi + (u_j - u_i), so the partners' positions are never loaded. The
/// intact byte is the mask of the partner loads, of the breaking test and of the forces. Its
/// results differ from the general kernel's by round-off only (tested).
///
/// `V` holds the lanes computed: the 8 of the slice (`F64x8`, `off` = 0), or with AVX2 the
/// half `off`..`off` + 4 (`F64x4`) when the slice's PD lanes (and, checking, its front lanes)
/// all sit there: at the edge of the PD zone about half the partly PD slices do (Model II),
/// and their other half would be computed for nothing. A lane's arithmetic is the same either
/// way.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn stencil_kernel<
    const D: usize,
    const BREAK: bool,
    const ENERGY: bool,
    const CHECK: bool,
    V: Lanes,
    L: BondLaw,
>(
    law: L,
    store: &BondStore,
    u: &[Vec<f64>; D],
    w_out: &Writes<D>,
    s: usize,
    first: usize,
    stencil: u32,
    check_limit: f64,
    off: usize,
) -> u8 {
    let st = &store.stencils;
    let table = *st.start.get_unchecked(stencil as usize);
    let start = *store.slice_start.get_unchecked(s);
    let width = *store.slice_width.get_unchecked(s) as usize;
    // The bits of V's lanes, lane 0 of V being lane `off` of the slice.
    let ours = |byte: u8| ((byte as u32 >> off) & ((1u32 << V::N) - 1)) as u8;
    let active = ours(*store.lane_active.get_unchecked(s));
    let own_u: [V; D] = std::array::from_fn(|d| V::load(u[d].as_ptr().add(first + off)));
    let mut acc = [V::splat(0.0); D];
    let mut energy = V::splat(0.0);
    let mut newly = [0u32; LANES];
    let intact = w_out.intact.add(start / LANES);
    let breakable = w_out.breakable.add(start / LANES);
    let offset = st.offset.as_ptr().add(table);
    let xi = st.bond_vector.as_ptr().add(D * table);
    let inv_length = st.inv_length.as_ptr().add(table);
    let weight = st.weight.as_ptr().add(table);
    let break_length2 = st.break_length2.as_ptr().add(table);
    let mut hits = 0u8;
    for k in 0..width {
        let j0 = (first as isize).wrapping_add(*offset.add(k)) as usize;
        let mut bits = ours(*intact.add(k));
        // xi + eta with eta = u_j - u_i: a rigid translation gives eta = 0 exactly. Only intact
        // bonds load their partner: at a grid edge, a lane without the bond may point outside
        // the arrays, and a masked-off lane of a masked load reads nothing.
        let y: [V; D] = std::array::from_fn(|d| {
            V::splat(*xi.add(D * k + d))
                + (V::maskz_load(bits, u[d].as_ptr().wrapping_add(j0.wrapping_add(off))) - own_u[d])
        });
        let mut r2 = y[0] * y[0];
        for d in 1..D {
            r2 = y[d].mul_add(y[d], r2);
        }
        let il = *inv_length.add(k);
        let wk = *weight.add(k);
        if CHECK {
            // The switching check of `Switching::check_slice` (stretch measure) on the same
            // |xi + eta|^2, before this step's breaks: the same bits as the separate check.
            let il = V::splat(il);
            hits |= (r2 * il * il).ge(V::splat(check_limit)) & bits;
        }
        if BREAK {
            let over = r2.gt(V::splat(*break_length2.add(k))) & bits & active;
            if over != 0 {
                let mut r2_lanes = [0.0; LANES];
                r2.write_to(&mut r2_lanes);
                let may_break = *breakable.add(k) >> off;
                for l in (0..V::N).filter(|l| over & (1 << l) != 0) {
                    let lane = off + l;
                    // The slot's shared weight and breaking length are the bond's
                    // (`Stencils::canonicalise`).
                    let mut w = wk;
                    let mut t2 = if may_break & (1 << l) != 0 {
                        *break_length2.add(k)
                    } else {
                        f64::INFINITY
                    };
                    let c = law.cross(&mut w, &mut t2, r2_lanes[l], il);
                    // The bond's weight is now zero and it never breaks again: its cleared
                    // intact and breakable bits below say so.
                    debug_assert!(
                        c.broke && w == 0.0 && t2 == f64::INFINITY,
                        "a stencil slice's bond law only breaks bonds"
                    );
                    *w_out.dissipated.add(first + lane) += c.dissipated;
                    newly[lane] += 1;
                    if *store.fpm_node.get_unchecked(j0.wrapping_add(lane)) {
                        *w_out.broken_to_fpm.add(first + lane) += 1;
                        *w_out.slice_broke_to_fpm.add(s) = 1;
                        (*w_out.any_broke_to_fpm).raise();
                    }
                }
                bits &= !over;
                *intact.add(k) &= !(over << off);
                *breakable.add(k) &= !(over << off);
            }
        }
        // Broken and cut bonds: the mask zeroes their force whatever the lane computed.
        let inv_r = r2.inv_sqrt();
        let fs = law.force_factor_lanes(bits, wk, il, inv_r);
        for d in 0..D {
            acc[d] = fs.mul_add(y[d], acc[d]);
        }
        if ENERGY {
            // W_i += w s^2 |xi| / 4 with s = r/|xi| - 1 (module doc).
            let stretch = (r2 * inv_r).mul_add(V::splat(il), V::splat(-1.0));
            energy = energy + law.energy_density_lanes(bits, wk, stretch, il);
        }
    }
    // Back to the slice's 8 lanes (the others stay 0: not PD, so not written).
    let lanes_of = |v: V| {
        let (mut part, mut all) = ([0.0; LANES], [0.0; LANES]);
        v.write_to(&mut part);
        all[off..off + V::N].copy_from_slice(&part[..V::N]);
        all
    };
    let acc: [[f64; LANES]; D] = std::array::from_fn(|d| lanes_of(acc[d]));
    let nodes: [usize; LANES] = std::array::from_fn(|l| first + l);
    write_lanes::<D, BREAK, ENERGY>(store, w_out, s, &nodes, &acc, &lanes_of(energy), &newly);
    hits << off
}
