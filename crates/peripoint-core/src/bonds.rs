//! Bond storage for the PD kernel.
//!
//! Layout: sliced ELLPACK (SELL-C, C = `LANES`). PD nodes are grouped in slices of C
//! consecutive PD nodes (`lane_node` maps lanes to nodes, so FPM nodes of a coupled body take no
//! lane); inside a slice, bond slot k of lane l sits at `slice_start + k*C + l`. The kernel then
//! processes C bonds of C different nodes at once with contiguous loads of every per-bond array
//! (a vector lane per node), and each node still sums its own bonds in a fixed order, so the
//! force is bit-identical whatever the thread count. Slices are padded to their widest node with
//! zero-weight bonds to a far-away dummy node.
//!
//! Per directed bond we keep the partner index, 1/|xi|, the weight w = c * beta * V_j (zero once
//! broken) and the squared breaking length ((1 + s0)|xi|)^2 (infinite when the bond may not
//! break), so the kernel tests breaking on |xi+eta|^2 without a square root (as PDMATLAB2D's
//! BondBreaking does).

use crate::error::{PeriError, Result};
use crate::geometry::{CrackSurface, NodeCloud};
use crate::material::PdMaterial;
use crate::neighbours::Families;
use crate::stencil::{break_length2, Stencils};

/// Vector width of the kernel (8 doubles = one AVX-512 register, two AVX2 registers).
pub const LANES: usize = 8;

/// Linear partial-volume factor (the rule of Ha & Bobaru 2010): beta = 1 up to delta - dx/2,
/// then falling linearly to 0 at delta + dx/2.
#[inline]
pub fn partial_volume(length: f64, horizon: f64, spacing: f64) -> f64 {
    let half = 0.5 * spacing;
    if length <= horizon - half {
        1.0
    } else if length <= horizon + half {
        (horizon + half - length) / spacing
    } else {
        0.0
    }
}

/// What the bond store needs to know besides the geometry.
pub struct BondSpec<'a, const D: usize> {
    /// The bond law: its micromodulus sets the weights, its threshold the first threshold
    /// lengths.
    pub law: PdMaterial,
    pub horizon: f64,
    /// Grid spacing used by the partial-volume rule [m].
    pub spacing: f64,
    /// Bonds crossing any of these start broken.
    pub cuts: &'a [Box<dyn CrackSurface<D>>],
    /// Nodes whose bonds never break.
    pub no_fail: &'a [bool],
    /// false: no bond ever breaks (elastic runs, energy tests).
    pub breaking: bool,
    /// Nodes that carry PD bonds; None: every node. The others (FPM nodes of a coupled body)
    /// get no family of their own but stay partners of the PD nodes around them.
    pub pd_nodes: Option<&'a [bool]>,
    /// Adaptive switching: every node gets its family (pd_nodes is then ignored), but
    /// only these start as PD; the others are FPM nodes whose lanes stay silent until
    /// `activate` turns them into PD nodes. None: every node with a family is PD.
    pub active: Option<&'a [bool]>,
}

/// A flag any thread may raise while the others read nothing of it (`Clone` copies its value).
#[derive(Debug, Default)]
pub struct Flag(std::sync::atomic::AtomicBool);

impl Clone for Flag {
    fn clone(&self) -> Self {
        Flag(std::sync::atomic::AtomicBool::new(self.get()))
    }
}

impl Flag {
    pub fn raise(&self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    pub fn get(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
    /// The value, and the flag lowered.
    pub fn take(&mut self) -> bool {
        std::mem::take(self.0.get_mut())
    }
}

#[derive(Debug, Clone)]
pub struct BondStore {
    /// Real nodes (the padded arrays hold `padded_nodes()` entries).
    pub nodes: usize,
    pub slice_start: Vec<usize>,
    pub slice_width: Vec<u32>,
    pub partner: Vec<u32>,
    pub inv_length: Vec<f64>,
    pub weight: Vec<f64>,
    pub break_length2: Vec<f64>,
    /// Bonds of each node in its family at t = 0 (notch-cut ones included).
    pub family_size: Vec<u32>,
    /// Broken bonds of each node (notch-cut ones included).
    pub broken: Vec<u32>,
    /// Sum over each node's family of w/|xi| (stable time step, Silling & Askari 2005).
    pub stiffness_sum: Vec<f64>,
    /// Directed bonds (each pair counted from both ends), notch-cut ones included.
    pub directed_bonds: usize,
    /// Whether each (padded) node is an FPM node: a bond to one that breaks means the crack
    /// reached the FPM zone.
    pub fpm_node: Vec<bool>,
    /// Bonds of each node to FPM nodes broken during the run (not the notch-cut ones).
    pub broken_to_fpm: Vec<u32>,
    /// Per slice, set by the kernel when a bond of one of its lanes broke towards an FPM node
    /// (`broken_to_fpm` of that lane grew): switching then looks at those slices only.
    pub slice_broke_to_fpm: Vec<u8>,
    /// Raised with any of those flags: the usual step then reads none of them (they are
    /// written by the thread that ran the slice, and reading them all cost a microsecond).
    pub any_broke_to_fpm: Flag,
    /// Strain-energy density [J/m^3] each node lost with the bonds that broke.
    pub dissipated: Vec<f64>,
    /// The node of each lane (slice s, lane l at s * LANES + l); dummies n.. pad the last slice.
    pub lane_node: Vec<u32>,
    /// The lane of each node (u32::MAX for nodes without a PD family).
    pub lane_of: Vec<u32>,
    /// Whether a slice's lanes are consecutive nodes (the common case).
    pub slice_contiguous: Vec<bool>,
    /// Per slice, bit l set when lane l is a PD node: the kernel writes forces, energies and
    /// broken counts of those lanes only (the FPM rows own the others).
    pub lane_active: Vec<u8>,
    /// What activating a node needs: the bond law (its first threshold), whether bonds may
    /// break, and the nodes whose bonds never break.
    pub law: PdMaterial,
    pub breaking: bool,
    pub no_fail: Vec<bool>,
    /// The compact form of the slices of regular grid rows (`stencil`).
    pub stencils: Stencils,
    /// Per slot row (entry / LANES), bit l set where lane l's entry is a bond of its family
    /// (not padding): with the intact bytes and a stencil's slot table, a node's family is
    /// read from a few cache lines (`family`).
    pub in_family: Vec<u8>,
}

impl BondStore {
    pub fn slices(&self) -> usize {
        self.slice_width.len()
    }
    /// Node count of the padded state arrays: the nodes and LANES dummy nodes.
    pub fn padded_nodes(&self) -> usize {
        self.nodes + LANES
    }
    /// Bytes of bond storage per real directed bond, padding included.
    pub fn bytes_per_bond(&self) -> f64 {
        let per_entry = 4 + 8 + 8 + 8;
        (self.partner.len() * per_entry) as f64 / self.directed_bonds.max(1) as f64
    }
    /// Bytes of bond data the force kernel reads per real directed bond and step: a stencil
    /// slice reads one intact byte per slot row of 8 bonds (its slot table is shared and stays
    /// in cache: counted once), a general slice its entries' partner, 1/|xi|, weight and
    /// breaking length. Node positions and displacements are not bond data.
    pub fn kernel_bytes_per_bond(&self) -> f64 {
        let per_entry = 4 + 8 + 8 + 8;
        let slices: usize = (0..self.slices())
            .map(|s| {
                let width = self.slice_width[s] as usize;
                if self.stencils.of_slice[s] == crate::stencil::GENERAL {
                    width * LANES * per_entry
                } else {
                    width
                }
            })
            .sum();
        let tables = self.stencils.offset.len() * 8 * (4 + self.stencils.dims);
        (slices + tables) as f64 / self.directed_bonds.max(1) as f64
    }
    /// Damage phi_i = broken / initial bonds (Ha & Bobaru 2010).
    pub fn damage(&self) -> Vec<f64> {
        (0..self.nodes)
            .map(|i| {
                let n = self.family_size[i];
                if n == 0 {
                    0.0
                } else {
                    self.broken[i] as f64 / n as f64
                }
            })
            .collect()
    }
    /// The intact bonds of node i as (partner, 1/|xi|, weight c beta V_j).
    pub fn intact_bonds(&self, i: usize) -> impl Iterator<Item = (usize, f64, f64)> + '_ {
        self.family(i)
            .filter(|&(e, ..)| self.is_intact(e))
            .map(|(e, j, il)| (j, il, self.weight[e]))
    }

    pub fn broken_bonds(&self) -> u64 {
        self.broken[..self.nodes].iter().map(|&b| b as u64).sum()
    }

    /// Build the store and the padded positions the kernel reads (dummy node(s) far away).
    pub fn build<const D: usize>(
        cloud: &NodeCloud<D>,
        families: &Families,
        spec: &BondSpec<'_, D>,
    ) -> Result<(BondStore, [Vec<f64>; D])> {
        let n = cloud.len();
        if families.len() != n {
            return Err(PeriError::input(
                "discretization",
                "neighbour lists do not match the node count",
            ));
        }
        if spec.no_fail.len() != n {
            return Err(PeriError::input(
                "no_fail",
                "mask length differs from the node count",
            ));
        }
        // Slices hold the PD nodes only, 8 consecutive ones (by index) per slice: FPM nodes of
        // a coupled body cost nothing in the bond loop. `padded` adds LANES dummy nodes: the
        // partners of padding slots and the owners of padding lanes.
        let has_family = |i: usize| spec.active.is_some() || spec.pd_nodes.is_none_or(|m| m[i]);
        let is_pd = |i: usize| match spec.active {
            Some(a) => a[i],
            None => has_family(i),
        };
        if spec.active.is_some_and(|a| a.len() != n) {
            return Err(PeriError::input(
                "pd_zone",
                "mask length differs from the node count",
            ));
        }
        let pd: Vec<u32> = (0..n as u32).filter(|&i| has_family(i as usize)).collect();
        let slices = pd.len().div_ceil(LANES);
        let padded = n + LANES;
        let dummy = n;
        let mut lane_node: Vec<u32> = pd.clone();
        let mut lane_of = vec![u32::MAX; padded];
        for (k, &i) in pd.iter().enumerate() {
            lane_of[i as usize] = k as u32;
        }
        for l in 0..slices * LANES - pd.len() {
            lane_node.push((n + l) as u32);
        }
        // Far-away dummy positions: padding bonds then have a finite, non-zero length.
        let mut coords: [Vec<f64>; D] = std::array::from_fn(|d| {
            let c = &cloud.coords[d];
            let (lo, hi) = c
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                    (a.min(v), b.max(v))
                });
            let far = lo - 10.0 * (hi - lo + spec.horizon);
            let mut v = c.clone();
            v.resize(padded, far);
            v
        });
        // Dummies after the first sit at increasing distance so no two coincide.
        for k in (n + 1)..padded {
            coords[0][k] -= (k - n) as f64 * spec.horizon;
        }
        let mut fpm_node = vec![false; padded];
        for (i, f) in fpm_node.iter_mut().enumerate().take(n) {
            *f = !is_pd(i);
        }
        let family = |i: usize| {
            if has_family(i) {
                families.of(i)
            } else {
                &[][..]
            }
        };
        let mut family_size = vec![0u32; padded];
        let mut broken = vec![0u32; padded];
        let mut stiffness_sum = vec![0.0; padded];
        let mut slice_start = Vec::with_capacity(slices + 1);
        let mut slice_width = Vec::with_capacity(slices);
        slice_start.push(0usize);
        for s in 0..slices {
            let w = lane_node[s * LANES..(s + 1) * LANES]
                .iter()
                .filter(|&&i| (i as usize) < n)
                .map(|&i| family(i as usize).len())
                .max()
                .unwrap_or(0);
            slice_width.push(w as u32);
            slice_start.push(slice_start[s] + w * LANES);
        }
        let total = *slice_start.last().unwrap();
        let mut partner = vec![dummy as u32; total];
        let mut inv_length = vec![1.0; total];
        let mut weight = vec![0.0; total];
        let mut break_length2 = vec![f64::INFINITY; total];
        // Lanes of dummy nodes pad towards node 0 (never a dummy itself: zero length).
        for s in 0..slices {
            for l in 0..LANES {
                if lane_node[s * LANES + l] as usize >= n {
                    for k in 0..slice_width[s] as usize {
                        partner[slice_start[s] + k * LANES + l] = 0;
                    }
                }
            }
        }
        let mut directed = 0usize;
        for &i in &pd {
            let i = i as usize;
            let lane = lane_of[i] as usize;
            let (s, l) = (lane / LANES, lane % LANES);
            let xi = cloud.point(i);
            for (k, &j) in family(i).iter().enumerate() {
                let ju = j as usize;
                let xj = cloud.point(ju);
                let len = (0..D).map(|d| (xj[d] - xi[d]).powi(2)).sum::<f64>().sqrt();
                if len == 0.0 {
                    return Err(PeriError::input(
                        "geometry",
                        format!("nodes {i} and {ju} coincide at {xi:?}; remove duplicate nodes"),
                    ));
                }
                let beta = partial_volume(len, spec.horizon, spec.spacing);
                let w = spec.law.micromodulus() * beta * cloud.volumes[ju];
                let e = slice_start[s] + k * LANES + l;
                partner[e] = j;
                inv_length[e] = 1.0 / len;
                stiffness_sum[i] += w / len;
                family_size[i] += 1;
                directed += 1;
                if spec.cuts.iter().any(|c| c.cuts(xi, xj)) {
                    broken[i] += 1; // weight stays 0, never breaks again
                    continue;
                }
                weight[e] = w;
                // An FPM node's bonds cannot break until it switches (`activate`).
                if is_pd(i) && spec.breaking && !spec.no_fail[i] && !spec.no_fail[ju] {
                    break_length2[e] =
                        self::break_length2(spec.law.threshold_stretch(), inv_length[e]);
                }
            }
        }
        let mut store = BondStore {
            nodes: n,
            slice_start,
            slice_width,
            partner,
            inv_length,
            weight,
            break_length2,
            family_size,
            broken,
            stiffness_sum,
            directed_bonds: directed,
            fpm_node,
            broken_to_fpm: vec![0; padded],
            slice_broke_to_fpm: vec![0; slices],
            any_broke_to_fpm: Flag::default(),
            dissipated: vec![0.0; padded],
            slice_contiguous: (0..slices)
                .map(|s| {
                    (0..LANES).all(|l| lane_node[s * LANES + l] == lane_node[s * LANES] + l as u32)
                })
                .collect(),
            lane_active: (0..slices)
                .map(|s| {
                    (0..LANES)
                        .filter(|&l| {
                            let i = lane_node[s * LANES + l] as usize;
                            i >= n || is_pd(i)
                        })
                        .fold(0u8, |m, l| m | (1 << l))
                })
                .collect(),
            lane_node,
            lane_of,
            law: spec.law,
            breaking: spec.breaking,
            no_fail: spec.no_fail.to_vec(),
            stencils: Stencils::default(),
            in_family: Vec::new(),
        };
        store.stencils =
            Stencils::find(&mut store, &coords, spec.law.weights_change_only_to_zero());
        // After `find`, which may move a stencil slice's entries to their slots.
        let dummy = n as u32;
        store.in_family = store
            .partner
            .chunks_exact(LANES)
            .map(|row| (0..LANES).fold(0u8, |m, l| m | (((row[l] != dummy) as u8) << l)))
            .collect();
        Ok((store, coords))
    }

    /// Rebuild the per-slice flags from `broken_to_fpm` (state restore).
    pub fn refresh_broke_to_fpm(&mut self) {
        for s in 0..self.slices() {
            let lanes = &self.lane_node[s * LANES..(s + 1) * LANES];
            self.slice_broke_to_fpm[s] =
                lanes.iter().any(|&i| self.broken_to_fpm[i as usize] > 0) as u8;
        }
        if self.slice_broke_to_fpm.contains(&1) {
            self.any_broke_to_fpm.raise();
        }
    }

    /// Rebuild the stencils' intact bytes after the weights were overwritten (state restore).
    pub fn refresh_intact(&mut self) {
        let mut st = std::mem::take(&mut self.stencils);
        st.refresh_intact(self);
        self.stencils = st;
    }

    /// The bond entries of node i's family (notch-cut and broken ones included). They fill the
    /// first slots of the lane, or (stencil slices at grid edges) sit among padding slots.
    pub fn entries(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        let lane = self.lane_of[i];
        let (s, l, len) = if lane == u32::MAX {
            (0, 0, 0)
        } else {
            let lane = lane as usize;
            (
                lane / LANES,
                lane % LANES,
                self.slice_width[lane / LANES] as usize,
            )
        };
        let dummy = self.nodes as u32;
        (0..len)
            .map(move |k| self.slice_start[s] + k * LANES + l)
            .filter(move |&e| self.partner[e] != dummy)
    }

    /// Node i's family as (entry, partner, 1/|xi|), notch-cut and broken bonds included, in
    /// the order of `entries`. Where i's slice is a stencil, from the slot table and the
    /// per-slot-row bytes: a node switching to PD reads a few cache lines instead of one line
    /// per bond and array (the SELL layout puts each of a node's entries on a line of its
    /// own, and an FPM node's lines are cold).
    pub fn family(&self, i: usize) -> Family<'_> {
        let lane = self.lane_of[i];
        let (s, l, width) = if lane == u32::MAX {
            (0, 0, 0)
        } else {
            let lane = lane as usize;
            let s = lane / LANES;
            (s, lane % LANES, self.slice_width[s] as usize)
        };
        let table = match self.stencils.of_slice.get(s) {
            Some(&t) if width > 0 && t != crate::stencil::GENERAL => {
                Some(self.stencils.start[t as usize])
            }
            _ => None,
        };
        Family {
            store: self,
            node: i,
            start: self.slice_start.get(s).map_or(0, |&e| e + l),
            lane: l,
            table,
            k: 0,
            width,
        }
    }

    /// Whether bond entry e carries force (not broken, cut or padding): its intact bit.
    #[inline]
    pub fn is_intact(&self, e: usize) -> bool {
        self.stencils.intact[e / LANES] & (1 << (e % LANES)) != 0
    }

    /// The entry of the bond from j to i, if i is in j's family. In a stencil slice, the slot
    /// of offset i - j (a slot table's offsets are distinct).
    pub fn reverse_entry(&self, j: usize, i: usize) -> Option<usize> {
        let f = self.family(j);
        match f.table {
            Some(t0) => {
                let offsets = &self.stencils.offset[t0..t0 + f.width];
                let k = offsets.iter().position(|&o| o == i as isize - j as isize)?;
                let e = f.start + k * LANES;
                (self.in_family[e / LANES] & (1 << f.lane) != 0).then_some(e)
            }
            None => f.into_iter().find(|&(_, p, _)| p == i).map(|(e, ..)| e),
        }
    }

    /// Ask the CPU for the cache lines of node i's bond entries (partner, length, weight,
    /// breaking length): in the SELL layout each of a node's entries sits in a line of its own,
    /// and switching reads a few nodes' entries while the bond loop has not touched them for a
    /// long time (FPM nodes). Requested together, the misses overlap instead of coming one by
    /// one.
    pub fn prefetch_entries(&self, i: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            let lane = self.lane_of[i];
            if lane == u32::MAX {
                return;
            }
            let (s, l) = (lane as usize / LANES, lane as usize % LANES);
            let start = self.slice_start[s] + l;
            // A stencil slice's family comes from its slot table (`family`): only the breaking
            // lengths that `activate` writes are per entry.
            let stencil = self.stencils.of_slice[s] != crate::stencil::GENERAL;
            for k in 0..self.slice_width[s] as usize {
                let e = start + k * LANES;
                // SAFETY: e is an entry of the store; prefetching never faults anyway.
                unsafe {
                    _mm_prefetch::<_MM_HINT_T0>(self.break_length2.as_ptr().add(e) as *const i8);
                    if !stencil {
                        _mm_prefetch::<_MM_HINT_T0>(self.partner.as_ptr().add(e) as *const i8);
                        _mm_prefetch::<_MM_HINT_T0>(self.inv_length.as_ptr().add(e) as *const i8);
                    }
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = i;
    }

    /// Whether slice s holds at least one PD lane (the kernel can skip the others).
    pub fn slice_active(&self, s: usize) -> bool {
        let real = (0..LANES).filter(|&l| (self.lane_node[s * LANES + l] as usize) < self.nodes);
        real.clone().any(|l| self.lane_active[s] & (1 << l) != 0)
    }

    /// Turn FPM node i into a PD node (adaptive switching): its lane starts writing,
    /// its bonds may break from now on, and a bond whose partner already broke the reverse
    /// bond starts broken, so the crack a PD neighbour saw stays a crack. Notch-cut bonds stay
    /// cut. Returns false if i has no family or is PD already.
    pub fn activate(&mut self, i: usize) -> bool {
        let lane = self.lane_of[i];
        if lane == u32::MAX || !self.fpm_node[i] {
            return false;
        }
        let (s, l) = (lane as usize / LANES, lane as usize % LANES);
        self.fpm_node[i] = false;
        self.lane_active[s] |= 1 << l;
        let family: Vec<(usize, usize, f64)> = self.family(i).collect();
        for (e, j, il) in family {
            if !self.is_intact(e) {
                continue; // cut by a notch
            }
            // Only a bond that broke is not intact here (the pair is not cut, so neither is
            // its reverse), and a node without a broken bond needs no search.
            let reverse_broken = !self.fpm_node[j]
                && self.broken[j] != 0
                && self.reverse_entry(j, i).is_some_and(|r| !self.is_intact(r));
            if reverse_broken {
                self.weight[e] = 0.0;
                self.stencils.intact[e / LANES] &= !(1 << (e % LANES));
                self.break_length2[e] = f64::INFINITY;
                self.broken[i] += 1;
            } else if self.breaking && !self.no_fail[i] && !self.no_fail[j] {
                self.break_length2[e] = break_length2(self.law.threshold_stretch(), il);
            }
        }
        true
    }
}

/// The iterator of `BondStore::family`.
pub struct Family<'a> {
    store: &'a BondStore,
    node: usize,
    /// Entry of slot 0 of the node's lane.
    start: usize,
    lane: usize,
    /// Where the slot table of the node's stencil starts (None: a general slice).
    table: Option<usize>,
    k: usize,
    width: usize,
}

impl Iterator for Family<'_> {
    type Item = (usize, usize, f64);
    #[inline]
    fn next(&mut self) -> Option<Self::Item> {
        let b = self.store;
        while self.k < self.width {
            let k = self.k;
            self.k += 1;
            let e = self.start + k * LANES;
            if b.in_family[e / LANES] & (1 << self.lane) == 0 {
                continue;
            }
            return Some(match self.table {
                Some(t0) => {
                    let st = &b.stencils;
                    let j = (self.node as isize + st.offset[t0 + k]) as usize;
                    (e, j, st.inv_length[t0 + k])
                }
                None => (e, b.partner[e] as usize, b.inv_length[e]),
            });
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_volume_is_linear_across_the_horizon_edge() {
        let (d, h) = (1.0e-3, 0.25e-3);
        assert_eq!(partial_volume(0.5e-3, d, h), 1.0);
        assert_eq!(partial_volume(d - h / 2.0, d, h), 1.0);
        assert!((partial_volume(d, d, h) - 0.5).abs() < 1e-12);
        assert!((partial_volume(d + h / 4.0, d, h) - 0.25).abs() < 1e-12);
        assert_eq!(partial_volume(d + h / 2.0 + 1e-9, d, h), 0.0);
    }
}
