//! How the stages of a time step are scheduled on threads, with no physics of its own: the
//! team of threads and its barrier and chunk counter (`team`), keeping them on distinct CPUs
//! (`placement`), the cut of the force stage into chunks of equal work (`plan`), the phase
//! clock (`clock`), and the team executor (`executor`), which runs the stage functions of
//! `crate::step` over chunks, fusing stages where it pays. `crate::step` has the plain
//! reference executor that runs the same stages one after the other; the two give the same
//! bits (tested).

pub mod clock;
mod executor;
pub mod placement;
pub(crate) mod plan;
pub mod team;

/// What the executors keep between steps and runs: the threads and how the force stage is cut
/// among them, scratch of the traction solve, the phase clock's totals.
pub(crate) struct Executor<const D: usize> {
    /// The worker threads (the team runs on them; setup loops use the pool).
    pub(crate) pool: std::sync::Arc<rayon::ThreadPool>,
    /// The threads of the time loop (started at the first run).
    pub(crate) team: Option<std::sync::Arc<team::Team>>,
    /// The force chunks of the time loop (built at the first run, rebuilt when kinds change).
    pub(crate) plan: Option<plan::ForcePlan>,
    /// The displacements of the next step, written by the force items of this one (`executor`).
    pub(crate) u_next: [Vec<f64>; D],
    /// The node from which thread 0 drifts (`executor`), kept from one run of steps to the next.
    pub(crate) drift_split: usize,
    /// Seconds thread 0 spent in each phase of the time loop (`clock::PHASE_NAMES`).
    pub(crate) phase_seconds: [f64; clock::PHASES],
    /// Seconds each part of the setup took (`Simulation::new`): (part, seconds).
    pub(crate) setup_seconds: Vec<(&'static str, f64)>,
    /// The traction solve's right-hand side and work array, kept between runs (no allocation in
    /// the loop).
    pub(crate) traction_rhs: Vec<f64>,
    pub(crate) traction_work: Vec<f64>,
    /// The time loop's traction solves so far (`Simulation::traction_solves`).
    pub(crate) traction_solves: crate::fpm::SolveCounts,
    /// FPM forces and energies of a coupled body in the whole-body force pass
    /// (`Simulation::update_forces`), computed beside the bond loop.
    pub(crate) force_scratch: ([Vec<f64>; D], Vec<f64>),
}
