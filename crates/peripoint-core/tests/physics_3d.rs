//! Bond-based PD in 3D (the engine over D = 3): the PMB constants of Silling & Askari 2005
//! (`Pmb::three_d`, nu = 1/4) on a regular box grid store the elastic energy of linear
//! elasticity up to the discretisation's known factor, the stable step is Silling & Askari's,
//! rigid translations cost nothing, and the time loop runs. Each tolerance is derived in a
//! comment. Run with `cargo test --release`.

use peripoint_core::geometry::{regular_grid_3d, Centring, NodeCloud};
use peripoint_core::material::Pmb;
use peripoint_core::{BodySetup, PdModel, Simulation};

const E: f64 = 65e9;
const G0: f64 = 204.0;

/// A cube of n^3 nodes at spacing dx, delta = 3 dx, PMB 3D, no loads.
fn cube(n: usize, dx: f64) -> (Simulation<3>, NodeCloud<3>) {
    block([n; 3], dx, 3.0, None)
}

/// A box of nodes[0] x nodes[1] x nodes[2] cells of side dx, delta = m dx, PMB 3D, no loads;
/// `surface_correction` as `PdModel`'s.
fn block(
    nodes: [usize; 3],
    dx: f64,
    m: f64,
    surface_correction: Option<f64>,
) -> (Simulation<3>, NodeCloud<3>) {
    let side = nodes.map(|k| k as f64 * dx);
    let (cloud, _) = regular_grid_3d([0.0; 3], side, nodes, Centring::Cell);
    let delta = m * dx;
    let setup = BodySetup {
        cloud: cloud.clone(),
        density: 2235.0,
        materials: None,
        pd: Some(PdModel {
            material: Pmb::three_d(E, G0, delta).into(),
            horizon: delta,
            spacing: dx,
            cuts: vec![],
            no_fail: vec![false; cloud.len()],
            breaking: true,
            bonds_past_horizon: true,
            surface_correction,
        }),
        fpm: None,
        fpm_nodes: vec![],
        loads: vec![],
        prescribed: vec![],
        initial_displacement: None,
        initial_velocity: None,
        dt: None,
        safety_factor: 0.8,
        damping: 0.0,
        threads: 2,
        energy_every: 10,
        switching: None,
    };
    (Simulation::new(setup).unwrap(), cloud)
}

#[test]
fn uniform_strain_stores_the_energy_of_linear_elasticity() {
    // delta = 3 dx, c = 12E/(pi delta^4), nu = 1/4 (lambda = mu = 0.4 E). A node with a
    // complete family stores W = 1/4 sum_j c s_j^2 |xi_j| beta_j V_j under a uniform strain; the
    // direct sum over the lattice points within delta + dx/2 (linear partial volumes, as in 2D)
    // gives W / W_theory = 1.0622 (isotropic expansion, W = 9K eps^2/2 = 3E eps^2), 1.0703
    // (uniaxial strain, (lambda + 2 mu) eps^2 / 2 = 0.6 E eps^2) and 1.0500 (simple shear,
    // mu eps^2 / 2 = 0.2 E eps^2); with full volumes instead 1.1208, 1.0564 and 1.2175, and
    // with the 2D constant in place of the 3D one the ratios are off by the factor
    // (9E/(pi h delta^3)) / (12E/(pi delta^4)) = 3 delta / (4 h), far from 1. The engine's
    // geometrically exact stretch moves the ratio from the linear sum by O(eps) = 1e-4: each
    // bulk node must be within 5e-4 of the quoted value.
    let (n, dx) = (12, 0.5e-3);
    let (mut sim, cloud) = cube(n, dx);
    let x = &cloud.coords;
    let eps = 1e-4;
    let side = n as f64 * dx;
    // Complete families: 3.5 dx (the family radius) and a quarter spacing from every face.
    let bulk: Vec<usize> = (0..cloud.len())
        .filter(|&i| (0..3).all(|d| x[d][i].min(side - x[d][i]) > 3.75 * dx))
        .collect();
    assert_eq!(bulk.len(), 4 * 4 * 4);
    let zero = vec![0.0; cloud.len()];
    let scaled = |d: usize| x[d].iter().map(|v| eps * v).collect::<Vec<f64>>();
    let cases = [
        (
            "isotropic",
            [scaled(0), scaled(1), scaled(2)],
            3.0 * E,
            1.0622,
        ),
        (
            "uniaxial strain",
            [scaled(0), zero.clone(), zero.clone()],
            0.6 * E,
            1.0703,
        ),
        (
            "simple shear",
            [scaled(1), zero.clone(), zero.clone()],
            0.2 * E,
            1.0500,
        ),
    ];
    for (name, u, modulus, want) in cases {
        let w = sim.strain_energy_density(&u).unwrap();
        for &i in &bulk {
            let ratio = w[i] / (modulus * eps * eps);
            assert!(
                (ratio - want).abs() < 5e-4,
                "{name}: W_PD/W_theory = {ratio} at node {i}, expected {want}"
            );
        }
    }
}

/// W_PD / W_classical at every node under the uniaxial strain eps along `axis` (classical:
/// M eps^2 / 2 with M = lambda + 2 mu = 6E/5).
fn uniaxial_energy_ratios(sim: &mut Simulation<3>, cloud: &NodeCloud<3>, axis: usize) -> Vec<f64> {
    let eps = 1e-7;
    let u: [Vec<f64>; 3] = std::array::from_fn(|d| {
        let k = if d == axis { eps } else { 0.0 };
        cloud.coords[d].iter().map(|v| k * v).collect()
    });
    let w = sim.strain_energy_density(&u).unwrap();
    w.iter().map(|w| w / (0.5 * 1.2 * E * eps * eps)).collect()
}

#[test]
fn the_surface_correction_gives_the_bulk_exactly_the_classical_energy_of_uniaxial_strain() {
    // Inside a body every node has the same factor g = M eps^2 / (2 W_PD) along each axis
    // (crate surface), so a node whose partners' families are complete as well (7 dx, two
    // family radii, from every face) gets G = g on every bond and stores exactly M eps^2 / 2.
    // The engine's stretch is the exact one, off the linearised stretch of the factors by
    // O(eps) = 1e-7 relative: every such node within 1e-6. Uncorrected the lattice sum gives
    // 1.0703 (`uniform_strain_stores_the_energy_of_linear_elasticity`).
    let (n, dx) = (16, 0.5e-3);
    let (mut sim, cloud) = block([n; 3], dx, 3.0, Some(1.2 * E));
    let x = &cloud.coords;
    let side = n as f64 * dx;
    let deep: Vec<usize> = (0..cloud.len())
        .filter(|&i| (0..3).all(|d| x[d][i].min(side - x[d][i]) > 7.25 * dx))
        .collect();
    assert_eq!(deep.len(), 8);
    for axis in 0..3 {
        let ratio = uniaxial_energy_ratios(&mut sim, &cloud, axis);
        for &i in &deep {
            assert!(
                (ratio[i] - 1.0).abs() < 1e-6,
                "axis {axis}: W_PD / W_classical = {} at node {i}",
                ratio[i]
            );
        }
    }
}

#[test]
fn the_surface_correction_of_a_plate_four_nodes_thick_is_the_energy_methods() {
    // The benchmark's 3D plate has 4 nodes through its thickness and delta = 4 dx: no node has
    // a complete family. Under a uniaxial strain the PD energy density of a node away from the
    // plate's edges (two family radii, 9 dx) depends only on its layer. The quoted ratios to
    // the classical M eps^2 / 2 are a lattice sum written apart from the engine (numpy over the
    // same bonds: linear partial volumes, the continuum value pi delta^4 / 5 of sum w n_a^4 |xi|
    // per unit c, the energy method's factors with the mean rule and the ellipsoid; crate
    // surface). In-plane the faces hold 0.672 of the classical energy and the inner layers
    // 0.887; corrected, 0.990 and 1.120 (the bonds between layers take the mean of a face
    // factor 1/0.672 and an inner one 1/0.887, which overshoots inside): the plate's in-plane
    // stiffness goes from 0.78 to 1.055 of the classical one. Through the thickness the four
    // layers are too few for the method: 0.444 and 0.214 become 0.882 and 0.428. The quotes
    // have six digits (5e-7) and the engine's exact stretch is off the linear one by O(eps) =
    // 1e-7: within 2e-6. The geometric mean in place of the mean (0.984, 1.114) or the node's
    // own factor on its bonds (1 on every layer) fail.
    let (nodes, dx, m) = ([24, 24, 4], 0.5e-3, 4.0);
    let (mut plain, cloud) = block(nodes, dx, m, None);
    let (mut corrected, _) = block(nodes, dx, m, Some(1.2 * E));
    let x = &cloud.coords;
    let away_from_edges: Vec<usize> = (0..cloud.len())
        .filter(|&i| (0..2).all(|d| x[d][i].min(24.0 * dx - x[d][i]) > 9.0 * dx))
        .collect();
    assert_eq!(away_from_edges.len(), 6 * 6 * 4);
    // Per axis, (face, inner layer): uncorrected, corrected.
    let lattice = [
        ([0.672191, 0.887418], [0.989586, 1.119886]),
        ([0.672191, 0.887418], [0.989586, 1.119886]),
        ([0.443582, 0.214316], [0.881526, 0.428287]),
    ];
    for (axis, (want_plain, want_corrected)) in lattice.iter().enumerate() {
        let before = uniaxial_energy_ratios(&mut plain, &cloud, axis);
        let after = uniaxial_energy_ratios(&mut corrected, &cloud, axis);
        for &i in &away_from_edges {
            let layer = (x[2][i] / dx) as usize;
            let inner = usize::from(layer == 1 || layer == 2);
            for (got, want, what) in [
                (before[i], want_plain[inner], "uncorrected"),
                (after[i], want_corrected[inner], "corrected"),
            ] {
                assert!(
                    (got - want).abs() < 2e-6,
                    "axis {axis}, layer {layer}: {what} {got}, lattice sum {want}"
                );
            }
        }
    }
}

#[test]
fn stable_time_step_is_the_silling_askari_bound_in_3d() {
    // dt_crit = sqrt(2 rho / sum_j V_j c beta_j / |xi_j|) (Silling & Askari 2005), smallest at
    // a node with a complete family. The lattice sum for dx = 0.5 mm, delta = 3 dx,
    // c = 12E/(pi delta^4) and linear partial volumes gives 81.8211 ns; the engine evaluates the
    // same sum, so it must agree to half a unit of the last digit quoted, 5e-5 ns. Wrong models
    // miss by far more: full volumes give 80.0613 ns, the 2D constant 9E/(pi h delta^3) with
    // h = dx 54.5474 ns.
    let (sim, _) = cube(12, 0.5e-3);
    let dt = sim.dt_stable();
    assert!(
        (dt - 81.8211e-9).abs() < 5e-5 * 1e-9,
        "dt_stable {:.5} ns",
        dt * 1e9
    );
}

#[test]
fn a_rigid_translation_gives_zero_force() {
    // xi + eta = xi exactly when every node moves by the same vector: zero stretch, zero
    // force, to round-off of the subtraction u_j - u_i (exact here). The force scale is that of
    // a uniform strain of 1e-3 at the faces.
    let (mut sim, cloud) = cube(10, 0.5e-3);
    let n = cloud.len();
    let strain: [Vec<f64>; 3] =
        std::array::from_fn(|d| cloud.coords[d].iter().map(|v| 1e-3 * v).collect());
    let max = |f: &[Vec<f64>; 3]| f.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    let scale = max(&sim.internal_force(&strain).unwrap());
    let shift = [vec![3.7e-4; n], vec![-1.1e-4; n], vec![2.3e-4; n]];
    let f = max(&sim.internal_force(&shift).unwrap());
    assert!(
        scale > 0.0 && f / scale < 1e-11,
        "translation: {:e}",
        f / scale
    );
}

#[test]
fn a_3d_body_expanding_past_s0_breaks_bonds_and_keeps_its_momentum() {
    // 16 nodes a row fill whole slices: the body evaluates pairs (`peripoint_core::pairs`).
    // From a uniform expansion of s0/2 at a strain rate of 2000/s about the centre, the
    // stretch of the bonds passes s0 within the run (about 30 steps of some 50 ns), so bonds
    // break; without loads the total momentum stays zero up to the rounding of the sums
    // (pairs add f and -f): 1e-14 of sum |momentum|, as in 2D.
    let (n, dx) = (16, 0.5e-3);
    let (mut sim, cloud) = cube(n, dx);
    assert!(sim.evaluates_pairs());
    let s0 = Pmb::three_d(E, G0, 3.0 * dx).critical_stretch;
    let centre = 0.5 * n as f64 * dx;
    let field = |k: f64| -> [Vec<f64>; 3] {
        std::array::from_fn(|d| cloud.coords[d].iter().map(|v| k * (v - centre)).collect())
    };
    sim.set_displacement(&field(0.5 * s0)).unwrap();
    sim.set_velocity(&field(2000.0)).unwrap();
    let before = sim.bonds().unwrap().broken_bonds();
    let momentum = |sim: &Simulation<3>| -> ([f64; 3], f64) {
        let (vol, v) = (sim.volumes(), sim.velocity());
        let total = std::array::from_fn(|d| (0..sim.nodes()).map(|i| vol[i] * v[d][i]).sum());
        let scale = (0..sim.nodes())
            .map(|i| vol[i] * (0..3).map(|d| v[d][i].abs()).sum::<f64>())
            .sum();
        (total, scale)
    };
    let (_, scale) = momentum(&sim);
    sim.run(60).unwrap();
    assert!(sim.bonds().unwrap().broken_bonds() > before);
    let (after, _) = momentum(&sim);
    for (d, p) in after.iter().enumerate() {
        assert!(
            p.abs() / scale < 1e-14,
            "momentum {d}: {:e} of its scale",
            p.abs() / scale
        );
    }
}
