//! The FPM operator (`fpm::FpmOperator`; Oñate, Perazzo & Miquel 2001) against linear
//! elasticity:
//! - affine fields (patch test): every Navier row gives zero force, to round-off;
//! - quadratic fields: every row gives the constant body force of Navier's equation
//!   f = (lambda + mu) grad div u + mu lap u, with lambda = E nu / (1 - nu^2) in plane stress
//!   and E nu / ((1 + nu)(1 - 2 nu)) in plane strain (mu = E / (2 (1 + nu)));
//! - stresses are sigma = D eps of the field at the star (exact for quadratic fields);
//! - boundary rows: the FIC rows add -(2/h) sigma n per face; the collocated traction
//!   conditions reproduce the affine field that satisfies them;
//! - the spectral radius that sets the stable step bounds the interior operator's Fourier
//!   symbol from below and reaches it, and a run at 0.99 of that step stays bounded;
//! - the spectral radius (restarted Arnoldi) is the largest |eigenvalue| of the dense matrix of
//!   the explicit operator to 1e-8 under traction, FIC and Dirichlet boundaries, finds a
//!   dominant complex pair, and does not depend on the thread count;
//! - the cheap spectral bound (`FpmOperator::spectral_bound`) is at least that largest
//!   |eigenvalue| and the Arnoldi estimate, on plain and on notched, coupled bodies, without
//!   being loose enough to be useless, and does not depend on the thread count;
//! - a coupled body passes the ghost-force (patch) test of the FPM-PD coupling (Shojaei et
//!   al. 2016): an affine field leaves no force on any node, next to the interface included.
//!
//! Round-off bound (per star k, `Bound`): the rows come from a QR least-squares fit, so the
//! weights carry a relative error ~ eps sqrt(cond(A)), and a row's sum over its N members
//! another N eps; both act on sum_m |B_m| |u_m| (B_m the member's 2x2 block, u_m its
//! displacement). The bound is eps (N + 16 sqrt(cond_max)) sum_m |B_m| |u_m|: ~1e-12 of that
//! sum here, while the forces of the quadratic fields are ~1e-3 of it and a wrong modulus
//! changes them by tens of percent. Run with `cargo test --release`.

// Index loops over nodes and components, as the equations are written.
#![allow(clippy::needless_range_loop)]

use peripoint_core::fpm::{BoundaryMode, Face, FpmOperator, WeightParams};
use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, NodeCloud, Segment};
use peripoint_core::krylov::{largest_eigenvalue, KrylovParams};
use peripoint_core::loads::{Amplitude, Motion, Prescribed};
use peripoint_core::material::{voigt, Elasticity, Plane, Pmb};
use peripoint_core::{BodySetup, FpmModel, PdModel, Simulation};

const E: f64 = 65e9;
const NU: f64 = 1.0 / 3.0;
const RHO: f64 = 2235.0;
const EPS: f64 = f64::EPSILON;

/// Lamé constants of the 2D model, written from the textbook (not from `Elasticity`).
fn lame(plane: Plane) -> (f64, f64) {
    let mu = E / (2.0 * (1.0 + NU));
    let lambda = match plane {
        Plane::Stress => E * NU / (1.0 - NU * NU),
        Plane::Strain => E * NU / ((1.0 + NU) * (1.0 - 2.0 * NU)),
    };
    (lambda, mu)
}

/// sigma = (s_xx, s_yy, s_xy) = lambda tr(eps) I + 2 mu eps, grad = (u_x,x, u_x,y, u_y,x, u_y,y).
fn stress(plane: Plane, g: [f64; 4]) -> [f64; 3] {
    let (l, m) = lame(plane);
    let tr = g[0] + g[3];
    [
        l * tr + 2.0 * m * g[0],
        l * tr + 2.0 * m * g[3],
        m * (g[1] + g[2]),
    ]
}

struct Rng(u64);

impl Rng {
    fn sym(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

const H: f64 = 1e-3;
const NX: usize = 21;
const NY: usize = 17;

/// A 21 x 17 vertex grid, h = 1 mm (its edges are nodes, so faces sit on them); `perturb`
/// moves the nodes off the grid by up to that many spacings (the edges stay straight).
fn cloud(perturb: f64) -> NodeCloud<2> {
    let (mut c, _) = regular_grid_2d(
        [0.0, 0.0],
        [(NX - 1) as f64 * H, (NY - 1) as f64 * H],
        [NX, NY],
        Centring::Vertex,
        1e-3,
    );
    let mut rng = Rng(17);
    for i in 0..c.len() {
        let (col, row) = (i % NX, i / NX);
        let (dx, dy) = (perturb * H * rng.sym(), perturb * H * rng.sym());
        if col != 0 && col != NX - 1 {
            c.coords[0][i] += dx;
        }
        if row != 0 && row != NY - 1 {
            c.coords[1][i] += dy;
        }
    }
    c
}

/// The four edges as traction-free faces (corners get two), outward normals, h_f = h.
fn faces(c: &NodeCloud<2>) -> Vec<Face<2>> {
    let mut f = Vec::new();
    for i in 0..c.len() {
        let (col, row) = (i % NX, i / NX);
        let mut add = |normal: [f64; 2]| {
            f.push(Face {
                node: i as u32,
                normal,
                spacing: H,
                traction: [0.0, 0.0],
                amplitude: Amplitude::Step,
                fitted: false,
            })
        };
        if col == 0 {
            add([-1.0, 0.0]);
        }
        if col == NX - 1 {
            add([1.0, 0.0]);
        }
        if row == 0 {
            add([0.0, -1.0]);
        }
        if row == NY - 1 {
            add([0.0, 1.0]);
        }
    }
    f
}

fn operator(
    c: &NodeCloud<2>,
    size: usize,
    faces: &[Face<2>],
    mode: BoundaryMode,
    plane: Plane,
    fixed: &[[bool; 2]],
) -> FpmOperator<2> {
    let stars: Vec<u32> = (0..c.len() as u32).collect();
    FpmOperator::build(
        c,
        &stars,
        size,
        WeightParams::default(),
        H,
        &[] as &[Segment],
        faces,
        &|_| Elasticity::isotropic_2d(E, NU, plane),
        mode,
        fixed,
    )
    .unwrap()
}

/// Round-off bounds per star (see the module doc).
struct Bound {
    force: Vec<f64>,
    gradient: Vec<f64>,
}

impl Bound {
    fn new(op: &FpmOperator<2>, u: &[Vec<f64>]) -> Self {
        let e = op.elastic[0];
        let block = e.c11.abs() + e.c12.abs() + 2.0 * e.c66.abs();
        let k = 16.0 * op.rows.worst_condition.sqrt();
        let mut force = Vec::new();
        let mut gradient = Vec::new();
        for s in 0..op.stars().len() {
            let (a, b) = (op.clouds.offsets[s], op.clouds.offsets[s + 1]);
            let (mut f, mut g) = (0.0, 0.0);
            let weights = op.rows.grad[a..b].iter().zip(&op.rows.hess[a..b]);
            for (m, (w, h)) in op.clouds.members[a..b].iter().zip(weights) {
                let um = u[0][*m as usize].abs().max(u[1][*m as usize].abs());
                f += block * (h[0][0].abs() + h[0][1].abs() + h[1][1].abs()) * um;
                g += (w[0].abs() + w[1].abs()) * um;
            }
            let scale = EPS * ((b - a) as f64 + k);
            force.push(scale * f);
            gradient.push(scale * g);
        }
        Bound { force, gradient }
    }
}

/// u = u0 + G x.
fn affine(c: &NodeCloud<2>, u0: [f64; 2], g: [f64; 4]) -> [Vec<f64>; 2] {
    let (x, y) = (&c.coords[0], &c.coords[1]);
    [
        (0..c.len())
            .map(|i| u0[0] + g[0] * x[i] + g[1] * y[i])
            .collect(),
        (0..c.len())
            .map(|i| u0[1] + g[2] * x[i] + g[3] * y[i])
            .collect(),
    ]
}

/// A quadratic field about (xc, yc): u_x = a0 X^2 + a1 X Y + a2 Y^2 + G0 X + G1 Y + c,
/// u_y = b0 X^2 + b1 X Y + b2 Y^2 + G2 X + G3 Y + c' (X = x - xc, Y = y - yc); returns the
/// field, its gradient at each node and its Navier force (constant).
#[allow(clippy::type_complexity)]
fn quadratic(
    c: &NodeCloud<2>,
    a: [f64; 3],
    b: [f64; 3],
    plane: Plane,
) -> ([Vec<f64>; 2], Vec<[f64; 4]>, [f64; 2]) {
    let (xc, yc) = (0.5 * (NX - 1) as f64 * H, 0.5 * (NY - 1) as f64 * H);
    let g = [3e-4, -1e-4, 2e-4, -5e-4];
    let n = c.len();
    let mut u = [vec![0.0; n], vec![0.0; n]];
    let mut grad = vec![[0.0; 4]; n];
    for i in 0..n {
        let (x, y) = (c.coords[0][i] - xc, c.coords[1][i] - yc);
        u[0][i] = a[0] * x * x + a[1] * x * y + a[2] * y * y + g[0] * x + g[1] * y + 2e-6;
        u[1][i] = b[0] * x * x + b[1] * x * y + b[2] * y * y + g[2] * x + g[3] * y - 1e-6;
        grad[i] = [
            2.0 * a[0] * x + a[1] * y + g[0],
            a[1] * x + 2.0 * a[2] * y + g[1],
            2.0 * b[0] * x + b[1] * y + g[2],
            b[1] * x + 2.0 * b[2] * y + g[3],
        ];
    }
    // grad div u = (u_x,xx + u_y,xy, u_x,xy + u_y,yy), lap u = (u_x,xx + u_x,yy, ...).
    let (l, m) = lame(plane);
    let div_grad = [2.0 * a[0] + b[1], a[1] + 2.0 * b[2]];
    let lap = [2.0 * a[0] + 2.0 * a[2], 2.0 * b[0] + 2.0 * b[2]];
    let f = [
        (l + m) * div_grad[0] + m * lap[0],
        (l + m) * div_grad[1] + m * lap[1],
    ];
    (u, grad, f)
}

fn apply(op: &FpmOperator<2>, u: &[Vec<f64>; 2]) -> [Vec<f64>; 2] {
    let n = u[0].len();
    let mut f = [vec![f64::NAN; n], vec![f64::NAN; n]];
    op.apply(u, &mut f);
    f
}

#[test]
fn affine_fields_give_zero_force_in_every_navier_row() {
    let none = vec![[false; 2]; NX * NY];
    for perturb in [0.0, 0.25] {
        let c = cloud(perturb);
        for size in [9, 13] {
            for plane in [Plane::Stress, Plane::Strain] {
                // No faces: every node, edges included, takes a (one-sided) Navier row.
                let op = operator(&c, size, &[], BoundaryMode::Collocation, plane, &none);
                for (u0, g) in [
                    ([1e-5, -2e-5], [1e-3, 0.0, 0.0, 0.0]),
                    ([0.0, 0.0], [0.0, 5e-4, 5e-4, 0.0]),
                    ([3e-6, 4e-6], [2e-4, -7e-4, 3e-4, -1e-3]),
                ] {
                    let u = affine(&c, u0, g);
                    let f = apply(&op, &u);
                    let bound = Bound::new(&op, &u);
                    // The bound is far below a single member's share E |G| / h: 2e-9 of it on
                    // the grid, 1e-7 on the perturbed cloud (cond(A) 2e6 for 9 nodes); the
                    // errors themselves are below 1e-12 of it.
                    let term = E * g.iter().fold(0.0f64, |m, v| m.max(v.abs())) / H;
                    for i in 0..c.len() {
                        assert!(bound.force[i] < 1e-6 * term);
                        for d in 0..2 {
                            assert!(
                                f[d][i].abs() <= bound.force[i],
                                "perturb {perturb} size {size} node {i}: f{d} = {:e} > {:e}",
                                f[d][i],
                                bound.force[i]
                            );
                        }
                    }
                    // Stresses: D eps of the field at every star.
                    let sigma: Vec<Vec<f64>> = op.stresses(&u).iter().map(voigt).collect();
                    let want = stress(plane, g);
                    for (i, s) in sigma.iter().enumerate() {
                        for q in 0..3 {
                            let tol = (E / (1.0 - 2.0 * NU)) * 4.0 * bound.gradient[i];
                            assert!(
                                (s[q] - want[q]).abs() <= tol,
                                "node {i} sigma{q}: {:e} vs {:e}",
                                s[q],
                                want[q]
                            );
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn quadratic_fields_give_the_navier_body_force() {
    let none = vec![[false; 2]; NX * NY];
    for perturb in [0.0, 0.25] {
        let c = cloud(perturb);
        for size in [9, 13] {
            for plane in [Plane::Stress, Plane::Strain] {
                let op = operator(&c, size, &[], BoundaryMode::Collocation, plane, &none);
                for (a, b) in [
                    ([1.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
                    ([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
                    ([0.3, -0.7, 0.2], [-0.4, 0.5, 0.9]),
                ] {
                    let (u, grad, want) = quadratic(&c, a, b, plane);
                    let f = apply(&op, &u);
                    let bound = Bound::new(&op, &u);
                    let size_of = want[0].abs().max(want[1].abs());
                    for i in 0..c.len() {
                        // The bound leaves the force meaningful: below 1e-6 of it.
                        assert!(bound.force[i] < 1e-6 * size_of, "{}", bound.force[i]);
                        for d in 0..2 {
                            assert!(
                                (f[d][i] - want[d]).abs() <= bound.force[i],
                                "perturb {perturb} size {size} {plane:?} node {i}: f{d} = {:e}, \
                                 Navier {:e}, bound {:e}",
                                f[d][i],
                                want[d],
                                bound.force[i]
                            );
                        }
                    }
                    // Stresses at each star: D eps(x_star), the gradient rows exact for quadratics.
                    for (i, s) in op.stresses(&u).iter().map(voigt).enumerate() {
                        let w = stress(plane, grad[i]);
                        let tol = (E / (1.0 - 2.0 * NU)) * 4.0 * bound.gradient[i];
                        for q in 0..3 {
                            assert!((s[q] - w[q]).abs() <= tol, "node {i} sigma{q}");
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn the_plane_stress_operator_is_not_the_plane_strain_one() {
    // The comparison above tells wrong operators apart: the plane-stress operator misses the
    // plane-strain Navier force (lambda smaller by (1 - 2 nu)/(1 - nu) = 1/2) by far more than
    // the bound, and a factor 2 or a lost grad div coupling would miss by as much.
    let c = cloud(0.0);
    let none = vec![[false; 2]; NX * NY];
    let op = operator(&c, 13, &[], BoundaryMode::Collocation, Plane::Stress, &none);
    let (a, b) = ([0.3, -0.7, 0.2], [-0.4, 0.5, 0.9]);
    let (u, _, strain) = quadratic(&c, a, b, Plane::Strain);
    let (_, _, stress_force) = quadratic(&c, a, b, Plane::Stress);
    let f = apply(&op, &u);
    let bound = Bound::new(&op, &u);
    let centre = (NY / 2) * NX + NX / 2;
    let miss = |want: [f64; 2]| {
        (0..2)
            .map(|d| (f[d][centre] - want[d]).abs())
            .fold(0.0, f64::max)
    };
    assert!(miss(stress_force) <= bound.force[centre]);
    assert!(miss(strain) > 1e6 * bound.force[centre]);
    assert!(miss([2.0 * stress_force[0], 2.0 * stress_force[1]]) > 1e6 * bound.force[centre]);
    // Without the grad div coupling (lambda + mu -> mu).
    let (l, m) = lame(Plane::Stress);
    let k = m / (l + m);
    let uncoupled = [
        stress_force[0] - (1.0 - k) * (l + m) * (2.0 * a[0] + b[1]),
        stress_force[1] - (1.0 - k) * (l + m) * (a[1] + 2.0 * b[2]),
    ];
    assert!(miss(uncoupled) > 1e6 * bound.force[centre]);
}

#[test]
fn boundary_rows_are_the_traction_terms_of_an_affine_field() {
    let c = cloud(0.0);
    let n = c.len();
    let none = vec![[false; 2]; n];
    let fs = faces(&c);
    let g = [2e-4, -7e-4, 3e-4, -1e-3];
    let u = affine(&c, [3e-6, 4e-6], g);
    let sigma = stress(Plane::Stress, g);
    // FIC: rho u_tt = S^T D S u + b + sum_f (2 / h_f)(t - (D S u) n_f); the operator holds all
    // but t. For an affine field S^T D S u = 0, so a boundary row is -sum_f (2/h) sigma n_f.
    let op = operator(&c, 13, &fs, BoundaryMode::Fic, Plane::Stress, &none);
    let f = apply(&op, &u);
    let bound = Bound::new(&op, &u);
    for i in 0..n {
        let mut want = [0.0; 2];
        for face in fs.iter().filter(|f| f.node as usize == i) {
            let [nx, ny] = face.normal;
            want[0] -= 2.0 / face.spacing * (sigma[0] * nx + sigma[2] * ny);
            want[1] -= 2.0 / face.spacing * (sigma[2] * nx + sigma[1] * ny);
        }
        // The traction rows are first derivatives times 2 / h: bound them like the gradients.
        let tol = bound.force[i] + 4.0 * (2.0 / H) * (E / (1.0 - 2.0 * NU)) * bound.gradient[i];
        for d in 0..2 {
            assert!(
                (f[d][i] - want[d]).abs() <= tol,
                "node {i}: f{d} = {:e}, want {:e}",
                f[d][i],
                want[d]
            );
        }
    }
    // Collocation: the boundary nodes are massless (no row, force 0), and the traction
    // conditions (D S u) n = t with t = sigma n give back the affine field's boundary values
    // from the interior ones, whatever the boundary held before.
    let mut fs_t = fs.clone();
    for face in fs_t.iter_mut() {
        let [nx, ny] = face.normal;
        face.traction = [sigma[0] * nx + sigma[2] * ny, sigma[2] * nx + sigma[1] * ny];
    }
    let op = operator(
        &c,
        13,
        &fs_t,
        BoundaryMode::Collocation,
        Plane::Stress,
        &none,
    );
    assert_eq!(op.massless.len(), 2 * (NX + NY) - 4);
    let f = apply(&op, &u);
    for &i in &op.massless {
        assert_eq!([f[0][i as usize], f[1][i as usize]], [0.0, 0.0]);
    }
    let mut v = u.clone();
    for &i in &op.massless {
        v[0][i as usize] = 1.0;
        v[1][i as usize] = -1.0;
    }
    let (mut rhs, mut work) = (Vec::new(), Vec::new());
    op.enforce_tractions(&mut v, 0.0, &mut rhs, &mut work)
        .unwrap();
    let scale = g.iter().fold(0.0f64, |m, x| m.max(x.abs())) * H;
    for &i in &op.massless {
        for d in 0..2 {
            // Round-off of the solve: eps |u| cond(boundary block), |u| ~ 25 |G| h here, so
            // 1e-9 |G| h allows a condition up to 2e5 (the errors are ~1e-14 |G| h).
            let err = (v[d][i as usize] - u[d][i as usize]).abs();
            assert!(err <= 1e-9 * scale, "node {i}: {err:e}");
        }
    }
}

/// The largest |eigenvalue| / rho of the interior Navier operator over its Fourier symbol:
/// K(k) = sum_m B_m exp(i k . xi_m) for the 2x2 blocks B_m of the plane Navier operator
/// S^T D S of star k's members at xi_m = x_m - x_star, k over [0, pi/h]^2 (the symbol of a grid
/// operator is periodic, and the stencil's mirror symmetry makes the quarter enough).
fn symbol_radius(op: &FpmOperator<2>, c: &NodeCloud<2>, star: usize) -> f64 {
    let e = op.elastic[0];
    let (a, b) = (op.clouds.offsets[star], op.clouds.offsets[star + 1]);
    let xs = c.point(op.stars()[star] as usize);
    let members: Vec<([f64; 2], [f64; 4])> = (a..b)
        .map(|m| {
            let h = op.rows.hess[m];
            let xm = c.point(op.clouds.members[m] as usize);
            // The Navier block for the member's weights (d2/dx2, d2/dxdy, d2/dy2).
            let block = [
                e.c11 * h[0][0] + e.c66 * h[1][1],
                (e.c12 + e.c66) * h[0][1],
                (e.c12 + e.c66) * h[0][1],
                e.c66 * h[0][0] + e.c11 * h[1][1],
            ];
            ([xm[0] - xs[0], xm[1] - xs[1]], block)
        })
        .collect();
    let steps = 200;
    let mut best = 0.0f64;
    for p in 0..=steps {
        for q in 0..=steps {
            let k = [
                std::f64::consts::PI / H * p as f64 / steps as f64,
                std::f64::consts::PI / H * q as f64 / steps as f64,
            ];
            let mut re = [0.0; 4];
            let mut im = [0.0; 4];
            for (xi, bl) in &members {
                let ph = k[0] * xi[0] + k[1] * xi[1];
                for r in 0..4 {
                    re[r] += bl[r] * ph.cos();
                    im[r] += bl[r] * ph.sin();
                }
            }
            // The symmetric cloud's odd part cancels: the symbol is real.
            let size = re.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(im.iter().all(|v| v.abs() <= 1e-9 * size.max(1.0)));
            // Eigenvalues of the real symmetric 2x2 matrix [[a, b], [b, d]].
            let (ra, rb, rd) = (re[0], 0.5 * (re[1] + re[2]), re[3]);
            let mean = 0.5 * (ra + rd);
            let rad = (0.25 * (ra - rd).powi(2) + rb * rb).sqrt();
            best = best.max((mean - rad).abs()).max((mean + rad).abs());
        }
    }
    best / RHO
}

#[test]
fn the_stable_step_comes_from_the_operator_spectrum() {
    // A square 31 x 31 grid, h = 1 mm, 3 x 3 clouds (q = 1.1, beta = 0.25), the outer ring held
    // in both components: every free node has the interior cloud, and the operator on the free
    // dofs is the symmetric restriction of the grid operator, whose eigenvalues lie within the
    // range of its Fourier symbol and approach the symbol's extreme as the grid grows
    // (Rayleigh quotients of a compression of a self-adjoint operator).
    let m = 31;
    let (c, _) = regular_grid_2d(
        [0.0, 0.0],
        [(m - 1) as f64 * H, (m - 1) as f64 * H],
        [m, m],
        Centring::Vertex,
        1e-3,
    );
    let n = c.len();
    let held: Vec<bool> = (0..n)
        .map(|i| i % m == 0 || i % m == m - 1 || i / m == 0 || i / m == m - 1)
        .collect();
    let fixed: Vec<[bool; 2]> = held.iter().map(|&h| [h, h]).collect();
    let stars: Vec<u32> = (0..n as u32).collect();
    let op = FpmOperator::build(
        &c,
        &stars,
        9,
        WeightParams::default(),
        H,
        &[] as &[Segment],
        &[],
        &|_| Elasticity::isotropic_2d(E, NU, Plane::Stress),
        BoundaryMode::Collocation,
        &fixed,
    )
    .unwrap();
    let lambda = op.spectral_radius(&vec![RHO; n], &fixed).unwrap();
    assert!(lambda > 0.0);
    // The symbol of the star at the centre (stars are the nodes in order).
    let sym = symbol_radius(&op, &c, (m / 2) * m + m / 2);
    // Upper: the Rayleigh bound (the Ritz values of a symmetric operator lie within its
    // spectrum).
    assert!(lambda <= sym * (1.0 + 1e-9), "{lambda:e} > symbol {sym:e}");
    // Lower: the highest Dirichlet modes of 29 free nodes per axis sit within (pi / 30)^2 ~ 1 %
    // of the symbol's extreme (its curvature there is O(1) in k h); 2 % allows for the
    // estimate's last digits.
    assert!(lambda >= 0.98 * sym, "{lambda:e} < 0.98 x symbol {sym:e}");
    let dt_sym = 2.0 / sym.sqrt();
    println!(
        "spectral radius {lambda:.6e}, symbol {sym:.6e}, dt = {:.2} ns (symbol: {:.2} ns)",
        2e9 / lambda.sqrt(),
        dt_sym * 1e9
    );
    // The stable step of this 9-node cloud (h = 1 mm, q = 1.1, beta = 0.25) from a Fourier
    // analysis of the interior operator, done apart from the engine, is 152 ns.
    assert!((dt_sym * 1e9 - 152.0).abs() < 1.0, "{} ns", dt_sym * 1e9);

    // The simulation of that body takes dt_fpm = 2 / sqrt(lambda), and Verlet at 0.99 of it
    // never grows the displacement: with v0 = 0 each mode evolves as u0 cos(n theta),
    // cos(theta) = 1 - (omega dt)^2 / 2, so ||u_n||_2 <= ||u_0||_2 while omega dt <= 2 (the
    // modes are orthogonal: the free-dof operator is symmetric). Beyond the stable step the
    // fastest mode grows by ~1.15 per step.
    let mut rng = Rng(3);
    let u0: [Vec<f64>; 2] = std::array::from_fn(|_| {
        (0..n)
            .map(|i| if held[i] { 0.0 } else { 1e-9 * rng.sym() })
            .collect()
    });
    let edge: Vec<u32> = (0..n as u32).filter(|&i| held[i as usize]).collect();
    let mut sim = Simulation::new(BodySetup {
        cloud: c,
        density: RHO,
        materials: None,
        pd: None,
        fpm: Some(FpmModel {
            elastic: Elasticity::isotropic_2d(E, NU, Plane::Stress),
            cloud_size: 9,
            weight: WeightParams::default(),
            spacing: H,
            cuts: vec![],
            faces: vec![],
            boundary: BoundaryMode::Collocation,
        }),
        fpm_nodes: vec![],
        loads: vec![],
        prescribed: (0..2)
            .map(|component| Prescribed {
                nodes: edge.clone(),
                component,
                motion: Motion::Displacement(0.0),
            })
            .collect(),
        initial_displacement: Some(u0.clone()),
        initial_velocity: None,
        dt: None,
        safety_factor: 0.99,
        damping: 0.0,
        threads: 1,
        energy_every: 1000,
        switching: None,
    })
    .unwrap();
    assert!((sim.dt_stable_fpm() * lambda.sqrt() / 2.0 - 1.0).abs() < 1e-12);
    assert_eq!(sim.dt_stable(), sim.dt_stable_fpm());
    assert!((sim.dt() / sim.dt_stable() - 0.99).abs() < 1e-15);
    let norm = |u: [&[f64]; 2]| {
        u.iter()
            .flat_map(|c| c.iter())
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt()
    };
    let start = norm([&u0[0], &u0[1]]);
    for _ in 0..200 {
        sim.run(10).unwrap();
        let now = norm(sim.displacement());
        assert!(
            now <= start * (1.0 + 1e-6),
            "{now:e} > {start:e} at step {}",
            sim.steps_done()
        );
    }
}

#[test]
fn a_coupled_body_has_no_ghost_forces() {
    // The ghost-force (patch) test of the coupling (Shojaei et al. 2016): a PD block (columns
    // 8..16, rows 5..12) inside an FPM plate (no faces), an affine field with stretch, shear
    // and rotation parts: every node's internal force vanishes to round-off, the PD nodes next
    // to the FPM zone included (their horizons are complete, whatever the partners' kind), and
    // so do the FPM nodes whose clouds hold PD nodes.
    let c = cloud(0.0);
    let n = c.len();
    let delta = 3.0 * H;
    let in_block = |i: usize| (8..16).contains(&(i % NX)) && (5..12).contains(&(i / NX));
    let pmb = Pmb::plane_stress(E, 204.0, 1e-3, delta);
    let mut sim = Simulation::new(BodySetup {
        cloud: c.clone(),
        density: RHO,
        materials: None,
        pd: Some(PdModel {
            material: pmb.into(),
            horizon: delta,
            spacing: H,
            cuts: Vec::<Box<dyn CrackSurface<2>>>::new(),
            no_fail: vec![false; n],
            breaking: false,
            bonds_past_horizon: true,
            surface_correction: None,
        }),
        fpm: Some(FpmModel {
            elastic: Elasticity::isotropic_2d(E, NU, Plane::Stress),
            cloud_size: 13,
            weight: WeightParams::default(),
            spacing: H,
            cuts: vec![],
            faces: vec![],
            boundary: BoundaryMode::Collocation,
        }),
        fpm_nodes: (0..n as u32).filter(|&i| !in_block(i as usize)).collect(),
        loads: vec![],
        prescribed: vec![],
        initial_displacement: None,
        initial_velocity: None,
        dt: None,
        safety_factor: 0.8,
        damping: 0.0,
        threads: 2,
        energy_every: 10,
        switching: None,
    })
    .unwrap();
    let g = [2e-4, -7e-4, 3e-4, -1e-3];
    let u = affine(&c, [3e-6, 4e-6], g);
    let f = sim.internal_force(&u).unwrap();
    // PD rows: pairs +-xi cancel exactly in exact arithmetic; round-off as in tests/kernels.rs,
    // eps (16 X / L_min + 16 + N) sum_j c V_j; FPM rows: the bound of the module doc.
    let fpm_stars: Vec<u32> = (0..n as u32).filter(|&i| !in_block(i as usize)).collect();
    let fpm_op = FpmOperator::build(
        &c,
        &fpm_stars,
        13,
        WeightParams::default(),
        H,
        &[] as &[Segment],
        &[],
        &|_| Elasticity::isotropic_2d(E, NU, Plane::Stress),
        BoundaryMode::Collocation,
        &vec![[false; 2]; n],
    )
    .unwrap();
    let bound = Bound::new(&fpm_op, &u);
    let store = sim.bonds().unwrap();
    let x_max = 20.0 * H;
    let cv = pmb.micromodulus * H * H * 1e-3;
    let pd_tol = |i: usize| {
        let bonds = store.family_size[i] as f64;
        EPS * (16.0 * x_max / H + 16.0 + bonds) * bonds * cv
    };
    let term = E * 1e-3 / H;
    let mut k = 0;
    for i in 0..n {
        let tol = if in_block(i) {
            assert!(pd_tol(i) < 1e-9 * term);
            pd_tol(i)
        } else {
            k += 1;
            bound.force[k - 1]
        };
        for d in 0..2 {
            assert!(
                f[d][i].abs() <= tol,
                "node {i}: f{d} = {:e} > {tol:e}",
                f[d][i]
            );
        }
    }
    // The same body under a quadratic field: the FPM rows give the Navier force exactly (the
    // PD rows approximate it only to their own discretization error, a few percent, not
    // checked here).
    let (uq, _, want) = quadratic(&c, [0.3, -0.7, 0.2], [-0.4, 0.5, 0.9], Plane::Stress);
    let f = sim.internal_force(&uq).unwrap();
    let bound = Bound::new(&fpm_op, &uq);
    for (k, &i) in fpm_stars.iter().enumerate() {
        for d in 0..2 {
            assert!((f[d][i as usize] - want[d]).abs() <= bound.force[k]);
        }
    }
    // Stresses come from the FPM stars only.
    sim.set_displacement(&u).unwrap();
    let s: Vec<Vec<f64>> = sim.stresses().iter().map(voigt).collect();
    let want = stress(Plane::Stress, g);
    let bound = Bound::new(&fpm_op, &u);
    let mut k = 0;
    for i in 0..n {
        if in_block(i) {
            assert_eq!(s[i], [0.0; 3]);
        } else {
            let tol = (E / (1.0 - 2.0 * NU)) * 4.0 * bound.gradient[k];
            k += 1;
            for q in 0..3 {
                assert!((s[i][q] - want[q]).abs() <= tol, "node {i}");
            }
        }
    }
}

/// Faces on the chosen edges [left, right, bottom, top] of an nx x ny vertex grid of spacing H
/// (corners on two chosen edges get both), traction-free.
fn edge_faces(nx: usize, ny: usize, edges: [bool; 4], stars: &[u32]) -> Vec<Face<2>> {
    let mut f = Vec::new();
    for &i in stars {
        let (col, row) = (i as usize % nx, i as usize / nx);
        let on = [col == 0, col == nx - 1, row == 0, row == ny - 1];
        let normals = [[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]];
        for e in 0..4 {
            if edges[e] && on[e] {
                f.push(Face {
                    node: i,
                    normal: normals[e],
                    spacing: H,
                    traction: [0.0, 0.0],
                    amplitude: Amplitude::Step,
                    fitted: false,
                });
            }
        }
    }
    f
}

/// The matrix of the explicit operator M^-1 K on its dofs with mass, column by column from the
/// unit vectors.
fn dense_operator(op: &FpmOperator<2>, n: usize, fixed: &[[bool; 2]]) -> nalgebra::DMatrix<f64> {
    let mut a = op.explicit_operator(&vec![RHO; n], fixed);
    let m = a.dofs().len();
    let mut matrix = nalgebra::DMatrix::zeros(m, m);
    let (mut x, mut y) = (vec![0.0; m], vec![0.0; m]);
    for j in 0..m {
        x[j] = 1.0;
        a.apply(&x, &mut y).unwrap();
        x[j] = 0.0;
        matrix.column_mut(j).copy_from_slice(&y);
    }
    matrix
}

/// The former estimate: `iterations` power iterations from the same start vector, |A x| for
/// the last unit x.
fn power_iteration(op: &FpmOperator<2>, n: usize, fixed: &[[bool; 2]], iterations: usize) -> f64 {
    let mut a = op.explicit_operator(&vec![RHO; n], fixed);
    let mut x = a.start_vector();
    let mut y = vec![0.0; x.len()];
    let norm = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>().sqrt();
    let mut lambda = 0.0;
    for _ in 0..iterations {
        let size = norm(&x);
        x.iter_mut().for_each(|a| *a /= size);
        a.apply(&x, &mut y).unwrap();
        lambda = norm(&y);
        std::mem::swap(&mut x, &mut y);
    }
    lambda
}

#[test]
fn the_krylov_spectral_radius_is_the_largest_eigenvalue_modulus() {
    // On the 21 x 17 plate (perturbed by 0.25 h, 13-node clouds) with four boundary
    // treatments, the restarted Arnoldi estimate equals the largest |eigenvalue| of the dense
    // matrix of the explicit operator to 1e-8, and it converges within its restarts.
    let c = cloud(0.25);
    let n = c.len();
    let all: Vec<u32> = (0..n as u32).collect();
    let free = vec![[false; 2]; n];
    let on_left: Vec<[bool; 2]> = (0..n).map(|i| [i % NX == 0, false]).collect();
    let ring: Vec<[bool; 2]> = (0..n)
        .map(|i| {
            let h = i % NX == 0 || i % NX == NX - 1 || i / NX == 0 || i / NX == NY - 1;
            [h, h]
        })
        .collect();
    let cases = [
        // Traction-free faces on every edge: the boundary nodes massless.
        (
            "traction",
            edge_faces(NX, NY, [true; 4], &all),
            BoundaryMode::Collocation,
            free.clone(),
        ),
        // A roller on the left edge (u_x held), the other edges traction-free: the left corners
        // are boundary nodes with one fixed component.
        (
            "traction + roller",
            edge_faces(NX, NY, [false, true, true, true], &all),
            BoundaryMode::Collocation,
            on_left,
        ),
        // FIC rows on every edge: every node has mass, complex eigenvalue pairs.
        (
            "FIC",
            edge_faces(NX, NY, [true; 4], &all),
            BoundaryMode::Fic,
            free,
        ),
        // The outer ring held (Dirichlet), no faces.
        ("Dirichlet", vec![], BoundaryMode::Collocation, ring),
    ];
    let mut power_misses = 0;
    for (name, fs, mode, fixed) in cases {
        let op = operator(&c, 13, &fs, mode, Plane::Stress, &fixed);
        let eig = dense_operator(&op, n, &fixed).complex_eigenvalues();
        let top = eig
            .iter()
            .copied()
            .max_by(|a, b| a.norm().total_cmp(&b.norm()))
            .unwrap();
        let dense = top.norm();
        let estimate = op
            .spectral_estimate(&vec![RHO; n], &fixed, KrylovParams::default())
            .unwrap();
        let krylov = op.spectral_radius(&vec![RHO; n], &fixed).unwrap();
        assert_eq!(krylov, estimate.lambda);
        let power = power_iteration(&op, n, &fixed, 400);
        println!(
            "{name}: {} dofs, dense {dense:.12e} (lambda {top:.6e}), Krylov {krylov:.12e} \
             ({:.1e}; {} cycles, {} products), power(400) {power:.12e} ({:.1e})",
            eig.len(),
            krylov / dense - 1.0,
            estimate.cycles,
            estimate.products,
            power / dense - 1.0
        );
        assert!(estimate.converged, "{name}: {estimate:?}");
        assert!(
            (krylov - dense).abs() <= 1e-8 * dense,
            "{name}: Krylov {krylov:e} vs dense {dense:e}"
        );
        if (power - dense).abs() > 1e-8 * dense {
            power_misses += 1;
        }
    }
    // The former 400 power iterations miss the tolerance on some of these bodies.
    assert!(power_misses > 0);
}

#[test]
fn the_spectral_radius_does_not_depend_on_the_thread_count() {
    // A coupled 121 x 61 plate (a PD strip of 7 rows across the middle, FPM elsewhere,
    // traction-free faces on the top and bottom edges): ~13,000 dofs, several blocks of the
    // Krylov vector sums. The estimate is the same to the bit on 1, 2 and 3 threads.
    let (nx, ny) = (121, 61);
    let (c, _) = regular_grid_2d(
        [0.0, 0.0],
        [(nx - 1) as f64 * H, (ny - 1) as f64 * H],
        [nx, ny],
        Centring::Vertex,
        1e-3,
    );
    let n = c.len();
    let stars: Vec<u32> = (0..n as u32)
        .filter(|&i| !(27..34).contains(&(i as usize / nx)))
        .collect();
    let fs = edge_faces(nx, ny, [false, false, true, true], &stars);
    let fixed = vec![[false; 2]; n];
    let op = FpmOperator::build(
        &c,
        &stars,
        13,
        WeightParams::default(),
        H,
        &[] as &[Segment],
        &fs,
        &|_| Elasticity::isotropic_2d(E, NU, Plane::Stress),
        BoundaryMode::Collocation,
        &fixed,
    )
    .unwrap();
    let params = KrylovParams::default();
    let estimates: Vec<_> = [1, 2, 3]
        .iter()
        .map(|&k| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(k)
                .build()
                .unwrap()
                .install(|| op.spectral_estimate(&vec![RHO; n], &fixed, params).unwrap())
        })
        .collect();
    assert!(op.explicit_operator(&vec![RHO; n], &fixed).dofs().len() > 3 * 4096);
    for e in &estimates[1..] {
        assert_eq!(e.lambda.to_bits(), estimates[0].lambda.to_bits());
        assert_eq!(e, &estimates[0]);
    }
}

#[test]
fn the_krylov_estimate_finds_a_dominant_complex_pair() {
    // A = S B S^-1 of 200 dofs: B holds the pair 3 (cos 0.05 +- i sin 0.05) (|lambda| = 3,
    // 0.15 off the real axis) and 198 real eigenvalues in [-2.99, 2.99], S = I + a random part
    // of norm ~0.3 (A is not normal). The cycles restart from the real part of the pair's Ritz
    // vector; the estimate is 3 to 1e-8 within the default restarts.
    let n = 200;
    let mut rng = Rng(11);
    let mut b = nalgebra::DMatrix::<f64>::zeros(n, n);
    let (re, im) = (3.0 * 0.05f64.cos(), 3.0 * 0.05f64.sin());
    b[(0, 0)] = re;
    b[(1, 1)] = re;
    b[(0, 1)] = -im;
    b[(1, 0)] = im;
    for k in 2..n {
        b[(k, k)] = 2.99 * rng.sym();
    }
    let s = nalgebra::DMatrix::<f64>::identity(n, n)
        + nalgebra::DMatrix::from_fn(n, n, |_, _| 0.3 / (n as f64).sqrt() * rng.sym());
    let a = &s * b * s.clone().try_inverse().unwrap();
    let start: Vec<f64> = (0..n).map(|_| rng.sym()).collect();
    let estimate = largest_eigenvalue(
        |x, y| y.copy_from_slice((&a * nalgebra::DVector::from_column_slice(x)).as_slice()),
        start,
        KrylovParams::default(),
    );
    println!("{estimate:?}");
    assert!(estimate.converged);
    assert!((estimate.lambda - 3.0).abs() <= 1e-8 * 3.0, "{estimate:?}");
}

/// A notched, coupled 21 x 17 plate: a notch from the left edge to x = 10.5 h between rows 8
/// and 9, a PD block (columns 10..14, rows 5..12) around its tip, FPM elsewhere; traction-free
/// faces on the outer edges and on both notch faces, and a roller (u_x held) on the right edge
/// unless `FIC` rows are asked for. Returns the operator and the fixed dofs.
fn notched_coupled(size: usize, mode: BoundaryMode) -> (FpmOperator<2>, Vec<[bool; 2]>) {
    let c = cloud(0.0);
    let n = c.len();
    let notch = Segment {
        p: [-H, 8.5 * H],
        q: [10.5 * H, 8.5 * H],
    };
    let in_pd = |i: usize| (10..15).contains(&(i % NX)) && (5..13).contains(&(i / NX));
    let stars: Vec<u32> = (0..n as u32).filter(|&i| !in_pd(i as usize)).collect();
    let roller = mode == BoundaryMode::Collocation;
    let mut fs = edge_faces(NX, NY, [true, !roller, true, true], &stars);
    for &i in &stars {
        let (col, row) = (i as usize % NX, i as usize / NX);
        if col <= 10 && (row == 8 || row == 9) {
            fs.push(Face {
                node: i,
                normal: [0.0, if row == 8 { 1.0 } else { -1.0 }],
                spacing: H,
                traction: [0.0, 0.0],
                amplitude: Amplitude::Step,
                fitted: false,
            });
        }
    }
    let fixed: Vec<[bool; 2]> = (0..n)
        .map(|i| [roller && i % NX == NX - 1, false])
        .collect();
    let op = FpmOperator::build(
        &c,
        &stars,
        size,
        WeightParams::default(),
        H,
        &[notch],
        &fs,
        &|_| Elasticity::isotropic_2d(E, NU, Plane::Stress),
        mode,
        &fixed,
    )
    .unwrap();
    (op, fixed)
}

#[test]
fn the_spectral_bound_bounds_the_spectrum_from_above() {
    // The bound is an infinity norm of the explicit operator: at least its largest |eigenvalue|
    // (dense matrix) and the Arnoldi estimate, on regular and perturbed plates with massless
    // traction-free edges, FIC rows or a held ring, and on the notched, coupled plate with a
    // roller; on the grids (9-node clouds, as in the examples) at most 2.5 times the largest
    // |eigenvalue| (a step 1/1.6 of the stable one), so that it can prove their time steps
    // stable. On perturbed clouds it is looser (the engine then runs the iteration).
    let c = cloud(0.0);
    let n = c.len();
    let all: Vec<u32> = (0..n as u32).collect();
    let free = vec![[false; 2]; n];
    let ring: Vec<[bool; 2]> = (0..n)
        .map(|i| {
            let h = i % NX == 0 || i % NX == NX - 1 || i / NX == 0 || i / NX == NY - 1;
            [h, h]
        })
        .collect();
    let plate =
        |perturb: f64, size: usize, faces: bool, mode: BoundaryMode, fixed: &[[bool; 2]]| {
            let c = cloud(perturb);
            let fs = if faces {
                edge_faces(NX, NY, [true; 4], &all)
            } else {
                vec![]
            };
            (
                operator(&c, size, &fs, mode, Plane::Stress, fixed),
                fixed.to_vec(),
            )
        };
    let cases = [
        (
            "traction, 9",
            plate(0.0, 9, true, BoundaryMode::Collocation, &free),
        ),
        (
            "traction, 13, perturbed",
            plate(0.25, 13, true, BoundaryMode::Collocation, &free),
        ),
        ("FIC, 9", plate(0.0, 9, true, BoundaryMode::Fic, &free)),
        (
            "held ring, 9, perturbed",
            plate(0.25, 9, false, BoundaryMode::Collocation, &ring),
        ),
        (
            "notched coupled, 9",
            notched_coupled(9, BoundaryMode::Collocation),
        ),
        (
            "notched coupled, 13",
            notched_coupled(13, BoundaryMode::Collocation),
        ),
        (
            "notched coupled FIC, 9",
            notched_coupled(9, BoundaryMode::Fic),
        ),
    ];
    for (name, (op, fixed)) in cases {
        let dense = dense_operator(&op, n, &fixed)
            .complex_eigenvalues()
            .iter()
            .fold(0.0f64, |m, z| m.max(z.norm()));
        let krylov = op.spectral_radius(&vec![RHO; n], &fixed).unwrap();
        let bound = op.spectral_bound(&vec![RHO; n], &fixed);
        println!(
            "{name}: bound / dense {:.4}, Krylov / dense - 1 {:.1e}",
            bound / dense,
            krylov / dense - 1.0
        );
        assert!(
            bound >= dense && bound >= krylov,
            "{name}: {bound:e} vs {dense:e}, {krylov:e}"
        );
        if !name.contains("perturbed") {
            assert!(bound <= 2.5 * dense, "{name}: {bound:e} vs {dense:e}");
        }
    }
}

#[test]
fn the_spectral_bound_does_not_depend_on_the_thread_count() {
    // The notched, coupled plate with 13-node clouds: many chunks of the traction columns.
    let (op, fixed) = notched_coupled(13, BoundaryMode::Collocation);
    let n = op.nodes;
    let bounds: Vec<u64> = [1, 2, 3]
        .iter()
        .map(|&k| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(k)
                .build()
                .unwrap();
            pool.install(|| op.spectral_bound(&vec![RHO; n], &fixed))
                .to_bits()
        })
        .collect();
    assert!(bounds.iter().all(|&b| b == bounds[0]), "{bounds:?}");
}
