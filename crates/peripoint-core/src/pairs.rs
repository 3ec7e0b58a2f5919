//! Bond forces a pair at a time (Newton's third law): on a pure-PD body (every node PD, no FPM,
//! a bond law that only breaks bonds), each bond is evaluated once, from its end with the lower
//! index, and its force goes to both ends with opposite signs. Stencil slices (`crate::stencil`)
//! take their forward slots (offset > 0); general slices, the entries whose partner has the
//! higher index.
//!
//! In the bond-based model the pairwise force density of bond ij is f_ij = w s e_ij with
//! w = c beta V_j (Silling & Askari 2005); with equal volumes and the same partial-volume
//! factor and breaking rule at both ends, w_ij = w_ji and f_ji = -f_ij exactly. The kernel
//! forms the bond as the directed kernel does, xi + (u_j - u_i), and adds f to node i and -f to
//! node j: half the square roots and divisions of the directed loop, which dominate its cost.
//! A bond that breaks breaks for both ends in the same step (the directed loop breaks both as
//! well: the two ends see the same |xi + eta|^2).
//!
//! The partner's share goes to a reaction array (`State::f_reaction`) that is folded into the
//! force once every share of a node is in (`PairKernel::fold`). For the same bits whatever the
//! thread count, every node receives its shares in a fixed order: the slices are cut into
//! bands at least as long as the largest forward offset, so a band's pairs reach into itself
//! and the next band only. All even bands run first (in any order, on any threads: they write
//! disjoint parts of the reaction array), then all odd ones: a node of an even band gets its
//! own band's shares and then those of the band before; a node of an odd band the other way
//! round. An odd band's nodes and the next band's are complete once the odd band has run.

use crate::bonds::{BondStore, LANES};
use crate::material::BondLaw;
use crate::pd::KernelMode;
use crate::simd::F64x8;
use crate::stencil::GENERAL;

/// Relative tolerance to which the data of a bond's two directed entries must agree (the
/// stencil tables' own, `crate::stencil`): the pair uses the lower end's.
const SAME: f64 = 1e-9;

/// Whether two values of a bond's data agree to SAME.
fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= SAME * a.abs().max(b.abs())
}

/// A directed entry as the symmetry check sees it: intact, and (1/|xi|, weight, squared
/// breaking length).
type EntryData = (bool, [f64; 3]);

/// Whether a bond's two directed entries can be one pair: both intact or both not, and an
/// intact bond's length, weight and breaking length (finite or not) the same to SAME.
fn same_bond((intact, a): EntryData, (back, b): EntryData) -> bool {
    intact == back
        && (!intact
            || close(a[0], b[0])
                && close(a[1], b[1])
                && a[2].is_finite() == b[2].is_finite()
                && close(a[2], b[2]))
}

/// The fewest bands a pair schedule runs in: two per phase (module doc), so that two threads
/// share each phase.
pub const MIN_BANDS: usize = 4;

/// Which slots of each stencil the pair kernel visits, and the bands it runs in.
#[derive(Debug, Clone)]
pub struct PairSchedule {
    /// Per stencil, the slots (indices into its table) whose partner lies ahead (offset > 0),
    /// in the order the kernel visits them: by column offset first, so that consecutive slots
    /// write rows of the reaction array apart from each other (a store and a load of
    /// overlapping vectors in a row stall the CPU).
    forward: Vec<Vec<u32>>,
    /// Band b holds the slices band_start[b]..band_start[b + 1].
    band_start: Vec<usize>,
    /// The largest forward offset: the reaction arrays reach this far past the last node.
    reach: usize,
}

impl PairSchedule {
    /// The schedule of a store whose bonds can all be evaluated as pairs: every node PD and in
    /// the lane of its index (slice s holds the nodes 8s..8s+8), a law whose weights only
    /// change to zero, and the two directed entries of every bond with the same data (weight,
    /// length, breaking length, intact). None otherwise: the directed loop then runs as it
    /// does for any body.
    pub fn for_store(store: &BondStore) -> Option<PairSchedule> {
        let st = &store.stencils;
        let n = store.nodes;
        let slices = store.slices();
        if slices == 0 || !store.law.weights_change_only_to_zero() {
            return None;
        }
        let pd_in_order = (0..slices).all(|s| {
            store.lane_active[s] == u8::MAX
                && (0..LANES).all(|l| store.lane_node[s * LANES + l] as usize == s * LANES + l)
        });
        if !pd_in_order || store.fpm_node[..n].iter().any(|&f| f) {
            return None;
        }
        let tables = st.start.len() - 1;
        let mut forward = Vec::with_capacity(tables);
        let mut reach = 0usize;
        for t in 0..tables {
            let slots = st.start[t]..st.start[t + 1];
            let mut ks: Vec<u32> = slots
                .clone()
                .filter(|&k| st.offset[k] > 0)
                .map(|k| (k - slots.start) as u32)
                .collect();
            // By x component first, then the others (in nanometres: distinct grid offsets).
            ks.sort_by_key(|&k| {
                let slot = slots.start + k as usize;
                st.bond_vector[slot * st.dims..(slot + 1) * st.dims]
                    .iter()
                    .map(|&c| (c * 1e9).round() as i64)
                    .collect::<Vec<i64>>()
            });
            if let Some(&o) = slots.clone().map(|k| &st.offset[k]).max() {
                reach = reach.max(o.max(0) as usize);
            }
            forward.push(ks);
        }
        // General slices: the entries whose partner lies ahead.
        for sl in (0..slices).filter(|&sl| st.of_slice[sl] == GENERAL) {
            let (start, end) = (store.slice_start[sl], store.slice_start[sl + 1]);
            for e in start..end {
                let (i, j) = (sl * LANES + (e - start) % LANES, store.partner_of(e));
                if i < n && j < n && j > i {
                    reach = reach.max(j - i);
                }
            }
        }
        if !Self::symmetric(store) || !Self::general_symmetric(store) {
            return None;
        }
        // Bands of at least `reach` nodes (whole slices), and at least 16 slices.
        let band = (reach.div_ceil(LANES)).max(16);
        let mut band_start: Vec<usize> = (0..slices).step_by(band).collect();
        band_start.push(slices);
        // A short last band joins the one before (it still spans the reach).
        if band_start.len() > 2 && slices - band_start[band_start.len() - 2] < band {
            band_start.remove(band_start.len() - 2);
        }
        // With fewer bands the even and the odd phase each leave threads idle (one band when
        // the partners lie a whole layer ahead): the directed loop, which needs no bands, is
        // faster then. The rule does not depend on the thread count, so neither do the bits.
        if band_start.len() - 1 < MIN_BANDS {
            return None;
        }
        Some(PairSchedule {
            forward,
            band_start,
            reach,
        })
    }

    /// Whether each bond's two directed entries carry the same data (to SAME), so that one
    /// evaluation serves both ends. Reverse slots are found once per (slot, partner slice).
    fn symmetric(store: &BondStore) -> bool {
        let st = &store.stencils;
        let mut reverse: std::collections::HashMap<(usize, usize), Option<usize>> =
            std::collections::HashMap::new();
        // Consecutive lanes mostly share the partner slice: the last lookup, kept.
        let mut last: Option<((usize, usize), Option<usize>)> = None;
        for s in (0..store.slices()).filter(|&s| st.of_slice[s] != GENERAL) {
            let t = st.of_slice[s] as usize;
            let t0 = st.start[t];
            let start = store.slice_start[s];
            for k in 0..(st.start[t + 1] - t0) {
                let o = st.offset[t0 + k];
                if o <= 0 {
                    continue;
                }
                let row = (start + k * LANES) / LANES;
                for l in 0..LANES {
                    if store.in_family[row] & (1 << l) == 0 {
                        continue;
                    }
                    let i = s * LANES + l;
                    let j = (i as isize + o) as usize;
                    let sj = j / LANES;
                    if st.of_slice[sj] == GENERAL {
                        if !Self::same_data(store, start + k * LANES + l, j, i) {
                            return false;
                        }
                        continue;
                    }
                    let tj = st.of_slice[sj] as usize;
                    // The slot of j's stencil with offset -o, the same for every lane of sj.
                    let kr = match last {
                        Some((key, kr)) if key == (t0 + k, tj) => kr,
                        _ => {
                            let kr = *reverse.entry((t0 + k, tj)).or_insert_with(|| {
                                let r = st.start[tj]..st.start[tj + 1];
                                r.clone().position(|q| st.offset[q] == -o)
                            });
                            last = Some(((t0 + k, tj), kr));
                            kr
                        }
                    };
                    let Some(kr) = kr else {
                        return false;
                    };
                    let (a, b) = (t0 + k, st.start[tj] + kr);
                    let er = store.slice_start[sj] + kr * LANES + j % LANES;
                    let slot = |q: usize| [st.inv_length[q], st.weight[q], st.break_length2[q]];
                    let same = store.in_family[er / LANES] & (1 << (j % LANES)) != 0
                        && same_bond(
                            (store.is_intact(start + k * LANES + l), slot(a)),
                            (store.is_intact(er), slot(b)),
                        );
                    if !same {
                        return false;
                    }
                }
            }
        }
        true
    }

    /// `symmetric` for the forward entries of the general slices (a few per grid row, or most
    /// slices of a body off the grid): each against its reverse, found in the family of j.
    fn general_symmetric(store: &BondStore) -> bool {
        let n = store.nodes;
        (0..store.slices())
            .filter(|&s| store.stencils.of_slice[s] == GENERAL)
            .all(|s| {
                let (start, end) = (store.slice_start[s], store.slice_start[s + 1]);
                (start..end).all(|e| {
                    let (i, j) = (s * LANES + (e - start) % LANES, store.partner_of(e));
                    !(i < n
                        && j < n
                        && j > i
                        && store.in_family[e / LANES] & (1 << (e % LANES)) != 0)
                        || Self::same_data(store, e, j, i)
                })
            })
    }

    /// Whether entry e (a bond of node i to j) and the entry of j's family back to i carry the
    /// same data, to SAME.
    fn same_data(store: &BondStore, e: usize, j: usize, i: usize) -> bool {
        let Some(r) = store.reverse_entry(j, i) else {
            return false;
        };
        let entry = |q: usize| {
            let data = [
                store.inv_length_of(q),
                store.weight_of(q),
                store.break_length2_of(q),
            ];
            (store.is_intact(q), data)
        };
        same_bond(entry(e), entry(r))
    }

    pub fn bands(&self) -> usize {
        self.band_start.len() - 1
    }

    /// The slices of band b.
    pub fn band_slices(&self, b: usize) -> std::ops::Range<usize> {
        self.band_start[b]..self.band_start[b + 1]
    }

    /// The length of a reaction array for `padded` nodes: the partners of the last slices'
    /// padding lanes lie up to `reach` beyond.
    pub fn reaction_len(&self, padded: usize) -> usize {
        padded + self.reach + LANES
    }
}

/// Raw views for the pair kernel's writes, valid while the arrays are neither moved nor
/// resized. A band's writes reach its own nodes and the next band's only (module doc).
pub struct PairKernel<const D: usize> {
    store: *const BondStore,
    schedule: *const PairSchedule,
    force: [*mut f64; D],
    energy: *mut f64,
    reaction: [*mut f64; D],
    reaction_energy: *mut f64,
    intact: *mut u8,
    breakable: *mut u8,
    broken: *mut u32,
    dissipated: *mut f64,
    /// The per-entry weights and breaking lengths of the general slices.
    weight: *mut f64,
    break_length2: *mut f64,
}
unsafe impl<const D: usize> Sync for PairKernel<D> {}
unsafe impl<const D: usize> Send for PairKernel<D> {}

impl<const D: usize> PairKernel<D> {
    pub fn new(
        store: &mut BondStore,
        schedule: &PairSchedule,
        force: &mut [Vec<f64>; D],
        energy: &mut [f64],
        reaction: &mut [Vec<f64>; D],
        reaction_energy: &mut [f64],
    ) -> Self {
        let padded = store.padded_nodes();
        let len = schedule.reaction_len(padded);
        for d in 0..D {
            assert!(force[d].len() == padded && reaction[d].len() == len);
        }
        assert!(energy.len() == padded || energy.is_empty());
        assert!(reaction_energy.len() == len || energy.is_empty());
        PairKernel {
            store: store as *const BondStore,
            schedule: schedule as *const PairSchedule,
            force: std::array::from_fn(|d| force[d].as_mut_ptr()),
            energy: energy.as_mut_ptr(),
            reaction: std::array::from_fn(|d| reaction[d].as_mut_ptr()),
            reaction_energy: reaction_energy.as_mut_ptr(),
            intact: store.state.intact.as_mut_ptr(),
            breakable: store.state.breakable.as_mut_ptr(),
            broken: store.broken.as_mut_ptr(),
            dissipated: store.dissipated.as_mut_ptr(),
            weight: store.state.weight.as_mut_ptr(),
            break_length2: store.state.break_length2.as_mut_ptr(),
        }
    }

    /// The pairs of every slice of band b, in order.
    ///
    /// # Safety
    /// No other thread runs band b, b - 1 or b + 1 meanwhile (the even bands, then the odd
    /// ones); `u` is padded; with energy, the kernel was built with energy arrays.
    pub unsafe fn band(&self, x: &[Vec<f64>; D], u: &[Vec<f64>; D], b: usize, mode: KernelMode) {
        let store = &*self.store;
        let schedule = &*self.schedule;
        for s in schedule.band_slices(b) {
            crate::with_law!(store.law, law => match (mode.break_bonds, mode.energy) {
                (true, false) => self.slice::<true, false, _>(law, x, u, s),
                (true, true) => self.slice::<true, true, _>(law, x, u, s),
                (false, false) => self.slice::<false, false, _>(law, x, u, s),
                (false, true) => self.slice::<false, true, _>(law, x, u, s),
            })
        }
    }

    /// Slice s by its kind: a stencil slice or a general one.
    #[inline(always)]
    unsafe fn slice<const BREAK: bool, const ENERGY: bool, L: BondLaw>(
        &self,
        law: L,
        x: &[Vec<f64>; D],
        u: &[Vec<f64>; D],
        s: usize,
    ) {
        let store = &*self.store;
        if *store.stencils.of_slice.get_unchecked(s) == GENERAL {
            self.general_slice::<BREAK, ENERGY, L>(law, x, u, s)
        } else {
            self.stencil_slice::<BREAK, ENERGY, L>(law, u, s)
        }
    }

    /// Add the reactions gathered for slice s's nodes to their forces (and energies), and
    /// clear them for the next step.
    ///
    /// # Safety
    /// Every share of these nodes is in (module doc), and no other thread touches them.
    #[inline(always)]
    pub unsafe fn fold(&self, s: usize, energy: bool) {
        let first = s * LANES;
        for d in 0..D {
            let (f, r) = (self.force[d].add(first), self.reaction[d].add(first));
            (F64x8::load(f) + F64x8::load(r)).store(f);
            F64x8::zero().store(r);
        }
        if energy {
            let (e, r) = (self.energy.add(first), self.reaction_energy.add(first));
            (F64x8::load(e) + F64x8::load(r)).store(e);
            F64x8::zero().store(r);
        }
    }

    /// The forward pairs of stencil slice s: their force on its 8 nodes (stored), the
    /// reactions on the partners (added), and the bonds that break (both ends).
    #[inline(always)]
    unsafe fn stencil_slice<const BREAK: bool, const ENERGY: bool, L: BondLaw>(
        &self,
        law: L,
        u: &[Vec<f64>; D],
        s: usize,
    ) {
        let store = &*self.store;
        let st = &store.stencils;
        let t = *st.of_slice.get_unchecked(s) as usize;
        let table = *st.start.get_unchecked(t);
        let start = *store.slice_start.get_unchecked(s);
        let first = s * LANES;
        let own_u: [F64x8; D] = std::array::from_fn(|d| F64x8::load(u[d].as_ptr().add(first)));
        let mut acc = [F64x8::zero(); D];
        let mut energy = F64x8::zero();
        let schedule = &*self.schedule;
        for &k in schedule.forward.get_unchecked(t) {
            let k = k as usize;
            let slot = table + k;
            let j0 = first.wrapping_add(*st.offset.get_unchecked(slot) as usize);
            let row = start / LANES + k;
            let mut bits = *self.intact.add(row);
            // xi + (u_j - u_i), as the directed kernel forms it; only intact bonds load their
            // partner (at a grid edge a lane without the bond may point outside the arrays).
            let y: [F64x8; D] = std::array::from_fn(|d| {
                F64x8::splat(*st.bond_vector.get_unchecked(D * slot + d))
                    + (F64x8::maskz_load(bits, u[d].as_ptr().wrapping_add(j0)) - own_u[d])
            });
            let mut r2 = y[0] * y[0];
            for d in 1..D {
                r2 = y[d].mul_add(y[d], r2);
            }
            let il = *st.inv_length.get_unchecked(slot);
            let wk = *st.weight.get_unchecked(slot);
            if BREAK {
                let over = r2.gt(F64x8::splat(*st.break_length2.get_unchecked(slot))) & bits;
                if over != 0 {
                    let r2 = r2.to_array();
                    for l in (0..LANES).filter(|&l| over & (1 << l) != 0) {
                        let e = start + k * LANES + l;
                        self.break_pair(law, store, first + l, j0 + l, e, r2[l], il, wk);
                    }
                    bits &= !over;
                }
            }
            let inv_r = r2.inv_sqrt();
            let fs = law.force_factor_lanes(bits, wk, il, inv_r);
            for d in 0..D {
                let f = fs * y[d];
                acc[d] = acc[d] + f;
                let r = self.reaction[d].add(j0);
                (F64x8::load(r) - f).store(r);
            }
            if ENERGY {
                // Both ends hold w s^2 |xi| / 4 of the bond (equal weights).
                let stretch = (r2 * inv_r).mul_add(F64x8::splat(il), F64x8::splat(-1.0));
                let e = law.energy_density_lanes(bits, wk, stretch, il);
                energy = energy + e;
                let r = self.reaction_energy.add(j0);
                (F64x8::load(r) + e).store(r);
            }
        }
        for d in 0..D {
            acc[d].store(self.force[d].add(first));
        }
        if ENERGY {
            energy.store(self.energy.add(first));
        }
    }

    /// `stencil_slice` for a general slice: each entry its own partner (gathered), length,
    /// weight and breaking length; the pairs are the intact entries whose partner has the
    /// higher index, and their reactions are added one by one, in entry order.
    #[inline(always)]
    unsafe fn general_slice<const BREAK: bool, const ENERGY: bool, L: BondLaw>(
        &self,
        law: L,
        x: &[Vec<f64>; D],
        u: &[Vec<f64>; D],
        s: usize,
    ) {
        let store = &*self.store;
        let start = *store.slice_start.get_unchecked(s);
        let width = *store.slice_width.get_unchecked(s) as usize;
        let general = *store.general_start.get_unchecked(s);
        let first = s * LANES;
        let nodes: [usize; LANES] = std::array::from_fn(|l| first + l);
        let (own_x, own_u) = crate::pd::lane_positions(x, u, &nodes);
        let mut acc = [[0.0f64; LANES]; D];
        let mut energy = [0.0f64; LANES];
        for k in 0..width {
            let row = start / LANES + k;
            let g = general + k * LANES;
            let mut bits = *self.intact.add(row);
            for l in 0..LANES {
                if *store.partner.get_unchecked(g + l) as usize <= first + l {
                    bits &= !(1u8 << l);
                }
            }
            if bits == 0 {
                continue;
            }
            for l in (0..LANES).filter(|&l| bits & (1 << l) != 0) {
                let j = *store.partner.get_unchecked(g + l) as usize;
                let mut y = [0.0f64; D];
                let mut r2 = 0.0;
                for d in 0..D {
                    // (x_j - x_i) + (u_j - u_i), as the directed kernel forms it.
                    y[d] = (x[d].get_unchecked(j) - own_x[d][l])
                        + (u[d].get_unchecked(j) - own_u[d][l]);
                    r2 += y[d] * y[d];
                }
                let il = *store.inv_length.get_unchecked(g + l);
                let w = *self.weight.add(g + l);
                if BREAK && r2 > *self.break_length2.add(g + l) {
                    self.break_pair(law, store, first + l, j, start + k * LANES + l, r2, il, w);
                    continue;
                }
                let inv_r = 1.0 / r2.sqrt();
                let fs = law.force_factor(w, il, inv_r);
                for d in 0..D {
                    let f = fs * y[d];
                    acc[d][l] += f;
                    *self.reaction[d].add(j) -= f;
                }
                if ENERGY {
                    let e = law.energy_density(w, r2 * inv_r * il - 1.0, il);
                    energy[l] += e;
                    *self.reaction_energy.add(j) += e;
                }
            }
        }
        for d in 0..D {
            F64x8::from_array(acc[d]).store(self.force[d].add(first));
        }
        if ENERGY {
            F64x8::from_array(energy).store(self.energy.add(first));
        }
    }

    /// Break the bond of entry e (node i to j), at both ends: the bond law's crossing (PMB:
    /// the bond breaks, dissipating its energy at each end), the intact bits and the data of
    /// both directed entries, the broken counts.
    #[allow(clippy::too_many_arguments)]
    #[cold]
    unsafe fn break_pair<L: BondLaw>(
        &self,
        law: L,
        store: &BondStore,
        i: usize,
        j: usize,
        e: usize,
        r2: f64,
        inv_length: f64,
        weight: f64,
    ) {
        let (mut w, mut t2) = (weight, f64::INFINITY);
        let c = law.cross(&mut w, &mut t2, r2, inv_length);
        // Pair schedules hold laws that only break bonds: the weight is now zero for good.
        debug_assert!(c.broke && w == 0.0, "a pair's bond law only breaks bonds");
        let er = store
            .reverse_entry(j, i)
            .expect("pair schedules hold symmetric families (`PairSchedule::symmetric`)");
        for (entry, node) in [(e, i), (er, j)] {
            self.clear_entry(store, entry, node / LANES);
            *self.dissipated.add(node) += c.dissipated;
            *self.broken.add(node) += 1;
        }
    }

    /// Mark entry e of slice s broken: its intact bit, and its breakable bit (stencil slice)
    /// or its weight and breaking length (general slice).
    unsafe fn clear_entry(&self, store: &BondStore, e: usize, s: usize) {
        let (row, bit) = (e / LANES, !(1u8 << (e % LANES)));
        *self.intact.add(row) &= bit;
        if store.stencils.of_slice[s] == GENERAL {
            let g = store.general_start[s] + (e - store.slice_start[s]);
            *self.weight.add(g) = 0.0;
            *self.break_length2.add(g) = f64::INFINITY;
        } else {
            *self.breakable.add(row) &= bit;
        }
    }
}
