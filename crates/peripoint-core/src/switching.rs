//! Adaptive switching FPM -> PD (Shojaei et al. 2016): an FPM node turns into a PD node
//! when, for a partner j of its PD family (the horizon and its partial-volume band), the pair
//! measure reaches chi * s0, so the PD zone moves just ahead of the crack.
//!
//! Measures of a pair (xi = x_j - x_i, eta = u_j - u_i):
//! - `Stretch` (default): (|xi + eta| - |xi|) / |xi|, the bond stretch, invariant under rigid
//!   rotation;
//! - `RelativeDisplacement`: |eta| / |xi|, the seed's literal s'_ij. A rigid rotation by w gives
//!   s' ~ w, and the plate halves of the benchmark rotate by about s0 as the crack opens, so
//!   this measure switches most of the plate.
//!
//! Only the front is checked each step: the switchable FPM nodes with a PD node in their
//! family. A crack grows out of the PD zone, so the strain that announces it reaches the front
//! first; a scan of every bond of every node each step would cost as much as an all-PD run.
//! On a trigger both ends of the pair switch, plus every FPM node within `buffer` of those ends
//! (the nodes the buffer adds bring no buffer of their own: the zone would otherwise sweep the
//! plate in one step). If a PD-FPM bond breaks before its FPM end switched (chi too high for
//! the loading), that end switches at once, with its buffer, and the event is counted as late.
//!
//! A crack can also start away from the PD zone (a reflected wave at a far edge, a second
//! notch): the front would never see it. Every `scan_every` steps the strain at every other
//! switchable FPM node is scanned (`strain_reaches`): a node whose FPM gradient stretches some
//! direction by chi * s0 (or moves it relatively by that, with `RelativeDisplacement`) triggers
//! as a front node does. For a homogeneous deformation F = I + grad u the bond along e has the
//! stretch |F e| - 1 and the relative displacement |(F - I) e|, whose largest values over e are
//! sqrt(lambda_max(F^T F)) - 1 and sqrt(lambda_max(grad u^T grad u)): the scan asks what the
//! bond measure would ask of the node's bonds in the field its cloud fits.
//!
//! A massless boundary node (traction collocation) switches too: it leaves the traction solve
//! and carries its faces' traction as the PD body force t / h_f, as the PD edge rows of an
//! all-PD body do (`Simulation::apply_switches`). Boundary nodes with a held component or FIC
//! rows keep their FPM rows; each naming of one, by a trigger pair or a buffer, is counted as
//! blocked.

use crate::bonds::{BondStore, LANES};
use crate::error::{PeriError, Result};
use crate::simd::{F64x8, Lanes};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Measure {
    Stretch,
    RelativeDisplacement,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwitchingSetup {
    /// Fraction of the critical stretch that triggers a switch, 0 <= chi <= 1.
    pub chi: f64,
    /// FPM nodes within this distance [m] of a trigger pair's end or a late-switched node
    /// switch with it (0: none); at most the horizon.
    pub buffer: f64,
    pub measure: Measure,
    /// The front is checked every this many steps (1: every step). Bonds that break towards
    /// an FPM node are caught every step whatever this is.
    pub check_every: u64,
    /// The strain of the FPM nodes off the front is scanned every this many steps (0: never;
    /// module doc).
    pub scan_every: u64,
}

/// Switch events so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SwitchCounts {
    /// Nodes switched during the run.
    pub switched: u64,
    /// Of those, nodes switched because a bond to them broke first (chi too high).
    pub late: u64,
    /// Namings, by a trigger pair or a buffer, of a node that may not switch (on an FPM
    /// boundary face): a node named at several steps counts at each.
    pub blocked: u64,
}

pub struct Switching {
    pub setup: SwitchingSetup,
    threshold: f64,
    switchable: Vec<bool>,
    /// The FPM nodes checked each step (`in_front`), as the bond-store slices that hold them
    /// (ascending) and each slice's lanes that are front nodes: the check runs slice by slice
    /// like the bond loop, in the time loop's item of the slice (`check_slice`).
    in_front: Vec<bool>,
    front_slices: Vec<u32>,
    /// Per bond slice, its front lanes (0 for a slice without front nodes).
    front_of_slice: Vec<u8>,
    /// Set by `check_slice` when some slice had a hit: a step without one commits nothing.
    any_hit: AtomicBool,
    /// Per bond slice, set by `check_slice`: the front lanes with a pair at the threshold.
    hits: Vec<AtomicU8>,
    mark: Vec<bool>,
    /// Nodes the strain scan found at the threshold, switched by the next `commit`.
    scanned: Vec<usize>,
    pub counts: SwitchCounts,
}

/// The largest eigenvalue of the symmetric D x D matrix m (D = 2 or 3): in closed form, in 3D
/// by the trigonometric solution of the characteristic cubic (Smith 1961).
fn largest_eigenvalue<const D: usize>(m: &[[f64; D]; D]) -> f64 {
    if D == 2 {
        let (a, b, c) = (m[0][0], m[0][1], m[1][1]);
        return 0.5 * (a + c) + (0.25 * (a - c) * (a - c) + b * b).sqrt();
    }
    let q = (m[0][0] + m[1][1] + m[2][2]) / 3.0;
    let off = m[0][1] * m[0][1] + m[0][2] * m[0][2] + m[1][2] * m[1][2];
    let diag = (0..3).map(|i| (m[i][i] - q) * (m[i][i] - q)).sum::<f64>();
    let p = ((diag + 2.0 * off) / 6.0).sqrt();
    if p == 0.0 {
        return q;
    }
    let b: [[f64; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| (m[i][j] - if i == j { q } else { 0.0 }) / p)
    });
    let det = b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1])
        - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
        + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]);
    q + 2.0 * p * ((0.5 * det).clamp(-1.0, 1.0).acos() / 3.0).cos()
}

/// The pair measure of the bond entry e (from node i to its partner).
#[inline]
fn pair_measure<const D: usize>(
    measure: Measure,
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    i: usize,
    j: usize,
    inv_length: f64,
) -> f64 {
    let mut r2 = 0.0;
    let mut eta2 = 0.0;
    for d in 0..D {
        let eta = u[d][j] - u[d][i];
        let y = (x[d][j] - x[d][i]) + eta;
        r2 += y * y;
        eta2 += eta * eta;
    }
    match measure {
        Measure::Stretch => r2.sqrt() * inv_length - 1.0,
        Measure::RelativeDisplacement => eta2.sqrt() * inv_length,
    }
}

/// The lanes of bond slice s (bit l for lane l) with a live bond whose measure is at or above
/// `limit` (squared form), evaluated 8 lanes at a time like the bond loop: among the lanes of
/// `lanes` at least.
#[inline(always)]
unsafe fn slice_hits<const D: usize>(
    store: &BondStore,
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    s: usize,
    stretch: bool,
    limit: f64,
    lanes: u8,
) -> u8 {
    let stencil = *store.stencils.of_slice.get_unchecked(s);
    if stencil != crate::stencil::GENERAL {
        // With AVX2, a slice whose lanes to check all sit in one half checks that half alone.
        let st = stencil as usize;
        return match crate::simd::half_of(lanes) {
            Some(off) => {
                stencil_hits_of::<D, crate::simd::F64x4>(store, u, s, st, stretch, limit, off)
            }
            None => stencil_hits_of::<D, F64x8>(store, u, s, st, stretch, limit, 0),
        };
    }
    let nodes: [usize; LANES] =
        std::array::from_fn(|l| *store.lane_node.get_unchecked(s * LANES + l) as usize);
    let (own_x, own_u) = crate::pd::lane_positions(x, u, &nodes);
    let general = *store.general_start.get_unchecked(s);
    let partner = store.partner.as_ptr().add(general);
    let inv_len = store.inv_length.as_ptr().add(general);
    let weight = store.state.weight.as_ptr().add(general);
    let mut hit = 0u8;
    for k in 0..*store.slice_width.get_unchecked(s) as usize {
        let o = k * LANES;
        let mut m = [0.0f64; LANES];
        for l in 0..LANES {
            let j = *partner.add(o + l) as usize;
            let (mut r2, mut e2) = (0.0, 0.0);
            for d in 0..D {
                let eta = *u[d].get_unchecked(j) - own_u[d][l];
                let y = (*x[d].get_unchecked(j) - own_x[d][l]) + eta;
                r2 += y * y;
                e2 += eta * eta;
            }
            let il = *inv_len.add(o + l);
            m[l] = if stretch { r2 } else { e2 } * il * il;
        }
        for l in 0..LANES {
            hit |= ((*weight.add(o + l) != 0.0 && m[l] >= limit) as u8) << l;
        }
    }
    hit
}

/// `slice_hits` for a stencil slice (`crate::stencil`) on its lanes off..off + V::N:
/// partners' displacements loaded contiguously, the slot's bond vector and length shared by
/// the lanes; the intact byte masks the partner loads (a lane without the bond reads nothing)
/// and the comparison. Returns the lanes with a hit as a bit mask of the whole slice (as the
/// bond loop does with `crate::simd::F64x4` halves).
#[inline(always)]
unsafe fn stencil_hits_of<const D: usize, V: Lanes>(
    store: &BondStore,
    u: &[Vec<f64>; D],
    s: usize,
    stencil: usize,
    stretch: bool,
    limit: f64,
    off: usize,
) -> u8 {
    let st = &store.stencils;
    let table = *st.start.get_unchecked(stencil);
    let first = *store.lane_node.get_unchecked(s * LANES) as usize + off;
    let intact = store
        .state
        .intact
        .as_ptr()
        .add(*store.slice_start.get_unchecked(s) / LANES);
    let ours = |byte: u8| ((byte as u32 >> off) & ((1u32 << V::N) - 1)) as u8;
    let own_u: [V; D] = std::array::from_fn(|d| V::load(u[d].as_ptr().add(first)));
    let lim = V::splat(limit);
    let mut hit = 0u8;
    for k in 0..*store.slice_width.get_unchecked(s) as usize {
        let t = table + k;
        let j0 = (first as isize).wrapping_add(*st.offset.get_unchecked(t)) as usize;
        let il = V::splat(*st.inv_length.get_unchecked(t));
        let bits = ours(*intact.add(k));
        let y: [V; D] = std::array::from_fn(|d| {
            let eta = V::maskz_load(bits, u[d].as_ptr().wrapping_add(j0)) - own_u[d];
            if stretch {
                V::splat(*st.bond_vector.get_unchecked(D * t + d)) + eta
            } else {
                eta
            }
        });
        let mut m = y[0] * y[0];
        for d in 1..D {
            m = y[d].mul_add(y[d], m);
        }
        hit |= (m * il * il).ge(lim) & bits;
    }
    hit << off
}

impl Switching {
    /// `switchable`: FPM nodes allowed to switch; `horizon` bounds the buffer.
    pub fn new(
        setup: SwitchingSetup,
        store: &BondStore,
        switchable: Vec<bool>,
        horizon: f64,
    ) -> Result<Self> {
        // chi in [0, 1] and check_every >= 1 are the case schema's; the buffer's bound is the
        // horizon, which only the body knows.
        debug_assert!((0.0..=1.0).contains(&setup.chi) && setup.check_every >= 1);
        if !(setup.buffer >= 0.0 && setup.buffer <= horizon * (1.0 + 1e-12)) {
            return Err(PeriError::input(
                "switching.buffer",
                format!(
                    "must lie between 0 and the horizon {horizon:.4e} m, got {}",
                    setup.buffer
                ),
            ));
        }
        let n = store.nodes;
        let mut s = Switching {
            setup,
            threshold: setup.chi * store.laws.smallest_onset_stretch(),
            switchable,
            in_front: vec![false; n],
            any_hit: AtomicBool::new(false),
            front_slices: Vec::new(),
            front_of_slice: vec![0; store.slices()],
            hits: (0..store.slices()).map(|_| AtomicU8::new(0)).collect(),
            mark: vec![false; n],
            scanned: Vec::new(),
            counts: SwitchCounts::default(),
        };
        let pd: Vec<usize> = (0..n).filter(|&i| !store.fpm_node[i]).collect();
        s.extend_front(store, &pd);
        Ok(s)
    }

    /// `nodes` became PD: they leave the front, and their switchable FPM partners join it. The
    /// lanes change in place and the slice list is merged with the few slices that join, not
    /// rebuilt from the front's nodes: a switch event runs this, and a rebuild cost more than
    /// the event's other work.
    fn extend_front(&mut self, store: &BondStore, nodes: &[usize]) {
        let slot = |i: usize| {
            let lane = store.lane_of[i] as usize;
            (lane / LANES, 1u8 << (lane % LANES))
        };
        for &i in nodes.iter().filter(|&&i| store.lane_of[i] != u32::MAX) {
            let (s, bit) = slot(i);
            self.front_of_slice[s] &= !bit;
        }
        let mut added = Vec::new();
        for &i in nodes {
            for (_, j, _) in store.family(i) {
                if j < store.nodes && store.fpm_node[j] && self.switchable[j] && !self.in_front[j] {
                    self.in_front[j] = true;
                    let (s, bit) = slot(j);
                    self.front_of_slice[s] |= bit;
                    added.push(s as u32);
                }
            }
        }
        added.sort_unstable();
        added.dedup();
        // Merge the two ascending lists, keeping the slices that still have a front lane.
        let old = std::mem::take(&mut self.front_slices);
        let (mut a, mut b) = (old.into_iter().peekable(), added.into_iter().peekable());
        loop {
            let next = match (a.peek(), b.peek()) {
                (Some(x), Some(y)) if x < y => a.next(),
                (Some(x), Some(y)) if x == y => {
                    b.next();
                    a.next()
                }
                (Some(_), None) => a.next(),
                (_, Some(_)) => b.next(),
                (None, None) => break,
            };
            let s = next.unwrap();
            if self.front_of_slice[s as usize] != 0 {
                self.front_slices.push(s);
            }
        }
    }

    /// Switch `nodes` as a restart found them (no trigger, no counting).
    pub fn restore(&mut self, store: &mut BondStore, nodes: &[usize]) {
        for &i in nodes {
            store.activate(i);
            self.in_front[i] = false;
        }
        self.extend_front(store, nodes);
    }

    /// Whether the strain scan looks at node i: a switchable FPM node off the front.
    pub fn scans(&self, i: usize) -> bool {
        self.switchable[i] && !self.in_front[i]
    }

    /// Whether the displacement gradient g (g[c][a] = d u_c / d x_a) of an FPM node reaches
    /// the threshold in some direction (module doc): lambda_max(F^T F) >= (1 + t)^2 for the
    /// stretch, lambda_max(g^T g) >= t^2 for the relative displacement. Most nodes are far
    /// below it, and Gershgorin's bound (the largest row sum of |entries|) tells so first.
    pub fn strain_reaches<const D: usize>(&self, g: &[[f64; D]; D]) -> bool {
        let t = self.threshold;
        let (f, limit) = match self.setup.measure {
            Measure::Stretch => (
                std::array::from_fn::<[f64; D], D, _>(|c| {
                    std::array::from_fn(|a| g[c][a] + if a == c { 1.0 } else { 0.0 })
                }),
                (1.0 + t) * (1.0 + t),
            ),
            Measure::RelativeDisplacement => (*g, t * t),
        };
        let m: [[f64; D]; D] = std::array::from_fn(|a| {
            std::array::from_fn(|b| (0..D).map(|c| f[c][a] * f[c][b]).sum())
        });
        let bound = (0..D)
            .map(|a| (0..D).map(|b| m[a][b].abs()).sum::<f64>())
            .fold(0.0f64, f64::max);
        bound >= limit && largest_eigenvalue(&m) >= limit
    }

    /// The nodes the strain scan found at the threshold: they trigger at the next `commit`.
    pub fn add_scanned(&mut self, nodes: Vec<usize>) {
        self.scanned = nodes;
    }

    /// Slices of front nodes.
    pub fn front_len(&self) -> usize {
        self.front_slices.len()
    }

    /// Check the front nodes of bond slice s (none: nothing to do): every pair of its front
    /// lanes, 8 nodes at a time as in the bond loop, against the threshold in squared form (no
    /// square root): stretch >= t  <=>  |xi + eta|^2 / |xi|^2 >= (1 + t)^2, and
    /// |eta|^2 / |xi|^2 >= t^2. The team checks different slices at once.
    #[inline]
    pub fn check_slice<const D: usize>(
        &self,
        store: &BondStore,
        x: &[Vec<f64>; D],
        u: &[Vec<f64>; D],
        s: usize,
    ) {
        let lanes = self.front_of_slice[s];
        if lanes == 0 {
            return;
        }
        let stretch = self.setup.measure == Measure::Stretch;
        let limit = if stretch {
            (1.0 + self.threshold).powi(2)
        } else {
            self.threshold * self.threshold
        };
        // SAFETY: slice and partner indices come from the bond store, which validated them
        // against the padded arrays when it was built.
        let mask = unsafe { slice_hits(store, x, u, s, stretch, limit, lanes) };
        self.record_hits(s, mask);
    }

    /// Where the bond loop of slice s may run its check itself (`SliceKernel::
    /// stencil_slice_checked`, for a stencil slice with PD lanes): the squared-form limit and
    /// the front lanes, with the stretch measure (the kernel forms |xi + eta|^2); None without
    /// front lanes or with the relative-displacement measure (`check_slice` then).
    #[inline]
    pub fn fused_check(&self, s: usize) -> Option<(f64, u8)> {
        let lanes = self.front_of_slice[s];
        (lanes != 0 && self.setup.measure == Measure::Stretch)
            .then(|| ((1.0 + self.threshold).powi(2), lanes))
    }

    /// The hits of a check of slice s (`check_slice`, or the bond loop's: `fused_check`):
    /// `mask` holds the lanes at the threshold, front lanes or not.
    #[inline]
    pub fn record_hits(&self, s: usize, mask: u8) {
        let mask = mask & self.front_of_slice[s];
        if mask != 0 {
            self.hits[s].store(mask, Ordering::Relaxed);
            self.any_hit.store(true, Ordering::Relaxed);
        }
    }

    /// A PD node may not bond to an FPM node of another material (a PD zone that ends at a
    /// material interface reflects waves as a stiffer interface would; the engine builder in
    /// python/peripoint/model.py refuses such initial zones): each switching node takes its FPM
    /// partners of other materials with it, and those theirs, until none is left.
    fn take_partners_across_interfaces(
        &mut self,
        store: &BondStore,
        new: &mut Vec<usize>,
    ) -> Result<()> {
        if store.laws.single() {
            return Ok(());
        }
        let mut k = 0;
        while k < new.len() {
            let i = new[k];
            k += 1;
            let own = store.laws.material(i);
            let across: Vec<usize> = store
                .family(i)
                .map(|(_, j, _)| j)
                .filter(|&j| j < store.nodes && store.fpm_node[j] && store.laws.material(j) != own)
                .collect();
            for j in across {
                self.add(store, j, false, new)?;
            }
        }
        Ok(())
    }

    fn add(&mut self, store: &BondStore, j: usize, late: bool, new: &mut Vec<usize>) -> Result<()> {
        if j >= store.nodes || !store.fpm_node[j] || self.mark[j] {
            return Ok(());
        }
        if !self.switchable[j] {
            if late {
                return Err(PeriError::Input {
                    field: "switching".into(),
                    message: format!(
                        "a bond to the FPM boundary node {j} broke; boundary nodes cannot switch to PD: \
                         cover that edge with an initial pd_zone"
                    ),
                });
            }
            self.counts.blocked += 1;
            return Ok(());
        }
        self.mark[j] = true;
        new.push(j);
        if late {
            self.counts.late += 1;
        }
        Ok(())
    }

    /// Switch the nodes that `check`, the strain scan and the bond loop asked for (serially, in
    /// node order, so the outcome does not depend on the threads). Returns the new PD nodes.
    pub fn commit<const D: usize>(
        &mut self,
        store: &mut BondStore,
        x: &[Vec<f64>; D],
        u: &[Vec<f64>; D],
    ) -> Result<Vec<usize>> {
        let mut new = Vec::new();
        // Triggered pairs: both ends.
        let lane_node = &store.lane_node;
        // Plain loads first: hits are rare, and an atomic swap on every front slice each step
        // cost more than the check itself.
        let any_hit = self.any_hit.swap(false, Ordering::Relaxed);
        let triggered: Vec<usize> = (0..if any_hit { self.front_slices.len() } else { 0 })
            .map(|f| self.front_slices[f] as usize)
            .filter(|&s| self.hits[s].load(Ordering::Relaxed) != 0)
            .flat_map(|s| {
                let mask = self.hits[s].swap(0, Ordering::Relaxed);
                (0..LANES)
                    .filter(move |&l| mask & (1 << l) != 0)
                    .map(move |l| lane_node[s * LANES + l] as usize)
            })
            .collect();
        let mut triggered = triggered;
        triggered.append(&mut self.scanned);
        for &i in &triggered {
            store.prefetch_entries(i);
        }
        for i in triggered {
            self.add(store, i, false, &mut new)?;
            let partners: Vec<(usize, f64)> = store
                .family(i)
                .filter(|&(e, ..)| store.is_intact(e))
                .map(|(_, j, il)| (j, il))
                .collect();
            for (j, il) in partners {
                if pair_measure(self.setup.measure, x, u, i, j, il) >= self.threshold {
                    self.add(store, j, false, &mut new)?;
                }
            }
        }
        // Bonds that broke towards an FPM node: that node switches now. The kernel flags the
        // slices of such bonds, so only those are looked at.
        let flagged: Vec<usize> = if store.any_broke_to_fpm.take() {
            (0..store.slices())
                .filter(|&s| store.slice_broke_to_fpm[s] != 0)
                .collect()
        } else {
            Vec::new() // the usual step
        };
        let mut lanes_to_look_at = Vec::new();
        for s in flagged {
            store.slice_broke_to_fpm[s] = 0;
            lanes_to_look_at.extend(
                store.lane_node[s * LANES..(s + 1) * LANES]
                    .iter()
                    .map(|&p| p as usize)
                    .filter(|&p| p < store.nodes),
            );
        }
        for p in lanes_to_look_at {
            if store.broken_to_fpm[p] == 0 {
                continue;
            }
            store.broken_to_fpm[p] = 0;
            let broke: Vec<usize> = store
                .family(p)
                .filter(|&(e, ..)| store.weight_of(e) == 0.0)
                .map(|(_, j, _)| j)
                .filter(|&j| {
                    j < store.nodes
                        && store.fpm_node[j]
                        && store
                            .reverse_entry(j, p)
                            .is_some_and(|r| store.weight_of(r) != 0.0)
                })
                .collect();
            for j in broke {
                self.add(store, j, true, &mut new)?;
            }
        }
        for &i in &new {
            store.prefetch_entries(i);
        }
        let before_buffer = new.len();
        if self.setup.buffer > 0.0 {
            let reach = 1.0 / (self.setup.buffer * (1.0 + 1e-9));
            for c in new.clone() {
                let near: Vec<usize> = store
                    .family(c)
                    .filter(|&(_, _, il)| il >= reach)
                    .map(|(_, j, _)| j)
                    .collect();
                for j in near {
                    self.add(store, j, false, &mut new)?;
                }
            }
        }
        for &i in &new[before_buffer..] {
            store.prefetch_entries(i);
        }
        self.take_partners_across_interfaces(store, &mut new)?;
        new.sort_unstable();
        for &i in &new {
            self.mark[i] = false;
            store.activate(i);
            self.in_front[i] = false;
        }
        if !new.is_empty() {
            self.counts.switched += new.len() as u64;
            self.extend_front(store, &new);
        }
        Ok(new)
    }
}

#[cfg(test)]
mod tests {
    use super::largest_eigenvalue;

    #[test]
    fn the_largest_eigenvalue_of_a_rotated_diagonal_matrix_is_its_largest_entry() {
        // R diag(l) R^T for a rotation about (1, 2, 3) by 0.7 rad, and a 2D rotation by 0.3.
        let l = [0.2, -1.5, 3.25];
        let (k, a) = ([1.0, 2.0, 3.0].map(|v: f64| v / 14.0f64.sqrt()), 0.7f64);
        let (c, s) = (a.cos(), a.sin());
        let r: [[f64; 3]; 3] = std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                let cross = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
                (if i == j { c } else { 0.0 }) + s * cross[i][j] + (1.0 - c) * k[i] * k[j]
            })
        });
        let m: [[f64; 3]; 3] = std::array::from_fn(|i| {
            std::array::from_fn(|j| (0..3).map(|q| r[i][q] * l[q] * r[j][q]).sum())
        });
        assert!((largest_eigenvalue(&m) - 3.25).abs() < 1e-14);
        assert_eq!(
            largest_eigenvalue(&[[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]]),
            2.0
        );
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let m2 = [
            [c * c * 4.0 + s * s * 1.0, c * s * (4.0 - 1.0)],
            [c * s * (4.0 - 1.0), s * s * 4.0 + c * c * 1.0],
        ];
        assert!((largest_eigenvalue(&m2) - 4.0).abs() < 1e-14);
    }
}
