//! The complete evolving state of a body, for checkpoints and restarts: everything the time
//! loop carries from one step to the next, and nothing the setup derives again from the case
//! (geometry, families, FPM rows, loads). A body rebuilt from the same case and given this
//! state continues exactly as the original would have: the same bonds break at the same steps
//! and the fields agree bit for bit.

use super::*;
use crate::bonds::BondState;

/// The bond state of the freshly built body (`Simulation::keep_fresh_bonds`): the store's own
/// compact form, a few bytes per slot row where the slices are stencils.
pub(crate) struct FreshBonds {
    /// With the slices' active lanes: under a law whose weights change only to zero, a bond
    /// entry can change only where its slot row's intact or breakable byte, or its slice's
    /// active lanes, changed (a break, a switch).
    bonds: BondState,
    lane_active: Vec<u8>,
}

/// A snapshot of the evolving state (SI units). Per-node arrays hold the `n` real nodes;
/// per-bond arrays follow the bond store's entry order (padding included), which a rebuild
/// from the same case reproduces.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineState {
    pub step: u64,
    pub time: f64,
    pub external_work: f64,
    pub initial_energy: f64,
    pub displacement: Vec<Vec<f64>>,
    pub velocity: Vec<Vec<f64>>,
    pub acceleration: Vec<Vec<f64>>,
    /// Reactions at the prescribed dofs, this step and the one before (their work).
    pub reaction: Vec<Vec<f64>>,
    pub reaction_old: Vec<Vec<f64>>,
    /// Node kind: true for PD (switching turns FPM nodes into PD nodes).
    pub pd_node: Vec<bool>,
    /// Bond weights (0 once broken) and squared breaking lengths, per bond entry
    /// (`BondStore::entry_values`).
    pub bond_weight: Vec<f64>,
    pub bond_break_length2: Vec<f64>,
    /// Per node: broken bonds, bonds to FPM nodes broken, energy density dissipated.
    pub broken: Vec<u32>,
    pub broken_to_fpm: Vec<u32>,
    pub dissipated: Vec<f64>,
    /// Nodes switched, late switches, blocked triggers.
    pub switch_counts: [u64; 3],
}

fn wrong(what: &str, detail: String) -> PeriError {
    PeriError::input(
        "checkpoint",
        format!("{what} {detail}; the checkpoint does not belong to this case (rebuild it with the case it was written with)"),
    )
}

impl<const D: usize> Simulation<D> {
    pub fn state(&self) -> EngineState {
        self.state_with(true)
    }

    /// `state`, with the two bond arrays (most of its bytes) left empty unless `bonds`: a
    /// checkpoint takes them from `bond_changes` instead.
    pub fn state_with(&self, bonds: bool) -> EngineState {
        let n = self.body.n;
        let nodes = |a: &[Vec<f64>; D]| a.iter().map(|c| c[..n].to_vec()).collect();
        let ((bond_weight, bond_break_length2), broken, broken_to_fpm, dissipated) =
            match &self.body.pd {
                Some((b, _)) => (
                    if bonds {
                        b.entry_values()
                    } else {
                        Default::default()
                    },
                    b.broken[..n].to_vec(),
                    b.broken_to_fpm[..n].to_vec(),
                    b.dissipated[..n].to_vec(),
                ),
                None => Default::default(),
            };
        let c = self.switch_counts();
        EngineState {
            step: self.state.step,
            time: self.state.time,
            external_work: self.ledger.external_work,
            initial_energy: self.ledger.initial_energy,
            displacement: nodes(&self.state.u),
            velocity: nodes(&self.state.v),
            acceleration: nodes(&self.state.a),
            reaction: self.ledger.reaction.clone(),
            reaction_old: self.ledger.reaction_old.clone(),
            pd_node: self.body.is_fpm.iter().map(|f| !f).collect(),
            bond_weight,
            bond_break_length2,
            broken,
            broken_to_fpm,
            dissipated,
            switch_counts: [c.switched, c.late, c.blocked],
        }
    }

    /// Keep a copy of the bond state as it is now (a freshly built body) for `bond_changes`.
    pub fn keep_fresh_bonds(&mut self) {
        self.fresh_bonds = self.body.pd.as_ref().map(|(b, _)| FreshBonds {
            bonds: b.state.clone(),
            lane_active: b.lane_active.clone(),
        });
    }

    /// For the bond weights and the squared breaking lengths (`EngineState`'s entry arrays):
    /// the entries that differ from the state `keep_fresh_bonds` kept, and their values now
    /// (bonds broken or switched since). Only the slot rows whose intact or breakable byte
    /// changed, and the slices whose active lanes changed, are compared entry by entry: about
    /// a hundredth of the store. None before `keep_fresh_bonds` or without PD bonds.
    pub fn bond_changes(&self) -> Option<[(Vec<u64>, Vec<f64>); 2]> {
        let (Some(fresh), Some((b, _))) = (&self.fresh_bonds, &self.body.pd) else {
            return None;
        };
        // A law whose bonds soften changes weights without breaking them: every row may differ.
        let softens = !b.law.weights_change_only_to_zero();
        let (now, then) = (&b.state, &fresh.bonds);
        let mut rows: Vec<usize> = (0..now.intact.len())
            .filter(|&r| {
                softens || now.intact[r] != then.intact[r] || now.breakable[r] != then.breakable[r]
            })
            .collect();
        for s in (0..b.slices()).filter(|&s| b.lane_active[s] != fresh.lane_active[s]) {
            let first = b.slice_start[s] / LANES;
            rows.extend(first..first + b.slice_width[s] as usize);
        }
        rows.sort_unstable();
        rows.dedup();
        let mut changes: [(Vec<u64>, Vec<f64>); 2] = Default::default();
        for r in rows {
            let lanes = b.row_values(now, r).into_iter().zip(b.row_values(then, r));
            for (l, ((w, brk), (w0, brk0))) in lanes.enumerate() {
                for ((idx, vals), (v, v0)) in changes.iter_mut().zip([(w, w0), (brk, brk0)]) {
                    if v != v0 {
                        idx.push((r * LANES + l) as u64);
                        vals.push(v);
                    }
                }
            }
        }
        Some(changes)
    }

    /// Continue from a snapshot of a body built from the same case. Nodes that are PD in the
    /// snapshot but FPM here switch first (the snapshot's bond state then overwrites theirs).
    pub fn set_state(&mut self, s: &EngineState) -> Result<()> {
        let n = self.body.n;
        for (what, a) in [
            ("displacement", &s.displacement),
            ("velocity", &s.velocity),
            ("acceleration", &s.acceleration),
        ] {
            if a.len() != D || a.iter().any(|c| c.len() != n) {
                return Err(wrong(what, format!("needs {D} x {n} values")));
            }
            if a.iter().flatten().any(|v| !v.is_finite()) {
                return Err(wrong(what, "holds a NaN or infinite value".into()));
            }
        }
        let shapes = |r: &Vec<Vec<f64>>| r.iter().map(Vec::len).collect::<Vec<_>>();
        if shapes(&s.reaction) != shapes(&self.ledger.reaction)
            || shapes(&s.reaction_old) != shapes(&self.ledger.reaction)
        {
            return Err(wrong(
                "reaction",
                "does not match the prescribed dofs".into(),
            ));
        }
        if s.pd_node.len() != n {
            return Err(wrong("pd_node", format!("needs {n} values")));
        }
        let bond_len = self.body.pd.as_ref().map_or(0, |(b, _)| b.entry_count());
        if s.bond_weight.len() != bond_len || s.bond_break_length2.len() != bond_len {
            return Err(wrong(
                "bond state",
                format!("needs {bond_len} entries per array"),
            ));
        }
        if let Some(e) = self
            .body
            .pd
            .as_ref()
            .and_then(|(b, _)| b.misfit_entry(&s.bond_weight, &s.bond_break_length2))
        {
            return Err(wrong(
                "bond state",
                format!("gives entry {e} a weight or breaking length its bond cannot have"),
            ));
        }
        if self.body.pd.is_some()
            && (s.broken.len() != n || s.broken_to_fpm.len() != n || s.dissipated.len() != n)
        {
            return Err(wrong("broken/dissipated", format!("need {n} values")));
        }
        let to_switch: Vec<usize> = (0..n)
            .filter(|&i| s.pd_node[i] && self.body.is_fpm[i])
            .collect();
        if (0..n).any(|i| !s.pd_node[i] && !self.body.is_fpm[i]) {
            return Err(wrong("pd_node", "turns a PD node back into FPM".into()));
        }
        if !to_switch.is_empty() {
            let (Some(sw), Some((store, _)), Some(_)) =
                (&mut self.body.switching, &mut self.body.pd, &self.body.fpm)
            else {
                return Err(wrong(
                    "pd_node",
                    "switches nodes but this case has no switching".into(),
                ));
            };
            sw.restore(store, &to_switch);
            self.apply_switches(&to_switch)?;
        }
        if let Some((b, _)) = &mut self.body.pd {
            b.set_entry_values(&s.bond_weight, &s.bond_break_length2);
            b.broken[..n].copy_from_slice(&s.broken);
            b.broken_to_fpm[..n].copy_from_slice(&s.broken_to_fpm);
            b.dissipated[..n].copy_from_slice(&s.dissipated);
            b.refresh_broke_to_fpm();
        }
        if let Some(sw) = &mut self.body.switching {
            sw.counts = SwitchCounts {
                switched: s.switch_counts[0],
                late: s.switch_counts[1],
                blocked: s.switch_counts[2],
            };
        }
        for d in 0..D {
            self.state.u[d][..n].copy_from_slice(&s.displacement[d]);
            self.state.v[d][..n].copy_from_slice(&s.velocity[d]);
            self.state.a[d][..n].copy_from_slice(&s.acceleration[d]);
        }
        self.zero_massless_acceleration();
        self.ledger.reaction.clone_from(&s.reaction);
        self.ledger.reaction_old.clone_from(&s.reaction_old);
        self.state.step = s.step;
        self.state.time = s.time;
        self.ledger.external_work = s.external_work;
        self.ledger.initial_energy = s.initial_energy;
        self.exec.plan = None;
        // The strain energy of the restored state (a force pass that breaks nothing).
        let u: [Vec<f64>; D] = std::array::from_fn(|d| self.state.u[d][..n].to_vec());
        let (_, e) = self.evaluate(&u, true)?;
        self.state.node_energy[..n].copy_from_slice(&e);
        Ok(())
    }
}
