//! A body (PD, FPM or both on one cloud) and its state: the one place that ties cloud, bonds,
//! material, loads and the integrator together. The time step's stages are in `crate::step`,
//! their scheduling on threads in `crate::runtime`.

use crate::bonds::BondStore;
use crate::bonds::LANES;
use crate::error::{PeriError, Result};
use crate::fpm::{BoundaryMode, Face, FpmOperator, TractionSolver, WeightParams};
use crate::geometry::{CrackSurface, NodeCloud};
use crate::loads::{BodyLoad, Motion, Prescribed};
use crate::material::{Elasticity, PdMaterial};
use crate::pd::{bond_forces, KernelMode};
use crate::step::verlet;
use crate::switching::{SwitchCounts, SwitchingSetup};

mod body;
mod builder;
mod checkpoint;
mod diagnostics;
mod state;

pub use checkpoint::EngineState;
pub use diagnostics::EnergySample;

/// How the FPM stable step was found: a proven lower bound of the stable step (the row sums of
/// `FpmOperator::spectral_bound`) or an estimate (the Arnoldi iteration of
/// `FpmOperator::spectral_radius`, which approaches the largest eigenvalue from below).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StableStep {
    Bound,
    Estimate,
}

use crate::runtime::Executor;
use body::Body;
use checkpoint::FreshBonds;
use diagnostics::EnergyLedger;
use state::State;

/// The peridynamic part of a body (bond-based).
pub struct PdModel<const D: usize> {
    /// The bond law (`Pmb`, `Bilinear`: `.into()`).
    pub material: PdMaterial,
    pub horizon: f64,
    /// Grid spacing for the partial-volume rule [m].
    pub spacing: f64,
    pub cuts: Vec<Box<dyn CrackSurface<D>>>,
    pub no_fail: Vec<bool>,
    pub breaking: bool,
    /// true: the families reach delta + dx/2, the bonds past delta weighted by the linear
    /// partial-volume rule (Ha & Bobaru 2010); false: no bond longer than delta, as LAMMPS
    /// PERI's neighbour list has (the bonds within dx/2 inside delta keep their weights).
    pub bonds_past_horizon: bool,
    /// Surface correction (`crate::surface`, the energy method): Some(M) scales the bonds so
    /// that each node's PD energy density of a uniaxial strain along each axis approaches the
    /// classical M eps^2 / 2, M [Pa] the uniaxial-strain modulus lambda + 2 mu of the body
    /// (9E/8 in 2D plane stress with nu = 1/3, 6E/5 in 3D with nu = 1/4). None: no correction.
    pub surface_correction: Option<f64>,
}

/// The Finite Point Method part of a body (linear elasticity in D = 2 or 3 dimensions; Oñate,
/// Perazzo & Miquel 2001).
pub struct FpmModel<const D: usize> {
    pub elastic: Elasticity,
    pub cloud_size: usize,
    pub weight: WeightParams,
    /// Scaling length of the local coordinates and the default boundary spacing [m].
    pub spacing: f64,
    /// Surfaces clouds may not reach across (pre-notches, declared cracks).
    pub cuts: Vec<Box<dyn CrackSurface<D>>>,
    /// Traction boundary faces (free edges and faces included, with t = 0).
    pub faces: Vec<Face<D>>,
    pub boundary: BoundaryMode,
}

/// Everything needed to set up a body: a PD model, an FPM model, or both on one cloud
/// (Shojaei et al. 2016): then `fpm_nodes` are FPM and every other node is PD. A PD node keeps
/// bonds to every node in its horizon whatever its kind; an FPM node's cloud may hold PD nodes
/// and uses their displacements. No overlap, no blending.
///
/// The case schema (python/peripoint/case.py) validates each value once: density > 0,
/// 0 < safety_factor <= 1, damping >= 0, energy_every >= 1, switching chi in [0, 1] and
/// check_every >= 1, finite loads and ramps that rise, and the arguments of the material,
/// grid and FPM-weight constructors (their docs say which); debug builds assert them. The
/// engine checks what depends on the body (node indices, coincident nodes, singular clouds,
/// the buffer against the horizon, the stable step, the threads of this machine).
pub struct BodySetup<const D: usize> {
    pub cloud: NodeCloud<D>,
    /// Mass density [kg/m^3] (of the first material when `materials` is given).
    pub density: f64,
    /// Several materials; None: the body is of one (`density`, `pd.material`, `fpm.elastic`).
    pub materials: Option<Materials>,
    pub pd: Option<PdModel<D>>,
    pub fpm: Option<FpmModel<D>>,
    /// The FPM nodes of a coupled body (ignored unless both models are given).
    pub fpm_nodes: Vec<u32>,
    pub loads: Vec<BodyLoad<D>>,
    pub prescribed: Vec<Prescribed>,
    pub initial_displacement: Option<[Vec<f64>; D]>,
    pub initial_velocity: Option<[Vec<f64>; D]>,
    /// Requested time step; None uses `safety_factor` x the stable step.
    pub dt: Option<f64>,
    pub safety_factor: f64,
    /// Mass-proportional damping [1/s]: a -= damping * v (0: none).
    pub damping: f64,
    /// Worker threads; 0 uses every core.
    pub threads: usize,
    /// Strain energy is evaluated every this many steps.
    pub energy_every: u64,
    /// Adaptive switching FPM -> PD of a coupled body (None: the partition stays fixed).
    pub switching: Option<SwitchingSetup>,
}

/// Several materials on one body: which one each node is of and, per material, its density, PD
/// bond law and FPM elasticity. The first material's are `BodySetup::density`,
/// `PdModel::material` and `FpmModel::elastic` (the builder checks it); a bond between two
/// materials takes the law of `PdMaterial::across`.
#[derive(Debug, Clone, PartialEq)]
pub struct Materials {
    /// Per node, its material (an index into the vectors below).
    pub of_node: Vec<u8>,
    /// Per material: mass density [kg/m^3].
    pub density: Vec<f64>,
    /// Per material: the PD bond law (empty for a body without PD).
    pub bond_law: Vec<PdMaterial>,
    /// Per material: the FPM elasticity (empty for a body without FPM).
    pub elastic: Vec<Elasticity>,
}

/// A body and its state, stepped by the reference executor (`step`) or the team (`run`).
pub struct Simulation<const D: usize> {
    pub(crate) body: Body<D>,
    pub(crate) state: State<D>,
    pub(crate) ledger: EnergyLedger,
    pub(crate) exec: Executor<D>,
    /// The bond arrays as they were when `keep_fresh_bonds` was called: checkpoints store
    /// only the entries that changed since (`bond_changes`).
    pub(crate) fresh_bonds: Option<FreshBonds>,
}

fn zeros<const D: usize>(n: usize) -> [Vec<f64>; D] {
    std::array::from_fn(|_| vec![0.0; n])
}

impl<const D: usize> Simulation<D> {
    /// Prescribed dofs at the current time: position and velocity set, acceleration zero.
    pub(crate) fn apply_prescribed(&mut self) {
        for p in &self.body.prescribed {
            let (u, v) = (
                &mut self.state.u[p.component],
                &mut self.state.v[p.component],
            );
            for &i in &p.nodes {
                let i = i as usize;
                match p.motion {
                    Motion::Displacement(val) => {
                        u[i] = val;
                        v[i] = 0.0;
                    }
                    Motion::Velocity(val) => v[i] = val,
                }
            }
        }
    }

    /// Internal forces (PD bonds with breaking, FPM rows), then a = (f + b)/rho - damping v;
    /// prescribed dofs get a = 0 and record their reaction -(f + b).
    fn update_forces(&mut self, with_energy: bool) {
        let mode = KernelMode {
            break_bonds: true,
            energy: with_energy,
        };
        internal_forces(
            &self.exec.pool,
            &mut self.body.pd,
            &self.body.fpm,
            &self.body.x,
            &self.state.u,
            &mut self.state.f,
            &mut self.state.node_energy,
            mode,
            &mut self.exec.force_scratch,
        );
        let (a, f, v, n, zeta, inv_rho) = (
            &mut self.state.a,
            &self.state.f,
            &self.state.v,
            self.body.n,
            self.body.damping,
            &self.body.inv_density,
        );
        self.exec
            .pool
            .install(|| verlet::accelerations(a, f, v, inv_rho, zeta, n));
        for l in &self.body.loads {
            let amplitude = l.amplitude.at(self.state.time);
            for &i in &l.nodes {
                let amp = amplitude * self.body.inv_density[i as usize];
                for d in 0..D {
                    self.state.a[d][i as usize] += amp * l.value[d];
                }
            }
        }
        for (p, r) in self
            .body
            .prescribed
            .iter()
            .zip(self.ledger.reaction.iter_mut())
        {
            for (k, &i) in p.nodes.iter().enumerate() {
                let i = i as usize;
                r[k] = -self.state.a[p.component][i] * self.body.density[i];
                self.state.a[p.component][i] = 0.0;
            }
        }
        self.zero_massless_acceleration();
    }

    /// Advance `steps` steps with the team executor (`crate::runtime`), which runs the stages
    /// of `step` on every thread of the pool; it allocates nothing beyond the energy history.
    pub fn run(&mut self, steps: u64) -> Result<()> {
        self.run_team(steps)
    }

    /// A displacement field given from outside must have n finite values per component.
    fn check_field(&self, u: &[Vec<f64>; D]) -> Result<()> {
        if u.iter()
            .any(|c| c.len() != self.body.n || c.iter().any(|v| !v.is_finite()))
        {
            return Err(PeriError::input(
                "u",
                format!("needs {} finite values per component", self.body.n),
            ));
        }
        Ok(())
    }

    fn evaluate(&mut self, u: &[Vec<f64>; D], energy: bool) -> Result<([Vec<f64>; D], Vec<f64>)> {
        self.check_field(u)?;
        let padded = self.padded();
        let mut up = zeros::<D>(padded);
        for d in 0..D {
            up[d][..self.body.n].copy_from_slice(&u[d]);
        }
        let mut f = zeros::<D>(padded);
        let mut e = vec![0.0; padded];
        let mode = KernelMode {
            break_bonds: false,
            energy,
        };
        internal_forces(
            &self.exec.pool,
            &mut self.body.pd,
            &self.body.fpm,
            &self.body.x,
            &up,
            &mut f,
            &mut e,
            mode,
            &mut (std::array::from_fn(|_| Vec::new()), Vec::new()),
        );
        for c in f.iter_mut() {
            c.truncate(self.body.n);
        }
        e.truncate(self.body.n);
        Ok((f, e))
    }

    /// Internal force density [N/m^3] for a displacement field, without breaking bonds (patch
    /// and ghost-force tests, user diagnostics). FPM boundary rows include the -(2/h) (D S u) n
    /// term of the traction equation; the applied traction is a load, not part of it.
    pub fn internal_force(&mut self, u: &[Vec<f64>; D]) -> Result<[Vec<f64>; D]> {
        Ok(self.evaluate(u, false)?.0)
    }

    /// Strain-energy density W_i [J/m^3] of every node for a displacement field.
    pub fn strain_energy_density(&mut self, u: &[Vec<f64>; D]) -> Result<Vec<f64>> {
        Ok(self.evaluate(u, true)?.1)
    }

    /// Whether the time loop evaluates each bond once, for both its ends (`crate::pairs`):
    /// pure-PD bodies with a law that only breaks bonds.
    pub fn evaluates_pairs(&self) -> bool {
        self.body.pairs.is_some()
    }

    /// Evaluate every bond from each of its ends from now on (the directed loop every body
    /// can take), to compare the two.
    pub fn use_directed_bonds(&mut self) {
        self.body.pairs = None;
        self.state.f_reaction = std::array::from_fn(|_| Vec::new());
        self.state.energy_reaction = Vec::new();
    }

    pub(crate) fn padded(&self) -> usize {
        self.body.padded()
    }

    /// Overwrite the velocity (initial conditions from outside, restarts); prescribed dofs
    /// keep their prescribed motion; records an energy sample.
    pub fn set_velocity(&mut self, v: &[Vec<f64>; D]) -> Result<()> {
        self.check_field(v)?;
        for d in 0..D {
            self.state.v[d][..self.body.n].copy_from_slice(&v[d]);
        }
        self.apply_prescribed();
        self.record_state_set_from_outside();
        Ok(())
    }

    /// Overwrite the displacement (static solutions, restarts); recomputes forces and records
    /// an energy sample.
    pub fn set_displacement(&mut self, u: &[Vec<f64>; D]) -> Result<()> {
        self.check_field(u)?;
        for d in 0..D {
            self.state.u[d][..self.body.n].copy_from_slice(&u[d]);
        }
        self.update_forces(true);
        self.record_state_set_from_outside();
        Ok(())
    }

    /// Stress tensor [Pa] at every node (FPM nodes; zero at PD nodes); `material::voigt` gives
    /// its components in the output order.
    pub fn stresses(&self) -> Vec<[[f64; D]; D]> {
        let mut out = vec![[[0.0; D]; D]; self.body.n];
        if let Some(op) = &self.body.fpm {
            let s = self.exec.pool.install(|| op.stresses(&self.state.u));
            for (k, &i) in op.stars().iter().enumerate() {
                if op.star_active[k] {
                    out[i as usize] = s[k];
                }
            }
        }
        out
    }

    /// The elastostatic system A u = rhs (loads at full amplitude, prescribed displacements as
    /// identity rows) in CSR form over the dofs D node + component. FPM rows as in
    /// `FpmOperator::static_system`; PD rows from the bonds linearised about the reference
    /// configuration: f_i = sum_j (w / |xi|) e e^T (u_j - u_i), e = xi/|xi|, the truss stiffness
    /// k_ij of the seed talk (Galvanetto et al. 2016 for FEM-PD). Broken bonds drop out.
    #[allow(clippy::type_complexity)]
    pub fn static_system(&self) -> Result<(Vec<usize>, Vec<u32>, Vec<f64>, Vec<f64>)> {
        let n = self.body.n;
        let b = self.load_density(f64::INFINITY);
        let mut fixed = vec![None; D * n];
        for p in &self.body.prescribed {
            match p.motion {
                Motion::Displacement(v) => {
                    for &i in &p.nodes {
                        fixed[D * i as usize + p.component] = Some(v);
                    }
                }
                Motion::Velocity(_) => {
                    return Err(PeriError::input(
                        "constraint",
                        "a static solve takes prescribed displacements only",
                    ))
                }
            }
        }
        let mut rows: Vec<Vec<(u32, f64)>> = vec![Vec::new(); D * n];
        let mut rhs = vec![0.0; D * n];
        if let Some(op) = &self.body.fpm {
            let bs: Vec<Vec<f64>> = (0..D).map(|d| b[d].clone()).collect();
            let (ptr, col, val, r) = op.static_system(n, &bs, &vec![None; D * n]);
            for dof in 0..D * n {
                if ptr[dof + 1] > ptr[dof] {
                    rows[dof] = (ptr[dof]..ptr[dof + 1]).map(|e| (col[e], val[e])).collect();
                    rhs[dof] = r[dof];
                }
            }
        }
        if let Some((bonds, _)) = &self.body.pd {
            for i in (0..n).filter(|&i| !self.body.is_fpm[i]) {
                let mut diag = [[0.0; D]; D];
                let mut entries = vec![Vec::new(); D];
                for (j, inv_len, w) in bonds.intact_bonds(i) {
                    let e: [f64; D] =
                        std::array::from_fn(|d| (self.body.x[d][j] - self.body.x[d][i]) * inv_len);
                    for c in 0..D {
                        for d in 0..D {
                            let k = w * inv_len * e[c] * e[d];
                            entries[c].push(((D * j + d) as u32, k));
                            diag[c][d] -= k;
                        }
                    }
                }
                for c in 0..D {
                    for d in 0..D {
                        entries[c].push(((D * i + d) as u32, diag[c][d]));
                    }
                    rows[D * i + c] = std::mem::take(&mut entries[c]);
                    rhs[D * i + c] = -b[c][i];
                }
            }
        }
        if self.body.fpm.is_none() && self.body.pd.is_none() {
            return Err(PeriError::input("run.kind", "nothing to solve"));
        }
        for (dof, v) in fixed.iter().enumerate() {
            if let Some(v) = v {
                rows[dof] = vec![(dof as u32, 1.0)];
                rhs[dof] = *v;
            }
        }
        let mut ptr = vec![0usize];
        let (mut col, mut val) = (Vec::new(), Vec::new());
        for r in rows {
            for (c, v) in r {
                col.push(c);
                val.push(v);
            }
            ptr.push(col.len());
        }
        Ok((ptr, col, val, rhs))
    }

    /// The body loads at time t as a force density per node and component [N/m^3].
    pub fn load_density(&self, t: f64) -> [Vec<f64>; D] {
        let mut b = zeros::<D>(self.body.n);
        for l in &self.body.loads {
            let amp = l.amplitude.at(t);
            for &i in &l.nodes {
                for d in 0..D {
                    b[d][i as usize] += amp * l.value[d];
                }
            }
        }
        b
    }

    /// Work of the loads at time t on the current displacement, sum F . u [J]: body loads over
    /// the node volumes and, under traction collocation, face tractions over the face areas
    /// 2 V / h_f. For a static solution of linear elasticity it equals twice the strain energy
    /// (Clapeyron), a check of the discretisation.
    pub fn load_work(&self, t: f64) -> f64 {
        let b = self.load_density(t);
        let mut w: f64 = (0..self.body.n)
            .map(|i| {
                (0..D).map(|d| b[d][i] * self.state.u[d][i]).sum::<f64>() * self.body.volume[i]
            })
            .sum();
        if let Some(op) = &self.body.fpm {
            if op.mode == BoundaryMode::Collocation {
                for f in &op.faces {
                    let i = f.node as usize;
                    let area = 2.0 * self.body.volume[i] / f.spacing;
                    w += f.amplitude.at(t)
                        * (f.traction[0] * self.state.u[0][i] + f.traction[1] * self.state.u[1][i])
                        * area;
                }
            }
        }
        w
    }

    /// Worst FPM cloud condition number and the node where it occurs.
    pub fn fpm_condition(&self) -> Option<(f64, u32)> {
        self.body
            .fpm
            .as_ref()
            .map(|op| (op.rows.worst_condition, op.rows.worst_node))
    }
    pub fn dt_stable_pd(&self) -> f64 {
        self.body.dt_stable_pd
    }
    pub fn dt_stable_fpm(&self) -> f64 {
        self.body.dt_stable_fpm
    }

    /// Whether `dt_stable_fpm` is a proven lower bound of the stable step or an estimate
    /// (None without FPM).
    pub fn dt_stable_fpm_from(&self) -> Option<StableStep> {
        self.body.dt_stable_fpm_from
    }
    /// Node kind: 0 = PD, 1 = FPM.
    pub fn node_kind(&self) -> Vec<u8> {
        self.body.is_fpm.iter().map(|&f| f as u8).collect()
    }
    pub fn volumes(&self) -> &[f64] {
        &self.body.volume[..self.body.n]
    }

    pub fn nodes(&self) -> usize {
        self.body.n
    }
    pub fn dt(&self) -> f64 {
        self.body.dt
    }
    pub fn dt_stable(&self) -> f64 {
        self.body.dt_stable
    }
    pub fn time(&self) -> f64 {
        self.state.time
    }
    pub fn steps_done(&self) -> u64 {
        self.state.step
    }
    pub fn threads(&self) -> usize {
        self.exec.pool.current_num_threads()
    }
    pub fn material(&self) -> Option<PdMaterial> {
        self.body.pd.as_ref().map(|(_, m)| *m)
    }
    /// The nodes of each prescribed motion, in the order of its reactions (`EngineState`).
    pub fn prescribed_nodes(&self) -> impl Iterator<Item = &[u32]> + '_ {
        self.body.prescribed.iter().map(|p| &p.nodes[..])
    }
    pub fn bonds(&self) -> Option<&BondStore> {
        self.body.pd.as_ref().map(|(b, _)| b)
    }
    pub fn damage(&self) -> Vec<f64> {
        self.body
            .pd
            .as_ref()
            .map_or_else(|| vec![0.0; self.body.n], |(b, _)| b.damage())
    }
    pub fn displacement(&self) -> [&[f64]; D] {
        std::array::from_fn(|d| &self.state.u[d][..self.body.n])
    }
    pub fn velocity(&self) -> [&[f64]; D] {
        std::array::from_fn(|d| &self.state.v[d][..self.body.n])
    }
    pub fn external_work(&self) -> f64 {
        self.ledger.external_work
    }
    /// Where the time loop's time went so far: (phase, seconds of thread 0).
    pub fn phase_seconds(&self) -> Vec<(&'static str, f64)> {
        crate::runtime::clock::PHASE_NAMES
            .iter()
            .copied()
            .zip(self.exec.phase_seconds)
            .collect()
    }
    /// The traction solves of the massless FPM boundary nodes in the time loop so far, with
    /// their iterations (`fpm::block_solver`).
    pub fn traction_solves(&self) -> crate::fpm::SolveCounts {
        self.exec.traction_solves
    }
    /// How the FPM traction conditions are solved (None without any).
    pub fn traction_solver(&self) -> Option<TractionSolver> {
        self.body.fpm.as_ref().and_then(|op| op.traction_solver())
    }
    /// Solve the FPM traction conditions by `method` from now on instead of the one their band
    /// chose (`FpmOperator::set_traction_solver`): for comparing the two.
    pub fn set_traction_solver(&mut self, method: TractionSolver) -> Result<()> {
        match &mut self.body.fpm {
            Some(op) => op.set_traction_solver(method),
            None => Ok(()),
        }
    }
    /// Where the setup's time went: (part, seconds), in the order `Simulation::new` ran them.
    pub fn setup_seconds(&self) -> &[(&'static str, f64)] {
        &self.exec.setup_seconds
    }
    /// Switch events so far (all zero without switching).
    pub fn switch_counts(&self) -> SwitchCounts {
        self.body
            .switching
            .as_ref()
            .map_or_else(SwitchCounts::default, |s| s.counts)
    }
}

/// f = PD bond forces and/or FPM rows for displacement u (and the strain-energy density).
#[allow(clippy::too_many_arguments)]
fn internal_forces<const D: usize>(
    pool: &rayon::ThreadPool,
    pd: &mut Option<(BondStore, PdMaterial)>,
    fpm: &Option<FpmOperator<D>>,
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    f: &mut [Vec<f64>; D],
    e: &mut [f64],
    mode: KernelMode,
    scratch: &mut ([Vec<f64>; D], Vec<f64>),
) {
    let fpm_part = |op: &FpmOperator<D>, f: &mut [Vec<f64>], e: &mut [f64]| {
        op.apply(u, f);
        if mode.energy {
            op.energy_density(u, e);
        }
    };
    match (pd, fpm) {
        (Some((bonds, _)), Some(op)) => {
            // Both parts in one parallel region: the FPM rows beside the bond loop keep both
            // threads busy instead of leaving one asleep through the FPM part.
            let (sf, se) = scratch;
            if sf[0].len() != f[0].len() {
                *sf = std::array::from_fn(|_| vec![0.0; f[0].len()]);
                *se = vec![0.0; e.len()];
            }
            pool.install(|| {
                rayon::join(
                    || bond_forces(bonds, x, u, f, e, mode),
                    || fpm_part(op, &mut sf[..], se),
                )
            });
            for (&s, _) in op.stars().iter().zip(&op.star_active).filter(|(_, &a)| a) {
                let s = s as usize;
                for d in 0..D {
                    f[d][s] = sf[d][s];
                }
                if mode.energy {
                    e[s] = se[s];
                }
            }
        }
        (Some((bonds, _)), None) => pool.install(|| bond_forces(bonds, x, u, f, e, mode)),
        (None, Some(op)) => pool.install(|| fpm_part(op, &mut f[..], e)),
        (None, None) => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{regular_grid_2d, Centring};

    #[test]
    fn an_unstable_step_is_stopped_with_the_step_named() {
        let (cloud, h) = regular_grid_2d([0.0, 0.0], [0.02, 0.01], [20, 10], Centring::Cell, 1e-3);
        let n = cloud.len();
        let mut u0 = [vec![0.0; n], vec![0.0; n]];
        u0[0][n / 2] = 1e-9; // a tiny kick that an unstable scheme amplifies
        let mut sim = Simulation::new(BodySetup {
            cloud,
            density: 2235.0,
            materials: None,
            pd: Some(PdModel {
                material: crate::material::Pmb::plane_stress(65e9, 204.0, 1e-3, 3e-3).into(),
                horizon: 3e-3,
                spacing: h[0],
                cuts: vec![],
                no_fail: vec![false; n],
                breaking: false,
                bonds_past_horizon: true,
                surface_correction: None,
            }),
            fpm: None,
            fpm_nodes: vec![],
            damping: 0.0,
            loads: vec![],
            prescribed: vec![],
            initial_displacement: Some(u0),
            initial_velocity: None,
            dt: None,
            safety_factor: 0.8,
            threads: 1,
            energy_every: 5,
            switching: None,
        })
        .unwrap();
        // Bypass the refusal (the public API never allows this) to provoke the instability.
        sim.body.dt = 5.0 * sim.body.dt_stable;
        let err = sim.run(10_000).unwrap_err();
        match err {
            PeriError::Diverged { step, .. } => assert!(step > 0 && step < 10_000),
            other => panic!("expected a divergence error, got {other}"),
        }
        assert!(err.to_string().contains("step"), "{err}");
    }
}
