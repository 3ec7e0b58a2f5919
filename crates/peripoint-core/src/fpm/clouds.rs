//! FPM clouds: each star node with its nearest nodes that it can "see" (SPEC 2.3).

use crate::error::{PeriError, Result};
use crate::geometry::{CrackSurface, NodeCloud, Segment};
use crate::neighbours::find_families;
use rayon::prelude::*;

/// Clouds in CSR form; the star node is the first member of its cloud.
#[derive(Debug, Clone, Default)]
pub struct Clouds {
    pub stars: Vec<u32>,
    pub offsets: Vec<usize>,
    pub members: Vec<u32>,
}

impl Clouds {
    #[inline]
    pub fn of(&self, k: usize) -> &[u32] {
        &self.members[self.offsets[k]..self.offsets[k + 1]]
    }
}

/// For each star, itself plus its `size - 1` nearest visible nodes, plus any node tied in
/// distance with the last one (so that clouds on regular grids stay symmetric). A node is
/// visible when the segment to it crosses no crack surface: clouds never reach across a notch.
/// Near boundaries the clouds are one-sided by construction.
pub fn build_clouds(
    cloud: &NodeCloud<2>,
    stars: &[u32],
    size: usize,
    spacing: f64,
    cuts: &[Segment],
) -> Result<Clouds> {
    if size < 6 {
        return Err(PeriError::input("fpm.cloud_size", format!("a quadratic fit needs at least 6 nodes, got {size}")));
    }
    if size > cloud.len() {
        return Err(PeriError::input(
            "fpm.cloud_size",
            format!("{size} is more than the {} nodes of the body", cloud.len()),
        ));
    }
    // Search radius that holds `size` nodes on a grid even at a corner, with margin.
    let radius = spacing * (2.0 * (size as f64 / std::f64::consts::PI).sqrt() + 2.0);
    let fam = find_families(cloud, radius);
    let pick = |i: usize, candidates: &mut Vec<(f64, u32)>| -> Vec<u32> {
        let xi = cloud.point(i);
        candidates.retain(|&(_, j)| {
            let xj = cloud.point(j as usize);
            !cuts.iter().any(|c| c.cuts(xi, xj))
        });
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let need = size - 1;
        let tie = candidates.get(need - 1).map_or(f64::INFINITY, |c| c.0 * (1.0 + 1e-9));
        let mut out = vec![i as u32];
        for (k, &(d, j)) in candidates.iter().enumerate() {
            if k >= need && d > tie {
                break;
            }
            out.push(j);
        }
        out
    };
    let lists: Vec<Vec<u32>> = stars
        .par_iter()
        .map(|&s| {
            let i = s as usize;
            let xi = cloud.point(i);
            let dist = |j: u32| {
                let xj = cloud.point(j as usize);
                ((xj[0] - xi[0]).powi(2) + (xj[1] - xi[1]).powi(2)).sqrt()
            };
            let mut cand: Vec<(f64, u32)> = fam.of(i).iter().map(|&j| (dist(j), j)).collect();
            let mut out = if cand.len() >= size - 1 { pick(i, &mut cand) } else { vec![] };
            if out.len() < size {
                // Rare (behind a notch tip, tiny bodies): widen to every node.
                let mut all: Vec<(f64, u32)> =
                    (0..cloud.len() as u32).filter(|&j| j as usize != i).map(|j| (dist(j), j)).collect();
                out = pick(i, &mut all);
            }
            out
        })
        .collect();
    let mut offsets = vec![0usize];
    for (k, l) in lists.iter().enumerate() {
        if l.len() < 6 {
            let p = cloud.point(stars[k] as usize);
            return Err(PeriError::input(
                "fpm.cloud_size",
                format!(
                    "FPM node {} at ({:.6e}, {:.6e}) m sees only {} nodes (a quadratic fit needs 6); \
                     check the notches around it",
                    stars[k],
                    p[0],
                    p[1],
                    l.len()
                ),
            ));
        }
        offsets.push(offsets.last().unwrap() + l.len());
    }
    Ok(Clouds { stars: stars.to_vec(), offsets, members: lists.concat() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{regular_grid_2d, Centring};

    #[test]
    fn regular_grid_clouds_are_the_expected_stencils() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.01, 0.01], [11, 11], Centring::Vertex, 1.0).unwrap();
        let stars: Vec<u32> = (0..c.len() as u32).collect();
        let cl = build_clouds(&c, &stars, 9, h[0], &[]).unwrap();
        assert_eq!(cl.of(60).len(), 9); // interior: the 3x3 block
        let cl = build_clouds(&c, &stars, 13, h[0], &[]).unwrap();
        assert_eq!(cl.of(60).len(), 13);
        assert_eq!(cl.of(5).len(), 13); // bottom edge: one-sided, ties kept
    }

    #[test]
    fn clouds_do_not_reach_across_a_notch() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.01, 0.01], [10, 10], Centring::Cell, 1.0).unwrap();
        let notch = Segment { p: [0.0, 0.005], q: [0.006, 0.005] };
        let stars: Vec<u32> = (0..c.len() as u32).collect();
        let cl = build_clouds(&c, &stars, 13, h[0], &[notch]).unwrap();
        for (k, &s) in stars.iter().enumerate() {
            let ys = c.coords[1][s as usize];
            let xs = c.coords[0][s as usize];
            for &m in cl.of(k) {
                let (xm, ym) = (c.coords[0][m as usize], c.coords[1][m as usize]);
                if xs.max(xm) < 0.0055 {
                    assert_eq!(ys < 0.005, ym < 0.005, "cloud of {s} crosses the notch");
                }
            }
        }
    }

    #[test]
    fn too_small_a_cloud_is_refused() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.01, 0.01], [5, 5], Centring::Vertex, 1.0).unwrap();
        let e = build_clouds(&c, &[0], 5, h[0], &[]).unwrap_err();
        assert!(e.to_string().starts_with("fpm.cloud_size"));
    }
}
