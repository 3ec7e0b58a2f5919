//! One time step of a body as a short sequence of named stages (velocity Verlet, `verlet`):
//!
//! 1. bookkeeping at the start (`begin_step`): the load work over the step, the state the
//!    step's bookkeeping compares against;
//! 2. half kick and drift (`verlet::RangeViews::kick_drift`): v += dt/2 a, u += dt v;
//! 3. prescribed motion and the traction solve (`prescribe`, `solve_tractions`): prescribed
//!    dofs at the new time, then the massless FPM boundary dofs from the traction conditions;
//! 4. PD forces (`pd_slice_forces`): the bond loop, breaking bonds, and on checking steps the
//!    switching check of the FPM nodes at the front (`crate::switching`);
//! 5. FPM forces (`fpm_slice_forces`): the rows of the FPM operator;
//! 6. second half kick (`verlet::second_half_kick`): a = f / rho - damping v, v += dt/2 a;
//! 7. the switch (`commit_switches`): FPM nodes the check found turn PD;
//! 8. bookkeeping at the end (`end_step`): body loads, reactions, work, the energy sample
//!    and the runaway checks.
//!
//! `Simulation::step` below is the reference executor: the stages one after the other, each
//! over the whole body, on the calling thread. `Simulation::run` is the fast executor
//! (`crate::runtime`): the team of threads runs the same stage functions over chunks of the
//! body and fuses stages 4 to 6 and the next step's 2 per chunk, in cache. Both give the same
//! bits (tested in `tests/executors.rs`).

mod forces;
mod part;
mod stages;
pub mod verlet;

pub use part::Part;

pub(crate) use stages::{MasslessMotion, Solved};

use crate::error::Result;
use crate::pd::KernelMode;
use crate::simulation::Simulation;

impl<const D: usize> Simulation<D> {
    /// One velocity-Verlet step, stage by stage on the calling thread (the reference executor;
    /// see the module doc).
    pub fn step(&mut self) -> Result<()> {
        self.begin_step(None);
        let views = self.views();
        // SAFETY (the three stages on raw views): one thread, and the views' arrays are neither
        // moved nor resized in the step.
        unsafe { views.kick_drift(self.body.dt, 0..self.body.n) };
        unsafe { self.prescribe(&views) };
        let traction_work = unsafe { self.tractions_on_this_thread(&views) }?;
        let mode = KernelMode {
            break_bonds: true,
            energy: self.ledger.energy_now,
        };
        unsafe { self.pd_forces(mode) };
        unsafe { self.fpm_forces(mode.energy) };
        let finite = self.second_half_kick();
        self.commit_switches(&mut MasslessMotion::default())?;
        self.end_step(finite, traction_work)
    }
}
