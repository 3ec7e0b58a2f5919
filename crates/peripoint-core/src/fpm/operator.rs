//! The assembled FPM operator in D = 2 or 3 dimensions. Every FPM node away from a traction
//! boundary collocates
//!   rho u_tt = S^T D S u + b = (lambda + mu) grad div u + mu lap u + b
//! (Navier; Oñate, Perazzo & Miquel 2001; in 2D lambda = c12 of plane stress or plane strain,
//! `Elasticity`). Nodes on a traction boundary face (outward normal n, nodal spacing h_f) take
//! one of two boundary treatments:
//! - `Collocation` (default): the traction condition itself, (D S u) n = t, with the boundary
//!   node massless (at an edge or corner each component from the face most normal to it), so
//!   its displacement follows from the interior at every step (a solve of the boundary block,
//!   `block_solver`: a banded LU in 2D, ILUT-preconditioned GMRES on the wide bands of 3D
//!   bodies). The explicit scheme is then stable: the eigenvalues of the reduced
//!   operator are real (to 1e-9 relative on the 101 x 41 plate, 13-node clouds).
//! - `Fic`: the finite-calculus stabilised boundary equation of motion (Oñate, Perazzo & Miquel
//!   2001; stabilisation at the Neumann boundary only, as in Boroomand et al. 2005)
//!   rho u_tt = S^T D S u + b + sum_faces (2/h_f)(t - (D S u) n). Consistent in statics, but
//!   its non-symmetric rows give complex eigenvalue pairs, so undamped explicit runs grow
//!   slowly (e-folding ~25 us on that plate); kept for comparison and for damped runs.
//!
//! Edge and corner nodes take all their faces. Rows are assembled once: the dynamic rows as a
//! D x D block per cloud member, the traction rows as sparse rows over displacement dofs
//! (dof = D node + component). One implementation serves both dimensions; only the time
//! loop's layout of the 2D rows (`RowSlices`, SIMD over 2x2 blocks) is 2D-specific.

use super::banded::{band_after_rcm, BandedLu};
use super::block_solver::{BlockSolver, Iterative, TractionSolver};
use super::clouds::{build_clouds_where, Clouds};
use super::interface::Interface;
use super::row_slices::RowSlices;
use super::wls::{derivative_rows, Basis, DerivativeRows, Quadratic, Row, WeightParams};
use crate::bonds::LANES;
use crate::error::{PeriError, Result};
use crate::geometry::{CrackSurface, NodeCloud};
use crate::krylov::{largest_eigenvalue, KrylovParams, SpectralEstimate};
use crate::loads::Amplitude;
use crate::material::Elasticity;
use rayon::prelude::*;

/// A traction boundary face at a node: outward unit normal, nodal spacing h_f along it, the
/// applied traction t(t) = amplitude(t) * traction [Pa] (zero on a free edge), and whether the
/// node lies on the boundary itself, placed on a curved or slanted side that the grid does not
/// follow (`fitted`; the boundary nodes of a box's or a grid-aligned side's rows are not).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Face<const D: usize> {
    pub node: u32,
    pub normal: [f64; D],
    pub spacing: f64,
    pub traction: [f64; D],
    pub amplitude: Amplitude,
    pub fitted: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoundaryMode {
    Collocation,
    Fic,
}

/// An interface node's fit across the interface (`interface`): its star, its zero-traction
/// face, the fit's members (itself and nodes of the other material) and gradient weights, and
/// the other material's elasticity.
struct Across<const D: usize> {
    star: u32,
    face: usize,
    members: Vec<u32>,
    grad: Vec<[f64; D]>,
    elastic: Elasticity,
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
    /// Row r times the displacement u (D components), over the dofs D node + component.
    #[inline]
    fn dot<const D: usize>(&self, r: usize, u: &[Vec<f64>]) -> f64 {
        // Four partial sums: the gathers and multiply-adds of a row then overlap instead of
        // waiting on one accumulator; the component is picked by indexing, not by a branch
        // (the components' dofs alternate unpredictably).
        let comps: [&[f64]; D] = std::array::from_fn(|c| &u[c][..]);
        let term = |e: usize| {
            let dof = self.col[e] as usize;
            self.val[e] * comps[dof % D][dof / D]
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

/// The widest band of the traction system (either side of the diagonal) for which the FPM
/// stable step takes the rigorous bound (`FpmOperator::bound_is_cheap`).
const BOUND_MAX_BAND: usize = 32;

/// The collocated traction conditions of the massless boundary dofs, solved each step.
#[derive(Debug, Clone)]
struct TractionSolve<const D: usize> {
    /// Boundary dofs (D node + component), the unknowns.
    dofs: Vec<u32>,
    /// Per boundary dof: its traction row (all columns).
    rows: Rows,
    /// The boundary-boundary block, ready to solve.
    solver: BlockSolver,
    /// The face that gives each boundary dof's target traction.
    faces: Vec<usize>,
    /// The traction rows restricted to the known (non-boundary) dofs, the right-hand side.
    known: KnownRows<D>,
    /// Per row, its face's target traction component, and which of `amplitudes` scales it
    /// (the distinct amplitudes of the faces, each evaluated once per right-hand side).
    target: Vec<f64>,
    amplitude_of: Vec<u8>,
    amplitudes: Vec<Amplitude>,
    /// The dof of each unknown in the banded LU's order (`BandedLu::solve_in_order`); empty
    /// with the iterative solver.
    dof_in_order: Vec<u32>,
}

/// The traction rows over the known nodes, in groups of the rows of one boundary node (its
/// component conditions share their cloud, so each member's displacement is read once for
/// all): group g gives rows first[g].. (count[g] of them, 1 to D), and member e of ptr[g].. adds
/// sum_j val[e][c][j] u_j to its row c (a component that is itself unknown has weight 0). The
/// right-hand side is built from these each step.
#[derive(Debug, Clone, Default)]
struct KnownRows<const D: usize> {
    first: Vec<u32>,
    count: Vec<u8>,
    ptr: Vec<usize>,
    node: Vec<u32>,
    val: Vec<[[f64; D]; D]>,
}

impl<const D: usize> KnownRows<D> {
    /// Known parts of the rows of group g.
    #[inline]
    fn dots(&self, g: usize, u: &[Vec<f64>]) -> [f64; D] {
        let comps: [&[f64]; D] = std::array::from_fn(|c| &u[c][..]);
        let (a, b) = (self.ptr[g], self.ptr[g + 1]);
        let mut s = [0.0; D];
        for (&j, v) in self.node[a..b].iter().zip(&self.val[a..b]) {
            let x: [f64; D] = std::array::from_fn(|c| comps[c][j as usize]);
            for (sc, vc) in s.iter_mut().zip(v) {
                *sc += dot(vc, &x);
            }
        }
        s
    }
}

/// a . b summed in index order from the first product (so that a 2-vector's is a0 b0 + a1 b1
/// exactly as written out).
#[inline(always)]
fn dot<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    let mut s = a[0] * b[0];
    for j in 1..D {
        s += a[j] * b[j];
    }
    s
}

/// The error of a traction block that cannot be solved.
fn singular() -> PeriError {
    PeriError::input(
        "fpm",
        "the traction conditions of the boundary nodes are singular; check the boundary faces",
    )
}

/// Per dof of n nodes (D n of them), its position among `dofs`, or u32::MAX.
fn positions<const D: usize>(n: usize, dofs: &[u32]) -> Vec<u32> {
    let mut position = vec![u32::MAX; D * n];
    for (p, &d) in dofs.iter().enumerate() {
        position[d as usize] = p as u32;
    }
    position
}

/// The boundary-boundary block of the traction rows `rows` of the unknowns `dofs` (of n
/// nodes), as (row, column, value) entries over the unknowns' positions.
fn block_entries<const D: usize>(n: usize, dofs: &[u32], rows: &Rows) -> Vec<(usize, usize, f64)> {
    let position = positions::<D>(n, dofs);
    let mut entries = Vec::new();
    for r in 0..dofs.len() {
        for e in rows.ptr[r]..rows.ptr[r + 1] {
            let p = position[rows.col[e] as usize];
            if p != u32::MAX {
                entries.push((r, p as usize, rows.val[e]));
            }
        }
    }
    entries
}

impl<const D: usize> TractionSolve<D> {
    /// The solve for the boundary dofs `dofs` of n nodes, each with its traction row (all
    /// columns) and the faces that give its target, by `method` (by default the one for the
    /// block's band, `TractionSolver::for_band`); None without boundary dofs.
    fn build(
        n: usize,
        dofs: Vec<u32>,
        rows: Rows,
        faces: Vec<usize>,
        all_faces: &[Face<D>],
        method: Option<TractionSolver>,
    ) -> Result<Option<Self>> {
        if dofs.is_empty() {
            return Ok(None);
        }
        let nb = dofs.len();
        let entries = block_entries::<D>(n, &dofs, &rows);
        let method =
            method.unwrap_or_else(|| TractionSolver::for_band(band_after_rcm(nb, &entries)));
        let solver = BlockSolver::new(nb, &entries, method).ok_or_else(singular)?;
        Self::with_solver(n, dofs, rows, faces, all_faces, solver).map(Some)
    }

    /// The solve of `build` with its block's solver given.
    fn with_solver(
        n: usize,
        dofs: Vec<u32>,
        rows: Rows,
        faces: Vec<usize>,
        all_faces: &[Face<D>],
        solver: BlockSolver,
    ) -> Result<Self> {
        let nb = dofs.len();
        let position = positions::<D>(n, &dofs);
        let mut known = KnownRows {
            ptr: vec![0],
            ..Default::default()
        };
        let mut r = 0;
        while r < nb {
            // Rows of one node are consecutive (build lists a node's free components in turn)
            // and list the members in the same order, each member's components together.
            let node_of = |d: u32| d / D as u32;
            let count = (r..nb)
                .take_while(|&q| node_of(dofs[q]) == node_of(dofs[r]))
                .count();
            known.first.push(r as u32);
            known.count.push(count as u8);
            for (c, row) in (r..r + count).enumerate() {
                let mut m = 0;
                let mut last = u32::MAX;
                let start = *known.ptr.last().unwrap();
                for e in rows.ptr[row]..rows.ptr[row + 1] {
                    let dof = rows.col[e] as usize;
                    let node = (dof / D) as u32;
                    if node != last {
                        if c == 0 {
                            known.node.push(node);
                            known.val.push([[0.0; D]; D]);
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
                        known.val[start + m - 1][c][dof % D] += rows.val[e];
                    }
                }
            }
            // Members that are boundary nodes themselves (all weights 0) drop out.
            let start = *known.ptr.last().unwrap();
            let mut kept = start;
            for e in start..known.node.len() {
                if known.val[e] != [[0.0; D]; D] {
                    known.node[kept] = known.node[e];
                    known.val[kept] = known.val[e];
                    kept += 1;
                }
            }
            known.node.truncate(kept);
            known.val.truncate(kept);
            known.ptr.push(kept);
            r += count;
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
            .map(|r| all_faces[faces[r]].traction[dofs[r] as usize % D])
            .collect();
        let dof_in_order = match &solver {
            BlockSolver::Banded(lu) => lu.order().iter().map(|&o| dofs[o]).collect(),
            BlockSolver::Iterative(_) => Vec::new(),
        };
        Ok(TractionSolve {
            known,
            dofs,
            rows,
            solver,
            faces,
            target,
            amplitude_of,
            amplitudes,
            dof_in_order,
        })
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
    /// conditions and become known displacements), by the same method: the banded LU factors
    /// the smaller block anew, the iterative solver keeps its preconditioner
    /// (`Iterative::without`).
    fn without(&self, n: usize, nodes: &[bool], all_faces: &[Face<D>]) -> Result<Option<Self>> {
        let kept: Vec<bool> = self.dofs.iter().map(|&d| !nodes[d as usize / D]).collect();
        let mut dofs = Vec::new();
        let mut rows = Rows::default();
        let mut faces = Vec::new();
        for (r, &d) in self.dofs.iter().enumerate().filter(|&(r, _)| kept[r]) {
            dofs.push(d);
            faces.push(self.faces[r]);
            rows.push(
                (self.rows.ptr[r]..self.rows.ptr[r + 1])
                    .map(|e| (self.rows.col[e], self.rows.val[e])),
            );
        }
        if dofs.is_empty() {
            return Ok(None);
        }
        match &self.solver {
            BlockSolver::Iterative(it) => {
                let solver = BlockSolver::Iterative(it.without(&kept));
                Self::with_solver(n, dofs, rows, faces, all_faces, solver).map(Some)
            }
            BlockSolver::Banded(_) => Self::build(
                n,
                dofs,
                rows,
                faces,
                all_faces,
                Some(TractionSolver::Banded),
            ),
        }
    }

    /// The same by `method`.
    fn by(&self, n: usize, method: TractionSolver, all_faces: &[Face<D>]) -> Result<Option<Self>> {
        let (dofs, rows, faces) = (self.dofs.clone(), self.rows.clone(), self.faces.clone());
        Self::build(n, dofs, rows, faces, all_faces, Some(method))
    }

    /// The banded LU of the block: the solver's own, or one factored now (None if singular).
    fn banded_lu(&self, n: usize) -> Option<std::borrow::Cow<'_, BandedLu>> {
        match &self.solver {
            BlockSolver::Banded(lu) => Some(std::borrow::Cow::Borrowed(lu)),
            BlockSolver::Iterative(_) => {
                let entries = block_entries::<D>(n, &self.dofs, &self.rows);
                BandedLu::factor(self.dofs.len(), &entries).map(std::borrow::Cow::Owned)
            }
        }
    }

    /// Solve the block for the right-hand side `rhs` (in the order of `dofs`), handing each
    /// unknown's dof and value to `set`: the banded LU in its own order, the iterative solve
    /// from the initial guess `guess(dof)` in the order of `dofs`. `work` is scratch. Returns
    /// the iterations taken (0 for the direct solve).
    fn solve_into(
        &self,
        rhs: &[f64],
        guess: impl Fn(usize) -> f64,
        work: &mut Vec<f64>,
        mut set: impl FnMut(usize, f64),
    ) -> Result<usize> {
        let (iterations, dofs, x) = match &self.solver {
            BlockSolver::Banded(lu) => (0, &self.dof_in_order, lu.solve_in_order(rhs, work)),
            BlockSolver::Iterative(it) => {
                let (iterations, x) = self.iterate(it, rhs, guess, work)?;
                (iterations, &self.dofs, x)
            }
        };
        for (&dof, &v) in dofs.iter().zip(x) {
            set(dof as usize, v);
        }
        Ok(iterations)
    }

    /// `solve_into` with the solution written over `rhs`, in the order of `dofs`.
    fn solve_in_place(
        &self,
        rhs: &mut [f64],
        guess: impl Fn(usize) -> f64,
        work: &mut Vec<f64>,
    ) -> Result<usize> {
        match &self.solver {
            BlockSolver::Banded(lu) => {
                lu.solve(rhs, work);
                Ok(0)
            }
            BlockSolver::Iterative(it) => {
                let (iterations, x) = self.iterate(it, rhs, guess, work)?;
                rhs.copy_from_slice(x);
                Ok(iterations)
            }
        }
    }

    /// The iterative solve from `guess`: its iterations, and the solution (in the order of
    /// `dofs`) at the front of `work`.
    fn iterate<'w>(
        &self,
        it: &Iterative,
        rhs: &[f64],
        guess: impl Fn(usize) -> f64,
        work: &'w mut Vec<f64>,
    ) -> Result<(usize, &'w [f64])> {
        let nb = self.dofs.len();
        work.resize(nb + it.work_len(), 0.0);
        let (x, scratch) = work.split_at_mut(nb);
        for (xi, &d) in x.iter_mut().zip(&self.dofs) {
            *xi = guess(d as usize);
        }
        let outcome = it.solve(rhs, x, scratch)?;
        Ok((outcome.iterations, &work[..nb]))
    }
}

/// The derivative weights of each cloud member at its star (the layout of `Clouds`): the
/// gradient weights grad[e][a] of d/dx_a and the Hessian weights hess[e][a][b] of
/// d2/dx_a dx_b (symmetric), from the fit's rows (`wls::DerivativeRows`).
#[derive(Debug, Clone)]
pub struct MemberWeights<const D: usize> {
    pub grad: Vec<[f64; D]>,
    pub hess: Vec<[[f64; D]; D]>,
    /// Largest cond(A) of the fits and its star node (`DerivativeRows`).
    pub worst_condition: f64,
    pub worst_node: u32,
}

impl<const D: usize> MemberWeights<D> {
    pub(super) fn from_rows(rows: DerivativeRows<Row<D>>) -> Self
    where
        Quadratic: Basis<D>,
    {
        let (grad, hess) = rows
            .weights
            .iter()
            .map(|w| split_row::<D>(w.as_ref()))
            .unzip();
        MemberWeights {
            grad,
            hess,
            worst_condition: rows.worst_condition,
            worst_node: rows.worst_node,
        }
    }
}

/// A derivative row in the order of `wls::Basis` (D first derivatives, then the second ones
/// d2/dx_a dx_b for a <= b in lexicographic order) as a gradient and a symmetric Hessian.
fn split_row<const D: usize>(w: &[f64]) -> ([f64; D], [[f64; D]; D]) {
    let grad = std::array::from_fn(|a| w[a]);
    let mut hess = [[0.0; D]; D];
    let mut t = D;
    for a in 0..D {
        for b in a..D {
            hess[a][b] = w[t];
            hess[b][a] = w[t];
            t += 1;
        }
    }
    (grad, hess)
}

#[derive(Debug, Clone)]
pub struct FpmOperator<const D: usize> {
    /// Nodes of the body (stars and the others).
    pub nodes: usize,
    pub clouds: Clouds,
    pub rows: MemberWeights<D>,
    /// Per star, its material's elasticity.
    pub elastic: Vec<Elasticity>,
    pub mode: BoundaryMode,
    /// Boundary faces per star (0, or 1 to D at an edge or corner).
    pub face_count: Vec<u8>,
    pub faces: Vec<Face<D>>,
    /// Nodes whose displacement comes from the traction solve (massless), Collocation only.
    pub massless: Vec<u32>,
    /// The star of each of them.
    massless_star: Vec<u32>,
    /// Per star: whether it has a dynamic row (Navier, or FIC rows at boundary nodes); massless
    /// stars have none.
    has_row: Vec<bool>,
    /// Per cloud member (the layout of `clouds`), its D x D block B[c][j] (force component c,
    /// displacement component j) of its star's dynamic row (unused at massless stars).
    block_val: Vec<[[f64; D]; D]>,
    traction: Option<TractionSolve<D>>,
    /// Per star: false once the node switched to PD (its row is dropped; its displacement still
    /// serves the clouds that hold it).
    pub star_active: Vec<bool>,
    /// The dynamic rows again, laid out for the vectorised time loop (2D; empty in 3D, whose
    /// rows are applied star by star from `block_val`).
    pub row_slices: RowSlices,
}

struct ForcePtr(*mut f64, *mut f64);
unsafe impl Sync for ForcePtr {}
unsafe impl Send for ForcePtr {}

/// The Navier block of one cloud member with Hessian weights h: B[c][j] =
/// (c12 + c66) h_cj + c66 delta_cj tr h, the weights of u_j in
/// (S^T D S u)_c = sum_j d_j sigma_cj with sigma = c12 (div u) I + c66 (grad u + grad u^T) on the
/// diagonal's c11 = c12 + 2 c66 (isotropic: 3D with c12 = lambda, c66 = mu; plane stress and
/// plane strain alike, `Elasticity`). This is rho u_tt = (lambda + mu) grad div u + mu lap u.
/// The diagonal is written as sum_k (c11 if k = c else c66) h_kk, from the first term.
fn navier_block<const D: usize>(e: &Elasticity, h: &[[f64; D]; D]) -> [[f64; D]; D] {
    let Elasticity { c11, c12, c66 } = *e;
    std::array::from_fn(|c| {
        std::array::from_fn(|j| {
            if c == j {
                let coef = |k: usize| if k == c { c11 } else { c66 };
                let mut s = coef(0) * h[0][0];
                for k in 1..D {
                    s += coef(k) * h[k][k];
                }
                s
            } else {
                (c12 + c66) * h[c][j]
            }
        })
    })
}

/// Row c of the traction block of a cloud member with gradient weights g for the outward
/// normal n: the weights of u_m in t_c = sigma_cj n_j (summed over j in order), where the
/// normal stress sigma_cc = c11 u_c,c + c12 sum_(k != c) u_k,k and the shear stress
/// sigma_cj = c66 (u_c,j + u_j,c).
fn traction_row<const D: usize>(e: &Elasticity, g: &[f64; D], n: [f64; D], c: usize) -> [f64; D] {
    let Elasticity { c11, c12, c66 } = *e;
    // The weight of u_m in sigma_cj.
    let sigma = |j: usize, m: usize| {
        if j == c {
            (if m == c { c11 } else { c12 }) * g[m]
        } else if m == c {
            c66 * g[j]
        } else if m == j {
            c66 * g[c]
        } else {
            0.0
        }
    };
    std::array::from_fn(|m| {
        let mut s = sigma(0, m) * n[0];
        for j in 1..D {
            s += sigma(j, m) * n[j];
        }
        s
    })
}

/// The traction block T[c][m] of a cloud member: (D S u) n = sum_m T u_m.
fn traction_block<const D: usize>(e: &Elasticity, g: &[f64; D], n: [f64; D]) -> [[f64; D]; D] {
    std::array::from_fn(|c| traction_row(e, g, n, c))
}

impl<const D: usize> FpmOperator<D> {
    /// The operator of the stars `stars` of `cloud` (module doc); `cuts` are the surfaces no
    /// cloud reaches across, `elastic` gives any node's elasticity (clouds stop at material
    /// interfaces, whose layer collocates the continuity of the traction: `interface`), `fixed`
    /// the prescribed components per node.
    #[allow(clippy::too_many_arguments)]
    pub fn build<C: CrackSurface<D> + Sync>(
        cloud: &NodeCloud<D>,
        stars: &[u32],
        cloud_size: usize,
        params: WeightParams,
        spacing: f64,
        cuts: &[C],
        faces: &[Face<D>],
        elastic: &(dyn Fn(usize) -> Elasticity + Sync),
        mode: BoundaryMode,
        fixed: &[[bool; D]],
    ) -> Result<Self>
    where
        Quadratic: Basis<D>,
    {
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
            let len = f.normal.iter().map(|x| x * x).sum::<f64>().sqrt();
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
        // Material interfaces: clouds stop at them, and their layer's nodes collocate the
        // continuity of the traction (`interface`), each against a zero-traction face of its
        // own (after the given faces; no control volume is halved for it).
        let interface = Interface::find(cloud, stars, elastic, spacing);
        if interface.is_some() && mode == BoundaryMode::Fic {
            // The layer's condition is a collocated one; FIC rows have none to hold it.
            return Err(PeriError::input(
                "fpm.boundary",
                "material interfaces need the collocated traction conditions; set boundary = 'collocation'",
            ));
        }
        // Nodes on a fitted side keep out of each other's clouds: a cloud of the node and the
        // interior nodes next to it. With its neighbours along a hole's edge in it (the chord
        // between them runs through the hole) the Lame ring's displacement is 29 % off at 10
        // spacings per bore radius, 0.77 % without them (docs/theory.md "Curved boundaries").
        let mut on_fitted = vec![false; if faces.iter().any(|f| f.fitted) { n } else { 0 }];
        for f in faces.iter().filter(|f| f.fitted) {
            on_fitted[f.node as usize] = true;
        }
        let admits = |i: usize, j: usize| {
            !(on_fitted.get(i).copied().unwrap_or(false)
                && on_fitted.get(j).copied().unwrap_or(false))
                && interface.as_ref().is_none_or(|f| f.admits(i, j))
        };
        let restricted = !on_fitted.is_empty() || interface.is_some();
        let clouds = build_clouds_where(
            cloud,
            stars,
            cloud_size,
            spacing,
            cuts,
            restricted.then_some(&admits as &(dyn Fn(usize, usize) -> bool + Sync)),
        )?;
        let rows = MemberWeights::from_rows(derivative_rows(cloud, &clouds, params, spacing)?);
        let mut faces = faces.to_vec();
        let mut across = Vec::new();
        if let Some(f) = &interface {
            let (fit_clouds, fit_rows) = f.fits_across(cloud, cloud_size, params, spacing, cuts)?;
            for (l, &(i, normal, other)) in f.layer.iter().enumerate() {
                let r = fit_clouds.offsets[l]..fit_clouds.offsets[l + 1];
                across.push(Across {
                    star: row_of[i as usize],
                    face: faces.len(),
                    members: fit_clouds.members[r.clone()].to_vec(),
                    grad: fit_rows.grad[r].to_vec(),
                    elastic: f.elastic(other),
                });
                faces.push(Face {
                    node: i,
                    normal,
                    fitted: false,
                    spacing,
                    traction: [0.0; D],
                    amplitude: Amplitude::Step,
                });
            }
        }
        let faces = &faces[..];
        let members = |k: usize| clouds.offsets[k]..clouds.offsets[k + 1];
        let elastic: Vec<Elasticity> = stars.iter().map(|&s| elastic(s as usize)).collect();

        let (traction, massless_star) = Self::traction_conditions(
            n,
            stars,
            &clouds,
            &rows,
            &star_faces,
            &across,
            faces,
            &elastic,
            mode,
            fixed,
        )?;
        let mut has_row = vec![true; stars.len()];
        for &k in &massless_star {
            has_row[k as usize] = false;
        }
        // The dynamic rows' D x D blocks, star by star in parallel (massless stars' unused).
        let (rows_ref, elastic_ref) = (&rows, &elastic);
        let block_val = (0..stars.len())
            .into_par_iter()
            .flat_map_iter(|k| {
                let star_faces = &star_faces[k];
                members(k).map(move |e| {
                    let e_k = &elastic_ref[k];
                    let mut b = navier_block(e_k, &rows_ref.hess[e]);
                    if mode == BoundaryMode::Fic {
                        for &fi in star_faces {
                            let kappa = 2.0 / faces[fi].spacing;
                            let t = traction_block(e_k, &rows_ref.grad[e], faces[fi].normal);
                            for (bc, tc) in b.iter_mut().zip(&t) {
                                for (b, t) in bc.iter_mut().zip(tc) {
                                    *b -= kappa * t;
                                }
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
    /// doc) and the stars that are massless (every component free), in star order.
    #[allow(clippy::too_many_arguments)]
    fn traction_conditions(
        n: usize,
        stars: &[u32],
        clouds: &Clouds,
        rows: &MemberWeights<D>,
        star_faces: &[Vec<usize>],
        across: &[Across<D>],
        faces: &[Face<D>],
        elastic: &[Elasticity],
        mode: BoundaryMode,
        fixed: &[[bool; D]],
    ) -> Result<(Option<TractionSolve<D>>, Vec<u32>)> {
        let mut bnd_rows = Rows::default();
        let mut bnd_dofs = Vec::new();
        let mut bnd_faces = Vec::new();
        let mut massless_star = Vec::new();
        let mut across_of = vec![None; stars.len()];
        for a in across {
            across_of[a.star as usize] = Some(a);
        }
        if mode == BoundaryMode::Collocation {
            for k in
                (0..stars.len()).filter(|&k| !star_faces[k].is_empty() || across_of[k].is_some())
            {
                let s = stars[k];
                // An interface node's face is one more candidate.
                let candidates: Vec<usize> = (star_faces[k]
                    .iter()
                    .copied()
                    .chain(across_of[k].map(|a| a.face)))
                .collect();
                let g = &rows.grad[clouds.offsets[k]..clouds.offsets[k + 1]];
                let free: Vec<usize> = (0..D).filter(|&c| !fixed[s as usize][c]).collect();
                // A boundary node with a free component is massless: its free components
                // follow from their traction conditions, its held ones from the constraint (and
                // the velocities of both from the displacements they get, `MasslessMotion`). One
                // held in every component has no condition and keeps its (unused) row.
                if !free.is_empty() {
                    massless_star.push(k as u32);
                }
                // Component c of the traction condition comes from the face whose normal is
                // most aligned with axis c: at a corner or an edge this imposes every normal
                // stress (e.g. s_xx = t_x on a right face, s_yy = t_y on a top face). Summing
                // the faces' conditions instead leaves a spurious corner mode (in 2D
                // s_xx = -s_xy = s_yy).
                let face_for = |c: usize| {
                    *candidates
                        .iter()
                        .max_by(|&&a, &&b| {
                            faces[a].normal[c]
                                .abs()
                                .total_cmp(&faces[b].normal[c].abs())
                        })
                        .expect("boundary star has a face")
                };
                let normals: [[f64; D]; D] = std::array::from_fn(|c| faces[face_for(c)].normal);
                for c in free {
                    bnd_dofs.push(D as u32 * s + c as u32);
                    bnd_faces.push(face_for(c));
                    let own = clouds.of(k).iter().zip(g).flat_map(|(&m, w)| {
                        let t = traction_row(&elastic[k], w, normals[c], c);
                        (0..D).map(move |j| (D as u32 * m + j as u32, t[j]))
                    });
                    match across_of[k] {
                        None => bnd_rows.push(own),
                        // The continuity of the traction, sigma_own n - sigma_across n = 0, on
                        // the interface's face; every row of the node over the same columns
                        // (the members of both fits; `KnownRows` groups a node's rows).
                        Some(a) => {
                            let sign = if a.face == face_for(c) { -1.0 } else { 0.0 };
                            let mut row: std::collections::BTreeMap<u32, f64> = own.collect();
                            for (&m, w) in a.members.iter().zip(&a.grad) {
                                let t = traction_row(&a.elastic, w, normals[c], c);
                                for (j, tj) in t.iter().enumerate() {
                                    *row.entry(D as u32 * m + j as u32).or_insert(0.0) += sign * tj;
                                }
                            }
                            bnd_rows.push(row);
                        }
                    }
                }
            }
        }
        let traction = TractionSolve::build(n, bnd_dofs, bnd_rows, bnd_faces, faces, None)?;
        Ok((traction, massless_star))
    }

    /// The SELL-8 layout of the rows (`RowSlices`).
    fn with_row_slices(mut self) -> Self {
        let empty: (&[u32], &[[[f64; D]; D]]) = (&[], &[]);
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
            |k| &self.rows.grad[self.clouds.offsets[k]..self.clouds.offsets[k + 1]],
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

    /// The D x D blocks of star k's dynamic row, one per cloud member.
    fn blocks(&self, k: usize) -> &[[[f64; D]; D]] {
        &self.block_val[self.clouds.offsets[k]..self.clouds.offsets[k + 1]]
    }

    /// f[c][star] = (K u)_star,c [N/m^3] for every FPM node with mass (massless boundary nodes
    /// get 0); other nodes untouched.
    pub fn apply(&self, u: &[Vec<f64>], f: &mut [Vec<f64>]) {
        assert!(u.len() == D && f.len() == D);
        if D != 2 {
            return self.apply_by_star(u, f);
        }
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

    /// `apply` without the row slices (3D): each live row summed over its members in cloud
    /// order, the rows in parallel.
    fn apply_by_star(&self, u: &[Vec<f64>], f: &mut [Vec<f64>]) {
        let rows: Vec<[f64; D]> = (0..self.clouds.stars.len())
            .into_par_iter()
            .map(|k| self.row_force(k, u))
            .collect();
        for (k, (&s, r)) in self.clouds.stars.iter().zip(rows).enumerate() {
            if self.has_row[k] && self.star_active[k] {
                for c in 0..D {
                    f[c][s as usize] = r[c];
                }
            }
        }
        for &i in &self.massless {
            for fc in f.iter_mut() {
                fc[i as usize] = 0.0;
            }
        }
    }

    /// f[c][node] = (K u)_node,c for the live rows of row slice s: the vectorised kernels of
    /// `RowSlices` in 2D, each live lane's row in turn in 3D.
    ///
    /// # Safety
    /// `force` must cover every node; no other thread writes slice s's nodes meanwhile.
    #[inline(always)]
    pub unsafe fn apply_slice(&self, u: &[Vec<f64>], force: &[*mut f64; D], s: usize) {
        let rs = &self.row_slices;
        if D == 2 {
            return rs.apply_slice(u, force[0], force[1], s);
        }
        for l in (0..LANES).filter(|&l| rs.lane_live[s] & (1 << l) != 0) {
            let k = rs.lane_star[s * LANES + l] as usize;
            let r = self.row_force(k, u);
            let node = self.clouds.stars[k] as usize;
            for c in 0..D {
                *force[c].add(node) = r[c];
            }
        }
    }

    /// (K u) of star k's row: sum over its members m of B_m u_m.
    fn row_force(&self, k: usize, u: &[Vec<f64>]) -> [f64; D] {
        let mut r = [0.0; D];
        for (&m, b) in self.clouds.of(k).iter().zip(self.blocks(k)) {
            let x: [f64; D] = std::array::from_fn(|j| u[j][m as usize]);
            for (rc, bc) in r.iter_mut().zip(b) {
                *rc += dot(bc, &x);
            }
        }
        r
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
                // A stencil slice's gradient rows are (u_x,x, u_x,y, u_y,x, u_y,y) (2D only).
                let g = match &stencil {
                    Some(g) => std::array::from_fn(|c| std::array::from_fn(|a| g[D * c + a][l])),
                    None => self.gradient(k, u),
                };
                *out.add(self.clouds.stars[k] as usize) = self.elastic[k].energy_density(&g);
            }
        }
    }

    /// Strain-energy density of the massless stars (no row slice holds them).
    ///
    /// # Safety
    /// `out` must cover every star node; no other thread writes the massless nodes' entries.
    pub unsafe fn massless_energy(&self, u: &[Vec<f64>], out: *mut f64) {
        for (&i, &k) in self.massless.iter().zip(&self.massless_star) {
            let k = k as usize;
            *out.add(i as usize) = self.elastic[k].energy_density(&self.gradient(k, u));
        }
    }

    /// Set the massless boundary dofs so that the collocated traction conditions hold at time
    /// t, given every other dof in `u` (Collocation mode; a no-op otherwise). The iterative
    /// solve starts from the massless dofs' values in `u`.
    pub fn enforce_tractions(
        &self,
        u: &mut [Vec<f64>],
        t: f64,
        rhs: &mut Vec<f64>,
        work: &mut Vec<f64>,
    ) -> Result<()> {
        if self.solve_tractions(u, t, rhs, work)?.is_some() {
            for (dof, val) in self.massless_dofs().zip(rhs.iter()) {
                u[dof % D][dof / D] = *val;
            }
        }
        Ok(())
    }

    /// The massless dof values (in the order of `massless_dofs`) that satisfy the traction
    /// conditions at time t given every other dof of `u`, left in `rhs`, and the iterations
    /// of the solve (0 for the banded LU; the iterative one starts from the massless dofs'
    /// values in `u`); None when there are none (FIC mode or no faces).
    pub fn solve_tractions(
        &self,
        u: &[Vec<f64>],
        t: f64,
        rhs: &mut Vec<f64>,
        work: &mut Vec<f64>,
    ) -> Result<Option<usize>> {
        let Some(ts) = &self.traction else {
            return Ok(None);
        };
        rhs.clear();
        rhs.resize(ts.dofs.len(), 0.0);
        self.traction_rhs(u, t, 0..ts.known.first.len(), rhs);
        let guess = |dof: usize| u[dof % D][dof / D];
        ts.solve_in_place(rhs, guess, work).map(Some)
    }

    /// The traction conditions' right-hand side is built in groups, one per massless node (its
    /// component rows), in node order: their number (0 without a traction solve).
    pub fn traction_groups(&self) -> usize {
        self.traction.as_ref().map_or(0, |ts| ts.known.first.len())
    }

    /// The first group whose massless node is `node` or later (`traction_groups()` if none):
    /// the groups before it read only nodes near the front of the node order.
    pub fn traction_groups_before(&self, node: usize) -> usize {
        self.traction.as_ref().map_or(0, |ts| {
            let k = &ts.known;
            k.first
                .partition_point(|&r| (ts.dofs[r as usize] / D as u32) < node as u32)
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
    /// `traction_rhs`), handing each massless dof (D node + component) and its value to `set`
    /// (in the solver's order: the banded LU's needs no permutation back). The iterative solve
    /// starts from `guess(dof)`; `work` is scratch. Returns the iterations taken (0 for the
    /// banded LU), or the error of a solve that did not converge.
    pub fn solve_traction_rhs_into(
        &self,
        rhs: &[f64],
        guess: impl Fn(usize) -> f64,
        work: &mut Vec<f64>,
        set: impl FnMut(usize, f64),
    ) -> Result<usize> {
        match &self.traction {
            Some(ts) => ts.solve_into(rhs, guess, work, set),
            None => Ok(0),
        }
    }

    /// How the traction conditions are solved (None without any).
    pub fn traction_solver(&self) -> Option<TractionSolver> {
        self.traction.as_ref().map(|ts| ts.solver.method())
    }

    /// Solve the traction conditions by `method` from now on, instead of the one their band
    /// chose (`TractionSolver::for_band`): for comparing the two.
    pub fn set_traction_solver(&mut self, method: TractionSolver) -> Result<()> {
        if let Some(ts) = &self.traction {
            self.traction = ts.by(self.nodes, method, &self.faces)?;
        }
        Ok(())
    }

    /// The massless dofs (D node + component), in the order `solve_tractions` returns them.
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
            .filter(|(_, f)| f.traction != [0.0; D])
            .filter_map(|(fi, f)| pos.get(&f.node).map(|&k| (fi as u32, k)))
            .collect()
    }

    /// Displacement gradient g[c][a] = u_c,a at star k (in 2D (u_x,x, u_x,y), (u_y,x, u_y,y)).
    pub fn gradient(&self, k: usize, u: &[Vec<f64>]) -> [[f64; D]; D] {
        let mut g = [[0.0; D]; D];
        let weights = &self.rows.grad[self.clouds.offsets[k]..self.clouds.offsets[k + 1]];
        for (m, w) in self.clouds.of(k).iter().zip(weights) {
            for (gc, uc) in g.iter_mut().zip(u) {
                let v = uc[*m as usize];
                for (ga, wa) in gc.iter_mut().zip(w) {
                    *ga += wa * v;
                }
            }
        }
        g
    }

    /// Stress tensor [Pa] at every star (`Elasticity::stress`).
    pub fn stresses(&self, u: &[Vec<f64>]) -> Vec<[[f64; D]; D]> {
        (0..self.clouds.stars.len())
            .into_par_iter()
            .map(|k| self.elastic[k].stress(&self.gradient(k, u)))
            .collect()
    }

    /// Strain-energy density [J/m^3] written at each star node of `out`.
    pub fn energy_density(&self, u: &[Vec<f64>], out: &mut [f64]) {
        for k in (0..self.clouds.stars.len()).filter(|&k| self.star_active[k]) {
            out[self.clouds.stars[k] as usize] =
                self.elastic[k].energy_density(&self.gradient(k, u));
        }
    }

    /// The static system A u = rhs over all D n dofs for body loads `b` [N/m^3] and tractions at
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
        let mut rows: Vec<Vec<(u32, f64)>> = vec![Vec::new(); D * nodes];
        let mut rhs = vec![0.0; D * nodes];
        let d = D as u32;
        for (k, &s) in self.clouds.stars.iter().enumerate() {
            if !self.has_row[k] {
                continue;
            }
            let (members, blocks) = (self.clouds.of(k), self.blocks(k));
            for c in 0..D {
                let dof = D * s as usize + c;
                rows[dof] = members
                    .iter()
                    .zip(blocks)
                    .flat_map(|(&m, block)| (0..D).map(move |j| (d * m + j as u32, block[c][j])))
                    .collect();
                rhs[dof] = -b[c][s as usize];
            }
        }
        if let Some(ts) = &self.traction {
            for (r, &dof) in ts.dofs.iter().enumerate() {
                let c = dof as usize % D;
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
    pub fn spectral_radius(&self, density: &[f64], fixed: &[[bool; D]]) -> Result<f64> {
        Ok(self
            .spectral_estimate(density, fixed, KrylovParams::default())?
            .lambda)
    }

    /// The largest-modulus eigenvalue of `explicit_operator` by explicitly restarted Arnoldi
    /// from its seeded start vector (`largest_eigenvalue`). The result does not depend on the
    /// number of threads. An error if a product's traction solve does not converge.
    pub fn spectral_estimate(
        &self,
        density: &[f64],
        fixed: &[[bool; D]],
        params: KrylovParams,
    ) -> Result<SpectralEstimate> {
        let mut a = self.explicit_operator(density, fixed);
        let start = a.start_vector();
        let mut failed = None;
        let estimate = largest_eigenvalue(
            |x, y| {
                // After a failure the products are 0: the iteration ends at once (an
                // invariant space), and its estimate is not used.
                if failed.is_some() {
                    y.fill(0.0);
                } else if let Err(e) = a.apply(x, y) {
                    y.fill(0.0);
                    failed = Some(e);
                }
            },
            start,
            params,
        );
        match failed {
            Some(e) => Err(e),
            None => Ok(estimate),
        }
    }

    /// A rigorous upper bound of the largest |eigenvalue| of `explicit_operator` (of the exact
    /// operator, which the Arnoldi estimate approaches from below): its infinity norm, as
    /// rho(A) <= ||A|| for every induced norm. With x on the free dofs F (|x| <= 1) the
    /// massless dofs T follow as u_T = -B_TT^-1 B_TF x, so |u_T| <= xi = |B_TT^-1 B_TF| 1
    /// (`BandedLu::solution_magnitudes`), and row i of A has sum_j |A_ij| <= (sum_F |K_iF| +
    /// sum_T |K_iT| xi_T) / rho. It costs a short solve per column of B_TF instead of the
    /// iteration's products over the whole body (on narrow bands: `bound_is_cheap`); a
    /// maximum, so it does not depend on the number of threads.
    pub fn spectral_bound(&self, density: &[f64], fixed: &[[bool; D]]) -> f64 {
        let reach = self.dof_reach(density.len(), fixed);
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
            let mut sum = [0.0; D];
            for (&m, b) in self.clouds.of(k).iter().zip(self.blocks(k)) {
                let r: [f64; D] = std::array::from_fn(|j| reach[D * m as usize + j]);
                for (sc, bc) in sum.iter_mut().zip(b) {
                    *sc += dot(&bc.map(f64::abs), &r);
                }
            }
            // A fixed component's row is no row of the operator.
            (0..D)
                .filter(|&c| !fixed[s][c])
                .map(|c| sum[c] / density[s])
                .fold(0.0, f64::max)
        };
        let norm = (0..self.clouds.stars.len())
            .into_par_iter()
            .map(row_sum)
            .reduce(|| 0.0, f64::max);
        // The sums have positive terms only: their rounding is below a relative 1e-12 for
        // the cloud sizes and traction systems of any body that fits in memory.
        norm * (1.0 + 1e-9)
    }

    /// Whether `spectral_bound` costs less than `spectral_radius`: its short solves cost a band
    /// width squared per free column of the traction system, the Arnoldi iteration a few
    /// hundred solves of a band width per unknown. The traction systems of 2D bodies have bands
    /// of 7 to a few tens; those of 3D bodies, whose boundary nodes cover whole faces, hundreds,
    /// and there the bound would take minutes where Arnoldi takes seconds.
    pub fn bound_is_cheap(&self) -> bool {
        self.traction.as_ref().is_none_or(|ts| match &ts.solver {
            BlockSolver::Banded(lu) => lu.bandwidth().0.max(lu.bandwidth().1) <= BOUND_MAX_BAND,
            BlockSolver::Iterative(_) => false,
        })
    }

    /// Per dof (D node + component), the bound on its displacement in `spectral_bound` for a
    /// displacement of at most 1 on every free dof of the explicit operator: 1 on those, xi on
    /// the massless (traction) dofs, 0 on the dofs held at zero (fixed, PD, not in a cloud).
    fn dof_reach(&self, nodes: usize, fixed: &[[bool; D]]) -> Vec<f64> {
        let mut reach = vec![0.0; D * nodes];
        for &s in &self.clouds.stars {
            for c in 0..D {
                if !fixed[s as usize][c] {
                    reach[D * s as usize + c] = 1.0;
                }
            }
        }
        if let Some(ts) = &self.traction {
            for &d in &ts.dofs {
                reach[d as usize] = 0.0;
            }
            // The iterative solver's block is factored here: slow on a wide band, but the
            // bound is only taken where `bound_is_cheap`, or by tests.
            let Some(lu) = ts.banded_lu(self.nodes) else {
                return vec![f64::INFINITY; D * nodes];
            };
            let xi = lu.solution_magnitudes(&ts.free_columns(&reach));
            for (&d, xi) in ts.dofs.iter().zip(xi) {
                reach[d as usize] = xi;
            }
        }
        reach
    }

    /// The explicit operator M^-1 K of a body of nodes of density `density` (per node), over
    /// the dofs with mass: the components of the stars that are neither fixed nor massless.
    pub fn explicit_operator(
        &self,
        density: &[f64],
        fixed: &[[bool; D]],
    ) -> ExplicitOperator<'_, D> {
        let nodes = density.len();
        let mut massless = vec![false; nodes];
        for &i in &self.massless {
            massless[i as usize] = true;
        }
        let dofs = (self.clouds.stars.iter())
            .flat_map(|&s| (0..D).map(move |c| (s, c)))
            .filter(|&(s, c)| !fixed[s as usize][c] && !massless[s as usize])
            .map(|(s, c)| D as u32 * s + c as u32)
            .collect();
        ExplicitOperator {
            op: self,
            density: density.to_vec(),
            dofs,
            u: vec![vec![0.0; nodes]; D],
            f: vec![vec![0.0; nodes]; D],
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
pub struct ExplicitOperator<'a, const D: usize> {
    op: &'a FpmOperator<D>,
    /// Per node [kg/m^3].
    density: Vec<f64>,
    dofs: Vec<u32>,
    /// The displacement and force fields over all nodes, zero off `dofs` and the massless dofs.
    u: Vec<Vec<f64>>,
    f: Vec<Vec<f64>>,
    rhs: Vec<f64>,
    work: Vec<f64>,
}

impl<const D: usize> ExplicitOperator<'_, D> {
    pub fn dofs(&self) -> &[u32] {
        &self.dofs
    }

    /// y = M^-1 K x, x and y over `dofs`; an error if the traction solve (from a zero guess)
    /// does not converge.
    pub fn apply(&mut self, x: &[f64], y: &mut [f64]) -> Result<()> {
        assert!(x.len() == self.dofs.len() && y.len() == self.dofs.len());
        let u = &mut self.u;
        for (&d, &v) in self.dofs.iter().zip(x) {
            u[d as usize % D][d as usize / D] = v;
        }
        if let Some(ts) = &self.op.traction {
            for &d in &ts.dofs {
                u[d as usize % D][d as usize / D] = 0.0;
            }
            self.rhs.clear();
            self.rhs
                .extend((0..ts.dofs.len()).map(|r| -ts.rows.dot::<D>(r, u)));
            ts.solve_in_place(&mut self.rhs, |_| 0.0, &mut self.work)?;
            for (&d, &v) in ts.dofs.iter().zip(&self.rhs) {
                u[d as usize % D][d as usize / D] = v;
            }
        }
        self.op.apply(u, &mut self.f);
        for (y, &d) in y.iter_mut().zip(&self.dofs) {
            let node = d as usize / D;
            *y = self.f[d as usize % D][node] / self.density[node];
        }
        Ok(())
    }

    /// A start vector for the Krylov iteration: one draw of a fixed linear congruential
    /// sequence per star component in star order, uniform in [-1/2, 1/2), kept on `dofs`.
    pub fn start_vector(&self) -> Vec<f64> {
        let mut seed: u64 = 0x9E3779B97F4A7C15;
        let mut dofs = self.dofs.iter().peekable();
        let mut x = Vec::with_capacity(self.dofs.len());
        for &s in &self.op.clouds.stars {
            for c in 0..D as u32 {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                if dofs.next_if_eq(&&(D as u32 * s + c)).is_some() {
                    x.push((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
                }
            }
        }
        x
    }
}
