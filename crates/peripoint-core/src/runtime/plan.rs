//! The cut of the force stage into chunks of about equal work, which the team's threads claim
//! from the two ends of the body (`crate::runtime::team::TwoEndedCounter`).

use crate::bonds::LANES;
use crate::simulation::Simulation;

/// Force chunks per thread and step: enough that the threads finish together however the work
/// per chunk varies (a core that runs slow for a while holds the others up for at most one
/// small last chunk), few enough that a thread mostly works on neighbouring slices (their
/// partners share cache lines) and the claims cost nothing.
const CHUNKS_PER_THREAD: usize = 16;
/// Bounds on the slices per chunk (16 slices = 128 nodes, a few microseconds of work).
const MIN_SLICES_PER_CHUNK: usize = 16;
const MAX_SLICES_PER_CHUNK: usize = 512;

/// The work of the items in cloud members of a row slice: a bond slot (8 bonds: a square
/// root and a division per bond) costs about four, and every item has a fixed part of about
/// four (the kick of its nodes). Chunks of equal work end at about the same time, so the
/// threads, which meet in the middle of the body where the crack runs, do not wait for each
/// other.
const BOND_SLOT_WORK: usize = 4;
const ITEM_WORK: usize = 4;

/// An FPM row slice among the plan's items (a bond slice otherwise).
pub(crate) const FPM_ITEM: u32 = 1 << 31;

/// How the force phase is cut into chunks: the bond slices with a PD lane (with switching,
/// also those that may get one) and the FPM row slices with a live row, in the order of their
/// first node, cut into runs of about equal work. Chunks are thus pieces of the body: thread 0
/// takes them from one end, the others from the other, and each thread's nodes stay about the
/// same from step to step, in its cache (also for the drift of the next step, which splits the
/// nodes where the two ends met). Claiming them in any order gives the same bits. Items that
/// read a massless or prescribed dof wait for thread 0's traction solve; a thread that meets
/// one before that puts it aside and comes back to it. The plan is built once per run; a switch
/// only changes the work of its items, and the chunks are cut anew as the PD zone grows
/// (`cut`).
#[derive(Debug, Clone)]
pub(crate) struct ForcePlan {
    /// Bond slice s, or FPM row slice s | FPM_ITEM.
    pub(crate) items: Vec<u32>,
    /// Per item: whether it reads a massless or prescribed dof.
    pub(crate) item_dependent: Vec<bool>,
    /// Per item: its first node (the order of the items).
    pub(crate) item_node: Vec<u32>,
    /// Chunk c is items[chunk_start[c]..chunk_start[c + 1]].
    pub(crate) chunk_start: Vec<usize>,
    /// Per item: its real lanes (bond slices; u8::MAX for FPM row slices). An item with no
    /// active (bond) or live (FPM) lane among them is skipped.
    pub(crate) item_real: Vec<u8>,
    /// PD nodes when the plan was cut, and switches since: the chunks' work drifts as the PD
    /// zone grows, and the plan is cut anew when it grew by a tenth.
    pub(crate) pd_nodes: usize,
    pub(crate) switched_since: usize,
    /// Whether every item's lanes are the nodes of one group of 8 (first = 8g..8g+8, as bond and
    /// row slices are when every node has a slice lane). Chunks then hold whole groups, so the
    /// items that write a group's entries run on one thread, one after the other, and the kick
    /// of a partly live slice may write all 8 lanes back (`kick_and_drift_partial`). The other
    /// writers of those entries in phase 2 wait for nobody: the traction solve (massless and
    /// prescribed nodes) runs before `ready`, and an item with such a node among its lanes (live
    /// or not) waits for `ready` (`dependencies`); phase 3 runs alone.
    pub(crate) groups_aligned: bool,
    /// Nodes in no lane of the items (nodes without bonds): no item drifts them, phase 3
    /// does. The massless FPM boundary nodes are in no lane either; the traction solve drifts
    /// them. Every other node is in a PD or FPM lane of the plan until it is cut anew (a
    /// switch moves a node from its row lane to its bond lane).
    pub(crate) uncovered: Vec<u32>,
}

impl ForcePlan {
    pub(crate) fn build<const D: usize>(sim: &Simulation<D>, threads: usize) -> ForcePlan {
        let (slice_dependent, star_dependent) = Self::dependencies(sim);
        // (first node, item, dependent). With switching, the bond slices still without a PD
        // lane are items too, skipped while they stay so: a switch then needs no new plan.
        let dormant_too = sim.body.switching.is_some();
        let mut pd = Vec::new();
        let mut item_real = Vec::new();
        if let Some((b, _)) = &sim.body.pd {
            for s in 0..b.slices() {
                let real = (0..LANES)
                    .filter(|&l| (b.lane_node[s * LANES + l] as usize) < b.nodes)
                    .fold(0u8, |m, l| m | (1 << l));
                let active = b.lane_active[s] & real != 0;
                if !(active || dormant_too && real != 0) {
                    continue;
                }
                let first = b.lane_node[s * LANES];
                pd.push((first, s as u32, slice_dependent[s]));
                item_real.push((s as u32, real));
            }
        }
        let mut fpm = Vec::new();
        if let Some(op) = &sim.body.fpm {
            let rs = &op.row_slices;
            for s in (0..rs.slices()).filter(|&s| rs.slice_live(s)) {
                let first = rs.lane_node[s * LANES];
                fpm.push((first, s as u32 | FPM_ITEM, star_dependent[s]));
            }
        }
        // Both kinds of slices come in node order already: merge them, and sort only if that
        // order did not hold.
        let mut keyed: Vec<(u32, u32, bool)> = Vec::with_capacity(pd.len() + fpm.len());
        let (mut a, mut b) = (pd.into_iter().peekable(), fpm.into_iter().peekable());
        while let (Some(p), Some(f)) = (a.peek(), b.peek()) {
            keyed.push(
                if (p.0, p.1) <= (f.0, f.1) {
                    a.next()
                } else {
                    b.next()
                }
                .unwrap(),
            );
        }
        keyed.extend(a.chain(b));
        if !keyed.is_sorted_by_key(|&(node, item, ..)| (node, item)) {
            keyed.sort_unstable_by_key(|&(node, item, ..)| (node, item));
        }
        let mut real_of = vec![0u8; sim.body.pd.as_ref().map_or(0, |(b, _)| b.slices())];
        for (sl, real) in item_real {
            real_of[sl as usize] = real;
        }
        let mut covered = vec![false; sim.body.n];
        let mut groups_aligned = true;
        for &(first, item, ..) in &keyed {
            let sl = (item & !FPM_ITEM) as usize;
            let (lane_node, live) = if item & FPM_ITEM == 0 {
                let b = &sim
                    .body
                    .pd
                    .as_ref()
                    .expect("bond items need a bond store")
                    .0;
                (&b.lane_node, b.lane_active[sl] & real_of[sl])
            } else {
                let rs = &sim
                    .body
                    .fpm
                    .as_ref()
                    .expect("row items need an operator")
                    .row_slices;
                (&rs.lane_node, rs.lane_live[sl])
            };
            for l in (0..LANES).filter(|&l| live & (1 << l) != 0) {
                if let Some(c) = covered.get_mut(lane_node[sl * LANES + l] as usize) {
                    *c = true;
                }
            }
            // Every real lane, live or not, in the group of the item's first node.
            groups_aligned &= (first as usize).is_multiple_of(LANES)
                && lane_node[sl * LANES..(sl + 1) * LANES]
                    .iter()
                    .all(|&i| i as usize >= sim.body.n || i / LANES as u32 == first / LANES as u32);
        }
        let mut plan = ForcePlan {
            // The massless nodes drift with the traction solve (`after_drift`).
            uncovered: (0..sim.body.n as u32)
                .filter(|&i| !covered[i as usize] && !sim.body.massless[i as usize])
                .collect(),
            item_real: keyed
                .iter()
                .map(|k| {
                    if k.1 & FPM_ITEM == 0 {
                        real_of[k.1 as usize]
                    } else {
                        u8::MAX
                    }
                })
                .collect(),
            groups_aligned,
            pd_nodes: 0,
            switched_since: 0,
            items: keyed.iter().map(|k| k.1).collect(),
            item_dependent: keyed.iter().map(|k| k.2).collect(),
            item_node: keyed.iter().map(|k| k.0).collect(),
            chunk_start: Vec::new(),
        };
        plan.cut(sim, threads);
        plan
    }

    /// Cut the items into chunks of about equal work at the present kinds of the nodes (see
    /// `BOND_SLOT_WORK`); a slice without an active or live lane is skipped at about the cost
    /// of one cloud member. A switch changes only the work of the items (every bond slice that
    /// may get a PD lane is an item already), so the PD zone's growth needs only this, not a
    /// new plan.
    pub(crate) fn cut<const D: usize>(&mut self, sim: &Simulation<D>, threads: usize) {
        let work: Vec<usize> = (0..self.items.len())
            .map(|e| {
                let sl = (self.items[e] & !FPM_ITEM) as usize;
                if self.items[e] & FPM_ITEM == 0 {
                    let b = &sim
                        .body
                        .pd
                        .as_ref()
                        .expect("bond items need a bond store")
                        .0;
                    let active = b.lane_active[sl] & self.item_real[e];
                    if active == 0 {
                        return 1;
                    }
                    // The bond loop of a slice whose PD lanes sit in one half runs on that half
                    // where F64x8 is two registers (`crate::pd`).
                    let slots = b.slice_width[sl] as usize * BOND_SLOT_WORK;
                    ITEM_WORK
                        + match crate::simd::half_of(active) {
                            Some(_) => slots / 2,
                            None => slots,
                        }
                } else {
                    let op = sim.body.fpm.as_ref().expect("row items need an operator");
                    let rs = &op.row_slices;
                    if rs.lane_live[sl] != 0 {
                        ITEM_WORK + rs.slice_width[sl] as usize
                    } else {
                        1
                    }
                }
            })
            .collect();
        let total: usize = work.iter().sum();
        let per_chunk = (total / (CHUNKS_PER_THREAD * threads)).max(1);
        // A chunk ends only where the 8-node group of the items changes: a bond slice and the
        // row slice of the same nodes then go to one thread (see `groups_aligned`).
        let group = |e: usize| self.item_node.get(e).map(|&i| i as usize / LANES);
        let mut chunk_start = vec![0];
        let (mut acc, mut items_in) = (0, 0);
        for (e, w) in work.iter().enumerate() {
            acc += w;
            items_in += 1;
            if ((acc >= per_chunk && items_in >= MIN_SLICES_PER_CHUNK)
                || items_in >= MAX_SLICES_PER_CHUNK)
                && group(e + 1) != group(e)
            {
                chunk_start.push(e + 1);
                acc = 0;
                items_in = 0;
            }
        }
        if *chunk_start.last().unwrap() != self.items.len() {
            chunk_start.push(self.items.len());
        }
        self.chunk_start = chunk_start;
        self.pd_nodes = sim.body.is_fpm[..sim.body.n]
            .iter()
            .filter(|&&f| !f)
            .count();
        self.switched_since = 0;
    }

    /// Count `switched` more PD nodes; true when the chunks should be cut anew.
    pub(crate) fn outgrown(&mut self, switched: usize) -> bool {
        self.switched_since += switched;
        self.switched_since * 10 > self.pd_nodes.max(64 * LANES)
    }

    pub(crate) fn chunks(&self) -> usize {
        self.chunk_start.len() - 1
    }

    /// The first node of chunk c (n past the last).
    pub(crate) fn chunk_node(&self, c: usize, n: usize) -> usize {
        self.item_node
            .get(self.chunk_start[c])
            .map_or(n, |&i| i as usize)
    }

    /// Which slices and FPM rows read a massless or prescribed dof (fixed for the run).
    fn dependencies<const D: usize>(sim: &Simulation<D>) -> (Vec<bool>, Vec<bool>) {
        let mut touched = sim.body.massless.clone();
        for p in &sim.body.prescribed {
            for &i in &p.nodes {
                touched[i as usize] = true;
            }
        }
        touched.resize(sim.padded(), false);
        let slices = sim.body.pd.as_ref().map_or_else(Vec::new, |(b, _)| {
            (0..b.slices())
                .map(|s| {
                    let lanes = &b.lane_node[s * LANES..(s + 1) * LANES];
                    let lanes = lanes.iter().map(|&j| j as usize);
                    lanes.chain(b.slice_partners(s)).any(|j| touched[j])
                })
                .collect()
        });
        let stars = sim.body.fpm.as_ref().map_or_else(Vec::new, |op| {
            let rs = &op.row_slices;
            (0..rs.slices())
                .map(|s| {
                    let lanes = &rs.lane_node[s * LANES..(s + 1) * LANES];
                    let members = &rs.member[rs.slice_start[s]..rs.slice_start[s + 1]];
                    lanes.iter().chain(members).any(|&j| touched[j as usize])
                })
                .collect()
        });
        (slices, stars)
    }
}
