//! Stencil slices: the compact form of the bond store for the slices of a regular grid.
//!
//! On a regular grid, 8 consecutive nodes of one row have the same family shape: bond slot k
//! of every lane points the same index offset away (the families are sorted by index), with
//! the same bond vector xi, 1/|xi|, weight c beta V_j and breaking length. For such a slice
//! the kernel needs per slot one offset and these numbers, shared by the 8 lanes, plus a byte
//! holding which of the 8 bonds are still intact. It forms xi + (u_j - u_i) with contiguous
//! vector loads of the partners' displacements instead of gathers of positions and
//! displacements, and streams about 1/8 of the per-bond data. The equations (the PMB bond
//! force of Silling 2000 and Silling & Askari 2005) are unchanged; the forces agree with the
//! general path's to round-off (tested).
//!
//! Node coordinates of a grid carry round-off, so the lengths of equal bonds differ in their
//! last bits from node to node, and the partial-volume factor of bonds at the horizon's edge
//! amplifies that (beta = 0.03 has a relative error 30x the length's: a few 1e-12 at x = 9 cm).
//! Lengths and weights that agree to 1e-9 count as equal, and the store then gives all 8 lanes
//! the stencil's values (a change of the bond data below 1e-9, far below the discretisation
//! error), so that both paths read the same numbers.
//!
//! The per-bond arrays of `BondStore` stay the truth for everything else (damage, switching,
//! engine state); the stencil kernel writes a bond's break there too. The intact bytes are kept
//! for every slice, stencil or not: both kernels and `BondStore::activate` clear a bit when
//! they zero a weight, and a state restore rebuilds them (`refresh_intact`). Checkpoints rely
//! on that to find the changed bonds (`Simulation::bond_changes`).

use crate::bonds::{BondStore, LANES};
use rayon::prelude::*;
use std::collections::HashMap;

/// No stencil: the slice goes through the general (gathering) kernel.
pub const GENERAL: u32 = u32::MAX;

#[derive(Debug, Clone, Default)]
pub struct Stencils {
    /// Per slice, its stencil or `GENERAL`.
    pub of_slice: Vec<u32>,
    /// Stencil t owns slots start[t]..start[t+1] of the arrays below.
    pub start: Vec<usize>,
    /// Per slot: partner index minus the node index (the same for the 8 lanes).
    pub offset: Vec<isize>,
    /// Reference bond vector xi = x_j - x_i, `dims` values per slot: the kernel forms
    /// xi + (u_j - u_i) without loading the partners' positions.
    pub bond_vector: Vec<f64>,
    pub dims: usize,
    pub inv_length: Vec<f64>,
    /// c beta V_j of an intact bond.
    pub weight: Vec<f64>,
    /// ((1 + s0)|xi|)^2, infinite where the bond may not break.
    pub break_length2: Vec<f64>,
    /// Per slot row of the store (entry / LANES): bit l set while the bond of lane l is intact.
    pub intact: Vec<u8>,
}

/// The squared breaking length of a bond of this length (the one formula of the store).
#[inline]
pub fn break_length2(critical_stretch: f64, inv_length: f64) -> f64 {
    ((1.0 + critical_stretch) / inv_length).powi(2)
}

impl Stencils {
    /// Find the stencil slices of a freshly built store (every bond intact except notch-cut
    /// ones), and make the store's per-bond data of those slices equal across lanes. Identical
    /// slot tables are stored once. Without `shared_weights` (a bond law whose weights soften,
    /// `BondLaw::WEIGHTS_CHANGE_ONLY_TO_ZERO`) every slice stays general.
    pub fn find(store: &mut BondStore, coords: &[Vec<f64>], shared_weights: bool) -> Stencils {
        let n = store.nodes;
        let mut st = Stencils {
            of_slice: vec![GENERAL; store.slices()],
            start: vec![0],
            intact: vec![0; store.partner.len() / LANES],
            dims: coords.len(),
            ..Default::default()
        };
        // Slot tables by their offsets; a slice whose values agree with a stored table (to
        // SAME) takes that table, so a whole grid needs a few dozen tables (cache-resident).
        let mut by_offsets: HashMap<Vec<isize>, Vec<u32>> = HashMap::new();
        let aligned: Vec<bool> = (0..store.slices())
            .map(|s| shared_weights && align_lanes(store, s, n))
            .collect();
        // The slices' tables are independent of each other: built in parallel.
        let shared: &BondStore = store;
        let tables: Vec<Option<SlotTable>> = (0..shared.slices())
            .into_par_iter()
            .map(|s| {
                if aligned[s] {
                    slot_table(shared, coords, s, n)
                } else {
                    None
                }
            })
            .collect();
        for (s, table) in tables.into_iter().enumerate() {
            let Some(table) = table else {
                continue;
            };
            let known = match by_offsets.get_mut(&table.offset) {
                Some(known) => known,
                None => by_offsets.entry(table.offset.clone()).or_default(),
            };
            let t = match known.iter().find(|&&t| st.agrees(t, &table)) {
                Some(&t) => t,
                None => {
                    let t = (st.start.len() - 1) as u32;
                    st.offset.extend_from_slice(&table.offset);
                    st.bond_vector.extend_from_slice(&table.bond_vector);
                    st.inv_length.extend_from_slice(&table.inv_length);
                    st.weight.extend_from_slice(&table.weight);
                    st.break_length2.extend_from_slice(&table.break_length2);
                    st.start.push(st.offset.len());
                    known.push(t);
                    t
                }
            };
            st.of_slice[s] = t;
            st.canonicalise(store, s, t);
        }
        st.refresh_intact(store);
        st
    }

    fn slots(&self, t: u32) -> std::ops::Range<usize> {
        self.start[t as usize]..self.start[t as usize + 1]
    }

    /// Whether table t holds the same numbers as `table` (to SAME; a slot whose bonds are all
    /// cut has weight 0 and agrees with any weight).
    fn agrees(&self, t: u32, table: &SlotTable) -> bool {
        let r = self.slots(t);
        let all = |a: &[f64], b: &[f64], f: &dyn Fn(f64, f64) -> bool| {
            a.iter().zip(b).all(|(&x, &y)| f(x, y))
        };
        // Bond vectors agree component by component to SAME of the bond's length.
        let dims = self.dims;
        let vectors = self.bond_vector[r.start * dims..r.end * dims]
            .chunks(dims)
            .zip(table.bond_vector.chunks(dims))
            .zip(&table.inv_length)
            .all(|((a, b), il)| a.iter().zip(b).all(|(p, q)| (p - q).abs() * il <= SAME));
        vectors
            && all(&self.inv_length[r.clone()], &table.inv_length, &close)
            && all(&self.weight[r.clone()], &table.weight, &|a, b| {
                a == 0.0 || b == 0.0 || close(a, b)
            })
            && all(&self.break_length2[r], &table.break_length2, &|a, b| {
                a.is_finite() == b.is_finite() && (!a.is_finite() || close(a, b))
            })
    }

    /// Give every lane of slice s the values of table t (see the module doc).
    fn canonicalise(&mut self, store: &mut BondStore, s: usize, t: u32) {
        let start = store.slice_start[s];
        for (k, slot) in self.slots(t).enumerate() {
            if self.weight[slot] == 0.0 {
                // The table's first slice had this slot cut in every lane: take a weight now.
                self.weight[slot] = (0..LANES)
                    .map(|l| store.weight[start + k * LANES + l])
                    .find(|&w| w != 0.0)
                    .unwrap_or(0.0);
            }
            for l in 0..LANES {
                let e = start + k * LANES + l;
                if store.partner[e] as usize == store.nodes {
                    continue; // padding: this lane has no such bond
                }
                store.inv_length[e] = self.inv_length[slot];
                if store.weight[e] != 0.0 {
                    store.weight[e] = self.weight[slot];
                }
                if store.break_length2[e].is_finite() {
                    store.break_length2[e] = self.break_length2[slot];
                }
            }
        }
    }

    /// Rebuild the intact bytes from the store's weights (zero once broken or cut).
    pub fn refresh_intact(&mut self, store: &BondStore) {
        for (row, byte) in self.intact.iter_mut().enumerate() {
            let e = row * LANES;
            *byte = (0..LANES)
                .filter(|&l| store.weight[e + l] != 0.0)
                .fold(0u8, |m, l| m | (1 << l));
        }
    }

    /// Slices that use a stencil.
    pub fn stencil_slices(&self) -> usize {
        self.of_slice.iter().filter(|&&t| t != GENERAL).count()
    }
}

struct SlotTable {
    offset: Vec<isize>,
    bond_vector: Vec<f64>,
    inv_length: Vec<f64>,
    weight: Vec<f64>,
    break_length2: Vec<f64>,
}

/// Relative agreement under which two bond lengths or weights are the same number.
const SAME: f64 = 1e-9;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= SAME * a.abs().max(b.abs())
}

/// Put the bonds of slice s's lanes in the slots of their offsets when the lanes' families
/// are parts of one family shape of `width` offsets (the slices at a grid's left and right
/// edges, where the outer lanes miss bonds): bond slot k of every lane then points offset k
/// away or holds padding. Returns false (and leaves the slice alone) otherwise.
fn align_lanes(store: &mut BondStore, s: usize, n: usize) -> bool {
    if !store.slice_contiguous[s] {
        return false;
    }
    let first = store.lane_node[s * LANES] as usize;
    if first + LANES > n {
        return false; // padding lanes
    }
    let (start, width) = (store.slice_start[s], store.slice_width[s] as usize);
    let present = |e: usize| store.partner[e] as usize != n;
    let offset = |o: usize| store.partner[start + o] as isize - (first + o % LANES) as isize;
    // Already aligned (every slice of a grid's interior): nothing to move.
    let aligned = (0..width).all(|k| {
        let row = k * LANES;
        let mut lanes = (row..row + LANES).filter(|&o| present(start + o));
        lanes
            .next()
            .is_none_or(|o0| lanes.all(|o| offset(o) == offset(o0)))
    });
    if aligned {
        return true;
    }
    let mut union: Vec<isize> = (0..width * LANES)
        .filter(|&o| present(start + o))
        .map(|o| store.partner[start + o] as isize - (first + o % LANES) as isize)
        .collect();
    union.sort_unstable();
    union.dedup();
    if union.len() != width {
        return false;
    }
    // New slot of every entry (padding entries keep their padding values).
    let mut moved = vec![usize::MAX; width * LANES];
    for o in (0..width * LANES).filter(|&o| present(start + o)) {
        let off = store.partner[start + o] as isize - (first + o % LANES) as isize;
        let k = union.binary_search(&off).expect("offset is in the union");
        moved[k * LANES + o % LANES] = o;
    }
    fn permute<T: Copy>(v: &mut [T], start: usize, moved: &[usize], pad: T) {
        let old: Vec<T> = v[start..start + moved.len()].to_vec();
        for (slot, &o) in moved.iter().enumerate() {
            v[start + slot] = if o == usize::MAX { pad } else { old[o] };
        }
    }
    let dummy = n as u32;
    permute(&mut store.partner, start, &moved, dummy);
    permute(&mut store.inv_length, start, &moved, 1.0);
    permute(&mut store.weight, start, &moved, 0.0);
    permute(&mut store.break_length2, start, &moved, f64::INFINITY);
    true
}

/// The shared slot table of slice s (the first present lane's values), or None when its lanes
/// differ in any slot. Padding entries (lanes without that bond) take no part.
fn slot_table(store: &BondStore, coords: &[Vec<f64>], s: usize, n: usize) -> Option<SlotTable> {
    let first = store.lane_node[s * LANES] as usize;
    let width = store.slice_width[s] as usize;
    let start = store.slice_start[s];
    let mut table = SlotTable {
        offset: Vec::with_capacity(width),
        bond_vector: Vec::with_capacity(width * coords.len()),
        inv_length: Vec::with_capacity(width),
        weight: Vec::with_capacity(width),
        break_length2: Vec::with_capacity(width),
    };
    for k in 0..width {
        let row = start + k * LANES;
        let present = |l: &usize| store.partner[row + l] as usize != n;
        let l0 = (0..LANES).find(present)?;
        let j0 = store.partner[row + l0] as usize;
        let off = j0 as isize - (first + l0) as isize;
        let il = store.inv_length[row + l0];
        let mut xi = [0.0f64; 3];
        for (d, c) in coords.iter().enumerate() {
            xi[d] = c[j0] - c[first + l0];
        }
        // The weight of an intact bond: any lane's that is not notch-cut (all equal).
        let mut w = 0.0;
        let mut brk: Option<f64> = None;
        for l in (0..LANES).filter(present) {
            let e = row + l;
            let j = store.partner[e] as usize;
            if j as isize - (first + l) as isize != off || !close(store.inv_length[e], il) {
                return None;
            }
            // Same length is not enough: the bond vectors must agree too.
            if coords
                .iter()
                .zip(&xi)
                .any(|(c, x)| ((c[j] - c[first + l]) - x).abs() * il > SAME)
            {
                return None;
            }
            let we = store.weight[e];
            if we != 0.0 {
                if w != 0.0 && !close(we, w) {
                    return None;
                }
                if w == 0.0 {
                    w = we;
                }
            }
            // What the store gives (or gives on activation) this bond as breaking length.
            let i = first + l;
            let b = if store.breaking && !store.no_fail[i] && !store.no_fail[j] {
                break_length2(store.law.threshold_stretch(), il)
            } else {
                f64::INFINITY
            };
            if brk.is_some_and(|v: f64| v.is_finite() != b.is_finite()) {
                return None;
            }
            if brk.is_none() {
                brk = Some(b);
            }
            // An intact PD bond must already carry a breaking length of that kind.
            let active = store.lane_active[s] & (1 << l) != 0;
            if we != 0.0 && active && store.break_length2[e].is_finite() != b.is_finite() {
                return None;
            }
        }
        table.offset.push(off);
        table.bond_vector.extend_from_slice(&xi[..coords.len()]);
        table.inv_length.push(il);
        table.weight.push(w);
        table.break_length2.push(brk.unwrap_or(f64::INFINITY));
    }
    Some(table)
}
