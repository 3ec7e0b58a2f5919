//! The body: what the setup derives from a case and the run changes only where the body itself
//! changes (bonds break or soften, FPM nodes switch to PD, boundary nodes leave the traction
//! solve): geometry, bonds, FPM operator, node kinds, volumes, loads, the time step.

use super::StableStep;
use crate::bonds::BondStore;
use crate::fpm::FpmOperator;
use crate::loads::{BodyLoad, Prescribed};
use crate::material::PdMaterial;
use crate::pairs::PairSchedule;
use crate::switching::Switching;

pub(crate) struct Body<const D: usize> {
    /// Real nodes (the arrays below hold padding after them).
    pub(crate) n: usize,
    /// Reference positions, padded to the bond store's slices [m].
    pub(crate) x: [Vec<f64>; D],
    /// Node volume; at FPM boundary nodes halved per face, the control volume the boundary
    /// equation implies (a node on a face owns half a cell), so that masses, energies and edge
    /// forces add up.
    pub(crate) volume: Vec<f64>,
    /// Node volumes before the FPM halved them at boundary faces (a boundary node that switches
    /// to PD takes its full cell again).
    pub(crate) full_volume: Vec<f64>,
    /// Mass density [kg/m^3] per node and its inverse (padded: the dummies take the first
    /// material's), and mass-proportional damping [1/s].
    pub(crate) density: Vec<f64>,
    pub(crate) inv_density: Vec<f64>,
    pub(crate) damping: f64,
    /// The bonds and their law (PD nodes), and the FPM operator (FPM nodes).
    pub(crate) pd: Option<(BondStore, PdMaterial)>,
    pub(crate) fpm: Option<FpmOperator<D>>,
    /// The bands and forward slots of the pair kernel, where every bond is evaluated once
    /// (`crate::pairs`); None: the directed loop.
    pub(crate) pairs: Option<PairSchedule>,
    /// Nodes without mass (FPM boundary nodes under traction collocation).
    pub(crate) massless: Vec<bool>,
    /// Node kind: FPM (true) or PD.
    pub(crate) is_fpm: Vec<bool>,
    /// Per node, its star in the FPM operator (u32::MAX for none).
    pub(crate) star_of: Vec<u32>,
    /// The loaded faces on massless nodes: (face, position among the massless nodes).
    pub(crate) loaded_faces: Vec<(u32, u32)>,
    /// Body forces (edge tractions on PD nodes included) and prescribed motions.
    pub(crate) loads: Vec<BodyLoad<D>>,
    pub(crate) prescribed: Vec<Prescribed>,
    /// Adaptive switching FPM -> PD (None: the partition is fixed).
    pub(crate) switching: Option<Switching>,
    /// The time step and the stable steps of the PD and FPM parts [s].
    pub(crate) dt: f64,
    pub(crate) dt_stable: f64,
    pub(crate) dt_stable_pd: f64,
    pub(crate) dt_stable_fpm: f64,
    /// How `dt_stable_fpm` was found (None without FPM).
    pub(crate) dt_stable_fpm_from: Option<StableStep>,
}

impl<const D: usize> Body<D> {
    /// The length of the padded per-node arrays.
    pub(crate) fn padded(&self) -> usize {
        self.pd.as_ref().map_or(self.n, |(b, _)| b.padded_nodes())
    }
}
