//! The time loop, run by every thread of the team together (`crate::team`). One velocity-Verlet
//! step (SPEC 1.5, 3.5) in three phases, separated by barriers:
//!
//! 1. every thread: v += dt/2 a, u += dt v over its own node range (thread 0 from where the
//!    two ends of the last force phase met, the others before);
//! 2. thread 0 first sets the prescribed dofs and solves the traction conditions of the
//!    massless FPM boundary nodes, then claims force chunks from the back end of the body,
//!    while the others claim them from the front end (`ForcePlan`); an item of a chunk that
//!    reads those dofs waits for the solve. An item computes the forces of its nodes (PD bonds,
//!    breaking them, or FPM rows) and at once their a = f / rho - damping v and second half
//!    kick; on checking steps, a bond slice's item also checks its FPM front nodes for
//!    switching;
//! 3. thread 0: body loads and prescribed dofs, switches, work, energy sample and checks, and
//!    the bookkeeping of the next step.
//!
//! Phase 1 runs only in the first step of a call: after that, an item also does the next
//! step's first half kick and drift of its nodes while they are in cache, writing the new
//! displacements into a second buffer (`u_next`; this step's are still being read as
//! partners), and phase 3 swaps the buffers. Nodes whose a or v the bookkeeping changes (loads,
//! prescribed dofs) and nodes in no item drift again there. The operations are those of the
//! separate phases, in the same order: the bits do not change.
//!
//! Protocol: outside phase 3 the state is reached through raw views and shared references
//! taken inside a phase and dropped before its barrier; thread 0 holds the simulation mutably
//! only in phase 3, while every other thread waits at the barrier holding nothing. Nothing
//! reallocates the state arrays during a run, so the raw views stay valid.

use super::*;
use crate::integrate::RangeViews;
use crate::pd::SliceKernel;
use crate::team::{share, wait_until, Shared, SpinBarrier, Team, TwoEndedCounter};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// Force chunks per thread and step: enough that the threads finish together however the work
/// per chunk varies, few enough that a thread mostly works on neighbouring slices (their
/// partners share cache lines) and the claims cost nothing. On the shared 2-core machine
/// measured, 16 took 8 % (all-PD) and 14 % (Model II) less loop time than 8 on the 4242-node
/// grid (medians of 6 alternating pairs): a core that runs slow for a while holds up the
/// other for at most a smaller last chunk.
const CHUNKS_PER_THREAD: usize = 16;
/// A claim takes 1 / (CLAIM_PARTS * threads) of the chunks left (`TwoEndedCounter::claim`).
const CLAIM_PARTS: usize = 2;
/// Bounds on the slices per chunk (16 slices = 128 nodes, a few microseconds of work).
const MIN_SLICES_PER_CHUNK: usize = 16;
const MAX_SLICES_PER_CHUNK: usize = 512;

/// The next step's first half kick and drift of `nodes` into `next`, from u, v, a as they are
/// (the operations of `RangeViews::kick_drift`, without writing v).
fn drift_into_next<const D: usize>(
    next: &mut [Vec<f64>; D],
    u: &[Vec<f64>; D],
    v: &[Vec<f64>; D],
    a: &[Vec<f64>; D],
    dt: f64,
    nodes: impl Iterator<Item = usize> + Clone,
) {
    for d in 0..D {
        for i in nodes.clone() {
            next[d][i] = u[d][i] + dt * (v[d][i] + 0.5 * dt * a[d][i]);
        }
    }
}

/// The work of the items in cloud members of a row slice: a bond slot (8 bonds: a square
/// root and a division per bond) costs about four (1-thread profile of Model II on AMD Zen 3:
/// 17 ns per slot against 4.8 ns per member), and every item has a fixed part of about four
/// (the kick of its nodes). Chunks of equal work end at about the same time: at two, a chunk
/// of the PD zone took several times one of the FPM zone, and the threads, which meet in the
/// middle of the body where the crack runs, waited for each other about 10 us a step.
const BOND_SLOT_WORK: usize = 4;
const ITEM_WORK: usize = 4;

/// An FPM row slice among the plan's items (a bond slice otherwise).
const FPM_ITEM: u32 = 1 << 31;

/// How the force phase is cut into chunks: the bond slices with a PD lane (with switching,
/// also those that may get one) and the FPM row slices with a live row, in the order of their
/// first node, cut into runs of about equal work. Chunks are thus pieces of the body: thread 0
/// takes them from one end, the others from the other, and each thread's nodes stay about the
/// same from step to step, in its cache (also for the drift of the next step, which splits the
/// nodes where the two ends met). Claiming them in any order gives the same bits. Items that
/// read a massless or prescribed dof wait for thread 0's traction solve; a thread that meets
/// one before that puts it aside and comes back to it. The plan is built once per run; a switch
/// only changes the work of its items, and the chunks are cut anew as the PD zone grows
/// (`cut`).
#[derive(Debug, Clone)]
pub(super) struct ForcePlan {
    /// Bond slice s, or FPM row slice s | FPM_ITEM.
    items: Vec<u32>,
    /// Per item: whether it reads a massless or prescribed dof.
    item_dependent: Vec<bool>,
    /// Per item: its first node (the order of the items).
    item_node: Vec<u32>,
    /// Chunk c is items[chunk_start[c]..chunk_start[c + 1]].
    chunk_start: Vec<usize>,
    /// Per item: its real lanes (bond slices; u8::MAX for FPM row slices). An item with no
    /// active (bond) or live (FPM) lane among them is skipped.
    item_real: Vec<u8>,
    /// PD nodes when the plan was cut, and switches since: the chunks' work drifts as the PD
    /// zone grows, and the plan is cut anew when it grew by a tenth.
    pd_nodes: usize,
    switched_since: usize,
    /// Whether every item's lanes are the nodes of one group of 8 (first = 8g..8g+8, as bond and
    /// row slices are when every node has a slice lane). Chunks then hold whole groups, so the
    /// items that write a group's entries run on one thread, one after the other, and the kick
    /// of a partly live slice may write all 8 lanes back (`kick_and_drift_partial`). The other
    /// writers of those entries in phase 2 wait for nobody: the traction solve (massless and
    /// prescribed nodes) runs before `ready`, and an item with such a node among its lanes (live
    /// or not) waits for `ready` (`dependencies`); phase 3 runs alone.
    groups_aligned: bool,
    /// Nodes in no lane of the items (nodes without bonds): no item drifts them, phase 3
    /// does. The massless FPM boundary nodes are in no lane either; the traction solve drifts
    /// them. Every other node is in a PD or FPM lane of the plan until it is cut anew (a
    /// switch moves a node from its row lane to its bond lane).
    uncovered: Vec<u32>,
}

impl ForcePlan {
    fn build<const D: usize>(sim: &Simulation<D>, threads: usize) -> ForcePlan {
        let (slice_dependent, star_dependent) = Self::dependencies(sim);
        // (first node, item, dependent). With switching, the bond slices still without a PD
        // lane are items too, skipped while they stay so: a switch then needs no new plan.
        let dormant_too = sim.switching.is_some();
        let mut pd = Vec::new();
        let mut item_real = Vec::new();
        if let Some((b, _)) = &sim.pd {
            for s in 0..b.slices() {
                let real = (0..LANES)
                    .filter(|&l| (b.lane_node[s * LANES + l] as usize) < b.nodes)
                    .fold(0u8, |m, l| m | (1 << l));
                let active = b.lane_active[s] & real != 0;
                if !(active || dormant_too && real != 0) {
                    continue;
                }
                let first = b.lane_node[s * LANES];
                pd.push((first, s as u32, slice_dependent[s]));
                item_real.push((s as u32, real));
            }
        }
        let mut fpm = Vec::new();
        if let Some(op) = &sim.fpm {
            let rs = &op.row_slices;
            for s in (0..rs.slices()).filter(|&s| rs.slice_live(s)) {
                let first = rs.lane_node[s * LANES];
                fpm.push((first, s as u32 | FPM_ITEM, star_dependent[s]));
            }
        }
        // Both kinds of slices come in node order already: merge them, and sort only if that
        // order did not hold.
        let mut keyed: Vec<(u32, u32, bool)> = Vec::with_capacity(pd.len() + fpm.len());
        let (mut a, mut b) = (pd.into_iter().peekable(), fpm.into_iter().peekable());
        while let (Some(p), Some(f)) = (a.peek(), b.peek()) {
            keyed.push(
                if (p.0, p.1) <= (f.0, f.1) {
                    a.next()
                } else {
                    b.next()
                }
                .unwrap(),
            );
        }
        keyed.extend(a.chain(b));
        if !keyed.is_sorted_by_key(|&(node, item, ..)| (node, item)) {
            keyed.sort_unstable_by_key(|&(node, item, ..)| (node, item));
        }
        let mut real_of = vec![0u8; sim.pd.as_ref().map_or(0, |(b, _)| b.slices())];
        for (sl, real) in item_real {
            real_of[sl as usize] = real;
        }
        let mut covered = vec![false; sim.n];
        let mut groups_aligned = true;
        for &(first, item, ..) in &keyed {
            let sl = (item & !FPM_ITEM) as usize;
            let (lane_node, live) = if item & FPM_ITEM == 0 {
                let b = &sim.pd.as_ref().expect("bond items need a bond store").0;
                (&b.lane_node, b.lane_active[sl] & real_of[sl])
            } else {
                let rs = &sim
                    .fpm
                    .as_ref()
                    .expect("row items need an operator")
                    .row_slices;
                (&rs.lane_node, rs.lane_live[sl])
            };
            for l in (0..LANES).filter(|&l| live & (1 << l) != 0) {
                if let Some(c) = covered.get_mut(lane_node[sl * LANES + l] as usize) {
                    *c = true;
                }
            }
            // Every real lane, live or not, in the group of the item's first node.
            groups_aligned &= (first as usize).is_multiple_of(LANES)
                && lane_node[sl * LANES..(sl + 1) * LANES]
                    .iter()
                    .all(|&i| i as usize >= sim.n || i / LANES as u32 == first / LANES as u32);
        }
        let mut plan = ForcePlan {
            // The massless nodes drift with the traction solve (`after_drift`).
            uncovered: (0..sim.n as u32)
                .filter(|&i| !covered[i as usize] && !sim.massless[i as usize])
                .collect(),
            item_real: keyed
                .iter()
                .map(|k| {
                    if k.1 & FPM_ITEM == 0 {
                        real_of[k.1 as usize]
                    } else {
                        u8::MAX
                    }
                })
                .collect(),
            groups_aligned,
            pd_nodes: 0,
            switched_since: 0,
            items: keyed.iter().map(|k| k.1).collect(),
            item_dependent: keyed.iter().map(|k| k.2).collect(),
            item_node: keyed.iter().map(|k| k.0).collect(),
            chunk_start: Vec::new(),
        };
        plan.cut(sim, threads);
        plan
    }

    /// Cut the items into chunks of about equal work at the present kinds of the nodes (see
    /// `BOND_SLOT_WORK`); a slice without an active or live lane is skipped at about the cost
    /// of one cloud member. A switch changes only the work of the items (every bond slice that
    /// may get a PD lane is an item already), so the PD zone's growth needs only this, not a
    /// new plan.
    fn cut<const D: usize>(&mut self, sim: &Simulation<D>, threads: usize) {
        let work: Vec<usize> = (0..self.items.len())
            .map(|e| {
                let sl = (self.items[e] & !FPM_ITEM) as usize;
                if self.items[e] & FPM_ITEM == 0 {
                    let b = &sim.pd.as_ref().expect("bond items need a bond store").0;
                    let active = b.lane_active[sl] & self.item_real[e];
                    if active == 0 {
                        return 1;
                    }
                    // The bond loop of a slice whose PD lanes sit in one half runs on that half
                    // where F64x8 is two registers (`crate::pd`).
                    let slots = b.slice_width[sl] as usize * BOND_SLOT_WORK;
                    ITEM_WORK
                        + match crate::simd::half_of(active) {
                            Some(_) => slots / 2,
                            None => slots,
                        }
                } else {
                    let op = sim.fpm.as_ref().expect("row items need an operator");
                    let rs = &op.row_slices;
                    if rs.lane_live[sl] != 0 {
                        ITEM_WORK + rs.slice_width[sl] as usize
                    } else {
                        1
                    }
                }
            })
            .collect();
        let total: usize = work.iter().sum();
        let per_chunk = (total / (CHUNKS_PER_THREAD * threads)).max(1);
        // A chunk ends only where the 8-node group of the items changes: a bond slice and the
        // row slice of the same nodes then go to one thread (see `groups_aligned`).
        let group = |e: usize| self.item_node.get(e).map(|&i| i as usize / LANES);
        let mut chunk_start = vec![0];
        let (mut acc, mut items_in) = (0, 0);
        for (e, w) in work.iter().enumerate() {
            acc += w;
            items_in += 1;
            if ((acc >= per_chunk && items_in >= MIN_SLICES_PER_CHUNK)
                || items_in >= MAX_SLICES_PER_CHUNK)
                && group(e + 1) != group(e)
            {
                chunk_start.push(e + 1);
                acc = 0;
                items_in = 0;
            }
        }
        if *chunk_start.last().unwrap() != self.items.len() {
            chunk_start.push(self.items.len());
        }
        self.chunk_start = chunk_start;
        self.pd_nodes = sim.is_fpm[..sim.n].iter().filter(|&&f| !f).count();
        self.switched_since = 0;
    }

    /// Count `switched` more PD nodes; true when the chunks should be cut anew.
    fn outgrown(&mut self, switched: usize) -> bool {
        self.switched_since += switched;
        self.switched_since * 10 > self.pd_nodes.max(64 * LANES)
    }

    fn chunks(&self) -> usize {
        self.chunk_start.len() - 1
    }

    /// The first node of chunk c (n past the last).
    fn chunk_node(&self, c: usize, n: usize) -> usize {
        self.item_node
            .get(self.chunk_start[c])
            .map_or(n, |&i| i as usize)
    }

    /// Which slices and FPM rows read a massless or prescribed dof (fixed for the run).
    fn dependencies<const D: usize>(sim: &Simulation<D>) -> (Vec<bool>, Vec<bool>) {
        let mut touched = sim.massless.clone();
        for p in &sim.prescribed {
            for &i in &p.nodes {
                touched[i as usize] = true;
            }
        }
        touched.resize(sim.padded(), false);
        let slices = sim.pd.as_ref().map_or_else(Vec::new, |(b, _)| {
            (0..b.slices())
                .map(|s| {
                    let lanes = &b.lane_node[s * LANES..(s + 1) * LANES];
                    let bonds = &b.partner[b.slice_start[s]..b.slice_start[s + 1]];
                    lanes.iter().chain(bonds).any(|&j| touched[j as usize])
                })
                .collect()
        });
        let stars = sim.fpm.as_ref().map_or_else(Vec::new, |op| {
            let rs = &op.row_slices;
            (0..rs.slices())
                .map(|s| {
                    let lanes = &rs.lane_node[s * LANES..(s + 1) * LANES];
                    let members = &rs.member[rs.slice_start[s]..rs.slice_start[s + 1]];
                    lanes.iter().chain(members).any(|&j| touched[j as usize])
                })
                .collect()
        });
        (slices, stars)
    }
}

/// Where thread 0's time goes (`Simulation::phase_seconds`).
pub const PHASES: usize = 5;
pub const PHASE_NAMES: [&str; PHASES] =
    ["integrate", "tractions", "forces", "bookkeeping", "waiting"];
const INTEGRATE: usize = 0;
const TRACTIONS: usize = 1;
const FORCES: usize = 2;
const BOOKKEEPING: usize = 3;
const WAIT: usize = 4;

struct PhaseClock {
    on: bool,
    last: std::time::Instant,
    seconds: [f64; PHASES],
}

impl PhaseClock {
    fn new(on: bool) -> Self {
        PhaseClock {
            on,
            last: std::time::Instant::now(),
            seconds: [0.0; PHASES],
        }
    }
    #[inline]
    fn lap(&mut self, phase: usize) {
        if self.on {
            let now = std::time::Instant::now();
            self.seconds[phase] += (now - self.last).as_secs_f64();
            self.last = now;
        }
    }
}

/// What thread 0 computes in phase 2 and hands to phase 3.
#[derive(Default)]
struct Phase2 {
    scratch: Vec<f64>,
    traction_work: f64,
    /// The massless displacements just solved for: the next step's `massless_old`, kept here
    /// so that phase 3 swaps them in instead of reading them back.
    massless_new: Vec<[f64; 2]>,
    /// The massless nodes' velocities and drifts from the last solve, in `massless` order
    /// (`Solved::motion`); empty when there was none.
    motion: MasslessMotion,
}

/// Velocities v = (u - u_old) / dt and drifts u + dt v of the massless nodes after a traction
/// solve, in the order of `FpmOperator::massless`. Nothing reads them during a step (a
/// massless node has no kinetic energy, and the next solve replaces the drift), so they stay
/// packed, and v and `u_next` get them only when a massless node switches to PD or the run
/// returns: written every step, the stores to the boundary nodes' scattered cache lines took
/// longer than the rest of the traction phase's bookkeeping.
#[derive(Default)]
struct MasslessMotion {
    v: Vec<[f64; 2]>,
    drift: Vec<[f64; 2]>,
}

/// Where the traction solve leaves what it found besides the massless displacements.
struct Solved<'a> {
    /// Strain-energy densities (written on energy-sampling steps).
    energy: *mut f64,
    /// The massless displacements solved for (`Phase2::massless_new`).
    massless: &'a mut Vec<[f64; 2]>,
    /// Their velocities and drifts (`Phase2::motion`).
    motion: &'a mut MasslessMotion,
}

/// The right-hand side of the traction solve, filled in two parts at once (phase 2): thread 1
/// builds the rows of the massless nodes before `split` (the groups in the front part of the
/// body, whose displacements thread 1 has just written and holds in its cache), thread 0 the
/// rest, and thread 0 solves once the front rows are in. Reading those displacements from the
/// other core cost thread 0 more than the LU solve itself. Whichever thread gets to the front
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
        let split = match &sim.fpm {
            Some(op)
                if threads > 1
                    && sim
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
    unsafe fn fill(&self, op: &FpmOperator, u: &[Vec<f64>], t: f64) {
        let split = self.split.load(Ordering::Relaxed);
        let rows = op.traction_rows(0..split);
        let part = std::slice::from_raw_parts_mut(self.rows.0.add(rows.start), rows.len());
        op.traction_rhs(u, t, 0..split, part);
    }

    /// Thread 1, first thing in phase 2.
    ///
    /// # Safety
    /// As for `fill`.
    unsafe fn fill_front(&self, op: &FpmOperator, u: &[Vec<f64>], t: f64) {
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
    unsafe fn front_rows_in(&self, op: &FpmOperator, u: &[Vec<f64>], t: f64) -> bool {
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

const FRONT_FREE: u8 = 0;
const FRONT_TAKEN: u8 = 1;
const FRONT_DONE: u8 = 2;

impl<const D: usize> Simulation<D> {
    /// Advance `steps` steps with the whole pool (see the module doc).
    pub(super) fn run_team(&mut self, steps: u64) -> Result<()> {
        if steps == 0 {
            return Ok(());
        }
        if self.plan.is_none() {
            self.plan = Some(ForcePlan::build(self, self.pool.current_num_threads()));
        }
        self.history
            .reserve((steps / self.energy_every + 1) as usize);
        if self.team.is_none() {
            let team = Team::new(self.pool.current_num_threads()).map_err(|e| {
                PeriError::input(
                    "run.threads",
                    format!("cannot start the time-loop threads: {e}"),
                )
            })?;
            self.team = Some(std::sync::Arc::new(team));
        }
        let team = self.team.clone().expect("team started above");
        let threads = team.size();
        let barrier = SpinBarrier::new(threads);
        let counter = TwoEndedCounter::new(self.plan.as_ref().map_or(0, |p| p.chunks()));
        // Where thread 0's drift starts (all of it on one thread).
        let drift_split = AtomicUsize::new(if threads > 1 {
            self.drift_split.min(self.n)
        } else {
            0
        });
        let ready = AtomicBool::new(false);
        let finite = AtomicBool::new(true);
        let stop = AtomicBool::new(false);
        let error: Mutex<Option<PeriError>> = Mutex::new(None);
        let phase2 = Mutex::new(Phase2 {
            scratch: std::mem::take(&mut self.traction_work),
            traction_work: 0.0,
            massless_new: Vec::new(),
            motion: MasslessMotion::default(),
        });
        // Sized once: massless nodes only leave the traction solve during a run.
        let mut rhs_rows = std::mem::take(&mut self.traction_rhs);
        rhs_rows.resize(
            self.fpm.as_ref().map_or(0, |op| op.massless_dofs().count()),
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
            .pd
            .as_mut()
            .map(|(b, _)| SliceKernel::new(b, &mut self.f, &mut self.node_energy));
        // The next step's displacements go to a second buffer while this step's are read
        // (module doc); the padding dummies keep their (fixed) displacement in both.
        for d in 0..D {
            if self.u_next[d].len() != self.u[d].len() {
                self.u_next[d] = self.u[d].clone();
            } else {
                let n = self.n;
                let (cur, next) = (&self.u[d], &mut self.u_next[d]);
                next[n..].copy_from_slice(&cur[n..]);
            }
        }
        let views = RangeViews::<D> {
            u: std::array::from_fn(|d| self.u[d].as_mut_ptr()),
            v: std::array::from_fn(|d| self.v[d].as_mut_ptr()),
            a: std::array::from_fn(|d| self.a[d].as_mut_ptr()),
            f: std::array::from_fn(|d| self.f[d].as_ptr()),
        };
        // The views with either buffer as the displacements of the step.
        let buffers = [
            views,
            RangeViews {
                u: std::array::from_fn(|d| self.u_next[d].as_mut_ptr()),
                ..views
            },
        ];
        let buffers = &buffers;
        let force_out: [Shared<f64>; D] = std::array::from_fn(|d| Shared(self.f[d].as_mut_ptr()));
        let energy_out = Shared(self.node_energy.as_mut_ptr());
        let (n, dt, inv_rho, damping) = (self.n, self.dt, 1.0 / self.density, self.damping);
        // A massless node's acceleration is 0, and nothing writes it during the run (no item
        // owns the node, and no body load acts on it): the traction solve need not.
        if let Some(op) = &self.fpm {
            for &i in &op.massless {
                for d in 0..D {
                    self.a[d][i as usize] = 0.0;
                }
            }
        }
        self.begin_step(None);
        let sim = Shared(self as *mut Self);
        // Closures capture the wrappers, not their raw fields (which are not Sync).
        let (sim, energy_out, traction_rhs) = (&sim, &energy_out, &traction_rhs);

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
                {
                    // SAFETY: shared access only; writes go through raw views to disjoint entries.
                    let s = unsafe { &*sim.0 };
                    if t == 0 {
                        let mut p = phase2.lock().unwrap();
                        let p = &mut *p;
                        let out = Solved {
                            energy: energy_out.0,
                            massless: &mut p.massless_new,
                            motion: &mut p.motion,
                        };
                        p.traction_work =
                            unsafe { s.after_drift(&views, traction_rhs, &mut p.scratch, out) };
                        ready.store(true, Ordering::Release);
                        clock.lap(TRACTIONS);
                    } else if t == 1 {
                        if let Some(op) = &s.fpm {
                            // SAFETY: see `TractionRhs::fill_front`.
                            unsafe { traction_rhs.fill_front(op, &s.u, s.time + dt) };
                        }
                    }
                    let plan = s.plan.as_ref().expect("force plan built before the run");
                    let mode = KernelMode {
                        break_bonds: true,
                        energy: s.energy_now,
                    };
                    // On checking steps, a bond slice's item also checks its front nodes for
                    // switching, at the displacements of the new time (the forces' own): its
                    // partners are in cache, and the work is shared as the forces are.
                    let front = s.switching.as_ref().filter(|sw| {
                        (s.step + 1).is_multiple_of(sw.setup.check_every) && sw.front_len() > 0
                    });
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
                        let k = [inv_rho, damping, dt];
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
                            let b = &s.pd.as_ref().expect("PD items need a bond store").0;
                            let k = kernel.as_ref().expect("PD items need a bond store");
                            let active = b.lane_active[sl] & plan.item_real[e] != 0;
                            // A slice with PD lanes checks its front lanes in its bond loop
                            // where it can (the same bits), the others separately.
                            let mut fused = false;
                            if let Some(sw) = front.filter(|_| active) {
                                if let Some((limit, lanes)) = sw.fused_check(sl) {
                                    let hits =
                                        k.stencil_slice_checked(&s.u, sl, mode, limit, lanes);
                                    if let Some(hits) = hits {
                                        sw.record_hits(sl, hits);
                                        fused = true;
                                    }
                                }
                            }
                            if !fused {
                                if let Some(sw) = front {
                                    sw.check_slice(b, &s.x, &s.u, sl);
                                }
                                if !active {
                                    return true;
                                }
                                k.slice_in_mode(&s.x, &s.u, sl, mode);
                            }
                            kick(&b.lane_node, b.lane_active[sl], sl)
                        } else {
                            let op = s.fpm.as_ref().expect("FPM items need an operator");
                            let rs = &op.row_slices;
                            if rs.lane_live[sl] == 0 {
                                return true;
                            }
                            rs.apply_slice(&s.u, force_out[0].0, force_out[1 % D].0, sl);
                            if mode.energy {
                                op.energy_slice(&s.u, energy_out.0, sl);
                            }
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
                    let traction_work = phase2.lock().unwrap().traction_work;
                    let more = step + 1 < steps;
                    if more {
                        // Nodes no item kicks drift as they are.
                        let plan = s.plan.as_ref().expect("force plan built before the run");
                        let nodes = plan.uncovered.iter().map(|&i| i as usize);
                        drift_into_next(&mut s.u_next, &s.u, &s.v, &s.a, s.dt, nodes);
                    }
                    let switched = s.commit_switches(&mut phase2.lock().unwrap().motion);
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
                                std::mem::swap(&mut s.u, &mut s.u_next);
                            }
                        }
                        Err(e) => {
                            *error.lock().unwrap() = Some(e);
                            stop.store(true, Ordering::Relaxed);
                        }
                    }
                    counter.reset(s.plan.as_ref().map_or(0, |p| p.chunks()));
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
            .phase_seconds
            .iter_mut()
            .zip(phase_times.into_inner().unwrap_or_default())
        {
            *total += t;
        }
        if threads > 1 {
            self.drift_split = drift_split.load(Ordering::Relaxed);
        }
        let mut p = phase2.into_inner().unwrap_or_default();
        self.write_massless_motion(&mut p.motion, false);
        self.traction_rhs = rhs_rows;
        self.traction_work = p.scratch;
        if !ok || barrier.is_poisoned() {
            return Err(PeriError::Diverged {
                step: self.step,
                time: self.time,
                what: "an engine thread failed (internal error; please report it)".into(),
            });
        }
        match error.into_inner().unwrap_or(None) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Phase 3: switch the nodes the front check and the bond loop asked for, and cut the
    /// force phase anew when the kinds changed.
    /// `motion`: the massless nodes' motion of this step, which v and the next step's
    /// displacements get before a massless node switches.
    fn commit_switches(&mut self, motion: &mut MasslessMotion) -> Result<()> {
        let (Some(sw), Some((store, _))) = (&mut self.switching, &mut self.pd) else {
            return Ok(());
        };
        let new = sw.commit(store, &self.x, &self.u)?;
        if !new.is_empty() {
            if new.iter().any(|&i| self.massless[i]) {
                self.write_massless_motion(motion, true);
            }
            self.apply_switches(&new)?;
        }
        Ok(())
    }

    /// Write the packed motion of the massless nodes (`MasslessMotion`) to v and, with
    /// `drift`, to the next step's displacements (phase 3, before the buffers swap), and
    /// empty it: the massless set must not have changed since the solve that computed it.
    fn write_massless_motion(&mut self, motion: &mut MasslessMotion, drift: bool) {
        let Some(op) = &self.fpm else { return };
        if motion.v.is_empty() {
            return;
        }
        debug_assert_eq!(motion.v.len(), op.massless.len());
        for ((&i, v), d) in op.massless.iter().zip(&motion.v).zip(&motion.drift) {
            let i = i as usize;
            for c in 0..2 {
                self.v[c][i] = v[c];
                if drift {
                    self.u_next[c][i] = d[c];
                }
            }
        }
        motion.v.clear();
        motion.drift.clear();
    }

    /// What turning the FPM nodes `new` into PD nodes means outside the bond store: their
    /// rows are dropped, and boundary nodes leave the traction solve for the PD loading (their
    /// faces' tractions become the PD body force t / h_f on them, SPEC 4.1; they get the mass
    /// of their full cell; their work counts with the body loads from now on). The force
    /// chunks are cut anew when the PD zone has grown by a tenth.
    pub(super) fn apply_switches(&mut self, new: &[usize]) -> Result<()> {
        let op = self.fpm.as_mut().expect("switching needs an FPM operator");
        for &i in new {
            self.is_fpm[i] = false;
            op.drop_row(self.star_of[i] as usize);
        }
        let released: Vec<u32> = new
            .iter()
            .filter(|&&i| self.massless[i])
            .map(|&i| i as u32)
            .collect();
        if !released.is_empty() {
            op.release_massless(self.n, &released)?;
            for &i in &released {
                let i = i as usize;
                self.massless[i] = false;
                self.volume[i] = self.full_volume[i];
                for f in op
                    .faces
                    .iter()
                    .filter(|f| f.node as usize == i && f.traction != [0.0, 0.0])
                {
                    self.loads.push(BodyLoad {
                        nodes: vec![i as u32],
                        value: std::array::from_fn(|d| {
                            if d < 2 {
                                f.traction[d] / f.spacing
                            } else {
                                0.0
                            }
                        }),
                        amplitude: f.amplitude,
                    });
                }
            }
            self.loaded_faces = op.loaded_massless_faces();
            self.massless_old.resize(op.massless.len(), [0.0; 2]);
            // Fewer massless dofs now: an item that read one of them may no longer need to
            // wait for the traction solve, but waiting stays correct, and recomputing the
            // dependencies (every bond) at each release cost milliseconds. A released node
            // drifts with its bond slice's item from now on; one without a bond lane would
            // drift in phase 3 (switching gives every node a family, so none so far).
            let store = &self.pd.as_ref().expect("switching needs a bond store").0;
            if let Some(plan) = self.plan.as_mut() {
                plan.uncovered.extend(
                    released
                        .iter()
                        .filter(|&&i| store.lane_of[i as usize] == u32::MAX),
                );
            }
        }
        // Every bond slice that may get a PD lane is in the plan already (dormant), and a row
        // slice whose last row died is skipped: the chunks are cut anew only when the PD zone
        // has grown enough to unbalance them.
        if let Some(mut plan) = self.plan.take() {
            if plan.outgrown(new.len()) {
                plan.cut(self, self.pool.current_num_threads());
            }
            self.plan = Some(plan);
        }
        Ok(())
    }

    /// Bookkeeping before a step that needs the state at its start: the work of the body loads
    /// over the step (trapezoidal in the amplitude, exact for a step load), the prescribed and
    /// massless displacements, and whether the step samples the energy.
    /// `drift_into_next` for the nodes whose a or v the bookkeeping of the step changed (body
    /// loads, prescribed dofs).
    fn drift_corrected_into_next(&mut self) {
        let nodes = self
            .loads
            .iter()
            .flat_map(|l| l.nodes.iter())
            .chain(self.prescribed.iter().flat_map(|p| p.nodes.iter()))
            .map(|&i| i as usize);
        drift_into_next(&mut self.u_next, &self.u, &self.v, &self.a, self.dt, nodes);
    }

    /// `solved`: the massless displacements after this step's traction solve, if phase 2 kept
    /// them (`Phase2::massless_new`); they are the ones at the next step's start unless nodes
    /// left the massless set since.
    fn begin_step(&mut self, solved: Option<&mut Vec<[f64; 2]>>) {
        let (dt, t0) = (self.dt, self.time);
        let mut work = 0.0;
        for l in &self.loads {
            let amp = 0.5 * (l.amplitude.at(t0) + l.amplitude.at(t0 + dt));
            for &i in &l.nodes {
                let i = i as usize;
                let du: f64 = (0..D)
                    .map(|d| l.value[d] * dt * (self.v[d][i] + 0.5 * dt * self.a[d][i]))
                    .sum();
                work += amp * du * self.volume[i];
            }
        }
        self.step_work = work;
        for (p, old) in self.prescribed.iter().zip(self.presc_old.iter_mut()) {
            for (o, &i) in old.iter_mut().zip(&p.nodes) {
                *o = self.u[p.component][i as usize];
            }
        }
        if let Some(op) = &self.fpm {
            match solved {
                Some(new) if new.len() == op.massless.len() && !new.is_empty() => {
                    std::mem::swap(&mut self.massless_old, new);
                }
                _ => {
                    for (k, &i) in op.massless.iter().enumerate() {
                        self.massless_old[k] = [self.u[0][i as usize], self.u[1 % D][i as usize]];
                    }
                }
            }
        }
        self.energy_now = (self.step + 1).is_multiple_of(self.energy_every);
    }

    /// Phase 2, thread 0: prescribed dofs at the new time, then the massless FPM boundary dofs
    /// from the traction conditions; returns the work of the tractions over the step,
    /// t . du over each face's area 2 V / h_f. The massless nodes then also drift into the
    /// next step's displacements (a = 0: they move at the velocity of the step) and, on an
    /// energy-sampling step, get their strain energy; the displacements solved for are left in
    /// `out.massless` (empty when there was no solve).
    ///
    /// # Safety
    /// Writes u and v of prescribed and massless nodes through `views`; no force chunk that
    /// reads them may run before this returns (the plan's dependent chunks wait for it).
    /// `parts` holds every row of the traction conditions; thread 1 fills the front ones
    /// meanwhile.
    unsafe fn after_drift(
        &self,
        views: &RangeViews<D>,
        parts: &TractionRhs,
        scratch: &mut Vec<f64>,
        out: Solved,
    ) -> f64 {
        let solved = out.massless;
        solved.clear();
        out.motion.v.clear();
        out.motion.drift.clear();
        for p in &self.prescribed {
            for &i in &p.nodes {
                let i = i as usize;
                match p.motion {
                    Motion::Displacement(val) => {
                        *views.u[p.component].add(i) = val;
                        *views.v[p.component].add(i) = 0.0;
                    }
                    Motion::Velocity(val) => *views.v[p.component].add(i) = val,
                }
            }
        }
        let Some(op) = &self.fpm else { return 0.0 };
        let (t0, dt) = (self.time, self.dt);
        let groups = op.traction_groups();
        if op.massless.is_empty() || groups == 0 {
            return 0.0;
        }
        // Thread 1 fills the rows before the split (`TractionRhs`), this thread the rest.
        let split = parts.split.load(Ordering::Relaxed);
        let back = op.traction_rows(split..groups);
        op.traction_rhs(
            &self.u,
            t0 + dt,
            split..groups,
            std::slice::from_raw_parts_mut(parts.rows.0.add(back.start), back.len()),
        );
        if !parts.front_rows_in(op, &self.u, t0 + dt) {
            return 0.0;
        }
        let rhs = std::slice::from_raw_parts(parts.rows.0, back.end);
        op.solve_traction_rhs_into(rhs, scratch, |dof, val| {
            *views.u[dof & 1].add(dof >> 1) = val;
        });
        // v = (u - u_old) / dt and the drift of `drift_into_next` with a = 0 (massless: a first
        // half kick leaves v as it is; `run_team` zeroed their a, which nothing else writes),
        // so the node moves at v; the next solve replaces that guess unless the node switches
        // to PD meanwhile. Over packed arrays (the divisions vectorise), kept there
        // (`MasslessMotion`).
        let old = &self.massless_old;
        let nm = op.massless.len();
        solved.resize(nm, [0.0; 2]);
        for (s, &i) in solved.iter_mut().zip(&op.massless) {
            *s = [*views.u[0].add(i as usize), *views.u[1].add(i as usize)];
        }
        let MasslessMotion { v, drift } = out.motion;
        v.extend(
            solved
                .iter()
                .zip(old)
                .map(|(u, o)| [(u[0] - o[0]) / dt, (u[1] - o[1]) / dt]),
        );
        drift.extend(solved.iter().zip(v.iter()).map(|(u, v)| {
            std::array::from_fn::<f64, 2, _>(|c| u[c] + dt * (v[c] + 0.5 * dt * 0.0))
        }));
        if self.energy_now {
            op.massless_energy(&self.u, out.energy);
        }
        let mut work = 0.0;
        for &(fi, k) in &self.loaded_faces {
            let f = &op.faces[fi as usize];
            let amp = 0.5 * (f.amplitude.at(t0) + f.amplitude.at(t0 + dt));
            let area = 2.0 * self.volume[f.node as usize] / f.spacing;
            let (u, o) = (solved[k as usize], old[k as usize]);
            for c in 0..2 {
                work += amp * f.traction[c] * (u[c] - o[c]) * area;
            }
        }
        work
    }

    /// Phase 3: body loads and prescribed dofs on top of the element-wise kick, the work of the
    /// step, and the checks of an energy-sampling step.
    fn end_step(&mut self, finite: bool, traction_work: f64) -> Result<()> {
        let dt = self.dt;
        self.time += dt;
        self.step += 1;
        let inv_rho = 1.0 / self.density;
        for l in &self.loads {
            let amp = l.amplitude.at(self.time) * inv_rho;
            for &i in &l.nodes {
                for d in 0..D {
                    let da = amp * l.value[d];
                    self.a[d][i as usize] += da;
                    self.v[d][i as usize] += 0.5 * dt * da;
                }
            }
        }
        // Prescribed dofs: reaction -(f + b), zero acceleration; the work of the reactions is
        // trapezoidal over the step.
        std::mem::swap(&mut self.reaction, &mut self.reaction_old);
        let mut work = self.step_work + traction_work;
        for (k, p) in self.prescribed.iter().enumerate() {
            for (m, &i) in p.nodes.iter().enumerate() {
                let i = i as usize;
                self.reaction[k][m] = -self.a[p.component][i] * self.density;
                self.a[p.component][i] = 0.0;
                let du = self.u[p.component][i] - self.presc_old[k][m];
                work += 0.5 * (self.reaction_old[k][m] + self.reaction[k][m]) * du * self.volume[i];
            }
        }
        self.external_work += work;
        self.apply_prescribed();
        if !finite {
            return Err(PeriError::Diverged {
                step: self.step,
                time: self.time,
                what: "a velocity became NaN or infinite".into(),
            });
        }
        if self.energy_now {
            // Only a raised flag can leave a count (switching lowers it with the counts).
            if let Some((bonds, _)) = self.pd.as_ref().filter(|(b, _)| b.any_broke_to_fpm.get()) {
                if let Some(i) = bonds.broken_to_fpm[..self.n].iter().position(|&c| c > 0) {
                    return Err(PeriError::CrackReachedFpm {
                        step: self.step,
                        time: self.time,
                        position: (0..D).map(|d| self.x[d][i]).collect(),
                    });
                }
            }
            let s = self.sample();
            self.history.push(s);
            let budget = self.initial_energy + self.external_work.abs();
            if s.kinetic + s.elastic > 10.0 * budget + 1e-300
                || !(s.kinetic + s.elastic).is_finite()
            {
                return Err(PeriError::Diverged {
                    step: self.step,
                    time: self.time,
                    what: format!(
                        "kinetic + elastic energy {:.3e} J exceeds ten times the energy put in ({:.3e} J)",
                        s.kinetic + s.elastic,
                        budget
                    ),
                });
            }
        }
        Ok(())
    }
}
