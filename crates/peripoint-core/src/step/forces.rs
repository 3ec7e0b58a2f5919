//! The force stages (PD bonds, FPM rows) of one slice of 8 nodes, which both executors call,
//! and their whole-body form with the second half kick, for the reference executor.

use super::verlet::{self, RangeViews};
use super::{MasslessMotion, Solved};
use crate::bonds::LANES;
use crate::error::Result;
use crate::pairs::PairKernel;
use crate::pd::{KernelMode, SliceKernel};
use crate::simulation::Simulation;
use crate::switching::Switching;

impl<const D: usize> Simulation<D> {
    /// Raw views of u, v, a and f for the node loops of a step.
    pub(crate) fn views(&mut self) -> RangeViews<D> {
        RangeViews {
            u: std::array::from_fn(|d| self.state.u[d].as_mut_ptr()),
            v: std::array::from_fn(|d| self.state.v[d].as_mut_ptr()),
            a: std::array::from_fn(|d| self.state.a[d].as_mut_ptr()),
            f: std::array::from_fn(|d| self.state.f[d].as_ptr()),
            inv_rho: self.body.inv_density.as_ptr(),
        }
    }

    /// The switching front to check in this step's bond loop: on checking steps only, and
    /// only while it holds nodes.
    pub(crate) fn switching_front(&self) -> Option<&Switching> {
        self.body.switching.as_ref().filter(|sw| {
            (self.state.step + 1).is_multiple_of(sw.setup.check_every) && sw.front_len() > 0
        })
    }

    /// The lanes of bond slice s that hold real nodes (not padding).
    pub(crate) fn real_lanes(&self, s: usize) -> u8 {
        let b = &self
            .body
            .pd
            .as_ref()
            .expect("bond slices need a bond store")
            .0;
        (0..LANES)
            .filter(|&l| (b.lane_node[s * LANES + l] as usize) < b.nodes)
            .fold(0u8, |m, l| m | (1 << l))
    }

    /// Stage "PD forces" of bond slice `sl` (its lanes `real` among the real nodes): the
    /// switching check of its front lanes on a checking step (`front`), then the bond forces of
    /// its PD lanes, breaking bonds as `mode` says. With `fuse_check`, a stencil slice with PD
    /// lanes runs the check inside its bond loop (the same bits: `SliceKernel::
    /// stencil_slice_checked`). Returns whether the slice has PD lanes to kick.
    ///
    /// # Safety
    /// No other thread may process slice `sl` meanwhile; `kernel` views this body's store and
    /// force arrays.
    #[inline(always)]
    pub(crate) unsafe fn pd_slice_forces(
        &self,
        kernel: &SliceKernel<D>,
        sl: usize,
        real: u8,
        mode: KernelMode,
        front: Option<&Switching>,
        fuse_check: bool,
    ) -> bool {
        let b = &self
            .body
            .pd
            .as_ref()
            .expect("PD forces need a bond store")
            .0;
        let active = b.lane_active[sl] & real != 0;
        if let Some(sw) = front.filter(|_| active && fuse_check) {
            if let Some((limit, lanes)) = sw.fused_check(sl) {
                if let Some(hits) =
                    kernel.stencil_slice_checked(&self.state.u, sl, mode, limit, lanes)
                {
                    sw.record_hits(sl, hits);
                    return true;
                }
            }
        }
        if let Some(sw) = front {
            sw.check_slice(b, &self.body.x, &self.state.u, sl);
        }
        if active {
            kernel.slice_in_mode(&self.body.x, &self.state.u, sl, mode);
        }
        active
    }

    /// Stage "FPM forces" of row slice `sl`: the force densities of its live rows (and with
    /// `energy` their strain-energy densities) into `force` and `energy_out`. Returns whether
    /// the slice has live rows to kick.
    ///
    /// # Safety
    /// No other thread may process slice `sl` meanwhile; `force` and `energy_out` point to this
    /// body's padded force and energy arrays.
    #[inline(always)]
    pub(crate) unsafe fn fpm_slice_forces(
        &self,
        sl: usize,
        force: &[*mut f64; D],
        energy_out: *mut f64,
        energy: bool,
    ) -> bool {
        let op = self.body.fpm.as_ref().expect("FPM forces need an operator");
        let rs = &op.row_slices;
        if rs.lane_live[sl] == 0 {
            return false;
        }
        op.apply_slice(&self.state.u, force, sl);
        if energy {
            op.energy_slice(&self.state.u, energy_out, sl);
        }
        true
    }

    /// `pd_slice_forces` over every bond slice, in order (the reference executor).
    ///
    /// # Safety
    /// The caller holds the body exclusively.
    pub(crate) unsafe fn pd_forces(&mut self, mode: KernelMode) {
        if let Some(pairs) = self.pair_kernel() {
            // The even bands, then the odd ones, then every node's reactions (`crate::pairs`).
            let bands = self.body.pairs.as_ref().map_or(0, |p| p.bands());
            for b in (0..bands).step_by(2).chain((1..bands).step_by(2)) {
                pairs.band(&self.body.x, &self.state.u, b, mode);
            }
            for s in 0..self.body.pd.as_ref().map_or(0, |(b, _)| b.slices()) {
                pairs.fold(s, mode.energy);
            }
            return;
        }
        let Some((store, _)) = self.body.pd.as_mut() else {
            return;
        };
        let kernel = SliceKernel::new(store, &mut self.state.f, &mut self.state.node_energy);
        for sl in 0..kernel.slices() {
            let real = self.real_lanes(sl);
            if real != 0 {
                self.pd_slice_forces(&kernel, sl, real, mode, self.switching_front(), false);
            }
        }
    }

    /// The pair kernel over this body's store and force arrays, where the body evaluates each
    /// bond once (`crate::pairs`). Valid while those arrays are neither moved nor resized.
    pub(crate) fn pair_kernel(&mut self) -> Option<PairKernel<D>> {
        let schedule = self.body.pairs.as_ref()?;
        let (store, _) = self.body.pd.as_mut()?;
        let s = &mut self.state;
        Some(PairKernel::new(
            store,
            schedule,
            &mut s.f,
            &mut s.node_energy,
            &mut s.f_reaction,
            &mut s.energy_reaction,
        ))
    }

    /// `fpm_slice_forces` over every row slice, in order (the reference executor).
    ///
    /// # Safety
    /// The caller holds the body exclusively.
    pub(crate) unsafe fn fpm_forces(&mut self, energy: bool) {
        let Some(slices) = self.body.fpm.as_ref().map(|op| op.row_slices.slices()) else {
            return;
        };
        let force: [*mut f64; D] = std::array::from_fn(|d| self.state.f[d].as_mut_ptr());
        let energy_out = self.state.node_energy.as_mut_ptr();
        for sl in 0..slices {
            self.fpm_slice_forces(sl, &force, energy_out, energy);
        }
    }

    /// The nodes whose forces the force stages compute: the PD lanes of the bond slices and
    /// the live rows of the FPM (not the massless boundary nodes, nor nodes without bonds).
    pub(crate) fn kicked_nodes(&self) -> Vec<usize> {
        let mut nodes = Vec::new();
        let mut add = |lane_node: &[u32], live: u8, s: usize| {
            for l in (0..LANES).filter(|&l| live & (1 << l) != 0) {
                let i = lane_node[s * LANES + l] as usize;
                if i < self.body.n {
                    nodes.push(i);
                }
            }
        };
        if let Some((b, _)) = &self.body.pd {
            for s in 0..b.slices() {
                add(&b.lane_node, b.lane_active[s] & self.real_lanes(s), s);
            }
        }
        if let Some(op) = &self.body.fpm {
            let rs = &op.row_slices;
            for s in 0..rs.slices() {
                add(&rs.lane_node, rs.lane_live[s], s);
            }
        }
        nodes
    }

    /// Stage "second half kick" of every node the force stages reached (the reference
    /// executor); false if a velocity is not finite.
    pub(crate) fn second_half_kick(&mut self) -> bool {
        let nodes = self.kicked_nodes();
        let k = [self.body.damping, self.body.dt];
        verlet::second_half_kick(
            &mut self.state.a,
            &mut self.state.v,
            &self.state.f,
            &self.body.inv_density,
            k,
            nodes.into_iter(),
        )
    }

    /// The traction stage on the calling thread (the reference executor): the solve, with the
    /// massless nodes' velocities written to v at once; the work of the tractions.
    ///
    /// # Safety
    /// As for `solve_tractions`.
    pub(crate) unsafe fn tractions_on_this_thread(&mut self, views: &RangeViews<D>) -> Result<f64> {
        if !self.solves_tractions() {
            return Ok(0.0);
        }
        let rhs = self.traction_rhs_at_new_time();
        let (mut motion, mut solved, mut scratch) =
            (MasslessMotion::default(), Vec::new(), Vec::new());
        let out = Solved {
            energy: self.state.node_energy.as_mut_ptr(),
            massless: &mut solved,
            motion: &mut motion,
        };
        let (work, iterations) = self.solve_tractions(views, &rhs, &mut scratch, out)?;
        self.exec.traction_solves.record(iterations);
        self.write_massless_motion(&mut motion, false);
        Ok(work)
    }

    /// The right-hand side of every traction condition at the new time (the reference
    /// executor; the team fills it in two parts at once).
    pub(crate) fn traction_rhs_at_new_time(&self) -> Vec<f64> {
        let op = self
            .body
            .fpm
            .as_ref()
            .expect("a traction solve needs an FPM operator");
        let groups = op.traction_groups();
        let rows = op.traction_rows(0..groups);
        let mut rhs = vec![0.0; op.massless_dofs().count()];
        op.traction_rhs(
            &self.state.u,
            self.state.time + self.body.dt,
            0..groups,
            &mut rhs[rows.clone()],
        );
        rhs.truncate(rows.end);
        rhs
    }
}
