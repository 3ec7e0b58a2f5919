//! Bonds between materials: the law of a bond whose ends lie in two materials, and the table
//! of every pair's law that the bond store reads.
//!
//! The rule (series springs): a bond between materials a and b is taken as two springs in
//! series, each half of it in its own material. Both halves carry the same force, so the bond's
//! micromodulus is the harmonic mean
//!   c_ab = 2 c_a c_b / (c_a + c_b),
//! and at a bond stretch s the half in material a stretches by s_a = c_ab s / c_a. The bond
//! breaks when either half reaches its own critical stretch:
//!   s0_ab = min(s0_a c_a / c_ab, s0_b c_b / c_ab).
//! With a = b both reduce to the material's own constants. Other codes use other mixture rules
//! (the arithmetic mean of the micromoduli, or the smaller critical stretch); a bimaterial's
//! waves depend on the rule only within a horizon of the interface, which is why the
//! reflection test (tests/test_materials.py) holds for waves much longer than the horizon.

use super::{PdMaterial, Pmb};
use crate::error::{PeriError, Result};

impl PdMaterial {
    /// The law of a bond between a node of material `self` and one of `other` (module doc).
    /// Only PMB bonds mix: a bilinear bond between two different materials is refused.
    pub fn across(&self, other: &PdMaterial) -> Result<PdMaterial> {
        if self == other {
            return Ok(*self);
        }
        match (self, other) {
            (PdMaterial::Pmb(a), PdMaterial::Pmb(b)) => {
                let (ca, cb) = (a.micromodulus, b.micromodulus);
                let c = 2.0 * ca * cb / (ca + cb);
                let s0 = (a.critical_stretch * ca / c).min(b.critical_stretch * cb / c);
                Ok(Pmb {
                    micromodulus: c,
                    critical_stretch: s0,
                }
                .into())
            }
            _ => Err(PeriError::input(
                "material.model",
                "bonds between two materials need the 'pmb' bond law in both".to_string(),
            )),
        }
    }
}

/// The bond laws of a body: which material each node is of, and the law of a bond between
/// every pair of materials (`PdMaterial::across`).
#[derive(Debug, Clone, PartialEq)]
pub struct BondLaws {
    /// Per node its material; empty: every node is of material 0.
    material_of: Vec<u8>,
    /// The law of a bond between materials a and b at a * count + b.
    pair: Vec<PdMaterial>,
    count: usize,
}

impl BondLaws {
    /// One law for every bond.
    pub fn one(law: PdMaterial) -> Self {
        BondLaws {
            material_of: Vec::new(),
            pair: vec![law],
            count: 1,
        }
    }

    /// Laws per material (`laws[m]`, m < 256) and the material of every node.
    pub fn new(laws: &[PdMaterial], material_of: Vec<u8>) -> Result<Self> {
        let count = laws.len();
        if count == 0 || count > 256 {
            return Err(PeriError::input(
                "material",
                format!("between 1 and 256 materials, got {count}"),
            ));
        }
        if let Some(m) = material_of.iter().find(|&&m| m as usize >= count) {
            return Err(PeriError::input(
                "material",
                format!("a node is of material {m}, but there are {count}"),
            ));
        }
        let mut pair = Vec::with_capacity(count * count);
        for a in laws {
            for b in laws {
                pair.push(a.across(b)?);
            }
        }
        Ok(BondLaws {
            material_of,
            pair,
            count,
        })
    }

    /// The material of node i.
    #[inline]
    pub fn material(&self, i: usize) -> usize {
        self.material_of.get(i).map_or(0, |&m| m as usize)
    }

    /// The law of the bond between nodes i and j.
    #[inline]
    pub fn between(&self, i: usize, j: usize) -> PdMaterial {
        self.pair[self.material(i) * self.count + self.material(j)]
    }

    /// The law the kernels evaluate every bond with: what happens at a crossing. Several
    /// materials are all PMB (`across`), whose force and crossing do not depend on the
    /// constants (those are in each bond's weight and breaking length).
    pub fn kernel_law(&self) -> PdMaterial {
        self.pair[0]
    }

    /// The smallest stretch at which any bond starts to lose stiffness or breaks.
    pub fn smallest_onset_stretch(&self) -> f64 {
        self.pair
            .iter()
            .map(|l| l.damage_onset_stretch())
            .fold(f64::INFINITY, f64::min)
    }

    /// True when the body is of one material.
    pub fn single(&self) -> bool {
        self.count == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pmb(c: f64, s0: f64) -> PdMaterial {
        Pmb {
            micromodulus: c,
            critical_stretch: s0,
        }
        .into()
    }

    #[test]
    fn a_bond_across_two_materials_is_two_springs_in_series() {
        let (a, b) = (pmb(3.0, 0.01), pmb(1.0, 0.02));
        let PdMaterial::Pmb(ab) = a.across(&b).unwrap() else {
            panic!("PMB across PMB is PMB")
        };
        // 1/c = (1/3 + 1/1)/2: c = 1.5. Half a stretches by c s / 3 = s/2, half b by 1.5 s:
        // a breaks at s = 0.02, b at s = 0.02/1.5 = 0.01333, first.
        assert!((ab.micromodulus - 1.5).abs() < 1e-15);
        assert!((ab.critical_stretch - 0.02 / 1.5).abs() < 1e-15);
        assert_eq!(b.across(&a).unwrap(), a.across(&b).unwrap());
        assert_eq!(a.across(&a).unwrap(), a);
    }

    #[test]
    fn a_table_gives_every_pair_its_law() {
        let (a, b) = (pmb(3.0, 0.01), pmb(1.0, 0.02));
        let laws = BondLaws::new(&[a, b], vec![0, 1, 1]).unwrap();
        assert_eq!(laws.between(0, 0), a);
        assert_eq!(laws.between(1, 2), b);
        assert_eq!(laws.between(2, 0), a.across(&b).unwrap());
        assert_eq!(laws.smallest_onset_stretch(), 0.01);
        assert!(BondLaws::new(&[a], vec![1]).is_err());
    }
}
