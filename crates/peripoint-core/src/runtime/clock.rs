//! Where thread 0 of the team spends its time, phase by phase (`Simulation::phase_seconds`).

/// Where thread 0's time goes (`Simulation::phase_seconds`).
pub const PHASES: usize = 5;
pub const PHASE_NAMES: [&str; PHASES] =
    ["integrate", "tractions", "forces", "bookkeeping", "waiting"];
pub(crate) const INTEGRATE: usize = 0;
pub(crate) const TRACTIONS: usize = 1;
pub(crate) const FORCES: usize = 2;
pub(crate) const BOOKKEEPING: usize = 3;
pub(crate) const WAIT: usize = 4;

pub(crate) struct PhaseClock {
    pub(crate) on: bool,
    last: std::time::Instant,
    pub(crate) seconds: [f64; PHASES],
}

impl PhaseClock {
    pub(crate) fn new(on: bool) -> Self {
        PhaseClock {
            on,
            last: std::time::Instant::now(),
            seconds: [0.0; PHASES],
        }
    }
    #[inline]
    pub(crate) fn lap(&mut self, phase: usize) {
        if self.on {
            let now = std::time::Instant::now();
            self.seconds[phase] += (now - self.last).as_secs_f64();
            self.last = now;
        }
    }
}
