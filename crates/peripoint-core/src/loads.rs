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

/// The checks that guard the engine itself: every load and constraint selects nodes of this
/// body and a displacement component it has. The values (finite, ramps with a positive rise
/// time) are the case schema's to check (`loads`, `constraints`).
pub(crate) fn validate<const D: usize>(
    loads: &[BodyLoad<D>],
    fixed: &[Prescribed],
    nodes: usize,
) -> Result<()> {
    let selects = |key: String, selected: &[u32]| {
        if selected.is_empty() {
            Err(PeriError::input(key, "selects no node"))
        } else if selected.iter().any(|&i| i as usize >= nodes) {
            Err(PeriError::input(key, "node index out of range"))
        } else {
            Ok(())
        }
    };
    for (k, l) in loads.iter().enumerate() {
        debug_assert!(l.value.iter().all(|v| v.is_finite()));
        debug_assert!(match l.amplitude {
            Amplitude::Ramp { rise_time } => rise_time > 0.0,
            Amplitude::Step => true,
        });
        selects(format!("loads[{k}]"), &l.nodes)?;
    }
    for (k, p) in fixed.iter().enumerate() {
        selects(format!("constraints[{k}]"), &p.nodes)?;
        if p.component >= D {
            return Err(PeriError::input(
                format!("constraints[{k}].component"),
                format!("must be < {D}"),
            ));
        }
    }
    Ok(())
}
