//! A sparse square matrix by rows and its incomplete LU factorisation with threshold dropping,
//! ILUT(p, tau) (Saad, "Iterative Methods for Sparse Linear Systems", 2nd ed., SIAM 2003,
//! sec. 10.4, Algorithm 10.6): the preconditioner of the iterative traction solve
//! (`fpm::gmres`). Row i of the factors is row i of A eliminated by the rows of U above it, where
//! a multiplier or an entry below tau ||a_i|| is dropped and only the p largest entries of each
//! of L and U are kept: the fill stays bounded however wide the matrix's band is, which is what
//! makes it cheap on the 3D traction systems whose band makes a banded LU cost minutes.
//! Everything runs serially in a fixed order: the same bits on any number of threads.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// An n x n sparse matrix, row by row (CSR), with ascending columns in each row.
#[derive(Debug, Clone, Default)]
pub struct SparseRows {
    n: usize,
    ptr: Vec<usize>,
    col: Vec<u32>,
    val: Vec<f64>,
}

impl SparseRows {
    /// The n x n matrix of the (row, column, value) entries (duplicates add up).
    pub fn from_entries(n: usize, entries: &[(usize, usize, f64)]) -> Self {
        let mut sorted: Vec<(usize, usize, f64)> = entries.to_vec();
        sorted.sort_by_key(|&(r, c, _)| (r, c));
        let mut ptr = vec![0; n + 1];
        let (mut col, mut val) = (Vec::new(), Vec::new());
        for (k, &(r, c, v)) in sorted.iter().enumerate() {
            if k > 0 && sorted[k - 1].0 == r && sorted[k - 1].1 == c {
                *val.last_mut().expect("a previous entry") += v;
            } else {
                ptr[r + 1] += 1;
                col.push(c as u32);
                val.push(v);
            }
        }
        for r in 0..n {
            ptr[r + 1] += ptr[r];
        }
        SparseRows { n, ptr, col, val }
    }

    pub fn size(&self) -> usize {
        self.n
    }

    /// The rows and columns where `kept` is true, in their order (`new_index`: each kept
    /// index's position among them, u32::MAX elsewhere), without sorting anew.
    pub fn restricted(&self, kept: &[bool], new_index: &[u32]) -> Self {
        let mut out = SparseRows {
            n: 0,
            ptr: vec![0],
            ..Default::default()
        };
        for i in (0..self.n).filter(|&i| kept[i]) {
            let (cols, vals) = self.row(i);
            for (&j, &v) in cols.iter().zip(vals) {
                if kept[j as usize] {
                    out.col.push(new_index[j as usize]);
                    out.val.push(v);
                }
            }
            out.ptr.push(out.col.len());
            out.n += 1;
        }
        out
    }

    /// Entries stored.
    pub fn nonzeros(&self) -> usize {
        self.val.len()
    }

    /// The columns and values of row i.
    pub fn row(&self, i: usize) -> (&[u32], &[f64]) {
        let (a, b) = (self.ptr[i], self.ptr[i + 1]);
        (&self.col[a..b], &self.val[a..b])
    }

    /// Row i times s[i], for every row.
    pub fn scale_rows(&mut self, s: &[f64]) {
        for (i, &si) in s.iter().enumerate() {
            for v in &mut self.val[self.ptr[i]..self.ptr[i + 1]] {
                *v *= si;
            }
        }
    }

    /// y = A x.
    pub fn mul(&self, x: &[f64], y: &mut [f64]) {
        for (i, yi) in y.iter_mut().enumerate() {
            let (cols, vals) = self.row(i);
            *yi = row_dot(cols, vals, x, |t| t).0;
        }
    }

    /// The residual r = b - A x and, per row, the magnitude |b_i| + sum_j |a_ij x_j| that
    /// bounds the rounding of its evaluation (Higham, "Accuracy and Stability of Numerical
    /// Algorithms", 2nd ed., 2002, sec. 3.1: gamma_m times it for m terms).
    pub fn residual(&self, b: &[f64], x: &[f64], r: &mut [f64], size: &mut [f64]) {
        for i in 0..self.n {
            let (cols, vals) = self.row(i);
            let (ax, magnitude) = row_dot(cols, vals, x, f64::abs);
            r[i] = b[i] - ax;
            size[i] = b[i].abs() + magnitude;
        }
    }

    /// Most entries in a row.
    pub fn widest_row(&self) -> usize {
        self.ptr.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0)
    }
}

/// sum_j a_j x[col_j] over a row, and sum_j g(a_j x[col_j]): four partial sums each, so that
/// the gathers and multiply-adds of a row overlap instead of waiting on one accumulator.
#[inline(always)]
fn row_dot(cols: &[u32], vals: &[f64], x: &[f64], g: impl Fn(f64) -> f64) -> (f64, f64) {
    let (mut s, mut m) = ([0.0; 4], [0.0; 4]);
    let (cc, vc) = (cols.chunks_exact(4), vals.chunks_exact(4));
    let (cr, vr) = (cc.remainder(), vc.remainder());
    for (c, v) in cc.zip(vc) {
        for k in 0..4 {
            let t = v[k] * x[c[k] as usize];
            s[k] += t;
            m[k] += g(t);
        }
    }
    for (k, (&c, &v)) in cr.iter().zip(vr).enumerate() {
        let t = v * x[c as usize];
        s[k] += t;
        m[k] += g(t);
    }
    ((s[0] + s[1]) + (s[2] + s[3]), (m[0] + m[1]) + (m[2] + m[3]))
}

/// The ILUT factors L U ~ A: L unit lower triangular (its strictly lower part stored), U upper
/// triangular (its strictly upper part stored, and 1 / U_ii).
#[derive(Debug, Clone)]
pub struct Ilut {
    lower: SparseRows,
    upper: SparseRows,
    inv_diag: Vec<f64>,
}

/// The parameters of ILUT(p, tau).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IlutParams {
    /// Entries kept per row in each of L and U (besides the diagonal).
    pub fill: usize,
    /// Multipliers and entries below drop ||a_i||_2 are dropped in row i.
    pub drop: f64,
}

/// The working row of the elimination: dense values over all columns, the columns it holds,
/// and the columns left of the diagonal still to eliminate, smallest first (eliminations fill
/// in columns right of the one eliminated, so the order must be kept as they arrive).
struct WorkRow {
    value: Vec<f64>,
    held: Vec<bool>,
    cols: Vec<u32>,
    pending: BinaryHeap<Reverse<u32>>,
}

impl WorkRow {
    fn new(n: usize) -> Self {
        WorkRow {
            value: vec![0.0; n],
            held: vec![false; n],
            cols: Vec::new(),
            pending: BinaryHeap::new(),
        }
    }

    /// Add v at column j of the row being eliminated, row i.
    fn add(&mut self, i: usize, j: u32, v: f64) {
        let ju = j as usize;
        if !self.held[ju] {
            self.held[ju] = true;
            self.cols.push(j);
            if ju < i {
                self.pending.push(Reverse(j));
            }
        }
        self.value[ju] += v;
    }

    /// Empty it again (only the columns it held are touched).
    fn clear(&mut self) {
        for &j in &self.cols {
            self.value[j as usize] = 0.0;
            self.held[j as usize] = false;
        }
        self.cols.clear();
    }
}

impl Ilut {
    /// ILUT(p, tau) of `a` (Saad 2003, Algorithm 10.6), row by row: row i of A eliminated by
    /// the rows of U above (`eliminate`), then cut to the rows of L and U (`store`).
    pub fn factor(a: &SparseRows, params: IlutParams) -> Self {
        let n = a.size();
        let empty = SparseRows {
            n,
            ptr: vec![0],
            ..Default::default()
        };
        let mut f = Ilut {
            lower: empty.clone(),
            upper: empty,
            inv_diag: vec![0.0; n],
        };
        let (mut w, mut kept) = (WorkRow::new(n), Vec::new());
        for i in 0..n {
            let (cols, vals) = a.row(i);
            let tau = params.drop * vals.iter().map(|v| v * v).sum::<f64>().sqrt();
            for (&j, &v) in cols.iter().zip(vals) {
                w.add(i, j, v);
            }
            f.eliminate(&mut w, i, tau);
            f.store(&w, i, tau, params.fill, &mut kept);
            w.clear();
        }
        f
    }

    /// Eliminate the working row's entries left of the diagonal with the rows of U above, in
    /// increasing order, dropping the multipliers below tau.
    fn eliminate(&self, w: &mut WorkRow, i: usize, tau: f64) {
        while let Some(Reverse(k)) = w.pending.pop() {
            let k = k as usize;
            let l = w.value[k] * self.inv_diag[k];
            if l.abs() < tau {
                w.value[k] = 0.0;
                continue;
            }
            w.value[k] = l;
            let (ucols, uvals) = self.upper.row(k);
            for (&j, &u) in ucols.iter().zip(uvals) {
                w.add(i, j, -l * u);
            }
        }
    }

    /// Row i of L and U from the eliminated working row: entries below tau dropped, the `fill`
    /// largest of each part kept. A pivot that the elimination leaves at exactly zero becomes
    /// tau: the factors stay finite, and the Krylov iteration corrects what that costs.
    fn store(&mut self, w: &WorkRow, i: usize, tau: f64, fill: usize, kept: &mut Vec<(u32, f64)>) {
        let diag = w.value[i];
        self.inv_diag[i] = 1.0
            / if diag != 0.0 {
                diag
            } else {
                tau.max(f64::MIN_POSITIVE)
            };
        for (below, factor) in [(true, &mut self.lower), (false, &mut self.upper)] {
            kept.clear();
            kept.extend(
                (w.cols.iter())
                    .filter(|&&j| {
                        if below {
                            (j as usize) < i
                        } else {
                            j as usize > i
                        }
                    })
                    .map(|&j| (j, w.value[j as usize]))
                    .filter(|&(_, v)| v.abs() >= tau && v != 0.0),
            );
            keep_largest(kept, fill);
            factor.col.extend(kept.iter().map(|&(j, _)| j));
            factor.val.extend(kept.iter().map(|&(_, v)| v));
            factor.ptr.push(factor.col.len());
        }
    }

    /// x = (L U)^-1 x: forward substitution with L, backward with U, row by row.
    pub fn solve(&self, x: &mut [f64]) {
        for i in 0..x.len() {
            let (cols, vals) = self.lower.row(i);
            x[i] -= row_dot(cols, vals, x, |_| 0.0).0;
        }
        for i in (0..x.len()).rev() {
            let (cols, vals) = self.upper.row(i);
            x[i] = (x[i] - row_dot(cols, vals, x, |_| 0.0).0) * self.inv_diag[i];
        }
    }

    /// Whether every entry of the factors is finite (a zero pivot's stand-in can make the
    /// eliminations after it overflow).
    pub fn is_finite(&self) -> bool {
        (self.lower.val.iter())
            .chain(&self.upper.val)
            .chain(&self.inv_diag)
            .all(|v| v.is_finite())
    }

    /// The size of the matrix factored.
    pub fn size(&self) -> usize {
        self.inv_diag.len()
    }

    /// Entries stored in L and U, their diagonals included.
    pub fn nonzeros(&self) -> usize {
        self.lower.nonzeros() + self.upper.nonzeros() + self.inv_diag.len()
    }
}

/// The `fill` entries of largest modulus of `row` (ties to the smaller column, so that the
/// choice does not depend on the order they came in), left in ascending columns.
fn keep_largest(row: &mut Vec<(u32, f64)>, fill: usize) {
    let larger =
        |a: &(u32, f64), b: &(u32, f64)| b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0));
    if row.len() > fill {
        if fill > 0 {
            row.select_nth_unstable_by(fill - 1, larger);
        }
        row.truncate(fill);
    }
    row.sort_unstable_by_key(|&(j, _)| j);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scrambled sparse matrix of n rows, each with the diagonal and `per_row` other entries.
    fn random_matrix(
        n: usize,
        per_row: usize,
        diagonal: f64,
        seed: u64,
    ) -> Vec<(usize, usize, f64)> {
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut entries = Vec::new();
        for i in 0..n {
            entries.push((i, i, diagonal * (1.0 + rnd())));
            for _ in 0..per_row {
                let j = (rnd() * n as f64) as usize % n;
                entries.push((i, j, rnd() - 0.5));
            }
        }
        entries
    }

    fn dense(n: usize, entries: &[(usize, usize, f64)]) -> nalgebra::DMatrix<f64> {
        let mut a = nalgebra::DMatrix::zeros(n, n);
        for &(i, j, v) in entries {
            a[(i, j)] += v;
        }
        a
    }

    #[test]
    fn without_dropping_it_is_the_exact_lu() {
        // fill = n and drop = 0 keep every entry: L U = A to round-off, so the solve inverts A.
        let n = 40;
        let entries = random_matrix(n, 4, 3.0, 11);
        let a = SparseRows::from_entries(n, &entries);
        let ilu = Ilut::factor(&a, IlutParams { fill: n, drop: 0.0 });
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut x = b.clone();
        ilu.solve(&mut x);
        let mut ax = vec![0.0; n];
        a.mul(&x, &mut ax);
        // A diagonally dominant matrix of condition ~10: the residual of an exact LU is a few
        // eps relative.
        for i in 0..n {
            assert!((ax[i] - b[i]).abs() < 1e-13, "{i}: {} vs {}", ax[i], b[i]);
        }
        let x_dense = dense(n, &entries)
            .lu()
            .solve(&nalgebra::DVector::from_vec(b))
            .unwrap();
        for i in 0..n {
            assert!((x[i] - x_dense[i]).abs() < 1e-13);
        }
    }

    #[test]
    fn the_fill_per_row_is_bounded() {
        let n = 200;
        let a = SparseRows::from_entries(n, &random_matrix(n, 8, 3.0, 5));
        for fill in [0, 2, 5] {
            let ilu = Ilut::factor(&a, IlutParams { fill, drop: 1e-4 });
            for i in 0..n {
                assert!(ilu.lower.row(i).0.len() <= fill && ilu.upper.row(i).0.len() <= fill);
            }
        }
    }

    #[test]
    fn duplicates_add_up_and_rows_scale() {
        let mut a =
            SparseRows::from_entries(2, &[(0, 1, 1.0), (0, 0, 2.0), (0, 1, 0.5), (1, 1, 4.0)]);
        assert_eq!(a.row(0), (&[0u32, 1][..], &[2.0, 1.5][..]));
        a.scale_rows(&[0.5, 0.25]);
        let mut y = [0.0; 2];
        a.mul(&[1.0, 2.0], &mut y);
        assert_eq!(y, [2.5, 2.0]);
    }
}
