//! FPM rows at a material interface: the divergence form.
//!
//! Navier's form at star i, C_i : grad grad u with the star's own stiffness, holds inside one
//! material only. Across an interface it would make the strain continuous instead of the
//! traction (a bar of two materials in tension would stay uniformly strained). A star whose
//! cloud holds a node of another material therefore collocates the momentum balance in
//! divergence form,
//!   (div sigma)_i = sum_k g_ik . sigma_k,   sigma_k = C_k : grad u_k = C_k : sum_j g_kj (x) u_j,
//! with g the gradient weights of the fits (`wls`): each member k's stress from its own fit
//! and its own material, so that the traction carried across the interface is that of the
//! material on each side. The row reaches the clouds of its members; for isotropic C_k
//! (c12 = lambda, c66 = mu, `Elasticity`) the block of u_j is
//!   B[c][d] = sum_k lambda_k g_ik[c] g_kj[d] + mu_k (g_ik . g_kj) delta_cd + mu_k g_ik[d] g_kj[c],
//! which for one material is Navier's block with the Hessian weights sum_k g_ik (x) g_kj (a
//! consistent second derivative), so the interface rows are exact for quadratic fields in a
//! body of one material as the others are.

use super::clouds::{build_clouds, Clouds};
use super::operator::MemberWeights;
use super::wls::{derivative_rows, Basis, Quadratic, WeightParams};
use crate::error::Result;
use crate::geometry::{CrackSurface, NodeCloud};
use crate::material::Elasticity;
use rayon::prelude::*;

/// The clouds and weights of the stars with the interface stars' clouds widened to their
/// members' clouds (the new members with zero gradient and Hessian weights, so that the
/// gradients, stresses and traction rows of every star stay those of its own fit), and the
/// dynamic row blocks of each interface star over its widened cloud (None: Navier's row).
pub(super) struct Widened<const D: usize> {
    pub clouds: Clouds,
    pub rows: MemberWeights<D>,
    pub blocks: Vec<Option<Vec<[[f64; D]; D]>>>,
}

/// An interface star's widened cloud and its dynamic row's blocks over it.
type WideRow<const D: usize> = (Vec<u32>, Vec<[[f64; D]; D]>);

/// A member's fit: its cloud and the gradient weights of its members.
struct Fit<'a, const D: usize> {
    members: &'a [u32],
    grad: &'a [[f64; D]],
}

fn fit_of<'a, const D: usize>(
    clouds: &'a Clouds,
    rows: &'a MemberWeights<D>,
    k: usize,
) -> Fit<'a, D> {
    let r = clouds.offsets[k]..clouds.offsets[k + 1];
    Fit {
        members: &clouds.members[r.clone()],
        grad: &rows.grad[r],
    }
}

/// The divergence-form blocks of a star with gradient weights `g_star` over `members`
/// (module doc): for each member k, its fit and its material.
fn divergence_blocks<'a, const D: usize>(
    members: &[u32],
    g_star: &[[f64; D]],
    fit: impl Fn(u32) -> (Fit<'a, D>, Elasticity),
) -> WideRow<D> {
    let mut wide: Vec<u32> = members.to_vec();
    let mut blocks = vec![[[0.0; D]; D]; members.len()];
    for (&k, gi) in members.iter().zip(g_star) {
        let (f, e) = fit(k);
        let (lambda, mu) = (e.c12, e.c66);
        for (&j, gk) in f.members.iter().zip(f.grad) {
            let at = match wide.iter().position(|&m| m == j) {
                Some(at) => at,
                None => {
                    wide.push(j);
                    blocks.push([[0.0; D]; D]);
                    wide.len() - 1
                }
            };
            let gg: f64 = (0..D).map(|a| gi[a] * gk[a]).sum();
            for c in 0..D {
                for d in 0..D {
                    let diagonal = if c == d { mu * gg } else { 0.0 };
                    blocks[at][c][d] += lambda * gi[c] * gk[d] + diagonal + mu * gi[d] * gk[c];
                }
            }
        }
    }
    (wide, blocks)
}

/// The widened clouds of the interface stars (module doc); None when no cloud holds two
/// materials. `elastic` gives any node's material, `cloud_size`, `params`, `spacing` and
/// `cuts` are those of the stars' fits (for the fits of members that are not stars).
#[allow(clippy::too_many_arguments)]
pub(super) fn widen<const D: usize, C: CrackSurface<D> + Sync>(
    cloud: &NodeCloud<D>,
    clouds: &Clouds,
    rows: &MemberWeights<D>,
    elastic: &(dyn Fn(usize) -> Elasticity + Sync),
    cloud_size: usize,
    params: WeightParams,
    spacing: f64,
    cuts: &[C],
) -> Result<Option<Widened<D>>>
where
    Quadratic: Basis<D>,
{
    let stars = clouds.stars.len();
    let interface: Vec<bool> = (0..stars)
        .into_par_iter()
        .map(|k| {
            let own = elastic(clouds.stars[k] as usize);
            clouds.of(k).iter().any(|&m| elastic(m as usize) != own)
        })
        .collect();
    if !interface.contains(&true) {
        return Ok(None);
    }
    // Members of interface clouds that are no star get a fit of their own (the same cloud
    // and weights a star there would have).
    let mut star_of = vec![u32::MAX; cloud.len()];
    for (k, &s) in clouds.stars.iter().enumerate() {
        star_of[s as usize] = k as u32;
    }
    let mut others: Vec<u32> = (0..stars)
        .filter(|&k| interface[k])
        .flat_map(|k| clouds.of(k).iter().copied())
        .filter(|&m| star_of[m as usize] == u32::MAX)
        .collect();
    others.sort_unstable();
    others.dedup();
    let other_clouds = build_clouds(cloud, &others, cloud_size, spacing, cuts)?;
    let other_rows =
        MemberWeights::from_rows(derivative_rows(cloud, &other_clouds, params, spacing)?);
    let fit = |m: u32| {
        let f = match star_of[m as usize] {
            u32::MAX => {
                let at = others.binary_search(&m).expect("every member has a fit");
                fit_of(&other_clouds, &other_rows, at)
            }
            k => fit_of(clouds, rows, k as usize),
        };
        (f, elastic(m as usize))
    };
    let wide: Vec<Option<WideRow<D>>> = (0..stars)
        .into_par_iter()
        .map(|k| {
            interface[k].then(|| {
                let own = fit_of(clouds, rows, k);
                divergence_blocks(own.members, own.grad, fit)
            })
        })
        .collect();
    // The stars' clouds again, the interface ones widened.
    let mut out = Clouds {
        stars: clouds.stars.clone(),
        offsets: vec![0],
        members: Vec::new(),
        distance: Vec::new(),
    };
    let (mut grad, mut hess) = (Vec::new(), Vec::new());
    let mut blocks = Vec::with_capacity(stars);
    for (k, w) in wide.into_iter().enumerate() {
        let r = clouds.offsets[k]..clouds.offsets[k + 1];
        out.members.extend_from_slice(&clouds.members[r.clone()]);
        out.distance.extend_from_slice(&clouds.distance[r.clone()]);
        grad.extend_from_slice(&rows.grad[r.clone()]);
        hess.extend_from_slice(&rows.hess[r.clone()]);
        match w {
            Some((members, b)) => {
                let xs = cloud.point(clouds.stars[k] as usize);
                for &m in &members[r.len()..] {
                    let p = cloud.point(m as usize);
                    out.members.push(m);
                    out.distance
                        .push((0..D).map(|d| (p[d] - xs[d]).powi(2)).sum::<f64>().sqrt());
                    grad.push([0.0; D]);
                    hess.push([[0.0; D]; D]);
                }
                blocks.push(Some(b));
            }
            None => blocks.push(None),
        }
        out.offsets.push(out.members.len());
    }
    Ok(Some(Widened {
        clouds: out,
        rows: MemberWeights {
            grad,
            hess,
            worst_condition: rows.worst_condition.max(other_rows.worst_condition),
            worst_node: if other_rows.worst_condition > rows.worst_condition {
                other_rows.worst_node
            } else {
                rows.worst_node
            },
        },
        blocks,
    }))
}
