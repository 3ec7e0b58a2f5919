//! The FPM dynamic rows in the sliced ELLPACK layout of the bond store (SELL-8): stars are
//! grouped 8 consecutive ones to a slice, and member m of lane l sits at
//! `slice_start + m * 8 + l`, so one pass over a slice evaluates 8 rows at once with contiguous
//! loads of the 2x2 coefficient blocks (a vector lane per star), as the bond loop does for PD
//! nodes. Each row still sums its members in cloud order, so the result does not depend on
//! how slices are shared among threads. Padding members carry zero blocks.
//!
//! Stencil slices (as for the bonds, `crate::stencil`): on a regular grid, 8 consecutive
//! interior stars have the same cloud shape, so member m of every lane sits the same index
//! offset away and carries the same blocks up to round-off. Such a slice keeps one offset and
//! one block per member (a table shared by all slices of that shape) and loads the members'
//! displacements contiguously instead of gathering them. Blocks that agree to 1e-9 of the
//! row's largest are made equal; every table is one real star's operator, so consistency
//! (rigid motions, linear fields) holds to round-off as before.

use crate::bonds::LANES;
use crate::simd::F64x8;
use std::collections::HashMap;

/// No stencil: the slice gathers its members.
pub const GENERAL: u32 = u32::MAX;
/// Blocks of two stars agree when they differ by at most this fraction of the row's largest.
const SAME: f64 = 1e-9;

/// One cloud member's share of 8 rows: a += B u_j with the 2x2 blocks B = [xx, xy, yx, yy], in
/// one order for both kinds of slices (so they agree bit for bit).
#[inline(always)]
fn member_term(b: [F64x8; 4], vx: F64x8, vy: F64x8, ax: F64x8, ay: F64x8) -> (F64x8, F64x8) {
    (
        b[1].mul_add(vy, b[0].mul_add(vx, ax)),
        b[3].mul_add(vy, b[2].mul_add(vx, ay)),
    )
}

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
    /// Per slice its stencil table or `GENERAL`; table t owns members
    /// table_start[t]..table_start[t+1] of `table_offset` and `table_block`.
    pub slice_table: Vec<u32>,
    pub table_start: Vec<usize>,
    pub table_offset: Vec<isize>,
    pub table_block: [Vec<f64>; 4],
    /// Per table member its gradient weights (d/dx, d/dy): the strain of a stencil slice's 8
    /// stars comes from the same contiguous loads as its forces (`gradient_stencil_slice`).
    pub table_grad: [Vec<f64>; 2],
}

impl RowSlices {
    /// Rows of the stars `nodes` (star k at node nodes[k]); `row(k)` gives its members and
    /// blocks, empty for rows that are identically zero (massless boundary nodes).
    pub fn build<'a>(
        nodes: &[u32],
        row: impl Fn(usize) -> (&'a [u32], &'a [[f64; 4]]),
        grad: impl Fn(usize) -> &'a [[f64; 5]],
    ) -> Self {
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
        // Gradient weights per entry, only while the stencils are found.
        let mut grads: [Vec<f64>; 2] = std::array::from_fn(|_| vec![0.0; total]);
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
                let g = if members.is_empty() { &[][..] } else { grad(k) };
                for (m, (&node, b)) in members.iter().zip(blocks).enumerate() {
                    let e = r.slice_start[s] + m * LANES + l;
                    r.member[e] = node;
                    for c in 0..4 {
                        r.block[c][e] = b[c];
                    }
                    for (c, col) in grads.iter_mut().enumerate() {
                        col[e] = g.get(m).map_or(0.0, |w| w[c]);
                    }
                }
            }
        }
        let lens: Vec<usize> = (0..stars).map(|k| row(k).0.len()).collect();
        r.find_stencils(&lens, &grads);
        r
    }

    /// Mark the stencil slices (module doc) and make their lanes' blocks equal.
    fn find_stencils(&mut self, lens: &[usize], grads: &[Vec<f64>; 2]) {
        self.slice_table = vec![GENERAL; self.slices()];
        self.table_start = vec![0];
        let mut by_offsets: HashMap<Vec<isize>, Vec<u32>> = HashMap::new();
        for s in 0..self.slices() {
            let width = self.slice_width[s] as usize;
            let first = self.lane_node[s * LANES] as usize;
            let regular = width > 0
                && (0..LANES).all(|l| {
                    let k = s * LANES + l;
                    k < lens.len() && lens[k] == width && self.lane_node[k] as usize == first + l
                });
            if !regular {
                continue;
            }
            let start = self.slice_start[s];
            let offset =
                |e: usize| self.member[e] as isize - (first + (e - start) % LANES) as isize;
            // Clouds list members by distance, and equal distances come in an order set by
            // round-off: put every lane's members in offset order first (both paths then sum
            // in that order).
            let sorted: Vec<Vec<(isize, usize)>> = (0..LANES)
                .map(|l| {
                    let mut v: Vec<(isize, usize)> = (0..width)
                        .map(|m| (offset(start + m * LANES + l), start + m * LANES + l))
                        .collect();
                    v.sort_unstable();
                    v
                })
                .collect();
            let offsets: Vec<isize> = sorted[0].iter().map(|&(o, _)| o).collect();
            if sorted
                .iter()
                .any(|v| v.iter().map(|&(o, _)| o).ne(offsets.iter().copied()))
            {
                continue;
            }
            let member: Vec<u32> = (0..width * LANES)
                .map(|o| self.member[sorted[o % LANES][o / LANES].1])
                .collect();
            let block: [Vec<f64>; 4] = std::array::from_fn(|c| {
                (0..width * LANES)
                    .map(|o| self.block[c][sorted[o % LANES][o / LANES].1])
                    .collect()
            });
            self.member[start..start + width * LANES].copy_from_slice(&member);
            for c in 0..4 {
                self.block[c][start..start + width * LANES].copy_from_slice(&block[c]);
            }
            let grad: [Vec<f64>; 2] = std::array::from_fn(|c| {
                (0..width * LANES)
                    .map(|o| grads[c][sorted[o % LANES][o / LANES].1])
                    .collect()
            });
            // Lane 0's blocks (and gradient weights), and whether every lane agrees with them.
            let lane = |l: usize| -> Vec<[f64; 4]> {
                (0..width)
                    .map(|m| std::array::from_fn(|c| self.block[c][start + m * LANES + l]))
                    .collect()
            };
            let lane_grad = |l: usize| -> Vec<[f64; 4]> {
                (0..width)
                    .map(|m| {
                        let w = |c: usize| grad[c][m * LANES + l];
                        [w(0), w(1), 0.0, 0.0]
                    })
                    .collect()
            };
            let blocks = lane(0);
            let agree = |a: &[[f64; 4]], b: &[[f64; 4]]| {
                let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
                a.iter()
                    .flatten()
                    .zip(b.iter().flatten())
                    .all(|(p, q)| (p - q).abs() <= SAME * scale)
            };
            let grad0 = lane_grad(0);
            if !(1..LANES).all(|l| agree(&blocks, &lane(l)) && agree(&grad0, &lane_grad(l))) {
                continue;
            }
            let known = by_offsets.entry(offsets.clone()).or_default();
            let t = match known.iter().find(|&&t| {
                let r = self.table_start[t as usize]..self.table_start[t as usize + 1];
                let table: Vec<[f64; 4]> = r
                    .map(|i| std::array::from_fn(|c| self.table_block[c][i]))
                    .collect();
                let table_grad: Vec<[f64; 4]> = (self.table_start[t as usize]
                    ..self.table_start[t as usize + 1])
                    .map(|i| [self.table_grad[0][i], self.table_grad[1][i], 0.0, 0.0])
                    .collect();
                agree(&table, &blocks) && agree(&table_grad, &grad0)
            }) {
                Some(&t) => t,
                None => {
                    let t = (self.table_start.len() - 1) as u32;
                    self.table_offset.extend_from_slice(&offsets);
                    for (c, col) in self.table_block.iter_mut().enumerate() {
                        col.extend(blocks.iter().map(|b| b[c]));
                    }
                    for (c, col) in self.table_grad.iter_mut().enumerate() {
                        col.extend(grad0.iter().map(|w| w[c]));
                    }
                    self.table_start.push(self.table_offset.len());
                    known.push(t);
                    t
                }
            };
            self.slice_table[s] = t;
            let t0 = self.table_start[t as usize];
            for m in 0..width {
                for l in 0..LANES {
                    for c in 0..4 {
                        self.block[c][start + m * LANES + l] = self.table_block[c][t0 + m];
                    }
                }
            }
        }
    }

    /// Slices that use a stencil table.
    pub fn stencil_slices(&self) -> usize {
        self.slice_table.iter().filter(|&&t| t != GENERAL).count()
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
        let table = *self.slice_table.get_unchecked(s);
        if table != GENERAL {
            return self.apply_stencil_slice(u, fx, fy, s, table as usize);
        }
        let start = *self.slice_start.get_unchecked(s);
        let width = *self.slice_width.get_unchecked(s) as usize;
        let (ux, uy) = (u[0].as_ptr(), u[1].as_ptr());
        let member = self.member.as_ptr().add(start);
        let b: [*const f64; 4] = std::array::from_fn(|c| self.block[c].as_ptr().add(start));
        let mut ax = F64x8::zero();
        let mut ay = F64x8::zero();
        for m in 0..width {
            let o = m * LANES;
            let j: [usize; LANES] = std::array::from_fn(|l| *member.add(o + l) as usize);
            let vx = F64x8::from_array(std::array::from_fn(|l| *ux.add(j[l])));
            let vy = F64x8::from_array(std::array::from_fn(|l| *uy.add(j[l])));
            let bl: [F64x8; 4] = std::array::from_fn(|c| F64x8::load(b[c].add(o)));
            (ax, ay) = member_term(bl, vx, vy, ax, ay);
        }
        self.write_live(fx, fy, s, &ax.to_array(), &ay.to_array());
    }

    /// `apply_slice` for a stencil slice: members first + offset_m.. loaded contiguously, one
    /// block per member shared by the 8 lanes (same sums in the same order as the general path).
    #[inline]
    unsafe fn apply_stencil_slice(
        &self,
        u: &[Vec<f64>],
        fx: *mut f64,
        fy: *mut f64,
        s: usize,
        t: usize,
    ) {
        let width = *self.slice_width.get_unchecked(s) as usize;
        let first = *self.lane_node.get_unchecked(s * LANES) as isize;
        let t0 = *self.table_start.get_unchecked(t);
        let (ux, uy) = (u[0].as_ptr(), u[1].as_ptr());
        let mut ax = F64x8::zero();
        let mut ay = F64x8::zero();
        for m in 0..width {
            let j0 = (first + *self.table_offset.get_unchecked(t0 + m)) as usize;
            let bl: [F64x8; 4] =
                std::array::from_fn(|c| F64x8::splat(*self.table_block[c].get_unchecked(t0 + m)));
            let (vx, vy) = (F64x8::load(ux.add(j0)), F64x8::load(uy.add(j0)));
            (ax, ay) = member_term(bl, vx, vy, ax, ay);
        }
        self.write_live(fx, fy, s, &ax.to_array(), &ay.to_array());
    }

    /// The displacement gradients (u_x,x, u_x,y, u_y,x, u_y,y) of the 8 stars of stencil slice
    /// s, lane by lane; None for a general slice.
    ///
    /// # Safety
    /// As for `apply_slice`.
    #[inline]
    pub unsafe fn gradient_stencil_slice(
        &self,
        u: &[Vec<f64>],
        s: usize,
    ) -> Option<[[f64; LANES]; 4]> {
        let t = *self.slice_table.get_unchecked(s);
        if t == GENERAL {
            return None;
        }
        let width = *self.slice_width.get_unchecked(s) as usize;
        let first = *self.lane_node.get_unchecked(s * LANES) as isize;
        let t0 = *self.table_start.get_unchecked(t as usize);
        let (ux, uy) = (u[0].as_ptr(), u[1].as_ptr());
        let mut g = [[0.0f64; LANES]; 4];
        for m in 0..width {
            let j0 = (first + *self.table_offset.get_unchecked(t0 + m)) as usize;
            let (wx, wy) = (
                *self.table_grad[0].get_unchecked(t0 + m),
                *self.table_grad[1].get_unchecked(t0 + m),
            );
            for l in 0..LANES {
                let (vx, vy) = (*ux.add(j0 + l), *uy.add(j0 + l));
                g[0][l] += wx * vx;
                g[1][l] += wy * vx;
                g[2][l] += wx * vy;
                g[3][l] += wy * vy;
            }
        }
        Some(g)
    }

    #[inline(always)]
    unsafe fn write_live(
        &self,
        fx: *mut f64,
        fy: *mut f64,
        s: usize,
        ax: &[f64; LANES],
        ay: &[f64; LANES],
    ) {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Stars on a 32 x 6 index grid, clouds of the 5-point shape listed in an order that varies
    /// from star to star, blocks equal up to round-off-sized noise.
    type Rows = (
        Vec<u32>,
        Vec<Vec<u32>>,
        Vec<Vec<[f64; 4]>>,
        Vec<Vec<[f64; 5]>>,
    );

    fn rows() -> Rows {
        let nx = 32usize;
        let stars: Vec<u32> = (nx as u32..(5 * nx) as u32).collect();
        let shape: [(isize, [f64; 4]); 5] = [
            (0, [-4.0, 0.5, 0.5, -4.0]),
            (-1, [1.0, 0.1, 0.2, 1.0]),
            (1, [1.0, -0.1, -0.2, 1.0]),
            (-(nx as isize), [1.1, 0.0, 0.3, 0.9]),
            (nx as isize, [0.9, 0.0, -0.3, 1.1]),
        ];
        let mut members = vec![];
        let mut blocks = vec![];
        let mut grads = vec![];
        // Central differences: d/dx from the x neighbours, d/dy from the y ones.
        let grad_shape: [[f64; 5]; 5] = [
            [0.0; 5],
            [-0.5, 0.0, 1.0, 0.0, 0.0],
            [0.5, 0.0, 1.0, 0.0, 0.0],
            [0.0, -0.5, 0.0, 0.0, 1.0],
            [0.0, 0.5, 0.0, 0.0, 1.0],
        ];
        for (k, &i) in stars.iter().enumerate() {
            let mut order: Vec<usize> = (0..5).collect();
            order.rotate_left(k % 5);
            members.push(
                order
                    .iter()
                    .map(|&m| (i as isize + shape[m].0) as u32)
                    .collect(),
            );
            let noise = 1.0 + 1e-14 * (k % 7) as f64;
            blocks.push(
                order
                    .iter()
                    .map(|&m| shape[m].1.map(|b| b * noise))
                    .collect(),
            );
            grads.push(
                order
                    .iter()
                    .map(|&m| grad_shape[m].map(|w| w * noise))
                    .collect(),
            );
        }
        (stars, members, blocks, grads)
    }

    #[test]
    fn stencil_rows_give_the_general_rows_results() {
        let (stars, members, blocks, grads) = rows();
        let build = || {
            RowSlices::build(
                &stars,
                |k| (&members[k][..], &blocks[k][..]),
                |k| &grads[k][..],
            )
        };
        let fast = build();
        assert_eq!(
            fast.stencil_slices(),
            fast.slices(),
            "every slice is a stencil"
        );
        assert_eq!(fast.table_start.len(), 2, "one shape, one table");
        let mut general = fast.clone();
        general.slice_table.fill(GENERAL);
        let n = 6 * 32;
        let u: Vec<Vec<f64>> = (0..2)
            .map(|d| {
                (0..n)
                    .map(|i| ((i * 7 + d * 3) % 11) as f64 * 1e-6)
                    .collect()
            })
            .collect();
        let apply = |r: &RowSlices| {
            let (mut fx, mut fy) = (vec![0.0; n], vec![0.0; n]);
            for s in 0..r.slices() {
                unsafe { r.apply_slice(&u, fx.as_mut_ptr(), fy.as_mut_ptr(), s) };
            }
            (fx, fy)
        };
        let (a, b) = (apply(&fast), apply(&general));
        assert_eq!(a, b, "stencil and general paths agree bit for bit");
        // Against the rows as given (before reordering and making blocks equal): round-off.
        for (k, &i) in stars.iter().enumerate() {
            let (mut rx, mut ry) = (0.0, 0.0);
            for (&j, bl) in members[k].iter().zip(&blocks[k]) {
                let (vx, vy) = (u[0][j as usize], u[1][j as usize]);
                rx += bl[0] * vx + bl[1] * vy;
                ry += bl[2] * vx + bl[3] * vy;
            }
            let i = i as usize;
            assert!((a.0[i] - rx).abs() <= 1e-12 * 1e-5 && (a.1[i] - ry).abs() <= 1e-12 * 1e-5);
            // The strain of the stencil path against the rows' own gradient weights.
            let (s, l) = (k / LANES, k % LANES);
            let g = unsafe { fast.gradient_stencil_slice(&u, s) }.expect("a stencil slice");
            let mut want = [0.0; 4];
            for (&j, w) in members[k].iter().zip(&grads[k]) {
                let (vx, vy) = (u[0][j as usize], u[1][j as usize]);
                want = [
                    want[0] + w[0] * vx,
                    want[1] + w[1] * vx,
                    want[2] + w[0] * vy,
                    want[3] + w[1] * vy,
                ];
            }
            for c in 0..4 {
                assert!(
                    (g[c][l] - want[c]).abs() <= 1e-12 * 1e-5,
                    "gradient {c} of star {k}"
                );
            }
        }
        assert!(unsafe { general.gradient_stencil_slice(&u, 0) }.is_none());
    }
}
