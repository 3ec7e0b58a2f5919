//! Keeping the time-loop team's threads on distinct CPUs.
//!
//! The team's threads spin at barriers, so two of them on one CPU run a step at a fraction of
//! the speed of one: each barrier waits until the scheduler hands the CPU over. Linux places a
//! newly spawned or woken thread next to the thread that woke it when it judges the caches
//! warm there (wake-affine placement), and moves it off only at its next load balance, a few
//! milliseconds of barriers later. Measured on the 2-vCPU machine of the switching bench:
//! in three of six 4242-node Model II runs the new worker started on thread 0's CPU, and the
//! first 50 to 80 steps ran 2.5-4x slower than those of the other runs (15-20 % of the loop).
//!
//! So at the start of every team job a worker that finds itself on a CPU a lower-numbered
//! team thread uses moves once to an allowed CPU outside the team's, then gives itself the
//! whole allowed set back: the scheduler stays free to place it from then on, and a user's
//! `taskset` mask is kept. Nothing is pinned.

/// The CPU the calling thread runs on, if the platform says.
#[cfg(target_os = "linux")]
pub fn current_cpu() -> Option<usize> {
    // SAFETY: no arguments; reads the CPU number (vDSO or rdpid).
    let cpu = unsafe { libc::sched_getcpu() };
    usize::try_from(cpu).ok()
}

#[cfg(not(target_os = "linux"))]
pub fn current_cpu() -> Option<usize> {
    None
}

/// Move the calling thread to an allowed CPU that is not in `taken`, then allow it every CPU
/// it was allowed before. False when no such CPU exists or the system refused.
#[cfg(target_os = "linux")]
pub fn move_off(taken: &[usize]) -> bool {
    let size = std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: cpu_set_t is a plain bit array (all zeros is the empty set); the calls get its
    // true size and pid 0 (the calling thread).
    unsafe {
        let mut allowed: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, size, &mut allowed) != 0 {
            return false;
        }
        let mut target = allowed;
        for &cpu in taken {
            if cpu < libc::CPU_SETSIZE as usize {
                libc::CPU_CLR(cpu, &mut target);
            }
        }
        if libc::CPU_COUNT(&target) == 0 {
            return false;
        }
        // The kernel migrates a thread whose CPU left its mask before the call returns.
        let moved = libc::sched_setaffinity(0, size, &target) == 0;
        libc::sched_setaffinity(0, size, &allowed);
        moved
    }
}

#[cfg(not(target_os = "linux"))]
pub fn move_off(_taken: &[usize]) -> bool {
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(target_os = "linux")]
    #[test]
    fn a_thread_moved_off_its_cpu_runs_elsewhere_and_keeps_its_mask() {
        let size = std::mem::size_of::<libc::cpu_set_t>();
        let mask = || unsafe {
            let mut m: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(libc::sched_getaffinity(0, size, &mut m), 0);
            m
        };
        let before = mask();
        let count = unsafe { libc::CPU_COUNT(&before) };
        // The scheduler may move the thread at any time (other tests run beside this one), so
        // a few tries may be needed to see the move itself.
        let moved = (0..5).any(|_| {
            let cpu = current_cpu().expect("Linux reports the CPU");
            move_off(&[cpu]) && current_cpu() != Some(cpu)
        });
        // One allowed CPU: nowhere to go, and saying so.
        assert_eq!(moved, count > 1);
        let after = mask();
        assert!(unsafe { libc::CPU_EQUAL(&before, &after) });
        // Every CPU taken: refused, nothing changed.
        let all: Vec<usize> = (0..libc::CPU_SETSIZE as usize).collect();
        assert!(!move_off(&all));
        assert!(unsafe { libc::CPU_EQUAL(&before, &mask()) });
    }
}
