//! Bond-based material models. One struct per model gives both the bond force constant and the
//! bond energy, so the two cannot drift apart (as CabanaPD's force models do).

use crate::error::{PeriError, Result};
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

/// Poisson ratio that bond-based PD imposes in 2D plane stress.
pub const PLANE_STRESS_POISSON: f64 = 1.0 / 3.0;

fn positive(field: &str, value: f64, unit: &str) -> Result<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(PeriError::input(
            field,
            format!("must be a positive number in {unit}, got {value}"),
        ))
    }
}

impl Pmb {
    /// Plane-stress constants from E and the fracture energy G0 (SPEC 1.2):
    /// c = 9E/(pi h delta^3), s0 = sqrt(4 pi G0 / (9 E delta)).
    pub fn plane_stress(
        youngs: f64,
        fracture_energy: f64,
        thickness: f64,
        horizon: f64,
    ) -> Result<Self> {
        let e = positive("material.E", youngs, "Pa")?;
        let g0 = positive("material.G0", fracture_energy, "J/m^2")?;
        let h = positive("material.thickness", thickness, "m")?;
        let d = positive("discretization.horizon", horizon, "m")?;
        Ok(Pmb {
            micromodulus: 9.0 * e / (PI * h * d.powi(3)),
            critical_stretch: (4.0 * PI * g0 / (9.0 * e * d)).sqrt(),
        })
    }

    /// Plane-stress micromodulus with a critical stretch given directly.
    pub fn plane_stress_with_s0(
        youngs: f64,
        critical_stretch: f64,
        thickness: f64,
        horizon: f64,
    ) -> Result<Self> {
        let e = positive("material.E", youngs, "Pa")?;
        let s0 = positive("material.s0", critical_stretch, "(dimensionless)")?;
        let h = positive("material.thickness", thickness, "m")?;
        let d = positive("discretization.horizon", horizon, "m")?;
        Ok(Pmb {
            micromodulus: 9.0 * e / (PI * h * d.powi(3)),
            critical_stretch: s0,
        })
    }

    /// Fracture energy implied by (c, s0) in 2D: G0 = c h s0^2 delta^4 / 4 (SPEC 1.2).
    pub fn fracture_energy_2d(&self, thickness: f64, horizon: f64) -> f64 {
        self.micromodulus * thickness * self.critical_stretch.powi(2) * horizon.powi(4) / 4.0
    }

    /// Energy of one bond per unit volume of each end: w = c s^2 |xi| / 2 (Silling & Askari 2005).
    #[inline(always)]
    pub fn bond_energy(&self, stretch: f64, length: f64) -> f64 {
        0.5 * self.micromodulus * stretch * stretch * length
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duran50_constants_match_spec_table() {
        // SPEC 1.2 table, delta = 3 mm and 1 mm (c*h and s0).
        let m = Pmb::plane_stress(65e9, 204.0, 1.0, 3e-3).unwrap();
        assert!((m.micromodulus / 6.897e18 - 1.0).abs() < 1e-3);
        assert!((m.critical_stretch / 1.2086e-3 - 1.0).abs() < 1e-4);
        let m = Pmb::plane_stress(65e9, 204.0, 1.0, 1e-3).unwrap();
        assert!((m.micromodulus / 1.862e20 - 1.0).abs() < 1e-3);
        assert!((m.critical_stretch / 2.0934e-3 - 1.0).abs() < 1e-4);
        // The fracture-energy identity recovers G0.
        assert!((m.fracture_energy_2d(1.0, 1e-3) / 204.0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_nonpositive_moduli() {
        let e = Pmb::plane_stress(-1.0, 204.0, 1.0, 1e-3).unwrap_err();
        assert!(e.to_string().starts_with("material.E"));
        let e = Pmb::plane_stress(65e9, f64::NAN, 1.0, 1e-3).unwrap_err();
        assert!(e.to_string().starts_with("material.G0"));
    }
}

/// 2D assumption for classical (local) elasticity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plane {
    Stress,
    Strain,
}

/// Isotropic linear elasticity in 2D, as the stiffness entries of D in
/// sigma = D eps with eps = (u_x,x, u_y,y, u_x,y + u_y,x) (SPEC 2.4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Elasticity {
    pub c11: f64,
    pub c12: f64,
    pub c66: f64,
}

impl Elasticity {
    pub fn isotropic_2d(youngs: f64, poisson: f64, plane: Plane) -> Result<Self> {
        let e = positive("material.E", youngs, "Pa")?;
        if !(poisson.is_finite() && poisson > -1.0 && poisson < 0.5) {
            return Err(PeriError::input(
                "material.nu",
                format!("must lie in (-1, 0.5), got {poisson}"),
            ));
        }
        let nu = poisson;
        let c66 = e / (2.0 * (1.0 + nu));
        let (c11, c12) = match plane {
            Plane::Stress => (e / (1.0 - nu * nu), nu * e / (1.0 - nu * nu)),
            Plane::Strain => {
                let f = e / ((1.0 + nu) * (1.0 - 2.0 * nu));
                (f * (1.0 - nu), f * nu)
            }
        };
        Ok(Elasticity { c11, c12, c66 })
    }

    /// sigma = (s_xx, s_yy, s_xy) from the displacement gradient (u_x,x, u_x,y, u_y,x, u_y,y).
    #[inline]
    pub fn stress(&self, grad: [f64; 4]) -> [f64; 3] {
        let [uxx, uxy, uyx, uyy] = grad;
        [
            self.c11 * uxx + self.c12 * uyy,
            self.c12 * uxx + self.c11 * uyy,
            self.c66 * (uxy + uyx),
        ]
    }

    /// Strain-energy density 1/2 eps : sigma [J/m^3].
    #[inline]
    pub fn energy_density(&self, grad: [f64; 4]) -> f64 {
        let s = self.stress(grad);
        0.5 * (s[0] * grad[0] + s[1] * grad[3] + s[2] * (grad[1] + grad[2]))
    }
}
