//! The prototype microelastic brittle (PMB) bond (Silling & Askari 2005): linear in the
//! stretch up to the critical stretch s0, where the bond breaks for good.

use super::{BondLaw, Crossing};
use std::f64::consts::PI;

/// Prototype microelastic brittle (PMB) material, constant micromodulus (Silling & Askari 2005).
///
/// Pairwise force density f = c s mu (xi+eta)/|xi+eta| with stretch s = (|xi+eta|-|xi|)/|xi|;
/// the bond breaks for good once s > s0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pmb {
    /// Micromodulus c [N/m^6 = force per volume^2 per unit stretch].
    pub micromodulus: f64,
    /// Critical stretch s0 [-].
    pub critical_stretch: f64,
}

impl Pmb {
    /// Plane-stress constants from E and the fracture energy G0 (Ha & Bobaru 2010, eqs. 5-6):
    /// c = 9E/(pi h delta^3), and s0 = sqrt(4 pi G0 / (9 E delta)) such that breaking every
    /// bond across a unit length of crack takes G0 h (Silling & Askari 2005).
    ///
    /// Every argument is a positive, finite number: the case schema (`material.E`,
    /// `material.G0`, `geometry.thickness`, `discretization.horizon`) has checked them.
    pub fn plane_stress(youngs: f64, fracture_energy: f64, thickness: f64, horizon: f64) -> Self {
        let s0 = (4.0 * PI * fracture_energy / (9.0 * youngs * horizon)).sqrt();
        Self::plane_stress_with_s0(youngs, s0, thickness, horizon)
    }

    /// Plane-stress micromodulus with a critical stretch given directly (`material.s0`);
    /// the arguments are positive and finite, as for [`Pmb::plane_stress`].
    pub fn plane_stress_with_s0(
        youngs: f64,
        critical_stretch: f64,
        thickness: f64,
        horizon: f64,
    ) -> Self {
        debug_assert!(
            [youngs, critical_stretch, thickness, horizon]
                .iter()
                .all(|x| x.is_finite() && *x > 0.0),
            "PMB constants from non-positive inputs"
        );
        Pmb {
            micromodulus: 9.0 * youngs / (PI * thickness * horizon.powi(3)),
            critical_stretch,
        }
    }

    /// 3D constants from E and G0 (Silling & Askari 2005), bond-based PD fixing nu = 1/4:
    /// with the bulk modulus K = E / (3 (1 - 2 nu)) = 2E/3, c = 18K/(pi delta^4) = 12E/(pi
    /// delta^4) and s0 = sqrt(5 G0 / (9 K delta)) = sqrt(5 G0 / (6 E delta)), such that breaking
    /// every bond across a unit crack area takes G0 (`fracture_energy_3d`). The case schema
    /// refuses any other Poisson ratio for PD in 3D.
    pub fn three_d(youngs: f64, fracture_energy: f64, horizon: f64) -> Self {
        debug_assert!(
            [youngs, fracture_energy, horizon]
                .iter()
                .all(|x| x.is_finite() && *x > 0.0),
            "PMB constants from non-positive inputs"
        );
        let bulk = 2.0 * youngs / 3.0;
        let s0 = (5.0 * fracture_energy / (9.0 * bulk * horizon)).sqrt();
        Self::three_d_with_s0(youngs, s0, horizon)
    }

    /// 3D micromodulus c = 18K/(pi delta^4), K = 2E/3 (nu = 1/4), with a critical stretch given
    /// directly (`material.s0`); the arguments are positive and finite, as for [`Pmb::three_d`].
    pub fn three_d_with_s0(youngs: f64, critical_stretch: f64, horizon: f64) -> Self {
        let bulk = 2.0 * youngs / 3.0;
        Pmb {
            micromodulus: 18.0 * bulk / (PI * horizon.powi(4)),
            critical_stretch,
        }
    }

    /// Fracture energy implied by (c, s0) in 3D: G0 = pi c s0^2 delta^5 / 10, the work of
    /// breaking the bonds across a unit crack area (Silling & Askari 2005).
    pub fn fracture_energy_3d(&self, horizon: f64) -> f64 {
        PI * self.micromodulus * self.critical_stretch.powi(2) * horizon.powi(5) / 10.0
    }

    /// Fracture energy implied by (c, s0) in 2D: G0 = c h s0^2 delta^4 / 4, the work of breaking
    /// the bonds across a unit crack length, each taking c s0^2 |xi| / 2 (Ha & Bobaru 2010).
    pub fn fracture_energy_2d(&self, thickness: f64, horizon: f64) -> f64 {
        self.micromodulus * thickness * self.critical_stretch.powi(2) * horizon.powi(4) / 4.0
    }

    /// Energy of one bond per unit volume of each end: w = c s^2 |xi| / 2 (Silling & Askari 2005).
    #[inline(always)]
    pub fn bond_energy(&self, stretch: f64, length: f64) -> f64 {
        0.5 * self.micromodulus * stretch * stretch * length
    }
}

impl BondLaw for Pmb {
    fn micromodulus(&self) -> f64 {
        self.micromodulus
    }

    fn threshold_stretch(&self) -> f64 {
        self.critical_stretch
    }

    fn damage_onset_stretch(&self) -> f64 {
        self.critical_stretch
    }

    const WEIGHTS_CHANGE_ONLY_TO_ZERO: bool = true;

    /// Past s0 the bond breaks: the energy it held, w s^2 |xi| / 4 per end, is dissipated.
    #[inline(always)]
    fn cross(&self, weight: &mut f64, threshold2: &mut f64, r2: f64, inv_length: f64) -> Crossing {
        let stretch = r2.sqrt() * inv_length - 1.0;
        let dissipated = self.energy_density(*weight, stretch, inv_length);
        *weight = 0.0;
        *threshold2 = f64::INFINITY;
        Crossing {
            dissipated,
            broke: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duran50_constants_match_spec_table() {
        // Duran 50 glass (E = 65 GPa, G0 = 204 J/m^2; Ha & Bobaru 2010), delta = 3 mm and
        // 1 mm: c h and s0 from the closed forms, evaluated independently.
        let m = Pmb::plane_stress(65e9, 204.0, 1.0, 3e-3);
        assert!((m.micromodulus / 6.897e18 - 1.0).abs() < 1e-3);
        assert!((m.critical_stretch / 1.2086e-3 - 1.0).abs() < 1e-4);
        let m = Pmb::plane_stress(65e9, 204.0, 1.0, 1e-3);
        assert!((m.micromodulus / 1.862e20 - 1.0).abs() < 1e-3);
        assert!((m.critical_stretch / 2.0934e-3 - 1.0).abs() < 1e-4);
        // The fracture-energy identity recovers G0.
        assert!((m.fracture_energy_2d(1.0, 1e-3) / 204.0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn three_d_constants_match_the_closed_forms() {
        // Duran 50 at delta = 1 mm: c = 12E/(pi delta^4) (the 3D row of SPEC 1.2, PeriLab's
        // table) = 2.4828e23 N/m^6, s0 = sqrt(5 G0/(6 E delta)) = 1.6172e-3, evaluated by hand.
        let m = Pmb::three_d(65e9, 204.0, 1e-3);
        assert!((m.micromodulus / 2.4828e23 - 1.0).abs() < 1e-4);
        assert!((m.critical_stretch / 1.6172e-3 - 1.0).abs() < 1e-4);
        assert!((m.fracture_energy_3d(1e-3) / 204.0 - 1.0).abs() < 1e-12);
    }
}
