//! The bond laws through the engine's time loop: a mode-I split of a plate costs G0 per unit
//! crack area, whatever the shape of the bond's force-stretch curve, because each law is
//! calibrated so that the work of breaking one bond is its share of G0 (Silling & Askari 2005;
//! `peripoint_core::material`). Run with `cargo test --release`.

use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface};
use peripoint_core::loads::{Motion, Prescribed};
use peripoint_core::material::{Bilinear, PdMaterial, Pmb};
use peripoint_core::{BodySetup, PdModel, Simulation};

const E: f64 = 30e9;
const RHO: f64 = 2400.0;
const G0: f64 = 100.0;
const THICKNESS: f64 = 1e-3;

struct Split {
    /// Energy dissipated in the split, and the crack area it opened [J, m^2].
    dissipated: f64,
    area: f64,
    /// The work done on the body, and what it holds at the end [J].
    external_work: f64,
    held: f64,
    broken_fraction: f64,
}

/// A plate of 200 x 10 cells of 1 mm (horizon 3 mm) whose upper half moves up and lower half
/// down as rigid bodies (every dof prescribed: no waves, no branching) until every bond across
/// the mid-line has broken: the crack is the mid-line, area L h, and only the bonds across it
/// stretch. The opening grows by 20 nm a step, a stretch increment of at most 2e-5 (the
/// vertical bonds), 1 % of s0.
fn split(material: PdMaterial) -> Split {
    let (nx, ny, dx) = (200usize, 10usize, 1e-3);
    let (lx, ly) = (nx as f64 * dx, ny as f64 * dx);
    let (cloud, _) = regular_grid_2d([0.0, 0.0], [lx, ly], [nx, ny], Centring::Cell, THICKNESS);
    let n = cloud.len();
    let (upper, lower): (Vec<u32>, Vec<u32>) =
        (0..n as u32).partition(|&i| cloud.coords[1][i as usize] > 0.5 * ly);
    let speed = 0.05; // m/s each half
    let held = |nodes: &Vec<u32>, vy: f64| {
        [
            Prescribed {
                nodes: nodes.clone(),
                component: 0,
                motion: Motion::Velocity(0.0),
            },
            Prescribed {
                nodes: nodes.clone(),
                component: 1,
                motion: Motion::Velocity(vy),
            },
        ]
    };
    let mut prescribed = held(&upper, speed).to_vec();
    prescribed.extend(held(&lower, -speed));
    let dt = 1e-8 / speed; // 20 nm of opening per step (both halves)
    let mut sim = Simulation::new(BodySetup {
        cloud,
        density: RHO,
        materials: None,
        pd: Some(PdModel {
            material,
            horizon: 3.0 * dx,
            spacing: dx,
            cuts: Vec::<Box<dyn CrackSurface<2>>>::new(),
            no_fail: vec![false; n],
            breaking: true,
            bonds_past_horizon: true,
            surface_correction: None,
        }),
        fpm: None,
        fpm_nodes: vec![],
        damping: 0.0,
        loads: vec![],
        prescribed,
        initial_displacement: None,
        initial_velocity: None,
        dt: Some(dt),
        safety_factor: 0.8,
        threads: 2,
        energy_every: 10,
        switching: None,
    })
    .unwrap();
    // The last bonds across (the flattest, xi = (2.83, 1) mm) break at an opening of about
    // s0 |xi|^2 / xi_y = 9 s0 mm: 40 um is past it for s0 up to 4e-3.
    sim.run(2000).unwrap();
    let last = *sim.take_energy_history().last().unwrap();
    let bonds = sim.bonds().unwrap();
    Split {
        dissipated: last.dissipated,
        area: lx * THICKNESS,
        external_work: last.external_work,
        held: last.kinetic + last.elastic + last.dissipated,
        broken_fraction: bonds.broken_bonds() as f64 / bonds.directed_bonds as f64,
    }
}

/// The energy dissipated per unit crack area equals G0 within 5 %, for the PMB bond and for
/// the bilinear softening bond at two softening ratios. The discrete sum over the bonds across
/// a line exceeds the continuum integral that calibrates c and s0 by the partial-volume rule's
/// error (about 3 % at m = 3, of the size of the moduli's in tests/physics.rs), less the bonds
/// missing within a horizon of the plate's two ends (about 2 x 0.2 delta / L = 0.6 %); a law
/// that dissipated only the energy up to the elastic limit, or the PMB energy at its own s0,
/// would be off by the factor k or 1/k (4 and 9 here).
#[test]
fn a_mode_one_split_dissipates_g0_per_unit_crack_area() {
    let pmb = Pmb::plane_stress(E, G0, THICKNESS, 3e-3);
    let mut ratios = Vec::new();
    for (name, material) in [
        ("PMB", PdMaterial::from(pmb)),
        (
            "bilinear k = 4",
            Bilinear::plane_stress(E, G0, THICKNESS, 3e-3, 4.0).into(),
        ),
        (
            "bilinear k = 9",
            Bilinear::plane_stress(E, G0, THICKNESS, 3e-3, 9.0).into(),
        ),
    ] {
        let s = split(material);
        let ratio = s.dissipated / (G0 * s.area);
        println!(
            "{name}: dissipated / (G0 L h) = {ratio:.4}, broken {:.3}",
            s.broken_fraction
        );
        assert!((ratio - 1.0).abs() < 0.05, "{name}: {ratio}");
        // The split is complete (every bond across broke, and only those), and the work of the
        // prescribed motion went into it: what the body holds at the end (nothing stretched,
        // the constant kinetic energy of the halves) is that work to 1 %.
        assert!(
            s.broken_fraction > 0.05 && s.broken_fraction < 0.2,
            "{name}"
        );
        let kinetic = 0.5 * RHO * 0.05f64.powi(2) * s.area * 10e-3;
        assert!(
            ((s.held - kinetic) / s.external_work - 1.0).abs() < 0.01,
            "{name}: energy balance"
        );
        ratios.push(ratio);
    }
    // The same bonds break in all three runs: the bilinear bond's dissipation is exact along the
    // loading path (it accrues D(s) to the area under the curve), the PMB bond's is evaluated at
    // the stretch of the step it breaks in, at most 1 % past s0 (2 % in energy) and about half
    // that on average. So the laws agree to 1.5 %.
    for r in &ratios[1..] {
        assert!((r / ratios[0] - 1.0).abs() < 0.015, "{ratios:?}");
    }
    assert!((ratios[1] / ratios[2] - 1.0).abs() < 1e-6, "{ratios:?}");
}
