//! Bond forces a pair at a time (`peripoint_core::pairs`): the same physics as the directed
//! loop, Newton's third law to round-off, and the same bits from both executors and on any
//! thread count. Run with `cargo test --release`.

use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, Segment};
use peripoint_core::material::Pmb;
use peripoint_core::stencil::GENERAL;
use peripoint_core::{BodySetup, PdModel, Simulation};

/// The grids of the tests: rows of 48 nodes fill whole slices (every slice a stencil slice);
/// rows of 45 leave slices across two rows and a last slice with padding lanes, which take
/// the general (gathering) path.
const GRIDS: [(usize, usize); 2] = [(48, 24), (45, 23)];

/// A notched glass plate (nx x ny nodes, dx = 0.5 mm, delta = 3 dx) whose halves fly apart
/// (v_y = +-6 m/s plus a shear wave, so that no symmetry hides a wrong sign): bonds break at
/// the notch tip within about a hundred steps. No loads: its momentum stays what it was.
fn flying_plate(threads: usize, (nx, ny): (usize, usize)) -> Simulation<2> {
    let dx = 0.5e-3;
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
        cloud.coords[1]
            .iter()
            .map(|&y| 0.7 * (900.0 * y).sin())
            .collect(),
        cloud.coords[1]
            .iter()
            .zip(&cloud.coords[0])
            .map(|(&y, &x)| 6.0 * (y - yc).signum() + 0.3 * (700.0 * x).cos())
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
        energy_every: 5,
        switching: None,
    })
    .unwrap()
}

fn bits(sim: &mut Simulation<2>) -> Vec<u64> {
    let mut out: Vec<u64> = Vec::new();
    for c in sim.displacement().iter().chain(sim.velocity().iter()) {
        out.extend(c.iter().map(|v| v.to_bits()));
    }
    out.extend(sim.damage().iter().map(|v| v.to_bits()));
    for e in sim.take_energy_history() {
        out.extend([
            e.kinetic.to_bits(),
            e.elastic.to_bits(),
            e.dissipated.to_bits(),
        ]);
    }
    out
}

/// max |a - b| over max |a|, over the components.
fn relative_difference(a: [&[f64]; 2], b: [&[f64]; 2]) -> f64 {
    let scale = a
        .iter()
        .flat_map(|c| c.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = (0..2)
        .flat_map(|d| a[d].iter().zip(b[d]).map(|(x, y)| (x - y).abs()))
        .fold(0.0f64, f64::max);
    diff / scale
}

#[test]
fn a_pure_pd_grid_evaluates_pairs_and_they_give_the_directed_loops_motion() {
    // 40 steps, hundreds of bonds breaking at the notch tip meanwhile: a reaction with the
    // wrong sign, on the wrong node or missing, or a bond broken at one end only, makes a
    // relative difference of order one within a step. The sums are taken in another order (a
    // node's own bonds, then its partners'), so the two agree to round-off, grown over the
    // steps (about 1e-13 here): 1e-11 allows a hundred times that.
    for grid in GRIDS {
        motion_against_the_directed_loop(grid);
    }
}

fn motion_against_the_directed_loop(grid: (usize, usize)) {
    let mut pairs = flying_plate(2, grid);
    assert!(pairs.evaluates_pairs());
    let general = {
        let b = pairs.bonds().unwrap();
        (0..b.slices())
            .filter(|&s| b.stencils.of_slice[s] == GENERAL)
            .count()
    };
    assert_eq!(
        general > 0,
        !grid.0.is_multiple_of(8),
        "{grid:?}: general slices {general}"
    );
    let mut directed = flying_plate(2, grid);
    directed.use_directed_bonds();
    assert!(!directed.evaluates_pairs());
    let cut = pairs.bonds().unwrap().broken_bonds();
    pairs.run(40).unwrap();
    directed.run(40).unwrap();
    let broken = pairs.bonds().unwrap().broken_bonds();
    assert!(broken > cut + 100, "bonds break at the notch tip");
    assert_eq!(broken, directed.bonds().unwrap().broken_bonds());
    let du = relative_difference(pairs.displacement(), directed.displacement());
    let dv = relative_difference(pairs.velocity(), directed.velocity());
    assert!(
        du < 1e-11 && dv < 1e-11,
        "displacement {du:.2e}, velocity {dv:.2e}"
    );
    // The same bonds go on breaking in both loops over the next 80 steps.
    pairs.run(80).unwrap();
    directed.run(80).unwrap();
    assert!(pairs.bonds().unwrap().broken_bonds() > broken);
    assert_eq!(
        pairs.damage(),
        directed.damage(),
        "the same bonds broke at both ends"
    );
    let (a, b) = (pairs.bonds().unwrap(), directed.bonds().unwrap());
    let entries = *a.slice_start.last().unwrap();
    assert!(
        (0..entries).all(|e| a.is_intact(e) == b.is_intact(e)
            && a.weight_of(e) == b.weight_of(e)
            && a.break_length2_of(e) == b.break_length2_of(e)),
        "both entries of a broken bond say so"
    );
    let dissipated = |sim: &mut Simulation<2>| sim.take_energy_history().last().unwrap().dissipated;
    let (ea, eb) = (dissipated(&mut pairs), dissipated(&mut directed));
    assert!(
        eb > 0.0 && ((ea - eb) / eb).abs() < 1e-11,
        "dissipated {ea:e} vs {eb:e}"
    );
}

#[test]
fn pairs_conserve_linear_momentum_to_round_off() {
    // Without loads, sum_i rho V_i v_i is constant. The pair kernel adds f and -f to the two
    // ends of every bond, so the internal forces sum to zero up to the rounding of the sums
    // (about 1e-17 of sum |momentum| here); the directed loop gets the two from two
    // evaluations of data that agree to 1e-9 only (the stencil tables), and drifts by about
    // 3e-13 in these steps. Over 150 steps, bonds breaking meanwhile, the pairs' drift must
    // stay below 1e-14 of sum |momentum|, which the directed loop fails.
    let momentum = |sim: &Simulation<2>| {
        let vol = sim.volumes();
        let v = sim.velocity();
        let total: [f64; 2] =
            std::array::from_fn(|d| (0..sim.nodes()).map(|i| vol[i] * v[d][i]).sum());
        let scale: f64 = (0..sim.nodes())
            .map(|i| vol[i] * (v[0][i].abs() + v[1][i].abs()))
            .sum();
        (total, scale)
    };
    for grid in GRIDS {
        let mut sim = flying_plate(2, grid);
        let cut = sim.bonds().unwrap().broken_bonds();
        let (before, scale) = momentum(&sim);
        sim.run(150).unwrap();
        assert!(sim.bonds().unwrap().broken_bonds() > cut);
        let (after, _) = momentum(&sim);
        for d in 0..2 {
            let drift = (after[d] - before[d]).abs() / scale;
            assert!(
                drift < 1e-14,
                "{grid:?}: momentum {d} drifted by {drift:.2e} of its scale"
            );
        }
    }
}

#[test]
fn pairs_give_the_same_bits_from_both_executors_and_on_any_thread_count() {
    // The reaction of a node is gathered in a fixed order: its band's shares, then the band
    // before's (even bands), or the other way round (odd), whichever thread ran the bands.
    for grid in GRIDS {
        let mut reference = flying_plate(1, grid);
        let cut = reference.bonds().unwrap().broken_bonds();
        for _ in 0..120 {
            reference.step().unwrap();
        }
        assert!(reference.bonds().unwrap().broken_bonds() > cut);
        let expected = bits(&mut reference);
        for threads in [1, 2, 3] {
            let mut team = flying_plate(threads, grid);
            team.run(120).unwrap();
            assert!(
                bits(&mut team) == expected,
                "{grid:?}: {threads} threads differ"
            );
        }
    }
}
