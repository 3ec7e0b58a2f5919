//! Stencil slices: the compact form of the bond store for the slices of a regular grid.
//!
//! On a regular grid, 8 consecutive nodes of one row have the same family shape: bond slot k
//! of every lane points the same index offset away (the families are sorted by index), with
//! the same bond vector xi, 1/|xi|, weight c beta V_j and breaking length. For such a slice
//! the store keeps per slot one offset and these numbers, shared by the 8 lanes, and per slot
//! row three bytes, a bit per lane: the bond belongs to the lane's family, it is still intact,
//! it may break (`BondStore`'s module doc). No per-bond array exists for it. The kernel forms
//! xi + (u_j - u_i) with contiguous vector loads of the partners' displacements instead of
//! gathers of positions and displacements, and streams about 1/8 of the per-bond data. The
//! equations (the PMB bond force of Silling 2000 and Silling & Askari 2005) are unchanged; the
//! forces agree with the general path's to round-off (tested).
//!
//! Node coordinates of a grid carry round-off, so the lengths of equal bonds differ in their
//! last bits from node to node, and the partial-volume factor of bonds at the horizon's edge
//! amplifies that (beta = 0.03 has a relative error 30x the length's: a few 1e-12 at x = 9 cm).
//! Lengths and weights that agree to 1e-9 count as equal, and the store then gives all 8 lanes
//! the stencil's values (a change of the bond data below 1e-9, far below the discretisation
//! error), so that both paths read the same numbers.
//!
//! Only a bond law whose weights change only to zero (`BondLaw::WEIGHTS_CHANGE_ONLY_TO_ZERO`)
//! has stencil slices: a bond's weight is then its slot's while intact and zero once broken,
//! which the intact bit says. Its breaking length is its slot's while it may break (a PD node's
//! bond that is not of a no-fail node) and infinite otherwise, which the breakable bit says:
//! the lanes of a slot agree in whether their bonds may break, but an FPM lane's bonds may not
//! until `BondStore::activate` switches it, and a broken bond never again.

use crate::bonds::{BondStore, SliceEntries, LANES, PADDING_INV_LENGTH};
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
    /// ((1 + s0)|xi|)^2 of a bond that may break, infinite where none of the slot's may.
    pub break_length2: Vec<f64>,
}

/// The squared breaking length of a bond of this length (the one formula of the store).
#[inline]
pub fn break_length2(critical_stretch: f64, inv_length: f64) -> f64 {
    ((1.0 + critical_stretch) / inv_length).powi(2)
}

/// The stored stencils by their offsets, while the store is built: a slice whose values agree
/// with a stored table (to SAME) takes that table, so a whole grid needs a few dozen tables
/// (cache-resident).
#[derive(Default)]
pub(crate) struct TableIndex(HashMap<Vec<isize>, Vec<u32>>);

impl Stencils {
    /// No stencil yet: each of `slices` slices is general.
    pub fn new(slices: usize, dims: usize) -> Stencils {
        Stencils {
            of_slice: vec![GENERAL; slices],
            start: vec![0],
            dims,
            ..Default::default()
        }
    }

    /// The stored stencil whose table agrees with `table`, or `table` stored as a new one.
    /// Slices adopt their tables in slice order, so the stored tables never depend on threads.
    pub(crate) fn adopt(&mut self, index: &mut TableIndex, table: SlotTable) -> u32 {
        let known = match index.0.get_mut(&table.offset) {
            Some(known) => known,
            None => index.0.entry(table.offset.clone()).or_default(),
        };
        if let Some(&t) = known.iter().find(|&&t| self.agrees(t, &table)) {
            return t;
        }
        let t = (self.start.len() - 1) as u32;
        self.offset.extend_from_slice(&table.offset);
        self.bond_vector.extend_from_slice(&table.bond_vector);
        self.inv_length.extend_from_slice(&table.inv_length);
        self.weight.extend_from_slice(&table.weight);
        self.break_length2.extend_from_slice(&table.break_length2);
        self.start.push(self.offset.len());
        known.push(t);
        t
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

    /// Give every lane of a slice's `entries` the values of table t (see the module doc).
    pub(crate) fn canonicalise(&mut self, t: u32, entries: &mut SliceEntries, dummy: u32) {
        for (k, slot) in self.slots(t).enumerate() {
            let row = k * LANES..(k + 1) * LANES;
            if self.weight[slot] == 0.0 {
                // The table's first slice had this slot cut in every lane: take a weight now.
                self.weight[slot] = entries.weight[row.clone()]
                    .iter()
                    .copied()
                    .find(|&w| w != 0.0)
                    .unwrap_or(0.0);
            }
            for e in row {
                if entries.partner[e] == dummy {
                    continue; // padding: this lane has no such bond
                }
                entries.inv_length[e] = self.inv_length[slot];
                if entries.weight[e] != 0.0 {
                    entries.weight[e] = self.weight[slot];
                }
                if entries.break_length2[e].is_finite() {
                    entries.break_length2[e] = self.break_length2[slot];
                }
            }
        }
    }

    /// Slices that use a stencil.
    pub fn stencil_slices(&self) -> usize {
        self.of_slice.iter().filter(|&&t| t != GENERAL).count()
    }
}

/// The numbers a stencil slice's lanes share, slot by slot.
pub(crate) struct SlotTable {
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

/// Put the bonds of slice s's lanes (`entries`) in the slots of their offsets when the lanes'
/// families are parts of one family shape of `width` offsets (the slices at a grid's left and
/// right edges, where the outer lanes miss bonds): bond slot k of every lane then points
/// offset k away or holds padding. Returns false (and leaves the entries alone) otherwise.
pub(crate) fn align_lanes(store: &BondStore, s: usize, entries: &mut SliceEntries) -> bool {
    let n = store.nodes;
    if !store.slice_contiguous[s] {
        return false;
    }
    let first = store.lane_node[s * LANES] as usize;
    if first + LANES > n {
        return false; // padding lanes
    }
    let width = store.slice_width[s] as usize;
    let partner = &entries.partner;
    let present = |o: usize| partner[o] as usize != n;
    let offset = |o: usize| partner[o] as isize - (first + o % LANES) as isize;
    // Already aligned (every slice of a grid's interior): nothing to move.
    let aligned = (0..width).all(|k| {
        let row = k * LANES;
        let mut lanes = (row..row + LANES).filter(|&o| present(o));
        lanes
            .next()
            .is_none_or(|o0| lanes.all(|o| offset(o) == offset(o0)))
    });
    if aligned {
        return true;
    }
    let mut union: Vec<isize> = (0..width * LANES)
        .filter(|&o| present(o))
        .map(offset)
        .collect();
    union.sort_unstable();
    union.dedup();
    if union.len() != width {
        return false;
    }
    // New slot of every entry (padding entries keep their padding values).
    let mut moved = vec![usize::MAX; width * LANES];
    for o in (0..width * LANES).filter(|&o| present(o)) {
        let k = union
            .binary_search(&offset(o))
            .expect("offset is in the union");
        moved[k * LANES + o % LANES] = o;
    }
    fn permute<T: Copy>(v: &mut [T], moved: &[usize], pad: T) {
        let old: Vec<T> = v.to_vec();
        for (slot, &o) in moved.iter().enumerate() {
            v[slot] = if o == usize::MAX { pad } else { old[o] };
        }
    }
    permute(&mut entries.partner, &moved, n as u32);
    permute(&mut entries.inv_length, &moved, PADDING_INV_LENGTH);
    permute(&mut entries.weight, &moved, 0.0);
    permute(&mut entries.break_length2, &moved, f64::INFINITY);
    true
}

/// The shared slot table of slice s (the first present lane's values), or None when its lanes
/// differ in any slot. Padding entries (lanes without that bond) take no part.
pub(crate) fn slot_table(
    store: &BondStore,
    coords: &[Vec<f64>],
    s: usize,
    entries: &SliceEntries,
) -> Option<SlotTable> {
    let n = store.nodes;
    let first = store.lane_node[s * LANES] as usize;
    let width = store.slice_width[s] as usize;
    let mut table = SlotTable {
        offset: Vec::with_capacity(width),
        bond_vector: Vec::with_capacity(width * coords.len()),
        inv_length: Vec::with_capacity(width),
        weight: Vec::with_capacity(width),
        break_length2: Vec::with_capacity(width),
    };
    for k in 0..width {
        let row = k * LANES;
        let present = |l: &usize| entries.partner[row + l] as usize != n;
        let l0 = (0..LANES).find(present)?;
        let j0 = entries.partner[row + l0] as usize;
        let off = j0 as isize - (first + l0) as isize;
        let il = entries.inv_length[row + l0];
        let mut xi = [0.0f64; 3];
        for (d, c) in coords.iter().enumerate() {
            xi[d] = c[j0] - c[first + l0];
        }
        // The weight of an intact bond: any lane's that is not notch-cut (all equal).
        let mut w = 0.0;
        let mut brk: Option<f64> = None;
        for l in (0..LANES).filter(present) {
            let e = row + l;
            let j = entries.partner[e] as usize;
            if j as isize - (first + l) as isize != off || !close(entries.inv_length[e], il) {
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
            let we = entries.weight[e];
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
                break_length2(store.laws.between(i, j).threshold_stretch(), il)
            } else {
                f64::INFINITY
            };
            // (Lanes of different materials may differ in their thresholds.)
            if brk.is_some_and(|v: f64| v != b) {
                return None;
            }
            if brk.is_none() {
                brk = Some(b);
            }
            // An intact PD bond must already carry a breaking length of that kind.
            let active = store.lane_active[s] & (1 << l) != 0;
            if we != 0.0 && active && entries.break_length2[e].is_finite() != b.is_finite() {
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
