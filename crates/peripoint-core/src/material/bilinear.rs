//! The bilinear softening bond of quasi-brittle materials: linear up to the elastic limit s_e,
//! then a force falling linearly to zero at the critical stretch s0 (the bond-level analogue
//! of the linear softening cohesive law of Hillerborg, Modéer & Petersson 1976):
//!
//!   f(s) = c s                          for s <= s_e,
//!   f(s) = c s_e (s0 - s) / (s0 - s_e)  for s_e < s < s0,   0 for s >= s0.
//!
//! Damage is irreversible: a bond that reached s_m > s_e unloads and reloads along the secant
//! f = c (g(s_m) / s_m) s, g(s) = f(s) / c, which is the secant form of every law here with the
//! weight w = w0 g(s_m) / s_m (`crate::material`). The work of breaking one bond is the area
//! under the curve, c s_e s0 |xi| / 2, against c s0'^2 |xi| / 2 for a PMB bond of critical
//! stretch s0'; with s_e s0 = s0'^2 both take the same fracture energy G0 (the calibration of
//! Silling & Askari 2005, Ha & Bobaru 2010 eq. 6). The softening ratio k = s0 / s_e >= 1 sets
//! the shape: s_e = s0' / sqrt(k), s0 = s0' sqrt(k) (k = 1 is the PMB bond).
//!
//! Energy of a bond at its largest stretch s_m, per end and per unit weight w0 (the strain
//! energy share w s^2 |xi| / 4 of the secant form):
//!   total work  |xi| / 2 * int_0^s_m g ds,  recoverable  |xi| g(s_m) s_m / 4,
//!   dissipated  D(s_m) = |xi| s_e (s_m - g(s_m)) / 4   (the triangle (0,0), (s_e, s_e),
//!   (s_m, g(s_m)) between the loading curve and the secant), D(s0) = |xi| s_e s0 / 4.

use super::{BondLaw, Crossing, Pmb};

/// Bilinear softening bond (module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bilinear {
    /// Micromodulus c [N/m^6].
    pub micromodulus: f64,
    /// Elastic limit s_e [-]: the stretch where softening starts.
    pub elastic_limit: f64,
    /// Critical stretch s0 [-]: the bond carries no force beyond it.
    pub critical_stretch: f64,
}

impl Bilinear {
    /// Plane-stress constants from E, G0 and the softening ratio k = s0 / s_e: c = 9E/(pi h
    /// delta^3) as for PMB, and s_e s0 = 4 pi G0 / (9 E delta) (module doc).
    ///
    /// E, G0, thickness and horizon are positive and finite, and k >= 1: the case schema
    /// (`material.E`, `material.G0`, `geometry.thickness`, `discretization.horizon`,
    /// `material.softening_ratio`) has checked them.
    pub fn plane_stress(
        youngs: f64,
        fracture_energy: f64,
        thickness: f64,
        horizon: f64,
        softening_ratio: f64,
    ) -> Self {
        Self::softening(
            Pmb::plane_stress(youngs, fracture_energy, thickness, horizon),
            softening_ratio,
        )
    }

    /// 3D constants (nu = 1/4) from E, G0 and the softening ratio k = s0 / s_e: c = 12E/(pi
    /// delta^4) as for PMB in 3D, and s_e s0 the square of the 3D PMB critical stretch,
    /// 5 G0 / (6 E delta) (`Pmb::three_d`; module doc). The arguments are checked by the schema.
    pub fn three_d(youngs: f64, fracture_energy: f64, horizon: f64, softening_ratio: f64) -> Self {
        Self::softening(
            Pmb::three_d(youngs, fracture_energy, horizon),
            softening_ratio,
        )
    }

    /// The bilinear bond of the same micromodulus and fracture energy as `pmb`: the work
    /// c s_e s0 |xi| / 2 of breaking a bond equals the PMB bond's c s0_PMB^2 |xi| / 2 in any
    /// dimension, so s_e = s0_PMB / sqrt(k) and s0 = s0_PMB sqrt(k).
    fn softening(pmb: Pmb, softening_ratio: f64) -> Self {
        debug_assert!(softening_ratio.is_finite() && softening_ratio >= 1.0);
        let k = softening_ratio.sqrt();
        Bilinear {
            micromodulus: pmb.micromodulus,
            elastic_limit: pmb.critical_stretch / k,
            critical_stretch: pmb.critical_stretch * k,
        }
    }

    /// g(s) = f(s) / c on the loading curve.
    #[inline]
    pub fn envelope(&self, s: f64) -> f64 {
        let (se, s0) = (self.elastic_limit, self.critical_stretch);
        if s <= se {
            s
        } else if s < s0 {
            se * (s0 - s) / (s0 - se)
        } else {
            0.0
        }
    }

    /// D(s_m) / |xi| per unit weight w0: s_e (s_m - g(s_m)) / 4 (0 on the elastic branch).
    #[inline]
    fn dissipated_per_length(&self, largest_stretch: f64) -> f64 {
        let s = largest_stretch.max(self.elastic_limit);
        0.25 * self.elastic_limit * (s - self.envelope(s))
    }
}

impl BondLaw for Bilinear {
    fn micromodulus(&self) -> f64 {
        self.micromodulus
    }

    fn threshold_stretch(&self) -> f64 {
        self.elastic_limit
    }

    fn damage_onset_stretch(&self) -> f64 {
        self.elastic_limit
    }

    const WEIGHTS_CHANGE_ONLY_TO_ZERO: bool = false;

    /// The threshold of a bond is its largest stretch so far, s_m (s_e at first): the weight w0
    /// of the undamaged bond is w s_m / g(s_m). Past it, the bond softens to the secant of the
    /// new largest stretch and dissipates D(s_new) - D(s_m); past s0 it breaks, having
    /// dissipated D(s0) in all.
    #[inline]
    fn cross(&self, weight: &mut f64, threshold2: &mut f64, r2: f64, inv_length: f64) -> Crossing {
        let largest = threshold2.sqrt() * inv_length - 1.0;
        let softened = largest > self.elastic_limit && largest < self.critical_stretch;
        let undamaged = if softened {
            *weight * largest / self.envelope(largest)
        } else {
            *weight
        };
        let stretch = r2.sqrt() * inv_length - 1.0;
        let before = self.dissipated_per_length(largest);
        let broke = stretch >= self.critical_stretch;
        let reached = if broke {
            self.critical_stretch
        } else {
            stretch
        };
        let dissipated = undamaged * (self.dissipated_per_length(reached) - before) / inv_length;
        if broke {
            *weight = 0.0;
            *threshold2 = f64::INFINITY;
        } else {
            *weight = undamaged * self.envelope(stretch) / stretch;
            *threshold2 = r2;
        }
        Crossing { dissipated, broke }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law(k: f64) -> Bilinear {
        Bilinear::plane_stress(30e9, 100.0, 1.0, 3e-3, k)
    }

    #[test]
    fn the_area_under_the_bond_curve_is_that_of_the_pmb_bond_of_the_same_g0() {
        let pmb = crate::material::Pmb::plane_stress(30e9, 100.0, 1.0, 3e-3);
        for k in [1.0, 2.0, 5.0] {
            let b = law(k);
            assert!((b.micromodulus / pmb.micromodulus - 1.0).abs() < 1e-15);
            // Triangle area s_e s0 / 2 against s0'^2 / 2 (module doc).
            let area = 0.5 * b.elastic_limit * b.critical_stretch;
            let pmb_area = 0.5 * pmb.critical_stretch.powi(2);
            assert!((area / pmb_area - 1.0).abs() < 1e-14, "k = {k}");
            assert!((b.critical_stretch / b.elastic_limit / k - 1.0).abs() < 1e-14);
        }
    }

    /// Stretch a bond of length 1 mm and weight 1 from 0 past s0 in `steps` increments: the
    /// energy dissipated adds up to the area under the curve whatever the increments, and at
    /// each stretch the weight is the secant's.
    #[test]
    fn dissipation_along_a_loading_path_adds_up_to_the_area_under_the_curve() {
        let b = law(4.0);
        let (len, il) = (1e-3, 1e3);
        for steps in [3usize, 17, 400] {
            let (mut w, mut t2) = (1.0, ((1.0 + b.elastic_limit) * len).powi(2));
            let mut total = 0.0;
            let mut broke = false;
            for k in 1..=steps {
                let s = 1.2 * b.critical_stretch * k as f64 / steps as f64;
                let r2 = ((1.0 + s) * len).powi(2);
                if r2 > t2 && !broke {
                    let c = b.cross(&mut w, &mut t2, r2, il);
                    total += c.dissipated;
                    broke = c.broke;
                    if !broke {
                        // The secant through the envelope: w s = g(s).
                        assert!((w * s - b.envelope(s)).abs() <= 1e-12 * b.elastic_limit);
                    }
                }
            }
            assert!(broke && w == 0.0 && t2 == f64::INFINITY);
            let area = 0.25 * b.elastic_limit * b.critical_stretch * len;
            assert!(
                (total / area - 1.0).abs() < 1e-12,
                "{steps} steps: {total} vs {area}"
            );
        }
    }

    #[test]
    fn an_unloaded_bond_keeps_its_damage() {
        let b = law(4.0);
        let (len, il) = (1e-3, 1e3);
        let s_m = 0.5 * (b.elastic_limit + b.critical_stretch);
        let (mut w, mut t2) = (1.0, ((1.0 + b.elastic_limit) * len).powi(2));
        b.cross(&mut w, &mut t2, ((1.0 + s_m) * len).powi(2), il);
        // Reloading below s_m does not cross again; the threshold is s_m.
        assert!((t2.sqrt() * il - 1.0 - s_m).abs() < 1e-12);
        assert!((w - b.envelope(s_m) / s_m).abs() < 1e-12);
        assert!(w < 1.0 && w > 0.0);
    }
}
