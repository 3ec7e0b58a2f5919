//! Peripoint engine: dynamic fracture with bond-based peridynamics (PD) and the Finite Point
//! Method (FPM) on one node cloud, coupled without ghost forces, with adaptive switching of FPM
//! nodes to PD ahead of a crack. SI units throughout. Modules, one concept each:
//! - `geometry`: node clouds, regular grids, crack surfaces (pre-notches);
//! - `neighbours`: cell-list neighbour search (CSR families);
//! - `material`: bond-based material constants and bond energy (PMB);
//! - `bonds`: the SELL-C bond store (partial volumes, notches, no-fail, breaking state);
//! - `surface`: the surface correction of the bond weights (energy method);
//! - `stencil`: the compact slices of regular grid rows (contiguous partner loads);
//! - `pd`: the bond force kernel;
//! - `simd`: the 8 lanes of a slice as one vector value (AVX-512, AVX2 or portable);
//! - `loads`: body forces, amplitudes, prescribed motion;
//! - `fpm`: the FPM operator (clouds, weighted least squares, row slices, traction solve);
//! - `simulation`: a body (PD, FPM or both), its setup and state;
//! - `step`: the stages of a time step (velocity Verlet) and the reference executor;
//! - `runtime`: the team of threads that runs the same stages over chunks (no physics);
//! - `switching`: adaptive switching of FPM nodes to PD (the front, the measures).

// Index loops over lanes and dimensions are the form LLVM vectorises in the kernels; and
// `!(a > b)` on floats is deliberate: it also rejects NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod bonds;
pub mod error;
pub mod fpm;
pub mod geometry;
pub mod krylov;
pub mod loads;
pub mod material;
pub mod neighbours;
pub mod pairs;
pub mod pd;
pub mod runtime;
pub mod simd;
pub mod simulation;
pub mod stencil;
pub mod step;
pub mod surface;
pub mod switching;

pub use error::{PeriError, Result};
pub use simulation::{BodySetup, EnergySample, FpmModel, Materials, PdModel, Simulation};
