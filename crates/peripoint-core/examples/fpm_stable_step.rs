//! Timing of the FPM stable-step estimate (`FpmOperator::spectral_radius`) on a coupled plate:
//! 100 x 40 mm on an NX x (2 NX / 5) cell-centred grid (NX = 400: h = 0.25 mm, 64,000 nodes), a
//! PD strip across the mid-height (15 of 160 rows, 9.4 % of the nodes) and FPM elsewhere,
//! 13-node clouds, traction-free faces on the top and bottom edges (massless boundary nodes).
//! Prints the default estimate and its time, the time of one operator product, the former 400
//! power iterations (on the same operator) and, for each DIM:RESTARTS given, that estimate.
//!
//! `cargo run --release --example fpm_stable_step [-- THREADS [NX [DIM:RESTARTS ...]]]`
//! (THREADS 0: rayon's default).
use peripoint_core::fpm::{BoundaryMode, Face, FpmOperator, WeightParams};
use peripoint_core::geometry::{regular_grid_2d, Centring, Segment};
use peripoint_core::krylov::KrylovParams;
use peripoint_core::loads::Amplitude;
use peripoint_core::material::{Elasticity, Plane};
use std::time::Instant;

const RHO: f64 = 2235.0;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let threads: usize = args.first().map_or(0, |s| s.parse().unwrap());
    let nx: usize = args.get(1).map_or(400, |s| s.parse().unwrap());
    let extra: Vec<KrylovParams> = args
        .iter()
        .skip(2)
        .map(|a| {
            let (d, r) = a.split_once(':').expect("DIM:RESTARTS");
            KrylovParams {
                dim: d.parse().unwrap(),
                max_restarts: r.parse().unwrap(),
                ..KrylovParams::default()
            }
        })
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();

    let ny = 2 * nx / 5;
    let (cloud, h) = regular_grid_2d([0.0, 0.0], [0.1, 0.04], [nx, ny], Centring::Cell, 1e-3);
    let n = cloud.len();
    let row = |i: u32| i as usize / nx;
    let half = 15 * ny / 320;
    let pd_rows = ny / 2 - half..ny / 2 + half + 1;
    let stars: Vec<u32> = (0..n as u32)
        .filter(|&i| !pd_rows.contains(&row(i)))
        .collect();
    let faces: Vec<Face<2>> = stars
        .iter()
        .filter(|&&i| row(i) == 0 || row(i) == ny - 1)
        .map(|&i| Face {
            node: i,
            normal: [0.0, if row(i) == 0 { -1.0 } else { 1.0 }],
            spacing: h[0],
            traction: [0.0, 0.0],
            amplitude: Amplitude::Step,
            fitted: false,
        })
        .collect();
    let fixed = vec![[false; 2]; n];
    let t = Instant::now();
    let op = pool.install(|| {
        FpmOperator::build(
            &cloud,
            &stars,
            13,
            WeightParams::default(),
            h[0],
            &[Segment {
                p: [0.0, 0.02],
                q: [0.05, 0.02],
            }],
            &faces,
            &|_| Elasticity::isotropic_2d(65e9, 1.0 / 3.0, Plane::Stress),
            BoundaryMode::Collocation,
            &fixed,
        )
        .unwrap()
    });
    println!(
        "{n} nodes: {} FPM ({} massless), {} PD; {} threads; operator built in {:.3} s",
        stars.len(),
        op.massless.len(),
        n - stars.len(),
        pool.current_num_threads(),
        t.elapsed().as_secs_f64()
    );

    for _ in 0..3 {
        let t = Instant::now();
        let lambda = pool.install(|| op.spectral_radius(&vec![RHO; n], &fixed).unwrap());
        println!(
            "spectral_radius {lambda:.10e} (dt = {:.4} ns) in {:.3} s",
            2e9 / lambda.sqrt(),
            t.elapsed().as_secs_f64()
        );
    }
    for params in std::iter::once(KrylovParams::default()).chain(extra) {
        let t = Instant::now();
        let e = pool.install(|| op.spectral_estimate(&vec![RHO; n], &fixed, params).unwrap());
        println!(
            "dim {} restarts {}: {:.10e}, {} cycles, {} products, converged {}, residual {:.2e}, \
             in {:.3} s",
            params.dim,
            params.max_restarts,
            e.lambda,
            e.cycles,
            e.products,
            e.converged,
            e.residual,
            t.elapsed().as_secs_f64()
        );
    }

    let mut a = op.explicit_operator(&vec![RHO; n], &fixed);
    let mut x = a.start_vector();
    let mut y = vec![0.0; x.len()];
    let t = Instant::now();
    let mut lambda = 0.0;
    pool.install(|| {
        for _ in 0..400 {
            let size = x.iter().map(|v| v * v).sum::<f64>().sqrt();
            x.iter_mut().for_each(|v| *v /= size);
            a.apply(&x, &mut y).unwrap();
            lambda = y.iter().map(|v| v * v).sum::<f64>().sqrt();
            std::mem::swap(&mut x, &mut y);
        }
    });
    let elapsed = t.elapsed().as_secs_f64();
    println!(
        "{} dofs: one product {:.3} ms; 400 power iterations {lambda:.10e} in {elapsed:.3} s",
        x.len(),
        elapsed / 400.0 * 1e3
    );
}
