//! The FPM dynamic rows in the sliced ELLPACK layout of the bond store (SELL-8): slice s holds
//! the nodes 8s..8s+8 as a bond slice does (lanes of nodes without a row are not live), and
//! member m of lane l sits at
//! `slice_start + m * 8 + l`, so one pass over a slice evaluates 8 rows at once with contiguous
//! loads of the 2x2 coefficient blocks (a vector lane per star), as the bond loop does for PD
//! nodes. Each row still sums its members in cloud order, so the result does not depend on
//! how slices are shared among threads. Padding members carry zero blocks.
//!
//! Stencil slices (as for the bonds, `crate::stencil`): on a regular grid, the live lanes of a
//! slice of interior stars have the same cloud shape, so member m of every lane sits the same
//! index offset away and carries the same blocks up to round-off. Such a slice keeps one offset and
//! one block per member (a table shared by all slices of that shape) and loads the members'
//! displacements contiguously instead of gathering them. Blocks that agree to 1e-9 of the
//! row's largest are made equal; every table is one real star's operator, so consistency
//! (rigid motions, linear fields) holds to round-off, as for the rows as assembled.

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
    /// Star (operator index k) of each lane; u32::MAX for nodes that are no star and the
    /// padding of the last slice.
    pub lane_star: Vec<u32>,
    /// Node of each lane (node 8s + l: lane and node are the same index; the dummy 0 for
    /// padding lanes past the last node).
    pub lane_node: Vec<u32>,
    pub slice_start: Vec<usize>,
    pub slice_width: Vec<u32>,
    /// Member node and coefficient blocks [xx, xy, yx, yy] of each entry.
    pub member: Vec<u32>,
    pub block: [Vec<f64>; 4],
    /// Per slice, bit l set while lane l's row is live (it is dropped when its node switches
    /// to PD; lanes that are no star, or a massless one, never are).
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
    /// Rows of the stars `nodes` (star k at node nodes[k]) of a body of `n` nodes; `row(k)`
    /// gives its members and D x D blocks, empty for rows that are identically zero (massless
    /// boundary nodes), `grad(k)` its members' gradient weights. The blocks, the stencils and
    /// the vectorised kernels are 2D only: in 3D the slices keep the layout alone (which
    /// lanes are live, which nodes each reads), and the operator evaluates their rows star by
    /// star (`FpmOperator::apply_slice`).
    ///
    /// Slice s holds the nodes 8s..8s+8, as the bond slices do, whatever their kind: lanes of
    /// nodes without a row (PD nodes, massless ones) are not live. A row of the grid cut by
    /// such nodes then still gives stencil slices, whereas with slices of 8 consecutive stars
    /// every slice that skips a node (each grid row's ends, the PD zone's edge) would gather.
    pub fn build<'a, const D: usize>(
        nodes: &[u32],
        n: usize,
        row: impl Fn(usize) -> (&'a [u32], &'a [[[f64; D]; D]]),
        grad: impl Fn(usize) -> &'a [[f64; D]],
    ) -> Self {
        let planar = D == 2;
        let slices = n.div_ceil(LANES);
        let mut lane_star = vec![u32::MAX; slices * LANES];
        for (k, &i) in nodes.iter().enumerate() {
            lane_star[i as usize] = k as u32;
        }
        let len = |lane: usize| match lane_star[lane] {
            u32::MAX => 0,
            k => row(k as usize).0.len(),
        };
        let mut r = RowSlices {
            lane_node: (0..slices * LANES)
                .map(|k| if k < n { k as u32 } else { 0 })
                .collect(),
            slice_start: vec![0],
            ..Default::default()
        };
        for s in 0..slices {
            let width = (s * LANES..(s + 1) * LANES).map(len).max().unwrap_or(0);
            r.slice_width.push(width as u32);
            let start = *r.slice_start.last().unwrap();
            r.slice_start.push(start + width * LANES);
            r.lane_live.push(
                (0..LANES)
                    .filter(|&l| len(s * LANES + l) > 0)
                    .fold(0u8, |m, l| m | (1 << l)),
            );
        }
        let total = *r.slice_start.last().unwrap();
        r.member = vec![0; total];
        let planar_total = if planar { total } else { 0 };
        r.block = std::array::from_fn(|_| vec![0.0; planar_total]);
        // Gradient weights per entry, only while the stencils are found.
        let mut grads: [Vec<f64>; 2] = std::array::from_fn(|_| vec![0.0; planar_total]);
        for s in 0..slices {
            for l in 0..LANES {
                let lane = s * LANES + l;
                // Padding entries point at the lane's own node with zero blocks.
                for m in 0..r.slice_width[s] as usize {
                    r.member[r.slice_start[s] + m * LANES + l] = r.lane_node[lane];
                }
                if len(lane) == 0 {
                    continue;
                }
                let k = lane_star[lane] as usize;
                let (members, blocks) = row(k);
                let g = grad(k);
                for (m, (&node, b)) in members.iter().zip(blocks).enumerate() {
                    let e = r.slice_start[s] + m * LANES + l;
                    r.member[e] = node;
                    if !planar {
                        continue;
                    }
                    for c in 0..4 {
                        r.block[c][e] = b[c / 2][c % 2];
                    }
                    for (c, col) in grads.iter_mut().enumerate() {
                        col[e] = g.get(m).map_or(0.0, |w| w[c]);
                    }
                }
            }
        }
        let lens: Vec<usize> = (0..slices * LANES).map(len).collect();
        r.lane_star = lane_star;
        if planar {
            r.find_stencils(n, &lens, &grads);
        } else {
            r.slice_table = vec![GENERAL; slices];
            r.table_start = vec![0];
        }
        r
    }

    /// Mark the stencil slices (module doc) and make their lanes' blocks equal: every live
    /// lane has the same member offsets and, to `SAME`, the same blocks and gradient weights,
    /// and every lane's loads stay inside the body. The other lanes' entries then name the
    /// nodes those loads read (zero blocks), so that the dependencies of the slice see them.
    fn find_stencils(&mut self, n: usize, lens: &[usize], grads: &[Vec<f64>; 2]) {
        self.slice_table = vec![GENERAL; self.slices()];
        self.table_start = vec![0];
        let mut by_offsets: HashMap<Vec<isize>, Vec<u32>> = HashMap::new();
        for s in 0..self.slices() {
            let width = self.slice_width[s] as usize;
            let first = s * LANES;
            let live = self.lane_live[s];
            let is_live = |l: usize| live & (1 << l) != 0;
            let start = self.slice_start[s];
            if width == 0
                || first + LANES > n
                || !(0..LANES).all(|l| !is_live(l) || lens[first + l] == width)
            {
                continue;
            }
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
            let reference = (0..LANES).find(|&l| is_live(l)).expect("a live lane");
            let offsets: Vec<isize> = sorted[reference].iter().map(|&(o, _)| o).collect();
            let same_offsets = (0..LANES).filter(|&l| is_live(l)).all(|l| {
                sorted[l]
                    .iter()
                    .map(|&(o, _)| o)
                    .eq(offsets.iter().copied())
            });
            let inside = offsets.iter().all(|&o| {
                let (lo, hi) = (first as isize + o, (first + LANES - 1) as isize + o);
                lo >= 0 && hi < n as isize
            });
            if !(same_offsets && inside) {
                continue;
            }
            // Entry (m, l) of the stencil: member m in offset order of a live lane, or the
            // node that lane l's load of member m reads.
            let entry = |o: usize| -> Option<usize> {
                let (m, l) = (o / LANES, o % LANES);
                is_live(l).then(|| sorted[l][m].1)
            };
            let member: Vec<u32> = (0..width * LANES)
                .map(|o| match entry(o) {
                    Some(e) => self.member[e],
                    None => (first as isize + (o % LANES) as isize + offsets[o / LANES]) as u32,
                })
                .collect();
            let block: [Vec<f64>; 4] = std::array::from_fn(|c| {
                (0..width * LANES)
                    .map(|o| entry(o).map_or(0.0, |e| self.block[c][e]))
                    .collect()
            });
            let grad: [Vec<f64>; 2] = std::array::from_fn(|c| {
                (0..width * LANES)
                    .map(|o| entry(o).map_or(0.0, |e| grads[c][e]))
                    .collect()
            });
            // Blocks (and gradient weights) of lane l in offset order.
            let lane = |l: usize| -> Vec<[f64; 4]> {
                (0..width)
                    .map(|m| std::array::from_fn(|c| block[c][m * LANES + l]))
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
            let blocks = lane(reference);
            let agree = |a: &[[f64; 4]], b: &[[f64; 4]]| {
                let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
                a.iter()
                    .flatten()
                    .zip(b.iter().flatten())
                    .all(|(p, q)| (p - q).abs() <= SAME * scale)
            };
            let grad0 = lane_grad(reference);
            if !(0..LANES)
                .filter(|&l| is_live(l))
                .all(|l| agree(&blocks, &lane(l)) && agree(&grad0, &lane_grad(l)))
            {
                continue;
            }
            self.member[start..start + width * LANES].copy_from_slice(&member);
            let known = by_offsets.entry(offsets.clone()).or_default();
            let t = match known.iter().find(|&&t| {
                let r = self.table_start[t as usize]..self.table_start[t as usize + 1];
                let table: Vec<[f64; 4]> = r
                    .clone()
                    .map(|i| std::array::from_fn(|c| self.table_block[c][i]))
                    .collect();
                let table_grad: Vec<[f64; 4]> = r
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
            // Every lane carries the table's blocks (the general path, run on this slice, then
            // gives the stencil's sums in the live lanes).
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

    /// Drop the row of the star at `node` (it switched to PD).
    pub fn drop_row(&mut self, node: usize) {
        self.lane_live[node / LANES] &= !(1 << (node % LANES));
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
        self.write_live(fx, fy, s, ax, ay);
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
        self.write_live(fx, fy, s, ax, ay);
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
    unsafe fn write_live(&self, fx: *mut f64, fy: *mut f64, s: usize, ax: F64x8, ay: F64x8) {
        let live = *self.lane_live.get_unchecked(s);
        let first = *self.lane_node.get_unchecked(s * LANES) as usize;
        // Eight consecutive live rows: vector stores, which the kick's vector loads of f right
        // after can take from the store buffer (eight scalar stores cannot be forwarded to one
        // vector load: it would wait for them to reach the cache).
        if live == u8::MAX
            && *self.lane_node.get_unchecked(s * LANES + LANES - 1) as usize == first + LANES - 1
        {
            ax.store(fx.add(first));
            ay.store(fy.add(first));
            return;
        }
        let (ax, ay) = (ax.to_array(), ay.to_array());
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

    /// Stars on a 32 x 6 index grid (rows 1 to 4, a few nodes that are no star: PD nodes or
    /// massless ones), clouds of the 5-point shape listed in an order that varies from star to
    /// star, blocks equal up to round-off-sized noise.
    type Rows = (
        Vec<u32>,
        Vec<Vec<u32>>,
        Vec<Vec<[f64; 4]>>,
        Vec<Vec<[f64; 5]>>,
    );

    fn rows() -> Rows {
        let nx = 32usize;
        let stars: Vec<u32> = (nx as u32..(5 * nx) as u32)
            .filter(|i| ![45, 70, 71, 100, 127].contains(i))
            .collect();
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
        let n = 6 * 32;
        // The operator's layout: 2x2 blocks and the gradient weights alone.
        let square: Vec<Vec<[[f64; 2]; 2]>> = (blocks.iter())
            .map(|r| r.iter().map(|b| [[b[0], b[1]], [b[2], b[3]]]).collect())
            .collect();
        let gradient: Vec<Vec<[f64; 2]>> = (grads.iter())
            .map(|r| r.iter().map(|w| [w[0], w[1]]).collect())
            .collect();
        let build = || {
            RowSlices::build(
                &stars,
                n,
                |k| (&members[k][..], &square[k][..]),
                |k| &gradient[k][..],
            )
        };
        let fast = build();
        assert_eq!(
            fast.stencil_slices(),
            (0..fast.slices())
                .filter(|&s| fast.lane_live[s] != 0)
                .count(),
            "every slice with a row is a stencil, also those with nodes that are no star"
        );
        assert_eq!(
            fast.lane_live[70 / LANES],
            !0b1100_0000u8,
            "nodes 70, 71: no row"
        );
        assert_eq!(fast.table_start.len(), 2, "one shape, one table");
        let mut general = fast.clone();
        general.slice_table.fill(GENERAL);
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
            let (s, l) = (i / LANES, i % LANES);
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
        // Nodes that are no star keep their forces.
        for i in [0, 45, 70, 71, 100, 127, 191] {
            assert_eq!((a.0[i], a.1[i]), (0.0, 0.0), "node {i}");
        }
    }
}
