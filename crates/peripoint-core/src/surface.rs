//! Surface correction of bond-based PD: the energy method (Madenci & Oterkus 2014, "Peridynamic
//! Theory and Its Applications", sec. 4.3; reviewed by Le & Bobaru, Comput. Mech. 61 (2018)
//! 499-518).
//!
//! A node within a horizon of a free surface misses part of its family, so its PD stiffness
//! falls short of the classical one: in a plate four nodes thick with m = 4 the energy density
//! of a uniform strain is two thirds of the classical one at the faces. The energy method
//! measures the shortfall per node and axis. Under the uniaxial strain u = eps x_a e_a a bond
//! of direction n stretches by s = eps n_a^2, so node i holds the PD energy density
//!
//!   W_a(i) = 1/4 sum_j c beta V_j (eps n_a^2)^2 |xi|
//!
//! (the bond law's secant energy, `material::BondLaw::energy_density`), where the classical
//! body holds M eps^2 / 2, M the uniaxial-strain modulus (lambda + 2 mu). The node's factor
//! along axis a is g_a(i) = M eps^2 / (2 W_a(i)). A bond takes its two nodes' mean factor per
//! axis, G_a = (g_a(i) + g_a(j)) / 2 (the same for both directed halves: the pair forces stay
//! equal and opposite), and over its direction n the ellipsoid
//!
//!   G = (sum_a (n_a / G_a)^2)^(-1/2)
//!
//! (Madenci & Oterkus 2014, sec. 4.3); its micromodulus becomes G c. Inside a body of complete
//! families every factor is the same number, the ratio of the continuum PD energy to the
//! discrete sum (partial volumes and the grid make them differ by a few per cent). Where the
//! factors vary (within two horizons of a surface), an affine field no longer gives zero force
//! at a node of complete family: the price of the method, of the order of the factors' change
//! across a horizon.
//!
//! The factors come from the body's families before any bond is cut: a pre-notch is a crack of
//! the body, not one of its surfaces, and a crack face is left as soft as PD makes it. The
//! critical stretch is not corrected.

use crate::bonds::partial_volume;
use crate::geometry::NodeCloud;
use crate::neighbours::Families;
use rayon::prelude::*;

/// Per node and axis, the factor g_a(i) that brings the PD energy density of a uniaxial strain
/// along a to the classical M eps^2 / 2 (module doc). `micromodulus` c, `horizon` delta and
/// `spacing` dx give the bond weights c beta V_j as the bond store computes them; `modulus` M
/// [Pa] is the uniaxial-strain modulus of the classical body. A node without bonds gets 1.
pub fn node_factors<const D: usize>(
    cloud: &NodeCloud<D>,
    families: &Families,
    micromodulus: f64,
    horizon: f64,
    spacing: f64,
    modulus: f64,
) -> Vec<[f64; D]> {
    (0..cloud.len())
        .into_par_iter()
        .map(|i| {
            let xi = cloud.point(i);
            // sum_j w n_a^4 |xi| per axis: W_a(i) = eps^2 / 4 times it.
            let mut sum = [0.0; D];
            for &j in families.of(i) {
                let j = j as usize;
                let xj = cloud.point(j);
                let bond: [f64; D] = std::array::from_fn(|d| xj[d] - xi[d]);
                let len2: f64 = bond.iter().map(|b| b * b).sum();
                let len = len2.sqrt();
                let w = micromodulus * partial_volume(len, horizon, spacing) * cloud.volumes[j];
                for a in 0..D {
                    let n2 = bond[a] * bond[a] / len2;
                    sum[a] += w * n2 * n2 * len;
                }
            }
            // g_a = (M eps^2 / 2) / (eps^2 sum_a / 4) = 2 M / sum_a.
            sum.map(|s| if s > 0.0 { 2.0 * modulus / s } else { 1.0 })
        })
        .collect()
}

/// The factor G of the bond `bond` = x_j - x_i between nodes of factors `gi` and `gj`: the
/// ellipsoid over its direction of the mean factors per axis (module doc). Symmetric in i
/// and j to the last bit.
#[inline]
pub fn bond_factor<const D: usize>(gi: &[f64; D], gj: &[f64; D], bond: &[f64; D]) -> f64 {
    let len2: f64 = bond.iter().map(|b| b * b).sum();
    let mut s = 0.0;
    for a in 0..D {
        let mean = 0.5 * (gi[a] + gj[a]);
        s += bond[a] * bond[a] / (len2 * mean * mean);
    }
    1.0 / s.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_factors_along_every_axis_give_that_factor_to_every_bond() {
        let g = [1.25; 3];
        for bond in [[1.0, 0.0, 0.0], [0.3, -0.4, 0.5], [-2.0, 1.0, 0.25]] {
            assert!((bond_factor(&g, &g, &bond) - 1.25).abs() < 1e-15);
        }
    }

    #[test]
    fn an_axis_bond_takes_the_mean_factor_of_its_axis_and_both_halves_agree() {
        let (gi, gj) = ([1.0, 2.0], [1.5, 4.0]);
        assert_eq!(bond_factor(&gi, &gj, &[0.0, 3.0]), 3.0);
        assert_eq!(bond_factor(&gi, &gj, &[-2.0, 0.0]), 1.25);
        for bond in [[0.3, -0.7], [1.0, 1.0], [-0.2, 0.9]] {
            let back = bond.map(|b| -b);
            assert_eq!(
                bond_factor(&gi, &gj, &bond).to_bits(),
                bond_factor(&gj, &gi, &back).to_bits()
            );
        }
    }
}
