//! The time loop, run by every thread of the team together (`crate::team`). One velocity-Verlet
//! step (SPEC 1.5, 3.5) in three phases, separated by barriers:
//!
//! 1. every thread: v += dt/2 a, u += dt v over its own node range;
//! 2. thread 0 first sets the prescribed dofs and solves the traction conditions of the
//!    massless FPM boundary nodes, while the others already claim force chunks that need
//!    neither (PD slices and FPM rows away from those nodes); then everybody claims the rest.
//!    A chunk computes the forces of its nodes (PD bonds, breaking them, or FPM rows) and at
//!    once their a = f / rho - damping v and second half kick. Then, on checking steps, the
//!    front of FPM nodes is checked for switching;
//! 3. thread 0: body loads and prescribed dofs, switches, work, energy sample and checks, and
//!    the bookkeeping of the next step.
//!
//! Protocol: outside phase 3 the state is reached through raw views and shared references
//! taken inside a phase and dropped before its barrier; thread 0 holds the simulation mutably
//! only in phase 3, while every other thread waits at the barrier holding nothing. Nothing
//! reallocates the state arrays during a run, so the raw views stay valid.

use super::*;
use crate::integrate::RangeViews;
use crate::pd::SliceKernel;
use crate::team::{share, wait_until, ChunkCounter, Shared, SpinBarrier, Team};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// Force chunks per thread and step: enough that the threads finish together however the work
/// per chunk varies, few enough that a thread mostly works on neighbouring slices (their
/// partners share cache lines) and the claims cost nothing.
const CHUNKS_PER_THREAD: usize = 8;
/// Bounds on the slices per chunk (16 slices = 128 nodes, a few microseconds of work).
const MIN_SLICES_PER_CHUNK: usize = 16;
const MAX_SLICES_PER_CHUNK: usize = 512;

/// FPM front nodes per switching-check chunk.
const FRONT_PER_CHUNK: usize = 64;

#[derive(Debug, Clone)]
enum Chunk {
    /// A range of `ForcePlan::pd_slices`.
    Pd(std::ops::Range<usize>),
    /// A range of `ForcePlan::fpm_slices`.
    Fpm(std::ops::Range<usize>),
}

/// How the force phase is cut into chunks: first the PD slices and FPM rows that read no
/// massless or prescribed dof (they may run while thread 0 solves the tractions), then the
/// rest. Only slices with a PD lane and live FPM rows take part, and the dependencies are kept,
/// so rebuilding after a switch is cheap.
#[derive(Debug, Clone)]
pub(super) struct ForcePlan {
    pd_slices: Vec<u32>,
    fpm_slices: Vec<u32>,
    chunks: Vec<Chunk>,
    first_dependent: usize,
    /// Per bond slice and per FPM row slice: whether it reads a massless or prescribed dof.
    slice_dependent: Vec<bool>,
    star_dependent: Vec<bool>,
}

impl ForcePlan {
    fn build<const D: usize>(
        sim: &Simulation<D>,
        old: Option<ForcePlan>,
        threads: usize,
    ) -> ForcePlan {
        let (slice_dependent, star_dependent) = match old {
            Some(p) => (p.slice_dependent, p.star_dependent),
            None => Self::dependencies(sim),
        };
        let (mut pd_free, mut pd_dep) = (Vec::new(), Vec::new());
        if let Some((b, _)) = &sim.pd {
            for s in (0..b.slices()).filter(|&s| b.slice_active(s)) {
                if slice_dependent[s] {
                    &mut pd_dep
                } else {
                    &mut pd_free
                }
                .push(s as u32);
            }
        }
        let (mut fpm_free, mut fpm_dep) = (Vec::new(), Vec::new());
        if let Some(op) = &sim.fpm {
            let rs = &op.row_slices;
            for s in (0..rs.slices()).filter(|&s| rs.slice_live(s)) {
                if star_dependent[s] {
                    &mut fpm_dep
                } else {
                    &mut fpm_free
                }
                .push(s as u32);
            }
        }
        let mut chunks = Vec::new();
        let cut = |from: usize, to: usize, per: usize, pd: bool, chunks: &mut Vec<Chunk>| {
            let mut k = from;
            while k < to {
                let e = (k + per).min(to);
                chunks.push(if pd {
                    Chunk::Pd(k..e)
                } else {
                    Chunk::Fpm(k..e)
                });
                k = e;
            }
        };
        let (np, nf) = (pd_free.len(), fpm_free.len());
        let per_chunk = |slices: usize| {
            (slices / (CHUNKS_PER_THREAD * threads))
                .clamp(MIN_SLICES_PER_CHUNK, MAX_SLICES_PER_CHUNK)
        };
        let (pd_chunk, fpm_chunk) = (per_chunk(np + pd_dep.len()), per_chunk(nf + fpm_dep.len()));
        cut(0, np, pd_chunk, true, &mut chunks);
        cut(0, nf, fpm_chunk, false, &mut chunks);
        let first_dependent = chunks.len();
        cut(np, np + pd_dep.len(), pd_chunk, true, &mut chunks);
        cut(nf, nf + fpm_dep.len(), fpm_chunk, false, &mut chunks);
        pd_free.extend(pd_dep);
        fpm_free.extend(fpm_dep);
        ForcePlan {
            pd_slices: pd_free,
            fpm_slices: fpm_free,
            chunks,
            first_dependent,
            slice_dependent,
            star_dependent,
        }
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
pub const PHASES: usize = 6;
pub const PHASE_NAMES: [&str; PHASES] = [
    "integrate",
    "tractions",
    "forces",
    "switch_check",
    "bookkeeping",
    "waiting",
];
const INTEGRATE: usize = 0;
const TRACTIONS: usize = 1;
const FORCES: usize = 2;
const SWITCH_CHECK: usize = 3;
const BOOKKEEPING: usize = 4;
const WAIT: usize = 5;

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
    rhs: Vec<f64>,
    scratch: Vec<f64>,
    traction_work: f64,
}

impl<const D: usize> Simulation<D> {
    /// Advance `steps` steps with the whole pool (see the module doc).
    pub(super) fn run_team(&mut self, steps: u64) -> Result<()> {
        if steps == 0 {
            return Ok(());
        }
        if self.plan.is_none() {
            self.plan = Some(ForcePlan::build(
                self,
                None,
                self.pool.current_num_threads(),
            ));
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
        let counter = ChunkCounter::default();
        let front_counter = ChunkCounter::default();
        let ready = AtomicBool::new(false);
        let finite = AtomicBool::new(true);
        let stop = AtomicBool::new(false);
        let error: Mutex<Option<PeriError>> = Mutex::new(None);
        let phase2 = Mutex::new(Phase2 {
            rhs: std::mem::take(&mut self.traction_rhs),
            scratch: std::mem::take(&mut self.traction_work),
            traction_work: 0.0,
        });
        let kernel = self
            .pd
            .as_mut()
            .map(|(b, _)| SliceKernel::new(b, &mut self.f, &mut self.node_energy));
        let views = RangeViews::<D> {
            u: std::array::from_fn(|d| self.u[d].as_mut_ptr()),
            v: std::array::from_fn(|d| self.v[d].as_mut_ptr()),
            a: std::array::from_fn(|d| self.a[d].as_mut_ptr()),
            f: std::array::from_fn(|d| self.f[d].as_ptr()),
        };
        let force_out: [Shared<f64>; D] = std::array::from_fn(|d| Shared(self.f[d].as_mut_ptr()));
        let energy_out = Shared(self.node_energy.as_mut_ptr());
        let (n, dt, inv_rho, damping) = (self.n, self.dt, 1.0 / self.density, self.damping);
        self.begin_step();
        let sim = Shared(self as *mut Self);
        // Closures capture the wrappers, not their raw fields (which are not Sync).
        let (sim, energy_out) = (&sim, &energy_out);

        let phase_times = Mutex::new([0.0f64; PHASES]);
        let body = |t: usize| {
            // Thread 0 times its phases (a clock read per phase: tens of nanoseconds a step).
            let mut clock = PhaseClock::new(t == 0);
            for _ in 0..steps {
                // Phase 1.
                // SAFETY: each thread owns its node share; nobody else writes u, v meanwhile.
                unsafe { views.kick_drift(dt, share(n, t, threads)) };
                clock.lap(INTEGRATE);
                if !barrier.wait() {
                    return;
                }
                clock.lap(WAIT);
                // Phase 2.
                {
                    // SAFETY: shared access only; writes go through raw views to disjoint entries.
                    let s = unsafe { &*sim.0 };
                    if t == 0 {
                        let mut p = phase2.lock().unwrap();
                        let p = &mut *p;
                        p.traction_work =
                            unsafe { s.after_drift(&views, &mut p.rhs, &mut p.scratch) };
                        ready.store(true, Ordering::Release);
                        clock.lap(TRACTIONS);
                    }
                    let plan = s.plan.as_ref().expect("force plan built before the run");
                    let mode = KernelMode {
                        break_bonds: true,
                        energy: s.energy_now,
                    };
                    let mut kick_ok = true;
                    // The acceleration and second half kick of the live lanes of slice sl
                    // (lane nodes in `lane_node`, live ones set in `live`; padding dummies
                    // beyond the real nodes are skipped).
                    // SAFETY (for the callers): the chunk owns those nodes in this phase.
                    let kick = |lane_node: &[u32], live: u8, sl: usize| unsafe {
                        let lanes = &lane_node[sl * LANES..(sl + 1) * LANES];
                        let first = lanes[0] as usize;
                        // The usual slice: 8 live consecutive nodes, a loop LLVM vectorises.
                        if live == u8::MAX
                            && first + LANES <= n
                            && (0..LANES).all(|l| lanes[l] as usize == first + l)
                        {
                            return views.accelerate_kick_lanes(inv_rho, damping, dt, first);
                        }
                        views.accelerate_kick_nodes(
                            inv_rho,
                            damping,
                            dt,
                            (0..LANES)
                                .filter(move |&l| live & (1 << l) != 0)
                                .map(move |l| lanes[l] as usize)
                                .filter(move |&i| i < n),
                        )
                    };
                    loop {
                        let c = counter.claim();
                        let Some(chunk) = plan.chunks.get(c) else {
                            break;
                        };
                        if c >= plan.first_dependent {
                            wait_until(|| ready.load(Ordering::Acquire));
                        }
                        // Forces of the chunk's nodes, then at once their acceleration and
                        // second half kick, while the nodes are in cache.
                        match chunk {
                            Chunk::Pd(r) => {
                                let k = kernel.as_ref().expect("PD chunks need a bond store");
                                let b = &s.pd.as_ref().expect("PD chunks need a bond store").0;
                                for &sl in &plan.pd_slices[r.clone()] {
                                    let sl = sl as usize;
                                    // SAFETY: every slice is in one chunk, claimed once; its
                                    // active lanes are PD nodes no other chunk writes.
                                    unsafe {
                                        k.slice_in_mode(&s.x, &s.u, sl, mode);
                                        kick_ok &= kick(&b.lane_node, b.lane_active[sl], sl);
                                    }
                                }
                            }
                            Chunk::Fpm(r) => {
                                let op = s.fpm.as_ref().expect("FPM chunks need an operator");
                                let rs = &op.row_slices;
                                // SAFETY: every row slice is in one chunk, claimed once; its live
                                // lanes are FPM nodes no other chunk writes.
                                unsafe {
                                    for &sl in &plan.fpm_slices[r.clone()] {
                                        let sl = sl as usize;
                                        rs.apply_slice(
                                            &s.u,
                                            force_out[0].0,
                                            force_out[1 % D].0,
                                            sl,
                                        );
                                        if mode.energy {
                                            op.energy_slice(&s.u, energy_out.0, sl);
                                        }
                                        kick_ok &= kick(&rs.lane_node, rs.lane_live[sl], sl);
                                    }
                                }
                            }
                        }
                    }
                    if !kick_ok {
                        finite.store(false, Ordering::Relaxed);
                    }
                    clock.lap(FORCES);
                    // Switching check of the front, at the displacement of the new time (it
                    // reads massless dofs too, so after the traction solve).
                    let due = s
                        .switching
                        .as_ref()
                        .is_some_and(|sw| (s.step + 1).is_multiple_of(sw.setup.check_every));
                    if let (true, Some(sw), Some((store, _))) = (due, &s.switching, &s.pd) {
                        wait_until(|| ready.load(Ordering::Acquire));
                        loop {
                            let c = front_counter.claim() * FRONT_PER_CHUNK;
                            if c >= sw.front_len() {
                                break;
                            }
                            sw.check(
                                store,
                                &s.x,
                                &s.u,
                                c..(c + FRONT_PER_CHUNK).min(sw.front_len()),
                            );
                        }
                    }
                }
                clock.lap(SWITCH_CHECK);
                if !barrier.wait() {
                    return;
                }
                clock.lap(WAIT);
                // Phase 3.
                if t == 0 {
                    // SAFETY: every other thread waits at the barrier and holds no reference.
                    let s = unsafe { &mut *sim.0 };
                    let traction_work = phase2.lock().unwrap().traction_work;
                    let switched = s.commit_switches();
                    match switched
                        .and_then(|()| s.end_step(finite.load(Ordering::Relaxed), traction_work))
                    {
                        Ok(()) => s.begin_step(),
                        Err(e) => {
                            *error.lock().unwrap() = Some(e);
                            stop.store(true, Ordering::Relaxed);
                        }
                    }
                    counter.reset();
                    front_counter.reset();
                    ready.store(false, Ordering::Relaxed);
                }
                clock.lap(BOOKKEEPING);
                let go_on = barrier.wait() && !stop.load(Ordering::Relaxed);
                clock.lap(WAIT);
                if !go_on {
                    break;
                }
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
        let p = phase2.into_inner().unwrap_or_default();
        self.traction_rhs = p.rhs;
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
    fn commit_switches(&mut self) -> Result<()> {
        let (Some(sw), Some((store, _))) = (&mut self.switching, &mut self.pd) else {
            return Ok(());
        };
        let new = sw.commit(store, &self.x, &self.u)?;
        if !new.is_empty() {
            self.apply_switches(&new)?;
        }
        Ok(())
    }

    /// What turning the FPM nodes `new` into PD nodes means outside the bond store: their
    /// rows are dropped, and boundary nodes leave the traction solve for the PD loading (their
    /// faces' tractions become the PD body force t / h_f on them, SPEC 4.1; they get the mass
    /// of their full cell; their work counts with the body loads from now on). The force
    /// chunks are cut anew.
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
        let old = if released.is_empty() {
            // The chunks change only if a bond slice had no PD lane before: a row slice whose
            // last row died computes nothing harmful until the next rebuild.
            if self.plan.is_some() && !self.wakes_a_bond_slice(new) {
                return Ok(());
            }
            self.plan.take()
        } else {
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
            self.face_massless = op.face_massless_index();
            self.massless_old.resize(op.massless.len(), [0.0; 2]);
            None // the dependencies on massless dofs changed: computed afresh
        };
        self.plan = Some(ForcePlan::build(self, old, self.pool.current_num_threads()));
        Ok(())
    }

    /// Whether some bond slice's PD lanes are all among `new` (it was silent before).
    fn wakes_a_bond_slice(&self, new: &[usize]) -> bool {
        let Some((b, _)) = &self.pd else { return false };
        let mut by_slice: Vec<(usize, u8)> = new
            .iter()
            .map(|&i| {
                let lane = b.lane_of[i] as usize;
                (lane / LANES, 1u8 << (lane % LANES))
            })
            .collect();
        by_slice.sort_unstable();
        by_slice.chunk_by(|a, c| a.0 == c.0).any(|group| {
            let s = group[0].0;
            let fresh = group.iter().fold(0u8, |m, &(_, bit)| m | bit);
            let real = (0..LANES)
                .filter(|&l| (b.lane_node[s * LANES + l] as usize) < b.nodes)
                .fold(0u8, |m, l| m | (1 << l));
            b.lane_active[s] & real & !fresh == 0
        })
    }

    /// Bookkeeping before a step that needs the state at its start: the work of the body loads
    /// over the step (trapezoidal in the amplitude, exact for a step load), the prescribed and
    /// massless displacements, and whether the step samples the energy.
    fn begin_step(&mut self) {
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
            for (k, &i) in op.massless.iter().enumerate() {
                self.massless_old[k] = [self.u[0][i as usize], self.u[1 % D][i as usize]];
            }
        }
        self.energy_now = (self.step + 1).is_multiple_of(self.energy_every);
    }

    /// Phase 2, thread 0: prescribed dofs at the new time, then the massless FPM boundary dofs
    /// from the traction conditions; returns the work of the tractions over the step,
    /// t . du over each face's area 2 V / h_f.
    ///
    /// # Safety
    /// Writes u and v of prescribed and massless nodes through `views`; no force chunk that
    /// reads them may run before this returns (the plan's dependent chunks wait for it).
    unsafe fn after_drift(
        &self,
        views: &RangeViews<D>,
        rhs: &mut Vec<f64>,
        scratch: &mut Vec<f64>,
    ) -> f64 {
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
        if op.massless.is_empty() || !op.solve_tractions(&self.u, t0 + dt, rhs, scratch) {
            return 0.0;
        }
        for (dof, val) in op.massless_dofs().zip(rhs.iter()) {
            *views.u[dof & 1].add(dof >> 1) = *val;
        }
        let old = &self.massless_old;
        for (k, &i) in op.massless.iter().enumerate() {
            for c in 0..2 {
                let i = i as usize;
                *views.v[c].add(i) = (*views.u[c].add(i) - old[k][c]) / dt;
            }
        }
        let mut work = 0.0;
        for (f, &k) in op.faces.iter().zip(&self.face_massless) {
            if k != u32::MAX {
                let amp = 0.5 * (f.amplitude.at(t0) + f.amplitude.at(t0 + dt));
                let area = 2.0 * self.volume[f.node as usize] / f.spacing;
                for c in 0..2 {
                    work += amp
                        * f.traction[c]
                        * (*views.u[c].add(f.node as usize) - old[k as usize][c])
                        * area;
                }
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
            if let Some((bonds, _)) = &self.pd {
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
