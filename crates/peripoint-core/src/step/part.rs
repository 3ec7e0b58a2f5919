//! The step of one part of a PD body: the unit of work a domain decomposition gives each
//! process. Every part runs the stages of `Simulation::step` over its own nodes only and reads
//! the displacement of a halo of nodes that other parts advance: `begin_step_part` (kick,
//! drift, prescribed motion), then the exchange (each part's halo displacements copied in from
//! the parts that advance them; `interior_forces_part` may run meanwhile), then
//! `finish_step_part` (forces, kick, bookkeeping). Every part's nodes then get the same bits
//! as in the step of the whole body.
//!
//! Why the bits agree: each node's force is a sum in a fixed order that does not depend on
//! which nodes a part holds.
//! - The directed loop (`crate::pd`): a node sums its own bonds in entry order. A part
//!   evaluates its own slices and reads the partners' displacements.
//! - The pair loop (`crate::pairs`): a node of band b receives the shares of band b and of
//!   band b - 1, in the order of their parity (even bands first). A part owns whole bands
//!   b0..b1 and also evaluates band b0 - 1, whose pairs reach into its first band; the shares
//!   its last band sends to band b1 are left to the next part, which evaluates that band itself.
//!   The bands are the whole body's, so the parities are too. The halo is bands b0 - 1 and b1.
//!
//! A bond between a part's node and a halo node is evaluated from the same data on both
//! sides, so it breaks on both sides in the same step.
//!
//! Parts hold the whole body's arrays: this is the decomposition of the work and of the
//! exchange, not yet of the memory.

use std::ops::Range;

use crate::bonds::LANES;
use crate::error::{PeriError, Result};
use crate::pd::{KernelMode, SliceKernel};
use crate::simulation::Simulation;
use rayon::prelude::*;

/// Nodes a thread kicks and drifts at a time.
const CHUNK: usize = 4096;

/// `f` for each of `items` on the pool's threads; where the pool has one thread, on the
/// calling thread itself: a stage of a small part is shorter than handing it to a sleeping
/// pool thread and back.
fn on_threads<T: Sync, F: Fn(&T) + Sync + Send>(pool: &rayon::ThreadPool, items: &[T], f: F) {
    if pool.current_num_threads() == 1 {
        items.iter().for_each(f);
    } else {
        pool.install(|| items.par_iter().for_each(f));
    }
}

/// One part of a body (`Simulation::parts`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Part {
    /// The nodes the part advances (whole slices of the bond store).
    pub nodes: Range<usize>,
    /// The bond slices whose forces the part completes: those of its nodes.
    pub slices: Range<usize>,
    /// The pair bands the part evaluates (`crate::pairs`); empty for the directed loop.
    pub bands: Range<usize>,
    /// Those of its bands whose pairs read none of its halo: their even ones may run while
    /// the halo is on its way (`interior_forces_part`).
    pub interior: Range<usize>,
    /// The nodes whose displacement the part reads: its own and its halo.
    pub reads: Range<usize>,
}

impl Part {
    /// The halo: the nodes the part reads but does not advance, before and after its own.
    pub fn halo(&self) -> [Range<usize>; 2] {
        [
            self.reads.start..self.nodes.start,
            self.nodes.end..self.reads.end,
        ]
    }
}

impl<const D: usize> Simulation<D> {
    /// The body cut into `count` parts of consecutive nodes with about equal numbers of bond
    /// entries (the bonds of their nodes, the work of their steps): whole pair bands where the
    /// body evaluates its bonds as pairs, whole slices otherwise. Only all-PD bodies whose lanes hold the nodes in order (no FPM nodes, no
    /// switching) can be cut so far.
    pub fn parts(&self, count: usize) -> Result<Vec<Part>> {
        let (store, _) = self
            .body
            .pd
            .as_ref()
            .ok_or_else(|| PeriError::input("parts", "only a PD body can be cut into parts"))?;
        let n = self.body.n;
        let slices = store.slices();
        let in_order = (0..slices * LANES)
            .all(|k| store.lane_node[k] as usize == k || store.lane_node[k] as usize >= n);
        if self.body.fpm.is_some() || self.body.switching.is_some() || !in_order {
            return Err(PeriError::input(
                "parts",
                "only all-PD bodies (no FPM nodes, no switching) can be cut into parts so far",
            ));
        }
        let node = |s: usize| (s * LANES).min(n);
        match &self.body.pairs {
            Some(pairs) => {
                let bands = pairs.bands();
                if count == 0 || count > bands {
                    return Err(PeriError::input(
                        "parts",
                        format!("between 1 and {bands} parts (the body's pair bands)"),
                    ));
                }
                let start = |b: usize| pairs.band_slices(b.min(bands - 1)).start;
                let end = |b: usize| pairs.band_slices(b).end;
                // The band nearest to each equal share of the entries, at least one band a part.
                let mut cut = vec![0usize; count + 1];
                cut[count] = bands;
                for k in 1..count {
                    let target = k * store.entry_count() / count;
                    let nearest = (0..bands)
                        .min_by_key(|&b| store.slice_start[start(b)].abs_diff(target))
                        .unwrap_or(0);
                    cut[k] = nearest.clamp(cut[k - 1] + 1, bands - (count - k));
                }
                Ok((0..count)
                    .map(|k| {
                        let (b0, b1) = (cut[k], cut[k + 1]);
                        let own = start(b0)..end(b1 - 1);
                        let first_read = start(b0.saturating_sub(1));
                        let last_read = end(b1.min(bands - 1));
                        // Band b's pairs reach into band b + 1 only: all but the last band
                        // read only the part's own nodes, and the last too at the body's end.
                        let interior_end = if b1 < bands { b1 - 1 } else { b1 };
                        Part {
                            nodes: node(own.start)..node(own.end),
                            slices: own,
                            bands: b0.saturating_sub(1)..b1,
                            interior: b0..interior_end,
                            reads: node(first_read)..node(last_read),
                        }
                    })
                    .collect())
            }
            None => {
                if count == 0 || count > slices {
                    return Err(PeriError::input(
                        "parts",
                        format!("between 1 and {slices} parts (the body's bond slices)"),
                    ));
                }
                // The slice where each equal share of the entries begins, at least one slice
                // a part.
                let mut cut = vec![0usize; count + 1];
                cut[count] = slices;
                for k in 1..count {
                    let target = k * store.entry_count() / count;
                    let at = store.slice_start[..slices].partition_point(|&e| e < target);
                    cut[k] = at.clamp(cut[k - 1] + 1, slices - (count - k));
                }
                Ok((0..count)
                    .map(|k| {
                        let own = cut[k]..cut[k + 1];
                        let nodes = node(own.start)..node(own.end);
                        let (lo, hi) = own
                            .clone()
                            .flat_map(|s| store.slice_partners(s))
                            .filter(|&j| j < n)
                            .fold((nodes.start, nodes.end), |(lo, hi), j| {
                                (lo.min(j), hi.max(j + 1))
                            });
                        Part {
                            nodes,
                            slices: own,
                            bands: 0..0,
                            interior: 0..0,
                            reads: lo..hi,
                        }
                    })
                    .collect())
            }
        }
    }

    /// The first half of a velocity-Verlet step of `part` (module doc): bookkeeping at the
    /// start, the half kick and drift of the part's nodes, the prescribed motion. Then the
    /// halo's new displacements must be copied in (`set_displacement_of`) before
    /// `finish_step_part`.
    pub fn begin_step_part(&mut self, part: &Part) {
        self.ledger.owned = part.nodes.clone();
        self.begin_step(None);
        let views = self.views();
        // SAFETY (both stages on raw views): one thread, and the views' arrays are neither
        // moved nor resized in the step.
        let (dt, nodes) = (self.body.dt, part.nodes.clone());
        let chunks: Vec<Range<usize>> = nodes
            .clone()
            .step_by(CHUNK)
            .map(|a| a..(a + CHUNK).min(nodes.end))
            .collect();
        on_threads(&self.exec.pool, &chunks, |r| unsafe {
            views.kick_drift(dt, r.clone())
        });
        unsafe { self.prescribe(&views) };
    }

    /// The even bands of `part` that read none of its halo (`Part::interior`), between
    /// `begin_step_part` and the halo's arrival: the work the exchange can hide. The step then
    /// ends with `finish_step_part(part, true)`. Bands of one parity write apart, and a node
    /// takes the shares of one even band, so the bits do not change.
    pub fn interior_forces_part(&mut self, part: &Part) {
        let mode = self.part_mode();
        let interior: Vec<usize> = part.interior.clone().filter(|b| b % 2 == 0).collect();
        if let Some(pairs) = self.pair_kernel() {
            let (x, u) = (&self.body.x, &self.state.u);
            on_threads(&self.exec.pool, &interior, |&b| unsafe {
                pairs.band(x, u, b, mode)
            });
        }
    }

    /// The second half of the step of `part`: PD forces over its slices and pair bands (but
    /// the interior even ones where `interior_done`), the second half kick of its nodes,
    /// bookkeeping at the end.
    pub fn finish_step_part(&mut self, part: &Part, interior_done: bool) -> Result<()> {
        let mode = self.part_mode();
        // SAFETY: `&mut self` holds the body exclusively.
        unsafe { self.pd_forces_of(part, mode, interior_done) };
        let finite = self.second_half_kick_of(part);
        self.end_step(finite, 0.0)
    }

    fn part_mode(&self) -> KernelMode {
        KernelMode {
            break_bonds: true,
            energy: self.ledger.energy_now,
        }
    }

    /// Stage "PD forces" of a part: its pair bands on the engine's threads, then the
    /// reactions of its slices; or the directed loop over its slices (on the calling thread).
    ///
    /// # Safety
    /// The caller holds the body exclusively.
    unsafe fn pd_forces_of(&mut self, part: &Part, mode: KernelMode, interior_done: bool) {
        if let Some(pairs) = self.pair_kernel() {
            // The even bands on the pool's threads, then the odd ones (`crate::pairs`: bands
            // of one parity write disjoint reactions), then the reactions, slice by slice; all
            // in one visit to the pool (each visit hands the work to its threads and back).
            let (x, u, pool) = (&self.body.x, &self.state.u, &self.exec.pool);
            let done =
                |b: &usize| interior_done && b.is_multiple_of(2) && part.interior.contains(b);
            let [even, odd]: [Vec<usize>; 2] = std::array::from_fn(|parity| {
                part.bands
                    .clone()
                    .filter(|b| b % 2 == parity && !done(b))
                    .collect()
            });
            // The halo's shares are cleared too (folded into nodes the part does not
            // advance): the parts that advance those nodes compute them themselves.
            let slices =
                part.reads.start / LANES..part.reads.end.div_ceil(LANES).min(self.pd_slices());
            let stage = || {
                for bands in [&even, &odd] {
                    bands
                        .par_iter()
                        .for_each(|&b| unsafe { pairs.band(x, u, b, mode) });
                }
                slices
                    .clone()
                    .into_par_iter()
                    .with_min_len(64)
                    .for_each(|s| unsafe { pairs.fold(s, mode.energy) })
            };
            if pool.current_num_threads() == 1 {
                // As `on_threads`: the calling thread itself.
                for &b in even.iter().chain(&odd) {
                    unsafe { pairs.band(x, u, b, mode) };
                }
                for s in slices {
                    unsafe { pairs.fold(s, mode.energy) };
                }
            } else {
                pool.install(stage);
            }
            return;
        }
        let Some((store, _)) = self.body.pd.as_mut() else {
            return;
        };
        let kernel = SliceKernel::new(store, &mut self.state.f, &mut self.state.node_energy);
        for sl in part.slices.clone() {
            let real = self.real_lanes(sl);
            if real != 0 {
                self.pd_slice_forces(&kernel, sl, real, mode, None, false);
            }
        }
    }

    fn pd_slices(&self) -> usize {
        self.body.pd.as_ref().map_or(0, |(b, _)| b.slices())
    }

    /// Stage "second half kick" of a part's nodes (the live lanes of its slices, as
    /// `kicked_nodes` finds them for the whole body); false if a velocity is not finite.
    fn second_half_kick_of(&mut self, part: &Part) -> bool {
        let Some((store, _)) = self.body.pd.as_ref() else {
            return true;
        };
        let n = self.body.n;
        let nodes = part.slices.clone().flat_map(move |s| {
            let live = store.lane_active[s];
            (0..LANES)
                .filter(move |&l| live & (1 << l) != 0)
                .map(move |l| store.lane_node[s * LANES + l] as usize)
                .filter(move |&i| i < n)
        });
        let k = [self.body.damping, self.body.dt];
        super::verlet::second_half_kick(
            &mut self.state.a,
            &mut self.state.v,
            &self.state.f,
            &self.body.inv_density,
            k,
            nodes,
        )
    }

    /// The displacement of the nodes `first..first + u[0].len()` set from outside, as it is:
    /// the halo exchange between `begin_step_part` and `finish_step_part` (no forces recomputed,
    /// no energy sample).
    pub fn set_displacement_of(&mut self, first: usize, u: [&[f64]; D]) -> Result<()> {
        let len = u[0].len();
        if u.iter().any(|c| c.len() != len) || first + len > self.body.n {
            return Err(PeriError::input(
                "u",
                format!(
                    "needs nodes within 0..{} and one length per component",
                    self.body.n
                ),
            ));
        }
        for d in 0..D {
            self.state.u[d][first..first + len].copy_from_slice(u[d]);
        }
        Ok(())
    }
}
