//! FPM at a material interface: each material's clouds stop at the interface, and a layer of
//! massless nodes on it collocates the continuity of the traction.
//!
//! Navier's form C : grad grad u holds inside one material, where u is smooth; across an
//! interface u is kinked (its strain jumps, its traction does not), and a cloud across the kink
//! would make the strain continuous instead of the traction. So, as at a free boundary:
//! - the interface layer: the FPM nodes of one material next to another (the one of the higher
//!   index when both are FPM; the FPM side against PD), each with the normal n towards the
//!   other material (the mean direction to its nodes of it within 1.5 spacings);
//! - a star's cloud holds nodes of its own material and the layer's only (a one-sided cloud at
//!   the interface, as at a free edge);
//! - a layer node is massless and its displacement follows, like a free boundary node's, from
//!   the collocated condition sigma_own n = sigma_other n (D rows in the traction solve, target
//!   zero), sigma_own from its own cloud and material, sigma_other from a one-sided fit over
//!   itself and the nodes of the other material (of any kind: against PD, the PD nodes'
//!   displacements) with that material's elasticity.
//!
//! The layer stands where its nodes are: on a grid whose interface falls between two rows, half a
//! spacing inside the layer's material, which shifts the interface by that much (a phase of the
//! waves it reflects, not their amplitudes).

use super::clouds::{build_clouds_where, Clouds};
use super::operator::MemberWeights;
use super::wls::{derivative_rows, Basis, Quadratic, WeightParams};
use crate::error::Result;
use crate::geometry::{CrackSurface, NodeCloud};
use crate::material::Elasticity;
use crate::neighbours::find_neighbours_of;
use rayon::prelude::*;

/// The materials of a body's nodes as the FPM sees them (a material is an `Elasticity`) and
/// its interface layer.
pub(super) struct Interface<const D: usize> {
    /// Per node, its material (an index into `elastic`).
    material_of: Vec<u16>,
    elastic: Vec<Elasticity>,
    /// Per node: whether it is in the interface layer.
    in_layer: Vec<bool>,
    /// The layer's nodes (stars), each with its normal n and the material across.
    pub layer: Vec<(u32, [f64; D], u16)>,
}

impl<const D: usize> Interface<D> {
    /// The interface of the FPM nodes `stars` of `cloud` whose nodes are of `elastic(i)`;
    /// None for a body of one material.
    pub fn find(
        cloud: &NodeCloud<D>,
        stars: &[u32],
        elastic: &(dyn Fn(usize) -> Elasticity + Sync),
        spacing: f64,
    ) -> Option<Self> {
        let mut materials: Vec<Elasticity> = Vec::new();
        let material_of: Vec<u16> = (0..cloud.len())
            .map(|i| {
                let e = elastic(i);
                match materials.iter().position(|&o| o == e) {
                    Some(m) => m as u16,
                    None => {
                        materials.push(e);
                        materials.len() as u16 - 1
                    }
                }
            })
            .collect();
        if materials.len() < 2 {
            return None;
        }
        let mut is_star = vec![false; cloud.len()];
        for &s in stars {
            is_star[s as usize] = true;
        }
        let near = find_neighbours_of(cloud, stars, 1.5 * spacing);
        let layer: Vec<(u32, [f64; D], u16)> = (0..stars.len())
            .into_par_iter()
            .filter_map(|k| {
                let i = stars[k] as usize;
                let own = material_of[i];
                // The other material: the layer is on this side if that side is PD or of a
                // lower index.
                let other =
                    near.of(k).iter().map(|&j| j as usize).find(|&j| {
                        material_of[j] != own && (!is_star[j] || material_of[j] < own)
                    })?;
                let across = material_of[other];
                let xi = cloud.point(i);
                let mut n = [0.0; D];
                for &j in near.of(k) {
                    if material_of[j as usize] == across {
                        let xj = cloud.point(j as usize);
                        for d in 0..D {
                            n[d] += xj[d] - xi[d];
                        }
                    }
                }
                let len = n.iter().map(|c| c * c).sum::<f64>().sqrt();
                Some((i as u32, n.map(|c| c / len), across))
            })
            .collect();
        let mut in_layer = vec![false; cloud.len()];
        for &(i, _, _) in &layer {
            in_layer[i as usize] = true;
        }
        Some(Interface {
            material_of,
            elastic: materials,
            in_layer,
            layer,
        })
    }

    /// Whether star i's cloud may hold node j: of its own material, or of the layer.
    pub fn admits(&self, i: usize, j: usize) -> bool {
        self.material_of[i] == self.material_of[j] || self.in_layer[j]
    }

    /// The elasticity of material m.
    pub fn elastic(&self, m: u16) -> Elasticity {
        self.elastic[m as usize]
    }

    /// The fits of the layer's nodes over themselves and the other material's nodes, in the
    /// order of `layer` (the traction across, `sigma_other n`).
    pub fn fits_across<C: CrackSurface<D> + Sync>(
        &self,
        cloud: &NodeCloud<D>,
        cloud_size: usize,
        params: WeightParams,
        spacing: f64,
        cuts: &[C],
    ) -> Result<(Clouds, MemberWeights<D>)>
    where
        Quadratic: Basis<D>,
    {
        let stars: Vec<u32> = self.layer.iter().map(|&(i, _, _)| i).collect();
        let mut across = vec![u16::MAX; cloud.len()];
        for &(i, _, m) in &self.layer {
            across[i as usize] = m;
        }
        let admits = |i: usize, j: usize| self.material_of[j] == across[i];
        let clouds = build_clouds_where(cloud, &stars, cloud_size, spacing, cuts, Some(&admits))?;
        let rows = MemberWeights::from_rows(derivative_rows(cloud, &clouds, params, spacing)?);
        Ok((clouds, rows))
    }
}
