//! The Finite Point Method (Oñate, Perazzo & Miquel 2001): strong-form collocation of
//! linear elasticity with fixed weighted least squares on clouds of nearby nodes.
//! - `clouds`: which nodes each star node fits over (nearest visible nodes);
//! - `wls`: the quadratic least-squares fit and its derivative rows at the star;
//! - `operator`: the assembled sparse Navier operator with the stabilised boundary rows;
//! - `interface`: material interfaces (one-sided clouds, a layer collocating the traction's
//!   continuity);
//! - `block_solver`: the solve of its traction conditions, by `banded` LU or by `gmres`
//!   preconditioned with `ilut`;
//! - `row_slices`: its dynamic rows in the SELL-8 layout of the time loop.

pub mod banded;
pub mod block_solver;
pub mod clouds;
pub mod gmres;
pub mod ilut;
mod interface;
pub mod operator;
pub mod row_slices;
pub mod wls;

pub use block_solver::{SolveCounts, TractionSolver};
pub use clouds::DEFAULT_CLOUD_SIZE_3D;
pub use clouds::{build_clouds, Clouds};
pub use operator::{BoundaryMode, Face, FpmOperator};
pub use wls::{derivative_rows, Basis, DerivativeRows, Quadratic, Row, WeightParams};
