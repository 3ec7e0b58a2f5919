//! The bare bond kernel on one thread, minimum over repeats (steadier than a full run on a
//! shared machine): `cargo run --release --example kernel_micro -- DX_MM REPS [general]`.
//! "general" turns the stencil slices off, to compare the two paths; SHOW_GENERAL=1 prints
//! which grid columns hold the slices that are not stencils.
use peripoint_core::bonds::{BondSpec, BondStore};
use peripoint_core::geometry::{regular_grid_2d, Centring};
use peripoint_core::material::{BondLaws, Pmb};
use peripoint_core::neighbours::find_families;
use peripoint_core::pd::{bond_forces, KernelMode};
use peripoint_core::stencil::GENERAL;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dx: f64 = args.get(1).map_or(0.25, |s| s.parse().unwrap()) * 1e-3;
    let reps: usize = args.get(2).map_or(50, |s| s.parse().unwrap());
    let general = args.get(3).is_some_and(|s| s == "general");
    let delta = 4.0 * dx;
    let (nx, ny) = ((0.1 / dx).round() as usize, (0.04 / dx).round() as usize);
    let (cloud, _) = regular_grid_2d([0.0, 0.0], [0.1, 0.04], [nx, ny], Centring::Cell, 1.0);
    let n = cloud.len();
    let pmb = Pmb::plane_stress(65e9, 204.0, 1.0, delta);
    let families = find_families(&cloud, delta + 0.5 * dx);
    let no_fail = vec![false; n];
    let spec = BondSpec {
        laws: &BondLaws::one(pmb.into()),
        horizon: delta,
        spacing: dx,
        cuts: &[],
        no_fail: &no_fail,
        breaking: true,
        pd_nodes: None,
        active: None,
        surface: None,
    };
    let t = Instant::now();
    let (mut store, x) = BondStore::build(&cloud, &families, &spec).unwrap();
    println!(
        "store build {:.3} s, {:.1} B/bond",
        t.elapsed().as_secs_f64(),
        store.bytes_per_bond()
    );
    if std::env::var("SHOW_GENERAL").is_ok() {
        let cols: Vec<usize> = (0..store.slices())
            .filter(|&s| store.stencils.of_slice[s] == GENERAL)
            .map(|s| s % (nx / 8))
            .collect();
        let mut hist = std::collections::BTreeMap::new();
        for c in cols {
            *hist.entry(c).or_insert(0) += 1;
        }
        println!("general slices by column: {hist:?}");
    }
    if general {
        store.make_general();
    }
    let p = store.padded_nodes();
    // A smooth small strain field: no bond breaks, every bond does the full arithmetic.
    let u: [Vec<f64>; 2] = [
        x[0].iter().map(|&v| 1e-4 * v).collect(),
        x[1].iter()
            .zip(&x[0])
            .map(|(&y, &xx)| 2e-4 * y + 1e-5 * xx)
            .collect(),
    ];
    let mut f = [vec![0.0; p], vec![0.0; p]];
    let mut e = vec![];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let mode = KernelMode {
        break_bonds: true,
        energy: false,
    };
    let mut best = f64::INFINITY;
    pool.install(|| {
        for _ in 0..reps {
            let t = Instant::now();
            bond_forces(&mut store, &x, &u, &mut f, &mut e, mode);
            best = best.min(t.elapsed().as_secs_f64());
        }
    });
    let bonds = store.directed_bonds as f64;
    let check: f64 = f[0].iter().take(n).map(|v| v.abs()).sum();
    println!(
        "{} nodes, {bonds} bonds, {} stencil slices of {}: best {:.3} ms -> {:.0} M bond updates/s on 1 thread (|f| sum {check:.6e})",
        n,
        store.stencils.stencil_slices(),
        store.slices(),
        best * 1e3,
        bonds / best / 1e6
    );
}
