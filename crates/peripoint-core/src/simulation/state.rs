//! The state the time step advances: the fields of the nodes and the clock.

pub(crate) struct State<const D: usize> {
    /// Displacement [m], velocity [m/s], acceleration [m/s^2] and internal force density
    /// [N/m^3] of every node, padded like `Body::x`.
    pub(crate) u: [Vec<f64>; D],
    pub(crate) v: [Vec<f64>; D],
    pub(crate) a: [Vec<f64>; D],
    pub(crate) f: [Vec<f64>; D],
    /// Strain-energy density [J/m^3] of every node at the last force pass that computed it.
    pub(crate) node_energy: Vec<f64>,
    /// The partners' shares of the force and energy densities while the pair kernel runs
    /// (`crate::pairs`), zero between steps; empty without pairs.
    pub(crate) f_reaction: [Vec<f64>; D],
    pub(crate) energy_reaction: Vec<f64>,
    /// Steps done and the time reached [s].
    pub(crate) step: u64,
    pub(crate) time: f64,
    /// The displacements of the massless FPM boundary nodes at the step's start (the traction
    /// solve's velocities and work use them).
    pub(crate) massless_old: Vec<[f64; D]>,
}
