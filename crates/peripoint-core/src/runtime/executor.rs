//! The team executor of the time step (`Simulation::run`): every thread of the team runs the
//! stages of `crate::step` together, in three phases separated by barriers:
//!
//! 1. every thread: half kick and drift over its own node range (thread 0 from where the two
//!    ends of the last force phase met, the others before);
//! 2. thread 0 first sets the prescribed dofs and solves the traction conditions of the
//!    massless FPM boundary nodes (thread 1 fills the front part of the right-hand side
//!    meanwhile, `TractionRhs`), then claims force chunks from the back end of the body, while
//!    the others claim them from the front end (`ForcePlan`); an item of a chunk that reads
//!    those dofs waits for the solve. An item runs the force stage of its slice (PD bonds with
//!    the switching check, or FPM rows) and at once the second half kick of its nodes;
//! 3. thread 0: the switch and the bookkeeping at the end of the step and at the start of the
//!    next.
//!
//! Phase 1 runs only in the first step of a call: after that, an item also does the next
//! step's first half kick and drift of its nodes while they are in cache, writing the new
//! displacements into a second buffer (`u_next`; this step's are still being read as
//! partners), and phase 3 swaps the buffers. Nodes whose a or v the bookkeeping changes (loads,
//! prescribed dofs) and nodes in no item drift again there. The operations are those of the
//! reference executor, in the same order: the bits do not change.
//!
//! Protocol: outside phase 3 the state is reached through raw views and shared references
//! taken inside a phase and dropped before its barrier; thread 0 holds the simulation mutably
//! only in phase 3, while every other thread waits at the barrier holding nothing. Nothing
//! reallocates the state arrays during a run, so the raw views stay valid.

use super::clock::{PhaseClock, BOOKKEEPING, FORCES, INTEGRATE, PHASES, TRACTIONS, WAIT};
use super::plan::{ForcePlan, FPM_ITEM};
use super::team::{share, wait_until, Shared, SpinBarrier, Team, TwoEndedCounter};
use crate::bonds::LANES;
use crate::error::{PeriError, Result};
use crate::fpm::FpmOperator;
use crate::loads::Motion;
use crate::pd::{KernelMode, SliceKernel};
use crate::simulation::Simulation;
use crate::step::verlet::{drift_into_next, RangeViews};
use crate::step::{MasslessMotion, Solved};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// A claim takes 1 / (CLAIM_PARTS * threads) of the chunks left (`TwoEndedCounter::claim`).
const CLAIM_PARTS: usize = 2;
/// What thread 0 computes in phase 2 and hands to phase 3.
#[derive(Default)]
struct Phase2<const D: usize> {
    scratch: Vec<f64>,
    traction_work: f64,
    /// The iterations of the traction solve, or its error if it did not converge: phase 3
    /// counts them, or ends the run with the error.
    traction_iterations: Option<usize>,
    traction_error: Option<PeriError>,
    /// The massless displacements just solved for: the next step's `massless_old`, kept here
    /// so that phase 3 swaps them in instead of reading them back.
    massless_new: Vec<[f64; D]>,
    /// The massless nodes' velocities and drifts from the last solve, in `massless` order
    /// (`Solved::motion`); empty when there was none.
    motion: MasslessMotion<D>,
}

/// The right-hand side of the traction solve, filled in two parts at once (phase 2): thread 1
/// builds the rows of the massless nodes before `split` (the groups in the front part of the
/// body, whose displacements thread 1 has just written and holds in its cache), thread 0 the
/// rest, and thread 0 solves once the front rows are in: reading those displacements from the
/// other core would cost thread 0 more than the solve itself. Whichever thread gets to the front
/// part first takes it (`front`): thread 0 never waits for a thread 1 that is late out of the
/// barrier, only for one that is filling the rows.
struct TractionRhs<'a> {
    rows: Shared<f64>,
    split: AtomicUsize,
    /// FRONT_FREE, FRONT_TAKEN (by the thread filling it), or FRONT_DONE (thread 1 filled it).
    front: std::sync::atomic::AtomicU8,
    /// Poisoned when a thread failed: thread 0 then stops waiting for the front rows.
    barrier: &'a SpinBarrier,
}

impl TractionRhs<'_> {
    /// Groups before `split` go to thread 1 (none with one thread, or where prescribed
    /// displacements, set by thread 0 in phase 2, could be among the rows' known dofs).
    fn set_split<const D: usize>(&self, sim: &Simulation<D>, threads: usize, drift_split: usize) {
        let split = match &sim.body.fpm {
            Some(op)
                if threads > 1
                    && sim
                        .body
                        .prescribed
                        .iter()
                        .all(|p| matches!(p.motion, Motion::Velocity(_))) =>
            {
                op.traction_groups_before(drift_split)
            }
            _ => 0,
        };
        self.split.store(split, Ordering::Relaxed);
        self.front.store(FRONT_FREE, Ordering::Relaxed);
    }

    /// Take the front part if no thread has: true if the caller is to fill it.
    fn take_front(&self) -> bool {
        self.split.load(Ordering::Relaxed) > 0
            && self
                .front
                .compare_exchange(
                    FRONT_FREE,
                    FRONT_TAKEN,
                    Ordering::Acquire,
                    Ordering::Relaxed,
                )
                .is_ok()
    }

    /// The front rows at the displacements `u` of the new time t.
    ///
    /// # Safety
    /// The buffer holds every row; the other thread writes only rows past the split meanwhile
    /// (the caller took the front part).
    unsafe fn fill<const D: usize>(&self, op: &FpmOperator<D>, u: &[Vec<f64>], t: f64) {
        let split = self.split.load(Ordering::Relaxed);
        let rows = op.traction_rows(0..split);
        let part = std::slice::from_raw_parts_mut(self.rows.0.add(rows.start), rows.len());
        op.traction_rhs(u, t, 0..split, part);
    }

    /// Thread 1, first thing in phase 2.
    ///
    /// # Safety
    /// As for `fill`.
    unsafe fn fill_front<const D: usize>(&self, op: &FpmOperator<D>, u: &[Vec<f64>], t: f64) {
        if self.take_front() {
            self.fill(op, u, t);
            self.front.store(FRONT_DONE, Ordering::Release);
        }
    }

    /// Thread 0, after its own rows: the front rows too if thread 1 has not started them, or
    /// wait for thread 1 to finish them; false if a thread failed meanwhile.
    ///
    /// # Safety
    /// As for `fill`.
    unsafe fn front_rows_in<const D: usize>(
        &self,
        op: &FpmOperator<D>,
        u: &[Vec<f64>],
        t: f64,
    ) -> bool {
        if self.take_front() {
            self.fill(op, u, t);
        } else if self.split.load(Ordering::Relaxed) > 0 {
            wait_until(|| {
                self.front.load(Ordering::Acquire) == FRONT_DONE || self.barrier.is_poisoned()
            });
        }
        !self.barrier.is_poisoned()
    }
}

impl TractionRhs<'_> {
    /// Thread 0: the rows past the split at the displacements of the new time, then the front
    /// rows (`front_rows_in`); the whole right-hand side, or None if a thread failed meanwhile.
    ///
    /// # Safety
    /// As for `fill`.
    unsafe fn fill_back_and_wait<const D: usize>(&self, sim: &Simulation<D>) -> Option<&[f64]> {
        let op = sim
            .body
            .fpm
            .as_ref()
            .expect("a traction solve needs an FPM operator");
        let t = sim.state.time + sim.body.dt;
        let (split, groups) = (self.split.load(Ordering::Relaxed), op.traction_groups());
        let back = op.traction_rows(split..groups);
        let rows = std::slice::from_raw_parts_mut(self.rows.0.add(back.start), back.len());
        op.traction_rhs(&sim.state.u, t, split..groups, rows);
        if !self.front_rows_in(op, &sim.state.u, t) {
            return None;
        }
        Some(std::slice::from_raw_parts(self.rows.0, back.end))
    }
}

const FRONT_FREE: u8 = 0;
const FRONT_TAKEN: u8 = 1;
const FRONT_DONE: u8 = 2;

impl<const D: usize> Simulation<D> {
    /// Advance `steps` steps with the whole pool (see the module doc).
    pub(crate) fn run_team(&mut self, steps: u64) -> Result<()> {
        if steps == 0 {
            return Ok(());
        }
        if self.exec.plan.is_none() {
            self.exec.plan = Some(ForcePlan::build(self, self.exec.pool.current_num_threads()));
        }
        self.ledger
            .history
            .reserve((steps / self.ledger.energy_every + 1) as usize);
        if self.exec.team.is_none() {
            let team = Team::new(self.exec.pool.current_num_threads()).map_err(|e| {
                PeriError::input(
                    "run.threads",
                    format!("cannot start the time-loop threads: {e}"),
                )
            })?;
            self.exec.team = Some(std::sync::Arc::new(team));
        }
        let team = self.exec.team.clone().expect("team started above");
        let threads = team.size();
        let barrier = SpinBarrier::new(threads);
        let counter = TwoEndedCounter::new(self.exec.plan.as_ref().map_or(0, |p| p.chunks()));
        // Where thread 0's drift starts (all of it on one thread).
        let drift_split = AtomicUsize::new(if threads > 1 {
            self.exec.drift_split.min(self.body.n)
        } else {
            0
        });
        let ready = AtomicBool::new(false);
        let finite = AtomicBool::new(true);
        let stop = AtomicBool::new(false);
        let error: Mutex<Option<PeriError>> = Mutex::new(None);
        let phase2 = Mutex::new(Phase2 {
            scratch: std::mem::take(&mut self.exec.traction_work),
            traction_work: 0.0,
            traction_iterations: None,
            traction_error: None,
            massless_new: Vec::new(),
            motion: MasslessMotion::default(),
        });
        // Sized once: massless nodes only leave the traction solve during a run.
        let mut rhs_rows = std::mem::take(&mut self.exec.traction_rhs);
        rhs_rows.resize(
            self.body
                .fpm
                .as_ref()
                .map_or(0, |op| op.massless_dofs().count()),
            0.0,
        );
        let traction_rhs = TractionRhs {
            rows: Shared(rhs_rows.as_mut_ptr()),
            split: AtomicUsize::new(0),
            front: std::sync::atomic::AtomicU8::new(FRONT_FREE),
            barrier: &barrier,
        };
        traction_rhs.set_split(self, threads, drift_split.load(Ordering::Relaxed));
        let kernel = self
            .body
            .pd
            .as_mut()
            .map(|(b, _)| SliceKernel::new(b, &mut self.state.f, &mut self.state.node_energy));
        // A pure-PD body: the even bands, a barrier, the odd bands (`crate::pairs`).
        let pairs = self.pair_kernel();
        let bands = self.body.pairs.as_ref().map_or(0, |p| p.bands());
        let even_bands = TwoEndedCounter::new(bands.div_ceil(2));
        let odd_bands = TwoEndedCounter::new(bands / 2);
        let has_prescribed = !self.body.prescribed.is_empty();
        // The next step's displacements go to a second buffer while this step's are read
        // (module doc); the padding dummies keep their (fixed) displacement in both.
        for d in 0..D {
            if self.exec.u_next[d].len() != self.state.u[d].len() {
                self.exec.u_next[d] = self.state.u[d].clone();
            } else {
                let n = self.body.n;
                let (cur, next) = (&self.state.u[d], &mut self.exec.u_next[d]);
                next[n..].copy_from_slice(&cur[n..]);
            }
        }
        let views = self.views();
        // The views with either buffer as the displacements of the step.
        let buffers = [
            views,
            RangeViews {
                u: std::array::from_fn(|d| self.exec.u_next[d].as_mut_ptr()),
                ..views
            },
        ];
        let buffers = &buffers;
        let force_out: [Shared<f64>; D] =
            std::array::from_fn(|d| Shared(self.state.f[d].as_mut_ptr()));
        let energy_out = Shared(self.state.node_energy.as_mut_ptr());
        let (n, dt, damping) = (self.body.n, self.body.dt, self.body.damping);
        self.begin_step(None);
        let sim = Shared(self as *mut Self);
        // Closures capture the wrappers, not their raw fields (which are not Sync).
        let (sim, energy_out, traction_rhs) = (&sim, &energy_out, &traction_rhs);
        let (pairs, even_bands, odd_bands) = (&pairs, &even_bands, &odd_bands);

        let phase_times = Mutex::new([0.0f64; PHASES]);
        let body = |t: usize| {
            // Thread 0 times its phases (a clock read per phase: tens of nanoseconds a step).
            let mut clock = PhaseClock::new(t == 0);
            // Items of the chunks taken that wait for the traction solve.
            let mut waiting_items: Vec<usize> = Vec::new();
            // Which buffer holds this step's displacements (the same on every thread).
            let mut parity = 0;
            for step in 0..steps {
                // After the first step, the drift of this step was done by the last one's items.
                let fused = step > 0;
                let views = buffers[parity];
                let next = buffers[1 - parity].u;
                if !fused {
                    // Phase 1: thread 0 drifts the nodes from where the two ends of the force
                    // phase met in the last step on, the others share the nodes before.
                    let split = drift_split.load(Ordering::Relaxed).min(n);
                    let mine = if t == 0 {
                        split..n
                    } else {
                        share(split, t - 1, threads - 1)
                    };
                    // SAFETY: the ranges partition the nodes; nobody else writes u, v meanwhile.
                    unsafe { views.kick_drift(dt, mine) };
                    clock.lap(INTEGRATE);
                    if !barrier.wait() {
                        return;
                    }
                    clock.lap(WAIT);
                }
                // Phase 2.
                if let Some(pk) = pairs {
                    // SAFETY: shared access only; writes go through raw views to disjoint entries.
                    let s = unsafe { &*sim.0 };
                    if t == 0 {
                        // SAFETY: the other threads wait for `ready` before reading any dof.
                        unsafe { s.prescribe(&views) };
                        ready.store(true, Ordering::Release);
                        clock.lap(TRACTIONS);
                    } else if has_prescribed {
                        wait_until(|| ready.load(Ordering::Acquire) || barrier.is_poisoned());
                    }
                    let mode = KernelMode {
                        break_bonds: true,
                        energy: s.ledger.energy_now,
                    };
                    let schedule = s.body.pairs.as_ref().expect("pair kernels have a schedule");
                    let k = [damping, dt];
                    let mut kick_ok = true;
                    // Fold the reactions of band b's nodes in (all in), then the second half
                    // kick and the next step's drift, in cache.
                    // SAFETY (for the callers): band b's nodes are this thread's in this round.
                    let mut kick_band = |b: usize| unsafe {
                        for sl in schedule.band_slices(b) {
                            pk.fold(sl, mode.energy);
                            let first = sl * LANES;
                            kick_ok &= if first + LANES <= n {
                                views.kick_and_drift_lanes(&next, k, !fused, first)
                            } else {
                                // The last slice's padding lanes are no nodes.
                                views.kick_and_drift_nodes(&next, k, !fused, first..n)
                            };
                        }
                    };
                    // SAFETY (both rounds): a claimed band is this thread's alone, and the bands
                    // of a round write disjoint entries (`crate::pairs`).
                    while let Some(claimed) = even_bands.claim(t == 0, CLAIM_PARTS * threads) {
                        for c in claimed {
                            unsafe { pk.band(&s.body.x, &s.state.u, 2 * c, mode) };
                            if c == 0 {
                                kick_band(0);
                            }
                        }
                    }
                    clock.lap(FORCES);
                    if !barrier.wait() {
                        return;
                    }
                    clock.lap(WAIT);
                    while let Some(claimed) = odd_bands.claim(t == 0, CLAIM_PARTS * threads) {
                        for c in claimed {
                            let b = 2 * c + 1;
                            unsafe { pk.band(&s.body.x, &s.state.u, b, mode) };
                            kick_band(b);
                            if b + 1 < bands {
                                kick_band(b + 1);
                            }
                        }
                    }
                    if !kick_ok {
                        finite.store(false, Ordering::Relaxed);
                    }
                    clock.lap(FORCES);
                } else {
                    // SAFETY: shared access only; writes go through raw views to disjoint entries.
                    let s = unsafe { &*sim.0 };
                    if t == 0 {
                        let mut p = phase2.lock().unwrap();
                        let p = &mut *p;
                        // SAFETY (both stages): no item that reads these dofs runs before
                        // `ready`; thread 1 fills only the front rows (`TractionRhs`).
                        unsafe { s.prescribe(&views) };
                        p.traction_work = 0.0;
                        if s.solves_tractions() {
                            let rhs = unsafe { traction_rhs.fill_back_and_wait(s) };
                            if let Some(rhs) = rhs {
                                let out = Solved {
                                    energy: energy_out.0,
                                    massless: &mut p.massless_new,
                                    motion: &mut p.motion,
                                };
                                match unsafe { s.solve_tractions(&views, rhs, &mut p.scratch, out) }
                                {
                                    Ok((work, iterations)) => {
                                        p.traction_work = work;
                                        p.traction_iterations = Some(iterations);
                                    }
                                    Err(e) => p.traction_error = Some(e),
                                }
                            }
                        } else {
                            p.massless_new.clear();
                            p.motion.clear();
                        }
                        ready.store(true, Ordering::Release);
                        clock.lap(TRACTIONS);
                    } else if t == 1 {
                        if let Some(op) = &s.body.fpm {
                            // SAFETY: see `TractionRhs::fill_front`.
                            unsafe { traction_rhs.fill_front(op, &s.state.u, s.state.time + dt) };
                        }
                    }
                    let plan = s
                        .exec
                        .plan
                        .as_ref()
                        .expect("force plan built before the run");
                    let mode = KernelMode {
                        break_bonds: true,
                        energy: s.ledger.energy_now,
                    };
                    // On checking steps, a bond slice's item also checks its front nodes for
                    // switching, at the displacements of the new time (the forces' own): its
                    // partners are in cache, and the work is shared as the forces are.
                    let front = s.switching_front();
                    let mut kick_ok = true;
                    // The acceleration and second half kick of the live lanes of slice sl
                    // (lane nodes in `lane_node`, live ones set in `live`; padding dummies
                    // beyond the real nodes are skipped).
                    // SAFETY (for the callers): the chunk owns those nodes in this phase.
                    let kick = |lane_node: &[u32], live: u8, sl: usize| unsafe {
                        let lanes = &lane_node[sl * LANES..(sl + 1) * LANES];
                        let first = lanes[0] as usize;
                        // The usual slice: 8 consecutive nodes, all live (a loop LLVM
                        // vectorises) or some (masked vector loads and stores: a slice on the
                        // edge of the PD zone, or with massless nodes). With the next step's
                        // first half kick and drift (into `next`).
                        let k = [damping, dt];
                        if first + LANES <= n && (0..LANES).all(|l| lanes[l] as usize == first + l)
                        {
                            if live == u8::MAX {
                                return views.kick_and_drift_lanes(&next, k, !fused, first);
                            }
                            if plan.groups_aligned {
                                return views
                                    .kick_and_drift_partial::<true>(&next, k, !fused, first, live);
                            }
                            return views
                                .kick_and_drift_partial::<false>(&next, k, !fused, first, live);
                        }
                        views.kick_and_drift_nodes(
                            &next,
                            k,
                            !fused,
                            (0..LANES)
                                .filter(move |&l| live & (1 << l) != 0)
                                .map(move |l| lanes[l] as usize)
                                .filter(move |&i| i < n),
                        )
                    };
                    // Forces of an item's nodes, then at once their acceleration and second
                    // half kick, while the nodes are in cache.
                    // SAFETY (for the callers): every item is in one chunk, claimed once; its
                    // active (PD) or live (FPM) lanes are nodes no other item writes.
                    let force = |e: usize| unsafe {
                        let item = plan.items[e];
                        let sl = (item & !FPM_ITEM) as usize;
                        if item & FPM_ITEM == 0 {
                            let b = &s.body.pd.as_ref().expect("PD items need a bond store").0;
                            let k = kernel.as_ref().expect("PD items need a bond store");
                            let real = plan.item_real[e];
                            if !s.pd_slice_forces(k, sl, real, mode, front, true) {
                                return true;
                            }
                            kick(&b.lane_node, b.lane_active[sl], sl)
                        } else {
                            let force: [*mut f64; D] = std::array::from_fn(|d| force_out[d].0);
                            if !s.fpm_slice_forces(sl, &force, energy_out.0, mode.energy) {
                                return true;
                            }
                            let rs = &s
                                .body
                                .fpm
                                .as_ref()
                                .expect("FPM items need an operator")
                                .row_slices;
                            kick(&rs.lane_node, rs.lane_live[sl], sl)
                        }
                    };
                    // Thread 0 takes chunks from the back, the others from the front.
                    waiting_items.clear();
                    let mut lowest = plan.chunks();
                    while let Some(claimed) = counter.claim(t == 0, CLAIM_PARTS * threads) {
                        lowest = lowest.min(claimed.start);
                        for c in claimed {
                            // Items put aside go first once the solve is in: the chunks still to
                            // claim then even out the threads' work (done after the last chunk,
                            // they were the front thread's alone, and the other waited for it).
                            if !waiting_items.is_empty() && ready.load(Ordering::Acquire) {
                                for &e in &waiting_items {
                                    kick_ok &= force(e);
                                }
                                waiting_items.clear();
                            }
                            for e in plan.chunk_start[c]..plan.chunk_start[c + 1] {
                                if plan.item_dependent[e] && !ready.load(Ordering::Acquire) {
                                    waiting_items.push(e);
                                } else {
                                    kick_ok &= force(e);
                                }
                            }
                        }
                    }
                    // Waits for the traction solve give up when a thread failed (the barrier
                    // is poisoned then: thread 0 may never set `ready`).
                    let solved = || {
                        wait_until(|| ready.load(Ordering::Acquire) || barrier.is_poisoned());
                        !barrier.is_poisoned()
                    };
                    if !waiting_items.is_empty() {
                        if !solved() {
                            return;
                        }
                        for &e in &waiting_items {
                            kick_ok &= force(e);
                        }
                    }
                    if t == 0 && threads > 1 {
                        drift_split.store(plan.chunk_node(lowest, n), Ordering::Relaxed);
                    }
                    if !kick_ok {
                        finite.store(false, Ordering::Relaxed);
                    }
                    clock.lap(FORCES);
                }
                if !barrier.wait() {
                    return;
                }
                clock.lap(WAIT);
                // Phase 3.
                if t == 0 {
                    // SAFETY: every other thread waits at the barrier and holds no reference.
                    let s = unsafe { &mut *sim.0 };
                    let (traction_work, traction_error) = {
                        let mut p = phase2.lock().unwrap();
                        if let Some(iterations) = p.traction_iterations.take() {
                            s.exec.traction_solves.record(iterations);
                        }
                        (p.traction_work, p.traction_error.take())
                    };
                    let more = step + 1 < steps;
                    if more {
                        // Nodes no item kicks drift as they are.
                        let plan = s
                            .exec
                            .plan
                            .as_ref()
                            .expect("force plan built before the run");
                        let nodes = plan.uncovered.iter().map(|&i| i as usize);
                        drift_into_next(
                            &mut s.exec.u_next,
                            &s.state.u,
                            &s.state.v,
                            &s.state.a,
                            s.body.dt,
                            nodes,
                        );
                    }
                    let switched = match traction_error {
                        Some(e) => Err(e),
                        None => s.commit_switches(&mut phase2.lock().unwrap().motion),
                    };
                    match switched
                        .and_then(|()| s.end_step(finite.load(Ordering::Relaxed), traction_work))
                    {
                        Ok(()) => {
                            if more {
                                // The bookkeeping changed a and v of these: drift them again.
                                s.drift_corrected_into_next();
                            }
                            s.begin_step(Some(&mut phase2.lock().unwrap().massless_new));
                            if more {
                                std::mem::swap(&mut s.state.u, &mut s.exec.u_next);
                            }
                        }
                        Err(e) => {
                            *error.lock().unwrap() = Some(e);
                            stop.store(true, Ordering::Relaxed);
                        }
                    }
                    counter.reset(s.exec.plan.as_ref().map_or(0, |p| p.chunks()));
                    even_bands.reset(bands.div_ceil(2));
                    odd_bands.reset(bands / 2);
                    traction_rhs.set_split(s, threads, drift_split.load(Ordering::Relaxed));
                    ready.store(false, Ordering::Relaxed);
                }
                clock.lap(BOOKKEEPING);
                let go_on = barrier.wait() && !stop.load(Ordering::Relaxed);
                clock.lap(WAIT);
                if !go_on {
                    break;
                }
                parity = 1 - parity;
            }
            if clock.on {
                *phase_times.lock().unwrap() = clock.seconds;
            }
        };
        let ok = team.run(&|t| {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| body(t)));
            if r.is_err() {
                barrier.poison();
            }
        });
        for (total, t) in self
            .exec
            .phase_seconds
            .iter_mut()
            .zip(phase_times.into_inner().unwrap_or_default())
        {
            *total += t;
        }
        if threads > 1 {
            self.exec.drift_split = drift_split.load(Ordering::Relaxed);
        }
        let mut p = phase2.into_inner().unwrap_or_default();
        self.write_massless_motion(&mut p.motion, false);
        self.exec.traction_rhs = rhs_rows;
        self.exec.traction_work = p.scratch;
        if !ok || barrier.is_poisoned() {
            return Err(PeriError::Diverged {
                step: self.state.step,
                time: self.state.time,
                what: "an engine thread failed (internal error; please report it)".into(),
            });
        }
        match error.into_inner().unwrap_or(None) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// The next step's half kick and drift, again, of the nodes whose a or v the bookkeeping
    /// at the end of the step changed (body loads, prescribed dofs).
    fn drift_corrected_into_next(&mut self) {
        let nodes = self
            .body
            .loads
            .iter()
            .flat_map(|l| l.nodes.iter())
            .chain(self.body.prescribed.iter().flat_map(|p| p.nodes.iter()))
            .map(|&i| i as usize);
        drift_into_next(
            &mut self.exec.u_next,
            &self.state.u,
            &self.state.v,
            &self.state.a,
            self.body.dt,
            nodes,
        );
    }
}
