//! Keeping the time-loop team's threads on distinct CPUs.
//!
//! The team's threads spin at barriers, so two of them on one CPU run a step at a fraction of
//! the speed of one: each barrier waits until the scheduler hands the CPU over. Linux may
//! place a newly spawned or woken thread on the CPU of the thread that woke it (wake-affine
//! placement) and move it off only at a later load balance, so the first steps of a run can
//! share a CPU.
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
/// it was allowed before. Returns the CPU it ran on while the narrowed mask was in force
/// (never one of `taken`); None when no allowed CPU lies outside `taken`, the system refused
/// the mask, or it does not report the CPU.
#[cfg(target_os = "linux")]
pub fn move_off(taken: &[usize]) -> Option<usize> {
    let size = std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: cpu_set_t is a plain bit array (all zeros is the empty set); the calls get its
    // true size and pid 0 (the calling thread).
    unsafe {
        let mut allowed: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, size, &mut allowed) != 0 {
            return None;
        }
        let mut target = allowed;
        for &cpu in taken {
            if cpu < libc::CPU_SETSIZE as usize {
                libc::CPU_CLR(cpu, &mut target);
            }
        }
        if libc::CPU_COUNT(&target) == 0 {
            return None;
        }
        if libc::sched_setaffinity(0, size, &target) != 0 {
            return None;
        }
        // The kernel migrates a thread whose CPU left its mask before the call returns, and
        // runs it only on CPUs of the mask while the mask holds: the CPU read here is one of
        // `target`.
        let cpu = current_cpu();
        libc::sched_setaffinity(0, size, &allowed);
        cpu
    }
}

#[cfg(not(target_os = "linux"))]
pub fn move_off(_taken: &[usize]) -> Option<usize> {
    None
}

/// Whether this system lets the calling thread set its own CPU mask (a sandbox may refuse):
/// setting the mask it has again changes nothing.
#[cfg(all(test, target_os = "linux"))]
pub(crate) fn may_set_affinity() -> bool {
    let size = std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: as in `move_off`.
    unsafe {
        let mut mask: libc::cpu_set_t = std::mem::zeroed();
        libc::sched_getaffinity(0, size, &mut mask) == 0
            && libc::sched_setaffinity(0, size, &mask) == 0
    }
}

/// The calling thread's CPU mask.
#[cfg(all(test, target_os = "linux"))]
pub(crate) fn affinity() -> libc::cpu_set_t {
    let size = std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: as in `move_off`.
    unsafe {
        let mut mask: libc::cpu_set_t = std::mem::zeroed();
        assert_eq!(libc::sched_getaffinity(0, size, &mut mask), 0);
        mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(target_os = "linux")]
    #[test]
    fn a_thread_moved_off_its_cpu_reports_where_it_ran_and_keeps_its_mask() {
        let before = affinity();
        let count = unsafe { libc::CPU_COUNT(&before) };
        let permitted = may_set_affinity();
        // Where the thread runs now is one allowed CPU; whether it is still there when the
        // mask changes does not matter, the answer must avoid it either way.
        let here = current_cpu().expect("Linux reports the CPU");
        let ran_on = move_off(&[here]);
        if permitted && count > 1 {
            let cpu = ran_on.expect("another allowed CPU exists and the mask may be set");
            assert_ne!(cpu, here);
            assert!(
                unsafe { libc::CPU_ISSET(cpu, &before) },
                "CPU {cpu} is not allowed"
            );
        } else {
            // One allowed CPU (nowhere to go) or a refused mask: saying so.
            assert_eq!(ran_on, None);
        }
        assert!(unsafe { libc::CPU_EQUAL(&before, &affinity()) });
        // Every CPU taken: refused, nothing changed.
        let all: Vec<usize> = (0..libc::CPU_SETSIZE as usize).collect();
        assert_eq!(move_off(&all), None);
        assert!(unsafe { libc::CPU_EQUAL(&before, &affinity()) });
    }
}
