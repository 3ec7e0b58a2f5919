//! A team of threads that runs the time loop together (SPMD), as OpenMP codes do: every thread
//! of the team enters the loop once per `Simulation::run` call (`Team::run`) and the phases of a
//! step are separated by a spinning barrier. On a small body a step takes a few tens of
//! microseconds, less than the time a parked thread needs to wake up, so handing out one
//! parallel region per phase would leave the second core mostly asleep; the team instead keeps
//! every thread hot through the whole run.
//!
//! The team's threads live as long as the body: the caller of `Team::run` is thread 0, and
//! the others wait for the next job spinning for a couple of milliseconds before they park.
//! Between two `run` calls the Python driver spends a millisecond or two on crack tips; a
//! rayon worker would be asleep by then, and waking a parked thread can cost more than the
//! steps of a short call.
//!
//! Work inside a phase is either a fixed node range per thread (element-wise loops) or chunks
//! claimed from a shared counter (the force loop, whose cost per node varies). Every node's
//! result is computed by exactly one chunk with the same arithmetic, so results do not depend
//! on the thread count or on which thread claimed what.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};

/// How long a waiting thread busy-waits before it starts yielding its core: longer than the
/// usual wait inside a step, short enough that a thread sharing its core with the one it waits
/// for (an oversubscribed or busy machine) hands the core over quickly. The cost of a `pause`
/// differs between processors by an order of magnitude, so the budget is in time, not in rounds.
const SPIN_TIME: std::time::Duration = std::time::Duration::from_micros(30);

/// Wait until `done()` holds: spin first, then yield.
#[inline]
pub fn wait_until(mut done: impl FnMut() -> bool) {
    if done() {
        return;
    }
    let start = std::time::Instant::now();
    let mut rounds = 0u32;
    let mut spinning = true;
    while !done() {
        if spinning {
            std::hint::spin_loop();
            rounds += 1;
            // Reading the clock costs about as much as a few pauses: every 32 rounds is enough.
            spinning = !rounds.is_multiple_of(32) || start.elapsed() < SPIN_TIME;
        } else {
            std::thread::yield_now();
        }
    }
}

/// A reusable barrier for `size` threads that can be poisoned: a thread that fails (panics)
/// poisons it, and every wait then returns false instead of hanging.
pub struct SpinBarrier {
    size: usize,
    arrived: AtomicUsize,
    generation: AtomicUsize,
    poisoned: AtomicBool,
}

impl SpinBarrier {
    pub fn new(size: usize) -> Self {
        SpinBarrier {
            size,
            arrived: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            poisoned: AtomicBool::new(false),
        }
    }

    /// Block until all threads arrived; false if the barrier is poisoned.
    pub fn wait(&self) -> bool {
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.size {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.store(generation + 1, Ordering::Release);
        } else {
            wait_until(|| {
                self.generation.load(Ordering::Acquire) != generation
                    || self.poisoned.load(Ordering::Relaxed)
            });
        }
        !self.poisoned.load(Ordering::Acquire)
    }

    pub fn poison(&self) {
        self.poisoned.store(true, Ordering::Release);
    }

    pub fn is_poisoned(&self) -> bool {
        self.poisoned.load(Ordering::Acquire)
    }
}

/// Chunk indices 0..len handed out from both ends: one thread takes them from the back, the
/// others from the front, until they meet. Each thread then gets about the same chunks from
/// step to step (their nodes stay in its cache), and the back-end thread, which solved the
/// tractions first, starts with the chunks that waited for them.
///
/// A claim takes a share of what is left (guided self-scheduling): many small chunks even the
/// threads out at the end of a phase, while a thread claims only a few times per phase. Every
/// claim moves the counter's cache line between the cores, so claims should be few.
pub struct TwoEndedCounter(AtomicU64);

impl TwoEndedCounter {
    pub fn new(len: usize) -> Self {
        TwoEndedCounter(AtomicU64::new(Self::pack(0, len)))
    }
    fn pack(front: usize, back: usize) -> u64 {
        front as u64 | ((back as u64) << 32)
    }
    /// The next chunks from the front (from the back if `back`): 1 / `parts` of those left,
    /// at least one; None when all are taken.
    pub fn claim(&self, back: bool, parts: usize) -> Option<std::ops::Range<usize>> {
        let mut cur = self.0.load(Ordering::Relaxed);
        loop {
            let (front, end) = ((cur & u32::MAX as u64) as usize, (cur >> 32) as usize);
            if front >= end {
                return None;
            }
            let take = ((end - front) / parts.max(1)).max(1);
            let (next, got) = if back {
                (Self::pack(front, end - take), end - take..end)
            } else {
                (Self::pack(front + take, end), front..front + take)
            };
            match self
                .0
                .compare_exchange_weak(cur, next, Ordering::Relaxed, Ordering::Relaxed)
            {
                Ok(_) => return Some(got),
                Err(now) => cur = now,
            }
        }
    }
    pub fn reset(&self, len: usize) {
        self.0.store(Self::pack(0, len), Ordering::Relaxed);
    }
}

/// The contiguous share of `0..n` of thread `t` of `threads`.
pub fn share(n: usize, t: usize, threads: usize) -> std::ops::Range<usize> {
    let per = n.div_ceil(threads);
    (t * per).min(n)..((t + 1) * per).min(n)
}

/// A pointer the team shares; what may be done through it is decided by the phase protocol
/// documented where it is used.
pub struct Shared<T>(pub *mut T);
unsafe impl<T> Sync for Shared<T> {}
unsafe impl<T> Send for Shared<T> {}

/// How long an idle team thread keeps polling for the next job before it parks.
const IDLE_POLL: std::time::Duration = std::time::Duration::from_millis(3);

/// The job of one `Team::run` call, with its lifetime erased (run waits for every thread to
/// finish it before returning, so the borrow it carries outlives its use).
type Job = *const (dyn Fn(usize) + Sync);

/// A `Slot::cpus` entry of a thread whose CPU is not known.
const NO_CPU: usize = usize::MAX;

struct Slot {
    job: std::cell::UnsafeCell<Option<Job>>,
    generation: AtomicUsize,
    finished: AtomicUsize,
    shutdown: AtomicBool,
    lock: Mutex<()>,
    wake: Condvar,
    /// The CPU each thread last started a job on (`NO_CPU` if unknown): see `placement`.
    cpus: Box<[AtomicUsize]>,
    /// Workers blocked on `wake` (between jobs, after `IDLE_POLL`).
    parked: AtomicUsize,
}
// SAFETY: `job` is written by the caller only while no worker reads it (between jobs, before
// the generation is bumped with Release) and read by workers after they saw the new generation
// (Acquire).
unsafe impl Sync for Slot {}
unsafe impl Send for Slot {}

/// A fixed team of threads for the time loop (see the module doc).
pub struct Team {
    size: usize,
    slot: Arc<Slot>,
    workers: Vec<std::thread::JoinHandle<()>>,
}

impl Team {
    /// A team of `size` threads: the caller and size - 1 workers.
    pub fn new(size: usize) -> std::io::Result<Self> {
        let slot = Arc::new(Slot {
            job: std::cell::UnsafeCell::new(None),
            generation: AtomicUsize::new(0),
            finished: AtomicUsize::new(0),
            shutdown: AtomicBool::new(false),
            lock: Mutex::new(()),
            wake: Condvar::new(),
            cpus: (0..size.max(1)).map(|_| AtomicUsize::new(NO_CPU)).collect(),
            parked: AtomicUsize::new(0),
        });
        let mut workers = Vec::new();
        for index in 1..size.max(1) {
            let slot = slot.clone();
            workers.push(
                std::thread::Builder::new()
                    .name(format!("peripoint-team-{index}"))
                    .spawn(move || worker(&slot, index))?,
            );
        }
        Ok(Team {
            size: size.max(1),
            slot,
            workers,
        })
    }

    pub fn size(&self) -> usize {
        self.size
    }

    /// Run `job(t)` on every thread t of the team (t = 0 on the caller) and wait for all.
    /// The job must not panic across threads' barriers; a panic inside it is caught per thread
    /// and reported as false.
    pub fn run(&self, job: &(dyn Fn(usize) + Sync)) -> bool {
        let ok = AtomicBool::new(true);
        let guarded = |t: usize| {
            if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job(t))).is_err() {
                ok.store(false, Ordering::Relaxed);
            }
        };
        let guarded: &(dyn Fn(usize) + Sync) = &guarded;
        let slot = &*self.slot;
        // SAFETY: no worker reads the job between jobs; the lifetime is erased only until every
        // worker reported finishing below.
        unsafe {
            *slot.job.get() = Some(std::mem::transmute::<&(dyn Fn(usize) + Sync), Job>(guarded));
        }
        slot.finished.store(0, Ordering::Relaxed);
        slot.cpus[0].store(
            super::placement::current_cpu().unwrap_or(NO_CPU),
            Ordering::Relaxed,
        );
        {
            let _g = slot.lock.lock().unwrap_or_else(|e| e.into_inner());
            slot.generation.fetch_add(1, Ordering::Release);
            slot.wake.notify_all();
        }
        guarded(0);
        let others = self.size - 1;
        wait_until(|| slot.finished.load(Ordering::Acquire) == others);
        unsafe { *slot.job.get() = None };
        ok.into_inner()
    }
}

fn worker(slot: &Slot, index: usize) {
    let mut seen = 0;
    loop {
        // Poll for the next job for a while, then park.
        let start = std::time::Instant::now();
        let mut rounds = 0u32;
        loop {
            if slot.generation.load(Ordering::Acquire) != seen {
                break;
            }
            rounds += 1;
            if rounds < 1 << 10 {
                std::hint::spin_loop();
            } else if start.elapsed() < IDLE_POLL {
                std::thread::yield_now();
            } else {
                let mut g = slot.lock.lock().unwrap_or_else(|e| e.into_inner());
                slot.parked.fetch_add(1, Ordering::Relaxed);
                while slot.generation.load(Ordering::Acquire) == seen {
                    g = slot.wake.wait(g).unwrap_or_else(|e| e.into_inner());
                }
                slot.parked.fetch_sub(1, Ordering::Relaxed);
                break;
            }
        }
        seen = slot.generation.load(Ordering::Acquire);
        if slot.shutdown.load(Ordering::Acquire) {
            return;
        }
        // SAFETY: the caller set the job before bumping the generation and keeps it alive until
        // this worker reports finishing.
        if let Some(job) = unsafe { *slot.job.get() } {
            keep_apart(&slot.cpus, index);
            unsafe { (*job)(index) };
        }
        slot.finished.fetch_add(1, Ordering::Release);
    }
}

/// Worker `index` at the start of a job: off the CPU of a lower-numbered thread, if it is on
/// one (see `placement`; thread 0, the caller, never moves). An entry of the last job may be
/// stale: the worst that does is one needless move.
fn keep_apart(cpus: &[AtomicUsize], index: usize) {
    if let Some(cpu) = super::placement::current_cpu() {
        keep_apart_from(cpus, index, cpu);
    }
}

/// `keep_apart` for a worker found on `cpu`: it records the CPU it ran on while its mask
/// excluded the other threads' CPUs, or `cpu` where it had no need or no way to move.
fn keep_apart_from(cpus: &[AtomicUsize], index: usize, cpu: usize) {
    let shared = cpus[..index]
        .iter()
        .any(|c| c.load(Ordering::Relaxed) == cpu);
    let mut now = cpu;
    if shared {
        let taken: Vec<usize> = cpus
            .iter()
            .enumerate()
            .filter(|&(t, _)| t != index)
            .map(|(_, c)| c.load(Ordering::Relaxed))
            .filter(|&c| c != NO_CPU)
            .collect();
        if let Some(elsewhere) = super::placement::move_off(&taken) {
            now = elsewhere;
        }
    }
    cpus[index].store(now, Ordering::Relaxed);
}

impl Drop for Team {
    fn drop(&mut self) {
        self.slot.shutdown.store(true, Ordering::Release);
        {
            let _g = self.slot.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.slot.generation.fetch_add(1, Ordering::Release);
            self.slot.wake.notify_all();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_ended_claims_hand_out_every_chunk_once_and_meet() {
        let threads = 3;
        let len = 1000;
        let barrier = SpinBarrier::new(threads);
        let counter = TwoEndedCounter::new(len);
        let claimed: Vec<AtomicUsize> = (0..len).map(|_| AtomicUsize::new(0)).collect();
        let back_min = AtomicUsize::new(len);
        let front_max = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for t in 0..threads {
                let (barrier, counter, claimed) = (&barrier, &counter, &claimed);
                let (back_min, front_max) = (&back_min, &front_max);
                s.spawn(move || {
                    for _ in 0..20 {
                        while let Some(r) = counter.claim(t == 0, 2 * threads) {
                            for c in r.clone() {
                                claimed[c].fetch_add(1, Ordering::Relaxed);
                            }
                            if t == 0 {
                                back_min.fetch_min(r.start, Ordering::Relaxed);
                            } else {
                                front_max.fetch_max(r.end, Ordering::Relaxed);
                            }
                        }
                        assert!(barrier.wait());
                        if t == 0 {
                            // The back end's chunks all lie behind the front end's.
                            assert!(
                                front_max.load(Ordering::Relaxed)
                                    <= back_min.load(Ordering::Relaxed)
                            );
                            back_min.store(len, Ordering::Relaxed);
                            front_max.store(0, Ordering::Relaxed);
                            counter.reset(len);
                        }
                        assert!(barrier.wait());
                    }
                });
            }
        });
        assert!(claimed.iter().all(|c| c.load(Ordering::Relaxed) == 20));
        // A claim takes 1 / parts of what is left, at least one chunk.
        assert_eq!(counter.claim(false, 4), Some(0..250));
        assert_eq!(counter.claim(true, 4), Some((len - 187)..len));
        assert_eq!(counter.claim(false, len), Some(250..251));
    }

    #[test]
    fn barrier_orders_phases_and_chunks_are_each_claimed_once() {
        let threads = 3;
        let barrier = SpinBarrier::new(threads);
        let claimed: Vec<AtomicUsize> = (0..100).map(|_| AtomicUsize::new(0)).collect();
        let counter = TwoEndedCounter::new(claimed.len());
        let phase = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for t in 0..threads {
                let (barrier, counter, claimed, phase) = (&barrier, &counter, &claimed, &phase);
                s.spawn(move || {
                    for round in 0..50 {
                        assert_eq!(phase.load(Ordering::SeqCst) / threads, round);
                        phase.fetch_add(1, Ordering::SeqCst);
                        assert!(barrier.wait());
                        while let Some(r) = counter.claim(t == 0, 1000) {
                            for c in r {
                                claimed[c].fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        assert!(barrier.wait());
                        if t == 0 {
                            counter.reset(claimed.len());
                        }
                        assert!(barrier.wait());
                    }
                });
            }
        });
        assert!(claimed.iter().all(|c| c.load(Ordering::Relaxed) == 50));
    }

    #[test]
    fn a_poisoned_barrier_releases_the_waiting_threads() {
        let barrier = SpinBarrier::new(2);
        std::thread::scope(|s| {
            s.spawn(|| assert!(!barrier.wait()));
            // Poison only once the other thread has arrived: it is then waiting (or about to
            // read the flag), and the barrier can only open through the poison.
            wait_until(|| barrier.arrived.load(Ordering::Acquire) == 1);
            barrier.poison();
        });
        assert!(barrier.is_poisoned());
    }

    #[test]
    fn a_team_runs_every_index_once_per_job_and_survives_a_panic() {
        let team = Team::new(3).unwrap();
        for round in 0..200 {
            let hits: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
            assert!(team.run(&|t| {
                hits[t].fetch_add(1, Ordering::Relaxed);
            }));
            assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
            if round == 100 {
                // Every worker parks after IDLE_POLL without a job and must wake again.
                wait_until(|| team.slot.parked.load(Ordering::Relaxed) == 2);
            }
        }
        assert!(!team.run(&|t| assert!(t != 1, "worker 1 fails")));
        assert!(team.run(&|_| {}));
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_worker_on_a_lower_threads_cpu_moves_off_it() {
        std::thread::spawn(|| {
            let before = crate::runtime::placement::affinity();
            let count = unsafe { libc::CPU_COUNT(&before) };
            let permitted = crate::runtime::placement::may_set_affinity();
            let here = crate::runtime::placement::current_cpu().expect("Linux reports the CPU");
            // Thread 0 is said to run where worker 1 is found: worker 1 moves and records the
            // CPU it ran on while its mask excluded thread 0's.
            let cpus = [AtomicUsize::new(here), AtomicUsize::new(NO_CPU)];
            keep_apart_from(&cpus, 1, here);
            let recorded = cpus[1].load(Ordering::Relaxed);
            if permitted && count > 1 {
                assert_ne!(recorded, here);
                assert!(unsafe { libc::CPU_ISSET(recorded, &before) });
            } else {
                // Nowhere to go, or not allowed to: it stays where it was found.
                assert_eq!(recorded, here);
            }
            assert!(unsafe { libc::CPU_EQUAL(&before, &crate::runtime::placement::affinity()) });
            // Found on a CPU no lower-numbered thread uses: recorded there, without a move.
            let cpus = [AtomicUsize::new(NO_CPU), AtomicUsize::new(NO_CPU)];
            keep_apart_from(&cpus, 1, here);
            assert_eq!(cpus[1].load(Ordering::Relaxed), here);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn shares_cover_the_range() {
        let parts: Vec<_> = (0..3).map(|t| share(10, t, 3)).collect();
        assert_eq!(parts, vec![0..4, 4..8, 8..10]);
    }
}
