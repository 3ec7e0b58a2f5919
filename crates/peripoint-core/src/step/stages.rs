//! The stages of a time step other than the force loops (`crate::step` lists them all): the
//! bookkeeping at the step's start, the prescribed motion and the traction solve, the switch,
//! and the bookkeeping at its end. Each executor calls them (`Simulation::step`, the team's
//! `run_team`).

use super::verlet::{self, RangeViews};
use crate::error::{PeriError, Result};
use crate::fpm::Face;
use crate::loads::{BodyLoad, Motion};
use crate::simulation::Simulation;

/// Velocities v = (u - u_old) / dt and drifts u + dt v of the massless nodes after a traction
/// solve, in the order of `FpmOperator::massless`. Nothing reads them during a step (a
/// massless node has no kinetic energy, and the next solve replaces the drift), so they may
/// stay packed: v and `u_next` need them only when a massless node switches to PD or the run
/// returns, which spares the time loop stores to the boundary nodes' scattered cache lines.
#[derive(Default)]
pub(crate) struct MasslessMotion<const D: usize> {
    pub(crate) v: Vec<[f64; D]>,
    pub(crate) drift: Vec<[f64; D]>,
}

impl<const D: usize> MasslessMotion<D> {
    pub(crate) fn clear(&mut self) {
        self.v.clear();
        self.drift.clear();
    }
}

/// Where the traction solve leaves what it found besides the massless displacements.
pub(crate) struct Solved<'a, const D: usize> {
    /// Strain-energy densities (written on energy-sampling steps).
    pub(crate) energy: *mut f64,
    /// The massless displacements solved for.
    pub(crate) massless: &'a mut Vec<[f64; D]>,
    /// Their velocities and drifts.
    pub(crate) motion: &'a mut MasslessMotion<D>,
}

impl<const D: usize> Simulation<D> {
    /// Stage "switch": switch the nodes the front check, the strain scan (`Switching::
    /// strain_reaches`, every `scan_every` steps, here) and the bond loop asked for, and cut
    /// the force plan anew when the kinds changed. `motion`: the massless nodes' motion of
    /// this step, which v and the next step's displacements get before a massless node
    /// switches.
    pub(crate) fn commit_switches(&mut self, motion: &mut MasslessMotion<D>) -> Result<()> {
        let scanned = self.strain_scan();
        let (Some(sw), Some((store, _))) = (&mut self.body.switching, &mut self.body.pd) else {
            return Ok(());
        };
        if let Some(found) = scanned {
            sw.add_scanned(found);
        }
        let new = sw.commit(store, &self.body.x, &self.state.u)?;
        if !new.is_empty() {
            if new.iter().any(|&i| self.body.massless[i]) {
                self.write_massless_motion(motion, true);
            }
            self.apply_switches(&new)?;
        }
        Ok(())
    }

    /// On the steps the strain scan runs (`SwitchingSetup::scan_every`), the FPM nodes off the
    /// front whose strain reaches the threshold (`Switching::strain_reaches`); None otherwise.
    fn strain_scan(&self) -> Option<Vec<usize>> {
        let (sw, op) = (self.body.switching.as_ref()?, self.body.fpm.as_ref()?);
        let every = sw.setup.scan_every;
        if every == 0 || !(self.state.step + 1).is_multiple_of(every) {
            return None;
        }
        let stars = op.stars();
        let found = (0..stars.len())
            .filter(|&k| op.star_active[k] && sw.scans(stars[k] as usize))
            .filter(|&k| sw.strain_reaches(&op.gradient(k, &self.state.u)))
            .map(|k| stars[k] as usize)
            .collect();
        Some(found)
    }

    /// Write the packed motion of the massless nodes (`MasslessMotion`) to v and, with
    /// `drift`, to the next step's displacements (phase 3, before the buffers swap), and
    /// empty it: the massless set must not have changed since the solve that computed it.
    pub(crate) fn write_massless_motion(&mut self, motion: &mut MasslessMotion<D>, drift: bool) {
        let Some(op) = &self.body.fpm else { return };
        if motion.v.is_empty() {
            return;
        }
        debug_assert_eq!(motion.v.len(), op.massless.len());
        for ((&i, v), d) in op.massless.iter().zip(&motion.v).zip(&motion.drift) {
            let i = i as usize;
            for c in 0..D {
                self.state.v[c][i] = v[c];
                if drift {
                    self.exec.u_next[c][i] = d[c];
                }
            }
        }
        motion.v.clear();
        motion.drift.clear();
    }

    /// What turning the FPM nodes `new` into PD nodes means outside the bond store: their
    /// rows are dropped, and boundary nodes leave the traction solve for the PD loading (their
    /// faces' tractions become the PD body force t / h_f on them, the traction of a surface layer one
    /// spacing thick; they get the mass
    /// of their full cell; their work counts with the body loads from now on). The force
    /// chunks are cut anew when the PD zone has grown by a tenth.
    pub(crate) fn apply_switches(&mut self, new: &[usize]) -> Result<()> {
        let op = self
            .body
            .fpm
            .as_mut()
            .expect("switching needs an FPM operator");
        for &i in new {
            self.body.is_fpm[i] = false;
            op.drop_row(self.body.star_of[i] as usize);
        }
        let released: Vec<u32> = new
            .iter()
            .filter(|&&i| self.body.massless[i])
            .map(|&i| i as u32)
            .collect();
        if !released.is_empty() {
            op.release_massless(self.body.n, &released)?;
            for &i in &released {
                let i = i as usize;
                self.body.massless[i] = false;
                self.body.volume[i] = self.body.full_volume[i];
            }
            // The loaded faces of the released nodes, node by node in the order of `released`
            // and each node's in face order: one pass over the faces for all of them.
            let order: std::collections::HashMap<u32, usize> =
                released.iter().enumerate().map(|(k, &i)| (i, k)).collect();
            let mut loaded: Vec<(usize, &Face<D>)> = (op.faces.iter())
                .filter(|f| f.traction != [0.0; D])
                .filter_map(|f| order.get(&f.node).map(|&k| (k, f)))
                .collect();
            loaded.sort_by_key(|&(k, _)| k);
            for (_, f) in loaded {
                self.body.loads.push(BodyLoad {
                    nodes: vec![f.node],
                    value: std::array::from_fn(|d| f.traction[d] / f.spacing),
                    amplitude: f.amplitude,
                });
            }
            self.body.loaded_faces = op.loaded_massless_faces();
            self.state.massless_old.resize(op.massless.len(), [0.0; D]);
            // Fewer massless dofs now: an item that read one of them may no longer need to
            // wait for the traction solve, but waiting stays correct and spares recomputing
            // the dependencies (every bond) at each release. A released node drifts with its
            // bond slice's item from now on; one without a bond lane drifts in phase 3.
            let store = &self
                .body
                .pd
                .as_ref()
                .expect("switching needs a bond store")
                .0;
            if let Some(plan) = self.exec.plan.as_mut() {
                plan.uncovered.extend(
                    released
                        .iter()
                        .filter(|&&i| store.lane_of[i as usize] == u32::MAX),
                );
            }
        }
        // Every bond slice that may get a PD lane is in the plan already (dormant), and a row
        // slice whose last row died is skipped: the chunks are cut anew only when the PD zone
        // has grown enough to unbalance them.
        if let Some(mut plan) = self.exec.plan.take() {
            if plan.outgrown(new.len()) {
                plan.cut(self, self.exec.pool.current_num_threads());
            }
            self.exec.plan = Some(plan);
        }
        Ok(())
    }

    /// A massless node has no acceleration. Only the whole-body force pass and a state restore
    /// write a massless node's a (no force item owns the node, no body load acts on it), so
    /// they call this and the steps need not.
    pub(crate) fn zero_massless_acceleration(&mut self) {
        if let Some(op) = &self.body.fpm {
            for &i in &op.massless {
                for d in 0..D {
                    self.state.a[d][i as usize] = 0.0;
                }
            }
        }
    }

    /// Stage "bookkeeping at the start": what needs the state at the step's start: the work of
    /// the body loads over the step (trapezoidal in the amplitude, exact for a step load), the
    /// prescribed and massless displacements, and whether the step samples the energy.
    /// `solved`: the massless displacements after the last traction solve, if the executor
    /// kept them; they are the ones at this step's start unless nodes left the massless set
    /// since.
    pub(crate) fn begin_step(&mut self, solved: Option<&mut Vec<[f64; D]>>) {
        let (dt, t0) = (self.body.dt, self.state.time);
        let mut work = 0.0;
        for l in &self.body.loads {
            let amp = 0.5 * (l.amplitude.at(t0) + l.amplitude.at(t0 + dt));
            for i in l.nodes.iter().map(|&i| i as usize) {
                if !self.ledger.owned.contains(&i) {
                    continue;
                }
                let du: f64 = (0..D)
                    .map(|d| l.value[d] * dt * (self.state.v[d][i] + 0.5 * dt * self.state.a[d][i]))
                    .sum();
                work += amp * du * self.body.volume[i];
            }
        }
        self.ledger.step_work = work;
        for (p, old) in self
            .body
            .prescribed
            .iter()
            .zip(self.ledger.presc_old.iter_mut())
        {
            for (o, &i) in old.iter_mut().zip(&p.nodes) {
                *o = self.state.u[p.component][i as usize];
            }
        }
        if let Some(op) = &self.body.fpm {
            match solved {
                Some(new) if new.len() == op.massless.len() && !new.is_empty() => {
                    std::mem::swap(&mut self.state.massless_old, new);
                }
                _ => {
                    for (k, &i) in op.massless.iter().enumerate() {
                        self.state.massless_old[k] =
                            std::array::from_fn(|c| self.state.u[c][i as usize]);
                    }
                }
            }
        }
        self.ledger.energy_now = (self.state.step + 1).is_multiple_of(self.ledger.energy_every);
    }

    /// Stage "prescribed motion": the prescribed dofs at the new time (u and v set).
    ///
    /// # Safety
    /// Writes u and v of the prescribed nodes through `views`; nobody may read or write those
    /// entries meanwhile (the force items that read them wait for the traction stage).
    pub(crate) unsafe fn prescribe(&self, views: &RangeViews<D>) {
        for p in &self.body.prescribed {
            for &i in &p.nodes {
                let i = i as usize;
                match p.motion {
                    Motion::Displacement(val) => {
                        *views.u[p.component].add(i) = val;
                        *views.v[p.component].add(i) = 0.0;
                    }
                    Motion::Velocity(val) => *views.v[p.component].add(i) = val,
                }
            }
        }
    }

    /// Whether the step solves the traction conditions of massless FPM boundary nodes.
    pub(crate) fn solves_tractions(&self) -> bool {
        self.body
            .fpm
            .as_ref()
            .is_some_and(|op| !op.massless.is_empty() && op.traction_groups() > 0)
    }

    /// Stage "traction solve": the massless FPM boundary dofs from the traction conditions
    /// (Oñate et al. 2001: the boundary rows D S u . n = t at the nodes without mass), given
    /// the right-hand side `rhs` of every row (`FpmOperator::traction_rhs` at the new time);
    /// returns the work of the tractions over the step, t . du over each face's area 2 V / h_f,
    /// and the iterations of the solve; or the error of an iterative solve that did not
    /// converge. The massless nodes' velocities v = (u - u_old) / dt and next drifts (a = 0:
    /// they move at the velocity of the step) go to `out.motion`, the displacements solved for
    /// to `out.massless`, and on an energy-sampling step their strain energy to `out.energy`.
    /// An iterative solve starts from the drift of the last solution, u + dt v, off by
    /// O(dt^2 a): the reference executor's drift leaves it in u, the team keeps it packed in
    /// `out.motion` (`MasslessMotion`) and puts it in u here, so that both start from the same
    /// bits (the banded LU overwrites it).
    ///
    /// # Safety
    /// Writes u of the massless nodes through `views`; no force item that reads them may run
    /// before this returns (the plan's dependent items wait for it).
    pub(crate) unsafe fn solve_tractions(
        &self,
        views: &RangeViews<D>,
        rhs: &[f64],
        scratch: &mut Vec<f64>,
        out: Solved<D>,
    ) -> Result<(f64, usize)> {
        let op = self
            .body
            .fpm
            .as_ref()
            .expect("a traction solve needs an FPM operator");
        let (t0, dt) = (self.state.time, self.body.dt);
        let drift = &out.motion.drift;
        if drift.len() == op.massless.len() {
            for (&i, d) in op.massless.iter().zip(drift) {
                for (c, &dc) in d.iter().enumerate() {
                    *views.u[c].add(i as usize) = dc;
                }
            }
        }
        let iterations = op.solve_traction_rhs_into(
            rhs,
            |dof| *views.u[dof % D].add(dof / D),
            scratch,
            |dof, val| *views.u[dof % D].add(dof / D) = val,
        )?;
        // Over packed arrays (the divisions vectorise), kept there (`MasslessMotion`).
        let old = &self.state.massless_old;
        let solved = out.massless;
        solved.clear();
        solved.extend(
            op.massless
                .iter()
                .map(|&i| std::array::from_fn(|c| *views.u[c].add(i as usize))),
        );
        let MasslessMotion { v, drift } = out.motion;
        v.clear();
        v.extend(
            solved
                .iter()
                .zip(old)
                .map(|(u, o)| std::array::from_fn(|c| (u[c] - o[c]) / dt)),
        );
        drift.clear();
        drift.extend(solved.iter().zip(v.iter()).map(|(u, v)| {
            std::array::from_fn::<f64, D, _>(|c| {
                verlet::drift(u[c], verlet::half_kick(v[c], 0.0, 0.5 * dt), dt)
            })
        }));
        if self.ledger.energy_now {
            op.massless_energy(&self.state.u, out.energy);
        }
        let mut work = 0.0;
        for &(fi, k) in &self.body.loaded_faces {
            let f = &op.faces[fi as usize];
            let amp = 0.5 * (f.amplitude.at(t0) + f.amplitude.at(t0 + dt));
            let area = 2.0 * self.body.volume[f.node as usize] / f.spacing;
            let (u, o) = (solved[k as usize], old[k as usize]);
            for c in 0..D {
                work += amp * f.traction[c] * (u[c] - o[c]) * area;
            }
        }
        Ok((work, iterations))
    }

    /// Stage "bookkeeping at the end": body loads and prescribed dofs on top of the
    /// element-wise kick, the work of the step, and the checks of an energy-sampling step (a
    /// crack that reached an FPM node, runaway energy); `finite`: whether the kick found every
    /// velocity finite.
    pub(crate) fn end_step(&mut self, finite: bool, traction_work: f64) -> Result<()> {
        let dt = self.body.dt;
        self.state.time += dt;
        self.state.step += 1;
        for l in &self.body.loads {
            let amplitude = l.amplitude.at(self.state.time);
            for &i in &l.nodes {
                let amp = amplitude * self.body.inv_density[i as usize];
                for d in 0..D {
                    let da = amp * l.value[d];
                    self.state.a[d][i as usize] += da;
                    let v = &mut self.state.v[d][i as usize];
                    *v = verlet::half_kick(*v, da, 0.5 * dt);
                }
            }
        }
        // Prescribed dofs: reaction -(f + b), zero acceleration; the work of the reactions is
        // trapezoidal over the step.
        std::mem::swap(&mut self.ledger.reaction, &mut self.ledger.reaction_old);
        let mut work = self.ledger.step_work + traction_work;
        for (k, p) in self.body.prescribed.iter().enumerate() {
            for (m, &i) in p.nodes.iter().enumerate() {
                let i = i as usize;
                self.ledger.reaction[k][m] = -self.state.a[p.component][i] * self.body.density[i];
                self.state.a[p.component][i] = 0.0;
                if !self.ledger.owned.contains(&i) {
                    continue;
                }
                let du = self.state.u[p.component][i] - self.ledger.presc_old[k][m];
                work += 0.5
                    * (self.ledger.reaction_old[k][m] + self.ledger.reaction[k][m])
                    * du
                    * self.body.volume[i];
            }
        }
        self.ledger.external_work += work;
        self.apply_prescribed();
        if !finite {
            return Err(PeriError::Diverged {
                step: self.state.step,
                time: self.state.time,
                what: "a velocity became NaN or infinite".into(),
            });
        }
        if self.ledger.energy_now {
            self.record_energy_sample()?;
        }
        Ok(())
    }
}
