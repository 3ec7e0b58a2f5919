//! A body stepped in parts, with the halo exchange in the middle of every step, gives every
//! node the bits of the whole body's step (`peripoint_core::step::part`; the parts on two
//! threads each, the whole body on one): the invariant a domain decomposition over processes
//! rests on.

use peripoint_core::geometry::{regular_grid_3d, Centring};
use peripoint_core::material::Pmb;
use peripoint_core::step::Part;
use peripoint_core::{BodySetup, EnergySample, PdModel, Simulation};

mod common;

/// A notched PD plate (60 x 30 nodes) whose halves fly apart with a shear along x.
fn breaking_plate() -> Simulation<2> {
    common::breaking_plate([60, 30], true, 2, 25)
}

/// The same plate on one thread: its parts run their stages on the calling thread.
fn breaking_plate_one_thread() -> Simulation<2> {
    common::breaking_plate([60, 30], true, 1, 25)
}

/// A PD box (16 x 24 x 4 nodes, dx = 0.5 mm, delta = 3 dx, y slowest) whose halves fly
/// apart along y (+-8 m/s, and a shear along x): the bonds across the middle break.
fn breaking_box() -> Simulation<3> {
    let dx = 0.5e-3;
    let counts = [16, 24, 4];
    let hi = counts.map(|c| c as f64 * dx);
    let (cloud, _) = regular_grid_3d([0.0; 3], hi, counts, Centring::Cell);
    let n = cloud.len();
    let yc = 0.5 * hi[1];
    let v = [
        cloud.coords[1]
            .iter()
            .map(|&y| 0.5 * (y * 400.0).sin())
            .collect(),
        cloud.coords[1]
            .iter()
            .map(|&y| 8.0 * (y - yc).signum())
            .collect(),
        vec![0.0; n],
    ];
    Simulation::new(BodySetup {
        cloud,
        density: 2235.0,
        materials: None,
        pd: Some(PdModel {
            material: Pmb::three_d(65e9, 204.0, 3.0 * dx).into(),
            horizon: 3.0 * dx,
            spacing: dx,
            cuts: vec![],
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
        threads: 2,
        energy_every: 25,
        switching: None,
    })
    .unwrap()
}

/// The bits of u, v and damage of `nodes`.
fn bits<const D: usize>(sim: &Simulation<D>, nodes: std::ops::Range<usize>) -> Vec<u64> {
    let (u, v, damage) = (sim.displacement(), sim.velocity(), sim.damage());
    let mut out = Vec::new();
    for c in u.iter().chain(v.iter()) {
        out.extend(c[nodes.clone()].iter().map(|x| x.to_bits()));
    }
    out.extend(damage[nodes].iter().map(|x| x.to_bits()));
    out
}

/// Every part's halo copied in from the parts that advance those nodes.
fn exchange<const D: usize>(sims: &mut [Simulation<D>], parts: &[Part]) {
    for p in 0..parts.len() {
        for halo in parts[p].halo() {
            for q in (0..parts.len()).filter(|&q| q != p) {
                let (a, b) = (
                    halo.start.max(parts[q].nodes.start),
                    halo.end.min(parts[q].nodes.end),
                );
                if a < b {
                    let u: [Vec<f64>; D] =
                        std::array::from_fn(|d| sims[q].displacement()[d][a..b].to_vec());
                    sims[p]
                        .set_displacement_of(a, std::array::from_fn(|d| &u[d][..]))
                        .unwrap();
                }
            }
        }
    }
}

/// One step of every part, with the halo exchange between its two halves or without it, and
/// with the interior bands before the exchange or not.
fn step_parts<const D: usize>(
    sims: &mut [Simulation<D>],
    parts: &[Part],
    exchanging: bool,
    interior_first: bool,
) {
    for (sim, part) in sims.iter_mut().zip(parts) {
        sim.begin_step_part(part);
        if interior_first {
            sim.interior_forces_part(part);
        }
    }
    if exchanging {
        exchange(sims, parts);
    }
    for (sim, part) in sims.iter_mut().zip(parts) {
        sim.finish_step_part(part, interior_first).unwrap();
    }
}

fn the_parts_give_the_whole_bodys_bits<const D: usize>(
    body: fn() -> Simulation<D>,
    directed: bool,
    count: usize,
    steps: usize,
    interior_first: bool,
) {
    let build = || {
        let mut sim = body();
        if directed {
            sim.use_directed_bonds();
        }
        sim
    };
    let mut whole = build();
    assert_eq!(whole.evaluates_pairs(), !directed);
    let parts = whole.parts(count).unwrap();
    assert_eq!(parts.len(), count);
    assert_eq!(parts[0].nodes.start, 0);
    assert_eq!(parts[count - 1].nodes.end, whole.nodes());
    for w in parts.windows(2) {
        assert_eq!(w[0].nodes.end, w[1].nodes.start, "the parts tile the body");
        assert!(w[0].reads.end > w[0].nodes.end && w[1].reads.start < w[1].nodes.start);
    }
    // The bonds are shared out evenly: every part's entries within one cut unit (a pair band,
    // or a slice) of an equal share.
    let store = whole.bonds().unwrap();
    let share = store.entry_count() as f64 / count as f64;
    let unit = parts
        .iter()
        .map(|p| {
            let e = store.entries_of(p.nodes.clone());
            let units = p.bands.len().max(if directed { p.slices.len() } else { 1 });
            (e.end - e.start) as f64 / units as f64
        })
        .fold(0.0, f64::max);
    for p in &parts {
        let e = store.entries_of(p.nodes.clone());
        let entries = (e.end - e.start) as f64;
        assert!(
            (entries - share).abs() <= 2.0 * unit,
            "{entries} entries against a share of {share}"
        );
    }
    let mut sims: Vec<_> = (0..count).map(|_| build()).collect();
    let broken_before = whole.bonds().unwrap().broken_bonds();
    for _ in 0..steps {
        whole.step().unwrap();
        step_parts(&mut sims, &parts, true, interior_first);
    }
    assert!(
        whole.bonds().unwrap().broken_bonds() > broken_before + 50,
        "the run must break bonds"
    );
    for (k, (sim, part)) in sims.iter().zip(&parts).enumerate() {
        assert!(
            bits(sim, part.nodes.clone()) == bits(&whole, part.nodes.clone()),
            "part {k} of {count} ({part:?}) differs from the whole body"
        );
    }
    // The parts' energy samples add up to the body's (to round-off: other sums), but the
    // one at step 0, taken when the body was built, which every part holds whole.
    let histories: Vec<_> = sims.iter_mut().map(|s| s.take_energy_history()).collect();
    let reference = whole.take_energy_history();
    assert!(reference.len() >= 5 && reference[0].step == 0);
    for (m, e) in reference.iter().enumerate().skip(1) {
        let sum = |f: fn(&EnergySample) -> f64| histories.iter().map(|h| f(&h[m])).sum::<f64>();
        let scale = e.kinetic + e.elastic;
        for (name, f) in [
            (
                "kinetic",
                (|s: &EnergySample| s.kinetic) as fn(&EnergySample) -> f64,
            ),
            ("elastic", |s| s.elastic),
            ("dissipated", |s| s.dissipated),
            ("work", |s| s.external_work),
        ] {
            assert!(
                (sum(f) - f(e)).abs() <= 1e-12 * scale,
                "{name} at step {}: parts {} against {}",
                e.step,
                sum(f),
                f(e)
            );
        }
        assert!(histories.iter().all(|h| h[m].step == e.step));
    }
    // Without the exchange the parts drift apart: the test sees the halo.
    let mut alone: Vec<_> = (0..count).map(|_| build()).collect();
    for _ in 0..steps {
        step_parts(&mut alone, &parts, false, interior_first);
    }
    assert!(bits(&alone[0], parts[0].nodes.clone()) != bits(&whole, parts[0].nodes.clone()));
}

#[test]
fn pairs_split_into_two_three_and_four_parts_give_the_whole_bodys_bits() {
    for count in [2, 3, 4] {
        the_parts_give_the_whole_bodys_bits(breaking_plate, false, count, 150, true);
    }
    // The interior bands in the second half with the others: the same bits.
    the_parts_give_the_whole_bodys_bits(breaking_plate, false, 3, 150, false);
    // One thread a part: the stages on the calling thread, the same bits.
    the_parts_give_the_whole_bodys_bits(breaking_plate_one_thread, false, 3, 150, true);
}

#[test]
fn directed_bonds_split_into_two_and_three_parts_give_the_whole_bodys_bits() {
    for count in [2, 3] {
        the_parts_give_the_whole_bodys_bits(breaking_plate, true, count, 150, true);
    }
}

#[test]
fn a_3d_body_split_into_parts_gives_the_whole_bodys_bits() {
    for (directed, count) in [(false, 2), (false, 3), (true, 2)] {
        the_parts_give_the_whole_bodys_bits(breaking_box, directed, count, 120, true);
    }
}

#[test]
fn one_part_is_the_whole_body() {
    let whole = breaking_plate();
    let parts = whole.parts(1).unwrap();
    assert_eq!(parts[0].nodes, 0..whole.nodes());
    assert!(parts[0].halo().iter().all(|h| h.is_empty()));
    assert!(whole.parts(0).is_err());
    assert!(whole.parts(1000).is_err());
}
