//! Setting a body up from a `BodySetup`: the thread pool, the node kinds, the bonds, the FPM
//! operator, the time step, the initial fields, then the forces and energy at t = 0. One
//! function per part; `Simulation::new` runs them in order.
//!
//! The case schema (python/peripoint/case.py) validates what a user writes; the checks here are
//! those only the engine can make (the machine's cores, the stable step of this discretisation,
//! node indices against this cloud) and the preconditions of a `BodySetup` built in Rust.

use super::body::Body;
use super::diagnostics::EnergyLedger;
use super::state::State;
use super::{zeros, BodySetup, FpmModel, Materials, PdModel, Simulation, StableStep};
use crate::bonds::{BondSpec, BondStore};
use crate::error::{PeriError, Result};
use crate::fpm::{Basis, BoundaryMode, FpmOperator, Quadratic};
use crate::geometry::NodeCloud;
use crate::loads::{self, BodyLoad};
use crate::material::{BondLaws, Elasticity, PdMaterial};
use crate::neighbours::find_families;
use crate::pairs::PairSchedule;
use crate::runtime::Executor;
use crate::surface;
use crate::switching::Switching;

impl<const D: usize> Simulation<D> {
    /// The simulation of a body (every part built and checked; `BodySetup`). D = 2 or 3: the
    /// FPM's quadratic basis is defined for those.
    pub fn new(setup: BodySetup<D>) -> Result<Self>
    where
        Quadratic: Basis<D>,
    {
        let n = setup.cloud.len();
        check_setup(&setup)?;
        let mut clock = SetupClock::start();
        let pool = thread_pool(setup.threads)?;
        let fixed = fixed_dofs(&setup);
        let mut is_fpm = node_kinds(&setup)?;
        let pd_mask: Vec<bool> = is_fpm.iter().map(|f| !f).collect();
        let horizon = setup.pd.as_ref().map_or(0.0, |p| p.horizon);
        let density: Vec<f64> = match &setup.materials {
            Some(ms) => ms.of_node.iter().map(|&m| ms.density[m as usize]).collect(),
            None => vec![setup.density; n],
        };
        let (coupled, adaptive) = (setup.fpm.is_some(), setup.switching.is_some());
        let mut padded_x = None;
        let pd = match setup.pd {
            Some(model) => {
                let fixed_zone = (coupled && !adaptive).then_some(&pd_mask[..]);
                let active = adaptive.then_some(&pd_mask[..]);
                let laws = match &setup.materials {
                    Some(ms) => BondLaws::new(&ms.bond_law, ms.of_node.clone())?,
                    None => BondLaws::one(model.material),
                };
                let (bonds, material, x) =
                    pool.install(|| build_pd(&setup.cloud, model, &laws, fixed_zone, active))?;
                padded_x = Some(x);
                Some((bonds, material))
            }
            None => None,
        };
        // A pure-PD body evaluates each bond once (`crate::pairs`).
        let pairs = match &pd {
            Some((b, _)) if !coupled => PairSchedule::for_store(b),
            _ => None,
        };
        if pd.is_some() {
            clock.lap("bonds");
        }
        let mut volume = setup.cloud.volumes.clone();
        let mut loads = setup.loads;
        let fpm = match setup.fpm {
            Some(model) => {
                let elastic = |i: usize| match &setup.materials {
                    Some(ms) => ms.elastic[ms.of_node[i] as usize],
                    None => model.elastic,
                };
                let op =
                    pool.install(|| build_fpm(&setup.cloud, &is_fpm, &model, &elastic, &fixed))?;
                clock.lap("fpm_operator");
                // The control volume of a node on k faces is 2^-k of its cell.
                for (k, &s) in op.stars().iter().enumerate() {
                    volume[s as usize] *= 0.5f64.powi(op.face_count[k] as i32);
                }
                if model.boundary == BoundaryMode::Fic {
                    loads.extend(fic_traction_loads(&model));
                }
                Some(op)
            }
            None => None,
        };
        is_fpm.truncate(n);
        let padded = pd.as_ref().map_or(n, |(b, _)| b.padded_nodes());
        let x: [Vec<f64>; D] = padded_x.unwrap_or_else(|| setup.cloud.coords.clone());
        let (dt_stable_pd, dt_stable_fpm, dt_stable_fpm_from) =
            stable_steps(&pool, &pd, &fpm, &density, &fixed, setup.dt)?;
        let dt_stable = dt_stable_pd.min(dt_stable_fpm);
        clock.lap("stable_step");
        let dt = time_step(setup.dt, setup.safety_factor, dt_stable)?;
        volume.resize(padded, 0.0);
        let mut massless = vec![false; n];
        if let Some(op) = &fpm {
            for &i in &op.massless {
                massless[i as usize] = true;
            }
        }
        let reaction: Vec<Vec<f64>> = setup
            .prescribed
            .iter()
            .map(|p| vec![0.0; p.nodes.len()])
            .collect();
        let reaction_len = pairs.as_ref().map_or(0, |p| p.reaction_len(padded));
        let body = Body {
            n,
            x,
            volume,
            full_volume: setup.cloud.volumes.clone(),
            inv_density: padded_to(density.iter().map(|r| 1.0 / r).collect(), padded),
            density: padded_to(density, padded),
            damping: setup.damping,
            massless,
            is_fpm,
            star_of: Vec::new(),
            loaded_faces: fpm
                .as_ref()
                .map_or_else(Vec::new, |op| op.loaded_massless_faces()),
            loads,
            prescribed: setup.prescribed,
            switching: None,
            dt,
            dt_stable,
            dt_stable_pd,
            dt_stable_fpm,
            dt_stable_fpm_from,
            pd,
            fpm,
            pairs,
        };
        let state = State {
            u: initial_field(
                setup.initial_displacement,
                n,
                padded,
                "initial displacement",
            )?,
            v: initial_field(setup.initial_velocity, n, padded, "initial velocity")?,
            a: zeros::<D>(padded),
            f: zeros::<D>(padded),
            node_energy: vec![0.0; padded],
            f_reaction: zeros::<D>(reaction_len),
            energy_reaction: vec![0.0; reaction_len],
            step: 0,
            time: 0.0,
            massless_old: vec![[0.0; D]; body.fpm.as_ref().map_or(0, |op| op.massless.len())],
        };
        let ledger = EnergyLedger {
            energy_every: setup.energy_every,
            energy_now: false,
            step_work: 0.0,
            external_work: 0.0,
            initial_energy: 0.0,
            history: Vec::new(),
            owned: 0..n,
            reaction_old: reaction.clone(),
            presc_old: reaction.clone(),
            reaction,
        };
        let exec = Executor {
            pool,
            team: None,
            plan: None,
            u_next: std::array::from_fn(|_| Vec::new()),
            drift_split: n / 2,
            phase_seconds: [0.0; crate::runtime::clock::PHASES],
            setup_seconds: Vec::new(),
            traction_rhs: Vec::new(),
            traction_work: Vec::new(),
            traction_solves: Default::default(),
            force_scratch: (std::array::from_fn(|_| Vec::new()), Vec::new()),
        };
        let mut sim = Simulation {
            body,
            state,
            ledger,
            exec,
            fresh_bonds: None,
        };
        if let Some(sw) = setup.switching {
            sim.start_switching(sw, horizon)?;
        }
        sim.start()?;
        clock.lap("first_forces");
        sim.exec.setup_seconds = clock.laps;
        Ok(sim)
    }

    /// The switching front of a coupled body, with the nodes that may switch: a massless
    /// boundary node switches with its traction turned into a PD body force; other boundary
    /// nodes (partly held, or FIC rows) keep their FPM rows.
    fn start_switching(
        &mut self,
        setup: crate::switching::SwitchingSetup,
        horizon: f64,
    ) -> Result<()> {
        let body = &mut self.body;
        let (Some((bonds, _)), Some(op)) = (&body.pd, &body.fpm) else {
            return Ok(());
        };
        let mut switchable = body.is_fpm.clone();
        body.star_of = vec![u32::MAX; body.n];
        for (k, &star) in op.stars().iter().enumerate() {
            body.star_of[star as usize] = k as u32;
            switchable[star as usize] &= op.face_count[k] == 0 || body.massless[star as usize];
        }
        body.switching = Some(Switching::new(setup, bonds, switchable, horizon)?);
        Ok(())
    }

    /// The state at t = 0: prescribed motion, the tractions of the massless boundary nodes, the
    /// forces and the first energy sample (the runaway check's reference).
    fn start(&mut self) -> Result<()> {
        self.apply_prescribed();
        if let Some(op) = &self.body.fpm {
            let (rhs, work) = (&mut self.exec.traction_rhs, &mut self.exec.traction_work);
            op.enforce_tractions(&mut self.state.u, 0.0, rhs, work)?;
        }
        self.update_forces(true);
        let e0 = self.sample();
        self.ledger.initial_energy = e0.kinetic + e0.elastic;
        self.ledger.history.push(e0);
        Ok(())
    }
}

/// Seconds per part of the setup: each lap is the time since the previous one.
struct SetupClock {
    last: std::time::Instant,
    laps: Vec<(&'static str, f64)>,
}

impl SetupClock {
    fn start() -> Self {
        SetupClock {
            last: std::time::Instant::now(),
            laps: Vec::new(),
        }
    }

    fn lap(&mut self, part: &'static str) {
        let now = std::time::Instant::now();
        self.laps.push((part, (now - self.last).as_secs_f64()));
        self.last = now;
    }
}

/// The setup fits this engine: a body with nodes, switching only on a coupled 2D body, loads
/// and constraints on nodes of the body.
fn check_setup<const D: usize>(setup: &BodySetup<D>) -> Result<()> {
    let n = setup.cloud.len();
    if n == 0 {
        return Err(PeriError::input("geometry", "the body has no nodes"));
    }
    // The case schema has checked these (`material.density` > 0, `time.safety_factor` in
    // (0, 1], `output.energy_every` >= 1, `time.damping` >= 0); no later part of the engine
    // checks them again.
    debug_assert!(setup.density.is_finite() && setup.density > 0.0);
    debug_assert!(setup.safety_factor > 0.0 && setup.safety_factor <= 1.0);
    debug_assert!(setup.energy_every >= 1);
    debug_assert!(setup.damping.is_finite() && setup.damping >= 0.0);
    if let Some(ms) = &setup.materials {
        check_materials(setup, ms)?;
    }
    if setup.switching.is_some() && !(setup.pd.is_some() && setup.fpm.is_some()) {
        return Err(PeriError::input(
            "switching.enabled",
            "switching needs a coupled body (model.kind = \"coupled\")",
        ));
    }
    loads::validate(&setup.loads, &setup.prescribed, n)
}

/// Several materials fit the body: a material per node, the first material's constants those
/// of `density`, `pd.material` and `fpm.elastic`, and every vector of a model present one
/// entry per material.
fn check_materials<const D: usize>(setup: &BodySetup<D>, ms: &Materials) -> Result<()> {
    let (n, count) = (setup.cloud.len(), ms.density.len());
    let refuse = |what: String| Err(PeriError::input("material", what));
    if ms.of_node.len() != n {
        return refuse(format!("{} node materials for {n} nodes", ms.of_node.len()));
    }
    if let Some(&m) = ms.of_node.iter().find(|&&m| m as usize >= count) {
        return refuse(format!("a node is of material {m}, but there are {count}"));
    }
    debug_assert!(ms.density.iter().all(|r| r.is_finite() && *r > 0.0));
    let first_is_the_body = ms.density.first() == Some(&setup.density)
        && setup
            .pd
            .as_ref()
            .is_none_or(|pd| ms.bond_law.len() == count && ms.bond_law[0] == pd.material)
        && setup
            .fpm
            .as_ref()
            .is_none_or(|fpm| ms.elastic.len() == count && ms.elastic[0] == fpm.elastic);
    if !first_is_the_body {
        return refuse(format!(
            "{count} materials: each model needs one law per material, the first that of the body"
        ));
    }
    Ok(())
}

/// A per-node array padded to `padded` entries with the first entry's value.
fn padded_to(mut values: Vec<f64>, padded: usize) -> Vec<f64> {
    let pad = values[0];
    values.resize(padded, pad);
    values
}

/// The pool of `threads` workers (0: one per core).
fn thread_pool(threads: usize) -> Result<std::sync::Arc<rayon::ThreadPool>> {
    let cores = std::thread::available_parallelism().map_or(1, |t| t.get());
    let threads = if threads == 0 { cores } else { threads };
    // The time loop's threads spin while they wait for each other: far more threads than
    // cores only slows a run down (and thousands exhaust the machine).
    if threads > 4 * cores {
        return Err(PeriError::input(
            "run.threads",
            format!(
                "{threads} is more than 4 x the {cores} cores of this machine; use 0 for all cores"
            ),
        ));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| PeriError::input("run.threads", e.to_string()))?;
    Ok(std::sync::Arc::new(pool))
}

/// Per node, which in-plane components are prescribed (the FPM's Dirichlet rows).
fn fixed_dofs<const D: usize>(setup: &BodySetup<D>) -> Vec<[bool; D]> {
    let mut fixed = vec![[false; D]; setup.cloud.len()];
    for p in &setup.prescribed {
        for &i in &p.nodes {
            if p.component < D {
                fixed[i as usize][p.component] = true;
            }
        }
    }
    fixed
}

/// Node kind, FPM (true) or PD: all PD, all FPM, or on one cloud `fpm_nodes` FPM and every
/// other node PD (Shojaei et al. 2016).
fn node_kinds<const D: usize>(setup: &BodySetup<D>) -> Result<Vec<bool>> {
    let n = setup.cloud.len();
    match (&setup.pd, &setup.fpm) {
        (Some(_), None) => Ok(vec![false; n]),
        (None, Some(_)) => Ok(vec![true; n]),
        (Some(_), Some(_)) => {
            let mut is_fpm = vec![false; n];
            for &i in &setup.fpm_nodes {
                *is_fpm
                    .get_mut(i as usize)
                    .ok_or_else(|| PeriError::input("model", "FPM node index out of range"))? =
                    true;
            }
            if is_fpm.iter().all(|&f| f) || !is_fpm.iter().any(|&f| f) {
                return Err(PeriError::input(
                    "pd_zone",
                    "a coupled body needs both PD and FPM nodes; the PD zones select none or every node",
                ));
            }
            Ok(is_fpm)
        }
        (None, None) => Err(PeriError::input(
            "model",
            "give a PD model, an FPM model or both",
        )),
    }
}

/// The PD bond store and the positions padded to its slices. `pd_nodes`: the PD nodes of a
/// fixed partition (the others get no family); `active`: those of an adaptive one (every node
/// gets its family, the FPM ones inactive until they switch).
fn build_pd<const D: usize>(
    cloud: &NodeCloud<D>,
    pd: PdModel<D>,
    laws: &BondLaws,
    pd_nodes: Option<&[bool]>,
    active: Option<&[bool]>,
) -> Result<(BondStore, PdMaterial, [Vec<f64>; D])> {
    // A horizon longer than the spacing: the case schema and the engine builder in Python
    // (`discretization.horizon`) have checked it.
    debug_assert!(pd.spacing > 0.0 && pd.spacing < pd.horizon && pd.horizon.is_finite());
    // Without the bonds past the horizon, the families stop at delta (a hair over it, so that
    // the grid neighbours at exactly delta stay in, as in LAMMPS PERI with its cut-off at delta).
    let reach = if pd.bonds_past_horizon {
        pd.horizon + 0.5 * pd.spacing
    } else {
        pd.horizon * (1.0 + 1e-9)
    };
    let families = find_families(cloud, reach);
    let surface = pd.surface_correction.map(|modulus| {
        let c = pd.material.micromodulus();
        surface::node_factors(cloud, &families, c, pd.horizon, pd.spacing, modulus)
    });
    let spec = BondSpec {
        laws,
        horizon: pd.horizon,
        spacing: pd.spacing,
        cuts: &pd.cuts,
        no_fail: &pd.no_fail,
        breaking: pd.breaking,
        pd_nodes,
        active,
        surface: surface.as_deref(),
    };
    let (bonds, x) = BondStore::build(cloud, &families, &spec)?;
    Ok((bonds, pd.material, x))
}

/// The FPM operator over the FPM nodes (`is_fpm`) of the cloud.
fn build_fpm<const D: usize>(
    cloud: &NodeCloud<D>,
    is_fpm: &[bool],
    fpm: &FpmModel<D>,
    elastic: &(dyn Fn(usize) -> Elasticity + Sync),
    fixed: &[[bool; D]],
) -> Result<FpmOperator<D>>
where
    Quadratic: Basis<D>,
{
    let stars: Vec<u32> = (0..cloud.len() as u32)
        .filter(|&i| is_fpm[i as usize])
        .collect();
    FpmOperator::build(
        cloud,
        &stars,
        fpm.cloud_size,
        fpm.weight,
        fpm.spacing,
        &fpm.cuts,
        &fpm.faces,
        elastic,
        fpm.boundary,
        fixed,
    )
}

/// Under FIC boundary rows, the known part (2/h_f) t of the stabilised boundary equation is a
/// load on the face's node (Oñate et al. 2001).
fn fic_traction_loads<const D: usize>(fpm: &FpmModel<D>) -> Vec<BodyLoad<D>> {
    fpm.faces
        .iter()
        .filter(|f| f.traction != [0.0; D])
        .map(|f| {
            let k = 2.0 / f.spacing;
            BodyLoad {
                nodes: vec![f.node],
                value: std::array::from_fn(|d| k * f.traction[d]),
                amplitude: f.amplitude,
            }
        })
        .collect()
}

/// The stable steps of the PD part (Silling & Askari 2005: dt_crit = min_i sqrt(2 rho_i /
/// sum_j c beta V_j / |xi|)) and of the FPM part (Verlet is stable for dt <= 2 / sqrt(rho(M^-1
/// K)), `fpm_stable_step`); infinite for a part that is absent. `density`: per node.
fn stable_steps<const D: usize>(
    pool: &rayon::ThreadPool,
    pd: &Option<(BondStore, PdMaterial)>,
    fpm: &Option<FpmOperator<D>>,
    density: &[f64],
    fixed: &[[bool; D]],
    asked: Option<f64>,
) -> Result<(f64, f64, Option<StableStep>)> {
    let dt_pd = pd.as_ref().map_or(f64::INFINITY, |(b, _)| {
        b.stiffness_sum[..density.len()]
            .iter()
            .zip(density)
            .filter(|(&k, _)| k > 0.0)
            .map(|(&k, &rho)| (2.0 * rho / k).sqrt())
            .fold(f64::INFINITY, f64::min)
    });
    let fpm_step = fpm
        .as_ref()
        .map(|op| pool.install(|| fpm_stable_step(op, density, fixed, asked)))
        .transpose()?;
    Ok((
        dt_pd,
        fpm_step.map_or(f64::INFINITY, |(dt, _)| dt),
        fpm_step.map(|(_, how)| how),
    ))
}

/// The FPM stable step 2 / sqrt(lambda). When a step is asked for, the rigorous bound of
/// lambda (`FpmOperator::spectral_bound`) is cheap to form (`FpmOperator::bound_is_cheap`)
/// and it already shows the step stable, lambda is that bound and the step a lower bound of
/// the stable one; otherwise lambda is the restarted Arnoldi estimate
/// (`FpmOperator::spectral_radius`), and the step an estimate. `StableStep` says which.
fn fpm_stable_step<const D: usize>(
    op: &FpmOperator<D>,
    density: &[f64],
    fixed: &[[bool; D]],
    asked: Option<f64>,
) -> Result<(f64, StableStep)> {
    let step = |lambda: f64| {
        if lambda > 0.0 {
            2.0 / lambda.sqrt()
        } else {
            f64::INFINITY
        }
    };
    if let Some(dt) = asked.filter(|_| op.bound_is_cheap()) {
        let bounded = step(op.spectral_bound(density, fixed));
        if dt <= bounded {
            return Ok((bounded, StableStep::Bound));
        }
    }
    Ok((
        step(op.spectral_radius(density, fixed)?),
        StableStep::Estimate,
    ))
}

/// The time step: the one asked for (positive, `time.dt` in the schema) if it is stable, else
/// `safety_factor` times the stable one.
fn time_step(asked: Option<f64>, safety_factor: f64, dt_stable: f64) -> Result<f64> {
    if !dt_stable.is_finite() {
        return Err(PeriError::input(
            "discretization.horizon",
            "no node has any bond; the horizon is too small",
        ));
    }
    let dt = match asked {
        Some(dt) if dt > dt_stable => return Err(PeriError::UnstableTimeStep { dt, dt_stable }),
        Some(dt) => dt,
        None => safety_factor * dt_stable,
    };
    if !(dt > 0.0) {
        return Err(PeriError::input(
            "time.dt",
            format!(
                "the stable time step is {dt_stable:.3e} s, too small to step with; check material.E, material.density and the spacing"
            ),
        ));
    }
    Ok(dt)
}

/// An initial displacement or velocity field (zero if not given), padded.
fn initial_field<const D: usize>(
    given: Option<[Vec<f64>; D]>,
    n: usize,
    padded: usize,
    key: &str,
) -> Result<[Vec<f64>; D]> {
    let mut field = zeros::<D>(padded);
    if let Some(init) = given {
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
    Ok(field)
}
