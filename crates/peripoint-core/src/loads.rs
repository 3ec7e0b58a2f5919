//! Loads and kinematic constraints: body forces with a time amplitude, prescribed
//! displacement or velocity of node sets.

use crate::error::{PeriError, Result};

/// Time history of a load, multiplying its nominal value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Amplitude {
    /// Applied suddenly at t = 0 and held (Ha & Bobaru 2010; EMUNE's step load).
    Step,
    /// Linear rise from 0 to 1 over `rise_time`, then held.
    Ramp { rise_time: f64 },
}

impl Amplitude {
    #[inline]
    pub fn at(&self, t: f64) -> f64 {
        match *self {
            Amplitude::Step => 1.0,
            Amplitude::Ramp { rise_time } => (t / rise_time).clamp(0.0, 1.0),
        }
    }
}

/// A body force density b [N/m^3] on a set of nodes. An edge traction t becomes b = t/dy on the
/// outermost node row (the usual PD loading of an edge, a layer one spacing thick).
#[derive(Debug, Clone, PartialEq)]
pub struct BodyLoad<const D: usize> {
    pub nodes: Vec<u32>,
    pub value: [f64; D],
    pub amplitude: Amplitude,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// u_c(t) = value [m] for all t.
    Displacement(f64),
    /// v_c(t) = value [m/s] for all t, u_c(t) = u_c(0) + value * t.
    Velocity(f64),
}

/// One displacement component of a node set, prescribed in time.
#[derive(Debug, Clone, PartialEq)]
pub struct Prescribed {
    pub nodes: Vec<u32>,
    pub component: usize,
    pub motion: Motion,
}

pub(crate) fn validate<const D: usize>(
    loads: &[BodyLoad<D>],
    fixed: &[Prescribed],
    nodes: usize,
) -> Result<()> {
    for (k, l) in loads.iter().enumerate() {
        if l.nodes.is_empty() {
            return Err(PeriError::input(format!("loads[{k}]"), "selects no node"));
        }
        if l.value.iter().any(|v| !v.is_finite()) {
            return Err(PeriError::input(
                format!("loads[{k}]"),
                "value is not finite",
            ));
        }
        if let Amplitude::Ramp { rise_time } = l.amplitude {
            if !(rise_time.is_finite() && rise_time > 0.0) {
                return Err(PeriError::input(
                    format!("loads[{k}].rise_time"),
                    "must be > 0 s",
                ));
            }
        }
        if l.nodes.iter().any(|&i| i as usize >= nodes) {
            return Err(PeriError::input(
                format!("loads[{k}]"),
                "node index out of range",
            ));
        }
    }
    for (k, p) in fixed.iter().enumerate() {
        if p.nodes.is_empty() {
            return Err(PeriError::input(
                format!("constraints[{k}]"),
                "selects no node",
            ));
        }
        if p.component >= D {
            return Err(PeriError::input(
                format!("constraints[{k}].component"),
                format!("must be < {D}"),
            ));
        }
        let v = match p.motion {
            Motion::Displacement(v) | Motion::Velocity(v) => v,
        };
        if !v.is_finite() {
            return Err(PeriError::input(
                format!("constraints[{k}]"),
                "value is not finite",
            ));
        }
        if p.nodes.iter().any(|&i| i as usize >= nodes) {
            return Err(PeriError::input(
                format!("constraints[{k}]"),
                "node index out of range",
            ));
        }
    }
    Ok(())
}
