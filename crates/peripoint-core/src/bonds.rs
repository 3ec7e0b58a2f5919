//! Bond storage for the PD kernel.
//!
//! Layout: sliced ELLPACK (SELL-C, C = `LANES`). PD nodes are grouped in slices of C
//! consecutive PD nodes (`lane_node` maps lanes to nodes, so FPM nodes of a coupled body take no
//! lane); inside a slice, bond slot k of lane l is the bond *entry* `slice_start + k*C + l`, and
//! the C entries of a slot form a slot row. The kernel then processes C bonds of C different
//! nodes at once with contiguous loads (a vector lane per node), and each node still sums its
//! own bonds in a fixed order, so the force is bit-identical whatever the thread count. Slices
//! are padded to their widest node with zero-weight bonds to a far-away dummy node.
//!
//! Per directed bond the kernel needs the partner index, 1/|xi|, the weight w = c beta V_j
//! (zero once broken) and the squared breaking length ((1 + s0)|xi|)^2 (infinite when the bond
//! may not break), so it tests breaking on |xi+eta|^2 without a square root (as PDMATLAB2D's
//! BondBreaking does). A general slice keeps these per entry, in arrays that hold the general
//! slices' entries only (`general_start`). A stencil slice (`crate::stencil`: the slices of a
//! regular grid) shares them between its lanes in a slot table, and per slot row keeps one bit
//! per lane in three bytes: the bond belongs to the lane's family (`in_family`), it is intact
//! (its weight is the slot's, else zero), it may break (its breaking length is the slot's, else
//! infinite). The intact and family bytes exist for every slice. `partner_of`, `weight_of` and
//! the like read an entry's numbers wherever they are kept.

use crate::error::{PeriError, Result};
use crate::geometry::{CrackSurface, NodeCloud};
use crate::material::{BondLaws, PdMaterial};
use crate::neighbours::Families;
use crate::stencil::{
    align_lanes, break_length2, slot_table, SlotTable, Stencils, TableIndex, GENERAL,
};
use crate::surface::bond_factor;
use rayon::prelude::*;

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
    /// The bond laws (one per material, `BondLaws`): the law between a bond's two nodes sets
    /// its weight and its first threshold length.
    pub laws: &'a BondLaws,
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
    /// Surface correction: per node and axis the factors of `crate::surface::node_factors`,
    /// which scale each bond's weight by `crate::surface::bond_factor`. None: no correction.
    pub surface: Option<&'a [[f64; D]]>,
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

/// What breaking bonds and switching nodes change in a store: with the per-node counts, the
/// bond state of a checkpoint.
#[derive(Debug, Clone, Default)]
pub(crate) struct BondState {
    /// Per entry of a general slice (`BondStore::general_start`): the weight c beta V_j, zero
    /// once broken (`BondLaw::cross` may also soften it), and ((1 + s0)|xi|)^2, infinite while
    /// the bond may not break.
    pub weight: Vec<f64>,
    pub break_length2: Vec<f64>,
    /// Per slot row (entry / LANES) of every slice: bit l set while lane l's bond carries force
    /// (its weight is not zero). The kernels and `activate` clear it when they zero a weight.
    pub intact: Vec<u8>,
    /// Per slot row of a stencil slice: bit l set while lane l's bond may break, at its slot's
    /// breaking length. Zero in general slices, whose breaking lengths say it.
    pub breakable: Vec<u8>,
}

/// Where the numbers of a bond entry are kept.
#[derive(Clone, Copy)]
enum Kept {
    /// Index into the per-entry arrays of the general slices.
    General(usize),
    /// The entry's slot in the stencil tables, and the node of its lane.
    Slot { slot: usize, node: usize },
}

/// Bit `e % LANES` of byte `e / LANES`: a per-slot-row bit of entry e.
#[inline]
fn bit(bytes: &[u8], e: usize) -> bool {
    bytes[e / LANES] & (1 << (e % LANES)) != 0
}

/// 1/|xi| of a padding entry: any finite length keeps the padding lanes' arithmetic finite.
pub(crate) const PADDING_INV_LENGTH: f64 = 1.0;

#[derive(Debug, Clone)]
pub struct BondStore {
    /// Real nodes (the padded arrays hold `padded_nodes()` entries).
    pub nodes: usize,
    /// Slice s owns the entries slice_start[s]..slice_start[s+1].
    pub slice_start: Vec<usize>,
    pub slice_width: Vec<u32>,
    /// Where slice s's entries begin in the per-entry arrays (`partner`, `inv_length` and the
    /// state's weights and breaking lengths): a general slice owns width * LANES of them, a
    /// stencil slice none.
    pub(crate) general_start: Vec<usize>,
    /// Per entry of a general slice: the partner node and 1/|xi|.
    pub(crate) partner: Vec<u32>,
    pub(crate) inv_length: Vec<f64>,
    pub(crate) state: BondState,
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
    /// The law the kernels evaluate every bond with (`BondLaws::kernel_law`).
    pub law: PdMaterial,
    /// What activating a node needs: the bond laws (a bond's first threshold), whether bonds
    /// may break, and the nodes whose bonds never break.
    pub laws: BondLaws,
    pub breaking: bool,
    pub no_fail: Vec<bool>,
    /// The compact form of the slices of regular grid rows (`stencil`).
    pub stencils: Stencils,
    /// Per slot row of every slice, bit l set where lane l's entry is a bond of its family (in
    /// a general slice: its partner is not the dummy node). With the intact bytes and a
    /// stencil's slot table, a node's family is read from a few cache lines (`family`).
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
    /// Bond entries of all slices, padding included: the length of `entry_values`' arrays.
    pub fn entry_count(&self) -> usize {
        *self.slice_start.last().unwrap_or(&0)
    }
    /// Bytes of bond storage per real directed bond, padding included: the general slices'
    /// per-entry arrays (partner, 1/|xi|, weight, breaking length: 28 B an entry), the three
    /// per-slot-row bytes of every slice (in family, intact, breakable: 3 B per 8 entries) and
    /// the stencils' slot tables. The per-slice and per-node arrays grow with the nodes, not
    /// the bonds, and are not counted.
    pub fn bytes_per_bond(&self) -> f64 {
        let per_entry = 4 + 8 + 8 + 8;
        let rows = self.in_family.len() + self.state.intact.len() + self.state.breakable.len();
        let bytes = self.partner.len() * per_entry + rows + self.table_bytes();
        bytes as f64 / self.directed_bonds.max(1) as f64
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
                if self.stencils.of_slice[s] == GENERAL {
                    width * LANES * per_entry
                } else {
                    width
                }
            })
            .sum();
        (slices + self.table_bytes()) as f64 / self.directed_bonds.max(1) as f64
    }
    /// The stencils' slot tables: an offset, 1/|xi|, weight, breaking length and bond vector.
    fn table_bytes(&self) -> usize {
        self.stencils.offset.len() * 8 * (4 + self.stencils.dims)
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
            .map(|(e, j, il)| (j, il, self.weight_of(e)))
    }

    pub fn broken_bonds(&self) -> u64 {
        self.broken[..self.nodes].iter().map(|&b| b as u64).sum()
    }

    /// Broken entries of the nodes in `nodes` (a part's share of `broken_bonds`).
    pub fn broken_entries_of(&self, nodes: std::ops::Range<usize>) -> u64 {
        let end = nodes.end.min(self.nodes);
        self.broken[nodes.start.min(end)..end]
            .iter()
            .map(|&b| b as u64)
            .sum()
    }

    /// Build the store and the padded positions the kernel reads (dummy node(s) far away).
    /// The bond entries (`entry_values`' order) of the slices that hold the nodes in `nodes`,
    /// where slice s holds nodes s * LANES.. (an all-PD body: `Simulation::parts`): a part's
    /// share of the bond arrays in a checkpoint.
    pub fn entries_of(&self, nodes: std::ops::Range<usize>) -> std::ops::Range<usize> {
        let end = nodes
            .end
            .max(nodes.start)
            .div_ceil(LANES)
            .min(self.slices());
        self.slice_start[(nodes.start / LANES).min(end)]..self.slice_start[end]
    }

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
        let mut lane_node: Vec<u32> = pd.clone();
        let mut lane_of = vec![u32::MAX; padded];
        for (k, &i) in pd.iter().enumerate() {
            lane_of[i as usize] = k as u32;
        }
        for l in 0..slices * LANES - pd.len() {
            lane_node.push((n + l) as u32);
        }
        let coords = padded_coords(cloud, spec.horizon, padded);
        let mut fpm_node = vec![false; padded];
        for (i, f) in fpm_node.iter_mut().enumerate().take(n) {
            *f = !is_pd(i);
        }
        let mut slice_start = Vec::with_capacity(slices + 1);
        let mut slice_width = Vec::with_capacity(slices);
        slice_start.push(0usize);
        for s in 0..slices {
            let w = lane_node[s * LANES..(s + 1) * LANES]
                .iter()
                .filter(|&&i| (i as usize) < n)
                .map(|&i| families.of(i as usize).len())
                .max()
                .unwrap_or(0);
            slice_width.push(w as u32);
            slice_start.push(slice_start[s] + w * LANES);
        }
        let rows = *slice_start.last().unwrap() / LANES;
        let mut store = BondStore {
            nodes: n,
            slice_start,
            slice_width,
            general_start: vec![0],
            partner: Vec::new(),
            inv_length: Vec::new(),
            state: BondState {
                intact: vec![0; rows],
                breakable: vec![0; rows],
                ..Default::default()
            },
            family_size: vec![0; padded],
            broken: vec![0; padded],
            stiffness_sum: vec![0.0; padded],
            directed_bonds: 0,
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
            law: spec.laws.kernel_law(),
            laws: spec.laws.clone(),
            breaking: spec.breaking,
            no_fail: spec.no_fail.to_vec(),
            stencils: Stencils::new(slices, D),
            in_family: vec![0; rows],
        };
        store.fill_slices(cloud, families, spec, &coords)?;
        Ok((store, coords))
    }

    /// Compute the bonds of every slice and keep them in their compact form (module doc). The
    /// slices are computed in parallel, a chunk at a time, and kept in slice order (a stencil
    /// slice takes the first stored table that agrees with its own): only one chunk's bonds
    /// ever exist in the full SELL layout, which a grid's stencil slices do not keep.
    fn fill_slices<const D: usize>(
        &mut self,
        cloud: &NodeCloud<D>,
        families: &Families,
        spec: &BondSpec<'_, D>,
        coords: &[Vec<f64>; D],
    ) -> Result<()> {
        // 64 slices of the main job (68 slots) hold 1 MB of entries in the full layout.
        const CHUNK: usize = 64;
        // Room for every slice to be general, the rest given back at the end: the arrays never
        // move while they grow (a move holds two copies for a moment), and the room that
        // stencil slices leave is never touched (no memory behind it).
        let total = self.entry_count();
        self.partner.reserve_exact(total);
        self.inv_length.reserve_exact(total);
        self.state.weight.reserve_exact(total);
        self.state.break_length2.reserve_exact(total);
        let mut tables = TableIndex::default();
        for first in (0..self.slices()).step_by(CHUNK) {
            let chunk = first..(first + CHUNK).min(self.slices());
            let store: &BondStore = self;
            let computed: Vec<Result<SliceBonds>> = chunk
                .clone()
                .into_par_iter()
                .map(|s| SliceBonds::compute(store, s, cloud, families, spec, coords))
                .collect();
            for (s, bonds) in chunk.zip(computed) {
                self.keep(s, bonds?, &mut tables);
            }
        }
        self.partner.shrink_to_fit();
        self.inv_length.shrink_to_fit();
        self.state.weight.shrink_to_fit();
        self.state.break_length2.shrink_to_fit();
        Ok(())
    }

    /// Store the bonds of slice s: its lanes' sums, its stencil (the slot table made equal to
    /// a stored one within 1e-9, `Stencils::adopt`) or its per-entry arrays, and its bytes.
    fn keep(&mut self, s: usize, bonds: SliceBonds, tables: &mut TableIndex) {
        let SliceBonds {
            mut entries,
            stiffness_sum,
            family_size,
            cut,
            table,
        } = bonds;
        for l in 0..LANES {
            let i = self.lane_node[s * LANES + l] as usize;
            if i < self.nodes {
                self.stiffness_sum[i] = stiffness_sum[l];
                self.family_size[i] = family_size[l];
                self.broken[i] = cut[l];
                self.directed_bonds += family_size[l] as usize;
            }
        }
        if let Some(table) = table {
            let t = self.stencils.adopt(tables, table);
            self.stencils.of_slice[s] = t;
            self.stencils
                .canonicalise(t, &mut entries, self.nodes as u32);
        }
        let stencil = self.stencils.of_slice[s] != GENERAL;
        let dummy = self.nodes as u32;
        let lanes = |row: usize, f: &dyn Fn(usize) -> bool| {
            (0..LANES).fold(0u8, |m, l| m | ((f(row * LANES + l) as u8) << l))
        };
        let row0 = self.slice_start[s] / LANES;
        for row in 0..self.slice_width[s] as usize {
            self.in_family[row0 + row] = lanes(row, &|o| entries.partner[o] != dummy);
            self.state.intact[row0 + row] = lanes(row, &|o| entries.weight[o] != 0.0);
            if stencil {
                self.state.breakable[row0 + row] =
                    lanes(row, &|o| entries.break_length2[o].is_finite());
            }
        }
        if !stencil {
            self.partner.extend_from_slice(&entries.partner);
            self.inv_length.extend_from_slice(&entries.inv_length);
            self.state.weight.extend_from_slice(&entries.weight);
            self.state
                .break_length2
                .extend_from_slice(&entries.break_length2);
        }
        self.general_start.push(self.partner.len());
    }

    /// Every slice through the general (gathering) kernel, each entry keeping the numbers its
    /// stencil gave it: for comparing the two kernels and timing them.
    pub fn make_general(&mut self) {
        let total = self.entry_count();
        let mut general = SliceEntries {
            partner: Vec::with_capacity(total),
            inv_length: Vec::with_capacity(total),
            weight: Vec::with_capacity(total),
            break_length2: Vec::with_capacity(total),
        };
        for s in 0..self.slices() {
            for e in self.slice_start[s]..self.slice_start[s + 1] {
                let kept = self.kept_in(s, e);
                let (w, b) = self.values_at(&self.state, kept, e);
                general.partner.push(self.partner_at(kept, e) as u32);
                general.inv_length.push(self.inv_length_at(kept, e));
                general.weight.push(w);
                general.break_length2.push(b);
            }
        }
        self.partner = general.partner;
        self.inv_length = general.inv_length;
        self.state.weight = general.weight;
        self.state.break_length2 = general.break_length2;
        self.state.breakable.fill(0);
        self.general_start.clone_from(&self.slice_start);
        self.stencils = Stencils::new(self.slices(), self.stencils.dims);
    }

    /// Where entry e's numbers are kept.
    fn kept(&self, e: usize) -> Kept {
        self.kept_in(self.slice_of(e), e)
    }

    /// The slice of entry e: the one whose entries begin at or before e and end after it.
    fn slice_of(&self, e: usize) -> usize {
        self.slice_start.partition_point(|&start| start <= e) - 1
    }

    /// Where entry e of slice s has its numbers.
    #[inline]
    fn kept_in(&self, s: usize, e: usize) -> Kept {
        let o = e - self.slice_start[s];
        match self.stencils.of_slice[s] {
            GENERAL => Kept::General(self.general_start[s] + o),
            t => Kept::Slot {
                slot: self.stencils.start[t as usize] + o / LANES,
                node: self.lane_node[s * LANES + o % LANES] as usize,
            },
        }
    }

    fn partner_at(&self, kept: Kept, e: usize) -> usize {
        match kept {
            Kept::General(g) => self.partner[g] as usize,
            Kept::Slot { slot, node } if bit(&self.in_family, e) => {
                (node as isize + self.stencils.offset[slot]) as usize
            }
            Kept::Slot { .. } => self.nodes,
        }
    }

    fn inv_length_at(&self, kept: Kept, e: usize) -> f64 {
        match kept {
            Kept::General(g) => self.inv_length[g],
            Kept::Slot { slot, .. } if bit(&self.in_family, e) => self.stencils.inv_length[slot],
            Kept::Slot { .. } => PADDING_INV_LENGTH,
        }
    }

    /// Weight and squared breaking length of entry e in `state` (the store's own, or a copy).
    fn values_at(&self, state: &BondState, kept: Kept, e: usize) -> (f64, f64) {
        match kept {
            Kept::General(g) => (state.weight[g], state.break_length2[g]),
            Kept::Slot { slot, .. } => (
                if bit(&state.intact, e) {
                    self.stencils.weight[slot]
                } else {
                    0.0
                },
                if bit(&state.breakable, e) {
                    self.stencils.break_length2[slot]
                } else {
                    f64::INFINITY
                },
            ),
        }
    }

    /// The partner node of entry e (the dummy node `nodes` for padding).
    pub fn partner_of(&self, e: usize) -> usize {
        self.partner_at(self.kept(e), e)
    }
    /// 1/|xi| of entry e.
    pub fn inv_length_of(&self, e: usize) -> f64 {
        self.inv_length_at(self.kept(e), e)
    }
    /// The weight of entry e: c beta V_j, zero once broken or cut and for padding.
    pub fn weight_of(&self, e: usize) -> f64 {
        self.values_at(&self.state, self.kept(e), e).0
    }
    /// The squared breaking length of entry e, infinite where the bond may not break.
    pub fn break_length2_of(&self, e: usize) -> f64 {
        self.values_at(&self.state, self.kept(e), e).1
    }
    /// Weight and squared breaking length of the entries of slot row `row` in `state` (the
    /// store's own, or a copy of it).
    pub(crate) fn row_values(&self, state: &BondState, row: usize) -> [(f64, f64); LANES] {
        let e0 = row * LANES;
        let s = self.slice_of(e0);
        std::array::from_fn(|l| self.values_at(state, self.kept_in(s, e0 + l), e0 + l))
    }

    /// The partners of slice s's entries in entry order (the dummy node for padding).
    pub fn slice_partners(&self, s: usize) -> impl Iterator<Item = usize> + '_ {
        (self.slice_start[s]..self.slice_start[s + 1])
            .map(move |e| self.partner_at(self.kept_in(s, e), e))
    }

    /// Every entry's weight and squared breaking length in entry order, padding included: the
    /// bond arrays of a checkpoint (`EngineState`).
    pub fn entry_values(&self) -> (Vec<f64>, Vec<f64>) {
        let total = self.entry_count();
        let (mut weight, mut break_length2) =
            (Vec::with_capacity(total), Vec::with_capacity(total));
        for s in 0..self.slices() {
            for e in self.slice_start[s]..self.slice_start[s + 1] {
                let (w, b) = self.values_at(&self.state, self.kept_in(s, e), e);
                weight.push(w);
                break_length2.push(b);
            }
        }
        (weight, break_length2)
    }

    /// The first entry whose values in `entry_values`-like arrays this store cannot hold: in
    /// a stencil slice, a bond's weight is its slot's or zero and its breaking length its
    /// slot's or infinite, and padding carries neither. None when all fit.
    pub fn misfit_entry(&self, weight: &[f64], break_length2: &[f64]) -> Option<usize> {
        (0..self.slices()).find_map(|s| {
            (self.slice_start[s]..self.slice_start[s + 1]).find(|&e| {
                let Kept::Slot { slot, .. } = self.kept_in(s, e) else {
                    return false;
                };
                let (w, b) = (weight[e], break_length2[e]);
                let st = &self.stencils;
                let weight_fits = w == 0.0 || w.to_bits() == st.weight[slot].to_bits();
                let break_fits =
                    b == f64::INFINITY || b.to_bits() == st.break_length2[slot].to_bits();
                let bond = bit(&self.in_family, e) || (w == 0.0 && b == f64::INFINITY);
                !(weight_fits && break_fits && bond)
            })
        })
    }

    /// Take every entry's weight and squared breaking length from arrays that
    /// `entry_values` of a store built from the same case wrote (a restart); they must fit
    /// (`misfit_entry`). The intact bits follow the weights.
    pub fn set_entry_values(&mut self, weight: &[f64], break_length2: &[f64]) {
        debug_assert!(self.misfit_entry(weight, break_length2).is_none());
        let rows = self.state.intact.len();
        let mut state = BondState {
            weight: Vec::with_capacity(self.state.weight.len()),
            break_length2: Vec::with_capacity(self.state.break_length2.len()),
            intact: vec![0; rows],
            breakable: vec![0; rows],
        };
        for s in 0..self.slices() {
            for e in self.slice_start[s]..self.slice_start[s + 1] {
                let (w, b) = (weight[e], break_length2[e]);
                state.intact[e / LANES] |= ((w != 0.0) as u8) << (e % LANES);
                match self.kept_in(s, e) {
                    Kept::General(_) => {
                        state.weight.push(w);
                        state.break_length2.push(b);
                    }
                    Kept::Slot { .. } => {
                        state.breakable[e / LANES] |= (b.is_finite() as u8) << (e % LANES);
                    }
                }
            }
        }
        self.state = state;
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

    /// The bond entries of node i's family (notch-cut and broken ones included). They fill the
    /// first slots of the lane, or (stencil slices at grid edges) sit among padding slots.
    pub fn entries(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        let f = self.family(i);
        let (start, lane, width) = (f.start, f.lane, f.width);
        (0..width)
            .map(move |k| start + k * LANES)
            .filter(move |&e| self.in_family[e / LANES] & (1 << lane) != 0)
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
            Some(&t) if width > 0 && t != GENERAL => Some(self.stencils.start[t as usize]),
            _ => None,
        };
        Family {
            store: self,
            node: i,
            start: self.slice_start.get(s).map_or(0, |&e| e + l),
            general: self.general_start.get(s).map_or(0, |&g| g + l),
            lane: l,
            table,
            k: 0,
            width,
        }
    }

    /// Whether bond entry e carries force (not broken, cut or padding): its intact bit.
    #[inline]
    pub fn is_intact(&self, e: usize) -> bool {
        bit(&self.state.intact, e)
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
                bit(&self.in_family, e).then_some(e)
            }
            None => f.into_iter().find(|&(_, p, _)| p == i).map(|(e, ..)| e),
        }
    }

    /// Ask the CPU for the cache lines of node i's bonds that switching reads and writes: its
    /// slice's per-slot-row bytes (a line or two per array) and, in a general slice, the
    /// node's entries of partner, 1/|xi| and breaking length, each of which sits in a line of
    /// its own in the SELL layout. Switching reads a few nodes' bonds while the bond loop has
    /// not touched them for a long time (FPM nodes): requested together, the misses overlap
    /// instead of coming one by one.
    pub fn prefetch_entries(&self, i: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            let lane = self.lane_of[i];
            if lane == u32::MAX {
                return;
            }
            let (s, l) = (lane as usize / LANES, lane as usize % LANES);
            let width = self.slice_width[s] as usize;
            let rows = self.slice_start[s] / LANES..self.slice_start[s] / LANES + width;
            // A line every 64 rows, and the last row's line.
            let lines = rows.clone().step_by(64).chain(rows.clone().next_back());
            // SAFETY: the rows and entries are the store's; prefetching never faults anyway.
            unsafe {
                for r in lines {
                    for bytes in [&self.in_family, &self.state.intact, &self.state.breakable] {
                        _mm_prefetch::<_MM_HINT_T0>(bytes.as_ptr().add(r) as *const i8);
                    }
                }
                if self.stencils.of_slice[s] == GENERAL {
                    for k in 0..width {
                        let g = self.general_start[s] + l + k * LANES;
                        let brk = self.state.break_length2.as_ptr().add(g);
                        _mm_prefetch::<_MM_HINT_T0>(self.partner.as_ptr().add(g) as *const i8);
                        _mm_prefetch::<_MM_HINT_T0>(self.inv_length.as_ptr().add(g) as *const i8);
                        _mm_prefetch::<_MM_HINT_T0>(brk as *const i8);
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
                self.break_quietly(s, e);
                self.broken[i] += 1;
            } else if self.breaking && !self.no_fail[i] && !self.no_fail[j] {
                let threshold = self.laws.between(i, j).threshold_stretch();
                self.let_break(s, e, il, threshold);
            }
        }
        true
    }

    /// Break entry e of slice s for good without dissipating energy (its reverse broke while
    /// the node was FPM).
    fn break_quietly(&mut self, s: usize, e: usize) {
        let (row, lane) = (e / LANES, 1u8 << (e % LANES));
        self.state.intact[row] &= !lane;
        match self.kept_in(s, e) {
            Kept::General(g) => {
                self.state.weight[g] = 0.0;
                self.state.break_length2[g] = f64::INFINITY;
            }
            Kept::Slot { .. } => self.state.breakable[row] &= !lane,
        }
    }

    /// Let entry e of slice s, of length 1/`inv_length`, break from now on, at the stretch
    /// `threshold`.
    fn let_break(&mut self, s: usize, e: usize, inv_length: f64, threshold: f64) {
        let length2 = break_length2(threshold, inv_length);
        match self.kept_in(s, e) {
            Kept::General(g) => self.state.break_length2[g] = length2,
            Kept::Slot { slot, .. } => {
                // The slot's breaking length is this one: `slot_table` made it from the slot's
                // 1/|xi| (which `family` gave here) with the same formula.
                debug_assert_eq!(
                    length2.to_bits(),
                    self.stencils.break_length2[slot].to_bits()
                );
                self.state.breakable[e / LANES] |= 1 << (e % LANES);
            }
        }
    }
}

/// Reference positions padded with the far-away dummy nodes: padding bonds then have a
/// finite, non-zero length, and dummies after the first sit at increasing distance so no two
/// coincide.
fn padded_coords<const D: usize>(
    cloud: &NodeCloud<D>,
    horizon: f64,
    padded: usize,
) -> [Vec<f64>; D] {
    let n = cloud.len();
    let mut coords: [Vec<f64>; D] = std::array::from_fn(|d| {
        let c = &cloud.coords[d];
        let (lo, hi) = c
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let far = lo - 10.0 * (hi - lo + horizon);
        let mut v = c.clone();
        v.resize(padded, far);
        v
    });
    for k in (n + 1)..padded {
        coords[0][k] -= (k - n) as f64 * horizon;
    }
    coords
}

/// The per-entry bond arrays of one slice in the full SELL layout (slot k of lane l at
/// k * LANES + l), while the store is built; `make_general` gives a whole store this form.
#[derive(Debug, Clone, Default)]
pub(crate) struct SliceEntries {
    pub partner: Vec<u32>,
    pub inv_length: Vec<f64>,
    pub weight: Vec<f64>,
    pub break_length2: Vec<f64>,
}

/// The bonds of one slice, computed apart from the store (in parallel with other slices)
/// and then kept by `BondStore::keep`.
struct SliceBonds {
    entries: SliceEntries,
    /// Per lane: the sum of w/|xi| over its family, its family size, its notch-cut bonds.
    stiffness_sum: [f64; LANES],
    family_size: [u32; LANES],
    cut: [u32; LANES],
    /// The slot table the lanes share, when the slice is a stencil.
    table: Option<SlotTable>,
}

impl SliceBonds {
    /// The bonds of slice s of a store whose lanes and widths are set.
    fn compute<const D: usize>(
        store: &BondStore,
        s: usize,
        cloud: &NodeCloud<D>,
        families: &Families,
        spec: &BondSpec<'_, D>,
        coords: &[Vec<f64>; D],
    ) -> Result<SliceBonds> {
        let n = store.nodes;
        let width = store.slice_width[s] as usize;
        let mut entries = SliceEntries {
            partner: vec![n as u32; width * LANES],
            inv_length: vec![PADDING_INV_LENGTH; width * LANES],
            weight: vec![0.0; width * LANES],
            break_length2: vec![f64::INFINITY; width * LANES],
        };
        let mut bonds = SliceBonds {
            entries: SliceEntries::default(),
            stiffness_sum: [0.0; LANES],
            family_size: [0; LANES],
            cut: [0; LANES],
            table: None,
        };
        for l in 0..LANES {
            let i = store.lane_node[s * LANES + l] as usize;
            if i >= n {
                // A dummy node's lane pads towards node 0 (never a dummy itself: zero length).
                for k in 0..width {
                    entries.partner[k * LANES + l] = 0;
                }
                continue;
            }
            let xi = cloud.point(i);
            for (k, &j) in families.of(i).iter().enumerate() {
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
                let law = spec.laws.between(i, ju);
                let mut w = law.micromodulus() * beta * cloud.volumes[ju];
                if let Some(g) = spec.surface {
                    let bond: [f64; D] = std::array::from_fn(|d| xj[d] - xi[d]);
                    w *= bond_factor(&g[i], &g[ju], &bond);
                }
                let e = k * LANES + l;
                entries.partner[e] = j;
                entries.inv_length[e] = 1.0 / len;
                bonds.stiffness_sum[l] += w / len;
                bonds.family_size[l] += 1;
                if spec.cuts.iter().any(|c| c.cuts(xi, xj)) {
                    bonds.cut[l] += 1; // weight stays 0, never breaks again
                    continue;
                }
                entries.weight[e] = w;
                // An FPM node's bonds cannot break until it switches (`activate`).
                if !store.fpm_node[i] && spec.breaking && !spec.no_fail[i] && !spec.no_fail[ju] {
                    entries.break_length2[e] =
                        break_length2(law.threshold_stretch(), entries.inv_length[e]);
                }
            }
        }
        // Only a law whose weights change only to zero shares them between lanes.
        if store.law.weights_change_only_to_zero() && align_lanes(store, s, &mut entries) {
            bonds.table = slot_table(store, coords, s, &entries);
        }
        bonds.entries = entries;
        Ok(bonds)
    }
}

/// The iterator of `BondStore::family`.
pub struct Family<'a> {
    store: &'a BondStore,
    node: usize,
    /// Entry of slot 0 of the node's lane.
    start: usize,
    /// Its index in the per-entry arrays (a general slice).
    general: usize,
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
                None => {
                    let g = self.general + k * LANES;
                    (e, b.partner[g] as usize, b.inv_length[g])
                }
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
