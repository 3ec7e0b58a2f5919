//! The FPM dynamic rows in the sliced ELLPACK layout of the bond store (SELL-8): stars are
//! grouped 8 consecutive ones to a slice, and member m of lane l sits at
//! `slice_start + m * 8 + l`, so one pass over a slice evaluates 8 rows at once with contiguous
//! loads of the 2x2 coefficient blocks (a vector lane per star), as the bond loop does for PD
//! nodes. Each row still sums its members in cloud order, so the result does not depend on
//! how slices are shared among threads. Padding members carry zero blocks.

use crate::bonds::LANES;

#[derive(Debug, Clone, Default)]
pub struct RowSlices {
    /// Star (operator index k) of each lane; u32::MAX pads the last slice.
    pub lane_star: Vec<u32>,
    /// Node of each lane (the row's own node; the dummy 0 for padding lanes).
    pub lane_node: Vec<u32>,
    pub slice_start: Vec<usize>,
    pub slice_width: Vec<u32>,
    /// Member node and coefficient blocks [xx, xy, yx, yy] of each entry.
    pub member: Vec<u32>,
    pub block: [Vec<f64>; 4],
    /// Per slice, bit l set while lane l's row is live (it is dropped when its node switches
    /// to PD, and padding lanes are never live).
    pub lane_live: Vec<u8>,
}

impl RowSlices {
    /// Rows of the stars `nodes` (star k at node nodes[k]); `row(k)` gives its members and
    /// blocks, empty for rows that are identically zero (massless boundary nodes).
    pub fn build<'a>(nodes: &[u32], row: impl Fn(usize) -> (&'a [u32], &'a [[f64; 4]])) -> Self {
        let stars = nodes.len();
        let slices = stars.div_ceil(LANES);
        let mut r = RowSlices {
            lane_star: (0..slices * LANES)
                .map(|k| if k < stars { k as u32 } else { u32::MAX })
                .collect(),
            lane_node: (0..slices * LANES)
                .map(|k| if k < stars { nodes[k] } else { 0 })
                .collect(),
            slice_start: vec![0],
            ..Default::default()
        };
        for s in 0..slices {
            let width = (0..LANES)
                .map(|l| s * LANES + l)
                .filter(|&k| k < stars)
                .map(|k| row(k).0.len())
                .max()
                .unwrap_or(0);
            r.slice_width.push(width as u32);
            let start = *r.slice_start.last().unwrap();
            r.slice_start.push(start + width * LANES);
            r.lane_live.push(
                (0..LANES)
                    .filter(|&l| s * LANES + l < stars)
                    .fold(0, |m, l| m | (1 << l)),
            );
        }
        let total = *r.slice_start.last().unwrap();
        r.member = vec![0; total];
        r.block = std::array::from_fn(|_| vec![0.0; total]);
        for s in 0..slices {
            for l in 0..LANES {
                let k = s * LANES + l;
                if k >= stars {
                    continue;
                }
                let (members, blocks) = row(k);
                // Padding entries point at the row's own node with zero blocks.
                for m in 0..r.slice_width[s] as usize {
                    let e = r.slice_start[s] + m * LANES + l;
                    r.member[e] = nodes[k];
                }
                for (m, (&node, b)) in members.iter().zip(blocks).enumerate() {
                    let e = r.slice_start[s] + m * LANES + l;
                    r.member[e] = node;
                    for c in 0..4 {
                        r.block[c][e] = b[c];
                    }
                }
            }
        }
        r
    }

    pub fn slices(&self) -> usize {
        self.slice_width.len()
    }

    /// Whether slice s still has a live row.
    pub fn slice_live(&self, s: usize) -> bool {
        self.lane_live[s] != 0
    }

    /// Drop the row of star k (its node switched to PD).
    pub fn drop_row(&mut self, k: usize) {
        self.lane_live[k / LANES] &= !(1 << (k % LANES));
    }

    /// f[c][node] = (K u)_node,c for the live rows of slice s.
    ///
    /// # Safety
    /// `fx`, `fy` must cover every row node; no other thread writes slice s's nodes meanwhile;
    /// member indices are valid for `u` (checked when the operator was built).
    #[inline]
    pub unsafe fn apply_slice(&self, u: &[Vec<f64>], fx: *mut f64, fy: *mut f64, s: usize) {
        let start = *self.slice_start.get_unchecked(s);
        let width = *self.slice_width.get_unchecked(s) as usize;
        let (ux, uy) = (u[0].as_ptr(), u[1].as_ptr());
        let member = self.member.as_ptr().add(start);
        let b: [*const f64; 4] = std::array::from_fn(|c| self.block[c].as_ptr().add(start));
        let mut ax = [0.0f64; LANES];
        let mut ay = [0.0f64; LANES];
        for m in 0..width {
            let o = m * LANES;
            for l in 0..LANES {
                let j = *member.add(o + l) as usize;
                let (vx, vy) = (*ux.add(j), *uy.add(j));
                ax[l] += *b[0].add(o + l) * vx + *b[1].add(o + l) * vy;
                ay[l] += *b[2].add(o + l) * vx + *b[3].add(o + l) * vy;
            }
        }
        let live = *self.lane_live.get_unchecked(s);
        for l in 0..LANES {
            if live & (1 << l) != 0 {
                let i = *self.lane_node.get_unchecked(s * LANES + l) as usize;
                *fx.add(i) = ax[l];
                *fy.add(i) = ay[l];
            }
        }
    }
}
