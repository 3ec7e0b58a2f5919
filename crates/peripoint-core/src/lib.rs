//! Peripoint engine: bond-based peridynamics for dynamic fracture (the FPM and the coupling
//! follow). SI units throughout. Modules, one concept each:
//! - `geometry`: node clouds, regular grids, crack surfaces (pre-notches);
//! - `neighbours`: cell-list neighbour search (CSR families);
//! - `material`: bond-based material constants and bond energy (PMB);
//! - `bonds`: the SELL-C bond store (partial volumes, notches, no-fail, breaking state);
//! - `stencil`: the compact slices of regular grid rows (contiguous partner loads);
//! - `pd`: the bond force kernel;
//! - `simd`: the 8 lanes of a slice as one vector value (AVX-512, AVX2 or portable);
//! - `loads`: body forces, amplitudes, prescribed motion;
//! - `integrate`: velocity Verlet node loops;
//! - `simulation`: a body (PD, FPM or both) and its time loop;
//! - `switching`: adaptive switching of FPM nodes to PD (the front, the measures);
//! - `placement`: keeping the team's threads on distinct CPUs;
//! - `team`: the barrier and work counter of the threads that run the time loop together.

// Index loops over lanes and dimensions are the form LLVM vectorises in the kernels; and
// `!(a > b)` on floats is deliberate: it also rejects NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod bonds;
pub mod error;
pub mod fpm;
pub mod geometry;
pub mod integrate;
pub mod loads;
pub mod material;
pub mod neighbours;
pub mod pd;
pub mod placement;
pub mod simd;
pub mod simulation;
pub mod stencil;
pub mod switching;
pub mod team;

pub use error::{PeriError, Result};
pub use simulation::{BodySetup, EnergySample, FpmModel, PdModel, Simulation};
