//! The FPM operator in 3D (`fpm::FpmOperator<3>`; Oñate, Perazzo & Miquel 2001) against 3D
//! isotropic elasticity, rho u_tt = (lambda + mu) grad div u + mu lap u, with the traction
//! condition sigma n = t on the faces:
//! - the assembled Navier rows give the Navier force of random quadratic displacement fields
//!   and the traction rows their sigma n, at every star of a regular and of a jittered box;
//!   the traction solve gives back the boundary displacements of such a field;
//! - a manufactured smooth static solution converges at second order in the L2 error;
//! - the explicit scheme on a traction-free plate keeps its energy bounded over 10,000 steps
//!   at 0.8 x the stable step, and a dilatational front in a laterally constrained bar runs at
//!   the P-wave speed sqrt((lambda + 2 mu) / rho).
//!
//! Round-off bound of the exactness checks: the rows come from a QR fit with cond(A) <= 2.3e4
//! on these grids (`tests/fpm_3d.rs`), so the weights carry a relative error ~ eps
//! sqrt(cond(A)) ~ 3e-14 on sum_m |w_m| |u_m|. The fields are O(1) in s = (x - centre) / L,
//! so a second-derivative weight sum is ~ (L / h)^2 <= 16 times the field's own scale
//! (lambda + 2 mu) |H| / L^2: the error is below 1e-12 of that scale, and the tolerance 1e-9
//! of it leaves a thousandfold margin while a wrong modulus or a wrong face changes the
//! result by O(1) of it. Run with `cargo test --release`.

// Index loops over axes and components, as the equations are written.
#![allow(clippy::needless_range_loop)]

mod common;

use peripoint_core::fpm::banded::BandedLu;
use peripoint_core::fpm::{BoundaryMode, Face, FpmOperator, WeightParams, DEFAULT_CLOUD_SIZE_3D};
use peripoint_core::geometry::{regular_grid_3d, Centring, NodeCloud, Rectangle};
use peripoint_core::loads::Amplitude;
use peripoint_core::material::Elasticity;
use peripoint_core::{BodySetup, FpmModel, Simulation};

const E: f64 = 70e9;
const NU: f64 = 0.25;
const RHO: f64 = 2700.0;
const NO_CUTS: &[Rectangle] = &[];

fn lame() -> (f64, f64) {
    // Written from the textbook, not from `Elasticity`.
    (
        E * NU / ((1.0 + NU) * (1.0 - 2.0 * NU)),
        E / (2.0 * (1.0 + NU)),
    )
}

/// A vertex grid of `counts` nodes at spacing h from the origin; with `jitter`, every node
/// moves by up to that many spacings along each axis it is not held on by a boundary plane
/// (seeded, so every run sees the same cloud).
fn grid(counts: [usize; 3], h: f64, jitter: f64) -> NodeCloud<3> {
    let hi = std::array::from_fn(|d| (counts[d] - 1) as f64 * h);
    let (mut c, _) = regular_grid_3d([0.0; 3], hi, counts, Centring::Vertex);
    let mut rnd = common::uniform(7);
    for i in common::x_then_y_then_z(&c.coords) {
        for d in 0..3 {
            let x = c.coords[d][i];
            let on_plane = x < 1e-3 * h || x > hi[d] - 1e-3 * h;
            let r = rnd();
            if !on_plane {
                c.coords[d][i] += jitter * h * r;
            }
        }
    }
    c
}

/// The outward faces of each node on the box's boundary planes normal to the axes `axes`
/// (1 on a face, 2 on an edge, 3 at a corner), traction-free.
fn box_faces(c: &NodeCloud<3>, h: f64, axes: &[usize]) -> Vec<Face<3>> {
    let hi: [f64; 3] =
        std::array::from_fn(|d| c.coords[d].iter().cloned().fold(f64::MIN, f64::max));
    let mut faces = Vec::new();
    for i in 0..c.len() {
        for &d in axes {
            let x = c.coords[d][i];
            for (side, on) in [(-1.0, x < 1e-3 * h), (1.0, x > hi[d] - 1e-3 * h)] {
                if on {
                    let mut normal = [0.0; 3];
                    normal[d] = side;
                    faces.push(Face {
                        node: i as u32,
                        normal,
                        spacing: h,
                        traction: [0.0; 3],
                        amplitude: Amplitude::Step,
                        fitted: false,
                    });
                }
            }
        }
    }
    faces
}

fn build(c: &NodeCloud<3>, h: f64, faces: &[Face<3>], fixed: &[[bool; 3]]) -> FpmOperator<3> {
    let stars: Vec<u32> = (0..c.len() as u32).collect();
    FpmOperator::build(
        c,
        &stars,
        DEFAULT_CLOUD_SIZE_3D,
        WeightParams::default(),
        h,
        NO_CUTS,
        faces,
        &|_| Elasticity::isotropic_3d(E, NU),
        BoundaryMode::Collocation,
        fixed,
    )
    .unwrap()
}

/// A quadratic displacement u_c = a_c + b_c . s + s^T H_c s / 2 in s = (x - centre) / L.
struct QuadraticField {
    centre: [f64; 3],
    l: f64,
    a: [f64; 3],
    b: [[f64; 3]; 3],
    hess: [[[f64; 3]; 3]; 3],
}

impl QuadraticField {
    fn random(seed: u64, centre: [f64; 3], l: f64) -> Self {
        let mut rnd = common::uniform(seed);
        let a = std::array::from_fn(|_| rnd());
        let b = std::array::from_fn(|_| std::array::from_fn(|_| rnd()));
        let mut hess = [[[0.0; 3]; 3]; 3];
        for h in hess.iter_mut() {
            for i in 0..3 {
                for j in i..3 {
                    h[i][j] = rnd();
                    h[j][i] = h[i][j];
                }
            }
        }
        QuadraticField {
            centre,
            l,
            a,
            b,
            hess,
        }
    }

    fn s(&self, x: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|d| (x[d] - self.centre[d]) / self.l)
    }

    fn value(&self, x: [f64; 3]) -> [f64; 3] {
        let s = self.s(x);
        std::array::from_fn(|c| {
            let mut u = self.a[c];
            for i in 0..3 {
                u += self.b[c][i] * s[i];
                for j in 0..3 {
                    u += 0.5 * self.hess[c][i][j] * s[i] * s[j];
                }
            }
            u
        })
    }

    /// g[c][a] = du_c / dx_a.
    fn gradient(&self, x: [f64; 3]) -> [[f64; 3]; 3] {
        let s = self.s(x);
        std::array::from_fn(|c| {
            std::array::from_fn(|a| {
                (self.b[c][a] + (0..3).map(|j| self.hess[c][a][j] * s[j]).sum::<f64>()) / self.l
            })
        })
    }

    /// (lambda + mu) grad div u + mu lap u (constant).
    fn navier(&self) -> [f64; 3] {
        let (lambda, mu) = lame();
        let l2 = self.l * self.l;
        std::array::from_fn(|c| {
            let grad_div: f64 = (0..3).map(|j| self.hess[j][c][j]).sum();
            let lap: f64 = (0..3).map(|k| self.hess[c][k][k]).sum();
            ((lambda + mu) * grad_div + mu * lap) / l2
        })
    }

    /// The scale of its forces, (lambda + 2 mu) max |H| / L^2, and of its stresses.
    fn force_scale(&self) -> f64 {
        let (lambda, mu) = lame();
        let h = self
            .hess
            .iter()
            .flatten()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        (lambda + 2.0 * mu) * h / (self.l * self.l)
    }

    fn stress_scale(&self) -> f64 {
        let (lambda, mu) = lame();
        let g = self.b.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        let h = self
            .hess
            .iter()
            .flatten()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        (lambda + 2.0 * mu) * (g + 3.0 * h) / self.l
    }
}

/// sigma n with sigma = lambda (div u) I + mu (grad u + grad u^T).
fn traction(g: [[f64; 3]; 3], n: [f64; 3]) -> [f64; 3] {
    let (lambda, mu) = lame();
    let div = g[0][0] + g[1][1] + g[2][2];
    std::array::from_fn(|i| {
        (0..3)
            .map(|j| {
                let s = if i == j { lambda * div } else { 0.0 } + mu * (g[i][j] + g[j][i]);
                s * n[j]
            })
            .sum()
    })
}

fn fields(c: &NodeCloud<3>, f: impl Fn([f64; 3]) -> [f64; 3]) -> Vec<Vec<f64>> {
    let mut u = vec![vec![0.0; c.len()]; 3];
    for i in 0..c.len() {
        let v = f(c.point(i));
        for d in 0..3 {
            u[d][i] = v[d];
        }
    }
    u
}

/// Row r of the CSR matrix (ptr, col, val) times u (dof 3 node + component).
fn row_dot(ptr: &[usize], col: &[u32], val: &[f64], r: usize, u: &[Vec<f64>]) -> f64 {
    (ptr[r]..ptr[r + 1])
        .map(|e| val[e] * u[col[e] as usize % 3][col[e] as usize / 3])
        .sum()
}

#[test]
fn the_rows_are_exact_for_quadratic_fields() {
    let (counts, h) = ([7, 6, 5], 1e-3);
    for jitter in [0.0, 0.2] {
        let c = grid(counts, h, jitter);
        let n = c.len();
        let centre = [3.0 * h, 2.5 * h, 2.0 * h];
        for seed in 1..=4 {
            let field = QuadraticField::random(seed, centre, 3.0 * h);
            // Each face's traction is the field's sigma n at its node: the traction rows then
            // hold exactly for the field.
            let mut faces = box_faces(&c, h, &[0, 1, 2]);
            for f in faces.iter_mut() {
                f.traction = traction(field.gradient(c.point(f.node as usize)), f.normal);
            }
            let op = build(&c, h, &faces, &vec![[false; 3]; n]);
            let u = fields(&c, |x| field.value(x));
            let zero = vec![vec![0.0; n]; 3];
            let (ptr, col, val, rhs) = op.static_system(n, &zero, &vec![None; 3 * n]);
            let massless: std::collections::HashSet<usize> = op.massless_dofs().collect();
            let want = field.navier();
            let (force_tol, stress_tol) = (1e-9 * field.force_scale(), 1e-9 * field.stress_scale());
            let mut f = vec![vec![f64::NAN; n]; 3];
            op.apply(&u, &mut f);
            let (mut navier_rows, mut traction_rows) = (0, 0);
            for dof in 0..3 * n {
                let (i, comp) = (dof / 3, dof % 3);
                let got = row_dot(&ptr, &col, &val, dof, &u);
                if massless.contains(&dof) {
                    traction_rows += 1;
                    assert!(
                        (got - rhs[dof]).abs() <= stress_tol,
                        "jitter {jitter} field {seed} node {i} traction {comp}: {got:e} vs {:e}",
                        rhs[dof]
                    );
                } else {
                    navier_rows += 1;
                    assert!(
                        (got - want[comp]).abs() <= force_tol,
                        "jitter {jitter} field {seed} node {i} Navier {comp}: {got:e} vs {:e}",
                        want[comp]
                    );
                    // The time loop's rows are the same rows.
                    assert!((f[comp][i] - got).abs() <= force_tol, "apply at node {i}");
                }
            }
            let interior = (counts[0] - 2) * (counts[1] - 2) * (counts[2] - 2);
            assert_eq!(navier_rows, 3 * interior, "every boundary node is massless");
            assert_eq!(traction_rows, 3 * (n - interior));
            // The traction solve gives the boundary back from the interior and the tractions:
            // its system is the traction rows, so the residual above over |B_TT| sets the
            // error, within 1e-7 of the field (a thousand times the residual's bound).
            let mut v = u.clone();
            for &dof in &massless {
                v[dof % 3][dof / 3] = 0.0;
            }
            op.enforce_tractions(&mut v, 1.0, &mut Vec::new(), &mut Vec::new())
                .unwrap();
            for &dof in &massless {
                let (i, comp) = (dof / 3, dof % 3);
                assert!(
                    (v[comp][i] - u[comp][i]).abs() <= 1e-7,
                    "jitter {jitter} field {seed} node {i} u{comp}: {:e} vs {:e}",
                    v[comp][i],
                    u[comp][i]
                );
            }
        }
    }
}

/// u_c = prod_d sin(k_cd x_d + phi_cd): a smooth field with every second derivative nonzero.
struct Waves {
    k: [[f64; 3]; 3],
    phi: [[f64; 3]; 3],
}

impl Waves {
    fn value(&self, x: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|c| {
            (0..3)
                .map(|d| (self.k[c][d] * x[d] + self.phi[c][d]).sin())
                .product()
        })
    }

    /// d2 u_c / dx_i dx_j.
    fn hessian(&self, c: usize, x: [f64; 3]) -> [[f64; 3]; 3] {
        let arg = |d: usize| self.k[c][d] * x[d] + self.phi[c][d];
        let factor = |d: usize, order: usize| match order {
            0 => arg(d).sin(),
            1 => self.k[c][d] * arg(d).cos(),
            _ => -self.k[c][d] * self.k[c][d] * arg(d).sin(),
        };
        std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                (0..3)
                    .map(|d| factor(d, (d == i) as usize + (d == j) as usize))
                    .product()
            })
        })
    }

    fn navier(&self, x: [f64; 3]) -> [f64; 3] {
        let (lambda, mu) = lame();
        let h: [[[f64; 3]; 3]; 3] = std::array::from_fn(|c| self.hessian(c, x));
        std::array::from_fn(|c| {
            let grad_div: f64 = (0..3).map(|j| h[j][c][j]).sum();
            let lap: f64 = (0..3).map(|k| h[c][k][k]).sum();
            (lambda + mu) * grad_div + mu * lap
        })
    }
}

#[test]
fn a_smooth_static_solution_converges_at_second_order() {
    // On the cube of side 10 mm with Dirichlet data on every boundary node: the body force
    // b = -(Navier of u), so that the exact solution is u.
    let side = 1e-2;
    let k = std::f64::consts::PI / side;
    let waves = Waves {
        k: [
            [k, 0.5 * k, 0.7 * k],
            [0.6 * k, k, 0.4 * k],
            [0.5 * k, 0.8 * k, k],
        ],
        phi: [[0.3, 0.9, 0.2], [1.1, 0.4, 0.7], [0.5, 0.6, 1.3]],
    };
    let mut errors = Vec::new();
    let sizes = [7usize, 9, 11, 13];
    for &m in &sizes {
        let h = side / (m - 1) as f64;
        let c = grid([m; 3], h, 0.0);
        let n = c.len();
        let on_boundary = |i: usize| {
            (0..3).any(|d| c.coords[d][i] < 1e-3 * h || c.coords[d][i] > side - 1e-3 * h)
        };
        let op = build(&c, h, &[], &vec![[false; 3]; n]);
        let exact = fields(&c, |x| waves.value(x));
        let b: Vec<Vec<f64>> = {
            let f = fields(&c, |x| waves.navier(x));
            f.iter().map(|fc| fc.iter().map(|v| -v).collect()).collect()
        };
        let fixed: Vec<Option<f64>> = (0..3 * n)
            .map(|dof| on_boundary(dof / 3).then(|| exact[dof % 3][dof / 3]))
            .collect();
        let (ptr, col, mut val, mut rhs) = op.static_system(n, &b, &fixed);
        // The identity rows of the prescribed dofs scaled like the Navier rows (c11 / h^2), so
        // that the pivoting LU keeps their digits.
        let scale = Elasticity::isotropic_3d(E, NU).c11 / (h * h);
        for dof in (0..3 * n).filter(|&d| fixed[d].is_some()) {
            val[ptr[dof]] *= scale;
            rhs[dof] *= scale;
        }
        let (col, val) = (&col, &val);
        let entries: Vec<(usize, usize, f64)> = (0..3 * n)
            .flat_map(|r| (ptr[r]..ptr[r + 1]).map(move |e| (r, col[e] as usize, val[e])))
            .collect();
        let lu = BandedLu::factor(3 * n, &entries).expect("a regular static system");
        lu.solve(&mut rhs, &mut Vec::new());
        let (mut err, mut norm) = (0.0, 0.0);
        for dof in 0..3 * n {
            let e = exact[dof % 3][dof / 3];
            err += (rhs[dof] - e).powi(2);
            norm += e * e;
        }
        errors.push((h, (err / norm).sqrt()));
    }
    let mut rates = Vec::new();
    for w in errors.windows(2) {
        rates.push((w[0].1 / w[1].1).ln() / (w[0].0 / w[1].0).ln());
    }
    for (k, (h, e)) in errors.iter().enumerate() {
        let rate = if k > 0 {
            format!("{:.3}", rates[k - 1])
        } else {
            "-".into()
        };
        println!("h = {h:.4e} m: relative L2 error {e:.4e}, rate {rate}");
    }
    for (k, r) in rates.iter().enumerate() {
        assert!(*r >= 1.8, "rate {r:.3} from h = {:.3e}", errors[k].0);
    }
}

/// Velocity Verlet of the FPM operator alone: rho a = K u on the dofs with mass, the massless
/// boundary dofs from the traction conditions after each drift, fixed dofs held by `hold`.
struct Explicit<'a> {
    op: &'a FpmOperator<3>,
    u: Vec<Vec<f64>>,
    v: Vec<Vec<f64>>,
    a: Vec<Vec<f64>>,
    /// Per dof: moves with the integrator (neither massless nor fixed).
    free: Vec<bool>,
    rhs: Vec<f64>,
    work: Vec<f64>,
}

impl<'a> Explicit<'a> {
    fn new(op: &'a FpmOperator<3>, u: Vec<Vec<f64>>, fixed: &[[bool; 3]]) -> Self {
        let n = u[0].len();
        let mut free: Vec<bool> = (0..3 * n).map(|d| !fixed[d / 3][d % 3]).collect();
        for d in op.massless_dofs() {
            free[d] = false;
        }
        let mut s = Explicit {
            op,
            v: vec![vec![0.0; n]; 3],
            a: vec![vec![0.0; n]; 3],
            u,
            free,
            rhs: Vec::new(),
            work: Vec::new(),
        };
        s.forces(0.0);
        s
    }

    fn forces(&mut self, t: f64) {
        let op = self.op;
        op.enforce_tractions(&mut self.u, t, &mut self.rhs, &mut self.work)
            .unwrap();
        op.apply(&self.u, &mut self.a);
        for d in 0..self.free.len() {
            self.a[d % 3][d / 3] = if self.free[d] {
                self.a[d % 3][d / 3] / RHO
            } else {
                0.0
            };
        }
    }

    fn step(
        &mut self,
        dt: f64,
        t: f64,
        mut hold: impl FnMut(&mut [Vec<f64>], &mut [Vec<f64>], f64),
    ) {
        for d in (0..self.free.len()).filter(|&d| self.free[d]) {
            let (c, i) = (d % 3, d / 3);
            self.v[c][i] += 0.5 * dt * self.a[c][i];
            self.u[c][i] += dt * self.v[c][i];
        }
        hold(&mut self.u, &mut self.v, t + dt);
        self.forces(t + dt);
        for d in (0..self.free.len()).filter(|&d| self.free[d]) {
            let (c, i) = (d % 3, d / 3);
            self.v[c][i] += 0.5 * dt * self.a[c][i];
        }
    }
}

/// Largest eigenvalue modulus of M^-1 K: the stable step 2 / sqrt(lambda).
fn stable_step(op: &FpmOperator<3>, n: usize, fixed: &[[bool; 3]]) -> f64 {
    let lambda = op.spectral_radius(&vec![RHO; n], fixed).unwrap();
    let bound = op.spectral_bound(&vec![RHO; n], fixed);
    assert!(
        bound >= lambda * (1.0 - 1e-6),
        "the bound bounds: {bound:e} < {lambda:e}"
    );
    2.0 / lambda.sqrt()
}

#[test]
fn a_free_plate_keeps_its_energy_bounded() {
    // A 9 x 9 x 4 plate, every face traction-free (massless boundary nodes), released from a
    // smooth bending-and-stretching displacement.
    let (counts, h) = ([9, 9, 4], 1e-3);
    let c = grid(counts, h, 0.0);
    let n = c.len();
    let fixed = vec![[false; 3]; n];
    let faces = box_faces(&c, h, &[0, 1, 2]);
    let op = build(&c, h, &faces, &fixed);
    let dt = 0.8 * stable_step(&op, n, &fixed);
    let lx = 8.0 * h;
    let u0 = fields(&c, |x| {
        let (sx, sy) = ((x[0] / lx * 3.1).sin(), (x[1] / lx * 2.3).cos());
        [1e-7 * sx * sy, 5e-8 * sy, 2e-7 * sx * (x[1] / lx)]
    });
    // Volumes: the cell of each node, halved per face it is on.
    let mut volume = vec![h * h * h; n];
    for f in &faces {
        volume[f.node as usize] *= 0.5;
    }
    let elastic = Elasticity::isotropic_3d(E, NU);
    let energy = |s: &Explicit| {
        let mut e = 0.0;
        for i in 0..n {
            let kinetic: f64 = (0..3).map(|c| s.v[c][i] * s.v[c][i]).sum();
            e += volume[i] * (0.5 * RHO * kinetic + elastic.energy_density(&op.gradient(i, &s.u)));
        }
        e
    };
    let mut sim = Explicit::new(&op, u0, &fixed);
    let e0 = energy(&sim);
    let steps = 10_000;
    let (mut first, mut last) = (0.0f64, 0.0f64);
    for k in 0..steps {
        sim.step(dt, k as f64 * dt, |_, _, _| {});
        if k % 10 == 0 {
            let e = energy(&sim);
            assert!(e.is_finite());
            if k < 1000 {
                first = first.max(e);
            }
            if k >= steps - 1000 {
                last = last.max(e);
            }
        }
    }
    println!(
        "dt = {dt:.4e} s; energy at the start {e0:.6e} J, largest over the first 1000 steps \
         {first:.6e} J, over the last 1000 {last:.6e} J (ratio {:.6})",
        last / first
    );
    // Verlet's energy oscillates by O((omega dt)^2) about a bounded shadow energy; a growing
    // mode would grow by orders of magnitude in 10,000 steps.
    assert!(last <= 1.02 * first, "energy grew: {first:e} -> {last:e}");
    assert!(
        first <= 1.5 * e0,
        "energy at the start: {e0:e} -> {first:e}"
    );
}

#[test]
fn a_dilatational_front_runs_at_the_p_wave_speed() {
    // A bar along x, 3 x 3 nodes across, its lateral faces on rollers (u_y = u_z = 0 on every
    // node: no faces there), so the strain is uniaxial and the front runs at
    // c_P = sqrt((lambda + 2 mu) / rho). The end x = 0 is driven at a velocity that ramps to
    // v0 over t_r, the end x = L is traction-free.
    let (counts, h) = ([161, 3, 3], 1e-3);
    let c = grid(counts, h, 0.0);
    let n = c.len();
    let mut fixed: Vec<[bool; 3]> = vec![[false, true, true]; n];
    let driven: Vec<usize> = (0..n).filter(|&i| c.coords[0][i] < 1e-3 * h).collect();
    for &i in &driven {
        fixed[i][0] = true;
    }
    let mut faces = box_faces(&c, h, &[0]);
    faces.retain(|f| f.normal[0] > 0.0);
    let op = build(&c, h, &faces, &fixed);
    let (lambda, mu) = lame();
    let cp = ((lambda + 2.0 * mu) / RHO).sqrt();
    let dt = 0.5 * stable_step(&op, n, &fixed);
    let (v0, rise) = (1.0, 10.0 * h / cp);
    let drive = |t: f64| {
        if t < rise {
            v0 * t * t / (2.0 * rise)
        } else {
            v0 * (t - 0.5 * rise)
        }
    };
    let stations = [40.0 * h, 100.0 * h];
    let nodes_at = |x: f64| -> Vec<usize> {
        (0..n)
            .filter(|&i| (c.coords[0][i] - x).abs() < 1e-3 * h)
            .collect()
    };
    let at: Vec<Vec<usize>> = stations.iter().map(|&x| nodes_at(x)).collect();
    let mut sim = Explicit::new(&op, vec![vec![0.0; n]; 3], &fixed);
    let mut arrival = [f64::NAN; 2];
    let mut previous = [0.0; 2];
    let mut t = 0.0;
    while arrival.iter().any(|a| a.is_nan()) && t < 2.0 * stations[1] / cp + rise {
        sim.step(dt, t, |u, v, t| {
            for &i in &driven {
                u[0][i] = drive(t);
                v[0][i] = if t < rise { v0 * t / rise } else { v0 };
            }
        });
        t += dt;
        for s in 0..2 {
            let mean = at[s].iter().map(|&i| sim.v[0][i]).sum::<f64>() / at[s].len() as f64;
            // The front is where the velocity reaches half the driving one (interpolated).
            if arrival[s].is_nan() && mean >= 0.5 * v0 {
                arrival[s] = t - dt * (mean - 0.5 * v0) / (mean - previous[s]);
            }
            previous[s] = mean;
        }
    }
    let speed = (stations[1] - stations[0]) / (arrival[1] - arrival[0]);
    let error = speed / cp - 1.0;
    println!(
        "dt = {dt:.4e} s; front at {:.4e} s and {:.4e} s: speed {speed:.2} m/s against c_P = \
         {cp:.2} m/s ({:+.3} %)",
        arrival[0],
        arrival[1],
        100.0 * error
    );
    assert!(error.abs() <= 0.03, "front speed {speed} vs {cp}");
}

/// A 3D FPM plate through the engine (`Simulation<3>`): every face a traction face, the x
/// faces pulled apart by a ramped traction sigma n = t (t on x = L, -t on x = 0: no net force),
/// released from a smooth velocity.
fn engine_setup(threads: usize) -> BodySetup<3> {
    let (counts, h) = ([8, 6, 4], 1e-3);
    let c = grid(counts, h, 0.0);
    let lx = 7.0 * h;
    let mut faces = box_faces(&c, h, &[0, 1, 2]);
    for f in faces.iter_mut().filter(|f| f.normal[0] != 0.0) {
        f.traction = [2e6 * f.normal[0], 0.0, 5e5 * f.normal[0]];
        f.amplitude = Amplitude::Ramp { rise_time: 2e-6 };
    }
    let v0 = [
        c.coords[1].iter().map(|&y| (y * 900.0).sin()).collect(),
        c.coords[0].iter().map(|&x| (x / lx * 2.0).cos()).collect(),
        c.coords[2].iter().map(|&z| (z * 700.0).sin()).collect(),
    ];
    BodySetup {
        cloud: c,
        density: RHO,
        materials: None,
        pd: None,
        fpm: Some(FpmModel {
            elastic: Elasticity::isotropic_3d(E, NU),
            cloud_size: DEFAULT_CLOUD_SIZE_3D,
            weight: WeightParams::default(),
            spacing: h,
            cuts: vec![],
            faces,
            boundary: BoundaryMode::Collocation,
        }),
        fpm_nodes: vec![],
        loads: vec![],
        prescribed: vec![],
        initial_displacement: None,
        initial_velocity: Some(v0),
        dt: None,
        safety_factor: 0.8,
        damping: 0.0,
        threads,
        energy_every: 5,
        switching: None,
    }
}

fn engine_plate(threads: usize) -> Simulation<3> {
    Simulation::new(engine_setup(threads)).unwrap()
}

/// Everything a run leaves, as bits.
fn fingerprint(sim: &mut Simulation<3>) -> Vec<u64> {
    let mut out: Vec<u64> = Vec::new();
    for c in sim.displacement().iter().chain(sim.velocity().iter()) {
        out.extend(c.iter().map(|v| v.to_bits()));
    }
    for e in sim.take_energy_history() {
        out.extend([
            e.step,
            e.kinetic.to_bits(),
            e.elastic.to_bits(),
            e.external_work.to_bits(),
        ]);
    }
    out
}

#[test]
fn the_engine_runs_a_3d_fpm_body_with_the_same_bits_in_both_executors() {
    // The team executor on 1 to 3 threads and the reference executor (`step`) run the same
    // stage functions on the same rows: the same bits. The run must also move the boundary
    // (the traction solve acts) and stay finite.
    let steps = 200;
    let mut reference = engine_plate(1);
    for _ in 0..steps {
        reference.step().unwrap();
    }
    let moved = reference.displacement()[0]
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(moved > 0.0 && moved.is_finite());
    // The same run by the operator alone (`Explicit`, the Verlet loop written out): the
    // engine's stages compute the same motion, to the tolerance of their traction solves.
    // Both stop at 1e-9 of the right-hand side (`fpm::block_solver`), from different guesses:
    // their massless displacements may differ by 2 cond 1e-9, 4e-8 at the condition ~20 of
    // these blocks, each step, which a stable scheme adds up at most linearly, 8e-6 over the
    // 200 steps; a stage that left out or doubled a term would be off by a percent or more.
    let setup = engine_setup(1);
    let fpm = setup.fpm.as_ref().unwrap();
    let n = setup.cloud.len();
    let fixed = vec![[false; 3]; n];
    let op = build(&setup.cloud, fpm.spacing, &fpm.faces, &fixed);
    let mut alone = Explicit::new(&op, vec![vec![0.0; n]; 3], &fixed);
    let v0 = setup.initial_velocity.as_ref().unwrap();
    for d in (0..3 * n).filter(|&d| alone.free[d]) {
        alone.v[d % 3][d / 3] = v0[d % 3][d / 3];
    }
    let dt = reference.dt();
    for k in 0..steps {
        alone.step(dt, k as f64 * dt, |_, _, _| {});
    }
    let mut worst = 0.0f64;
    for c in 0..3 {
        for i in 0..n {
            worst = worst.max((reference.displacement()[c][i] - alone.u[c][i]).abs());
        }
    }
    println!("engine against the operator alone: {worst:.3e} m of {moved:.3e} m");
    assert!(worst <= 1e-5 * moved, "{worst:e} of {moved:e}");
    let want = fingerprint(&mut reference);
    for threads in [1, 2, 3] {
        let mut sim = engine_plate(threads);
        sim.run(steps).unwrap();
        assert!(fingerprint(&mut sim) == want, "team on {threads} threads");
    }
}
