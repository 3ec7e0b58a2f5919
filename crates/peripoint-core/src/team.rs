//! A team of threads that runs the time loop together (SPMD), as OpenMP codes do: every thread
//! of the rayon pool enters the loop once per `Simulation::run` call (`ThreadPool::broadcast`)
//! and the phases of a step are separated by a spinning barrier. On a small body a step takes
//! a few tens of microseconds, less than the time a parked rayon worker needs to wake up, so
//! handing out one parallel region per loop would leave the second core mostly asleep; the
//! team instead keeps every thread hot through the whole run.
//!
//! Work inside a phase is either a fixed node range per thread (element-wise loops) or chunks
//! claimed from a shared counter (the force loop, whose cost per node varies). Every node's
//! result is computed by exactly one chunk with the same arithmetic, so results do not depend
//! on the thread count or on which thread claimed what.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// How long a waiting thread busy-waits before it starts yielding its core: longer than the
/// usual wait inside a step, short enough that a thread sharing its core with the one it waits
/// for (an oversubscribed or busy machine) hands the core over quickly. A `pause` costs about
/// 140 cycles on recent Intel cores, so the budget is in time, not in rounds.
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

/// Chunk indices handed out one at a time.
#[derive(Default)]
pub struct ChunkCounter(AtomicUsize);

impl ChunkCounter {
    pub fn claim(&self) -> usize {
        self.0.fetch_add(1, Ordering::Relaxed)
    }
    pub fn reset(&self) {
        self.0.store(0, Ordering::Relaxed);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn barrier_orders_phases_and_chunks_are_each_claimed_once() {
        let threads = 3;
        let barrier = SpinBarrier::new(threads);
        let counter = ChunkCounter::default();
        let claimed: Vec<AtomicUsize> = (0..100).map(|_| AtomicUsize::new(0)).collect();
        let phase = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..threads {
                s.spawn(|| {
                    for round in 0..50 {
                        assert_eq!(phase.load(Ordering::SeqCst) / threads, round);
                        phase.fetch_add(1, Ordering::SeqCst);
                        assert!(barrier.wait());
                        loop {
                            let c = counter.claim();
                            if c >= claimed.len() {
                                break;
                            }
                            claimed[c].fetch_add(1, Ordering::Relaxed);
                        }
                        assert!(barrier.wait());
                        counter.reset();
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
            std::thread::sleep(std::time::Duration::from_millis(20));
            barrier.poison();
        });
        assert!(barrier.is_poisoned());
    }

    #[test]
    fn shares_cover_the_range() {
        let parts: Vec<_> = (0..3).map(|t| share(10, t, 3)).collect();
        assert_eq!(parts, vec![0..4, 4..8, 8..10]);
    }
}
