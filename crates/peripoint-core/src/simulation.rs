//! A PD body and its time loop: the one place that ties cloud, bonds, material, loads and the
//! integrator together. The loop itself is `step`, readable on one screen.

use crate::bonds::{BondSpec, BondStore};
use crate::error::{PeriError, Result};
use crate::geometry::{CrackSurface, NodeCloud};
use crate::integrate;
use crate::loads::{self, BodyLoad, Motion, Prescribed};
use crate::material::Pmb;
use crate::neighbours::find_families;
use crate::pd::{bond_forces, KernelMode};

/// Everything needed to set up a PD body.
pub struct PdSetup<const D: usize> {
    pub cloud: NodeCloud<D>,
    pub density: f64,
    pub material: Pmb,
    pub horizon: f64,
    /// Grid spacing for the partial-volume rule [m].
    pub spacing: f64,
    pub cuts: Vec<Box<dyn CrackSurface<D>>>,
    pub no_fail: Vec<bool>,
    pub breaking: bool,
    pub loads: Vec<BodyLoad<D>>,
    pub prescribed: Vec<Prescribed>,
    pub initial_displacement: Option<[Vec<f64>; D]>,
    pub initial_velocity: Option<[Vec<f64>; D]>,
    /// Requested time step; None uses `safety_factor` x the stable step.
    pub dt: Option<f64>,
    pub safety_factor: f64,
    /// Worker threads; 0 uses every core.
    pub threads: usize,
    /// Strain energy is evaluated (inside the force pass) every this many steps.
    pub energy_every: u64,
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
}

pub struct PdSimulation<const D: usize> {
    n: usize,
    x: [Vec<f64>; D],
    volume: Vec<f64>,
    density: f64,
    material: Pmb,
    bonds: BondStore,
    u: [Vec<f64>; D],
    v: [Vec<f64>; D],
    a: [Vec<f64>; D],
    f: [Vec<f64>; D],
    node_energy: Vec<f64>,
    loads: Vec<BodyLoad<D>>,
    prescribed: Vec<Prescribed>,
    /// Reaction (force density) at each prescribed dof at the last step, for its work.
    reaction: Vec<Vec<f64>>,
    dt: f64,
    dt_stable: f64,
    step: u64,
    time: f64,
    energy_every: u64,
    external_work: f64,
    /// Energy at t = 0 plus the work put in; the runaway check compares against it.
    initial_energy: f64,
    history: Vec<EnergySample>,
    pool: rayon::ThreadPool,
}

fn zeros<const D: usize>(n: usize) -> [Vec<f64>; D] {
    std::array::from_fn(|_| vec![0.0; n])
}

impl<const D: usize> PdSimulation<D> {
    pub fn new(setup: PdSetup<D>) -> Result<Self> {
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
        if !(setup.horizon.is_finite() && setup.horizon > 0.0) {
            return Err(PeriError::input(
                "discretization.horizon",
                "must be a positive length in m",
            ));
        }
        if !(setup.spacing.is_finite() && setup.spacing > 0.0 && setup.spacing < setup.horizon) {
            return Err(PeriError::input(
                "discretization.horizon",
                format!(
                    "must exceed the grid spacing {:.4e} m (use 3 to 4 spacings)",
                    setup.spacing
                ),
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
        let threads = if setup.threads == 0 {
            std::thread::available_parallelism().map_or(1, |t| t.get())
        } else {
            setup.threads
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| PeriError::input("run.threads", e.to_string()))?;

        let spec = BondSpec {
            micromodulus: setup.material.micromodulus,
            critical_stretch: setup.material.critical_stretch,
            horizon: setup.horizon,
            spacing: setup.spacing,
            cuts: &setup.cuts,
            no_fail: &setup.no_fail,
            breaking: setup.breaking,
        };
        let cutoff = setup.horizon + 0.5 * setup.spacing;
        let (bonds, x) = pool.install(|| {
            let fam = find_families(&setup.cloud, cutoff);
            BondStore::build(&setup.cloud, &fam, &spec)
        })?;
        let padded = bonds.padded_nodes();

        // Silling & Askari (2005): dt_crit = min_i sqrt(2 rho / sum_j c beta V_j / |xi|).
        let dt_stable = bonds.stiffness_sum[..n]
            .iter()
            .filter(|&&k| k > 0.0)
            .map(|&k| (2.0 * setup.density / k).sqrt())
            .fold(f64::INFINITY, f64::min);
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

        let mut volume = setup.cloud.volumes.clone();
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
        let reaction = setup
            .prescribed
            .iter()
            .map(|p| vec![0.0; p.nodes.len()])
            .collect();
        let mut sim = PdSimulation {
            n,
            x,
            volume,
            density: setup.density,
            material: setup.material,
            bonds,
            u,
            v,
            a: zeros::<D>(padded),
            f: zeros::<D>(padded),
            node_energy: vec![0.0; padded],
            loads: setup.loads,
            prescribed: setup.prescribed,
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
        };
        sim.apply_prescribed();
        sim.update_forces(true);
        let e0 = sim.sample();
        sim.initial_energy = e0.kinetic + e0.elastic;
        sim.history.push(e0);
        Ok(sim)
    }

    /// Prescribed dofs at the current time: position and velocity set, acceleration zero.
    fn apply_prescribed(&mut self) {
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

    /// Bond forces (with breaking), then a = (f + b)/rho; prescribed dofs get a = 0 and record
    /// their reaction -(f + b).
    fn update_forces(&mut self, with_energy: bool) {
        let mode = KernelMode {
            break_bonds: true,
            energy: with_energy,
        };
        let (bonds, x, u, f, e) = (
            &mut self.bonds,
            &self.x,
            &self.u,
            &mut self.f,
            &mut self.node_energy,
        );
        self.pool.install(|| bond_forces(bonds, x, u, f, e, mode));
        let inv_rho = 1.0 / self.density;
        let (a, f, n) = (&mut self.a, &self.f, self.n);
        self.pool
            .install(|| integrate::acceleration(a, f, inv_rho, n));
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

    /// One velocity-Verlet step (SPEC 1.5).
    pub fn step(&mut self) -> Result<()> {
        let (dt, n) = (self.dt, self.n);
        let t0 = self.time;
        // Work of body forces over the step, trapezoidal in the amplitude: exact for a step load.
        let mut work = 0.0;
        for l in &self.loads {
            let amp = 0.5 * (l.amplitude.at(t0) + l.amplitude.at(t0 + dt));
            for &i in &l.nodes {
                let i = i as usize;
                let du: f64 = (0..D)
                    .map(|d| l.value[d] * dt * (self.v[d][i] + 0.5 * dt * self.a[d][i]))
                    .sum();
                work += amp * du * self.volume[i];
            }
        }
        let mut old_presc = Vec::new();
        if !self.prescribed.is_empty() {
            old_presc = self
                .prescribed
                .iter()
                .map(|p| {
                    p.nodes
                        .iter()
                        .map(|&i| self.u[p.component][i as usize])
                        .collect::<Vec<f64>>()
                })
                .collect();
        }
        {
            let (u, v, a) = (&mut self.u, &mut self.v, &self.a);
            self.pool.install(|| integrate::kick_drift(u, v, a, dt, n));
        }
        self.time = t0 + dt;
        self.step += 1;
        self.apply_prescribed();
        let sample_now = self.step.is_multiple_of(self.energy_every);
        let old_reaction = if self.prescribed.is_empty() {
            Vec::new()
        } else {
            self.reaction.clone()
        };
        self.update_forces(sample_now);
        // Work of the reactions at prescribed dofs (trapezoidal).
        for (k, p) in self.prescribed.iter().enumerate() {
            for (m, &i) in p.nodes.iter().enumerate() {
                let du = self.u[p.component][i as usize] - old_presc[k][m];
                work +=
                    0.5 * (old_reaction[k][m] + self.reaction[k][m]) * du * self.volume[i as usize];
            }
        }
        self.external_work += work;
        let finite = {
            let (v, a) = (&mut self.v, &self.a);
            self.pool.install(|| integrate::kick(v, a, dt, n))
        };
        self.apply_prescribed();
        if !finite {
            return Err(PeriError::Diverged {
                step: self.step,
                time: self.time,
                what: "a velocity became NaN or infinite".into(),
            });
        }
        if sample_now {
            let s = self.sample();
            self.history.push(s);
            let budget = self.initial_energy + self.external_work.abs();
            if s.kinetic + s.elastic > 10.0 * budget + 1e-300
                || !(s.kinetic + s.elastic).is_finite()
            {
                return Err(PeriError::Diverged {
                    step: self.step,
                    time: self.time,
                    what: format!(
                        "kinetic + elastic energy {:.3e} J exceeds ten times the energy put in ({:.3e} J)",
                        s.kinetic + s.elastic,
                        budget
                    ),
                });
            }
        }
        Ok(())
    }

    /// Advance `steps` steps (no allocation in the loop beyond the energy history).
    pub fn run(&mut self, steps: u64) -> Result<()> {
        self.history
            .reserve((steps / self.energy_every + 1) as usize);
        for _ in 0..steps {
            self.step()?;
        }
        Ok(())
    }

    /// Energies now; the strain energy is the one of the last force pass that computed it.
    fn sample(&self) -> EnergySample {
        let mut kinetic = 0.0;
        let mut elastic = 0.0;
        for i in 0..self.n {
            let v2: f64 = (0..D).map(|d| self.v[d][i] * self.v[d][i]).sum();
            kinetic += 0.5 * self.density * self.volume[i] * v2;
            elastic += self.volume[i] * self.node_energy[i];
        }
        EnergySample {
            step: self.step,
            time: self.time,
            kinetic,
            elastic,
            external_work: self.external_work,
        }
    }

    /// Energy samples recorded since the last call.
    pub fn take_energy_history(&mut self) -> Vec<EnergySample> {
        std::mem::take(&mut self.history)
    }

    /// Internal force density for a given displacement field, without breaking bonds (patch and
    /// ghost-force tests, user diagnostics). `u` holds `nodes()` values per component.
    pub fn internal_force(&mut self, u: &[Vec<f64>; D]) -> Result<[Vec<f64>; D]> {
        let padded = self.bonds.padded_nodes();
        let mut up = zeros::<D>(padded);
        for d in 0..D {
            if u[d].len() != self.n {
                return Err(PeriError::input(
                    "u",
                    format!("needs {} values per component", self.n),
                ));
            }
            up[d][..self.n].copy_from_slice(&u[d]);
        }
        let mut f = zeros::<D>(padded);
        let mut e = vec![0.0; padded];
        let mode = KernelMode {
            break_bonds: false,
            energy: false,
        };
        let (bonds, x) = (&mut self.bonds, &self.x);
        self.pool
            .install(|| bond_forces(bonds, x, &up, &mut f, &mut e, mode));
        for c in f.iter_mut() {
            c.truncate(self.n);
        }
        Ok(f)
    }

    /// Strain-energy density W_i [J/m^3] of every node for a displacement field.
    pub fn strain_energy_density(&mut self, u: &[Vec<f64>; D]) -> Result<Vec<f64>> {
        let padded = self.bonds.padded_nodes();
        let mut up = zeros::<D>(padded);
        for d in 0..D {
            if u[d].len() != self.n {
                return Err(PeriError::input(
                    "u",
                    format!("needs {} values per component", self.n),
                ));
            }
            up[d][..self.n].copy_from_slice(&u[d]);
        }
        let mut f = zeros::<D>(padded);
        let mut e = vec![0.0; padded];
        let mode = KernelMode {
            break_bonds: false,
            energy: true,
        };
        let (bonds, x) = (&mut self.bonds, &self.x);
        self.pool
            .install(|| bond_forces(bonds, x, &up, &mut f, &mut e, mode));
        e.truncate(self.n);
        Ok(e)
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
    pub fn material(&self) -> Pmb {
        self.material
    }
    pub fn bonds(&self) -> &BondStore {
        &self.bonds
    }
    pub fn damage(&self) -> Vec<f64> {
        self.bonds.damage()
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
        let mut sim = PdSimulation::new(PdSetup {
            cloud,
            density: 2235.0,
            material: Pmb::plane_stress(65e9, 204.0, 1e-3, 3e-3).unwrap(),
            horizon: 3e-3,
            spacing: h[0],
            cuts: vec![],
            no_fail: vec![false; n],
            breaking: false,
            loads: vec![],
            prescribed: vec![],
            initial_displacement: Some(u0),
            initial_velocity: None,
            dt: None,
            safety_factor: 0.8,
            threads: 1,
            energy_every: 5,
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
