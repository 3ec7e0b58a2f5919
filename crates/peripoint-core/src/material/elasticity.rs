//! Isotropic linear elasticity (2D plane stress or strain, 3D), the constitutive law of the FPM
//! nodes.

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

    /// Isotropic linear elasticity in 3D from E > 0 and -1 < nu < 0.5: the Lamé constants
    /// lambda = E nu / ((1 + nu)(1 - 2 nu)) and mu = E / (2 (1 + nu)) as c11 = lambda + 2 mu,
    /// c12 = lambda, c66 = mu (Timoshenko & Goodier 1970).
    pub fn isotropic_3d(youngs: f64, poisson: f64) -> Self {
        debug_assert!(youngs.is_finite() && youngs > 0.0 && poisson > -1.0 && poisson < 0.5);
        let (e, nu) = (youngs, poisson);
        let lambda = e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu));
        let mu = e / (2.0 * (1.0 + nu));
        Elasticity {
            c11: lambda + 2.0 * mu,
            c12: lambda,
            c66: mu,
        }
    }

    /// The stress tensor s[i][j] [Pa] from the displacement gradient g[c][a] = u_c,a in D = 2
    /// or 3 dimensions: s_ii = c11 u_i,i + c12 sum_(k != i) u_k,k and s_ij = c66 (u_i,j + u_j,i).
    /// In 2D (plane stress or strain) and 3D alike c11 = c12 + 2 c66, so this is the isotropic
    /// s = c12 (div u) I + 2 c66 eps.
    #[inline]
    pub fn stress<const D: usize>(&self, g: &[[f64; D]; D]) -> [[f64; D]; D] {
        std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                if i == j {
                    let coef = |k: usize| if k == i { self.c11 } else { self.c12 };
                    let mut s = coef(0) * g[0][0];
                    for k in 1..D {
                        s += coef(k) * g[k][k];
                    }
                    s
                } else {
                    let (a, b) = (i.min(j), i.max(j));
                    self.c66 * (g[a][b] + g[b][a])
                }
            })
        })
    }

    /// Strain-energy density 1/2 eps : sigma [J/m^3] for the displacement gradient g[c][a]:
    /// 1/2 (sum_i s_ii u_i,i + sum_(i<j) s_ij (u_i,j + u_j,i)).
    #[inline]
    pub fn energy_density<const D: usize>(&self, g: &[[f64; D]; D]) -> f64 {
        let s = self.stress(g);
        let mut e = s[0][0] * g[0][0];
        for i in 1..D {
            e += s[i][i] * g[i][i];
        }
        for i in 0..D {
            for j in i + 1..D {
                e += s[i][j] * (g[i][j] + g[j][i]);
            }
        }
        0.5 * e
    }
}

/// The independent stress components in the order the outputs give them: (xx, yy, xy) in 2D,
/// (xx, yy, zz, yz, xz, xy) in 3D (Voigt order).
pub fn voigt<const D: usize>(s: &[[f64; D]; D]) -> Vec<f64> {
    let pairs: &[(usize, usize)] = match D {
        2 => &[(0, 0), (1, 1), (0, 1)],
        _ => &[(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)],
    };
    pairs.iter().map(|&(i, j)| s[i][j]).collect()
}
