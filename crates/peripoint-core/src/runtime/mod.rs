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
