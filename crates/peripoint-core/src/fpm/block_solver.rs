//! The solver of the boundary-boundary block B of the collocated traction conditions
//! (`operator::TractionSolve`): B x = b over the massless boundary dofs, once per time step.
//! Two methods, chosen by the band of B after reverse Cuthill-McKee (`TractionSolver::for_band`):
//! - `Banded`: the banded LU (`banded::BandedLu`), a direct solve whose factorisation costs
//!   O(n band^2) and each solve O(n band);
//! - `Iterative`: GMRES (`gmres`) preconditioned by ILUT (`ilut`), whose set-up and solves
//!   cost O(n) times the nonzeros of a row, whatever the band. It is taken only where its
//!   preconditioner works (`TRIAL_ITERATIONS`): on the regular grids of boxes and plates. The
//!   blocks of irregular clouds (a grid jittered by 5 % of a spacing already) have pivots of
//!   1e-3 of their rows, which defeat incomplete factorisations (ILUT up to twice the block's
//!   entries, and ILUTP with column pivoting, Saad 2003 sec. 10.4.4, alike): they keep the
//!   banded LU.

use super::banded::BandedLu;
use super::gmres::{gmres, work_len, GmresParams, Outcome};
use super::ilut::{Ilut, IlutParams, SparseRows};
use crate::error::{PeriError, Result};
use std::sync::Arc;

/// The widest band of B (either side of the diagonal, after reverse Cuthill-McKee) that the
/// banded LU takes. The traction systems of 2D bodies have bands of 7 to 15 (their boundary is
/// a line, and the band spans a cloud's reach along it; 15 is the widest over the examples and
/// the test bodies), and there a banded solve costs ~4 band flops per unknown, against the
/// thousand or so of a GMRES solve (a few iterations of a product with B and an ILUT solve, 50
/// to 65 entries a row each, and the orthogonalisation); 3D bodies, whose massless nodes cover
/// whole faces, have bands of hundreds, where the factorisation alone takes minutes. Every 2D
/// system keeps the banded LU, and its bits.
pub const BANDED_MAX_BAND: usize = 32;

/// ILUT(p, tau) of the row-scaled B (rows of max |b_ij| = 1, some 50 to 65 entries a row in
/// 3D). On the 80 x 40 x 4 all-FPM plate's block (20,616 unknowns) p = 25, tau = 1e-4 keeps
/// 0.6 times the entries of B and takes GMRES from a zero guess to 1e-12 in 6 iterations
/// (p = 50, tau = 1e-5: 1.1 times the entries, 5 iterations; p = 10, tau = 1e-3: 10).
const ILUT: IlutParams = IlutParams {
    fill: 25,
    drop: 1e-4,
};

/// The iterative method is taken only if a solve from a zero guess converges within one
/// restart cycle of iterations: the 3D plates' blocks need 6 or 7, and a preconditioner that
/// needs several times more costs more per step than a banded solve of a band of hundreds.
const TRIAL_ITERATIONS: usize = 30;

/// The stopping test of the iterative solve. The traction conditions hold to 1e-9 of the
/// right-hand side's norm: the solution is then within cond_2(B) 1e-9 of the exact one, 2e-8
/// relative at the condition ~20 of the row-scaled blocks of the 3D plates (16 x 12 x 4 and
/// 80 x 40 x 4 nodes; `tests/traction_solvers.rs`), five orders below the discretisation
/// error of the quadratic fits (1e-3 and more at the faces). No tighter: on a 3D plate, whose
/// faces are all massless nodes, the solve is most of an adaptive step, and each order of
/// magnitude of tolerance costs another iteration of a product with B and an ILUT solve. On
/// the 3D Model II plate a step warm-started from the drift of the last solution takes about
/// 3 iterations and at most 4 (`fpm_traction_solves` in summary.json); the cap is far above
/// that, so reaching it means the system changed or the preconditioner broke down.
const GMRES: GmresParams = GmresParams {
    restart: 30,
    max_iterations: 300,
    tol: 1e-9,
};

/// The traction solves of a run and their iterations (0 each for the banded LU).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SolveCounts {
    pub solves: u64,
    pub iterations: u64,
    /// The most iterations of one solve.
    pub max: u64,
}

impl SolveCounts {
    pub fn record(&mut self, iterations: usize) {
        self.solves += 1;
        self.iterations += iterations as u64;
        self.max = self.max.max(iterations as u64);
    }
}

/// How the traction conditions are solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TractionSolver {
    Banded,
    Iterative,
}

impl TractionSolver {
    /// The method for a block of band `band` after RCM (`BANDED_MAX_BAND`).
    pub fn for_band(band: usize) -> Self {
        if band <= BANDED_MAX_BAND {
            TractionSolver::Banded
        } else {
            TractionSolver::Iterative
        }
    }
}

/// B ready to solve.
#[derive(Debug, Clone)]
pub(crate) enum BlockSolver {
    Banded(BandedLu),
    Iterative(Iterative),
}

impl BlockSolver {
    /// B of size n from its (row, column, value) entries by `method`, or by the banded LU where
    /// the iterative method's preconditioner fails its trial (`Iterative::new`); None if B is
    /// singular (the banded LU finds a zero pivot).
    pub(crate) fn new(
        n: usize,
        entries: &[(usize, usize, f64)],
        method: TractionSolver,
    ) -> Option<Self> {
        let iterative = match method {
            TractionSolver::Iterative => Iterative::new(n, entries),
            TractionSolver::Banded => None,
        };
        match iterative {
            Some(it) => Some(BlockSolver::Iterative(it)),
            None => BandedLu::factor(n, entries).map(BlockSolver::Banded),
        }
    }

    pub(crate) fn method(&self) -> TractionSolver {
        match self {
            BlockSolver::Banded(_) => TractionSolver::Banded,
            BlockSolver::Iterative(_) => TractionSolver::Iterative,
        }
    }
}

/// The iterative method: B with its rows scaled to max |b_ij| = 1 (the conditions' rows differ
/// in scale by the moduli and faces that make them), its preconditioner, and when GMRES stops.
///
/// Nodes that switch to PD leave B (`without`): B loses their rows and columns, and the
/// preconditioner stays the ILUT of the block the solver was built for, applied to the
/// remaining unknowns embedded in that block (zeros at the dofs that left; `embed`). With an
/// exact factor the preconditioned operator then differs from the identity by a matrix of rank
/// at most the dofs that left (R A E A^-1 P, E the projector onto them), and in practice by
/// far less: a traction row couples a dof to its cloud only. On the 3D Model II plate at
/// dx = 1 mm (12,000 nodes, a quarter of its face nodes switching) the solves take 6.1
/// iterations on average and at most 12, against 4.3 and 7 with a factor renewed at every
/// release, whose factorisations took twice the time of every solve of the run together. The
/// factor is never renewed: the solver is then a function of the block it started from and of
/// the set of nodes switched so far, whatever the order of the switches, so a restart, which
/// switches them all at once, solves with the same bits as the run it continues.
#[derive(Debug, Clone)]
pub(crate) struct Iterative {
    matrix: SparseRows,
    row_scale: Vec<f64>,
    ilut: Arc<Ilut>,
    /// Per unknown, its index in the block `ilut` was factored for; empty: the same block.
    embed: Vec<u32>,
    params: GmresParams,
}

impl Iterative {
    /// None if a row of B is empty or not finite, its ILUT is not, or the trial solve of
    /// B x = B 1 (rows scaled) from x = 0 takes more than `TRIAL_ITERATIONS`.
    fn new(n: usize, entries: &[(usize, usize, f64)]) -> Option<Self> {
        let it = Self::stopping(n, entries, GMRES)?;
        let (mut b, mut x) = (vec![0.0; n], vec![0.0; n]);
        it.matrix.mul(&vec![1.0; n], &mut b);
        let trial = GmresParams {
            max_iterations: TRIAL_ITERATIONS,
            ..it.params
        };
        let mut work = vec![0.0; work_len(n, trial)];
        let outcome = gmres(
            &it.matrix,
            &mut |z| it.ilut.solve(z),
            &b,
            &mut x,
            trial,
            &mut work,
        );
        outcome.converged.then_some(it)
    }

    /// B with its preconditioner, GMRES stopping at `params` (no trial).
    fn stopping(n: usize, entries: &[(usize, usize, f64)], params: GmresParams) -> Option<Self> {
        let mut matrix = SparseRows::from_entries(n, entries);
        let row_scale: Vec<f64> = (0..n)
            .map(|i| 1.0 / matrix.row(i).1.iter().fold(0.0f64, |m, v| m.max(v.abs())))
            .collect();
        if !row_scale.iter().all(|s| s.is_finite()) {
            return None;
        }
        matrix.scale_rows(&row_scale);
        let ilut = Ilut::factor(&matrix, ILUT);
        ilut.is_finite().then_some(Iterative {
            matrix,
            row_scale,
            ilut: Arc::new(ilut),
            embed: Vec::new(),
            params,
        })
    }

    /// The same without the unknowns where `kept` is false (their rows and columns), with the
    /// same preconditioner (struct doc).
    pub(crate) fn without(&self, kept: &[bool]) -> Self {
        let mut new_index = vec![u32::MAX; kept.len()];
        let kept_at = (0..kept.len()).filter(|&p| kept[p]);
        for (next, p) in kept_at.clone().enumerate() {
            new_index[p] = next as u32;
        }
        Iterative {
            matrix: self.matrix.restricted(kept, &new_index),
            row_scale: kept_at.clone().map(|p| self.row_scale[p]).collect(),
            ilut: Arc::clone(&self.ilut),
            embed: kept_at
                .map(|p| self.embed.get(p).copied().unwrap_or(p as u32))
                .collect(),
            params: self.params,
        }
    }

    /// The scratch of the preconditioner's block the unknowns are embedded in (none without
    /// an embedding).
    fn embedded_len(&self) -> usize {
        if self.embed.is_empty() {
            0
        } else {
            self.ilut.size()
        }
    }

    /// The scratch `solve` needs.
    pub(crate) fn work_len(&self) -> usize {
        let n = self.row_scale.len();
        n + self.embedded_len() + work_len(n, self.params)
    }

    /// Solve B x = b: x holds the initial guess and gets the solution; `work` is scratch of
    /// `work_len` entries. An error if the iteration does not converge.
    pub(crate) fn solve(&self, b: &[f64], x: &mut [f64], work: &mut [f64]) -> Result<Outcome> {
        let (scaled, rest) = work.split_at_mut(b.len());
        for ((s, &bi), &c) in scaled.iter_mut().zip(b).zip(&self.row_scale) {
            *s = bi * c;
        }
        let (full, rest) = rest.split_at_mut(self.embedded_len());
        let outcome = if self.embed.is_empty() {
            gmres(
                &self.matrix,
                &mut |z| self.ilut.solve(z),
                scaled,
                x,
                self.params,
                rest,
            )
        } else {
            let mut embedded_solve = |z: &mut [f64]| {
                full.fill(0.0);
                for (&e, &zi) in self.embed.iter().zip(z.iter()) {
                    full[e as usize] = zi;
                }
                self.ilut.solve(full);
                for (zi, &e) in z.iter_mut().zip(&self.embed) {
                    *zi = full[e as usize];
                }
            };
            gmres(
                &self.matrix,
                &mut embedded_solve,
                scaled,
                x,
                self.params,
                rest,
            )
        };
        if !outcome.converged {
            return Err(PeriError::input(
                "fpm",
                format!(
                    "the traction conditions of the massless boundary nodes did not converge \
                     (GMRES with ILUT: relative residual {:.1e} after {} iterations, {:.0e} \
                     wanted); their clouds may be degenerate: check fpm.cloud_size, or take \
                     fpm.boundary = \"fic\", which needs no traction solve",
                    outcome.residual, outcome.iterations, self.params.tol
                ),
            ));
        }
        Ok(outcome)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A non-symmetric chain with a long-range coupling per row (so that ILUT drops fill),
    /// diagonally dominant, with rows of order 1e9 (moduli over a spacing).
    fn chain(n: usize) -> Vec<(usize, usize, f64)> {
        let mut entries = Vec::new();
        for i in 0..n {
            entries.push((i, i, 4e9));
            entries.push((i, (i * 7 + 3) % n, 0.3e9));
            if i > 0 {
                entries.push((i, i - 1, -1.3e9));
            }
            if i + 1 < n {
                entries.push((i, i + 1, -2.1e9));
            }
        }
        entries
    }

    #[test]
    fn the_iterative_solve_matches_the_banded_lu() {
        let n = 500;
        let entries = chain(n);
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.1).cos()).collect();
        let it = Iterative::new(n, &entries).unwrap();
        let mut x = vec![0.0; n];
        let mut work = vec![0.0; it.work_len()];
        let outcome = it.solve(&b, &mut x, &mut work).unwrap();
        assert!(outcome.converged && outcome.residual <= GMRES.tol);
        let mut y = b.clone();
        BandedLu::factor(n, &entries)
            .unwrap()
            .solve(&mut y, &mut Vec::new());
        // cond of the chain <= (4 + 3.7) / (4 - 3.7) ~ 26: 26 GMRES.tol at most, relative.
        let scale = y.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(x
            .iter()
            .zip(&y)
            .all(|(a, b)| (a - b).abs() <= 30.0 * GMRES.tol * scale));
    }

    #[test]
    fn without_some_unknowns_the_old_preconditioner_still_solves_the_smaller_block() {
        // Drop every 7th unknown (72 of 500), then every 5th of the rest: the reduced block is
        // the chain's rows and columns at the others. Its solve with the first factor
        // embedded must match the banded LU of the reduced entries, within the iterations of
        // a fresh factor plus the rank of the change (measured 15 against 4: this chain's
        // long-range couplings spread it); and the two releases must give the solver one
        // release of their union gives, bit for bit (what a restart does).
        let n = 500;
        let entries = chain(n);
        let first: Vec<bool> = (0..n).map(|i| i % 7 != 3).collect();
        let kept: Vec<bool> = (0..n).map(|i| first[i] && i % 5 != 1).collect();
        let index: Vec<usize> = (0..n)
            .scan(0, |next, i| {
                let p = *next;
                *next += kept[i] as usize;
                Some(p)
            })
            .collect();
        let m = kept.iter().filter(|&&k| k).count();
        let reduced: Vec<(usize, usize, f64)> = (entries.iter())
            .filter(|&&(r, c, _)| kept[r] && kept[c])
            .map(|&(r, c, v)| (index[r], index[c], v))
            .collect();
        let it = Iterative::new(n, &entries).unwrap();
        let second: Vec<bool> = (0..n).filter(|&i| first[i]).map(|i| kept[i]).collect();
        let twice = it.without(&first).without(&second);
        let once = it.without(&kept);
        assert_eq!(twice.embed, once.embed);
        let b: Vec<f64> = (0..m).map(|i| (i as f64 * 0.1).sin()).collect();
        let solve = |it: &Iterative| {
            let mut x = vec![0.0; m];
            let mut work = vec![0.0; it.work_len()];
            let outcome = it.solve(&b, &mut x, &mut work).unwrap();
            (x, outcome)
        };
        let ((x, embedded), (x_once, _)) = (solve(&twice), solve(&once));
        assert!(x
            .iter()
            .zip(&x_once)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        let (_, fresh) = solve(&Iterative::new(m, &reduced).unwrap());
        let mut z = b.clone();
        BandedLu::factor(m, &reduced)
            .unwrap()
            .solve(&mut z, &mut Vec::new());
        let scale = z.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        assert!(x
            .iter()
            .zip(&z)
            .all(|(a, b)| (a - b).abs() <= 30.0 * GMRES.tol * scale));
        assert!(
            embedded.iterations <= fresh.iterations + (n - m),
            "{embedded:?} against a fresh factor's {fresh:?}"
        );
    }

    #[test]
    fn a_solve_that_does_not_converge_is_an_error_naming_fpm() {
        let n = 500;
        let one_step = GmresParams {
            max_iterations: 1,
            ..GMRES
        };
        let it = Iterative::stopping(n, &chain(n), one_step).unwrap();
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.1).cos()).collect();
        let mut work = vec![0.0; it.work_len()];
        let e = it
            .solve(&b, &mut vec![0.0; n], &mut work)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("fpm:") && e.contains("did not converge") && e.contains("fic"),
            "{e}"
        );
    }

    #[test]
    fn where_the_preconditioner_fails_the_banded_lu_solves() {
        // A cyclic shift has no diagonal: ILUT's zero-pivot stand-ins overflow, the banded LU
        // pivots. Its solution is b shifted.
        let n = 100;
        let shift: Vec<(usize, usize, f64)> = (0..n).map(|i| (i, (i + 1) % n, 1.0)).collect();
        assert!(Iterative::new(n, &shift).is_none());
        let solver = BlockSolver::new(n, &shift, TractionSolver::Iterative).unwrap();
        assert_eq!(solver.method(), TractionSolver::Banded);
        let BlockSolver::Banded(lu) = solver else {
            unreachable!()
        };
        let b: Vec<f64> = (0..n).map(|i| i as f64).collect();
        let mut x = b.clone();
        lu.solve(&mut x, &mut Vec::new());
        assert!((0..n).all(|i| x[(i + 1) % n] == b[i]));
    }

    #[test]
    fn an_empty_row_is_singular() {
        assert!(Iterative::new(3, &[(0, 0, 1.0), (2, 2, 1.0)]).is_none());
    }

    #[test]
    fn narrow_bands_take_the_banded_lu() {
        assert_eq!(
            TractionSolver::for_band(BANDED_MAX_BAND),
            TractionSolver::Banded
        );
        assert_eq!(
            TractionSolver::for_band(BANDED_MAX_BAND + 1),
            TractionSolver::Iterative
        );
    }
}
