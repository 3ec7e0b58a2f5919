//! Helpers shared by the integration tests; each test crate uses some of them.
#![allow(dead_code)]

/// A seeded stream of numbers uniform in [-1, 1): Knuth's MMIX linear congruential generator,
/// its top 53 bits. Seeded, so every run perturbs the same clouds the same way.
pub fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// The nodes of a regular 3D grid in the order x fastest, then y, then z, whatever the
/// engine's node order (`geometry::NODE_ORDER_3D`): a seeded stream drawn node by node in this
/// order gives each grid position the same numbers.
pub fn x_then_y_then_z(coords: &[Vec<f64>; 3]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..coords[0].len()).collect();
    order.sort_by(|&a, &b| {
        (coords[2][a], coords[1][a], coords[0][a])
            .partial_cmp(&(coords[2][b], coords[1][b], coords[0][b]))
            .expect("finite coordinates")
    });
    order
}

/// A notched PD plate of `counts` nodes (dx = 0.5 mm, delta = 3 dx, a notch from the left edge
/// over 0.4 of the width) whose halves fly apart (v_y = +-8 m/s, with `shear`, v_x = 0.5 m/s
/// sin(400 x / m)): bonds break from the notch tip within a hundred steps.
pub fn breaking_plate(
    counts: [usize; 2],
    shear: bool,
    threads: usize,
    energy_every: u64,
) -> peripoint_core::Simulation<2> {
    use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, Segment};
    use peripoint_core::material::Pmb;
    use peripoint_core::{BodySetup, PdModel, Simulation};
    let dx = 0.5e-3;
    let [nx, ny] = counts;
    let (cloud, _) = regular_grid_2d(
        [0.0, 0.0],
        [nx as f64 * dx, ny as f64 * dx],
        [nx, ny],
        Centring::Cell,
        1e-3,
    );
    let n = cloud.len();
    let yc = 0.5 * ny as f64 * dx;
    let v = [
        cloud.coords[0]
            .iter()
            .map(|&x| if shear { 0.5 * (x * 400.0).sin() } else { 0.0 })
            .collect(),
        cloud.coords[1]
            .iter()
            .map(|&y| 8.0 * (y - yc).signum())
            .collect(),
    ];
    Simulation::new(BodySetup {
        cloud,
        density: 2235.0,
        materials: None,
        pd: Some(PdModel {
            material: Pmb::plane_stress(65e9, 204.0, 1e-3, 3.0 * dx).into(),
            horizon: 3.0 * dx,
            spacing: dx,
            cuts: vec![Box::new(Segment {
                p: [-dx, yc],
                q: [0.4 * nx as f64 * dx, yc],
            }) as Box<dyn CrackSurface<2>>],
            no_fail: vec![false; n],
            breaking: true,
            bonds_past_horizon: true,
            surface_correction: None,
        }),
        fpm: None,
        fpm_nodes: vec![],
        loads: vec![],
        prescribed: vec![],
        initial_displacement: None,
        initial_velocity: Some(v),
        dt: None,
        safety_factor: 0.8,
        damping: 0.0,
        threads,
        energy_every,
        switching: None,
    })
    .unwrap()
}
