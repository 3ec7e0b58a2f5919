//! Neighbour search with a cell list: for every node, all other nodes closer than a cut-off,
//! in compressed sparse row (CSR) form, sorted by index so the result never depends on threads.

use crate::geometry::NodeCloud;
use rayon::prelude::*;

/// Neighbour lists in CSR form: the partners of node i are `neighbours[offsets[i]..offsets[i+1]]`.
#[derive(Debug, Clone, Default)]
pub struct Families {
    pub offsets: Vec<usize>,
    pub neighbours: Vec<u32>,
}

impl Families {
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    #[inline]
    pub fn of(&self, i: usize) -> &[u32] {
        &self.neighbours[self.offsets[i]..self.offsets[i + 1]]
    }
}

/// All pairs with |x_j - x_i| < cutoff (j != i). Cells of size `cutoff` so that every partner
/// lies in the 3^D block of cells around a node's own cell.
pub fn find_families<const D: usize>(cloud: &NodeCloud<D>, cutoff: f64) -> Families {
    let every: Vec<u32> = (0..cloud.len() as u32).collect();
    find_neighbours_of(cloud, &every, cutoff)
}

/// The nodes closer than `cutoff` to each of `centres` (itself left out): row k of the result
/// belongs to `centres[k]`, sorted by index as in [`find_families`].
pub fn find_neighbours_of<const D: usize>(
    cloud: &NodeCloud<D>,
    centres: &[u32],
    cutoff: f64,
) -> Families {
    let n = cloud.len();
    let mut lo = [f64::INFINITY; D];
    let mut hi = [f64::NEG_INFINITY; D];
    for d in 0..D {
        for &c in &cloud.coords[d] {
            lo[d] = lo[d].min(c);
            hi[d] = hi[d].max(c);
        }
    }
    let mut dims = [1usize; D];
    for d in 0..D {
        dims[d] = (((hi[d] - lo[d]) / cutoff).floor() as usize + 1).max(1);
    }
    let mut strides = [1usize; D];
    for d in 1..D {
        strides[d] = strides[d - 1] * dims[d - 1];
    }
    let ncells: usize = dims.iter().product();
    let cell_coord = |i: usize| -> [usize; D] {
        std::array::from_fn(|d| (((cloud.coords[d][i] - lo[d]) / cutoff) as usize).min(dims[d] - 1))
    };
    // Counting sort of nodes into cells (cell CSR).
    let mut cell_start = vec![0usize; ncells + 1];
    let cell_of: Vec<usize> = (0..n)
        .map(|i| cell_coord(i).iter().zip(&strides).map(|(c, s)| c * s).sum())
        .collect();
    for &c in &cell_of {
        cell_start[c + 1] += 1;
    }
    for c in 0..ncells {
        cell_start[c + 1] += cell_start[c];
    }
    let mut fill = cell_start.clone();
    let mut cell_nodes = vec![0u32; n];
    for (i, &c) in cell_of.iter().enumerate() {
        cell_nodes[fill[c]] = i as u32;
        fill[c] += 1;
    }
    let cut2 = cutoff * cutoff;
    let lists: Vec<Vec<u32>> = centres
        .par_iter()
        .map(|&centre| {
            let i = centre as usize;
            let home = cell_coord(i);
            let xi = cloud.point(i);
            let mut out = Vec::new();
            let blocks = 3usize.pow(D as u32);
            for k in 0..blocks {
                let mut idx = 0usize;
                let mut rem = k;
                let mut inside = true;
                for d in 0..D {
                    let off = (rem % 3) as isize - 1;
                    rem /= 3;
                    let c = home[d] as isize + off;
                    if c < 0 || c >= dims[d] as isize {
                        inside = false;
                        break;
                    }
                    idx += c as usize * strides[d];
                }
                if !inside {
                    continue;
                }
                for &j in &cell_nodes[cell_start[idx]..cell_start[idx + 1]] {
                    if j as usize == i {
                        continue;
                    }
                    let xj = cloud.point(j as usize);
                    let r2: f64 = (0..D).map(|d| (xj[d] - xi[d]).powi(2)).sum();
                    if r2 < cut2 {
                        out.push(j);
                    }
                }
            }
            out.sort_unstable();
            out
        })
        .collect();
    let mut offsets = Vec::with_capacity(centres.len() + 1);
    offsets.push(0);
    for l in &lists {
        offsets.push(offsets.last().unwrap() + l.len());
    }
    let neighbours = lists.concat();
    Families {
        offsets,
        neighbours,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{regular_grid_2d, Centring};

    #[test]
    fn matches_brute_force() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [1.0, 0.5], [23, 11], Centring::Cell, 1.0);
        let cut = 3.3 * h[0];
        let f = find_families(&c, cut);
        for i in 0..c.len() {
            let brute: Vec<u32> = (0..c.len())
                .filter(|&j| {
                    j != i && {
                        let (a, b) = (c.point(i), c.point(j));
                        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() < cut
                    }
                })
                .map(|j| j as u32)
                .collect();
            assert_eq!(f.of(i), &brute[..]);
        }
    }
}
