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
    build_clouds_where(cloud, stars, size, spacing, cuts, None)
}

/// `build_clouds` where star i may also hold node j only if `admits(i, j)` (the material
/// interfaces of `interface`); None: every visible node.
pub fn build_clouds_where<const D: usize, C: CrackSurface<D>>(
    cloud: &NodeCloud<D>,
    stars: &[u32],
    size: usize,
    spacing: f64,
    cuts: &[C],
    admits: Option<&(dyn Fn(usize, usize) -> bool + Sync)>,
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
    // The visible candidates nearest to star i, in the order of (distance, index). A node is
    // tested for visibility only when it is near enough to be a member.
    let pick = |i: usize, candidates: &mut dyn Iterator<Item = u32>| -> (Vec<u32>, Vec<f64>) {
        let xi = cloud.point(i);
        let mut c: Vec<(f64, u32)> = candidates
            .map(|j| (len(xi, cloud.point(j as usize)), j))
            .collect();
        c.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut tie = f64::INFINITY;
        let mut members = vec![i as u32];
        let mut dist = vec![0.0];
        for &(d, j) in &c {
            if d > tie {
                break;
            }
            if admits.is_some_and(|a| !a(i, j as usize))
                || cuts.iter().any(|s| s.cuts(xi, cloud.point(j as usize)))
            {
                continue;
            }
            members.push(j);
            dist.push(d);
            // Nodes tied in distance with the last one join (symmetric clouds on grids).
            if members.len() == size {
                tie = d * (1.0 + 1e-9);
            }
        }
        (members, dist)
    };
    // A cloud found within a search radius is the cloud of a search over every node when its
    // last distance, ties included, stays inside the radius. The radii: one that holds `size`
    // nodes around an interior star (half the corner radius: a disc, a ball), then one that
    // holds them at a grid's corner (a quarter disc, an octant), each plus one spacing; stars
    // whose cloud reaches beyond both (behind a notch tip, on tiny or irregular bodies) search
    // every node.
    let corner = corner_radius::<D>(size);
    let mut lists: Vec<(Vec<u32>, Vec<f64>)> = vec![Default::default(); stars.len()];
    let mut open: Vec<usize> = (0..stars.len()).collect();
    for radius in [0.5 * corner + 1.0, corner + 1.0].map(|r| r * spacing) {
        let centres: Vec<u32> = open.iter().map(|&k| stars[k]).collect();
        let near = find_neighbours_of(cloud, &centres, radius);
        let found: Vec<Option<(Vec<u32>, Vec<f64>)>> = (0..open.len())
            .into_par_iter()
            .map(|q| {
                let out = pick(centres[q] as usize, &mut near.of(q).iter().copied());
                let reach = out.1.last().map_or(f64::INFINITY, |d| d * (1.0 + 1e-9));
                (out.0.len() >= size && reach < radius).then_some(out)
            })
            .collect();
        let mut still = Vec::new();
        for (&k, out) in open.iter().zip(found) {
            match out {
                Some(out) => lists[k] = out,
                None => still.push(k),
            }
        }
        open = still;
    }
    let rest: Vec<(Vec<u32>, Vec<f64>)> = open
        .par_iter()
        .map(|&k| {
            let i = stars[k] as usize;
            pick(i, &mut (0..cloud.len() as u32).filter(|&j| j as usize != i))
        })
        .collect();
    for (&k, out) in open.iter().zip(rest) {
        lists[k] = out;
    }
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
