//! Quick timing of the bare PD loop on the Ha & Bobaru grid (no Python): `cargo run --release
//! --example kernel_speed -- DX_MM STEPS THREADS`. The full benchmark lives in benches/.
use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, Segment};
use peripoint_core::loads::{Amplitude, BodyLoad};
use peripoint_core::material::Pmb;
use peripoint_core::{BodySetup, PdModel, Simulation};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dx_mm: f64 = args.get(1).map_or(0.25, |s| s.parse().unwrap());
    let steps: u64 = args.get(2).map_or(1840, |s| s.parse().unwrap());
    let threads: usize = args.get(3).map_or(0, |s| s.parse().unwrap());
    let dx = dx_mm * 1e-3;
    let delta = 4.0 * dx;
    let (nx, ny) = ((0.1 / dx).round() as usize, (0.04 / dx).round() as usize);
    let t0 = Instant::now();
    let (cloud, h) = regular_grid_2d([0.0, 0.0], [0.1, 0.04], [nx, ny], Centring::Cell, 1.0);
    let n = cloud.len();
    let top: Vec<u32> = (0..n as u32).filter(|&i| i as usize >= n - nx).collect();
    let bot: Vec<u32> = (0..nx as u32).collect();
    let mut no_fail = vec![false; n];
    for &i in top.iter().chain(&bot) {
        no_fail[i as usize] = true;
    }
    let b = 12e6 / h[1];
    let cuts: Vec<Box<dyn CrackSurface<2>>> = vec![Box::new(Segment {
        p: [0.0, 0.02],
        q: [0.05, 0.02],
    })];
    let setup = BodySetup {
        cloud,
        density: 2235.0,
        materials: None,
        pd: Some(PdModel {
            material: Pmb::plane_stress(65e9, 204.0, 1.0, delta).into(),
            horizon: delta,
            spacing: dx,
            cuts,
            no_fail,
            breaking: true,
            bonds_past_horizon: true,
            surface_correction: None,
        }),
        fpm: None,
        fpm_nodes: vec![],
        damping: 0.0,
        loads: vec![
            BodyLoad {
                nodes: top,
                value: [0.0, b],
                amplitude: Amplitude::Step,
            },
            BodyLoad {
                nodes: bot,
                value: [0.0, -b],
                amplitude: Amplitude::Step,
            },
        ],
        prescribed: vec![],
        initial_displacement: None,
        initial_velocity: None,
        dt: Some(25e-9),
        safety_factor: 0.8,
        threads,
        energy_every: 20,
        switching: None,
    };
    let mut sim = Simulation::new(setup).unwrap();
    let setup_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    sim.run(steps).unwrap();
    let loop_s = t1.elapsed().as_secs_f64();
    let bonds = sim.bonds().unwrap().directed_bonds as f64;
    println!(
        "nodes {n} directed bonds {bonds} steps {steps} threads {} setup {setup_s:.2}s loop {loop_s:.2}s -> {:.0} M bond updates/s, {:.1} B/bond, broken {}",
        sim.threads(),
        bonds * steps as f64 / loop_s / 1e6,
        sim.bonds().unwrap().bytes_per_bond(),
        sim.bonds().unwrap().broken_bonds()
    );
    println!("thread 0 phases: {:?}", sim.phase_seconds());
    let b = sim.bonds().unwrap();
    println!(
        "stencil slices {} of {}, {} stencil tables",
        b.stencils.stencil_slices(),
        b.slices(),
        b.stencils.start.len() - 1
    );
}
