//! FPM clouds: each star node with its nearest nodes that it can "see". A quadratic fit needs
//! at least 6 in 2D and 10 in 3D; near boundaries the clouds are one-sided (Oñate, Perazzo &
//! Miquel 2001).

use super::wls::{Basis, Quadratic};
use crate::error::{PeriError, Result};
use crate::geometry::{CrackSurface, NodeCloud};
use crate::neighbours::find_neighbours_of;
use rayon::prelude::*;

/// The default cloud size in 3D: 27, the star's 3x3x3 neighbourhood on a grid (its 6 face, 12
/// edge and 8 corner neighbours). The complete quadratic needs 10 nodes in general position.
/// With ties kept, every size from 20 to 27 gives this same interior cloud (the shell at
/// sqrt(3) spacings comes whole), and 27 is the one of them that gives the one-sided clouds at
/// faces, edges and corners the most nodes: the 3x3x3 block's part inside the body and then
/// the next shells, 29 to 39 nodes with ties. Their fits stay well conditioned on regular and
/// jittered grids (tests/fpm_3d.rs states the worst cond(A)). Fewer (19: the star and the
/// nearest two shells) conditions the face clouds an order of magnitude worse; more (33: adding
/// the six axis nodes two spacings out, the 3D counterpart of 13) leaves the worst, face,
/// clouds unchanged and costs 22 % more work per row. The 2D default (13: the 3x3 block and the
/// four axis nodes two spacings out) is the case schema's (`FpmSection.cloud_size`). Like any
/// size, 27 is to be screened with a Fourier (symbol) test of the assembled 3D Navier operator
/// once there is one (SPEC 2.2).
pub const DEFAULT_CLOUD_SIZE_3D: usize = 27;

/// Clouds in CSR form; the star node is the first member of its cloud; `distance` holds each
/// member's distance to the star (the argument of the weight function).
#[derive(Debug, Clone, Default)]
pub struct Clouds {
    pub stars: Vec<u32>,
    pub offsets: Vec<usize>,
    pub members: Vec<u32>,
    pub distance: Vec<f64>,
}

impl Clouds {
    #[inline]
    pub fn of(&self, k: usize) -> &[u32] {
        &self.members[self.offsets[k]..self.offsets[k + 1]]
    }
}

/// A node's position in an error message: "(x, y)" or "(x, y, z)".
pub(crate) fn position<const D: usize>(p: [f64; D]) -> String {
    let xs: Vec<String> = p.iter().map(|x| format!("{x:.6e}")).collect();
    format!("({})", xs.join(", "))
}

/// A search radius that holds `size` nodes of a unit grid at a corner (a quarter disc in 2D,
/// an octant of a ball in 3D: size = V_D (R/2)^D with V_D the unit ball's volume).
fn corner_radius<const D: usize>(size: usize) -> f64 {
    let n = size as f64;
    match D {
        2 => 2.0 * (n / std::f64::consts::PI).sqrt(),
        3 => 2.0 * (3.0 * n / (4.0 * std::f64::consts::PI)).cbrt(),
        _ => unreachable!("FPM clouds are 2D or 3D (`Basis<D>`)"),
    }
}

/// For each star, itself plus its `size - 1` nearest nodes, plus any node tied in distance with
/// the last one (so that clouds on regular grids stay symmetric). Near boundaries the clouds are
/// one-sided by construction. A node is visible when the segment to it crosses no crack
/// surface (a `Segment` in 2D, a `Rectangle` in 3D), so clouds never reach across a notch (the
/// visibility rule); lines through a notch's tip or edge count as crossing. Plain visibility,
/// not diffraction around the tip (Organ et al. 1996): diffraction stiffens the tip region or,
/// with stronger path penalties, distorts the weights of whole clouds, and plain visibility
/// passes the stress-intensity verification.
pub fn build_clouds<const D: usize, C: CrackSurface<D>>(
    cloud: &NodeCloud<D>,
    stars: &[u32],
    size: usize,
    spacing: f64,
    cuts: &[C],
) -> Result<Clouds>
where
    Quadratic: Basis<D>,
{
    let terms = <Quadratic as Basis<D>>::TERMS;
    debug_assert!(
        size >= terms,
        "fpm.cloud_size >= {terms} is the schema's to check"
    );
    if size > cloud.len() {
        return Err(PeriError::input(
            "fpm.cloud_size",
            format!(
                "{} is more than the {} nodes of the body",
                size,
                cloud.len()
            ),
        ));
    }
    let len = |a: [f64; D], b: [f64; D]| (0..D).map(|d| (a[d] - b[d]).powi(2)).sum::<f64>().sqrt();
    // Distance from i to j as the weight sees it; infinite when j is not visible.
    let seen = |xi: [f64; D], xj: [f64; D]| -> f64 {
        if cuts.iter().any(|c| c.cuts(xi, xj)) {
            f64::INFINITY
        } else {
            len(xi, xj)
        }
    };
    let pick = |i: usize, candidates: Vec<u32>| -> (Vec<u32>, Vec<f64>) {
        let xi = cloud.point(i);
        let mut c: Vec<(f64, u32)> = candidates
            .into_iter()
            .map(|j| (seen(xi, cloud.point(j as usize)), j))
            .filter(|(d, _)| d.is_finite())
            .collect();
        c.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let need = size - 1;
        let tie = c
            .get(need - 1)
            .map_or(f64::INFINITY, |x| x.0 * (1.0 + 1e-9));
        let mut members = vec![i as u32];
        let mut dist = vec![0.0];
        for (k, &(d, j)) in c.iter().enumerate() {
            if k >= need && d > tie {
                break;
            }
            members.push(j);
            dist.push(d);
        }
        (members, dist)
    };
    // The corner radius plus one spacing. A cloud found within it is the cloud of a search over
    // every node when its last distance, ties included, stays inside the radius; otherwise
    // (behind a notch tip, on tiny or irregular bodies) the star searches every node.
    let radius = spacing * (corner_radius::<D>(size) + 1.0);
    let near = find_neighbours_of(cloud, stars, radius);
    let lists: Vec<(Vec<u32>, Vec<f64>)> = stars
        .par_iter()
        .enumerate()
        .map(|(k, &s)| {
            let i = s as usize;
            let out = pick(i, near.of(k).to_vec());
            let reach = out.1.last().map_or(f64::INFINITY, |d| d * (1.0 + 1e-9));
            if out.0.len() >= size && reach < radius {
                return out;
            }
            let every = (0..cloud.len() as u32).filter(|&j| j as usize != i);
            pick(i, every.collect())
        })
        .collect();
    let mut offsets = vec![0usize];
    for (k, (l, _)) in lists.iter().enumerate() {
        if l.len() < terms {
            return Err(PeriError::input(
                "fpm.cloud_size",
                format!(
                    "FPM node {} at {} m sees only {} nodes (a quadratic fit needs {terms}); \
                     check the notches around it",
                    stars[k],
                    position(cloud.point(stars[k] as usize)),
                    l.len()
                ),
            ));
        }
        offsets.push(offsets.last().unwrap() + l.len());
    }
    let (members, distance): (Vec<Vec<u32>>, Vec<Vec<f64>>) = lists.into_iter().unzip();
    Ok(Clouds {
        stars: stars.to_vec(),
        offsets,
        members: members.concat(),
        distance: distance.concat(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const NO_CUTS: &[Segment] = &[];
    use crate::geometry::{regular_grid_2d, Centring, Segment};

    #[test]
    fn regular_grid_clouds_are_the_expected_stencils() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.01, 0.01], [11, 11], Centring::Vertex, 1.0);
        let stars: Vec<u32> = (0..c.len() as u32).collect();
        let cl = build_clouds(&c, &stars, 9, h[0], NO_CUTS).unwrap();
        assert_eq!(cl.of(60).len(), 9); // interior: the 3x3 block
        let cl = build_clouds(&c, &stars, 13, h[0], NO_CUTS).unwrap();
        assert_eq!(cl.of(60).len(), 13);
        assert_eq!(cl.of(5).len(), 13); // bottom edge: one-sided, ties kept
    }

    #[test]
    fn clouds_do_not_reach_across_a_notch() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.01, 0.01], [10, 10], Centring::Cell, 1.0);
        let notch = Segment {
            p: [0.0, 0.005],
            q: [0.006, 0.005],
        };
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
    fn a_cloud_larger_than_the_body_is_refused() {
        let (c, h) = regular_grid_2d([0.0, 0.0], [0.01, 0.01], [5, 5], Centring::Vertex, 1.0);
        let e = build_clouds(&c, &[0], 26, h[0], NO_CUTS).unwrap_err();
        assert!(e.to_string().starts_with("fpm.cloud_size"), "{e}");
        assert!(e.to_string().contains("the 25 nodes"), "{e}");
    }
}
