//! A banded LU with partial pivoting (the scheme of LAPACK's gbtrf/gbtrs) after a reverse
//! Cuthill-McKee ordering, for the boundary traction system of the FPM: its unknowns are the
//! boundary dofs, each coupled to the few boundary nodes in its cloud, so after RCM the band is
//! narrow (7 either side on the benchmark's grids) and a solve costs O(n * band) instead of the
//! O(n^2) of a dense LU. The solve runs every time step and is a chain from unknown to unknown:
//! with bands up to 7 it keeps the unknowns a row updates in registers (`solve_in_window`).

use rayon::prelude::*;
use std::collections::VecDeque;

/// Unknowns the register window of the solve holds: bands up to 7 either side (the FPM
/// traction systems of regular grids have 7); wider ones take the loop over memory.
const WINDOW: usize = 8;

/// x - l * y, fused where the CPU has FMA (the build targets the host, Cargo config).
#[inline(always)]
fn fms(x: f64, l: f64, y: f64) -> f64 {
    if cfg!(target_feature = "fma") {
        (-l).mul_add(y, x)
    } else {
        x - l * y
    }
}

#[derive(Debug, Clone)]
pub struct BandedLu {
    n: usize,
    /// Stride of the stored factors: at least the widths of L below and U above the diagonal
    /// that they use (U can grow to ku + kl with row interchanges; without them it keeps the
    /// matrix's band), rounded up to a window of the solve.
    w: usize,
    /// Whether the solve runs in the register window (w == WINDOW then).
    windowed: bool,
    /// New position of each original index, and the reverse.
    new_of: Vec<usize>,
    old_of: Vec<usize>,
    piv: Vec<usize>,
    /// The factors again, laid out for the solve (it runs every time step): the multipliers
    /// of column k at lower[k * w..], column i of U above the diagonal, each entry divided by
    /// its row's diagonal, at upper[i * w..] (nearest row first), and 1 / U_ii. Both
    /// substitutions then run column by column, whose updates are independent (a row-wise dot
    /// product would chain every multiply-add).
    lower: Vec<f64>,
    upper: Vec<f64>,
    inv_diag: Vec<f64>,
    /// The matrix itself, row by row in the solve's order as (column, value), and the widest
    /// distance of an entry from the diagonal (`solution_magnitudes` checks solutions with it).
    matrix_ptr: Vec<usize>,
    matrix: Vec<(usize, f64)>,
    band: usize,
}

/// Reverse Cuthill-McKee order of the symmetric pattern of `entries` (n x n).
fn rcm(n: usize, entries: &[(usize, usize, f64)]) -> Vec<usize> {
    let mut adj = vec![Vec::new(); n];
    for &(i, j, _) in entries {
        if i != j {
            adj[i].push(j);
            adj[j].push(i);
        }
    }
    for a in adj.iter_mut() {
        a.sort_unstable();
        a.dedup();
    }
    let mut order = Vec::with_capacity(n);
    let mut seen = vec![false; n];
    let mut by_degree: Vec<usize> = (0..n).collect();
    by_degree.sort_by_key(|&i| (adj[i].len(), i));
    for &start in &by_degree {
        if seen[start] {
            continue;
        }
        let mut queue = VecDeque::from([start]);
        seen[start] = true;
        while let Some(i) = queue.pop_front() {
            order.push(i);
            let mut next: Vec<usize> = adj[i].iter().copied().filter(|&j| !seen[j]).collect();
            next.sort_by_key(|&j| (adj[j].len(), j));
            for j in next {
                seen[j] = true;
                queue.push_back(j);
            }
        }
    }
    order.reverse();
    order
}

/// The band of the n x n matrix of `entries` (the widest distance of an entry from the
/// diagonal, either side) in the reverse Cuthill-McKee order that `BandedLu::factor` takes:
/// what its factorisation and solves cost follows from it.
pub fn band_after_rcm(n: usize, entries: &[(usize, usize, f64)]) -> usize {
    let mut new_of = vec![0; n];
    for (p, o) in rcm(n, entries).into_iter().enumerate() {
        new_of[o] = p;
    }
    entries
        .iter()
        .map(|&(i, j, _)| new_of[i].abs_diff(new_of[j]))
        .max()
        .unwrap_or(0)
}

impl BandedLu {
    /// Factor the n x n matrix given by (row, col, value) entries (duplicates add up); None if
    /// it is singular.
    pub fn factor(n: usize, entries: &[(usize, usize, f64)]) -> Option<Self> {
        let old_of = rcm(n, entries);
        let mut new_of = vec![0; n];
        for (p, &o) in old_of.iter().enumerate() {
            new_of[o] = p;
        }
        let (mut kl, mut ku) = (0usize, 0usize);
        for &(i, j, _) in entries {
            let (r, c) = (new_of[i], new_of[j]);
            if r > c {
                kl = kl.max(r - c);
            } else {
                ku = ku.max(c - r);
            }
        }
        let (kl0, ku0) = (kl, ku);
        let ur = ku + kl;
        let w = kl + ur + 1;
        // Row r holds columns r - kl ..= r + ur at offsets 0 ..= kl + ur.
        let mut ab = vec![0.0; n * w];
        for &(i, j, v) in entries {
            let (r, c) = (new_of[i], new_of[j]);
            ab[r * w + (c + kl - r)] += v;
        }
        let at = |r: usize, c: usize| r * w + (c + kl - r);
        let mut piv = vec![0; n];
        for k in 0..n {
            let last = (k + kl).min(n - 1);
            let p = (k..=last)
                .max_by(|&a, &b| ab[at(a, k)].abs().total_cmp(&ab[at(b, k)].abs()))
                .unwrap();
            if ab[at(p, k)] == 0.0 || !ab[at(p, k)].is_finite() {
                return None;
            }
            piv[k] = p;
            let cmax = (k + ur).min(n - 1);
            if p != k {
                for c in k..=cmax {
                    ab.swap(at(k, c), at(p, c));
                }
            }
            let d = ab[at(k, k)];
            for r in k + 1..=last {
                let l = ab[at(r, k)] / d;
                ab[at(r, k)] = l; // the multiplier takes the eliminated entry's place
                if l != 0.0 {
                    for c in k + 1..=cmax {
                        ab[at(r, c)] -= l * ab[at(k, c)];
                    }
                }
            }
        }
        // The widths the factors really use: without row interchanges U keeps the matrix's
        // upper band instead of kl + ku, which halves the back substitution.
        let mut lw = 0;
        let mut uw = 0;
        for k in 0..n {
            for r in k + 1..=(k + kl).min(n - 1) {
                if ab[at(r, k)] != 0.0 {
                    lw = lw.max(r - k);
                }
            }
            for c in k + 1..=(k + ur).min(n - 1) {
                if ab[at(k, c)] != 0.0 {
                    uw = uw.max(c - k);
                }
            }
        }
        let (kl, ur) = (lw, uw);
        // Windows of 4, 8 or 16 keep the substitutions in registers (solve_in_window); wider
        // bands take the loop over memory.
        // The window holds the unknown of the row and the WINDOW - 1 it may update.
        let windowed = kl.max(ur) < WINDOW;
        let window = if windowed { WINDOW } else { kl.max(ur) };
        let rows = n.div_ceil(window) * window;
        let mut lower = vec![0.0; rows * window];
        let mut upper = vec![0.0; rows * window];
        let mut inv_diag = vec![0.0; n];
        piv.resize(rows, 0);
        for (k, p) in piv.iter_mut().enumerate().skip(n) {
            *p = k;
        }
        for k in 0..n {
            inv_diag[k] = 1.0 / ab[at(k, k)];
        }
        for k in 0..n {
            for r in k + 1..=(k + kl).min(n - 1) {
                lower[k * window + (r - k - 1)] = ab[at(r, k)];
            }
            // U scaled to a unit diagonal (row r divided by U_rr): the back substitution then
            // chains one multiply-add per row instead of a multiply-add and a multiply.
            for r in k.saturating_sub(ur)..k {
                upper[k * window + (k - 1 - r)] = ab[at(r, k)] * inv_diag[r];
            }
        }

        let mut matrix_ptr = vec![0; n + 1];
        for &(i, _, _) in entries {
            matrix_ptr[new_of[i] + 1] += 1;
        }
        for r in 0..n {
            matrix_ptr[r + 1] += matrix_ptr[r];
        }
        let mut fill = matrix_ptr.clone();
        let mut matrix = vec![(0, 0.0); entries.len()];
        for &(i, j, v) in entries {
            let r = new_of[i];
            matrix[fill[r]] = (new_of[j], v);
            fill[r] += 1;
        }
        Some(BandedLu {
            n,
            matrix_ptr,
            matrix,
            band: kl0.max(ku0),
            w: window,
            windowed,
            new_of,
            old_of,
            piv,
            lower,
            upper,
            inv_diag,
        })
    }

    /// Solve A x = b in place (`b` in the original order); `work` is scratch.
    pub fn solve(&self, b: &mut [f64], work: &mut Vec<f64>) {
        let x = self.solve_in_order(b, work);
        for (o, v) in b.iter_mut().enumerate() {
            *v = x[self.new_of[o]];
        }
    }

    /// Solve A x = b (`b` in the original order) and return x in the solve's order: entry p
    /// is unknown `order()[p]`. `work` is scratch and holds the result.
    pub fn solve_in_order<'w>(&self, b: &[f64], work: &'w mut Vec<f64>) -> &'w [f64] {
        let n = self.n;
        assert!(b.len() == n);
        // x[pad + i] holds unknown i, with zeros either side: the windows read up to w past
        // both ends and run to a multiple of w, where the factors hold zeros.
        let pad = self.w;
        work.clear();
        work.resize(self.rows() + 2 * pad, 0.0);
        for (i, &o) in self.old_of.iter().enumerate() {
            work[pad + i] = b[o];
        }
        if self.windowed {
            self.solve_in_window(work);
        } else {
            self.solve_in_memory(work);
        }
        &work[pad..pad + n]
    }

    /// The original index of each unknown in the solve's order.
    pub fn order(&self) -> &[usize] {
        &self.old_of
    }

    /// Rows of the stored factors: n rounded up to the window (zero rows beyond n).
    fn rows(&self) -> usize {
        self.n.div_ceil(self.w) * self.w
    }

    /// Both substitutions with the 8 unknowns that a row may update (itself and 7 more) held in
    /// registers: eight variables whose roles rotate from row to row, unrolled eight rows at a
    /// time. Each row then costs one multiply-add of latency on the chain from unknown to
    /// unknown, instead of a store and a reload (an array indexed by the row, or one vector
    /// shifted each row, goes through memory). A row interchange writes the window back, swaps
    /// in memory and reloads it (a handful per factorisation).
    fn solve_in_window(&self, x: &mut [f64]) {
        const W: usize = WINDOW;
        let (rows, pad) = (self.rows(), W);
        // One row of a substitution: $x0 is unknown $k (final), $x1.. the next ones in the
        // direction of the sweep, $f the factor column, $next the unknown W rows on.
        macro_rules! row {
            ($k:expr, $f:expr, $next:expr, $x0:ident $(, $xs:ident)*) => {{
                let (k, f) = ($k, $f);
                x[pad + k] = $x0;
                let mut d = 0;
                $(
                    $xs = fms($xs, f[d], $x0);
                    d += 1;
                )*
                let _ = d;
                $x0 = x[$next];
            }};
        }
        // Rows j, j + 1, .. of the list, the variables' roles rotating by one each row (the
        // caller names them: macro hygiene).
        macro_rules! rotating_rows {
            ($at:expr, $f:expr, $next:expr; $x0:ident $($xs:ident)*; $j:tt $($js:tt)*) => {
                row!($at($j), $f($at($j)), $next($at($j)), $x0 $(, $xs)*);
                rotating_rows!($at, $f, $next; $($xs)* $x0; $($js)*);
            };
            ($at:expr, $f:expr, $next:expr; $($xs:ident)*;) => {};
        }
        let load = |x: &[f64], at: [usize; W]| at.map(|i| x[i]);
        // Forward, L y = P b. Rows with an interchange go through memory.
        let [mut a, mut b, mut c, mut d, mut e, mut g, mut h, mut p] =
            load(x, std::array::from_fn(|j| pad + j));
        let lower = |k: usize| -> &[f64] { &self.lower[k * W..k * W + W - 1] };
        let mut block = 0;
        while block < rows {
            if self.piv[block..block + W]
                .iter()
                .enumerate()
                .any(|(j, &q)| q != block + j)
            {
                for (j, v) in [a, b, c, d, e, g, h, p].into_iter().enumerate() {
                    x[pad + block + j] = v;
                }
                for k in block..block + W {
                    x.swap(pad + k, pad + self.piv[k]);
                    let xk = x[pad + k];
                    for (j, &l) in lower(k).iter().enumerate() {
                        x[pad + k + 1 + j] = fms(x[pad + k + 1 + j], l, xk);
                    }
                }
                [a, b, c, d, e, g, h, p] = load(x, std::array::from_fn(|j| pad + block + W + j));
            } else {
                let at = |j: usize| block + j;
                rotating_rows!(at, lower, |k: usize| pad + k + W; a b c d e g h p; 0 1 2 3 4 5 6 7);
            }
            block += W;
        }
        // Backward, U x = y with U of unit diagonal, so y first takes 1 / U_ii; rows counted
        // from the end.
        for (xi, inv) in x[pad..pad + self.n].iter_mut().zip(&self.inv_diag) {
            *xi *= inv;
        }
        let [mut a, mut b, mut c, mut d, mut e, mut g, mut h, mut p] =
            load(x, std::array::from_fn(|j| pad + rows - 1 - j));
        let upper = |i: usize| -> &[f64] { &self.upper[i * W..i * W + W - 1] };
        let mut block = 0;
        while block < rows {
            let at = |j: usize| rows - 1 - (block + j);
            // Unknown i - W, or a zero of the front padding.
            rotating_rows!(at, upper, |i: usize| pad + i - W; a b c d e g h p; 0 1 2 3 4 5 6 7);
            block += W;
        }
    }

    /// The same substitutions over memory, for bands wider than 16.
    fn solve_in_memory(&self, x: &mut [f64]) {
        let (n, w, pad) = (self.n, self.w, self.w);
        for k in 0..n {
            let p = self.piv[k];
            if p != k {
                x.swap(pad + k, pad + p);
            }
            let xk = x[pad + k];
            for d in 0..w {
                x[pad + k + 1 + d] = fms(x[pad + k + 1 + d], self.lower[k * w + d], xk);
            }
        }
        for (xi, inv) in x[pad..pad + n].iter_mut().zip(&self.inv_diag) {
            *xi *= inv;
        }
        for i in (0..n).rev() {
            let xi = x[pad + i];
            for d in 0..w {
                x[pad + i - 1 - d] = fms(x[pad + i - 1 - d], self.upper[i * w + d], xi);
            }
        }
    }

    /// Upper bounds of sum_j |A^-1 c_j| (in the original order) for the sparse columns c_j of
    /// (index, value) entries: the row sums of |A^-1 C|. Each column's solution decays away
    /// from the column's entries, so an approximate solution x~_j from the substitutions
    /// truncated to `reach` positions around them (`truncated_solve`) costs O(reach band)
    /// instead of O(n band); the exact one is x~_j + A^-1 r_j for its residual r_j = c_j - A
    /// x~_j, so sum_j |A^-1 c_j| <= sum_j |x~_j| + `magnitude_bound`(sum_j |r_j|) (the bound is
    /// linear in its argument), with the rounding of each residual added to it (Higham,
    /// "Accuracy and Stability of Numerical Algorithms", 2nd ed., 2002, sec. 3.1: gamma_m
    /// |a| |x| for a sum of m products). The columns go in a fixed number of chunks whose sums
    /// add up in order, so the result does not depend on the number of threads.
    pub fn solution_magnitudes(&self, columns: &[Vec<(usize, f64)>]) -> Vec<f64> {
        // Three band widths either side: on the FPM traction systems of grids the bound is
        // then within 1e-4 of the one from full solves. Where the truncation leaves residuals
        // that the loose `magnitude_bound` blows up, the solves run over every position.
        let (solved, tail) = self.magnitudes_within(columns, 3 * self.w);
        let (solved, tail) = if (0..self.n).any(|p| !(tail[p] <= 1e-3 * solved[p])) {
            self.magnitudes_within(columns, self.n)
        } else {
            (solved, tail)
        };
        (0..self.n)
            .map(|o| solved[self.new_of[o]] + tail[self.new_of[o]])
            .collect()
    }

    /// sum_j |x~_j| and `magnitude_bound`(sum_j |r_j|) of `solution_magnitudes` for solves
    /// truncated to `reach` positions (solve order).
    fn magnitudes_within(
        &self,
        columns: &[Vec<(usize, f64)>],
        reach: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let n = self.n;
        let chunk = columns.len().div_ceil(64).max(16);
        let partial: Vec<[Vec<f64>; 2]> = columns
            .par_chunks(chunk)
            .map(|group| {
                let mut sums = [vec![0.0; n], vec![0.0; n]];
                let (mut x, mut c) = (vec![0.0; n], vec![0.0; n]);
                for column in group {
                    self.truncated_solve(column, reach, &mut x, &mut c, &mut sums);
                }
                sums
            })
            .collect();
        let [mut solved, mut residual] = [vec![0.0; n], vec![0.0; n]];
        for [s, r] in &partial {
            for p in 0..n {
                solved[p] += s[p];
                residual[p] += r[p];
            }
        }
        let tail = self.magnitude_bound(&residual);
        (solved, tail)
    }

    /// For one column of `solution_magnitudes`: the substitutions of `solve_in_memory` over the
    /// positions within `reach` of the column's entries only (the rest of x~ taken as 0); adds
    /// |x~| to sums[0] and a bound of |c - A x~| to sums[1] (solve order). `x` and `c` are
    /// zero scratch of n entries, left zero.
    fn truncated_solve(
        &self,
        column: &[(usize, f64)],
        reach: usize,
        x: &mut [f64],
        c: &mut [f64],
        sums: &mut [Vec<f64>; 2],
    ) {
        let (n, w) = (self.n, self.w);
        for &(i, v) in column {
            c[self.new_of[i]] += v;
        }
        let (first, last) = column.iter().fold((n, 0), |(a, b), &(i, _)| {
            (a.min(self.new_of[i]), b.max(self.new_of[i]))
        });
        // Rows before first - kl hold zeros through the forward sweep: it starts at lo exactly.
        let (lo, hi) = (first.saturating_sub(reach), (last + reach + 1).min(n));
        x[lo..hi].copy_from_slice(&c[lo..hi]);
        for k in lo..hi {
            let p = self.piv[k];
            if p >= hi {
                x[k] = 0.0;
            } else {
                x.swap(k, p);
            }
            let xk = x[k];
            for d in 0..w.min(hi - k - 1) {
                x[k + 1 + d] = fms(x[k + 1 + d], self.lower[k * w + d], xk);
            }
        }
        for i in lo..hi {
            x[i] *= self.inv_diag[i];
        }
        for i in (lo..hi).rev() {
            let xi = x[i];
            for d in 0..w.min(i - lo) {
                x[i - 1 - d] = fms(x[i - 1 - d], self.upper[i * w + d], xi);
            }
        }
        let rows = lo.saturating_sub(self.band)..(hi + self.band).min(n);
        for p in rows.clone() {
            let entries = &self.matrix[self.matrix_ptr[p]..self.matrix_ptr[p + 1]];
            let (mut r, mut size) = (c[p], c[p].abs());
            for &(q, a) in entries {
                r -= a * x[q];
                size += (a * x[q]).abs();
            }
            let gamma = (entries.len() + 2) as f64 * f64::EPSILON;
            sums[1][p] += r.abs() + 2.0 * gamma * size;
        }
        for i in lo..hi {
            sums[0][i] += x[i].abs();
            x[i] = 0.0;
        }
        for p in rows {
            c[p] = 0.0;
        }
    }

    /// A componentwise bound xi (solve order) on the solution of A x = b over every b with
    /// |b| <= beta (solve order): the substitutions of `solve_in_memory` with every term by its
    /// modulus, as |a - l y| <= |a| + |l| |y| and a row interchange only moves the bounds (for
    /// the triangular factors, |T^-1| |b| <= M(T)^-1 |b| with M(T) the comparison matrix;
    /// Higham 2002, sec. 8.2). Loose (the moduli of a chain of eliminations add up), so it
    /// only bounds residuals. Positive terms only: the rounding is a relative n eps at most.
    fn magnitude_bound(&self, beta: &[f64]) -> Vec<f64> {
        let (n, w, pad) = (self.n, self.w, self.w);
        let mut x = vec![0.0; self.rows() + 2 * pad];
        x[pad..pad + n].copy_from_slice(beta);
        for k in 0..n {
            x.swap(pad + k, pad + self.piv[k]);
            let xk = x[pad + k];
            for d in 0..w {
                x[pad + k + 1 + d] += self.lower[k * w + d].abs() * xk;
            }
        }
        for (xi, inv) in x[pad..pad + n].iter_mut().zip(&self.inv_diag) {
            *xi *= inv.abs();
        }
        for i in (0..n).rev() {
            let xi = x[pad + i];
            for d in 0..w {
                x[pad + i - 1 - d] += self.upper[i * w + d].abs() * xi;
            }
        }
        x[pad..pad + n].to_vec()
    }

    /// Widths (below, above the diagonal) of the L and U factors as stored.
    pub fn bandwidth(&self) -> (usize, usize) {
        let used = |f: &[f64]| {
            (0..self.w)
                .rev()
                .find(|&d| f.iter().skip(d).step_by(self.w).any(|&v| v != 0.0))
                .map_or(0, |d| d + 1)
        };
        (used(&self.lower), used(&self.upper))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// A ring-like coupling of half-width h (as along a closed boundary; or a chain, as along an
    /// open one), scrambled numbering, a weak diagonal so that pivoting is needed.
    fn ring(n: usize, h: i64, closed: bool, diagonal: f64, seed: u64) -> Vec<(usize, usize, f64)> {
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let perm: Vec<usize> = (0..n).map(|i| (i * 37) % n).collect();
        let mut entries = Vec::new();
        for i in 0..n {
            for d in -h..=h {
                let j = i as i64 + d;
                if !closed && !(0..n as i64).contains(&j) {
                    continue;
                }
                let j = j.rem_euclid(n as i64) as usize;
                let v = if d == 0 { diagonal * rnd() } else { rnd() };
                entries.push((perm[i], perm[j], v));
            }
        }
        entries
    }

    #[test]
    fn matches_a_dense_solve_on_scrambled_banded_systems_of_every_window() {
        // Bands that take the window (narrow, and as wide as it holds), and the solve over
        // memory (a little wider, and much wider). 0: the factors' own width.
        for (h, closed, dg, window) in [
            (1, false, 0.1, WINDOW),
            (1, true, 0.1, WINDOW),
            (2, true, 10.0, 0),
            (9, true, 0.1, 0),
        ] {
            let n = 60;
            let entries = ring(n, h, closed, dg, 99 + h as u64);
            let mut dense = DMatrix::<f64>::zeros(n, n);
            for &(i, j, v) in &entries {
                dense[(i, j)] += v;
            }
            let b: Vec<f64> = (0..n).map(|i| ((i * 7919) % 61) as f64 - 30.0).collect();
            let x_dense = dense
                .clone()
                .lu()
                .solve(&DVector::from_vec(b.clone()))
                .unwrap();
            let lu = BandedLu::factor(n, &entries).unwrap();
            assert!(
                lu.piv.iter().enumerate().any(|(k, &p)| p != k),
                "h = {h}: no row interchange tested"
            );
            let (kl, ur) = lu.bandwidth();
            assert_eq!(
                lu.w,
                if window == 0 { kl.max(ur) } else { window },
                "h = {h}: {kl}, {ur}"
            );
            let mut x = b.clone();
            lu.solve(&mut x, &mut Vec::new());
            for i in 0..n {
                assert!(
                    (x[i] - x_dense[i]).abs() < 1e-9 * x_dense.amax(),
                    "h = {h}, {i}: {} vs {}",
                    x[i],
                    x_dense[i]
                );
            }
        }
    }

    #[test]
    fn solution_magnitudes_bound_the_dense_ones() {
        // Row sums of |A^-1 C| for sparse columns C of 1 to 3 entries, against a dense inverse:
        // never below; equal to 1e-9 where the truncated solves suffice (a long chain with a
        // strong diagonal, so that its solutions decay). With weak diagonals the solves run over
        // everything and the loose bound of their rounding residuals may add much.
        for (n, h, closed, dg, tol) in [
            (400, 2, false, 10.0, 1e-9),
            (60, 1, true, 0.1, f64::INFINITY),
            (60, 9, true, 0.1, f64::INFINITY),
        ] {
            let entries = ring(n, h, closed, dg, 7 + h as u64);
            let mut dense = DMatrix::<f64>::zeros(n, n);
            for &(i, j, v) in &entries {
                dense[(i, j)] += v;
            }
            let inverse = dense.clone().try_inverse().unwrap();
            let columns: Vec<Vec<(usize, f64)>> = (0..n)
                .map(|j| {
                    (0..1 + j % 3)
                        .map(|e| ((j * 13 + 5 * e) % n, 1.0 + e as f64 - 0.3 * (j % 5) as f64))
                        .collect()
                })
                .collect();
            let mut exact = vec![0.0; n];
            for column in &columns {
                let mut c = DVector::zeros(n);
                for &(i, v) in column {
                    c[i] += v;
                }
                for (e, x) in exact.iter_mut().zip((&inverse * c).iter()) {
                    *e += x.abs();
                }
            }
            let lu = BandedLu::factor(n, &entries).unwrap();
            let bound = lu.solution_magnitudes(&columns);
            for i in 0..n {
                assert!(
                    bound[i] >= exact[i] && bound[i] <= exact[i] * (1.0 + tol),
                    "n = {n}, h = {h}, {i}: {} vs {}",
                    bound[i],
                    exact[i]
                );
            }
        }
    }

    #[test]
    fn rcm_finds_a_narrow_band_on_a_scrambled_ring() {
        let lu = BandedLu::factor(60, &ring(60, 2, true, 0.1, 99)).unwrap();
        assert!(
            lu.bandwidth().0 <= 8,
            "RCM should find a narrow band: {:?}",
            lu.bandwidth()
        );
    }
}
