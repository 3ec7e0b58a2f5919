//! The assembled FPM operator. Every FPM node away from a traction boundary collocates
//!   rho u_tt = S^T D S u + b              (Navier, plane stress; Oñate, Perazzo & Miquel 2001).
//! Nodes on a traction boundary face (outward normal n, nodal spacing h_f) take one of two
//! boundary treatments:
//! - `Collocation` (default): the traction condition itself, (D S u) n = t, with the boundary
//!   node massless (at a corner each component from the face most normal to it), so its
//!   displacement follows from the interior at every step (a banded solve of the boundary
//!   block, `BandedLu`). The explicit scheme is then stable: the eigenvalues of the reduced
//!   operator are real (to 1e-9 relative on the 101 x 41 plate, 13-node clouds).
//! - `Fic`: the finite-calculus stabilised boundary equation of motion (Oñate, Perazzo & Miquel
//!   2001; stabilisation at the Neumann boundary only, as in Boroomand et al. 2005)
//!   rho u_tt = S^T D S u + b + sum_faces (2/h_f)(t - (D S u) n). Consistent in statics, but
//!   its non-symmetric rows give complex eigenvalue pairs, so undamped explicit runs grow
//!   slowly (e-folding ~25 us on that plate); kept for comparison and for damped runs.
//!
//! Corner nodes take both faces. Rows are assembled once: the dynamic rows as a 2x2 block per
//! cloud member, the traction rows as sparse rows over displacement dofs (dof = 2 node +
//! component).

use super::banded::BandedLu;
use super::clouds::{build_clouds, Clouds};
use super::row_slices::RowSlices;
use super::wls::{derivative_rows, DerivativeRows, WeightParams};
use crate::bonds::LANES;
use crate::error::{PeriError, Result};
use crate::geometry::{NodeCloud, Segment};
use crate::krylov::{largest_eigenvalue, KrylovParams, SpectralEstimate};
use crate::loads::Amplitude;
use crate::material::Elasticity;
use rayon::prelude::*;

/// A traction boundary face at a node: outward unit normal, nodal spacing h_f along it, and
/// the applied traction t(t) = amplitude(t) * traction [Pa] (zero on a free edge).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Face {
    pub node: u32,
    pub normal: [f64; 2],
    pub spacing: f64,
    pub traction: [f64; 2],
    pub amplitude: Amplitude,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoundaryMode {
    Collocation,
    Fic,
}

/// Sparse rows over dofs (CSR).
#[derive(Debug, Clone, Default)]
struct Rows {
    ptr: Vec<usize>,
    col: Vec<u32>,
    val: Vec<f64>,
}

impl Rows {
    fn push(&mut self, entries: impl IntoIterator<Item = (u32, f64)>) {
        if self.ptr.is_empty() {
            self.ptr.push(0);
        }
        for (c, v) in entries {
            self.col.push(c);
            self.val.push(v);
        }
        self.ptr.push(self.col.len());
    }
    #[inline]
    fn dot(&self, r: usize, u: &[Vec<f64>]) -> f64 {
        // Four partial sums: the gathers and multiply-adds of a row then overlap instead of
        // waiting on one accumulator; the component is picked by indexing, not by a branch
        // (x and y dofs alternate unpredictably).
        let comps = [&u[0][..], &u[1][..]];
        let term = |e: usize| {
            let dof = self.col[e] as usize;
            self.val[e] * comps[dof & 1][dof >> 1]
        };
        let (a, b) = (self.ptr[r], self.ptr[r + 1]);
        let mut s = [0.0; 4];
        let mut e = a;
        while e + 4 <= b {
            for k in 0..4 {
                s[k] += term(e + k);
            }
            e += 4;
        }
        while e < b {
            s[0] += term(e);
            e += 1;
        }
        (s[0] + s[1]) + (s[2] + s[3])
    }
}

/// The collocated traction conditions of the massless boundary dofs, solved each step.
#[derive(Debug, Clone)]
struct TractionSolve {
    /// Boundary dofs (2 node + component), the unknowns.
    dofs: Vec<u32>,
    /// Per boundary dof: its traction row (all columns).
    rows: Rows,
    /// Banded LU of the boundary-boundary block.
    lu: BandedLu,
    /// The face that gives each boundary dof's target traction.
    faces: Vec<usize>,
    /// The traction rows restricted to the known (non-boundary) dofs, the right-hand side.
    known: KnownRows,
    /// Per row, its face's target traction component, and which of `amplitudes` scales it
    /// (the distinct amplitudes of the faces, each evaluated once per right-hand side).
    target: Vec<f64>,
    amplitude_of: Vec<u8>,
    amplitudes: Vec<Amplitude>,
    /// The dof of each unknown in the LU's order (`BandedLu::solve_in_order`).
    dof_in_order: Vec<u32>,
}

/// The traction rows over the known nodes, in groups of the rows of one boundary node (its x and
/// y conditions share their cloud, so each member's displacement is read once for both): group
/// g gives rows first[g].. (count[g] of them, 1 or 2), and member e of ptr[g].. adds
/// val[e][2c] u_x + val[e][2c + 1] u_y to its row c (a component that is itself unknown has
/// weight 0). The right-hand side is built from these each step.
#[derive(Debug, Clone, Default)]
struct KnownRows {
    first: Vec<u32>,
    count: Vec<u8>,
    ptr: Vec<usize>,
    node: Vec<u32>,
    val: Vec<[f64; 4]>,
}

impl KnownRows {
    /// Known parts of the rows of group g.
    #[inline]
    fn dots(&self, g: usize, u: &[Vec<f64>]) -> [f64; 2] {
        let (ux, uy) = (&u[0][..], &u[1][..]);
        let (a, b) = (self.ptr[g], self.ptr[g + 1]);
        let mut s = [0.0; 2];
        for (&j, v) in self.node[a..b].iter().zip(&self.val[a..b]) {
            let (x, y) = (ux[j as usize], uy[j as usize]);
            s[0] += v[0] * x + v[1] * y;
            s[1] += v[2] * x + v[3] * y;
        }
        s
    }
}

impl TractionSolve {
    /// The solve for the boundary dofs `dofs` of n nodes, each with its traction row (all
    /// columns) and the faces that give its target; None without boundary dofs.
    fn build(
        n: usize,
        dofs: Vec<u32>,
        rows: Rows,
        faces: Vec<usize>,
        all_faces: &[Face],
    ) -> Result<Option<Self>> {
        if dofs.is_empty() {
            return Ok(None);
        }
        let nb = dofs.len();
        let mut position = vec![u32::MAX; 2 * n];
        for (p, &d) in dofs.iter().enumerate() {
            position[d as usize] = p as u32;
        }
        let mut entries = Vec::new();
        for r in 0..nb {
            for e in rows.ptr[r]..rows.ptr[r + 1] {
                let p = position[rows.col[e] as usize];
                if p != u32::MAX {
                    entries.push((r, p as usize, rows.val[e]));
                }
            }
        }
        let lu = BandedLu::factor(nb, &entries).ok_or_else(|| {
            PeriError::input(
                "fpm",
                "the traction conditions of the boundary nodes are singular; check the boundary faces",
            )
        })?;
        let mut known = KnownRows {
            ptr: vec![0],
            ..Default::default()
        };
        let mut r = 0;
        while r < nb {
            // Rows of one node are consecutive (build lists a node's free components in turn)
            // and list the members in the same order, each member's two components together.
            let pair = r + 1 < nb && dofs[r + 1] >> 1 == dofs[r] >> 1;
            known.first.push(r as u32);
            known.count.push(1 + pair as u8);
            for (c, row) in (r..r + 1 + pair as usize).enumerate() {
                let mut m = 0;
                let mut last = u32::MAX;
                let start = *known.ptr.last().unwrap();
                for e in rows.ptr[row]..rows.ptr[row + 1] {
                    let dof = rows.col[e] as usize;
                    let node = (dof >> 1) as u32;
                    if node != last {
                        if c == 0 {
                            known.node.push(node);
                            known.val.push([0.0; 4]);
                        } else if known.node.get(start + m) != Some(&node) {
                            return Err(PeriError::input(
                                "fpm",
                                "internal: the traction rows of a boundary node differ in their members",
                            ));
                        }
                        last = node;
                        m += 1;
                    }
                    if position[dof] == u32::MAX {
                        known.val[start + m - 1][2 * c + (dof & 1)] += rows.val[e];
                    }
                }
            }
            // Members that are boundary nodes themselves (all four weights 0) drop out.
            let start = *known.ptr.last().unwrap();
            let mut kept = start;
            for e in start..known.node.len() {
                if known.val[e] != [0.0; 4] {
                    known.node[kept] = known.node[e];
                    known.val[kept] = known.val[e];
                    kept += 1;
                }
            }
            known.node.truncate(kept);
            known.val.truncate(kept);
            known.ptr.push(kept);
            r += 1 + pair as usize;
        }
        let mut amplitudes: Vec<Amplitude> = Vec::new();
        let mut amplitude_of = Vec::with_capacity(nb);
        for &fi in &faces {
            let a = all_faces[fi].amplitude;
            let k = amplitudes.iter().position(|&b| b == a).unwrap_or_else(|| {
                amplitudes.push(a);
                amplitudes.len() - 1
            });
            amplitude_of.push(u8::try_from(k).map_err(|_| {
                PeriError::input("fpm", "more than 256 distinct traction amplitudes")
            })?);
        }
        let target = (0..nb)
            .map(|r| all_faces[faces[r]].traction[dofs[r] as usize & 1])
            .collect();
        let dof_in_order = lu.order().iter().map(|&o| dofs[o]).collect();
        Ok(Some(TractionSolve {
            known,
            dofs,
            rows,
            lu,
            faces,
            target,
            amplitude_of,
            amplitudes,
            dof_in_order,
        }))
    }

    /// The columns of the traction rows at the dofs where `free` is 1 (the free dofs of the
    /// explicit operator; the unknowns of the traction solve are 0 there), each as its (row,
    /// value) entries, in dof order.
    fn free_columns(&self, free: &[f64]) -> Vec<Vec<(usize, f64)>> {
        let mut entries: Vec<(u32, usize, f64)> = (0..self.dofs.len())
            .flat_map(|r| (self.rows.ptr[r]..self.rows.ptr[r + 1]).map(move |e| (e, r)))
            .filter(|&(e, _)| free[self.rows.col[e] as usize] == 1.0 && self.rows.val[e] != 0.0)
            .map(|(e, r)| (self.rows.col[e], r, self.rows.val[e]))
            .collect();
        entries.sort_unstable_by_key(|&(c, r, _)| (c, r));
        entries
            .chunk_by(|a, b| a.0 == b.0)
            .map(|col| col.iter().map(|&(_, r, v)| (r, v)).collect())
            .collect()
    }

    /// The same without the dofs of `nodes` (they stop being unknowns of the traction
    /// conditions and become known displacements).
    fn without(&self, n: usize, nodes: &[bool], all_faces: &[Face]) -> Result<Option<Self>> {
        let mut dofs = Vec::new();
        let mut rows = Rows::default();
        let mut faces = Vec::new();
        for (r, &d) in self.dofs.iter().enumerate() {
            if !nodes[(d >> 1) as usize] {
                dofs.push(d);
                faces.push(self.faces[r]);
                rows.push(
                    (self.rows.ptr[r]..self.rows.ptr[r + 1])
                        .map(|e| (self.rows.col[e], self.rows.val[e])),
                );
            }
        }
        Self::build(n, dofs, rows, faces, all_faces)
    }
}

#[derive(Debug, Clone)]
pub struct FpmOperator {
    /// Nodes of the body (stars and the others).
    pub nodes: usize,
    pub clouds: Clouds,
    pub rows: DerivativeRows,
    pub elastic: Elasticity,
    pub mode: BoundaryMode,
    /// Boundary faces per star (0, 1 or 2 at a corner).
    pub face_count: Vec<u8>,
    pub faces: Vec<Face>,
    /// Nodes whose displacement comes from the traction solve (massless), Collocation only.
    pub massless: Vec<u32>,
    /// The star of each of them.
    massless_star: Vec<u32>,
    /// Per star: whether it has a dynamic row (Navier, or FIC rows at boundary nodes); massless
    /// stars have none.
    has_row: Vec<bool>,
    /// Per cloud member (the layout of `clouds`), its 2x2 block of its star's dynamic row
    /// (unused at massless stars).
    block_val: Vec<[f64; 4]>,
    traction: Option<TractionSolve>,
    /// Per star: false once the node switched to PD (its row is dropped; its displacement still
    /// serves the clouds that hold it).
    pub star_active: Vec<bool>,
    /// The dynamic rows again, laid out for the vectorised time loop.
    pub row_slices: RowSlices,
}

struct ForcePtr(*mut f64, *mut f64);
unsafe impl Sync for ForcePtr {}
unsafe impl Send for ForcePtr {}

/// Coefficient blocks [[xx, xy], [yx, yy]] of one cloud member m for the Navier operator and for
/// the traction (D S u) n, from its derivative weights g = (d/dx, d/dy, d2/dx2, d2/dxdy, d2/dy2).
fn navier_block(e: &Elasticity, g: &[f64; 5]) -> [f64; 4] {
    let [_, _, gxx, gxy, gyy] = *g;
    let Elasticity { c11, c12, c66 } = *e;
    [
        c11 * gxx + c66 * gyy,
        (c12 + c66) * gxy,
        (c12 + c66) * gxy,
        c66 * gxx + c11 * gyy,
    ]
}

fn traction_block(e: &Elasticity, g: &[f64; 5], n: [f64; 2]) -> [f64; 4] {
    let [gx, gy, ..] = *g;
    let Elasticity { c11, c12, c66 } = *e;
    let [nx, ny] = n;
    [
        c11 * gx * nx + c66 * gy * ny,
        c12 * gy * nx + c66 * gx * ny,
        c66 * gy * nx + c12 * gx * ny,
        c66 * gx * nx + c11 * gy * ny,
    ]
}

impl FpmOperator {
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        cloud: &NodeCloud<2>,
        stars: &[u32],
        cloud_size: usize,
        params: WeightParams,
        spacing: f64,
        cuts: &[Segment],
        faces: &[Face],
        elastic: Elasticity,
        mode: BoundaryMode,
        fixed: &[[bool; 2]],
    ) -> Result<Self> {
        let n = cloud.len();
        let mut row_of = vec![u32::MAX; n];
        for (k, &s) in stars.iter().enumerate() {
            if s as usize >= n || row_of[s as usize] != u32::MAX {
                return Err(PeriError::input(
                    "fpm",
                    format!("FPM node {s} is out of range or listed twice"),
                ));
            }
            row_of[s as usize] = k as u32;
        }
        let mut star_faces: Vec<Vec<usize>> = vec![Vec::new(); stars.len()];
        for (fi, f) in faces.iter().enumerate() {
            let k = *row_of.get(f.node as usize).unwrap_or(&u32::MAX);
            if k == u32::MAX {
                return Err(PeriError::input(
                    "fpm",
                    format!("boundary face at node {} which is not an FPM node", f.node),
                ));
            }
            let len = f.normal[0].hypot(f.normal[1]);
            if !((len - 1.0).abs() < 1e-9 && f.spacing > 0.0) {
                return Err(PeriError::input(
                    "fpm",
                    format!(
                        "boundary face at node {}: normal must be a unit vector",
                        f.node
                    ),
                ));
            }
            if f.traction.iter().any(|t| !t.is_finite()) {
                return Err(PeriError::input(
                    "traction",
                    format!("non-finite traction at node {}", f.node),
                ));
            }
            star_faces[k as usize].push(fi);
        }
        let clouds = build_clouds(cloud, stars, cloud_size, spacing, cuts)?;
        let rows = derivative_rows(cloud, &clouds, params, spacing)?;
        let weights = |k: usize| &rows.weights[clouds.offsets[k]..clouds.offsets[k + 1]];

        let (traction, massless_star) = Self::traction_conditions(
            n,
            stars,
            &clouds,
            &rows,
            &star_faces,
            faces,
            &elastic,
            mode,
            fixed,
        )?;
        let mut has_row = vec![true; stars.len()];
        for &k in &massless_star {
            has_row[k as usize] = false;
        }
        // The dynamic rows' 2x2 blocks, star by star in parallel (massless stars' unused).
        let block_val = (0..stars.len())
            .into_par_iter()
            .flat_map_iter(|k| {
                let star_faces = &star_faces[k];
                weights(k).iter().map(move |w| {
                    let mut b = navier_block(&elastic, w);
                    if mode == BoundaryMode::Fic {
                        for &fi in star_faces {
                            let kappa = 2.0 / faces[fi].spacing;
                            let t = traction_block(&elastic, w, faces[fi].normal);
                            for q in 0..4 {
                                b[q] -= kappa * t[q];
                            }
                        }
                    }
                    b
                })
            })
            .collect();
        let massless = massless_star.iter().map(|&k| stars[k as usize]).collect();
        let face_count = star_faces.iter().map(|f| f.len() as u8).collect();
        Ok(FpmOperator {
            clouds,
            rows,
            elastic,
            mode,
            face_count,
            faces: faces.to_vec(),
            massless,
            massless_star,
            has_row,
            block_val,
            traction,
            star_active: vec![true; stars.len()],
            row_slices: RowSlices::default(),
            nodes: n,
        }
        .with_row_slices())
    }

    /// The collocated traction conditions of the boundary stars (Collocation only; module
    /// doc) and the stars that are massless (both components free), in star order.
    #[allow(clippy::too_many_arguments)]
    fn traction_conditions(
        n: usize,
        stars: &[u32],
        clouds: &Clouds,
        rows: &DerivativeRows,
        star_faces: &[Vec<usize>],
        faces: &[Face],
        elastic: &Elasticity,
        mode: BoundaryMode,
        fixed: &[[bool; 2]],
    ) -> Result<(Option<TractionSolve>, Vec<u32>)> {
        let mut bnd_rows = Rows::default();
        let mut bnd_dofs = Vec::new();
        let mut bnd_faces = Vec::new();
        let mut massless_star = Vec::new();
        if mode == BoundaryMode::Collocation {
            for k in (0..stars.len()).filter(|&k| !star_faces[k].is_empty()) {
                let s = stars[k];
                let g = &rows.weights[clouds.offsets[k]..clouds.offsets[k + 1]];
                let free: Vec<usize> = (0..2).filter(|&c| !fixed[s as usize][c]).collect();
                // A partly fixed boundary node keeps its dynamic row for its fixed component's
                // bookkeeping; the integrator never uses it (a = 0 there).
                if free.len() == 2 {
                    massless_star.push(k as u32);
                }
                // Component c of the traction condition comes from the face whose normal is
                // most aligned with axis c: at a corner this imposes both normal stresses (e.g.
                // s_xx = t_x on a right face, s_yy = t_y on a top face). Summing the two faces'
                // conditions instead leaves a spurious corner mode (s_xx = -s_xy = s_yy).
                let face_for = |c: usize| {
                    *star_faces[k]
                        .iter()
                        .max_by(|&&a, &&b| {
                            faces[a].normal[c]
                                .abs()
                                .total_cmp(&faces[b].normal[c].abs())
                        })
                        .expect("boundary star has a face")
                };
                let blocks: Vec<[f64; 4]> = g
                    .iter()
                    .map(|w| {
                        let tx = traction_block(elastic, w, faces[face_for(0)].normal);
                        let ty = traction_block(elastic, w, faces[face_for(1)].normal);
                        [tx[0], tx[1], ty[2], ty[3]]
                    })
                    .collect();
                for c in free {
                    bnd_dofs.push(2 * s + c as u32);
                    bnd_faces.push(face_for(c));
                    bnd_rows.push(
                        clouds
                            .of(k)
                            .iter()
                            .zip(&blocks)
                            .flat_map(|(&m, b)| [(2 * m, b[2 * c]), (2 * m + 1, b[2 * c + 1])]),
                    );
                }
            }
        }
        let traction = TractionSolve::build(n, bnd_dofs, bnd_rows, bnd_faces, faces)?;
        Ok((traction, massless_star))
    }

    fn with_row_slices(mut self) -> Self {
        let empty: (&[u32], &[[f64; 4]]) = (&[], &[]);
        self.row_slices = RowSlices::build(
            &self.clouds.stars,
            self.nodes,
            |k| {
                if !self.has_row[k] {
                    return empty;
                }
                let (a, b) = (self.clouds.offsets[k], self.clouds.offsets[k + 1]);
                (&self.clouds.members[a..b], &self.block_val[a..b])
            },
            |k| &self.rows.weights[self.clouds.offsets[k]..self.clouds.offsets[k + 1]],
        );
        self
    }

    /// Massless boundary nodes that switched to PD: their dofs leave the traction solve, and
    /// the other boundary nodes' conditions take their displacements as known.
    pub fn release_massless(&mut self, n: usize, nodes: &[u32]) -> Result<()> {
        let mut gone = vec![false; n];
        for &i in nodes {
            gone[i as usize] = true;
        }
        let kept = |i: &u32| !gone[*i as usize];
        self.massless_star = (self.massless.iter().zip(&self.massless_star))
            .filter(|(i, _)| kept(i))
            .map(|(_, &k)| k)
            .collect();
        self.massless.retain(kept);
        if let Some(ts) = &self.traction {
            self.traction = ts.without(n, &gone, &self.faces)?;
        }
        Ok(())
    }

    /// Drop the row of star k: its node switched to PD.
    pub fn drop_row(&mut self, k: usize) {
        self.star_active[k] = false;
        self.row_slices.drop_row(self.clouds.stars[k] as usize);
    }

    pub fn stars(&self) -> &[u32] {
        &self.clouds.stars
    }

    /// The 2x2 blocks of star k's dynamic row, one per cloud member.
    fn blocks(&self, k: usize) -> &[[f64; 4]] {
        &self.block_val[self.clouds.offsets[k]..self.clouds.offsets[k + 1]]
    }

    /// f[c][star] = (K u)_star,c [N/m^3] for every FPM node with mass (massless boundary nodes
    /// get 0); other nodes untouched.
    pub fn apply(&self, u: &[Vec<f64>], f: &mut [Vec<f64>]) {
        assert!(u.len() == 2 && f.len() == 2);
        let out = ForcePtr(f[0].as_mut_ptr(), f[1].as_mut_ptr());
        let out = &out;
        let rs = &self.row_slices;
        (0..rs.slices())
            .into_par_iter()
            .with_min_len(32)
            .for_each(|s| {
                // SAFETY: every star appears in one slice, so each task writes its own nodes.
                unsafe { rs.apply_slice(u, out.0, out.1, s) }
            });
        for &i in &self.massless {
            f[0][i as usize] = 0.0;
            f[1][i as usize] = 0.0;
        }
    }

    /// Strain-energy density of the live rows of row slice s (the massless stars' come with
    /// the traction solve, `Simulation::after_drift`).
    ///
    /// # Safety
    /// `out` must cover every star node; no other thread writes slice s's nodes meanwhile.
    pub unsafe fn energy_slice(&self, u: &[Vec<f64>], out: *mut f64, s: usize) {
        let rs = &self.row_slices;
        let stencil = rs.gradient_stencil_slice(u, s);
        for l in 0..LANES {
            if rs.lane_live[s] & (1 << l) != 0 {
                let k = rs.lane_star[s * LANES + l] as usize;
                let g = match &stencil {
                    Some(g) => [g[0][l], g[1][l], g[2][l], g[3][l]],
                    None => self.gradient(k, u),
                };
                *out.add(self.clouds.stars[k] as usize) = self.elastic.energy_density(g);
            }
        }
    }

    /// Strain-energy density of the massless stars (no row slice holds them).
    ///
    /// # Safety
    /// `out` must cover every star node; no other thread writes the massless nodes' entries.
    pub unsafe fn massless_energy(&self, u: &[Vec<f64>], out: *mut f64) {
        for (&i, &k) in self.massless.iter().zip(&self.massless_star) {
            *out.add(i as usize) = self.elastic.energy_density(self.gradient(k as usize, u));
        }
    }

    /// Set the massless boundary dofs so that the collocated traction conditions hold at time
    /// t, given every other dof in `u` (Collocation mode; a no-op otherwise).
    pub fn enforce_tractions(
        &self,
        u: &mut [Vec<f64>],
        t: f64,
        rhs: &mut Vec<f64>,
        work: &mut Vec<f64>,
    ) {
        if self.solve_tractions(u, t, rhs, work) {
            for (dof, val) in self.massless_dofs().zip(rhs.iter()) {
                u[dof & 1][dof >> 1] = *val;
            }
        }
    }

    /// The massless dof values (in the order of `massless_dofs`) that satisfy the traction
    /// conditions at time t given every other dof of `u`, left in `rhs`; false when there are
    /// none (FIC mode or no faces).
    pub fn solve_tractions(
        &self,
        u: &[Vec<f64>],
        t: f64,
        rhs: &mut Vec<f64>,
        work: &mut Vec<f64>,
    ) -> bool {
        let Some(ts) = &self.traction else {
            return false;
        };
        rhs.clear();
        rhs.resize(ts.dofs.len(), 0.0);
        self.traction_rhs(u, t, 0..ts.known.first.len(), rhs);
        ts.lu.solve(rhs, work);
        true
    }

    /// The traction conditions' right-hand side is built in groups, one per massless node (its
    /// x and y rows), in node order: their number (0 without a traction solve).
    pub fn traction_groups(&self) -> usize {
        self.traction.as_ref().map_or(0, |ts| ts.known.first.len())
    }

    /// The first group whose massless node is `node` or later (`traction_groups()` if none):
    /// the groups before it read only nodes near the front of the node order.
    pub fn traction_groups_before(&self, node: usize) -> usize {
        self.traction.as_ref().map_or(0, |ts| {
            let k = &ts.known;
            k.first
                .partition_point(|&r| (ts.dofs[r as usize] >> 1) < node as u32)
        })
    }

    /// The rows of `rhs` (of `massless_dofs().count()` entries) that the groups `groups` fill.
    pub fn traction_rows(&self, groups: std::ops::Range<usize>) -> std::ops::Range<usize> {
        let Some(ts) = &self.traction else {
            return 0..0;
        };
        let k = &ts.known;
        let row = |g: usize| k.first.get(g).map_or(ts.dofs.len(), |&r| r as usize);
        row(groups.start)..row(groups.end)
    }

    /// Rows `traction_rows(groups)` of the right-hand side of the traction conditions at time
    /// t, given every known dof of `u`: the target traction minus the known part of the row.
    /// `rhs` holds exactly those rows. Threads may fill disjoint groups at once.
    pub fn traction_rhs(
        &self,
        u: &[Vec<f64>],
        t: f64,
        groups: std::ops::Range<usize>,
        rhs: &mut [f64],
    ) {
        let Some(ts) = &self.traction else { return };
        let k = &ts.known;
        let offset = self.traction_rows(groups.clone()).start;
        let mut amplitude = [0.0; 256];
        for (a, amp) in amplitude.iter_mut().zip(&ts.amplitudes) {
            *a = amp.at(t);
        }
        for g in groups {
            let known = k.dots(g, u);
            let r0 = k.first[g] as usize;
            for (r, known) in (r0..r0 + k.count[g] as usize).zip(known) {
                rhs[r - offset] = amplitude[ts.amplitude_of[r] as usize] * ts.target[r] - known;
            }
        }
    }

    /// Solve the traction conditions for the right-hand side `rhs` (all rows, from
    /// `traction_rhs`) in place; `work` is scratch.
    pub fn solve_traction_rhs(&self, rhs: &mut [f64], work: &mut Vec<f64>) {
        if let Some(ts) = &self.traction {
            ts.lu.solve(rhs, work);
        }
    }

    /// `solve_traction_rhs`, handing each massless dof (2 node + component) and its value to
    /// `set` instead of writing `rhs` back (in the LU's order: no permutation back).
    pub fn solve_traction_rhs_into(
        &self,
        rhs: &[f64],
        work: &mut Vec<f64>,
        mut set: impl FnMut(usize, f64),
    ) {
        if let Some(ts) = &self.traction {
            let x = ts.lu.solve_in_order(rhs, work);
            for (&dof, &v) in ts.dof_in_order.iter().zip(x) {
                set(dof as usize, v);
            }
        }
    }

    /// The massless dofs (2 node + component), in the order `solve_tractions` returns them.
    pub fn massless_dofs(&self) -> impl Iterator<Item = usize> + '_ {
        self.traction
            .iter()
            .flat_map(|ts| ts.dofs.iter().map(|&d| d as usize))
    }

    /// The faces with a traction on massless nodes, each with the position of its node in
    /// `massless`: they do work as the traction solve moves them (free faces do none).
    pub fn loaded_massless_faces(&self) -> Vec<(u32, u32)> {
        let mut pos = std::collections::HashMap::new();
        for (k, &i) in self.massless.iter().enumerate() {
            pos.insert(i, k as u32);
        }
        self.faces
            .iter()
            .enumerate()
            .filter(|(_, f)| f.traction != [0.0, 0.0])
            .filter_map(|(fi, f)| pos.get(&f.node).map(|&k| (fi as u32, k)))
            .collect()
    }

    /// Displacement gradient (u_x,x, u_x,y, u_y,x, u_y,y) at star k.
    pub fn gradient(&self, k: usize, u: &[Vec<f64>]) -> [f64; 4] {
        let mut g = [0.0; 4];
        for (m, w) in self
            .clouds
            .of(k)
            .iter()
            .zip(&self.rows.weights[self.clouds.offsets[k]..self.clouds.offsets[k + 1]])
        {
            let (vx, vy) = (u[0][*m as usize], u[1][*m as usize]);
            g[0] += w[0] * vx;
            g[1] += w[1] * vx;
            g[2] += w[0] * vy;
            g[3] += w[1] * vy;
        }
        g
    }

    /// Stress (s_xx, s_yy, s_xy) [Pa] at every star.
    pub fn stresses(&self, u: &[Vec<f64>]) -> Vec<[f64; 3]> {
        (0..self.clouds.stars.len())
            .into_par_iter()
            .map(|k| self.elastic.stress(self.gradient(k, u)))
            .collect()
    }

    /// Strain-energy density [J/m^3] written at each star node of `out`.
    pub fn energy_density(&self, u: &[Vec<f64>], out: &mut [f64]) {
        for k in (0..self.clouds.stars.len()).filter(|&k| self.star_active[k]) {
            out[self.clouds.stars[k] as usize] = self.elastic.energy_density(self.gradient(k, u));
        }
    }

    /// The static system A u = rhs over all 2n dofs for body loads `b` [N/m^3] and tractions at
    /// full amplitude: Navier rows (rhs -b), boundary rows (traction conditions, rhs t; or FIC
    /// rows, rhs -b), prescribed dofs as identity rows with their value. Rows of non-FPM dofs
    /// are left empty. Returns CSR (indptr, indices, data) and rhs.
    #[allow(clippy::type_complexity)]
    pub fn static_system(
        &self,
        nodes: usize,
        b: &[Vec<f64>],
        fixed: &[Option<f64>],
    ) -> (Vec<usize>, Vec<u32>, Vec<f64>, Vec<f64>) {
        let mut rows: Vec<Vec<(u32, f64)>> = vec![Vec::new(); 2 * nodes];
        let mut rhs = vec![0.0; 2 * nodes];
        for (k, &s) in self.clouds.stars.iter().enumerate() {
            if !self.has_row[k] {
                continue;
            }
            let (members, blocks) = (self.clouds.of(k), self.blocks(k));
            for c in 0..2 {
                let dof = 2 * s as usize + c;
                rows[dof] = members
                    .iter()
                    .zip(blocks)
                    .flat_map(|(&m, b)| [(2 * m, b[2 * c]), (2 * m + 1, b[2 * c + 1])])
                    .collect();
                rhs[dof] = -b[c][s as usize];
            }
        }
        if let Some(ts) = &self.traction {
            for (r, &dof) in ts.dofs.iter().enumerate() {
                let c = (dof & 1) as usize;
                rows[dof as usize] = (ts.rows.ptr[r]..ts.rows.ptr[r + 1])
                    .map(|e| (ts.rows.col[e], ts.rows.val[e]))
                    .collect();
                rhs[dof as usize] = self.faces[ts.faces[r]].traction[c];
            }
        }
        for (dof, v) in fixed.iter().enumerate() {
            if let Some(v) = v {
                rows[dof] = vec![(dof as u32, 1.0)];
                rhs[dof] = *v;
            }
        }
        let mut ptr = vec![0usize];
        let mut col = Vec::new();
        let mut val = Vec::new();
        for r in rows {
            for (c, v) in r {
                col.push(c);
                val.push(v);
            }
            ptr.push(col.len());
        }
        (ptr, col, val, rhs)
    }

    /// Largest |eigenvalue| of the explicit operator M^-1 K over the free dofs with mass
    /// (`explicit_operator`), by `spectral_estimate` with the default parameters. Velocity
    /// Verlet is stable for dt <= 2 / sqrt(|lambda|_max) when the eigenvalues are real.
    pub fn spectral_radius(&self, density: f64, nodes: usize, fixed: &[[bool; 2]]) -> f64 {
        self.spectral_estimate(density, nodes, fixed, KrylovParams::default())
            .lambda
    }

    /// The largest-modulus eigenvalue of `explicit_operator` by explicitly restarted Arnoldi
    /// from its seeded start vector (`largest_eigenvalue`). The result does not depend on the
    /// number of threads.
    pub fn spectral_estimate(
        &self,
        density: f64,
        nodes: usize,
        fixed: &[[bool; 2]],
        params: KrylovParams,
    ) -> SpectralEstimate {
        let mut a = self.explicit_operator(density, nodes, fixed);
        let start = a.start_vector();
        largest_eigenvalue(|x, y| a.apply(x, y), start, params)
    }

    /// A rigorous upper bound of the largest |eigenvalue| of `explicit_operator` (of the exact
    /// operator, which the Arnoldi estimate approaches from below): its infinity norm, as
    /// rho(A) <= ||A|| for every induced norm. With x on the free dofs F (|x| <= 1) the
    /// massless dofs T follow as u_T = -B_TT^-1 B_TF x, so |u_T| <= xi = |B_TT^-1 B_TF| 1
    /// (`BandedLu::solution_magnitudes`), and row i of A has sum_j |A_ij| <= (sum_F |K_iF| +
    /// sum_T |K_iT| xi_T) / rho. It costs a short solve per column of B_TF instead of the
    /// iteration's products over the whole body; a maximum, so it does not depend on the
    /// number of threads.
    pub fn spectral_bound(&self, density: f64, nodes: usize, fixed: &[[bool; 2]]) -> f64 {
        let reach = self.dof_reach(nodes, fixed);
        // An overflowing bound says nothing (and 0 inf would hide it as NaN).
        if reach.iter().any(|r| !r.is_finite()) {
            return f64::INFINITY;
        }
        let row_sum = |k: usize| -> f64 {
            let s = self.clouds.stars[k] as usize;
            // Massless stars have no row, nor stars that switched to PD.
            if !self.has_row[k] || !self.star_active[k] {
                return 0.0;
            }
            let mut sum = [0.0; 2];
            for (&m, b) in self.clouds.of(k).iter().zip(self.blocks(k)) {
                let (rx, ry) = (reach[2 * m as usize], reach[2 * m as usize + 1]);
                for (c, sc) in sum.iter_mut().enumerate() {
                    *sc += b[2 * c].abs() * rx + b[2 * c + 1].abs() * ry;
                }
            }
            // A fixed component's row is no row of the operator.
            (0..2)
                .filter(|&c| !fixed[s][c])
                .map(|c| sum[c])
                .fold(0.0, f64::max)
        };
        let norm = (0..self.clouds.stars.len())
            .into_par_iter()
            .map(row_sum)
            .reduce(|| 0.0, f64::max);
        // The sums have positive terms only: their rounding is below a relative 1e-12 for
        // the cloud sizes and traction systems of any body that fits in memory.
        norm / density * (1.0 + 1e-9)
    }

    /// Per dof (2 node + component), the bound on its displacement in `spectral_bound` for a
    /// displacement of at most 1 on every free dof of the explicit operator: 1 on those, xi on
    /// the massless (traction) dofs, 0 on the dofs held at zero (fixed, PD, not in a cloud).
    fn dof_reach(&self, nodes: usize, fixed: &[[bool; 2]]) -> Vec<f64> {
        let mut reach = vec![0.0; 2 * nodes];
        for &s in &self.clouds.stars {
            for c in 0..2 {
                if !fixed[s as usize][c] {
                    reach[2 * s as usize + c] = 1.0;
                }
            }
        }
        if let Some(ts) = &self.traction {
            for &d in &ts.dofs {
                reach[d as usize] = 0.0;
            }
            let xi = ts.lu.solution_magnitudes(&ts.free_columns(&reach));
            for (&d, xi) in ts.dofs.iter().zip(xi) {
                reach[d as usize] = xi;
            }
        }
        reach
    }

    /// The explicit operator M^-1 K of a body of `nodes` nodes of density `density`, over the
    /// dofs with mass: the components of the stars that are neither fixed nor massless.
    pub fn explicit_operator(
        &self,
        density: f64,
        nodes: usize,
        fixed: &[[bool; 2]],
    ) -> ExplicitOperator<'_> {
        let mut massless = vec![false; nodes];
        for &i in &self.massless {
            massless[i as usize] = true;
        }
        let dofs = (self.clouds.stars.iter())
            .flat_map(|&s| (0..2).map(move |c| (s, c)))
            .filter(|&(s, c)| !fixed[s as usize][c] && !massless[s as usize])
            .map(|(s, c)| 2 * s + c as u32)
            .collect();
        ExplicitOperator {
            op: self,
            density,
            dofs,
            u: vec![vec![0.0; nodes]; 2],
            f: vec![vec![0.0; nodes]; 2],
            rhs: Vec::new(),
            work: Vec::new(),
        }
    }
}

/// The explicit operator y = M^-1 K x of the FPM part (`FpmOperator::explicit_operator`) on its
/// dofs with mass, `dofs` (2 node + component, in star order). Applying it puts x on those dofs
/// (every other dof 0), sets the massless boundary dofs from the homogeneous traction
/// conditions (the boundary follows the interior, as in a step), applies K and reads K u / rho
/// back on `dofs`. The collocated rows make it non-symmetric in general.
#[derive(Debug)]
pub struct ExplicitOperator<'a> {
    op: &'a FpmOperator,
    density: f64,
    dofs: Vec<u32>,
    /// The displacement and force fields over all nodes, zero off `dofs` and the massless dofs.
    u: Vec<Vec<f64>>,
    f: Vec<Vec<f64>>,
    rhs: Vec<f64>,
    work: Vec<f64>,
}

impl ExplicitOperator<'_> {
    pub fn dofs(&self) -> &[u32] {
        &self.dofs
    }

    /// y = M^-1 K x, x and y over `dofs`.
    pub fn apply(&mut self, x: &[f64], y: &mut [f64]) {
        assert!(x.len() == self.dofs.len() && y.len() == self.dofs.len());
        let u = &mut self.u;
        for (&d, &v) in self.dofs.iter().zip(x) {
            u[(d & 1) as usize][(d >> 1) as usize] = v;
        }
        if let Some(ts) = &self.op.traction {
            for &d in &ts.dofs {
                u[(d & 1) as usize][(d >> 1) as usize] = 0.0;
            }
            self.rhs.clear();
            self.rhs
                .extend((0..ts.dofs.len()).map(|r| -ts.rows.dot(r, u)));
            ts.lu.solve(&mut self.rhs, &mut self.work);
            for (&d, &v) in ts.dofs.iter().zip(&self.rhs) {
                u[(d & 1) as usize][(d >> 1) as usize] = v;
            }
        }
        self.op.apply(u, &mut self.f);
        for (y, &d) in y.iter_mut().zip(&self.dofs) {
            *y = self.f[(d & 1) as usize][(d >> 1) as usize] / self.density;
        }
    }

    /// A start vector for the Krylov iteration: one draw of a fixed linear congruential
    /// sequence per star component in star order, uniform in [-1/2, 1/2), kept on `dofs`.
    pub fn start_vector(&self) -> Vec<f64> {
        let mut seed: u64 = 0x9E3779B97F4A7C15;
        let mut dofs = self.dofs.iter().peekable();
        let mut x = Vec::with_capacity(self.dofs.len());
        for &s in &self.op.clouds.stars {
            for c in 0..2 {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                if dofs.next_if_eq(&&(2 * s + c)).is_some() {
                    x.push((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
                }
            }
        }
        x
    }
}
