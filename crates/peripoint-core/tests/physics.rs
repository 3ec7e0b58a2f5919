//! Physics checks of the PD engine: stable step, rigid motions, strain energy, energy
//! conservation and wave speed. Each asserts the value the discrete model predicts, with a
//! tolerance derived in a comment from the discretisation (or round-off) and tighter than the
//! gap to a model with a wrong modulus or without partial volumes. Run with
//! `cargo test --release`.

use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, NodeCloud};
use peripoint_core::loads::{Amplitude, BodyLoad, Motion, Prescribed};
use peripoint_core::material::Pmb;
use peripoint_core::{BodySetup, PdModel, Simulation};

const E: f64 = 65e9;
const RHO: f64 = 2235.0;
const G0: f64 = 204.0;

fn plate(lx: f64, ly: f64, dx: f64, delta: f64) -> (NodeCloud<2>, usize, usize) {
    let (nx, ny) = ((lx / dx).round() as usize, (ly / dx).round() as usize);
    let (c, _) = regular_grid_2d([0.0, 0.0], [lx, ly], [nx, ny], Centring::Cell, 1e-3);
    let _ = delta;
    (c, nx, ny)
}

fn setup(cloud: NodeCloud<2>, dx: f64, delta: f64) -> BodySetup<2> {
    let n = cloud.len();
    BodySetup {
        cloud,
        density: RHO,
        materials: None,
        pd: Some(PdModel {
            material: Pmb::plane_stress(E, G0, 1e-3, delta).into(),
            horizon: delta,
            spacing: dx,
            cuts: Vec::<Box<dyn CrackSurface<2>>>::new(),
            no_fail: vec![false; n],
            breaking: false,
            bonds_past_horizon: true,
            surface_correction: None,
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
fn stable_time_step_is_the_silling_askari_bound() {
    // Silling & Askari 2005: dt_crit = sqrt(2 rho / sum_j V_j c beta_j / |xi_j|), smallest at a
    // node with a complete family. The sum over the bulk stencil (c = 9E/(pi h delta^3), the
    // linear partial-volume rule of Ha & Bobaru 2010) gives 67.3126 ns for delta = 1 mm, m = 4
    // and 208.7257 ns for delta = 3 mm, m = 3. The engine evaluates the same sum, so it must
    // agree to half a unit of the last digit quoted, 5e-5 ns (7e-7 relative; round-off in
    // the sum is ~1e-15). Wrong models miss by far more: full volumes give 67.777 / 206.811 ns,
    // plane-strain constants (48E/(5 pi h delta^3)) 65.175 / 202.098 ns.
    for (dx, delta, expected) in [(0.25e-3, 1e-3, 67.3126e-9), (1e-3, 3e-3, 208.7257e-9)] {
        let (c, _, _) = plate(0.02, 0.02, dx, delta);
        let sim = Simulation::new(setup(c, dx, delta)).unwrap();
        println!("dx {dx}: dt_stable {:.5} ns", sim.dt_stable() * 1e9);
        assert!(
            (sim.dt_stable() - expected).abs() < 5e-5 * 1e-9,
            "dx {dx}: dt_stable {} vs {expected}",
            sim.dt_stable()
        );
    }
}

#[test]
fn time_step_above_stable_is_refused() {
    // The bound is the stable step itself (208.7257 ns here): 208.73 ns is refused, 208.72 ns
    // is accepted.
    let (dx, delta) = (1e-3, 3e-3);
    let (c, _, _) = plate(0.02, 0.01, dx, delta);
    let mut s = setup(c.clone(), dx, delta);
    s.dt = Some(208.73e-9);
    let err = Simulation::new(s)
        .err()
        .expect("dt above the stable step must be refused");
    assert!(err.to_string().starts_with("time.dt"), "{err}");
    let mut s = setup(c, dx, delta);
    s.dt = Some(208.72e-9);
    assert!(Simulation::new(s).is_ok());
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
    // Zero to round-off: the kernel's |xi + eta| / |xi| (rsqrt and Newton steps) misses 1 by
    // at most a few ulp, so each bond keeps a stretch below 4 ulp = 4.4e-16, and a family
    // (sum of beta = 27.4 bonds) at most 1.2e-14 c V; the strain's largest force, at a free
    // edge, is 5.9e-3 c V (sum over the half family of beta 1e-3 cos^3). So the ratio is at
    // most 2e-12 even with every error of one sign: assert 1e-11.
    println!("translation: max |f| / scale = {:.2e}", f / scale);
    assert!(f / scale < 1e-11, "translation: {}", f / scale);
    // Small rigid rotation: the PMB stretch is rotation invariant, and the rotated bonds keep
    // their lengths up to the rounding of cos, sin and u (~1e-16 relative), so the same bound
    // holds.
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
    println!("rotation: max |f| / scale = {:.2e}", f / scale);
    assert!(f / scale < 1e-11, "rotation: {}", f / scale);
}

/// Strain-energy density ratios W_PD / W_theory at the nodes of `bulk` for uniaxial strain,
/// simple shear and equal biaxial strain of 1e-4 (plane stress, nu = 1/3).
fn energy_ratios(sim: &mut Simulation<2>, x: &[Vec<f64>; 2], bulk: &[usize]) -> [Vec<f64>; 3] {
    let n = sim.nodes();
    let nu = 1.0 / 3.0;
    let c11 = E / (1.0 - nu * nu);
    let g = E / (2.0 * (1.0 + nu));
    let eps = 1e-4;
    let cases: [([Vec<f64>; 2], f64); 3] = [
        (
            [x[0].iter().map(|v| eps * v).collect(), vec![0.0; n]],
            0.5 * c11 * eps * eps,
        ),
        (
            [x[1].iter().map(|v| eps * v).collect(), vec![0.0; n]],
            0.5 * g * eps * eps,
        ),
        (
            [
                x[0].iter().map(|v| eps * v).collect(),
                x[1].iter().map(|v| eps * v).collect(),
            ],
            E / (1.0 - nu) * eps * eps,
        ),
    ];
    cases.map(|(u, theory)| {
        let w = sim.strain_energy_density(&u).unwrap();
        bulk.iter().map(|&i| w[i] / theory).collect()
    })
}

#[test]
fn uniform_strain_stores_plane_stress_energy() {
    // delta = 1 mm, m = 4 (dx = 0.25 mm), c = 9E/(pi h delta^3) (Silling & Askari 2005).
    // Under a uniform strain eps a node with a complete family stores
    //     W = 1/4 sum_j c s_j^2 |xi_j| beta_j V_j,   s_j = xi_j . eps . xi_j / |xi_j|^2,
    // and the direct sum over the bulk stencil gives W / W_theory
    //   - with the linear partial-volume rule beta (Bobaru & Ha; Ha & Bobaru 2010):
    //     1.016 (uniaxial strain), 1.004 (simple shear), 1.013 (biaxial);
    //   - with full volumes (|xi| <= delta counted whole, the rest not at all):
    //     0.974, 0.927, 0.962.
    // On a regular grid every bulk node has the same stencil, so the ratio is one number up to
    // round-off (~1e-13); the engine's geometrically exact stretch moves it from the linear
    // sum by O(eps) = 1e-4 relative (1.7e-5 in uniaxial strain). Each must be within half a
    // unit of the quoted last digit, 5e-4, which separates the two regimes by 80x that
    // (1.016 vs 0.974).
    let (dx, delta) = (0.25e-3, 1e-3);
    let regimes = [
        // The engine as set up: family radius delta + dx/2, beta from the grid spacing.
        ("partial volumes", delta, dx, 68, [1.016, 1.004, 1.013]),
        // A partial-volume band of vanishing width: beta = 1 up to delta (1 + 5e-7) and 0
        // beyond delta (1 + 1.5e-6), which is also the family radius; the next lattice
        // distance past 4 dx is sqrt(17) dx, so exactly the nodes with |xi| <= delta (the axis
        // neighbours at 4 dx included) count, each whole.
        (
            "full volumes",
            delta * (1.0 + 1e-6),
            1e-6 * delta,
            48,
            [0.974, 0.927, 0.962],
        ),
    ];
    for (regime, horizon, spacing, family, expected) in regimes {
        let (c, _, _) = plate(0.01, 0.01, dx, delta);
        let x = c.coords.clone();
        let mut s = setup(c, dx, delta);
        if let Some(pd) = s.pd.as_mut() {
            pd.horizon = horizon;
            pd.spacing = spacing;
        }
        let mut sim = Simulation::new(s).unwrap();
        let cv = sim.material().unwrap().micromodulus() * sim.volumes()[0];
        // Complete families: every lattice point within the family radius (< 4.5 dx) exists,
        // i.e. the node lies at least 4 dx + dx/2 from the edge (the first node sits dx/2 in).
        let edge = |v: f64| v.min(0.01 - v);
        let bulk: Vec<usize> = (0..sim.nodes())
            .filter(|&i| edge(x[0][i]).min(edge(x[1][i])) > delta + 0.25 * dx)
            .collect();
        assert_eq!(bulk.len(), 32 * 32);
        let bonds = sim.bonds().unwrap();
        for &i in &bulk {
            assert_eq!(bonds.family_size[i], family, "{regime}: node {i}");
            if regime == "full volumes" {
                assert!(bonds
                    .intact_bonds(i)
                    .all(|(.., w)| (w / cv - 1.0).abs() < 1e-12));
            }
        }
        let ratios = energy_ratios(&mut sim, &x, &bulk);
        for ((name, r), want) in ["uniaxial strain", "simple shear", "biaxial"]
            .iter()
            .zip(&ratios)
            .zip(expected)
        {
            let (lo, hi) = r
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
            println!("{regime}, {name}: W_PD/W_theory = {lo:.6} .. {hi:.6} (expected {want})");
            for (&i, &v) in bulk.iter().zip(r) {
                assert!(
                    (v - want).abs() < 5e-4,
                    "{regime}, {name}: W_PD/W_theory = {v} at node {i}, expected {want}"
                );
            }
        }
    }
}

#[test]
fn energy_is_conserved_without_breaking() {
    // Coarse Ha & Bobaru plate under the 12 MPa step traction, no breaking, 2,000 steps.
    //
    // Velocity Verlet does not conserve K + U - W exactly: for M a = F - K u (linear, F
    // constant) it conserves K + U - W - (dt^2/8) sum_i m_i |a_i|^2, which follows from the
    // invariant v^2 + omega^2 u^2 (1 - omega^2 dt^2 / 4) of each mode. So at every step
    //     K + U - W = (dt^2/8) sum_i rho V_i (|a_i|^2 - |a_i(0)|^2),   a = (f + b) / rho,
    // and the step load makes that about 2e-4 of the work done (a(0) = b / rho on the
    // loaded rows). The identity is exact for a linear force; the PMB stretch is geometrically
    // exact, which changes the forces by a relative amount of the order of the strain
    // (sigma / E = 2e-4, up to 1e-3 with the dynamic overshoot and the corners), so the
    // residual stays below 1e-3 of the Verlet term, 2e-7 of the work: assert 1e-6. An energy
    // or force off by a factor, a load work that misses half a kick or a kinetic energy from
    // the half-step velocity breaks the identity at O(1) or O(dt) of the Verlet term.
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
    let dt = 50e-9;
    s.dt = Some(dt);
    let mut sim = Simulation::new(s).unwrap();
    // sum_i rho V_i |a_i|^2 at the current state.
    let verlet_sum = |sim: &mut Simulation<2>| {
        let u: [Vec<f64>; 2] = sim.displacement().map(|c| c.to_vec());
        let f = sim.internal_force(&u).unwrap();
        let b = sim.load_density(sim.time());
        let vol = sim.volumes();
        (0..sim.nodes())
            .map(|i| vol[i] * ((f[0][i] + b[0][i]).powi(2) + (f[1][i] + b[1][i]).powi(2)) / RHO)
            .sum::<f64>()
    };
    let s0 = verlet_sum(&mut sim);
    let mut samples = Vec::new();
    for _ in 0..20 {
        sim.run(100).unwrap();
        let sum = verlet_sum(&mut sim);
        let e = *sim.take_energy_history().last().unwrap();
        assert_eq!(e.step, sim.steps_done());
        samples.push((e, dt * dt / 8.0 * (sum - s0)));
    }
    let wmax = samples
        .iter()
        .map(|(e, _)| e.external_work.abs())
        .fold(0.0, f64::max);
    assert!(wmax > 0.0);
    let (mut worst_balance, mut worst_residual) = (0.0f64, 0.0f64);
    for (e, verlet) in &samples {
        let balance = e.kinetic + e.elastic - e.external_work;
        worst_balance = worst_balance.max(balance.abs() / wmax);
        worst_residual = worst_residual.max((balance - verlet).abs() / wmax);
        println!(
            "step {}: balance {:.3e}, residual {:.3e} of the work",
            e.step,
            balance / wmax,
            (balance - verlet) / wmax
        );
        assert!(
            (balance - verlet).abs() < 1e-6 * wmax,
            "step {}: K + U - W = {balance:e} J, Verlet term {verlet:e} J (work {wmax:e} J)",
            e.step
        );
    }
    println!(
        "energy balance: worst {worst_balance:.2e} of the work, worst residual of the Verlet \
         identity {worst_residual:.2e}"
    );
}

/// Mean group velocity of a Gaussian pulse u_x = exp(-(x/w)^2) (u_y = 0) on the bulk PD
/// lattice, stepped by velocity Verlet with step dt.
///
/// Linearised PMB (Silling 2000), a plane wave u_x = exp(i(k x - omega t)) on a regular grid
/// of spacing dx with c constant and the linear partial-volume rule beta (Ha & Bobaru 2010):
///     rho omega^2(k) = sum_j c beta_j V_j (xi_jx^2 / |xi_j|^3) (1 - cos(k xi_jx)).
/// Velocity Verlet turns omega into Omega = (2/dt) asin(omega dt / 2). The centroid of u^2
/// of one branch of a linear dispersive wave moves at the mean of dOmega/dk weighted by the
/// spectrum |u^(k)|^2 = exp(-k^2 w^2 / 2), exactly.
fn pulse_group_velocity(delta: f64, dx: f64, w: f64, dt: f64) -> f64 {
    let c = 9.0 * E / (std::f64::consts::PI * 1e-3 * delta.powi(3));
    let vol = dx * dx * 1e-3;
    let reach = (delta / dx).ceil() as i32 + 1;
    let mut bonds = Vec::new(); // (c beta V xi_x^2 / |xi|^3, xi_x)
    for i in -reach..=reach {
        for j in -reach..=reach {
            let (xx, yy) = (i as f64 * dx, j as f64 * dx);
            let len = xx.hypot(yy);
            let beta = if len == 0.0 {
                0.0
            } else {
                ((delta + 0.5 * dx - len) / dx).clamp(0.0, 1.0)
            };
            if beta > 0.0 {
                bonds.push((c * beta * vol * xx * xx / len.powi(3), xx));
            }
        }
    }
    // Midpoint rule on [0, 8/w] (the weight has dropped to e^-32 there).
    let steps = 20_000;
    let h = 8.0 / w / steps as f64;
    let (mut num, mut den) = (0.0, 0.0);
    for s in 0..steps {
        let k = (s as f64 + 0.5) * h;
        let (mut w2, mut dw2) = (0.0, 0.0); // rho omega^2 and its k-derivative
        for &(kb, xx) in &bonds {
            w2 += kb * (1.0 - (k * xx).cos());
            dw2 += kb * xx * (k * xx).sin();
        }
        let omega = (w2 / RHO).sqrt();
        let group = dw2 / RHO / (2.0 * omega) / (1.0 - (0.5 * omega * dt).powi(2)).sqrt();
        let weight = (-0.5 * (k * w).powi(2)).exp();
        num += group * weight;
        den += weight;
    }
    num / den
}

#[test]
fn longitudinal_pulse_travels_at_the_pd_group_velocity() {
    // u_y = 0 everywhere (uniaxial strain): a Gaussian pulse in u_x of width w = 10 mm splits
    // and each half travels at the mean group velocity of the PD lattice (delta = 3 mm, m = 3):
    // 5779.3 m/s (`pulse_group_velocity`), not c_d = sqrt(E / (rho (1 - nu^2))) = 5720.0 m/s.
    // The long-wave limit is sqrt(1.0327) c_d = 5812.7 m/s (the stencil stores 1.0327 x the
    // uniaxial-strain energy), and the dispersion of the wavenumbers near 1/w takes 0.6 % off.
    // Errors of the prediction:
    //   - free edges: the nodes with incomplete families lie within 2.5 mm of an edge, the
    //     measured rows (|y - ly/2| < 2 mm) 46 mm from them; what they disturb needs
    //     (46 - 3) mm / 3273 m/s = 13 us to reach the rows' families (3273 m/s is the fastest
    //     y-component of the lattice's group velocity for u_x waves), after the last sample
    //     at 12 us;
    //   - the windows that separate the two branches (the left one reflected at x = 0 by
    //     12 us) cut Gaussian tails beyond 2.3 w at 4 us and 5 w at 12 us: 3e-6 (the linear
    //     lattice of this set-up stepped on a strip periodic in y, without edges, gives
    //     5779.3174 m/s);
    //   - the PMB stretch is geometrically exact, not linear: a relative change of the order
    //     of the peak strain, 1e-6 m x sqrt(2/e) / w = 8.6e-5.
    // So the speed must match to 2e-4, twice the largest bound. A missing beta (full volumes)
    // gives 5836 m/s (+1.0 %), plane-strain constants 48E/(5 pi h delta^3) 5969 m/s (+3.3 %).
    let (dx, delta) = (1e-3, 3e-3);
    let (lx, ly) = (0.18, 0.1);
    let (c, _, _) = plate(lx, ly, dx, delta);
    let x = c.coords.clone();
    let n = c.len();
    let (x0, w, dt) = (0.05, 0.01, 100e-9);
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
    s.dt = Some(dt);
    let mut sim = Simulation::new(s).unwrap();
    // Centroid of u_x^2 over the centre rows, right of `from`.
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
    // At 4 us the branches are centred at x0 -/+ 23 mm, at 12 us at 19 mm (reflected) and
    // 119 mm: the windows start half-way between them.
    sim.run(40).unwrap();
    let (t1, p1) = (sim.time(), centroid(&sim, x0));
    sim.run(80).unwrap();
    let (t2, p2) = (sim.time(), centroid(&sim, 0.07));
    let speed = (p2 - p1) / (t2 - t1);
    let expected = pulse_group_velocity(delta, dx, w, dt);
    let cd = (E / (RHO * (1.0 - 1.0 / 9.0))).sqrt();
    println!("pulse speed {speed:.4} m/s, PD group velocity {expected:.4} m/s, c_d {cd:.1} m/s");
    assert!(
        (speed / expected - 1.0).abs() < 2e-4,
        "pulse speed {speed} m/s vs {expected} m/s"
    );
}
