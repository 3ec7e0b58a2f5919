//! The runtime under the time loop: `team::SpinBarrier`, `team::TwoEndedCounter`,
//! `team::Team`, `placement`, and the invariants the team executor (`runtime::executor`) builds
//! on them: results independent of the thread count and of how the steps are split into
//! calls. No sleeps and no clocks: every wait is on a condition, so the tests are
//! deterministic on a loaded machine (the 2-core CI runner runs more threads than cores).
//! Complements the unit tests in src/team.rs and src/placement.rs (3 threads, one back-end
//! claimer, a worker panicking, move_off from the current CPU and from all CPUs), which these
//! do not repeat. Run with `cargo test --release`.

use peripoint_core::runtime::placement::{current_cpu, move_off};
use peripoint_core::runtime::team::{SpinBarrier, Team, TwoEndedCounter};

use peripoint_core::fpm::{BoundaryMode, WeightParams};
use peripoint_core::geometry::{regular_grid_2d, Centring};
use peripoint_core::material::{Elasticity, Plane, Pmb};
use peripoint_core::switching::{Measure, SwitchingSetup};
use peripoint_core::{BodySetup, FpmModel, PdModel, Simulation};

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

mod common;

/// Wait for a condition another thread makes true (no sleeping, no clock).
fn until(done: impl Fn() -> bool) {
    while !done() {
        std::thread::yield_now();
    }
}

#[test]
fn no_thread_passes_the_barrier_before_all_arrive() {
    // Round r: every thread counts itself in arrived[r], then waits. Once past the barrier
    // every thread must have counted itself in (all arrived), and nobody can have reached
    // round r + 2 (that needs everyone past round r + 1, this thread included). More threads
    // than cores: the waits go through the yielding phase too.
    for size in [1, 2, 3, 5, 8] {
        let rounds = 300;
        let barrier = SpinBarrier::new(size);
        let arrived: Vec<AtomicUsize> = (0..rounds + 2).map(|_| AtomicUsize::new(0)).collect();
        std::thread::scope(|s| {
            for _ in 0..size {
                let (barrier, arrived) = (&barrier, &arrived);
                s.spawn(move || {
                    for r in 0..rounds {
                        arrived[r].fetch_add(1, Ordering::SeqCst);
                        assert!(barrier.wait(), "not poisoned");
                        assert_eq!(arrived[r].load(Ordering::SeqCst), size, "round {r}");
                        assert_eq!(arrived[r + 2].load(Ordering::SeqCst), 0, "round {r}");
                    }
                });
            }
        });
        assert!(arrived[..rounds]
            .iter()
            .all(|a| a.load(Ordering::SeqCst) == size));
        assert!(!barrier.is_poisoned());
    }
}

#[test]
fn poisoning_releases_every_waiter_and_every_later_wait() {
    // Three of four threads wait; the barrier can then only open through the poison. The
    // waiters count themselves in just before they wait: a waiter that has not yet called
    // `wait` when the poison comes returns false from it at once, so either way all three
    // return false, and none of them hangs.
    let barrier = SpinBarrier::new(4);
    let entered = AtomicUsize::new(0);
    let results: Vec<bool> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..3)
            .map(|_| {
                s.spawn(|| {
                    entered.fetch_add(1, Ordering::SeqCst);
                    barrier.wait()
                })
            })
            .collect();
        until(|| entered.load(Ordering::SeqCst) == 3);
        assert!(!barrier.is_poisoned());
        barrier.poison();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(results, vec![false; 3]);
    assert!(barrier.is_poisoned());
    // The fourth arrival (which completes the count) and any later wait return false too.
    assert!(!barrier.wait());
    assert!(!barrier.wait());
    // A barrier of one is passed at once, again and again.
    let one = SpinBarrier::new(1);
    assert!((0..1000).all(|_| one.wait()));
}

/// Claims of `threads` threads on `counter` (threads < `back` claim from the back), each with
/// its own share divisor; returns every thread's ranges.
fn claim_all(
    counter: &TwoEndedCounter,
    threads: usize,
    back: usize,
    parts: &[usize],
) -> Vec<(bool, Vec<std::ops::Range<usize>>)> {
    let go = AtomicBool::new(false);
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let go = &go;
                s.spawn(move || {
                    until(|| go.load(Ordering::Acquire));
                    let from_back = t < back;
                    let mut got = Vec::new();
                    while let Some(r) = counter.claim(from_back, parts[t % parts.len()]) {
                        got.push(r);
                    }
                    (from_back, got)
                })
            })
            .collect();
        go.store(true, Ordering::Release);
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

#[test]
fn concurrent_claims_from_both_ends_hand_out_every_chunk_once() {
    for (len, threads, back) in [
        (10_000, 6, 3),
        (777, 8, 1),
        (64, 5, 4),
        (1, 4, 2),
        (0, 3, 1),
    ] {
        let counter = TwoEndedCounter::new(len);
        for round in 0..20 {
            let parts = [1, 2, 7, 64, 1000, 0];
            let all = claim_all(&counter, threads, back, &parts);
            let mut ranges: Vec<std::ops::Range<usize>> = Vec::new();
            let (mut front_end, mut back_start) = (0, len);
            for (from_back, got) in &all {
                for r in got {
                    assert!(r.start < r.end && r.end <= len, "empty or outside: {r:?}");
                    if *from_back {
                        back_start = back_start.min(r.start);
                    } else {
                        front_end = front_end.max(r.end);
                    }
                    ranges.push(r.clone());
                }
                // Each thread's claims move monotonically inwards from its end.
                for w in got.windows(2) {
                    if *from_back {
                        assert!(w[1].end <= w[0].start);
                    } else {
                        assert!(w[1].start >= w[0].end);
                    }
                }
            }
            // No gap, no overlap: sorted, the ranges tile 0..len.
            ranges.sort_by_key(|r| r.start);
            let mut next = 0;
            for r in &ranges {
                assert_eq!(
                    r.start, next,
                    "len {len} round {round}: gap or overlap at {next}"
                );
                next = r.end;
            }
            assert_eq!(next, len);
            // The two ends met without crossing.
            assert!(front_end <= back_start, "{front_end} > {back_start}");
            assert_eq!(counter.claim(false, 1), None);
            assert_eq!(counter.claim(true, 1), None);
            counter.reset(len);
        }
    }
}

#[test]
fn a_claim_takes_its_share_of_what_is_left() {
    // Against a model of the documented rule: 1 / parts of the chunks left (parts 0 counts as
    // 1), at least one, from the chosen end; None once the ends meet; `reset` starts over.
    let mut seed = 1u64;
    let mut next = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        seed >> 33
    };
    for len in [0usize, 1, 2, 3, 7, 100, 1000, u32::MAX as usize] {
        let counter = TwoEndedCounter::new(len);
        for _ in 0..3 {
            let (mut front, mut end) = (0usize, len);
            let mut claims = 0;
            loop {
                let back = next() % 2 == 0;
                let parts = [0usize, 1, 2, 3, 16, 1 << 20][(next() % 6) as usize];
                let got = counter.claim(back, parts);
                if front >= end {
                    assert_eq!(got, None);
                    break;
                }
                let take = ((end - front) / parts.max(1)).max(1);
                let want = if back {
                    end -= take;
                    end..end + take
                } else {
                    front += take;
                    front - take..front
                };
                assert_eq!(got, Some(want), "len {len}");
                claims += 1;
                assert!(claims <= 4000, "a claim must take at least one chunk");
            }
            assert_eq!(counter.claim(true, 1), None);
            counter.reset(len);
        }
    }
}

#[test]
fn a_team_runs_every_index_once_per_call_on_its_own_threads() {
    for size in [0, 1, 2, 4, 7] {
        let team = Team::new(size).unwrap();
        let threads = size.max(1);
        assert_eq!(team.size(), threads);
        let caller = std::thread::current().id();
        let mut ids: Option<Vec<std::thread::ThreadId>> = None;
        for call in 0..100 {
            let hits: Vec<AtomicUsize> = (0..threads).map(|_| AtomicUsize::new(0)).collect();
            let seen = std::sync::Mutex::new(vec![None; threads]);
            assert!(team.run(&|t| {
                hits[t].fetch_add(1, Ordering::Relaxed);
                seen.lock().unwrap()[t] = Some(std::thread::current().id());
            }));
            // `run` returns after every thread finished: their writes are visible.
            assert!(
                hits.iter().all(|h| h.load(Ordering::Relaxed) == 1),
                "call {call}"
            );
            let now: Vec<_> = seen
                .into_inner()
                .unwrap()
                .into_iter()
                .map(Option::unwrap)
                .collect();
            // Index 0 is the caller, the others distinct threads, the same ones every call
            // (the team's threads live as long as the team).
            assert_eq!(now[0], caller);
            for a in 0..threads {
                for b in a + 1..threads {
                    assert_ne!(now[a], now[b]);
                }
            }
            if let Some(ids) = &ids {
                assert_eq!(ids, &now);
            }
            ids = Some(now);
        }
    }
}

#[test]
fn a_team_runs_its_job_on_all_threads_at_once() {
    // SPMD use, as the time loop does: phases separated by a barrier inside one job. It can
    // only complete if every index runs concurrently; each phase reads what all threads wrote
    // in the last.
    let size = 4;
    let team = Team::new(size).unwrap();
    let slots: Vec<AtomicUsize> = (0..size).map(|_| AtomicUsize::new(0)).collect();
    for call in 0..20 {
        let barrier = SpinBarrier::new(size);
        assert!(team.run(&|t| {
            for phase in 1..=10 {
                slots[t].store(call * 1000 + phase * 10 + t, Ordering::Relaxed);
                assert!(barrier.wait());
                for (u, slot) in slots.iter().enumerate() {
                    assert_eq!(slot.load(Ordering::Relaxed), call * 1000 + phase * 10 + u);
                }
                assert!(barrier.wait());
            }
        }));
    }
}

#[test]
fn a_panic_on_the_caller_or_on_every_thread_is_reported_and_the_team_goes_on() {
    let team = Team::new(3).unwrap();
    assert!(!team.run(&|t| assert!(t != 0, "thread 0 fails")));
    assert!(!team.run(&|t| panic!("thread {t} fails")));
    let hits = AtomicUsize::new(0);
    assert!(team.run(&|_| {
        hits.fetch_add(1, Ordering::Relaxed);
    }));
    assert_eq!(hits.load(Ordering::Relaxed), 3);
}

#[cfg(target_os = "linux")]
mod linux {
    use super::*;

    /// The CPUs the calling thread may run on.
    pub fn allowed() -> Vec<usize> {
        let size = std::mem::size_of::<libc::cpu_set_t>();
        // SAFETY: cpu_set_t is a plain bit set; pid 0 is the calling thread.
        unsafe {
            let mut mask: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(libc::sched_getaffinity(0, size, &mut mask), 0);
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &mask))
                .collect()
        }
    }

    /// Whether the system lets the thread set its own mask (a sandbox may refuse).
    pub fn may_set_affinity() -> bool {
        let size = std::mem::size_of::<libc::cpu_set_t>();
        // SAFETY: as above; setting the mask the thread has changes nothing.
        unsafe {
            let mut mask: libc::cpu_set_t = std::mem::zeroed();
            libc::sched_getaffinity(0, size, &mut mask) == 0
                && libc::sched_setaffinity(0, size, &mask) == 0
        }
    }

    #[test]
    fn the_current_cpu_is_one_the_thread_may_run_on() {
        let cpu = current_cpu().expect("Linux reports the CPU");
        assert!(allowed().contains(&cpu), "CPU {cpu} not in {:?}", allowed());
    }

    #[test]
    fn move_off_lands_on_a_cpu_outside_the_taken_ones_or_says_it_cannot() {
        // On a thread of its own: its mask is restored anyway, but the harness's stays apart.
        std::thread::spawn(|| {
            let cpus = allowed();
            let permitted = may_set_affinity();
            // With all allowed CPUs but one taken, the one left is where it ran.
            for &c in &cpus {
                let taken: Vec<usize> = cpus.iter().copied().filter(|&o| o != c).collect();
                let got = move_off(&taken);
                if permitted {
                    assert_eq!(got, Some(c));
                } else {
                    assert_eq!(got, None);
                }
                assert_eq!(allowed(), cpus, "the mask is given back");
            }
            // Nothing taken: anywhere allowed. CPU numbers past the mask's size are ignored.
            for taken in [vec![], vec![usize::MAX, libc::CPU_SETSIZE as usize + 5]] {
                match move_off(&taken) {
                    Some(cpu) => assert!(permitted && cpus.contains(&cpu)),
                    None => assert!(!permitted),
                }
                assert_eq!(allowed(), cpus);
            }
            // Exactly the allowed CPUs taken: nowhere to go.
            assert_eq!(move_off(&cpus), None);
            assert_eq!(allowed(), cpus);
        })
        .join()
        .unwrap();
    }
}

/// A notched PD plate (40 x 20 nodes) whose halves fly apart: bonds break at the notch tip
/// within a hundred steps (`common::breaking_plate`).
fn breaking_plate(threads: usize) -> Simulation<2> {
    common::breaking_plate([40, 20], false, threads, 7)
}

/// A coupled body with switching: PD block in the middle, FPM around (9-node clouds, no
/// faces), a uniform strain 1.05 chi s0 and a smooth velocity: the PD zone grows at every
/// check, the strain scan at step 7 switches the FPM nodes off the front, and the body moves.
fn switching_plate(threads: usize) -> Simulation<2> {
    let dx = 0.5e-3;
    let (nx, ny) = (40, 24);
    let (cloud, _) = regular_grid_2d(
        [0.0, 0.0],
        [nx as f64 * dx, ny as f64 * dx],
        [nx, ny],
        Centring::Cell,
        1e-3,
    );
    let n = cloud.len();
    let pmb = Pmb::plane_stress(65e9, 204.0, 1e-3, 3.0 * dx);
    let strain = 1.05 * 0.6 * pmb.critical_stretch;
    let in_block = |i: usize| (16..24).contains(&(i % nx)) && (8..16).contains(&(i / nx));
    let u0 = [
        cloud.coords[0]
            .iter()
            .map(|&x| strain * (x - 0.01))
            .collect(),
        vec![0.0; n],
    ];
    let v0 = [
        cloud.coords[1].iter().map(|&y| (y * 500.0).sin()).collect(),
        cloud.coords[0].iter().map(|&x| (x * 300.0).cos()).collect(),
    ];
    Simulation::new(BodySetup {
        cloud,
        density: 2235.0,
        materials: None,
        pd: Some(PdModel {
            material: pmb.into(),
            horizon: 3.0 * dx,
            spacing: dx,
            cuts: vec![],
            no_fail: vec![false; n],
            breaking: true,
            bonds_past_horizon: true,
            surface_correction: None,
        }),
        fpm: Some(FpmModel {
            elastic: Elasticity::isotropic_2d(65e9, 1.0 / 3.0, Plane::Stress),
            cloud_size: 9,
            weight: WeightParams::default(),
            spacing: dx,
            cuts: vec![],
            faces: vec![],
            boundary: BoundaryMode::Collocation,
        }),
        fpm_nodes: (0..n as u32).filter(|&i| !in_block(i as usize)).collect(),
        loads: vec![],
        prescribed: vec![],
        initial_displacement: Some(u0),
        initial_velocity: Some(v0),
        dt: None,
        safety_factor: 0.8,
        damping: 0.0,
        threads,
        energy_every: 3,
        switching: Some(SwitchingSetup {
            chi: 0.6,
            buffer: dx,
            measure: Measure::Stretch,
            check_every: 2,
            scan_every: 7,
        }),
    })
    .unwrap()
}

/// Everything a run leaves, as bits.
fn fingerprint(sim: &mut Simulation<2>) -> Vec<u64> {
    let mut out: Vec<u64> = Vec::new();
    for c in sim.displacement().iter().chain(sim.velocity().iter()) {
        out.extend(c.iter().map(|v| v.to_bits()));
    }
    out.extend(sim.damage().iter().map(|v| v.to_bits()));
    out.extend(sim.node_kind().iter().map(|&k| k as u64));
    for e in sim.take_energy_history() {
        out.extend([
            e.step,
            e.kinetic.to_bits(),
            e.elastic.to_bits(),
            e.external_work.to_bits(),
            e.dissipated.to_bits(),
        ]);
    }
    let c = sim.switch_counts();
    out.extend([c.switched, c.late, c.blocked, sim.steps_done()]);
    out
}

#[test]
fn the_time_loop_gives_the_same_bits_on_any_thread_count() {
    // Every node's force is computed by one chunk with the same arithmetic, whichever thread
    // claimed it; the switches are committed serially in node order.
    type Build = fn(usize) -> Simulation<2>;
    for (name, build, steps) in [
        ("breaking", breaking_plate as Build, 120),
        ("switching", switching_plate as Build, 40),
    ] {
        let mut reference = None;
        for threads in [1, 2, 3] {
            let mut sim = build(threads);
            let before = sim.bonds().unwrap().broken_bonds();
            sim.run(steps).unwrap();
            let after = sim.bonds().unwrap().broken_bonds();
            if name == "breaking" {
                assert!(after > before, "the run must break bonds");
            } else {
                assert!(sim.switch_counts().switched > 100);
            }
            let print = fingerprint(&mut sim);
            match &reference {
                None => reference = Some(print),
                Some(r) => assert!(r == &print, "{name}: {threads} threads differ from 1"),
            }
        }
    }
}

#[test]
fn one_call_of_n_steps_equals_n_calls_of_one_step() {
    // Within a call an item also drifts its nodes into the next step's buffer; across calls
    // the first step drifts in a phase of its own. The operations are the same, in the same
    // order: the bits must be too.
    type Build = fn(usize) -> Simulation<2>;
    for build in [breaking_plate as Build, switching_plate as Build] {
        let mut whole = build(2);
        whole.run(30).unwrap();
        let mut steps = build(2);
        for _ in 0..30 {
            steps.run(1).unwrap();
        }
        let mut split = build(2);
        for k in [1, 7, 2, 20] {
            split.run(k).unwrap();
        }
        let a = fingerprint(&mut whole);
        assert!(a == fingerprint(&mut steps), "30 x run(1)");
        assert!(a == fingerprint(&mut split), "run(1, 7, 2, 20)");
    }
}
