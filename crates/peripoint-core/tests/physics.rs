//! Physics checks of the PD engine: stable step, rigid motions, strain energy, energy
//! conservation and wave speed. Run with `cargo test --release`.

use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, NodeCloud};
use peripoint_core::loads::{Amplitude, BodyLoad, Motion, Prescribed};
use peripoint_core::material::Pmb;
use peripoint_core::{BodySetup, PdModel, Simulation};

const E: f64 = 65e9;
const RHO: f64 = 2235.0;
const G0: f64 = 204.0;

fn plate(lx: f64, ly: f64, dx: f64, delta: f64) -> (NodeCloud<2>, usize, usize) {
    let (nx, ny) = ((lx / dx).round() as usize, (ly / dx).round() as usize);
    let (c, _) = regular_grid_2d([0.0, 0.0], [lx, ly], [nx, ny], Centring::Cell, 1e-3).unwrap();
    let _ = delta;
    (c, nx, ny)
}

fn setup(cloud: NodeCloud<2>, dx: f64, delta: f64) -> BodySetup<2> {
    let n = cloud.len();
    BodySetup {
        cloud,
        density: RHO,
        pd: Some(PdModel {
            material: Pmb::plane_stress(E, G0, 1e-3, delta).unwrap(),
            horizon: delta,
            spacing: dx,
            cuts: Vec::<Box<dyn CrackSurface<2>>>::new(),
            no_fail: vec![false; n],
            breaking: false,
        }),
        fpm: None,
        fpm_nodes: vec![],
        damping: 0.0,
        loads: vec![],
        prescribed: vec![],
        initial_displacement: None,
        initial_velocity: None,
        dt: None,
        safety_factor: 0.8,
        threads: 0,
        energy_every: 10,
        switching: None,
    }
}

#[test]
fn stable_time_step_matches_spec_table() {
    // SPEC 1.5: delta = 1 mm, m = 4 -> 67.3 ns; delta = 3 mm, m = 3 -> 208.7 ns.
    for (dx, delta, expected) in [(0.25e-3, 1e-3, 67.3e-9), (1e-3, 3e-3, 208.7e-9)] {
        let (c, _, _) = plate(0.02, 0.02, dx, delta);
        let sim = Simulation::new(setup(c, dx, delta)).unwrap();
        let rel = sim.dt_stable() / expected - 1.0;
        println!("dx {dx}: dt_stable {:.2} ns", sim.dt_stable() * 1e9);
        assert!(
            rel.abs() < 2e-3,
            "dx {dx}: dt_stable {} vs {expected}",
            sim.dt_stable()
        );
    }
}

#[test]
fn time_step_above_stable_is_refused() {
    let (c, _, _) = plate(0.02, 0.01, 1e-3, 3e-3);
    let mut s = setup(c, 1e-3, 3e-3);
    s.dt = Some(250e-9);
    let err = Simulation::new(s)
        .err()
        .expect("dt above the stable step must be refused");
    assert!(err.to_string().starts_with("time.dt"), "{err}");
}

fn max_norm(f: &[Vec<f64>; 2]) -> f64 {
    f[0].iter()
        .zip(&f[1])
        .map(|(a, b)| a.hypot(*b))
        .fold(0.0, f64::max)
}

#[test]
fn rigid_motions_give_zero_force() {
    let (dx, delta) = (1e-3, 3e-3);
    let (c, _, _) = plate(0.04, 0.02, dx, delta);
    let x = c.coords.clone();
    let mut sim = Simulation::new(setup(c, dx, delta)).unwrap();
    let n = sim.nodes();
    // Force scale: a uniform strain of 1e-3 at a free edge.
    let strain = [
        x[0].iter().map(|v| 1e-3 * v).collect::<Vec<_>>(),
        vec![0.0; n],
    ];
    let scale = max_norm(&sim.internal_force(&strain).unwrap());
    let translation = [vec![3.7e-4; n], vec![-1.1e-4; n]];
    let f = max_norm(&sim.internal_force(&translation).unwrap());
    // Zero to round-off: the kernel's 1/|xi + eta| (rsqrt and Newton steps) differs from the
    // stored 1/|xi| by a few ulp, so each bond keeps about 1e-16 w, against 1e-3 w per bond
    // for the strain; summed over a family at an edge that is a few 1e-12 of the scale.
    assert!(f / scale < 1e-10, "translation: {}", f / scale);
    // Small rigid rotation (exact: PMB stretch is rotation invariant).
    let th: f64 = 1e-3;
    let (cs, sn) = (th.cos(), th.sin());
    let rot = [
        (0..n)
            .map(|i| (cs - 1.0) * x[0][i] - sn * x[1][i])
            .collect::<Vec<_>>(),
        (0..n)
            .map(|i| sn * x[0][i] + (cs - 1.0) * x[1][i])
            .collect::<Vec<_>>(),
    ];
    let f = max_norm(&sim.internal_force(&rot).unwrap());
    assert!(f / scale < 1e-9, "rotation: {}", f / scale);
}

#[test]
fn uniform_strain_stores_plane_stress_energy() {
    // SPEC 1.2: W_PD / W_theory = 1.016 (uniaxial strain), 1.004 (shear) for delta = 1 mm, m = 4.
    let (dx, delta) = (0.25e-3, 1e-3);
    let (c, _, _) = plate(0.01, 0.01, dx, delta);
    let x = c.coords.clone();
    let mut sim = Simulation::new(setup(c, dx, delta)).unwrap();
    let n = sim.nodes();
    let bulk: Vec<usize> = (0..n)
        .filter(|&i| {
            x[0][i].min(0.01 - x[0][i]) > 1.5 * delta && x[1][i].min(0.01 - x[1][i]) > 1.5 * delta
        })
        .collect();
    assert!(bulk.len() > 100);
    let nu = 1.0 / 3.0;
    let c11 = E / (1.0 - nu * nu);
    let g = E / (2.0 * (1.0 + nu));
    let eps = 1e-4;
    let cases: [(&str, [Vec<f64>; 2], f64); 3] = [
        (
            "uniaxial strain",
            [x[0].iter().map(|v| eps * v).collect(), vec![0.0; n]],
            0.5 * c11 * eps * eps,
        ),
        (
            "simple shear",
            [x[1].iter().map(|v| eps * v).collect(), vec![0.0; n]],
            0.5 * g * eps * eps,
        ),
        (
            "biaxial",
            [
                x[0].iter().map(|v| eps * v).collect(),
                x[1].iter().map(|v| eps * v).collect(),
            ],
            E / (1.0 - nu) * eps * eps,
        ),
    ];
    for (name, u, theory) in cases {
        let w = sim.strain_energy_density(&u).unwrap();
        println!(
            "{name}: W_PD/W_theory at a bulk node = {:.4}",
            w[bulk[bulk.len() / 2]] / theory
        );
        for &i in &bulk {
            let r = w[i] / theory;
            assert!(
                (r - 1.0).abs() < 0.03,
                "{name}: W_PD/W_theory = {r} at node {i}"
            );
        }
    }
}

#[test]
fn energy_is_conserved_without_breaking() {
    // Coarse Ha & Bobaru plate under the 12 MPa step traction, no breaking, 2,000 steps.
    let (dx, delta) = (1e-3, 3e-3);
    let (c, nx, _) = plate(0.1, 0.04, dx, delta);
    let n = c.len();
    let mut s = setup(c, dx, delta);
    let top: Vec<u32> = ((n - nx) as u32..n as u32).collect();
    let bot: Vec<u32> = (0..nx as u32).collect();
    s.loads = vec![
        BodyLoad {
            nodes: top,
            value: [0.0, 12e6 / dx],
            amplitude: Amplitude::Step,
        },
        BodyLoad {
            nodes: bot,
            value: [0.0, -12e6 / dx],
            amplitude: Amplitude::Step,
        },
    ];
    s.dt = Some(50e-9);
    let mut sim = Simulation::new(s).unwrap();
    sim.run(2000).unwrap();
    let h = sim.take_energy_history();
    let wmax = h.iter().map(|e| e.external_work.abs()).fold(0.0, f64::max);
    assert!(wmax > 0.0);
    let worst = h
        .iter()
        .map(|e| (e.kinetic + e.elastic - e.external_work).abs() / wmax)
        .fold(0.0, f64::max);
    println!(
        "energy balance: worst relative error {worst:.2e} over {} samples",
        h.len()
    );
    for e in &h {
        let err = (e.kinetic + e.elastic - e.external_work).abs() / wmax;
        assert!(err < 1e-3, "step {}: balance error {err}", e.step);
    }
}

#[test]
fn longitudinal_wave_travels_at_the_plane_stress_speed() {
    // u_y = 0 everywhere (uniaxial strain): a Gaussian pulse in u_x splits and travels at
    // c_d = sqrt(E / (rho (1 - nu^2))) = 5720 m/s (SPEC 4.2).
    let (dx, delta) = (1e-3, 3e-3);
    let (lx, ly) = (0.3, 0.03);
    let (c, _, _) = plate(lx, ly, dx, delta);
    let x = c.coords.clone();
    let n = c.len();
    let (x0, w) = (0.08, 0.01);
    let mut s = setup(c, dx, delta);
    s.initial_displacement = Some([
        x[0].iter()
            .map(|v| 1e-6 * (-((v - x0) / w).powi(2)).exp())
            .collect(),
        vec![0.0; n],
    ]);
    s.prescribed = vec![Prescribed {
        nodes: (0..n as u32).collect(),
        component: 1,
        motion: Motion::Displacement(0.0),
    }];
    s.dt = Some(100e-9);
    let mut sim = Simulation::new(s).unwrap();
    // Centroid of u_x^2 of the right-going pulse.
    let centroid = |sim: &Simulation<2>, from: f64| {
        let u = sim.displacement();
        let (mut m, mut mx) = (0.0, 0.0);
        for i in 0..n {
            if x[0][i] > from && (x[1][i] - 0.5 * ly).abs() < 2.0 * dx {
                let e = u[0][i] * u[0][i];
                m += e;
                mx += e * x[0][i];
            }
        }
        mx / m
    };
    sim.run(100).unwrap(); // 10 us
    let (t1, p1) = (sim.time(), centroid(&sim, x0));
    sim.run(200).unwrap(); // 30 us
    let (t2, p2) = (sim.time(), centroid(&sim, 0.17));
    let speed = (p2 - p1) / (t2 - t1);
    let cd = (E / (RHO * (1.0 - 1.0 / 9.0))).sqrt();
    println!("wave speed {speed:.1} m/s, theory {cd:.1} m/s");
    assert!(
        (speed / cd - 1.0).abs() < 0.05,
        "wave speed {speed} m/s vs {cd} m/s"
    );
}
