//! Thin PyO3 bindings: numpy arrays in and out, engine errors as Python exceptions, and no panic
//! ever crossing into Python (each call is wrapped in `catch_unwind`).

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, NodeCloud, Segment};
use peripoint_core::loads::{Amplitude, BodyLoad, Motion, Prescribed};
use peripoint_core::material::Pmb;
use peripoint_core::{PdSetup, PdSimulation, PeriError};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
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

fn columns(
    a: &PyReadonlyArray2<'_, f64>,
    name: &str,
    rows: Option<usize>,
) -> PyResult<[Vec<f64>; 2]> {
    let v = a.as_array();
    if v.ncols() != 2 || rows.is_some_and(|r| v.nrows() != r) {
        return Err(PeripointError::new_err(format!(
            "{name}: expected an array of shape ({}, 2), got {:?}",
            rows.map_or("N".to_string(), |r| r.to_string()),
            v.shape()
        )));
    }
    Ok([v.column(0).to_vec(), v.column(1).to_vec()])
}

fn to_array2<'py>(py: Python<'py>, cols: [&[f64]; 2]) -> Bound<'py, PyArray2<f64>> {
    let n = cols[0].len();
    let mut flat = Vec::with_capacity(2 * n);
    for (a, b) in cols[0].iter().zip(cols[1]) {
        flat.push(*a);
        flat.push(*b);
    }
    PyArray1::from_vec(py, flat)
        .reshape([n, 2])
        .expect("reshape of a fresh array")
}

/// Plane-stress PMB constants (c [N/m^6], s0 [-]) from E [Pa], G0 [J/m^2], thickness h [m],
/// horizon delta [m] (SPEC 1.2).
#[pyfunction]
fn pmb_plane_stress(
    youngs: f64,
    fracture_energy: f64,
    thickness: f64,
    horizon: f64,
) -> PyResult<(f64, f64)> {
    guarded(|| {
        Pmb::plane_stress(youngs, fracture_energy, thickness, horizon)
            .map(|m| (m.micromodulus, m.critical_stretch))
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
    let c = match centring {
        "cell" => Centring::Cell,
        "vertex" => Centring::Vertex,
        other => {
            return Err(PeripointError::new_err(format!(
                "discretization.centring: '{other}' is not one of 'cell', 'vertex'"
            )))
        }
    };
    let (cloud, h) = guarded(|| regular_grid_2d(lo, hi, counts, c, thickness))?;
    let pos = to_array2(py, [&cloud.coords[0], &cloud.coords[1]]);
    Ok((pos, PyArray1::from_vec(py, cloud.volumes), (h[0], h[1])))
}

/// A 2D bond-based PD body with its explicit time loop.
#[pyclass(module = "peripoint._core")]
struct PdSimulation2D {
    sim: PdSimulation<2>,
}

#[pymethods]
impl PdSimulation2D {
    #[new]
    #[pyo3(signature = (positions, volumes, density, micromodulus, critical_stretch, horizon, spacing,
        notches, no_fail, loads, constraints, initial_displacement=None, initial_velocity=None,
        dt=None, safety_factor=0.8, breaking=true, threads=0, energy_every=20))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        positions: PyReadonlyArray2<'_, f64>,
        volumes: PyReadonlyArray1<'_, f64>,
        density: f64,
        micromodulus: f64,
        critical_stretch: f64,
        horizon: f64,
        spacing: f64,
        notches: Vec<[f64; 4]>,
        no_fail: PyReadonlyArray1<'_, bool>,
        loads: Vec<(PyReadonlyArray1<'_, u32>, [f64; 2], String, f64)>,
        constraints: Vec<(PyReadonlyArray1<'_, u32>, usize, String, f64)>,
        initial_displacement: Option<PyReadonlyArray2<'_, f64>>,
        initial_velocity: Option<PyReadonlyArray2<'_, f64>>,
        dt: Option<f64>,
        safety_factor: f64,
        breaking: bool,
        threads: usize,
        energy_every: u64,
    ) -> PyResult<Self> {
        let [xs, ys] = columns(&positions, "positions", None)?;
        let n = xs.len();
        let points: Vec<[f64; 2]> = xs.iter().zip(&ys).map(|(&x, &y)| [x, y]).collect();
        let volumes = volumes.as_array().to_vec();
        let no_fail = no_fail.as_array().to_vec();
        let mut body_loads = Vec::new();
        for (nodes, value, amp, rise) in loads {
            let amplitude = match amp.as_str() {
                "step" => Amplitude::Step,
                "ramp" => Amplitude::Ramp { rise_time: rise },
                other => {
                    return Err(PeripointError::new_err(format!(
                        "loads.amplitude: '{other}' is not one of 'step', 'ramp'"
                    )))
                }
            };
            body_loads.push(BodyLoad {
                nodes: nodes.as_array().to_vec(),
                value,
                amplitude,
            });
        }
        let mut prescribed = Vec::new();
        for (nodes, component, kind, value) in constraints {
            let motion = match kind.as_str() {
                "displacement" => Motion::Displacement(value),
                "velocity" => Motion::Velocity(value),
                other => {
                    return Err(PeripointError::new_err(format!(
                        "constraints.kind: '{other}' is not one of 'displacement', 'velocity'"
                    )))
                }
            };
            prescribed.push(Prescribed {
                nodes: nodes.as_array().to_vec(),
                component,
                motion,
            });
        }
        let u0 = initial_displacement
            .map(|a| columns(&a, "initial_displacement", Some(n)))
            .transpose()?;
        let v0 = initial_velocity
            .map(|a| columns(&a, "initial_velocity", Some(n)))
            .transpose()?;
        let sim = guarded(move || {
            let cloud = NodeCloud::from_points(&points, volumes)?;
            let cuts: Vec<Box<dyn CrackSurface<2>>> = notches
                .iter()
                .map(|s| {
                    Box::new(Segment {
                        p: [s[0], s[1]],
                        q: [s[2], s[3]],
                    }) as Box<dyn CrackSurface<2>>
                })
                .collect();
            PdSimulation::new(PdSetup {
                cloud,
                density,
                material: Pmb {
                    micromodulus,
                    critical_stretch,
                },
                horizon,
                spacing,
                cuts,
                no_fail,
                breaking,
                loads: body_loads,
                prescribed,
                initial_displacement: u0,
                initial_velocity: v0,
                dt,
                safety_factor,
                threads,
                energy_every,
            })
        })?;
        Ok(PdSimulation2D { sim })
    }

    /// Advance `steps` time steps (the GIL is released meanwhile).
    fn run(&mut self, py: Python<'_>, steps: u64) -> PyResult<()> {
        let sim = &mut self.sim;
        py.allow_threads(|| guarded(|| sim.run(steps)))
    }

    /// Displacement (N, 2) [m].
    fn displacement<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array2(py, self.sim.displacement())
    }
    /// Velocity (N, 2) [m/s].
    fn velocity<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array2(py, self.sim.velocity())
    }
    /// Damage phi = broken / initial bonds per node.
    fn damage<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.sim.damage())
    }
    /// Energy samples since the last call: rows (step, time, kinetic, elastic, external work).
    fn take_energy_history<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let h = self.sim.take_energy_history();
        let flat: Vec<f64> = h
            .iter()
            .flat_map(|s| [s.step as f64, s.time, s.kinetic, s.elastic, s.external_work])
            .collect();
        PyArray1::from_vec(py, flat)
            .reshape([h.len(), 5])
            .expect("reshape")
    }
    /// Internal force density (N, 2) [N/m^3] for a displacement field (no bond breaks).
    fn internal_force<'py>(
        &mut self,
        py: Python<'py>,
        u: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let cols = columns(&u, "u", Some(self.sim.nodes()))?;
        let sim = &mut self.sim;
        let f = guarded(|| sim.internal_force(&cols))?;
        Ok(to_array2(py, [&f[0], &f[1]]))
    }
    /// Strain-energy density (N,) [J/m^3] for a displacement field.
    fn strain_energy_density<'py>(
        &mut self,
        py: Python<'py>,
        u: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let cols = columns(&u, "u", Some(self.sim.nodes()))?;
        let sim = &mut self.sim;
        let e = guarded(|| sim.strain_energy_density(&cols))?;
        Ok(PyArray1::from_vec(py, e))
    }

    #[getter]
    fn nodes(&self) -> usize {
        self.sim.nodes()
    }
    /// Unique bonds (pairs), notch-cut ones included.
    #[getter]
    fn bonds(&self) -> usize {
        self.sim.bonds().directed_bonds / 2
    }
    #[getter]
    fn directed_bonds(&self) -> usize {
        self.sim.bonds().directed_bonds
    }
    #[getter]
    fn broken_bonds(&self) -> u64 {
        self.sim.bonds().broken_bonds() / 2
    }
    #[getter]
    fn bytes_per_bond(&self) -> f64 {
        self.sim.bonds().bytes_per_bond()
    }
    #[getter]
    fn bond_storage_bytes(&self) -> usize {
        (self.sim.bonds().bytes_per_bond() * self.sim.bonds().directed_bonds as f64) as usize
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

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("PeripointError", m.py().get_type::<PeripointError>())?;
    m.add("DivergenceError", m.py().get_type::<DivergenceError>())?;
    m.add_function(wrap_pyfunction!(pmb_plane_stress, m)?)?;
    m.add_function(wrap_pyfunction!(grid_2d, m)?)?;
    m.add_class::<PdSimulation2D>()?;
    Ok(())
}
