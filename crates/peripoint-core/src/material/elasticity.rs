//! Isotropic linear elasticity in 2D, the constitutive law of the FPM nodes.

/// 2D assumption for classical (local) elasticity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plane {
    Stress,
    Strain,
}

/// Isotropic linear elasticity in 2D, as the stiffness entries of D in
/// sigma = D eps with eps = (u_x,x, u_y,y, u_x,y + u_y,x) (plane stress or plane strain, Timoshenko & Goodier 1970).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Elasticity {
    pub c11: f64,
    pub c12: f64,
    pub c66: f64,
}

impl Elasticity {
    /// E > 0 and -1 < nu < 0.5 (`material.E`, `material.nu`; the case schema checks them).
    pub fn isotropic_2d(youngs: f64, poisson: f64, plane: Plane) -> Self {
        debug_assert!(youngs.is_finite() && youngs > 0.0 && poisson > -1.0 && poisson < 0.5);
        let (e, nu) = (youngs, poisson);
        let c66 = e / (2.0 * (1.0 + nu));
        let (c11, c12) = match plane {
            Plane::Stress => (e / (1.0 - nu * nu), nu * e / (1.0 - nu * nu)),
            Plane::Strain => {
                let f = e / ((1.0 + nu) * (1.0 - 2.0 * nu));
                (f * (1.0 - nu), f * nu)
            }
        };
        Elasticity { c11, c12, c66 }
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
