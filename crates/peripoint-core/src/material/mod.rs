//! Material laws: the bond laws of the PD nodes, one file each (`pmb`, `bilinear`), and the
//! linear elasticity of the FPM nodes (`elasticity`).
//!
//! Every bond law here has the secant form f = w s e: the force density a bond adds to its
//! node is its current weight w (c beta V_j at first, c the micromodulus, beta the partial
//! volume) times the stretch s = (|xi + eta| - |xi|) / |xi| along the deformed bond direction
//! e, and its share of the node's strain-energy density is w s^2 |xi| / 4 (Silling & Askari
//! 2005): `BondLaw`'s default force and energy methods, which the kernels (`crate::pd`) call for
//! every intact bond. A law says what happens when a bond's stretch first passes its threshold
//! (`BondLaw::cross`): the bond breaks (PMB), or softens and raises its threshold (bilinear). A law is one type implementing
//! `BondLaw` and one variant of `PdMaterial`. A bond between two materials takes the law of
//! `interface` (two springs in series).

mod bilinear;
mod elasticity;
mod interface;
mod pmb;

pub use bilinear::Bilinear;
pub use elasticity::{voigt, Elasticity, Plane};
pub use interface::BondLaws;
pub use pmb::Pmb;

use crate::simd::Lanes;

/// What a bond's crossing of its threshold did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossing {
    /// Energy dissipated, in the units of the bond's share of the strain-energy density of its
    /// node (J/m^3): the node's dissipated energy density grows by it.
    pub dissipated: f64,
    /// Whether the bond broke (carries no force from now on).
    pub broke: bool,
}

/// One bond law: its constants, the force and energy of one bond (the secant form by default),
/// and the update of one bond whose stretch passed its threshold. The kernels call each for
/// every bond; a law that is not of the secant form overrides the force and energy methods.
pub trait BondLaw: Copy {
    /// Micromodulus c [N/m^6]: the weight of a bond is c beta V_j while it is undamaged.
    fn micromodulus(&self) -> f64;
    /// The stretch at which an undamaged bond first calls `cross`.
    fn threshold_stretch(&self) -> f64;
    /// The stretch at which the bond starts to lose stiffness or breaks: adaptive switching
    /// turns FPM nodes into PD before their bonds get there (chi times it).
    fn damage_onset_stretch(&self) -> f64;
    /// True when a bond's weight only ever changes to zero (it breaks, it never softens): the
    /// bonds of a regular grid's slice may then share one weight per slot (`crate::stencil`).
    const WEIGHTS_CHANGE_ONLY_TO_ZERO: bool;
    /// The bond (weight `weight`, squared threshold length `threshold2`, 1/|xi| = `inv_length`)
    /// is at |xi + eta|^2 = `r2` > `threshold2`: update both and say what it cost.
    fn cross(&self, weight: &mut f64, threshold2: &mut f64, r2: f64, inv_length: f64) -> Crossing;

    /// The factor of xi + eta in the force density the bond adds to its node, for one lane:
    /// the secant form f = w s e = w (1/|xi| - 1/r) (xi + eta), r = |xi + eta| (`inv_r` = 1/r).
    #[inline(always)]
    fn force_factor(&self, weight: f64, inv_length: f64, inv_r: f64) -> f64 {
        weight * (inv_length - inv_r)
    }

    /// The bond's share of its node's strain-energy density at stretch s, for one lane: the
    /// secant form w s^2 |xi| / 4.
    #[inline(always)]
    fn energy_density(&self, weight: f64, stretch: f64, inv_length: f64) -> f64 {
        0.25 * weight * stretch * stretch / inv_length
    }

    /// `force_factor` of the lanes in `bits` of a stencil slot (weight and length shared by its
    /// lanes), zero in the others.
    #[inline(always)]
    fn force_factor_lanes<V: Lanes>(&self, bits: u8, weight: f64, inv_length: f64, inv_r: V) -> V {
        V::splat(weight).maskz_mul(bits, V::splat(inv_length) - inv_r)
    }

    /// `energy_density` of the lanes in `bits` of a stencil slot, zero in the others.
    #[inline(always)]
    fn energy_density_lanes<V: Lanes>(
        &self,
        bits: u8,
        weight: f64,
        stretch: V,
        inv_length: f64,
    ) -> V {
        (stretch * stretch).maskz_mul(bits, V::splat(0.25 * weight / inv_length))
    }
}

/// The bond law of a PD body (`material.model`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PdMaterial {
    Pmb(Pmb),
    Bilinear(Bilinear),
}

/// Evaluate `$body` with `$law` bound to the concrete law of the `PdMaterial` `$material`, so
/// that generic code is compiled for each law (a new law adds its arm here).
#[macro_export]
macro_rules! with_law {
    ($material:expr, $law:ident => $body:expr) => {
        match $material {
            $crate::material::PdMaterial::Pmb($law) => $body,
            $crate::material::PdMaterial::Bilinear($law) => $body,
        }
    };
}

impl PdMaterial {
    pub fn micromodulus(&self) -> f64 {
        with_law!(self, law => law.micromodulus())
    }
    pub fn threshold_stretch(&self) -> f64 {
        with_law!(self, law => law.threshold_stretch())
    }
    pub fn damage_onset_stretch(&self) -> f64 {
        with_law!(self, law => law.damage_onset_stretch())
    }
    /// `BondLaw::WEIGHTS_CHANGE_ONLY_TO_ZERO` of the law.
    pub fn weights_change_only_to_zero(&self) -> bool {
        fn of<L: BondLaw>(_: &L) -> bool {
            L::WEIGHTS_CHANGE_ONLY_TO_ZERO
        }
        with_law!(self, law => of(law))
    }
}

impl From<Pmb> for PdMaterial {
    fn from(law: Pmb) -> Self {
        PdMaterial::Pmb(law)
    }
}

impl From<Bilinear> for PdMaterial {
    fn from(law: Bilinear) -> Self {
        PdMaterial::Bilinear(law)
    }
}
