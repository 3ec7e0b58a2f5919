//! Engine errors. Every variant says which input is wrong and how to fix it, so the Python layer
//! can show it as a one-line message instead of a traceback: a bad case file is the user's to
//! fix, and a traceback would point into the engine instead of at the key.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum PeriError {
    /// A malformed or physically meaningless input. `field` names the case-file key.
    #[error("{field}: {message}")]
    Input { field: String, message: String },

    /// Requested time step above the Silling & Askari (2005) bound.
    #[error(
        "time.dt: {dt:.4e} s is above the stable time step {dt_stable:.4e} s \
         (Silling & Askari 2005); set time.dt to at most {dt_stable:.4e} s, \
         or leave it out to use time.safety_factor x the stable step"
    )]
    UnstableTimeStep { dt: f64, dt_stable: f64 },

    /// A bond between a PD node and an FPM node broke: the crack reached the FPM zone, which
    /// cannot represent it.
    #[error(
        "the crack reached the FPM zone at step {step} (t = {time:.4e} s) near {position:?} m: a bond from a \
         PD node to an FPM node broke; enlarge the PD zones (pd_zone) so that they cover the crack path"
    )]
    CrackReachedFpm {
        step: u64,
        time: f64,
        position: Vec<f64>,
    },

    /// NaN/inf or runaway energy in the time loop.
    #[error(
        "run diverged at step {step} (t = {time:.4e} s): {what}; \
         check time.dt, the loads and the material constants"
    )]
    Diverged { step: u64, time: f64, what: String },
}

impl PeriError {
    pub fn input(field: impl Into<String>, message: impl Into<String>) -> Self {
        PeriError::Input {
            field: field.into(),
            message: message.into(),
        }
    }
}

pub type Result<T> = std::result::Result<T, PeriError>;
