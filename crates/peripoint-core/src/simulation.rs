//! A body (PD, FPM or both on one cloud) and its state: the one place that ties cloud, bonds,
//! material, loads and the integrator together. The time step's stages are in `crate::step`,
//! their scheduling on threads in `crate::runtime`.

use crate::bonds::LANES;
use crate::bonds::{BondSpec, BondStore};
use crate::error::{PeriError, Result};
use crate::fpm::{BoundaryMode, Face, FpmOperator, WeightParams};
use crate::geometry::Segment;
use crate::geometry::{CrackSurface, NodeCloud};
use crate::loads::{self, BodyLoad, Motion, Prescribed};
use crate::material::{Elasticity, PdMaterial};
use crate::neighbours::find_families;
use crate::pd::{bond_forces, KernelMode};
use crate::step::verlet;
use crate::switching::{SwitchCounts, Switching, SwitchingSetup};

mod state;

pub use state::EngineState;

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
}

/// The Finite Point Method part of a body (2D linear elasticity; Oñate, Perazzo & Miquel 2001).
pub struct FpmModel {
    pub elastic: Elasticity,
    pub cloud_size: usize,
    pub weight: WeightParams,
    /// Scaling length of the local coordinates and the default boundary spacing [m].
    pub spacing: f64,
    /// Segments clouds may not reach across (pre-notches, declared cracks).
    pub cuts: Vec<Segment>,
    /// Traction boundary faces (free edges included, with t = 0).
    pub faces: Vec<Face>,
    pub boundary: BoundaryMode,
}

/// Everything needed to set up a body: a PD model, an FPM model, or both on one cloud
/// (Shojaei et al. 2016): then `fpm_nodes` are FPM and every other node is PD. A PD
/// node keeps bonds to every node in its horizon whatever its kind; an FPM node's cloud may hold
/// PD nodes and uses their displacements. No overlap, no blending.
pub struct BodySetup<const D: usize> {
    pub cloud: NodeCloud<D>,
    pub density: f64,
    pub pd: Option<PdModel<D>>,
    pub fpm: Option<FpmModel>,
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

/// Energies at one time [J].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnergySample {
    pub step: u64,
    pub time: f64,
    pub kinetic: f64,
    pub elastic: f64,
    /// Work of body forces and prescribed motions since t = 0.
    pub external_work: f64,
    /// Strain energy lost with broken bonds since t = 0 (the fracture energy spent).
    pub dissipated: f64,
}

/// The bond state of the freshly built body (`Simulation::keep_fresh_bonds`).
pub(crate) struct FreshBonds {
    weight: Vec<f64>,
    break_length2: Vec<f64>,
    /// The stencils' intact bytes (kept for every slice) and the slices' active lanes: a bond
    /// entry can change only where one of them changed (a break, a switch).
    intact: Vec<u8>,
    lane_active: Vec<u8>,
}

pub struct Simulation<const D: usize> {
    pub(crate) n: usize,
    pub(crate) x: [Vec<f64>; D],
    /// Node volume; at FPM boundary nodes halved per face, the control volume the boundary
    /// equation implies (a node on a face owns half a cell), so that masses, energies and edge forces add up.
    pub(crate) volume: Vec<f64>,
    pub(crate) density: f64,
    pub(crate) pd: Option<(BondStore, PdMaterial)>,
    pub(crate) fpm: Option<FpmOperator>,
    /// Nodes without mass (FPM boundary nodes under traction collocation).
    pub(crate) massless: Vec<bool>,
    /// Node kind: FPM (true) or PD.
    pub(crate) is_fpm: Vec<bool>,
    /// Scratch of the traction solve: massless displacements at the step start, right-hand side,
    /// and each FPM face's position among the massless nodes (no allocation in the loop).
    pub(crate) massless_old: Vec<[f64; 2]>,
    pub(crate) traction_rhs: Vec<f64>,
    pub(crate) traction_work: Vec<f64>,
    /// FPM forces and energies of a coupled body, computed beside the bond loop.
    pub(crate) force_scratch: ([Vec<f64>; D], Vec<f64>),
    /// The loaded faces on massless nodes: (face, position among the massless nodes).
    pub(crate) loaded_faces: Vec<(u32, u32)>,
    pub(crate) damping: f64,
    pub(crate) dt_stable_pd: f64,
    pub(crate) dt_stable_fpm: f64,
    pub(crate) u: [Vec<f64>; D],
    pub(crate) v: [Vec<f64>; D],
    pub(crate) a: [Vec<f64>; D],
    pub(crate) f: [Vec<f64>; D],
    pub(crate) node_energy: Vec<f64>,
    pub(crate) loads: Vec<BodyLoad<D>>,
    pub(crate) prescribed: Vec<Prescribed>,
    /// Reaction (force density) at each prescribed dof at this and the previous step, and the
    /// prescribed displacements at the step start, for the work of the reactions (buffers kept
    /// so that the time loop allocates nothing).
    pub(crate) reaction: Vec<Vec<f64>>,
    pub(crate) reaction_old: Vec<Vec<f64>>,
    pub(crate) presc_old: Vec<Vec<f64>>,
    pub(crate) dt: f64,
    pub(crate) dt_stable: f64,
    pub(crate) step: u64,
    pub(crate) time: f64,
    pub(crate) energy_every: u64,
    pub(crate) external_work: f64,
    /// Energy at t = 0 plus the work put in; the runaway check compares against it.
    pub(crate) initial_energy: f64,
    pub(crate) history: Vec<EnergySample>,
    pub(crate) pool: std::sync::Arc<rayon::ThreadPool>,
    /// The force chunks of the time loop (built at the first run, rebuilt when kinds change).
    pub(crate) plan: Option<crate::runtime::plan::ForcePlan>,
    /// The displacements of the next step, written by the force items of this one (team_loop).
    pub(crate) u_next: [Vec<f64>; D],
    /// The node from which thread 0 drifts (team_loop), kept from one run of steps to the next.
    pub(crate) drift_split: usize,
    /// The bond arrays (weights, breaking lengths) as they were when `keep_fresh_bonds` was
    /// called: checkpoints store only the entries that changed since (`bond_changes`).
    pub(crate) fresh_bonds: Option<FreshBonds>,
    /// Work of the body loads over the current step, and whether it samples the energy.
    pub(crate) step_work: f64,
    pub(crate) energy_now: bool,
    pub(crate) switching: Option<Switching>,
    /// Per node, its star in the FPM operator (u32::MAX for none).
    pub(crate) star_of: Vec<u32>,
    /// Seconds thread 0 spent in each phase of the time loop (`crate::runtime::clock::PHASE_NAMES`).
    pub(crate) phase_seconds: [f64; crate::runtime::clock::PHASES],
    /// Node volumes before the FPM halved them at boundary faces (a boundary node that switches
    /// to PD takes its full cell again).
    pub(crate) full_volume: Vec<f64>,
    /// The threads of the time loop (started at the first run).
    pub(crate) team: Option<std::sync::Arc<crate::runtime::team::Team>>,
}

fn zeros<const D: usize>(n: usize) -> [Vec<f64>; D] {
    std::array::from_fn(|_| vec![0.0; n])
}

impl<const D: usize> Simulation<D> {
    pub fn new(setup: BodySetup<D>) -> Result<Self> {
        let n = setup.cloud.len();
        if n == 0 {
            return Err(PeriError::input("geometry", "the body has no nodes"));
        }
        if !(setup.density.is_finite() && setup.density > 0.0) {
            return Err(PeriError::input(
                "material.density",
                "must be a positive number in kg/m^3",
            ));
        }
        if !(setup.safety_factor > 0.0 && setup.safety_factor <= 1.0) {
            return Err(PeriError::input("time.safety_factor", "must lie in (0, 1]"));
        }
        if setup.energy_every == 0 {
            return Err(PeriError::input(
                "output.energy_every",
                "must be at least 1 step",
            ));
        }
        loads::validate(&setup.loads, &setup.prescribed, n)?;
        let cores = std::thread::available_parallelism().map_or(1, |t| t.get());
        let threads = if setup.threads == 0 {
            cores
        } else {
            setup.threads
        };
        // The time loop's threads spin while they wait for each other: far more threads than
        // cores only slows a run down (and thousands exhaust the machine).
        if threads > 4 * cores {
            return Err(PeriError::input(
                "run.threads",
                format!("{threads} is more than 4 x the {cores} cores of this machine; use 0 for all cores"),
            ));
        }
        let pool = std::sync::Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| PeriError::input("run.threads", e.to_string()))?,
        );

        if !(setup.damping.is_finite() && setup.damping >= 0.0) {
            return Err(PeriError::input("time.damping", "must be >= 0 (1/s)"));
        }
        let mut fixed = vec![[false; 2]; n];
        for p in &setup.prescribed {
            for &i in &p.nodes {
                if p.component < 2 {
                    fixed[i as usize][p.component] = true;
                }
            }
        }
        let mut volume = setup.cloud.volumes.clone();
        let mut loads = setup.loads;
        let mut padded_x = None;
        let mut is_fpm = match (&setup.pd, &setup.fpm) {
            (Some(_), None) => vec![false; n],
            (None, Some(_)) => vec![true; n],
            (Some(_), Some(_)) => {
                let mut m = vec![false; n];
                for &i in &setup.fpm_nodes {
                    *m.get_mut(i as usize).ok_or_else(|| {
                        PeriError::input("model", "FPM node index out of range")
                    })? = true;
                }
                m
            }
            (None, None) => {
                return Err(PeriError::input(
                    "model",
                    "give a PD model, an FPM model or both",
                ))
            }
        };
        if setup.pd.is_some()
            && setup.fpm.is_some()
            && (is_fpm.iter().all(|&f| f) || !is_fpm.iter().any(|&f| f))
        {
            return Err(PeriError::input(
                "pd_zone",
                "a coupled body needs both PD and FPM nodes; the PD zones select none or every node",
            ));
        }
        let pd_mask: Vec<bool> = is_fpm.iter().map(|f| !f).collect();
        if setup.switching.is_some() && !(setup.pd.is_some() && setup.fpm.is_some()) {
            return Err(PeriError::input(
                "switching.enabled",
                "switching needs a coupled body (model.kind = \"coupled\")",
            ));
        }
        let horizon = setup.pd.as_ref().map_or(0.0, |p| p.horizon);
        let pd = match setup.pd {
            Some(model) => {
                let coupled = setup.fpm.is_some();
                let adaptive = setup.switching.is_some();
                let (bonds, material, x) = pool.install(|| {
                    build_pd(
                        &setup.cloud,
                        model,
                        (coupled && !adaptive).then_some(&pd_mask[..]),
                        adaptive.then_some(&pd_mask[..]),
                    )
                })?;
                padded_x = Some(x);
                Some((bonds, material))
            }
            None => None,
        };
        let fpm = match setup.fpm {
            Some(fpm) => {
                if D != 2 {
                    return Err(PeriError::input(
                        "model",
                        "the FPM is implemented in 2D only",
                    ));
                }
                let cloud2 = NodeCloud::<2> {
                    coords: [setup.cloud.coords[0].clone(), setup.cloud.coords[1].clone()],
                    volumes: setup.cloud.volumes.clone(),
                };
                let stars: Vec<u32> = (0..n as u32).filter(|&i| is_fpm[i as usize]).collect();
                let op = pool.install(|| {
                    FpmOperator::build(
                        &cloud2,
                        &stars,
                        fpm.cloud_size,
                        fpm.weight,
                        fpm.spacing,
                        &fpm.cuts,
                        &fpm.faces,
                        fpm.elastic,
                        fpm.boundary,
                        &fixed,
                    )
                })?;
                for (k, &s) in op.stars().iter().enumerate() {
                    volume[s as usize] *= 0.5f64.powi(op.face_count[k] as i32);
                }
                if fpm.boundary == BoundaryMode::Fic {
                    // The known part (2/h_f) t of the stabilised boundary equation is a load.
                    for f in &fpm.faces {
                        if f.traction != [0.0, 0.0] {
                            let k = 2.0 / f.spacing;
                            loads.push(BodyLoad {
                                nodes: vec![f.node],
                                value: std::array::from_fn(|d| {
                                    if d < 2 {
                                        k * f.traction[d]
                                    } else {
                                        0.0
                                    }
                                }),
                                amplitude: f.amplitude,
                            });
                        }
                    }
                }
                Some(op)
            }
            None => None,
        };
        is_fpm.truncate(n);
        let padded = pd.as_ref().map_or(n, |(b, _)| b.padded_nodes());
        let x: [Vec<f64>; D] = padded_x.unwrap_or_else(|| setup.cloud.coords.clone());
        // Silling & Askari (2005): dt_crit = min_i sqrt(2 rho / sum_j c beta V_j / |xi|).
        let dt_stable_pd = pd.as_ref().map_or(f64::INFINITY, |(b, _)| {
            b.stiffness_sum[..n]
                .iter()
                .filter(|&&k| k > 0.0)
                .map(|&k| (2.0 * setup.density / k).sqrt())
                .fold(f64::INFINITY, f64::min)
        });
        // FPM: Verlet is stable for dt <= 2/sqrt(rho(M^-1 K)); the spectral radius by power iteration.
        let dt_stable_fpm = fpm.as_ref().map_or(f64::INFINITY, |op| {
            let lambda = pool.install(|| op.spectral_radius(setup.density, n, &fixed));
            if lambda > 0.0 {
                2.0 / lambda.sqrt()
            } else {
                f64::INFINITY
            }
        });
        let dt_stable = dt_stable_pd.min(dt_stable_fpm);
        if !dt_stable.is_finite() {
            return Err(PeriError::input(
                "discretization.horizon",
                "no node has any bond; the horizon is too small",
            ));
        }
        let dt = match setup.dt {
            Some(dt) if !(dt.is_finite() && dt > 0.0) => {
                return Err(PeriError::input(
                    "time.dt",
                    format!("must be a positive time in s, got {dt}"),
                ))
            }
            Some(dt) if dt > dt_stable => {
                return Err(PeriError::UnstableTimeStep { dt, dt_stable })
            }
            Some(dt) => dt,
            None => setup.safety_factor * dt_stable,
        };
        if !(dt > 0.0) {
            return Err(PeriError::input(
                "time.dt",
                format!(
                    "the stable time step is {dt_stable:.3e} s, too small to step with; check material.E, material.density and the spacing"
                ),
            ));
        }

        volume.resize(padded, 0.0);
        let mut u = zeros::<D>(padded);
        let mut v = zeros::<D>(padded);
        for (field, init, key) in [
            (&mut u, &setup.initial_displacement, "initial displacement"),
            (&mut v, &setup.initial_velocity, "initial velocity"),
        ] {
            if let Some(init) = init {
                for d in 0..D {
                    if init[d].len() != n || init[d].iter().any(|c| !c.is_finite()) {
                        return Err(PeriError::input(
                            key,
                            format!("needs {n} finite values per component"),
                        ));
                    }
                    field[d][..n].copy_from_slice(&init[d]);
                }
            }
        }
        let reaction: Vec<Vec<f64>> = setup
            .prescribed
            .iter()
            .map(|p| vec![0.0; p.nodes.len()])
            .collect();
        let mut sim = Simulation {
            n,
            x,
            volume,
            density: setup.density,
            massless: {
                let mut m = vec![false; n];
                if let Some(op) = &fpm {
                    for &i in &op.massless {
                        m[i as usize] = true;
                    }
                }
                m
            },
            massless_old: vec![[0.0; 2]; fpm.as_ref().map_or(0, |op| op.massless.len())],
            traction_rhs: Vec::new(),
            traction_work: Vec::new(),
            force_scratch: (std::array::from_fn(|_| Vec::new()), Vec::new()),
            loaded_faces: fpm
                .as_ref()
                .map_or_else(Vec::new, |op| op.loaded_massless_faces()),
            pd,
            fpm,
            is_fpm,
            damping: setup.damping,
            dt_stable_pd,
            dt_stable_fpm,
            u,
            v,
            a: zeros::<D>(padded),
            f: zeros::<D>(padded),
            node_energy: vec![0.0; padded],
            loads,
            prescribed: setup.prescribed,
            reaction_old: reaction.clone(),
            presc_old: reaction.clone(),
            reaction,
            dt,
            dt_stable,
            step: 0,
            time: 0.0,
            energy_every: setup.energy_every,
            external_work: 0.0,
            initial_energy: 0.0,
            history: Vec::new(),
            pool,
            plan: None,
            u_next: std::array::from_fn(|_| Vec::new()),
            drift_split: n / 2,
            fresh_bonds: None,
            step_work: 0.0,
            energy_now: false,
            switching: None,
            star_of: Vec::new(),
            phase_seconds: [0.0; crate::runtime::clock::PHASES],
            team: None,
            full_volume: setup.cloud.volumes.clone(),
        };
        if let (Some(sw), Some((bonds, _)), Some(op)) = (setup.switching, &sim.pd, &sim.fpm) {
            let mut switchable = sim.is_fpm.clone();
            sim.star_of = vec![u32::MAX; n];
            for (k, &st) in op.stars().iter().enumerate() {
                sim.star_of[st as usize] = k as u32;
                // A massless boundary node switches with its traction turned into a PD body
                // force; other boundary nodes (partly held, or FIC rows) keep their FPM rows.
                switchable[st as usize] &= op.face_count[k] == 0 || sim.massless[st as usize];
            }
            sim.switching = Some(Switching::new(sw, bonds, switchable, horizon)?);
        }
        sim.apply_prescribed();
        if let Some(op) = &sim.fpm {
            op.enforce_tractions(
                &mut sim.u,
                0.0,
                &mut sim.traction_rhs,
                &mut sim.traction_work,
            );
        }
        sim.update_forces(true);
        let e0 = sim.sample();
        sim.initial_energy = e0.kinetic + e0.elastic;
        sim.history.push(e0);
        Ok(sim)
    }

    /// Prescribed dofs at the current time: position and velocity set, acceleration zero.
    pub(crate) fn apply_prescribed(&mut self) {
        for p in &self.prescribed {
            let (u, v) = (&mut self.u[p.component], &mut self.v[p.component]);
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
            &self.pool,
            &mut self.pd,
            &self.fpm,
            &self.x,
            &self.u,
            &mut self.f,
            &mut self.node_energy,
            mode,
            &mut self.force_scratch,
        );
        let inv_rho = 1.0 / self.density;
        let (a, f, v, n, zeta) = (&mut self.a, &self.f, &self.v, self.n, self.damping);
        self.pool
            .install(|| verlet::accelerations(a, f, v, inv_rho, zeta, n));
        for l in &self.loads {
            let amp = l.amplitude.at(self.time) * inv_rho;
            for &i in &l.nodes {
                for d in 0..D {
                    self.a[d][i as usize] += amp * l.value[d];
                }
            }
        }
        for (p, r) in self.prescribed.iter().zip(self.reaction.iter_mut()) {
            for (k, &i) in p.nodes.iter().enumerate() {
                let i = i as usize;
                r[k] = -self.a[p.component][i] * self.density;
                self.a[p.component][i] = 0.0;
            }
        }
    }

    /// Advance `steps` steps with the team executor (`crate::runtime`), which runs the stages
    /// of `step` on every thread of the pool; it allocates nothing beyond the energy history.
    pub fn run(&mut self, steps: u64) -> Result<()> {
        self.run_team(steps)
    }

    /// Energies now; the strain energy is the one of the last force pass that computed it.
    pub(crate) fn sample(&self) -> EnergySample {
        // The three sums in one pass: each is a chain of additions in node order (the same
        // bits on any thread count), and three chains side by side take the time of one.
        let dissipated = self.pd.as_ref().map(|(b, _)| &b.dissipated[..self.n]);
        let (mut kinetic, mut elastic, mut lost) = (0.0, 0.0, 0.0);
        for i in 0..self.n {
            let v2: f64 = (0..D).map(|d| self.v[d][i] * self.v[d][i]).sum();
            if !self.massless[i] {
                kinetic += 0.5 * self.density * self.volume[i] * v2;
            }
            elastic += self.volume[i] * self.node_energy[i];
            if let Some(w) = dissipated {
                lost += w[i] * self.volume[i];
            }
        }
        EnergySample {
            step: self.step,
            time: self.time,
            kinetic,
            elastic,
            external_work: self.external_work,
            dissipated: if dissipated.is_some() { lost } else { 0.0 },
        }
    }

    /// Energy samples recorded since the last call.
    pub fn take_energy_history(&mut self) -> Vec<EnergySample> {
        std::mem::take(&mut self.history)
    }

    /// A displacement field given from outside must have n finite values per component.
    fn check_field(&self, u: &[Vec<f64>; D]) -> Result<()> {
        if u.iter()
            .any(|c| c.len() != self.n || c.iter().any(|v| !v.is_finite()))
        {
            return Err(PeriError::input(
                "u",
                format!("needs {} finite values per component", self.n),
            ));
        }
        Ok(())
    }

    fn evaluate(&mut self, u: &[Vec<f64>; D], energy: bool) -> Result<([Vec<f64>; D], Vec<f64>)> {
        self.check_field(u)?;
        let padded = self.padded();
        let mut up = zeros::<D>(padded);
        for d in 0..D {
            up[d][..self.n].copy_from_slice(&u[d]);
        }
        let mut f = zeros::<D>(padded);
        let mut e = vec![0.0; padded];
        let mode = KernelMode {
            break_bonds: false,
            energy,
        };
        internal_forces(
            &self.pool,
            &mut self.pd,
            &self.fpm,
            &self.x,
            &up,
            &mut f,
            &mut e,
            mode,
            &mut (std::array::from_fn(|_| Vec::new()), Vec::new()),
        );
        for c in f.iter_mut() {
            c.truncate(self.n);
        }
        e.truncate(self.n);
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

    pub(crate) fn padded(&self) -> usize {
        self.pd.as_ref().map_or(self.n, |(b, _)| b.padded_nodes())
    }

    /// Overwrite the velocity (initial conditions from outside, restarts); prescribed dofs
    /// keep their prescribed motion; records an energy sample.
    pub fn set_velocity(&mut self, v: &[Vec<f64>; D]) -> Result<()> {
        self.check_field(v)?;
        for d in 0..D {
            self.v[d][..self.n].copy_from_slice(&v[d]);
        }
        self.apply_prescribed();
        self.record_state_set_from_outside();
        Ok(())
    }

    /// An energy sample after a state change from outside; the energy put in by hand counts
    /// towards the budget of the runaway check.
    fn record_state_set_from_outside(&mut self) {
        let s = self.sample();
        self.initial_energy = self
            .initial_energy
            .max(s.kinetic + s.elastic - self.external_work);
        self.history.push(s);
    }

    /// Overwrite the displacement (static solutions, restarts); recomputes forces and records
    /// an energy sample.
    pub fn set_displacement(&mut self, u: &[Vec<f64>; D]) -> Result<()> {
        self.check_field(u)?;
        for d in 0..D {
            self.u[d][..self.n].copy_from_slice(&u[d]);
        }
        self.update_forces(true);
        self.record_state_set_from_outside();
        Ok(())
    }

    /// Stress (s_xx, s_yy, s_xy) [Pa] at every node (FPM nodes; zero at PD nodes).
    pub fn stresses(&self) -> Vec<[f64; 3]> {
        let mut out = vec![[0.0; 3]; self.n];
        if let Some(op) = &self.fpm {
            let s = self.pool.install(|| op.stresses(&self.u));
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
        let n = self.n;
        let b = self.load_density(f64::INFINITY);
        let mut fixed = vec![None; D * n];
        for p in &self.prescribed {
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
        if let Some(op) = &self.fpm {
            let bs: Vec<Vec<f64>> = (0..D).map(|d| b[d].clone()).collect();
            let (ptr, col, val, r) = op.static_system(n, &bs, &vec![None; D * n]);
            for dof in 0..D * n {
                if ptr[dof + 1] > ptr[dof] {
                    rows[dof] = (ptr[dof]..ptr[dof + 1]).map(|e| (col[e], val[e])).collect();
                    rhs[dof] = r[dof];
                }
            }
        }
        if let Some((bonds, _)) = &self.pd {
            for i in (0..n).filter(|&i| !self.is_fpm[i]) {
                let mut diag = [[0.0; D]; D];
                let mut entries = vec![Vec::new(); D];
                for (j, inv_len, w) in bonds.intact_bonds(i) {
                    let e: [f64; D] =
                        std::array::from_fn(|d| (self.x[d][j] - self.x[d][i]) * inv_len);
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
        if self.fpm.is_none() && self.pd.is_none() {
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
        let mut b = zeros::<D>(self.n);
        for l in &self.loads {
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
        let mut w: f64 = (0..self.n)
            .map(|i| (0..D).map(|d| b[d][i] * self.u[d][i]).sum::<f64>() * self.volume[i])
            .sum();
        if let Some(op) = &self.fpm {
            if op.mode == BoundaryMode::Collocation {
                for f in &op.faces {
                    let i = f.node as usize;
                    let area = 2.0 * self.volume[i] / f.spacing;
                    w += f.amplitude.at(t)
                        * (f.traction[0] * self.u[0][i] + f.traction[1] * self.u[1][i])
                        * area;
                }
            }
        }
        w
    }

    /// Worst FPM cloud condition number and the node where it occurs.
    pub fn fpm_condition(&self) -> Option<(f64, u32)> {
        self.fpm
            .as_ref()
            .map(|op| (op.rows.worst_condition, op.rows.worst_node))
    }
    pub fn dt_stable_pd(&self) -> f64 {
        self.dt_stable_pd
    }
    pub fn dt_stable_fpm(&self) -> f64 {
        self.dt_stable_fpm
    }
    /// Node kind: 0 = PD, 1 = FPM.
    pub fn node_kind(&self) -> Vec<u8> {
        self.is_fpm.iter().map(|&f| f as u8).collect()
    }
    pub fn volumes(&self) -> &[f64] {
        &self.volume[..self.n]
    }

    pub fn nodes(&self) -> usize {
        self.n
    }
    pub fn dt(&self) -> f64 {
        self.dt
    }
    pub fn dt_stable(&self) -> f64 {
        self.dt_stable
    }
    pub fn time(&self) -> f64 {
        self.time
    }
    pub fn steps_done(&self) -> u64 {
        self.step
    }
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }
    pub fn material(&self) -> Option<PdMaterial> {
        self.pd.as_ref().map(|(_, m)| *m)
    }
    pub fn bonds(&self) -> Option<&BondStore> {
        self.pd.as_ref().map(|(b, _)| b)
    }
    pub fn damage(&self) -> Vec<f64> {
        self.pd
            .as_ref()
            .map_or_else(|| vec![0.0; self.n], |(b, _)| b.damage())
    }
    pub fn displacement(&self) -> [&[f64]; D] {
        std::array::from_fn(|d| &self.u[d][..self.n])
    }
    pub fn velocity(&self) -> [&[f64]; D] {
        std::array::from_fn(|d| &self.v[d][..self.n])
    }
    pub fn external_work(&self) -> f64 {
        self.external_work
    }
    /// Where the time loop's time went so far: (phase, seconds of thread 0).
    pub fn phase_seconds(&self) -> Vec<(&'static str, f64)> {
        crate::runtime::clock::PHASE_NAMES
            .iter()
            .copied()
            .zip(self.phase_seconds)
            .collect()
    }
    /// Switch events so far (all zero without switching).
    pub fn switch_counts(&self) -> SwitchCounts {
        self.switching
            .as_ref()
            .map_or_else(SwitchCounts::default, |s| s.counts)
    }
}

/// The PD bond store and the positions padded to its slices.
fn build_pd<const D: usize>(
    cloud: &NodeCloud<D>,
    pd: PdModel<D>,
    pd_nodes: Option<&[bool]>,
    active: Option<&[bool]>,
) -> Result<(BondStore, PdMaterial, [Vec<f64>; D])> {
    if !(pd.horizon.is_finite() && pd.horizon > 0.0) {
        return Err(PeriError::input(
            "discretization.horizon",
            "must be a positive length in m",
        ));
    }
    if !(pd.spacing.is_finite() && pd.spacing > 0.0 && pd.spacing < pd.horizon) {
        return Err(PeriError::input(
            "discretization.horizon",
            format!(
                "must exceed the grid spacing {:.4e} m (use 3 to 4 spacings)",
                pd.spacing
            ),
        ));
    }
    let spec = BondSpec {
        law: pd.material,
        horizon: pd.horizon,
        spacing: pd.spacing,
        cuts: &pd.cuts,
        no_fail: &pd.no_fail,
        breaking: pd.breaking,
        pd_nodes,
        active,
    };
    let fam = find_families(cloud, pd.horizon + 0.5 * pd.spacing);
    let (bonds, x) = BondStore::build(cloud, &fam, &spec)?;
    Ok((bonds, pd.material, x))
}

/// f = PD bond forces and/or FPM rows for displacement u (and the strain-energy density).
#[allow(clippy::too_many_arguments)]
fn internal_forces<const D: usize>(
    pool: &rayon::ThreadPool,
    pd: &mut Option<(BondStore, PdMaterial)>,
    fpm: &Option<FpmOperator>,
    x: &[Vec<f64>; D],
    u: &[Vec<f64>; D],
    f: &mut [Vec<f64>; D],
    e: &mut [f64],
    mode: KernelMode,
    scratch: &mut ([Vec<f64>; D], Vec<f64>),
) {
    let fpm_part = |op: &FpmOperator, f: &mut [Vec<f64>], e: &mut [f64]| {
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
        let (cloud, h) =
            regular_grid_2d([0.0, 0.0], [0.02, 0.01], [20, 10], Centring::Cell, 1e-3).unwrap();
        let n = cloud.len();
        let mut u0 = [vec![0.0; n], vec![0.0; n]];
        u0[0][n / 2] = 1e-9; // a tiny kick that an unstable scheme amplifies
        let mut sim = Simulation::new(BodySetup {
            cloud,
            density: 2235.0,
            pd: Some(PdModel {
                material: crate::material::Pmb::plane_stress(65e9, 204.0, 1e-3, 3e-3)
                    .unwrap()
                    .into(),
                horizon: 3e-3,
                spacing: h[0],
                cuts: vec![],
                no_fail: vec![false; n],
                breaking: false,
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
        sim.dt = 5.0 * sim.dt_stable;
        let err = sim.run(10_000).unwrap_err();
        match err {
            PeriError::Diverged { step, .. } => assert!(step > 0 && step < 10_000),
            other => panic!("expected a divergence error, got {other}"),
        }
        assert!(err.to_string().contains("step"), "{err}");
    }
}
