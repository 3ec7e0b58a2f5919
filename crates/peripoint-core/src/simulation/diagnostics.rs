//! The energy ledger of a run: the samples of kinetic, elastic and dissipated energy and of
//! the work put in, the work bookkeeping of the prescribed motion, and the checks a sample
//! makes (a crack that reached an FPM node, runaway energy).

use super::Simulation;
use crate::error::{PeriError, Result};

/// Energies at one time [J].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnergySample {
    pub step: u64,
    pub time: f64,
    pub kinetic: f64,
    pub elastic: f64,
    /// Work of body forces and prescribed motions since t = 0.
    pub external_work: f64,
    /// Strain energy lost with broken (and softened) bonds since t = 0: the fracture energy
    /// spent.
    pub dissipated: f64,
}

pub(crate) struct EnergyLedger {
    /// The energy is sampled every this many steps, and this step samples it.
    pub(crate) energy_every: u64,
    pub(crate) energy_now: bool,
    /// Work of the body loads over the current step, and since t = 0 of every load and
    /// prescribed motion [J].
    pub(crate) step_work: f64,
    pub(crate) external_work: f64,
    /// Energy at t = 0 plus the work put in; the runaway check compares against it.
    pub(crate) initial_energy: f64,
    /// Energy samples not yet taken (`Simulation::take_energy_history`).
    pub(crate) history: Vec<EnergySample>,
    /// The nodes whose energies and work the samples sum: every node, or those of the part
    /// a split step advances (`crate::step::part`; the parts' samples add up to the body's).
    pub(crate) owned: std::ops::Range<usize>,
    /// Reaction (force density) at each prescribed dof at this and the previous step, and the
    /// prescribed displacements at the step start, for the work of the reactions (buffers kept
    /// so that the time loop allocates nothing).
    pub(crate) reaction: Vec<Vec<f64>>,
    pub(crate) reaction_old: Vec<Vec<f64>>,
    pub(crate) presc_old: Vec<Vec<f64>>,
}

impl<const D: usize> Simulation<D> {
    /// Energies now; the strain energy is the one of the last force pass that computed it.
    pub(crate) fn sample(&self) -> EnergySample {
        // The three sums in one pass: each is a chain of additions in node order (the same
        // bits on any thread count), and three chains side by side take the time of one.
        let dissipated = self
            .body
            .pd
            .as_ref()
            .map(|(b, _)| &b.dissipated[..self.body.n]);
        let (mut kinetic, mut elastic, mut lost) = (0.0, 0.0, 0.0);
        for i in self.ledger.owned.clone() {
            let v2: f64 = (0..D)
                .map(|d| self.state.v[d][i] * self.state.v[d][i])
                .sum();
            if !self.body.massless[i] {
                kinetic += 0.5 * self.body.density[i] * self.body.volume[i] * v2;
            }
            elastic += self.body.volume[i] * self.state.node_energy[i];
            if let Some(w) = dissipated {
                lost += w[i] * self.body.volume[i];
            }
        }
        EnergySample {
            step: self.state.step,
            time: self.state.time,
            kinetic,
            elastic,
            external_work: self.ledger.external_work,
            dissipated: if dissipated.is_some() { lost } else { 0.0 },
        }
    }

    /// Energy samples recorded since the last call.
    pub fn take_energy_history(&mut self) -> Vec<EnergySample> {
        std::mem::take(&mut self.ledger.history)
    }

    /// An energy sample after a state change from outside; the energy put in by hand counts
    /// towards the budget of the runaway check.
    pub(crate) fn record_state_set_from_outside(&mut self) {
        let s = self.sample();
        self.ledger.initial_energy = self
            .ledger
            .initial_energy
            .max(s.kinetic + s.elastic - self.ledger.external_work);
        self.ledger.history.push(s);
    }

    /// Sample the energies at the end of a step, and stop a run whose crack reached an FPM
    /// node or whose energy ran away.
    pub(crate) fn record_energy_sample(&mut self) -> Result<()> {
        // Only a raised flag can leave a count (switching lowers it with the counts).
        if let Some((bonds, _)) = self
            .body
            .pd
            .as_ref()
            .filter(|(b, _)| b.any_broke_to_fpm.get())
        {
            if let Some(i) = bonds.broken_to_fpm[..self.body.n]
                .iter()
                .position(|&c| c > 0)
            {
                return Err(PeriError::CrackReachedFpm {
                    step: self.state.step,
                    time: self.state.time,
                    position: (0..D).map(|d| self.body.x[d][i]).collect(),
                });
            }
        }
        let s = self.sample();
        self.ledger.history.push(s);
        if self.ledger.owned != (0..self.body.n) {
            // A part's sums hold its own nodes only: a wave that runs in from another part has
            // no work of this part against it. The driver checks the sums over the parts.
            return Ok(());
        }
        let budget = self.ledger.initial_energy + self.ledger.external_work.abs();
        if s.kinetic + s.elastic > 10.0 * budget + 1e-300 || !(s.kinetic + s.elastic).is_finite() {
            return Err(PeriError::Diverged {
                step: self.state.step,
                time: self.state.time,
                what: format!(
                    "kinetic + elastic energy {:.3e} J exceeds ten times the energy put in ({:.3e} J)",
                    s.kinetic + s.elastic,
                    budget
                ),
            });
        }
        Ok(())
    }
}
