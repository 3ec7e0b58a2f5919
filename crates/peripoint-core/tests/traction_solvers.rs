//! The two solvers of the FPM traction conditions (`fpm::block_solver`) on a 3D plate small
//! enough for both: 16 x 12 x 4 nodes at 0.5 mm, every face a traction face (massless boundary
//! nodes), 12 MPa on the top and bottom faces as in the 3D Ha & Bobaru plate (ramped over 10
//! us here). Its block has a band of ~300 after RCM, so the iterative solver (ILUT + GMRES) is
//! the default, and the banded LU is what it must agree with:
//! - for the right-hand side of a step, and again after some massless nodes are released (as
//!   adaptive switching does), both solutions agree to 1e-7 relative;
//! - a 300-step run of the engine gives the same displacements with either, and the
//!   warm-started iterative solves take fewer iterations than one from zero;
//! - the iterative solve, like the banded LU, gives every thread count the same bits (the
//!   team executor against the reference executor is `tests/fpm_3d_operator.rs`).
//!
//! Tolerance: the iterative solve stops at ||D (b - B x)||_2 <= 1e-9 ||D b||_2 (D the row
//! scaling), so ||x - x*||_2 <= cond_2(D B) 1e-9 ||x*||_2. The test measures cond_2 (dense
//! SVD; ~20 on this plate, as on the 80 x 40 x 4 plate's block) and requires it below 100,
//! which makes that bound at most 1e-7; the banded LU's own error is ~cond eps sqrt(n), 1e-13.
//! Run with `cargo test --release`.

use peripoint_core::fpm::{
    BoundaryMode, Face, FpmOperator, TractionSolver, WeightParams, DEFAULT_CLOUD_SIZE_3D,
};
use peripoint_core::geometry::{regular_grid_3d, Centring, NodeCloud, Rectangle};
use peripoint_core::loads::Amplitude;
use peripoint_core::material::Elasticity;
use peripoint_core::{BodySetup, FpmModel, Simulation};

const E: f64 = 65e9;
const NU: f64 = 0.25;
const RHO: f64 = 2235.0;
const H: f64 = 5e-4;
const COUNTS: [usize; 3] = [16, 12, 4];
const LOAD: f64 = 12e6;
const AMPLITUDE: Amplitude = Amplitude::Ramp { rise_time: 10e-6 };
/// The tolerance of the iterative solve (`block_solver::GMRES`) and the condition the test
/// allows (module doc).
const SOLVE_TOL: f64 = 1e-9;
const MAX_CONDITION: f64 = 100.0;

fn plate() -> NodeCloud<3> {
    let hi = std::array::from_fn(|d| (COUNTS[d] - 1) as f64 * H);
    regular_grid_3d([0.0; 3], hi, COUNTS, Centring::Vertex).0
}

/// The outward faces of every boundary node, traction-free except the y faces, pulled apart
/// by `LOAD` (times `AMPLITUDE`).
fn faces(c: &NodeCloud<3>) -> Vec<Face<3>> {
    let hi: [f64; 3] =
        std::array::from_fn(|d| c.coords[d].iter().cloned().fold(f64::MIN, f64::max));
    let mut faces = Vec::new();
    for i in 0..c.len() {
        for d in 0..3 {
            let x = c.coords[d][i];
            for (side, on) in [(-1.0, x < 1e-3 * H), (1.0, x > hi[d] - 1e-3 * H)] {
                if on {
                    let mut normal = [0.0; 3];
                    normal[d] = side;
                    let mut traction = [0.0; 3];
                    if d == 1 {
                        traction[1] = LOAD * side;
                    }
                    faces.push(Face {
                        node: i as u32,
                        normal,
                        spacing: H,
                        traction,
                        amplitude: AMPLITUDE,
                        fitted: false,
                    });
                }
            }
        }
    }
    faces
}

fn operator(c: &NodeCloud<3>) -> FpmOperator<3> {
    let stars: Vec<u32> = (0..c.len() as u32).collect();
    FpmOperator::build(
        c,
        &stars,
        DEFAULT_CLOUD_SIZE_3D,
        WeightParams::default(),
        H,
        &[] as &[Rectangle],
        &faces(c),
        &|_| Elasticity::isotropic_3d(E, NU),
        BoundaryMode::Collocation,
        &vec![[false; 3]; c.len()],
    )
    .unwrap()
}

/// A smooth displacement of about 1 um over the plate.
fn field(c: &NodeCloud<3>) -> Vec<Vec<f64>> {
    (0..3)
        .map(|k| {
            (0..c.len())
                .map(|i| {
                    let x = c.point(i);
                    let phase = 700.0 * x[0] + 300.0 * (k as f64 + 1.0) * x[1] + 900.0 * x[2];
                    1e-6 * (phase + k as f64).sin()
                })
                .collect()
        })
        .collect()
}

/// cond_2 of the traction block with its rows scaled to max |b_ij| = 1 (what the iterative
/// solve sees), from the static system's traction rows.
fn block_condition(op: &FpmOperator<3>, n: usize) -> f64 {
    let massless: Vec<usize> = op.massless_dofs().collect();
    let (ptr, col, val, _) = op.static_system(n, &vec![vec![0.0; n]; 3], &vec![None; 3 * n]);
    let mut position = vec![usize::MAX; 3 * n];
    for (p, &d) in massless.iter().enumerate() {
        position[d] = p;
    }
    let nb = massless.len();
    let mut b = nalgebra::DMatrix::<f64>::zeros(nb, nb);
    for (r, &d) in massless.iter().enumerate() {
        for e in ptr[d]..ptr[d + 1] {
            if position[col[e] as usize] != usize::MAX {
                b[(r, position[col[e] as usize])] += val[e];
            }
        }
        let scale = b.row(r).amax();
        b.row_mut(r).scale_mut(1.0 / scale);
    }
    let s = b.singular_values();
    s.max() / s.min()
}

/// The massless displacements for the right-hand side of a step at `u` (with the massless
/// dofs at 0: the iterative solve from a zero guess), and the iterations taken.
fn solve(op: &FpmOperator<3>, u: &[Vec<f64>]) -> (Vec<f64>, usize) {
    let mut u0 = u.to_vec();
    for d in op.massless_dofs() {
        u0[d % 3][d / 3] = 0.0;
    }
    let mut rhs = Vec::new();
    let iterations = op.solve_tractions(&u0, 5e-6, &mut rhs, &mut Vec::new());
    (rhs, iterations.unwrap().unwrap())
}

/// The relative 2-norm difference of the two operators' massless displacements at `u`.
fn compare(iterative: &FpmOperator<3>, banded: &FpmOperator<3>, u: &[Vec<f64>]) -> f64 {
    let ((x, _), (y, _)) = (solve(iterative, u), solve(banded, u));
    let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|a| a * a).sum::<f64>().sqrt();
    norm(&mut x.iter().zip(&y).map(|(a, b)| a - b)) / norm(&mut y.iter().copied())
}

#[test]
fn both_solvers_give_the_same_boundary_for_a_step_and_after_a_release() {
    let c = plate();
    let n = c.len();
    let mut iterative = operator(&c);
    assert_eq!(iterative.traction_solver(), Some(TractionSolver::Iterative));
    let mut banded = iterative.clone();
    banded.set_traction_solver(TractionSolver::Banded).unwrap();
    assert_eq!(banded.traction_solver(), Some(TractionSolver::Banded));
    let u = field(&c);
    let condition = block_condition(&iterative, n);
    let difference = compare(&iterative, &banded, &u);
    println!("cond_2 {condition:.1}: relative difference {difference:.2e}");
    assert!(condition <= MAX_CONDITION, "cond {condition}");
    assert!(difference <= MAX_CONDITION * SOLVE_TOL, "{difference:e}");

    // Release the massless nodes of the front face with x < 4 h (as switching to PD does):
    // their dofs become known, the rest is solved again, still iteratively.
    let released: Vec<u32> = (iterative.massless.iter().copied())
        .filter(|&i| c.coords[2][i as usize] < 1e-3 * H && c.coords[0][i as usize] < 3.5 * H)
        .collect();
    assert_eq!(released.len(), 48, "4 columns of 12 nodes");
    let before = iterative.massless.len();
    for op in [&mut iterative, &mut banded] {
        op.release_massless(n, &released).unwrap();
        assert_eq!(op.massless.len(), before - released.len());
    }
    assert_eq!(iterative.traction_solver(), Some(TractionSolver::Iterative));
    assert_eq!(banded.traction_solver(), Some(TractionSolver::Banded));
    let condition = block_condition(&iterative, n);
    let difference = compare(&iterative, &banded, &u);
    println!("after the release: cond_2 {condition:.1}: relative difference {difference:.2e}");
    assert!(condition <= MAX_CONDITION, "cond {condition}");
    assert!(difference <= MAX_CONDITION * SOLVE_TOL, "{difference:e}");
}

fn setup(dt: Option<f64>, threads: usize) -> BodySetup<3> {
    let c = plate();
    let faces = faces(&c);
    BodySetup {
        cloud: c,
        density: RHO,
        materials: None,
        pd: None,
        fpm: Some(FpmModel {
            elastic: Elasticity::isotropic_3d(E, NU),
            cloud_size: DEFAULT_CLOUD_SIZE_3D,
            weight: WeightParams::default(),
            spacing: H,
            cuts: vec![],
            faces,
            boundary: BoundaryMode::Collocation,
        }),
        fpm_nodes: vec![],
        loads: vec![],
        prescribed: vec![],
        initial_displacement: None,
        initial_velocity: None,
        dt,
        safety_factor: 0.8,
        damping: 0.0,
        threads,
        energy_every: 10,
        switching: None,
    }
}

#[test]
fn a_run_gives_the_same_motion_with_either_solver() {
    // 300 steps of the loaded plate (c_P 6 km/s across 8 mm, dt ~ 55 ns: the waves cross it
    // twice). Each step's massless displacements differ between the solvers by at most cond
    // SOLVE_TOL relative (<= 1e-7, module doc); the explicit scheme is stable, so the
    // differences of the steps add up at most linearly: N 1e-7 = 3e-5 of the displacement
    // after N = 300 steps.
    let steps = 300;
    let mut iterative = Simulation::new(setup(None, 2)).unwrap();
    assert_eq!(iterative.traction_solver(), Some(TractionSolver::Iterative));
    let mut banded = Simulation::new(setup(Some(iterative.dt()), 2)).unwrap();
    banded.set_traction_solver(TractionSolver::Banded).unwrap();
    assert_eq!(iterative.dt(), banded.dt());
    iterative.run(steps).unwrap();
    banded.run(steps).unwrap();
    let (a, b) = (iterative.displacement(), banded.displacement());
    let size = b
        .iter()
        .flat_map(|c| c.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let mut worst = 0.0f64;
    for c in 0..3 {
        for (x, y) in a[c].iter().zip(b[c]) {
            worst = worst.max((x - y).abs());
        }
    }
    let counts = iterative.traction_solves();
    let mean = counts.iterations as f64 / counts.solves as f64;
    println!(
        "after {steps} steps: |u| {size:.3e} m, difference {worst:.2e} m; iterations per \
         solve {mean:.2} (at most {})",
        counts.max
    );
    assert!(size > 1e-7, "the plate moved: {size:e}");
    assert!(
        worst <= 300.0 * MAX_CONDITION * SOLVE_TOL * size,
        "{worst:e} of {size:e}"
    );
    assert_eq!(counts.solves, steps);
    assert_eq!(banded.traction_solves().iterations, 0);
    // A step's solve from zero takes 6 or 7 iterations on this block (the ILUT-preconditioned
    // residual falls ~1e-2 per iteration); the drift of the last solution, u + dt v, is off by
    // O(dt^2 a), a residual ~1e-3 of b under this load, which saves one or two.
    let cold = solve(
        &operator(&plate()),
        &iterative.displacement().map(|c| c.to_vec()),
    )
    .1;
    println!("from zero: {cold} iterations");
    assert!(
        mean < cold as f64 - 0.5,
        "{mean} iterations per solve, {cold} from zero"
    );

    // The same bits on one thread as on two.
    let mut one = Simulation::new(setup(Some(iterative.dt()), 1)).unwrap();
    one.run(steps).unwrap();
    for (c, two) in a.iter().enumerate() {
        assert!(
            (one.displacement()[c].iter())
                .zip(two.iter())
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "component {c} differs between 1 and 2 threads"
        );
    }
}
