//! Thin PyO3 bindings: numpy arrays in and out, engine errors as Python exceptions, and no panic
//! ever crossing into Python (each call is wrapped in `catch_unwind`).

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use peripoint_core::fpm::{
    BoundaryMode, Face, TractionSolver, WeightParams, DEFAULT_CLOUD_SIZE_3D,
};
use peripoint_core::geometry::{
    regular_grid_2d, regular_grid_3d, Centring, CrackSurface, NodeCloud, PlanarPolygon, Rectangle,
    Segment,
};
use peripoint_core::loads::{Amplitude, BodyLoad, Motion, Prescribed};
use peripoint_core::material::{voigt, Bilinear, Elasticity, PdMaterial, Plane, Pmb};
use peripoint_core::simulation::{EngineState, Materials, StableStep};
use peripoint_core::switching::{Measure, SwitchingSetup};
use peripoint_core::{BodySetup, FpmModel, PdModel, PeriError, Simulation};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::panic::{catch_unwind, AssertUnwindSafe};

create_exception!(
    _core,
    PeripointError,
    PyValueError,
    "Any error reported by the Peripoint engine."
);
create_exception!(
    _core,
    DivergenceError,
    PeripointError,
    "The time loop produced NaN or runaway energy."
);

fn to_py(e: PeriError) -> PyErr {
    match e {
        PeriError::Diverged { .. } => DivergenceError::new_err(e.to_string()),
        _ => PeripointError::new_err(e.to_string()),
    }
}

/// Run engine code; a Rust panic becomes a PeripointError naming it as an internal error.
fn guarded<T>(f: impl FnOnce() -> Result<T, PeriError>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r.map_err(to_py),
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown".into());
            Err(PeripointError::new_err(format!(
                "internal engine error (please report): {msg}"
            )))
        }
    }
}

/// The D columns of an (N, D) array (N = `rows` when given), or an error naming `name`.
fn columns<const D: usize>(
    a: &PyReadonlyArray2<'_, f64>,
    name: &str,
    rows: Option<usize>,
) -> PyResult<[Vec<f64>; D]> {
    let v = a.as_array();
    if v.ncols() != D || rows.is_some_and(|r| v.nrows() != r) {
        return Err(PeripointError::new_err(format!(
            "{name}: expected an array of shape ({}, {D}), got {:?}",
            rows.map_or("N".to_string(), |r| r.to_string()),
            v.shape()
        )));
    }
    Ok(std::array::from_fn(|d| v.column(d).to_vec()))
}

/// An (N, D) array from D columns of N values.
fn to_array<'py, const D: usize>(py: Python<'py>, cols: [&[f64]; D]) -> Bound<'py, PyArray2<f64>> {
    let n = cols[0].len();
    let flat: Vec<f64> = (0..n).flat_map(|i| cols.map(|c| c[i])).collect();
    PyArray1::from_vec(py, flat)
        .reshape([n, D])
        .expect("reshape of a fresh array")
}

/// The first D fields of a list of per-component arrays, as column slices.
fn fields<const D: usize>(a: &[Vec<f64>]) -> [&[f64]; D] {
    std::array::from_fn(|d| &a[d][..])
}

/// Plane-stress PMB constants (c [N/m^6], s0 [-]) from E [Pa], G0 [J/m^2], thickness h [m],
/// horizon delta [m] (Ha & Bobaru 2010); the case schema has checked each to be positive.
#[pyfunction]
fn pmb_plane_stress(youngs: f64, fracture_energy: f64, thickness: f64, horizon: f64) -> (f64, f64) {
    let m = Pmb::plane_stress(youngs, fracture_energy, thickness, horizon);
    (m.micromodulus, m.critical_stretch)
}

/// Plane-stress PMB constants (c [N/m^6], s0 [-]) for a critical stretch s0 given directly.
#[pyfunction]
fn pmb_plane_stress_with_s0(
    youngs: f64,
    critical_stretch: f64,
    thickness: f64,
    horizon: f64,
) -> (f64, f64) {
    let m = Pmb::plane_stress_with_s0(youngs, critical_stretch, thickness, horizon);
    (m.micromodulus, m.critical_stretch)
}

/// Plane-stress constants (c [N/m^6], s0 [-]) of the bilinear softening bond of fracture energy
/// G0 and softening ratio k = s0 / s_e (`peripoint_core::material::Bilinear`).
#[pyfunction]
fn bilinear_plane_stress(
    youngs: f64,
    fracture_energy: f64,
    thickness: f64,
    horizon: f64,
    softening_ratio: f64,
) -> (f64, f64) {
    let m = Bilinear::plane_stress(youngs, fracture_energy, thickness, horizon, softening_ratio);
    (m.micromodulus, m.critical_stretch)
}

/// 3D PMB constants (c [N/m^6], s0 [-]) from E [Pa], G0 [J/m^2] and the horizon delta [m]
/// (nu = 1/4; Silling & Askari 2005); the case schema has checked each to be positive.
#[pyfunction]
fn pmb_3d(youngs: f64, fracture_energy: f64, horizon: f64) -> (f64, f64) {
    let m = Pmb::three_d(youngs, fracture_energy, horizon);
    (m.micromodulus, m.critical_stretch)
}

/// 3D PMB constants (c [N/m^6], s0 [-]) for a critical stretch s0 given directly.
#[pyfunction]
fn pmb_3d_with_s0(youngs: f64, critical_stretch: f64, horizon: f64) -> (f64, f64) {
    let m = Pmb::three_d_with_s0(youngs, critical_stretch, horizon);
    (m.micromodulus, m.critical_stretch)
}

/// 3D constants (c [N/m^6], s0 [-]) of the bilinear softening bond of fracture energy G0 and
/// softening ratio k = s0 / s_e.
#[pyfunction]
fn bilinear_3d(
    youngs: f64,
    fracture_energy: f64,
    horizon: f64,
    softening_ratio: f64,
) -> (f64, f64) {
    let m = Bilinear::three_d(youngs, fracture_energy, horizon, softening_ratio);
    (m.micromodulus, m.critical_stretch)
}

/// The variant named `value` among `choices`, or an error naming the case-file `key`.
fn choice<T: Copy>(key: &str, value: &str, choices: &[(&str, T)]) -> PyResult<T> {
    choices
        .iter()
        .find(|(name, _)| *name == value)
        .map(|&(_, variant)| variant)
        .ok_or_else(|| {
            let names: Vec<String> = choices.iter().map(|(n, _)| format!("'{n}'")).collect();
            PeripointError::new_err(format!(
                "{key}: '{value}' is not one of {}",
                names.join(", ")
            ))
        })
}

/// Regular 2D grid: returns (positions (N, 2), volumes (N,), spacing (dx, dy)).
#[pyfunction]
#[allow(clippy::type_complexity)]
fn grid_2d<'py>(
    py: Python<'py>,
    lo: [f64; 2],
    hi: [f64; 2],
    counts: [usize; 2],
    centring: &str,
    thickness: f64,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    (f64, f64),
)> {
    let (cloud, h) = regular_grid_2d(lo, hi, counts, centring_of(centring)?, thickness);
    let pos = to_array(py, fields::<2>(&cloud.coords));
    Ok((pos, PyArray1::from_vec(py, cloud.volumes), (h[0], h[1])))
}

/// Regular 3D grid: returns (positions (N, 3), volumes (N,), spacing (dx, dy, dz)).
#[pyfunction]
#[allow(clippy::type_complexity)]
fn grid_3d<'py>(
    py: Python<'py>,
    lo: [f64; 3],
    hi: [f64; 3],
    counts: [usize; 3],
    centring: &str,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    (f64, f64, f64),
)> {
    let (cloud, h) = regular_grid_3d(lo, hi, counts, centring_of(centring)?);
    let pos = to_array(py, fields::<3>(&cloud.coords));
    Ok((
        pos,
        PyArray1::from_vec(py, cloud.volumes),
        (h[0], h[1], h[2]),
    ))
}

fn centring_of(centring: &str) -> PyResult<Centring> {
    choice(
        "discretization.centring",
        centring,
        &[("cell", Centring::Cell), ("vertex", Centring::Vertex)],
    )
}

// The setups below are read by attribute name from the Python objects that
// `peripoint.model` builds (its dataclasses of the same names and fields).

/// The PD part of a body.
#[derive(FromPyObject)]
struct PdInput<'py> {
    /// 'pmb' | 'bilinear'
    law: String,
    /// c [N/m^6]
    micromodulus: f64,
    /// s0 [-]: where the bond breaks (bilinear: where its force reaches zero).
    critical_stretch: f64,
    /// Bilinear: s0 / s_e [-].
    softening_ratio: f64,
    /// delta [m]
    horizon: f64,
    /// Grid spacing for the partial-volume rule [m].
    spacing: f64,
    /// Crack surfaces; bonds across them start broken.
    notches: Vec<SurfaceInput>,
    /// Per node: its bonds never break.
    no_fail: PyReadonlyArray1<'py, bool>,
    /// False: no bond ever breaks.
    breaking: bool,
    /// False: no bond longer than the horizon (LAMMPS PERI's bond set).
    bonds_past_horizon: bool,
    /// The uniaxial-strain modulus M [Pa] the surface correction aims at; None: no correction.
    surface_correction: Option<f64>,
}

impl PdInput<'_> {
    fn to_model<const D: usize>(
        &self,
        surface: fn(&SurfaceInput) -> PyResult<Box<dyn CrackSurface<D>>>,
    ) -> PyResult<PdModel<D>> {
        let (c, s0) = (self.micromodulus, self.critical_stretch);
        let law = choice("material.model", &self.law, &[("pmb", 0), ("bilinear", 1)])?;
        let material: PdMaterial = if law == 0 {
            Pmb {
                micromodulus: c,
                critical_stretch: s0,
            }
            .into()
        } else {
            Bilinear {
                micromodulus: c,
                elastic_limit: s0 / self.softening_ratio,
                critical_stretch: s0,
            }
            .into()
        };
        Ok(PdModel {
            material,
            horizon: self.horizon,
            spacing: self.spacing,
            cuts: self.notches.iter().map(surface).collect::<PyResult<_>>()?,
            no_fail: self.no_fail.as_array().to_vec(),
            breaking: self.breaking,
            bonds_past_horizon: self.bonds_past_horizon,
            surface_correction: self.surface_correction,
        })
    }
}

/// The Finite Point Method part of a body.
#[derive(FromPyObject)]
struct FpmInput<'py> {
    /// E [Pa]
    youngs_modulus: f64,
    /// nu [-]
    poisson_ratio: f64,
    /// 'stress' | 'strain' (2D; ignored in 3D)
    plane: String,
    cloud_size: usize,
    q: f64,
    beta: f64,
    /// Scaling length of the local coordinates [m].
    spacing: f64,
    /// Surfaces clouds may not reach across, as the PD notches.
    cuts: Vec<SurfaceInput>,
    /// (K, 2D + 3) or (K, 2D + 4): node, the outward unit normal n (D), h_f, the traction t (D)
    /// [Pa], ramp rise time (0 for a step), and optionally 1 where the node lies on a fitted
    /// side (`Face::fitted`), 0 elsewhere; in 2D node, n_x, n_y, h_f, t_x, t_y, rise, fitted.
    faces: PyReadonlyArray2<'py, f64>,
    /// 'collocation' | 'fic'
    boundary: String,
}

impl FpmInput<'_> {
    /// The 2D assumption (`material.plane`).
    fn plane_of(&self) -> PyResult<Plane> {
        choice(
            "material.plane",
            &self.plane,
            &[("stress", Plane::Stress), ("strain", Plane::Strain)],
        )
    }

    fn to_model<const D: usize>(
        &self,
        surface: fn(&SurfaceInput) -> PyResult<Box<dyn CrackSurface<D>>>,
    ) -> PyResult<FpmModel<D>> {
        let (e, nu) = (self.youngs_modulus, self.poisson_ratio);
        let elastic = if D == 2 {
            Elasticity::isotropic_2d(e, nu, self.plane_of()?)
        } else {
            Elasticity::isotropic_3d(e, nu)
        };
        let boundary = choice(
            "fpm.boundary",
            &self.boundary,
            &[
                ("collocation", BoundaryMode::Collocation),
                ("fic", BoundaryMode::Fic),
            ],
        )?;
        let f = self.faces.as_array();
        let width = 2 * D + 3;
        if f.ncols() != width && f.ncols() != width + 1 && f.nrows() > 0 {
            return Err(PeripointError::new_err(format!(
                "fpm.faces: expected an array of shape (K, {width}) or (K, {})",
                width + 1
            )));
        }
        let faces = f
            .rows()
            .into_iter()
            .map(|r| Face {
                node: r[0] as u32,
                normal: std::array::from_fn(|d| r[1 + d]),
                spacing: r[1 + D],
                traction: std::array::from_fn(|d| r[2 + D + d]),
                amplitude: if r[2 + 2 * D] > 0.0 {
                    Amplitude::Ramp {
                        rise_time: r[2 + 2 * D],
                    }
                } else {
                    Amplitude::Step
                },
                fitted: r.len() > width && r[width] != 0.0,
            })
            .collect();
        Ok(FpmModel {
            elastic,
            cloud_size: self.cloud_size,
            weight: WeightParams {
                q: self.q,
                beta: self.beta,
            },
            spacing: self.spacing,
            cuts: self.cuts.iter().map(surface).collect::<PyResult<_>>()?,
            faces,
            boundary,
        })
    }
}

fn segment(s: [f64; 4]) -> Segment {
    Segment {
        p: [s[0], s[1]],
        q: [s[2], s[3]],
    }
}

/// `n` numbers of a setup field as an array, or an error naming the field.
fn numbers<const N: usize>(field: &str, s: &[f64]) -> PyResult<[f64; N]> {
    s.try_into().map_err(|_| {
        PeripointError::new_err(format!("{field}: expected {N} numbers, got {}", s.len()))
    })
}

/// A crack surface (a notch, or a cut FPM clouds may not reach across) [m]: its kind, and its
/// numbers in the kind's order.
#[derive(FromPyObject)]
struct SurfaceInput {
    /// 'segment' (2D: x0, y0, x1, y1), 'rectangle' (3D: corner x, y, z, edge a, edge b) or
    /// 'polygon' (3D: x, y, z of each vertex in order, at least 3).
    kind: String,
    numbers: Vec<f64>,
}

/// A 2D crack surface: a segment.
fn surface_2d(s: &SurfaceInput) -> PyResult<Box<dyn CrackSurface<2>>> {
    choice("notches.kind", &s.kind, &[("segment", ())])?;
    Ok(Box::new(segment(numbers("notches", &s.numbers)?)))
}

/// A 3D crack surface: a rectangle or a planar polygon.
fn surface_3d(s: &SurfaceInput) -> PyResult<Box<dyn CrackSurface<3>>> {
    let polygon = choice(
        "notches.kind",
        &s.kind,
        &[("rectangle", false), ("polygon", true)],
    )?;
    if !polygon {
        let [x, y, z, ax, ay, az, bx, by, bz] = numbers("notches", &s.numbers)?;
        return Ok(Box::new(Rectangle {
            corner: [x, y, z],
            edges: [[ax, ay, az], [bx, by, bz]],
        }));
    }
    if !s.numbers.len().is_multiple_of(3) {
        return Err(PeripointError::new_err(format!(
            "notches: a polygon takes 3 numbers per vertex, got {}",
            s.numbers.len()
        )));
    }
    let vertices: Vec<[f64; 3]> = s
        .numbers
        .chunks_exact(3)
        .map(|v| [v[0], v[1], v[2]])
        .collect();
    Ok(Box::new(PlanarPolygon::new(&vertices).map_err(to_py)?))
}

/// A body load density on a node set.
#[derive(FromPyObject)]
struct LoadInput<'py> {
    nodes: PyReadonlyArray1<'py, u32>,
    /// [N/m^3], one number per axis
    value: Vec<f64>,
    /// 'step' | 'ramp'
    amplitude: String,
    /// [s], for a ramp
    rise_time: f64,
}

impl LoadInput<'_> {
    fn to_load<const D: usize>(&self) -> PyResult<BodyLoad<D>> {
        let amplitude = match self.amplitude.as_str() {
            "step" => Amplitude::Step,
            "ramp" => Amplitude::Ramp {
                rise_time: self.rise_time,
            },
            other => {
                return Err(PeripointError::new_err(format!(
                    "loads.amplitude: '{other}' is not one of 'step', 'ramp'"
                )))
            }
        };
        Ok(BodyLoad {
            nodes: self.nodes.as_array().to_vec(),
            value: numbers("loads.value", &self.value)?,
            amplitude,
        })
    }
}

/// One displacement component of a node set, held or moved at a constant velocity.
#[derive(FromPyObject)]
struct ConstraintInput<'py> {
    nodes: PyReadonlyArray1<'py, u32>,
    /// 0: x, 1: y, 2: z
    component: usize,
    /// 'displacement' | 'velocity'
    motion: String,
    /// [m] or [m/s]
    value: f64,
}

impl ConstraintInput<'_> {
    fn to_prescribed(&self) -> PyResult<Prescribed> {
        let motion = match self.motion.as_str() {
            "displacement" => Motion::Displacement(self.value),
            "velocity" => Motion::Velocity(self.value),
            other => {
                return Err(PeripointError::new_err(format!(
                    "constraints.motion: '{other}' is not one of 'displacement', 'velocity'"
                )))
            }
        };
        Ok(Prescribed {
            nodes: self.nodes.as_array().to_vec(),
            component: self.component,
            motion,
        })
    }
}

/// Adaptive switching FPM -> PD of a coupled body.
#[derive(FromPyObject)]
struct SwitchingInput {
    chi: f64,
    /// [m]
    buffer: f64,
    /// 'stretch' | 'relative_displacement'
    measure: String,
    check_every: u64,
    scan_every: u64,
}

impl SwitchingInput {
    fn to_setup(&self) -> PyResult<SwitchingSetup> {
        Ok(SwitchingSetup {
            chi: self.chi,
            buffer: self.buffer,
            check_every: self.check_every,
            scan_every: self.scan_every,
            measure: choice(
                "switching.measure",
                &self.measure,
                &[
                    ("stretch", Measure::Stretch),
                    ("relative_displacement", Measure::RelativeDisplacement),
                ],
            )?,
        })
    }
}

/// Several materials (`peripoint.model.MaterialsInput`): per node its material, per material
/// its density and the constants of the models present.
#[derive(FromPyObject)]
struct MaterialsInput<'py> {
    of_node: PyReadonlyArray1<'py, u8>,
    /// [kg/m^3]
    density: Vec<f64>,
    /// PD: c [N/m^6] and s0 of each material's PMB bond (empty without PD).
    micromodulus: Vec<f64>,
    critical_stretch: Vec<f64>,
    /// FPM: E [Pa] and nu (each material's; with the plane of the body's FPM input).
    youngs_modulus: Vec<f64>,
    poisson_ratio: Vec<f64>,
}

impl MaterialsInput<'_> {
    fn to_materials<const D: usize>(&self, fpm: Option<&FpmModel<D>>, plane: Plane) -> Materials {
        let bond_law = (self.micromodulus.iter().zip(&self.critical_stretch))
            .map(|(&c, &s0)| {
                Pmb {
                    micromodulus: c,
                    critical_stretch: s0,
                }
                .into()
            })
            .collect();
        let elastic = match fpm {
            None => Vec::new(),
            Some(_) => (self.youngs_modulus.iter().zip(&self.poisson_ratio))
                .map(|(&e, &nu)| {
                    if D == 2 {
                        Elasticity::isotropic_2d(e, nu, plane)
                    } else {
                        Elasticity::isotropic_3d(e, nu)
                    }
                })
                .collect(),
        };
        Materials {
            of_node: self.of_node.as_array().to_vec(),
            density: self.density.clone(),
            bond_law,
            elastic,
        }
    }
}

/// A body class of dimension `$d` over `Simulation<$d>`: `$surface` makes the crack surfaces
/// of its notches and cuts. The methods are the same in 2D and 3D; arrays of vectors
/// have shape (N, D).
macro_rules! simulation_class {
    ($name:ident, $d:literal, $surface:path, $doc:literal) => {
#[doc = $doc]
#[pyclass(module = "peripoint._core")]
struct $name {
    sim: Simulation<$d>,
    /// The part of the body this engine advances when it runs as one of several
    /// (`split`; `peripoint_core::step::part`).
    part: Option<peripoint_core::step::Part>,
}

impl $name {
    /// The engine and its part, borrowed apart (a step of the part).
    fn sim_and_part(&mut self) -> PyResult<(&mut Simulation<$d>, &peripoint_core::step::Part)> {
        match &self.part {
            Some(part) => Ok((&mut self.sim, part)),
            None => Err(PeripointError::new_err("parts: call split first")),
        }
    }
}

#[pymethods]
impl $name {
    #[new]
    #[pyo3(signature = (positions, volumes, density, loads, constraints, pd=None, fpm=None,
        fpm_nodes=None, initial_displacement=None, initial_velocity=None, dt=None, safety_factor=0.8,
        damping=0.0, threads=0, energy_every=20, switching=None, materials=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        positions: PyReadonlyArray2<'_, f64>,
        volumes: PyReadonlyArray1<'_, f64>,
        density: f64,
        loads: Vec<LoadInput<'_>>,
        constraints: Vec<ConstraintInput<'_>>,
        pd: Option<PdInput<'_>>,
        fpm: Option<FpmInput<'_>>,
        fpm_nodes: Option<PyReadonlyArray1<'_, u32>>,
        initial_displacement: Option<PyReadonlyArray2<'_, f64>>,
        initial_velocity: Option<PyReadonlyArray2<'_, f64>>,
        dt: Option<f64>,
        safety_factor: f64,
        damping: f64,
        threads: usize,
        energy_every: u64,
        switching: Option<SwitchingInput>,
        materials: Option<MaterialsInput<'_>>,
    ) -> PyResult<Self> {
        let switching = switching.map(|s| s.to_setup()).transpose()?;
        let coords = columns::<$d>(&positions, "positions", None)?;
        let n = coords[0].len();
        let points: Vec<[f64; $d]> = (0..n).map(|i| std::array::from_fn(|d| coords[d][i])).collect();
        let volumes = volumes.as_array().to_vec();
        let body_loads = loads
            .iter()
            .map(LoadInput::to_load::<$d>)
            .collect::<PyResult<Vec<_>>>()?;
        let prescribed = constraints
            .iter()
            .map(ConstraintInput::to_prescribed)
            .collect::<PyResult<Vec<_>>>()?;
        let u0 = initial_displacement
            .map(|a| columns::<$d>(&a, "initial_displacement", Some(n)))
            .transpose()?;
        let fpm_nodes: Vec<u32> = fpm_nodes.map(|a| a.as_array().to_vec()).unwrap_or_default();
        let v0 = initial_velocity
            .map(|a| columns::<$d>(&a, "initial_velocity", Some(n)))
            .transpose()?;
        let plane = match &fpm {
            Some(f) if $d == 2 => f.plane_of()?,
            _ => Plane::Stress,
        };
        let pd = pd.map(|p| p.to_model($surface)).transpose()?;
        let fpm = fpm.map(|f| f.to_model($surface)).transpose()?;
        let materials = materials.map(|m| m.to_materials(fpm.as_ref(), plane));
        let sim = guarded(move || {
            Simulation::new(BodySetup {
                cloud: NodeCloud::from_points(&points, volumes)?,
                density,
                materials,
                pd,
                fpm,
                fpm_nodes,
                loads: body_loads,
                prescribed,
                initial_displacement: u0,
                initial_velocity: v0,
                dt,
                safety_factor,
                damping,
                threads,
                energy_every,
                switching,
            })
        })?;
        Ok($name { sim, part: None })
    }

    /// Seconds the time loop's thread 0 spent per phase so far: {phase: seconds}.
    fn phase_seconds(&self) -> std::collections::HashMap<&'static str, f64> {
        self.sim.phase_seconds().into_iter().collect()
    }

    /// Seconds per part of the engine's setup, in the order it ran them: (part, seconds).
    fn setup_seconds(&self) -> Vec<(&'static str, f64)> {
        self.sim.setup_seconds().to_vec()
    }
    /// The time loop's FPM traction solves so far: (solves, GMRES iterations in all, most
    /// iterations of one solve); iterations are 0 for the banded LU.
    fn traction_solves(&self) -> (u64, u64, u64) {
        let c = self.sim.traction_solves();
        (c.solves, c.iterations, c.max)
    }
    /// Switch events so far: (nodes switched, of them late, blocked triggers).
    fn switch_counts(&self) -> (u64, u64, u64) {
        let c = self.sim.switch_counts();
        (c.switched, c.late, c.blocked)
    }

    /// Advance `steps` time steps (the GIL is released meanwhile).
    fn run(&mut self, py: Python<'_>, steps: u64) -> PyResult<()> {
        let sim = &mut self.sim;
        py.allow_threads(|| guarded(|| sim.run(steps)))
    }

    /// Cut the body into `count` parts (`peripoint_core::step::part`) and take part `index`
    /// as this engine's own. Returns every part's (first node, end node, first node read,
    /// end node read): the halo of a part is what it reads beyond its own nodes.
    fn split(&mut self, count: usize, index: usize) -> PyResult<Vec<(usize, usize, usize, usize)>> {
        let parts = self.sim.parts(count).map_err(to_py)?;
        let Some(own) = parts.get(index) else {
            return Err(PeripointError::new_err(format!(
                "parts: index {index} of {count} parts"
            )));
        };
        self.part = Some(own.clone());
        Ok(parts
            .iter()
            .map(|p| (p.nodes.start, p.nodes.end, p.reads.start, p.reads.end))
            .collect())
    }
    /// The first half of a step of this engine's part: kick, drift, prescribed motion. Its
    /// halo's displacements must be set (`set_displacement_rows`) before `finish_part_step`.
    fn begin_part_step(&mut self, py: Python<'_>) -> PyResult<()> {
        let (sim, part) = self.sim_and_part()?;
        py.allow_threads(|| guarded(|| Ok(sim.begin_step_part(part))))
    }
    /// The even bands of this engine's part that read none of its halo, while the halo is on
    /// its way; then `finish_part_step(interior_done=True)`.
    fn interior_part_forces(&mut self, py: Python<'_>) -> PyResult<()> {
        let (sim, part) = self.sim_and_part()?;
        py.allow_threads(|| guarded(|| Ok(sim.interior_forces_part(part))))
    }
    /// The second half of the step of this engine's part: forces (but the interior bands
    /// where `interior_done`), kick, bookkeeping.
    #[pyo3(signature = (interior_done = false))]
    fn finish_part_step(&mut self, py: Python<'_>, interior_done: bool) -> PyResult<()> {
        let (sim, part) = self.sim_and_part()?;
        py.allow_threads(|| guarded(|| sim.finish_step_part(part, interior_done)))
    }
    /// Displacement of the nodes start..end, (end - start, D) [m].
    fn displacement_rows<'py>(
        &self,
        py: Python<'py>,
        start: usize,
        end: usize,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let u = self.sim.displacement();
        if start > end || end > u[0].len() {
            return Err(PeripointError::new_err(format!(
                "displacement_rows: {start}..{end} outside 0..{}",
                u[0].len()
            )));
        }
        Ok(to_array(py, u.map(|c| &c[start..end])))
    }
    /// Set the displacement of the nodes start..start + len(u) as it is (a part's halo).
    fn set_displacement_rows(&mut self, start: usize, u: PyReadonlyArray2<'_, f64>) -> PyResult<()> {
        let cols = columns::<$d>(&u, "u", None)?;
        let sim = &mut self.sim;
        guarded(|| sim.set_displacement_of(start, std::array::from_fn(|d| &cols[d][..])))
    }
    /// Broken bond entries of the nodes start..end (each broken bond counts at both ends).
    fn broken_entries_of(&self, start: usize, end: usize) -> u64 {
        self.sim
            .bonds()
            .map_or(0, |b| b.broken_entries_of(start..end))
    }
    /// The bond entries (the state's bond arrays) of the slices holding nodes start..end,
    /// start and end at slice boundaries (`split`'s parts).
    fn bond_entries_of(&self, start: usize, end: usize) -> (usize, usize) {
        self.sim
            .bonds()
            .map_or((0, 0), |b| {
                let r = b.entries_of(start..end);
                (r.start, r.end)
            })
    }
    /// The nodes of each prescribed motion, in the order of the state's reactions.
    fn prescribed_nodes<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray1<u32>>> {
        self.sim
            .prescribed_nodes()
            .map(|n| PyArray1::from_slice(py, n))
            .collect()
    }

    /// Advance `steps` time steps with the reference executor: the stages of a step one after
    /// the other on one thread (the same bits as `run`, slower; for tests and for reading).
    fn step_reference(&mut self, py: Python<'_>, steps: u64) -> PyResult<()> {
        let sim = &mut self.sim;
        py.allow_threads(|| guarded(|| (0..steps).try_for_each(|_| sim.step())))
    }

    /// Displacement (N, D) [m].
    fn displacement<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array(py, self.sim.displacement())
    }
    /// Velocity (N, D) [m/s].
    fn velocity<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array(py, self.sim.velocity())
    }
    /// Damage phi = broken / initial bonds per node.
    fn damage<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.sim.damage())
    }
    /// Energy samples since the last call: rows (step, time, kinetic, elastic, external work,
    /// dissipated by broken bonds) [J].
    fn take_energy_history<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let h = self.sim.take_energy_history();
        let flat: Vec<f64> = h
            .iter()
            .flat_map(|s| {
                [
                    s.step as f64,
                    s.time,
                    s.kinetic,
                    s.elastic,
                    s.external_work,
                    s.dissipated,
                ]
            })
            .collect();
        PyArray1::from_vec(py, flat)
            .reshape([h.len(), 6])
            .expect("reshape")
    }
    /// Internal force density (N, D) [N/m^3] for a displacement field (no bond breaks).
    fn internal_force<'py>(
        &mut self,
        py: Python<'py>,
        u: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let cols = columns::<$d>(&u, "u", Some(self.sim.nodes()))?;
        let sim = &mut self.sim;
        let f = guarded(|| sim.internal_force(&cols))?;
        Ok(to_array(py, fields::<$d>(&f)))
    }
    /// Strain-energy density (N,) [J/m^3] for a displacement field.
    fn strain_energy_density<'py>(
        &mut self,
        py: Python<'py>,
        u: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let cols = columns::<$d>(&u, "u", Some(self.sim.nodes()))?;
        let sim = &mut self.sim;
        let e = guarded(|| sim.strain_energy_density(&cols))?;
        Ok(PyArray1::from_vec(py, e))
    }

    /// Stress [Pa] at FPM nodes (zero at PD nodes): (N, 3) s_xx, s_yy, s_xy in 2D; (N, 6)
    /// s_xx, s_yy, s_zz, s_yz, s_xz, s_xy in 3D.
    fn stresses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let s = self.sim.stresses();
        let n = s.len();
        let parts = $d * ($d + 1) / 2;
        PyArray1::from_vec(py, s.iter().flat_map(voigt).collect())
            .reshape([n, parts])
            .expect("reshape")
    }
    /// The elastostatic system of an FPM body over the D N dofs (dof = D node + component):
    /// CSR arrays (indptr, indices, data) and the right-hand side.
    #[allow(clippy::type_complexity)]
    fn static_system<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(
        Bound<'py, PyArray1<u64>>,
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
    )> {
        let (p, c, v, r) = guarded(|| self.sim.static_system())?;
        Ok((
            PyArray1::from_vec(py, p.into_iter().map(|x| x as u64).collect()),
            PyArray1::from_vec(py, c),
            PyArray1::from_vec(py, v),
            PyArray1::from_vec(py, r),
        ))
    }
    /// Body-load density (N, D) [N/m^3] at time t.
    fn load_density<'py>(&self, py: Python<'py>, t: f64) -> Bound<'py, PyArray2<f64>> {
        let b = self.sim.load_density(t);
        to_array(py, fields::<$d>(&b))
    }
    /// Work of the loads at time t on the current displacement, sum F . u [J].
    fn load_work(&self, t: f64) -> f64 {
        self.sim.load_work(t)
    }
    /// Overwrite the displacement (N, D) [m], e.g. with a static solution.
    fn set_displacement(&mut self, u: PyReadonlyArray2<'_, f64>) -> PyResult<()> {
        let cols = columns::<$d>(&u, "u", Some(self.sim.nodes()))?;
        let sim = &mut self.sim;
        guarded(|| sim.set_displacement(&cols))
    }
    /// The complete evolving state as a dict of numbers and numpy arrays (checkpoints): step,
    /// time, external_work, initial_energy, displacement / velocity / acceleration (N, D),
    /// reaction / reaction_old (lists of arrays), pd_node (N,) bool, bond_weight and
    /// bond_break_length2 (bond entries), broken / broken_to_fpm (N,) uint32, dissipated (N,),
    /// switch_counts (3,) uint64. `bonds=False` leaves the two bond arrays empty (a checkpoint
    /// takes `bond_changes()` instead).
    #[pyo3(signature = (bonds = true))]
    fn state<'py>(&self, py: Python<'py>, bonds: bool) -> PyResult<Bound<'py, PyDict>> {
        let s = self.sim.state_with(bonds);
        let d = PyDict::new(py);
        d.set_item("step", s.step)?;
        d.set_item("time", s.time)?;
        d.set_item("external_work", s.external_work)?;
        d.set_item("initial_energy", s.initial_energy)?;
        d.set_item("displacement", to_array(py, fields::<$d>(&s.displacement)))?;
        d.set_item("velocity", to_array(py, fields::<$d>(&s.velocity)))?;
        d.set_item("acceleration", to_array(py, fields::<$d>(&s.acceleration)))?;
        let list = |r: Vec<Vec<f64>>| {
            r.into_iter()
                .map(|v| PyArray1::from_vec(py, v))
                .collect::<Vec<_>>()
        };
        d.set_item("reaction", list(s.reaction))?;
        d.set_item("reaction_old", list(s.reaction_old))?;
        d.set_item("pd_node", PyArray1::from_vec(py, s.pd_node))?;
        d.set_item("bond_weight", PyArray1::from_vec(py, s.bond_weight))?;
        d.set_item(
            "bond_break_length2",
            PyArray1::from_vec(py, s.bond_break_length2),
        )?;
        d.set_item("broken", PyArray1::from_vec(py, s.broken))?;
        d.set_item("broken_to_fpm", PyArray1::from_vec(py, s.broken_to_fpm))?;
        d.set_item("dissipated", PyArray1::from_vec(py, s.dissipated))?;
        d.set_item(
            "switch_counts",
            PyArray1::from_vec(py, s.switch_counts.to_vec()),
        )?;
        Ok(d)
    }

    /// Continue from a dict written by `state()` of a body built from the same case; a
    /// missing key, a wrong shape or a mismatch with this case is an error naming it.
    /// Keep a copy of the bond arrays as they are now (call it on the freshly built body).
    fn keep_fresh_bonds(&mut self) {
        self.sim.keep_fresh_bonds();
    }
    /// {"bond_weight": (index, value), "bond_break_length2": (index, value)}: the entries
    /// that changed since `keep_fresh_bonds()` (uint64 indices into the state arrays); None
    /// before it or without PD bonds.
    fn bond_changes<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some([w, b]) = self.sim.bond_changes() else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        for (key, (idx, val)) in [("bond_weight", w), ("bond_break_length2", b)] {
            d.set_item(
                key,
                (PyArray1::from_vec(py, idx), PyArray1::from_vec(py, val)),
            )?;
        }
        Ok(Some(d))
    }
    fn set_state(&mut self, state: &Bound<'_, PyDict>) -> PyResult<()> {
        fn get<'py, T: pyo3::FromPyObject<'py>>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<T> {
            d.get_item(key)?
                .ok_or_else(|| PeripointError::new_err(format!("checkpoint: missing '{key}'")))?
                .extract()
                .map_err(|e| {
                    PeripointError::new_err(format!(
                        "checkpoint: '{key}' has the wrong type or shape: {e}"
                    ))
                })
        }
        let n = self.sim.nodes();
        let field = |key: &str| -> PyResult<Vec<Vec<f64>>> {
            let a: PyReadonlyArray2<'_, f64> = get(state, key)?;
            Ok(columns::<$d>(&a, &format!("checkpoint: '{key}'"), Some(n))?.to_vec())
        };
        let vec_list = |key: &str| -> PyResult<Vec<Vec<f64>>> {
            let l: Vec<PyReadonlyArray1<'_, f64>> = get(state, key)?;
            Ok(l.iter().map(|a| a.as_array().to_vec()).collect())
        };
        let counts: Vec<u64> = get::<PyReadonlyArray1<'_, u64>>(state, "switch_counts")?
            .as_array()
            .to_vec();
        if counts.len() != 3 {
            return Err(PeripointError::new_err(
                "checkpoint: 'switch_counts' needs 3 values",
            ));
        }
        let s = EngineState {
            step: get(state, "step")?,
            time: get(state, "time")?,
            external_work: get(state, "external_work")?,
            initial_energy: get(state, "initial_energy")?,
            displacement: field("displacement")?,
            velocity: field("velocity")?,
            acceleration: field("acceleration")?,
            reaction: vec_list("reaction")?,
            reaction_old: vec_list("reaction_old")?,
            pd_node: get::<PyReadonlyArray1<'_, bool>>(state, "pd_node")?
                .as_array()
                .to_vec(),
            bond_weight: get::<PyReadonlyArray1<'_, f64>>(state, "bond_weight")?
                .as_array()
                .to_vec(),
            bond_break_length2: get::<PyReadonlyArray1<'_, f64>>(state, "bond_break_length2")?
                .as_array()
                .to_vec(),
            broken: get::<PyReadonlyArray1<'_, u32>>(state, "broken")?
                .as_array()
                .to_vec(),
            broken_to_fpm: get::<PyReadonlyArray1<'_, u32>>(state, "broken_to_fpm")?
                .as_array()
                .to_vec(),
            dissipated: get::<PyReadonlyArray1<'_, f64>>(state, "dissipated")?
                .as_array()
                .to_vec(),
            switch_counts: [counts[0], counts[1], counts[2]],
        };
        let sim = &mut self.sim;
        guarded(|| sim.set_state(&s))
    }

    /// Overwrite the velocity (N, D) [m/s] (prescribed dofs keep their motion).
    fn set_velocity(&mut self, v: PyReadonlyArray2<'_, f64>) -> PyResult<()> {
        let cols = columns::<$d>(&v, "v", Some(self.sim.nodes()))?;
        let sim = &mut self.sim;
        guarded(|| sim.set_velocity(&cols))
    }
    /// Node kind per node: 0 = PD, 1 = FPM.
    fn node_kind<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u8>> {
        PyArray1::from_vec(py, self.sim.node_kind())
    }
    /// Node volumes used for masses and energies [m^3] (halved per FPM boundary face).
    fn volumes<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.sim.volumes().to_vec())
    }

    #[getter]
    fn nodes(&self) -> usize {
        self.sim.nodes()
    }
    /// Unique bonds (pairs), notch-cut ones included.
    #[getter]
    fn bonds(&self) -> usize {
        self.sim.bonds().map_or(0, |b| b.directed_bonds / 2)
    }
    #[getter]
    fn directed_bonds(&self) -> usize {
        self.sim.bonds().map_or(0, |b| b.directed_bonds)
    }
    #[getter]
    fn broken_bonds(&self) -> u64 {
        self.sim.bonds().map_or(0, |b| b.broken_bonds() / 2)
    }
    /// Whether the time loop evaluates each bond once for both its ends (a pure-PD body;
    /// `peripoint_core::pairs`), or from each end.
    #[getter]
    fn evaluates_pairs(&self) -> bool {
        self.sim.evaluates_pairs()
    }
    #[getter]
    fn bytes_per_bond(&self) -> f64 {
        self.sim.bonds().map_or(0.0, |b| b.bytes_per_bond())
    }
    /// Bytes of bond data the force kernel reads per directed bond and step.
    #[getter]
    fn kernel_bytes_per_bond(&self) -> f64 {
        self.sim.bonds().map_or(0.0, |b| b.kernel_bytes_per_bond())
    }
    #[getter]
    fn dt(&self) -> f64 {
        self.sim.dt()
    }
    #[getter]
    fn dt_stable(&self) -> f64 {
        self.sim.dt_stable()
    }
    #[getter]
    fn dt_stable_pd(&self) -> Option<f64> {
        Some(self.sim.dt_stable_pd()).filter(|v| v.is_finite())
    }
    #[getter]
    fn dt_stable_fpm(&self) -> Option<f64> {
        Some(self.sim.dt_stable_fpm()).filter(|v| v.is_finite())
    }
    /// How dt_stable_fpm was found: "bound" (a proven lower bound of the stable step),
    /// "estimate" (Arnoldi), or None without FPM.
    #[getter]
    fn dt_stable_fpm_from(&self) -> Option<&'static str> {
        self.sim.dt_stable_fpm_from().map(|how| match how {
            StableStep::Bound => "bound",
            StableStep::Estimate => "estimate",
        })
    }
    /// How the FPM traction conditions are solved: "banded" (LU) or "iterative" (GMRES with
    /// ILUT), or None without any.
    #[getter]
    fn traction_solver(&self) -> Option<&'static str> {
        self.sim.traction_solver().map(|s| match s {
            TractionSolver::Banded => "banded",
            TractionSolver::Iterative => "iterative",
        })
    }
    /// (worst cond(A) of the FPM clouds, node where it occurs), or None.
    #[getter]
    fn fpm_condition(&self) -> Option<(f64, u32)> {
        self.sim.fpm_condition()
    }
    #[getter]
    fn time(&self) -> f64 {
        self.sim.time()
    }
    #[getter]
    fn step(&self) -> u64 {
        self.sim.steps_done()
    }
    #[getter]
    fn threads(&self) -> usize {
        self.sim.threads()
    }
    #[getter]
    fn external_work(&self) -> f64 {
        self.sim.external_work()
    }
}
    };
}

simulation_class!(
    Simulation2D,
    2,
    surface_2d,
    "A 2D body (PD, FPM, or both coupled: then `fpm_nodes` lists the FPM nodes) with its explicit \
time loop. `loads`, `constraints`, `pd`, `fpm` and `switching` are objects with the named fields \
of `LoadInput`, `ConstraintInput`, `PdInput`, `FpmInput` and `SwitchingInput` (peripoint.model \
builds them); notches and FPM cuts are `SurfaceInput`s of kind 'segment' (x0, y0, x1, y1). Vector \
arrays have shape (N, 2)."
);
simulation_class!(
    Simulation3D,
    3,
    surface_3d,
    "A 3D body (PD, FPM, or both coupled) with its explicit time loop, built from the same \
objects as `Simulation2D`; notches and FPM cuts are of kind 'rectangle' (corner, edge a, edge b: 9 \
numbers) or 'polygon' (x, y, z of each vertex), FPM faces rows of 9 numbers (node, n_x, n_y, n_z, \
h_f, t_x, t_y, t_z, rise time), \
`FpmInput.plane` is ignored. Vector arrays have shape (N, 3)."
);

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("PeripointError", m.py().get_type::<PeripointError>())?;
    m.add("DivergenceError", m.py().get_type::<DivergenceError>())?;
    m.add_function(wrap_pyfunction!(pmb_plane_stress, m)?)?;
    m.add_function(wrap_pyfunction!(pmb_plane_stress_with_s0, m)?)?;
    m.add_function(wrap_pyfunction!(bilinear_plane_stress, m)?)?;
    m.add_function(wrap_pyfunction!(grid_2d, m)?)?;
    m.add_function(wrap_pyfunction!(grid_3d, m)?)?;
    m.add_function(wrap_pyfunction!(pmb_3d, m)?)?;
    m.add_function(wrap_pyfunction!(pmb_3d_with_s0, m)?)?;
    m.add_function(wrap_pyfunction!(bilinear_3d, m)?)?;
    m.add("DEFAULT_CLOUD_SIZE_3D", DEFAULT_CLOUD_SIZE_3D)?;
    m.add_class::<Simulation2D>()?;
    m.add_class::<Simulation3D>()?;
    Ok(())
}
