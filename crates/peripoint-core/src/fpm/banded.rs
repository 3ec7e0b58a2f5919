//! A banded LU with partial pivoting (the scheme of LAPACK's gbtrf/gbtrs) after a reverse
//! Cuthill-McKee ordering, for the boundary traction system of the FPM: its unknowns are the
//! boundary dofs, each coupled to the few boundary nodes in its cloud, so after RCM the band is
//! a few dozen wide and a solve costs O(n * band) instead of the O(n^2) of a dense LU.

use std::collections::VecDeque;

#[derive(Debug, Clone)]
pub struct BandedLu {
    n: usize,
    /// Widths of L below and U above the diagonal that the factors use (U can grow to
    /// ku + kl with row interchanges; without them it keeps the matrix's band).
    kl: usize,
    ur: usize,
    /// New position of each original index, and the reverse.
    new_of: Vec<usize>,
    old_of: Vec<usize>,
    piv: Vec<usize>,
    /// The factors again, laid out for the solve (it runs every time step): the multipliers
    /// of column k at lower[k * kl..], column i of U above the diagonal at upper[i * ur..]
    /// (nearest row first), and 1 / U_ii. Both substitutions then run column by column, whose
    /// updates are independent (a row-wise dot product would chain every multiply-add).
    lower: Vec<f64>,
    upper: Vec<f64>,
    inv_diag: Vec<f64>,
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
        let mut lower = vec![0.0; n * kl];
        let mut upper = vec![0.0; n * ur];
        let mut inv_diag = vec![0.0; n];
        for k in 0..n {
            for r in k + 1..=(k + kl).min(n - 1) {
                lower[k * kl + (r - k - 1)] = ab[at(r, k)];
            }
            for r in k.saturating_sub(ur)..k {
                upper[k * ur + (k - 1 - r)] = ab[at(r, k)];
            }
            inv_diag[k] = 1.0 / ab[at(k, k)];
        }

        Some(BandedLu {
            n,
            kl,
            ur,
            new_of,
            old_of,
            piv,
            lower,
            upper,
            inv_diag,
        })
    }

    /// Solve A x = b in place (`b` in the original order); `work` is scratch of length n.
    pub fn solve(&self, b: &mut [f64], work: &mut Vec<f64>) {
        let (n, kl, ur) = (self.n, self.kl, self.ur);
        assert!(b.len() == n);
        work.clear();
        work.extend(self.old_of.iter().map(|&o| b[o]));
        let x = &mut work[..];
        // SAFETY: every index below is < n by the loop bounds, and lower/upper hold n*kl and
        // n*ur entries; piv[k] lies in k..n (factor).
        unsafe {
            for k in 0..n {
                let p = *self.piv.get_unchecked(k);
                if p != k {
                    x.swap(k, p);
                }
                let xk = *x.get_unchecked(k);
                let m = kl.min(n - 1 - k);
                let l = self.lower.get_unchecked(k * kl..k * kl + m);
                for (d, lv) in l.iter().enumerate() {
                    *x.get_unchecked_mut(k + 1 + d) -= lv * xk;
                }
            }
            for i in (0..n).rev() {
                let xi = *x.get_unchecked(i) * self.inv_diag.get_unchecked(i);
                *x.get_unchecked_mut(i) = xi;
                let m = ur.min(i);
                let u = self.upper.get_unchecked(i * ur..i * ur + m);
                for (d, uv) in u.iter().enumerate() {
                    *x.get_unchecked_mut(i - 1 - d) -= uv * xi;
                }
            }
        }
        for (o, v) in b.iter_mut().enumerate() {
            *v = x[self.new_of[o]];
        }
    }

    /// Widths (below, above the diagonal) of the L and U factors as stored.
    pub fn bandwidth(&self) -> (usize, usize) {
        (self.kl, self.ur)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    #[test]
    fn matches_a_dense_solve_on_a_scrambled_banded_system() {
        let n = 60;
        let mut s: u64 = 99;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        // A ring-like coupling (as along a closed boundary), scrambled numbering, weak diagonal
        // so that pivoting is needed.
        let perm: Vec<usize> = (0..n).map(|i| (i * 37) % n).collect();
        let mut entries = Vec::new();
        for i in 0..n {
            for d in [-2i64, -1, 0, 1, 2] {
                let j = ((i as i64 + d).rem_euclid(n as i64)) as usize;
                let v = if d == 0 { 0.1 * rnd() } else { rnd() };
                entries.push((perm[i], perm[j], v));
            }
        }
        let mut dense = DMatrix::<f64>::zeros(n, n);
        for &(i, j, v) in &entries {
            dense[(i, j)] += v;
        }
        let b: Vec<f64> = (0..n).map(|_| rnd()).collect();
        let x_dense = dense
            .clone()
            .lu()
            .solve(&DVector::from_vec(b.clone()))
            .unwrap();
        let lu = BandedLu::factor(n, &entries).unwrap();
        let mut x = b.clone();
        lu.solve(&mut x, &mut Vec::new());
        for i in 0..n {
            assert!(
                (x[i] - x_dense[i]).abs() < 1e-9 * x_dense.amax(),
                "{i}: {} vs {}",
                x[i],
                x_dense[i]
            );
        }
        assert!(
            lu.bandwidth().0 <= 8,
            "RCM should find a narrow band: {:?}",
            lu.bandwidth()
        );
    }
}
