//! Adaptive switching FPM -> PD (after Shojaei et al. 2016; `switching`), against a prediction
//! written here from the documented rule:
//! - the front: the switchable FPM nodes with a PD node in their family (every node within
//!   delta + dx/2);
//! - a front node with an intact bond whose measure reaches chi s0 triggers (measure: the bond
//!   stretch (|xi + eta| - |xi|) / |xi|, or |eta| / |xi|); it and its FPM partners whose pair
//!   measure reaches chi s0 switch, switchable ones only (each naming of another counts as
//!   blocked);
//! - with them every FPM node of their families within `buffer` of one of them (not of the
//!   nodes the buffer adds);
//! - a bond from a PD node to an FPM node that breaks switches that node at once (late).
//!
//! Switched nodes become PD in the bond store: their lanes are written, their bonds may break.
//! Run with `cargo test --release`.

use peripoint_core::bonds::{BondSpec, BondStore, LANES};
use peripoint_core::fpm::{BoundaryMode, WeightParams};
use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, NodeCloud, Segment};
use peripoint_core::material::{BondLaws, Elasticity, Plane, Pmb};
use peripoint_core::neighbours::find_families;
use peripoint_core::pd::{bond_forces, KernelMode, SliceKernel};
use peripoint_core::stencil::GENERAL;
use peripoint_core::switching::{Measure, SwitchCounts, Switching, SwitchingSetup};
use peripoint_core::{BodySetup, FpmModel, PdModel, Simulation};

const DX: f64 = 0.5e-3;
const HORIZON: f64 = 3.0 * DX;
const NX: usize = 32;
const NY: usize = 24;

fn material() -> Pmb {
    Pmb::plane_stress(65e9, 204.0, 1e-3, HORIZON)
}

/// 32 x 24 cell grid, dx = 0.5 mm, delta = 3 dx; PD block columns 12..20, rows 8..16.
fn grid() -> NodeCloud<2> {
    regular_grid_2d(
        [0.0, 0.0],
        [NX as f64 * DX, NY as f64 * DX],
        [NX, NY],
        Centring::Cell,
        1e-3,
    )
    .0
}

fn node(col: usize, row: usize) -> usize {
    row * NX + col
}

fn block(i: usize) -> bool {
    (12..20).contains(&(i % NX)) && (8..16).contains(&(i / NX))
}

/// Families and intactness written from the definitions (brute force).
struct Body {
    x: Vec<[f64; 2]>,
    /// Per node: (partner, |xi|, intact).
    family: Vec<Vec<(usize, f64, bool)>>,
}

impl Body {
    fn new(cloud: &NodeCloud<2>, cuts: &[Box<dyn CrackSurface<2>>]) -> Self {
        let n = cloud.len();
        let x: Vec<[f64; 2]> = (0..n).map(|i| cloud.point(i)).collect();
        let family = (0..n)
            .map(|i| {
                (0..n)
                    .filter(|&j| j != i)
                    .filter_map(|j| {
                        let len = (x[j][0] - x[i][0]).hypot(x[j][1] - x[i][1]);
                        (len < HORIZON + 0.5 * DX)
                            .then(|| (j, len, !cuts.iter().any(|c| c.cuts(x[i], x[j]))))
                    })
                    .collect()
            })
            .collect();
        Body { x, family }
    }

    fn measure(&self, measure: Measure, u: &[[f64; 2]], i: usize, j: usize, len: f64) -> f64 {
        let eta = [u[j][0] - u[i][0], u[j][1] - u[i][1]];
        match measure {
            Measure::Stretch => {
                let y = [
                    (self.x[j][0] - self.x[i][0]) + eta[0],
                    (self.x[j][1] - self.x[i][1]) + eta[1],
                ];
                y[0].hypot(y[1]) / len - 1.0
            }
            Measure::RelativeDisplacement => eta[0].hypot(eta[1]) / len,
        }
    }

    /// The nodes one check and commit switch, by the rule of the module doc, and the blocked
    /// namings.
    fn predict(
        &self,
        u: &[[f64; 2]],
        fpm: &[bool],
        switchable: &[bool],
        setup: &SwitchingSetup,
        s0: f64,
    ) -> (Vec<usize>, u64) {
        let theta = setup.chi * s0;
        let n = self.x.len();
        let front: Vec<usize> = (0..n)
            .filter(|&i| fpm[i] && switchable[i])
            .filter(|&i| self.family[i].iter().any(|&(j, ..)| !fpm[j]))
            .collect();
        let mut new = vec![false; n];
        let mut blocked = 0;
        for &i in &front {
            let hot: Vec<usize> = self.family[i]
                .iter()
                .filter(|&&(_, _, intact)| intact)
                .filter(|&&(j, len, _)| {
                    let m = self.measure(setup.measure, u, i, j, len);
                    // The engine's squared form differs by round-off (~1e-14 here).
                    assert!((m - theta).abs() > 1e-9 * theta, "a pair at the threshold");
                    m >= theta
                })
                .map(|&(j, ..)| j)
                .collect();
            if hot.is_empty() {
                continue;
            }
            new[i] = true;
            for j in hot.into_iter().filter(|&j| fpm[j]) {
                if switchable[j] {
                    new[j] = true;
                } else {
                    blocked += 1;
                }
            }
        }
        let named: Vec<usize> = (0..n).filter(|&i| new[i]).collect();
        if setup.buffer > 0.0 {
            for &c in &named {
                // The whole family, notch-cut pairs included: the buffer is a distance.
                for &(j, len, _) in &self.family[c] {
                    if len <= setup.buffer * (1.0 + 1e-9) && fpm[j] {
                        if !switchable[j] {
                            blocked += 1;
                        } else {
                            new[j] = true;
                        }
                    }
                }
            }
        }
        ((0..n).filter(|&i| new[i]).collect(), blocked)
    }
}

/// An adaptive bond store (every node has a family, the block is PD) and its padded positions.
fn store(cloud: &NodeCloud<2>, cuts: &[Box<dyn CrackSurface<2>>]) -> (BondStore, [Vec<f64>; 2]) {
    let n = cloud.len();
    let pmb = material();
    let active: Vec<bool> = (0..n).map(block).collect();
    let no_fail = vec![false; n];
    let spec = BondSpec {
        laws: &BondLaws::one(pmb.into()),
        horizon: HORIZON,
        spacing: DX,
        cuts,
        no_fail: &no_fail,
        breaking: true,
        pd_nodes: None,
        active: Some(&active),
        surface: None,
    };
    BondStore::build(cloud, &find_families(cloud, HORIZON + 0.5 * DX), &spec).unwrap()
}

fn padded(u: &[[f64; 2]], len: usize) -> [Vec<f64>; 2] {
    std::array::from_fn(|d| {
        let mut v: Vec<f64> = u.iter().map(|p| p[d]).collect();
        v.resize(len, 0.0);
        v
    })
}

fn setup(chi: f64, buffer: f64, measure: Measure) -> SwitchingSetup {
    SwitchingSetup {
        chi,
        buffer,
        measure,
        check_every: 1,
        scan_every: 0,
    }
}

/// The check of every slice (as the time loop's items do) and the commit.
fn check_and_commit(
    sw: &mut Switching,
    st: &mut BondStore,
    x: &[Vec<f64>; 2],
    u: &[[f64; 2]],
) -> Vec<usize> {
    let u = &padded(u, st.padded_nodes());
    for s in 0..st.slices() {
        sw.check_slice(st, x, u, s);
    }
    sw.commit(st, x, u).unwrap()
}

/// The PMB force of node i (Silling & Askari 2005) over its intact bonds,
/// f_i = sum_j w_ij s_ij e_ij with the store's weights w = c beta V_j (tests/kernels.rs checks
/// those) and |xi| from the positions, and the bound of its round-off:
/// sum_j w_ij (1e-9 |s_j| + 1e-12). The kernels agree with this law to
/// eps (16 X / L_min + 16 + N) < 1.2e-13 of sum_j w_ij here (tests/kernels.rs: X / L_min = 32,
/// N < 30): 1e-12 is that with a margin; 1e-9 |s| is the stencils' canonical bond data (lengths
/// equal to 1e-9 by construction).
fn pmb_force(st: &BondStore, x: &[[f64; 2]], u: &[[f64; 2]], i: usize) -> ([f64; 2], f64) {
    let mut f = [0.0; 2];
    let mut tol = 0.0;
    for (e, j, _) in st.family(i) {
        if !st.is_intact(e) {
            continue;
        }
        let xi = [x[j][0] - x[i][0], x[j][1] - x[i][1]];
        let y = [xi[0] + (u[j][0] - u[i][0]), xi[1] + (u[j][1] - u[i][1])];
        let r = y[0].hypot(y[1]);
        let s = r / xi[0].hypot(xi[1]) - 1.0;
        for d in 0..2 {
            f[d] += st.weight_of(e) * s * y[d] / r;
        }
        tol += st.weight_of(e) * (1e-9 * s.abs() + 1e-12);
    }
    (f, tol)
}

/// Node i is a PD node of the store now: it takes no part in the front, its lane writes its
/// PMB force, its intact bonds may break.
fn assert_pd(st: &mut BondStore, x: &[Vec<f64>; 2], u: &[[f64; 2]], nodes: &[usize]) {
    let p = st.padded_nodes();
    let up = padded(u, p);
    let mut f = [vec![f64::NAN; p], vec![f64::NAN; p]];
    let mut e = vec![];
    let mode = KernelMode {
        break_bonds: false,
        energy: false,
    };
    bond_forces(st, x, &up, &mut f, &mut e, mode);
    let xs: Vec<[f64; 2]> = (0..st.nodes).map(|i| [x[0][i], x[1][i]]).collect();
    for &i in nodes {
        assert!(!st.fpm_node[i], "node {i} is still FPM");
        let lane = st.lane_of[i] as usize;
        assert!(st.lane_active[lane / LANES] & (1 << (lane % LANES)) != 0);
        let (want, tol) = pmb_force(st, &xs, u, i);
        for d in 0..2 {
            assert!(
                (f[d][i] - want[d]).abs() <= tol,
                "node {i}: kernel {:e} vs PMB {:e}",
                f[d][i],
                want[d]
            );
        }
        for (e, ..) in st.family(i) {
            assert_eq!(
                st.break_length2_of(e).is_finite(),
                st.is_intact(e),
                "node {i}: an intact bond that cannot break, or a broken one that can"
            );
        }
    }
}

#[test]
fn a_front_node_switches_at_chi_s0_and_not_just_below() {
    let cloud = grid();
    let n = cloud.len();
    let pmb = material();
    let cfg = setup(0.6, 0.0, Measure::Stretch);
    let theta = cfg.chi * pmb.critical_stretch;
    // The FPM node left of the block in row 12 moves left by d: its bond to the PD node on its
    // right stretches by d / dx, every other bond of it and of its FPM partners less (the other
    // bonds to its right by d cos(a) / |xi| <= d / (2 dx), its bonds to the left shorten).
    let k = node(11, 12);
    for (factor, switches) in [(1.0 + 1e-6, true), (1.0 - 1e-6, false)] {
        let (mut st, x) = store(&cloud, &[]);
        let switchable: Vec<bool> = (0..n).map(|i| !block(i)).collect();
        let mut sw = Switching::new(cfg, &st, switchable, HORIZON).unwrap();
        let mut u = vec![[0.0; 2]; n];
        u[k][0] = -factor * theta * DX;
        let new = check_and_commit(&mut sw, &mut st, &x, &u);
        if switches {
            assert_eq!(new, vec![k]);
            assert_eq!(
                sw.counts,
                SwitchCounts {
                    switched: 1,
                    late: 0,
                    blocked: 0
                }
            );
            assert_pd(&mut st, &x, &u, &[k]);
        } else {
            assert!(new.is_empty(), "switched {new:?} below the threshold");
            assert_eq!(sw.counts, SwitchCounts::default());
            assert!(st.fpm_node[k]);
        }
    }
}

#[test]
fn only_the_front_is_checked_and_it_moves_with_the_pd_zone() {
    let cloud = grid();
    let n = cloud.len();
    let pmb = material();
    let cfg = setup(0.6, 0.0, Measure::Stretch);
    let theta = cfg.chi * pmb.critical_stretch;
    let (mut st, x) = store(&cloud, &[]);
    let switchable: Vec<bool> = (0..n).map(|i| !block(i)).collect();
    let mut sw = Switching::new(cfg, &st, switchable, HORIZON).unwrap();
    // Node (5, 12) lies 7 spacings from the block: neither it nor any node of its family is in
    // the front. Stretch its bond to the right far past chi s0: nothing switches.
    let far = node(5, 12);
    let mut u = vec![[0.0; 2]; n];
    u[far][0] = -3.0 * theta * DX;
    assert!(check_and_commit(&mut sw, &mut st, &x, &u).is_empty());
    // Switch the front node (11, 12) (as above, at 1.01 chi s0): the FPM nodes of its family
    // join the front, (8, 12) among them (3 dx away), which was not in the front before.
    let k = node(11, 12);
    let mut u = vec![[0.0; 2]; n];
    u[k][0] = -1.01 * theta * DX;
    assert_eq!(check_and_commit(&mut sw, &mut st, &x, &u), vec![k]);
    // Now stretch (8, 12)'s bond to its left neighbour (7, 12) (moving (7, 12) left): (8, 12)
    // triggers, and its partner (7, 12), at the same stretch, switches with it.
    let (a, b) = (node(8, 12), node(7, 12));
    let mut u = vec![[0.0; 2]; n];
    u[b][0] = -1.01 * theta * DX;
    let body = Body::new(&cloud, &[]);
    let fpm: Vec<bool> = (0..n).map(|i| st.fpm_node[i]).collect();
    let all: Vec<bool> = vec![true; n];
    let (want, blocked) = body.predict(&u, &fpm, &all, &cfg, pmb.critical_stretch);
    assert_eq!(want, vec![b, a]);
    assert_eq!(blocked, 0);
    let new = check_and_commit(&mut sw, &mut st, &x, &u);
    assert_eq!(new, vec![b, a]);
    assert_eq!(sw.counts.switched, 3);
    assert_pd(&mut st, &x, &u, &[k, a, b]);
}

/// A smooth field with strain up to `peak` at (5.5 mm, 6 mm), left of the block, plus a rigid
/// rotation by `omega`.
fn smooth_field(x: &[[f64; 2]], peak: f64, omega: f64) -> Vec<[f64; 2]> {
    x.iter()
        .map(|p| {
            let (dx, dy) = (p[0] - 5.5e-3, p[1] - 6e-3);
            let g = (-(dx * dx + dy * dy) / (4e-3f64).powi(2)).exp();
            let (c, s) = (omega.cos() - 1.0, omega.sin());
            [
                peak * 4e-3 * g * (dx / 4e-3) + c * p[0] - s * p[1],
                0.5 * peak * 4e-3 * g * (dy / 4e-3) + s * p[0] + c * p[1],
            ]
        })
        .collect()
}

/// Rounds of check and commit on one field against the prediction, the front moving between
/// rounds; returns the counts.
fn rounds(cfg: SwitchingSetup, switchable: &[bool], u: &[[f64; 2]], cuts: bool) -> SwitchCounts {
    let cloud = grid();
    let n = cloud.len();
    let pmb = material();
    // A notch through the block and the FPM zone on its left: cut pairs never trigger.
    let notch: Vec<Box<dyn CrackSurface<2>>> = if cuts {
        vec![Box::new(Segment {
            p: [-1e-3, 6.0e-3],
            q: [7.9e-3, 6.0e-3],
        })]
    } else {
        vec![]
    };
    let body = Body::new(&cloud, &notch);
    let (mut st, x) = store(&cloud, &notch);
    let mut sw = Switching::new(cfg, &st, switchable.to_vec(), HORIZON).unwrap();
    let mut fpm: Vec<bool> = (0..n).map(|i| !block(i)).collect();
    let mut expected = SwitchCounts::default();
    let mut total = 0;
    for round in 0..4 {
        let (want, blocked) = body.predict(u, &fpm, switchable, &cfg, pmb.critical_stretch);
        let new = check_and_commit(&mut sw, &mut st, &x, u);
        assert_eq!(new, want, "round {round}");
        expected.switched += new.len() as u64;
        expected.blocked += blocked;
        assert_eq!(sw.counts, expected, "round {round}");
        for &i in &new {
            fpm[i] = false;
        }
        total += new.len();
        assert!(new.iter().all(|&i| switchable[i]));
        assert_pd(&mut st, &x, u, &new);
    }
    assert!(
        total > 10,
        "the field must switch a good many nodes: {total}"
    );
    // Something stays below the threshold: not every node switched.
    assert!(fpm.iter().filter(|&&f| f).count() > n / 4);
    expected
}

#[test]
fn triggers_pairs_and_buffers_switch_what_the_rule_says() {
    let cloud = grid();
    let n = cloud.len();
    let x: Vec<[f64; 2]> = (0..n).map(|i| cloud.point(i)).collect();
    // With a rigid rotation by 0.5 chi s0 on top, which the relative displacement sees and
    // the stretch does not.
    let omega = 0.5 * 0.6 * material().critical_stretch;
    let u = smooth_field(&x, 2.2e-3, omega);
    let all: Vec<bool> = vec![true; n];
    for buffer in [0.0, DX, HORIZON] {
        for notch in [false, true] {
            let by = |measure| rounds(setup(0.6, buffer, measure), &all, &u, notch).switched;
            let (stretch, relative) = (by(Measure::Stretch), by(Measure::RelativeDisplacement));
            assert!(
                relative > stretch,
                "buffer {buffer:e}: {relative} vs {stretch}"
            );
        }
    }
}

#[test]
fn nodes_that_may_not_switch_are_counted_as_blocked() {
    let cloud = grid();
    let n = cloud.len();
    let x: Vec<[f64; 2]> = (0..n).map(|i| cloud.point(i)).collect();
    let u = smooth_field(&x, 2.2e-3, 0.0);
    // Column 10 may not switch (as FPM boundary nodes with a held component): it is named by
    // pairs and buffers, counted each time, and stays FPM.
    let switchable: Vec<bool> = (0..n).map(|i| i % NX != 10).collect();
    let counts = rounds(setup(0.6, DX, Measure::Stretch), &switchable, &u, false);
    assert!(counts.blocked > 0);
}

#[test]
fn the_stretch_ignores_a_rigid_rotation_and_the_relative_displacement_does_not() {
    let cloud = grid();
    let n = cloud.len();
    let x: Vec<[f64; 2]> = (0..n).map(|i| cloud.point(i)).collect();
    let pmb = material();
    // A rigid rotation by 2 chi s0: every pair has |eta| / |xi| = 2 sin(omega / 2) ~ omega, and
    // stretch 0 (to round-off).
    let omega = 2.0 * 0.6 * pmb.critical_stretch;
    let u = smooth_field(&x, 0.0, omega);
    for measure in [Measure::Stretch, Measure::RelativeDisplacement] {
        let cfg = setup(0.6, 0.0, measure);
        let (mut st, xp) = store(&cloud, &[]);
        let mut sw = Switching::new(cfg, &st, vec![true; n], HORIZON).unwrap();
        let new = check_and_commit(&mut sw, &mut st, &xp, &u);
        let fpm: Vec<bool> = (0..n).map(|i| !block(i)).collect();
        let (want, _) =
            Body::new(&cloud, &[]).predict(&u, &fpm, &vec![true; n], &cfg, pmb.critical_stretch);
        assert_eq!(new, want, "{measure:?}");
        match measure {
            Measure::Stretch => assert!(new.is_empty()),
            // The whole front and its FPM partners: the nodes within 2 (delta + dx/2) of the
            // block.
            Measure::RelativeDisplacement => assert!(new.len() > 200, "{}", new.len()),
        }
    }
}

#[test]
fn a_bond_broken_towards_an_fpm_node_switches_it_late() {
    let cloud = grid();
    let n = cloud.len();
    let pmb = material();
    let s0 = pmb.critical_stretch;
    // The FPM node right of the block in row 12 moves right by 1.5 s0 dx: the bond from the PD
    // node on its left stretches 1.5 s0 and breaks; the PD nodes' other bonds to it stay
    // below s0 (0.75 s0 two spacings away, 0.75 s0 on the diagonals). No check runs (chi = 1,
    // a check not due): the break alone switches it.
    let j = node(20, 12);
    let left = node(19, 12);
    let mut u = vec![[0.0; 2]; n];
    u[j][0] = 1.5 * s0 * DX;
    for switchable_j in [true, false] {
        let (mut st, x) = store(&cloud, &[]);
        let mut switchable = vec![true; n];
        switchable[j] = switchable_j;
        let mut sw =
            Switching::new(setup(1.0, 0.0, Measure::Stretch), &st, switchable, HORIZON).unwrap();
        let p = st.padded_nodes();
        let up = padded(&u, p);
        let mut f = [vec![0.0; p], vec![0.0; p]];
        let mode = KernelMode {
            break_bonds: true,
            energy: false,
        };
        bond_forces(&mut st, &x, &up, &mut f, &mut [], mode);
        assert_eq!(st.broken_bonds(), 1);
        assert_eq!(st.broken_to_fpm[left], 1);
        let committed = sw.commit(&mut st, &x, &up);
        if !switchable_j {
            // A boundary node cannot switch: the run stops with the node named.
            let e = committed.unwrap_err().to_string();
            assert!(e.contains(&format!("node {j}")), "{e}");
            continue;
        }
        assert_eq!(committed.unwrap(), vec![j]);
        assert_eq!(
            sw.counts,
            SwitchCounts {
                switched: 1,
                late: 1,
                blocked: 0
            }
        );
        // The crack its PD neighbour saw stays a crack: j's bond back to it starts broken.
        let back = st.reverse_entry(j, left).unwrap();
        assert!(!st.is_intact(back) && st.weight_of(back) == 0.0);
        assert_eq!(st.broken[j], 1);
        assert_pd(&mut st, &x, &u, &[j]);
        // Nothing more to switch at the next commit.
        assert!(sw.commit(&mut st, &x, &up).unwrap().is_empty());
    }
}

#[test]
fn the_check_in_the_bond_loop_finds_what_the_separate_check_finds() {
    let cloud = grid();
    let n = cloud.len();
    let x0: Vec<[f64; 2]> = (0..n).map(|i| cloud.point(i)).collect();
    let u = smooth_field(&x0, 2.2e-3, 0.0);
    let cfg = setup(0.6, DX, Measure::Stretch);
    let (mut a, x) = store(&cloud, &[]);
    let mut b = a.clone();
    let mut sw_a = Switching::new(cfg, &a, vec![true; n], HORIZON).unwrap();
    let mut sw_b = Switching::new(cfg, &b, vec![true; n], HORIZON).unwrap();
    let up = padded(&u, a.padded_nodes());
    for round in 0..3 {
        let new_a = check_and_commit(&mut sw_a, &mut a, &x, &u);
        let p = b.padded_nodes();
        let (mut f, mut e) = ([vec![0.0; p], vec![0.0; p]], vec![0.0; p]);
        let mut fused = 0;
        {
            let kernel = SliceKernel::new(&mut b, &mut f, &mut e);
            let mode = KernelMode {
                break_bonds: false,
                energy: round == 1,
            };
            for s in 0..kernel.slices() {
                // SAFETY: one slice at a time, padded arrays of full length.
                let hits = sw_b.fused_check(s).and_then(|(limit, lanes)| unsafe {
                    kernel.stencil_slice_checked(&up, s, mode, limit, lanes)
                });
                match hits {
                    Some(h) => {
                        sw_b.record_hits(s, h);
                        fused += 1;
                    }
                    None => unsafe { kernel.slice_in_mode(&x, &up, s, mode) },
                }
            }
        }
        for s in (0..b.slices()).filter(|&s| b.stencils.of_slice[s] == GENERAL) {
            sw_b.check_slice(&b, &x, &up, s);
        }
        let new_b = sw_b.commit(&mut b, &x, &up).unwrap();
        assert_eq!(new_a, new_b, "round {round}");
        assert_eq!(sw_a.counts, sw_b.counts);
        if round == 0 {
            assert!(fused > 0 && !new_a.is_empty());
        }
    }
}

/// The case schema validates chi and check_every; the engine checks what only it knows, the
/// buffer against the horizon it was built with.
#[test]
fn a_buffer_past_the_horizon_is_refused() {
    let cloud = grid();
    let (st, _) = store(&cloud, &[]);
    let n = cloud.len();
    let bad = [(
        setup(0.6, 2.0 * HORIZON, Measure::Stretch),
        "switching.buffer",
    )];
    for (cfg, field) in bad {
        let e = Switching::new(cfg, &st, vec![true; n], HORIZON)
            .err()
            .expect("refused")
            .to_string();
        assert!(e.starts_with(field), "{e}");
    }
}

/// A coupled body (40 x 24 nodes, dx = 0.5 mm, delta = 3 dx) with the PD block columns
/// 16..24, rows 8..16, FPM elsewhere (9-node clouds, no boundary faces), under the uniform
/// strain e_xx = `strain` at rest: an exact equilibrium of both models (PD horizons of the
/// block are complete, the FPM fit is exact for linear fields), so the check sees the same
/// field step after step. Horizontal bonds have stretch `strain`, all others less.
fn coupled(strain: f64, check_every: u64, buffer: f64, threads: usize) -> Simulation<2> {
    coupled_scanned(strain, check_every, buffer, threads, 0)
}

/// `coupled` with the strain of the FPM nodes off the front scanned every `scan_every` steps.
fn coupled_scanned(
    strain: f64,
    check_every: u64,
    buffer: f64,
    threads: usize,
    scan_every: u64,
) -> Simulation<2> {
    let (nx, ny) = (40, 24);
    let (cloud, _) = regular_grid_2d(
        [0.0, 0.0],
        [nx as f64 * DX, ny as f64 * DX],
        [nx, ny],
        Centring::Cell,
        1e-3,
    );
    let n = cloud.len();
    let in_block = |i: usize| (16..24).contains(&(i % nx)) && (8..16).contains(&(i / nx));
    let u0 = [
        cloud.coords[0]
            .iter()
            .map(|&x| strain * (x - 0.01))
            .collect(),
        vec![0.0; n],
    ];
    Simulation::new(BodySetup {
        cloud,
        density: 2235.0,
        materials: None,
        pd: Some(PdModel {
            material: material().into(),
            horizon: HORIZON,
            spacing: DX,
            cuts: vec![],
            no_fail: vec![false; n],
            breaking: true,
            bonds_past_horizon: true,
            surface_correction: None,
        }),
        fpm: Some(FpmModel {
            elastic: Elasticity::isotropic_2d(65e9, 1.0 / 3.0, Plane::Stress),
            cloud_size: 9,
            weight: WeightParams::default(),
            spacing: DX,
            cuts: vec![],
            faces: vec![],
            boundary: BoundaryMode::Collocation,
        }),
        fpm_nodes: (0..n as u32).filter(|&i| !in_block(i as usize)).collect(),
        loads: vec![],
        prescribed: vec![],
        initial_displacement: Some(u0),
        initial_velocity: None,
        dt: None,
        safety_factor: 0.8,
        damping: 0.0,
        threads,
        energy_every: 1,
        switching: Some(SwitchingSetup {
            chi: 0.6,
            buffer,
            measure: Measure::Stretch,
            check_every,
            scan_every,
        }),
    })
    .unwrap()
}

#[test]
fn the_strain_scan_switches_the_fpm_nodes_away_from_the_pd_zone() {
    // The uniform e_xx of `coupled` is exact for every FPM fit, and the largest stretch of
    // any direction there is e_xx itself: at 1.02 theta every FPM node is at the threshold,
    // at 0.98 theta none. The front is never checked (check_every beyond the run), so only the
    // scan (every 3 steps) can switch a node: nothing before step 3, then every FPM node off
    // the front; front nodes (within the horizon and its partial-volume band of the PD block)
    // switch only as the partners at the threshold of scanned nodes, so some may stay.
    let theta = 0.6 * material().critical_stretch;
    let near_block = |i: usize| {
        let (c, r) = ((i % 40) as f64, (i / 40) as f64);
        let dc = (16.0 - c).max(c - 23.0).max(0.0);
        let dr = (8.0 - r).max(r - 15.0).max(0.0);
        (dc * dc + dr * dr).sqrt() * DX <= HORIZON + DX
    };
    for (strain, all) in [(1.02 * theta, true), (0.98 * theta, false)] {
        let mut sim = coupled_scanned(strain, 1_000, 0.0, 2, 3);
        let fpm = |sim: &Simulation<2>| -> Vec<usize> {
            let kind = sim.node_kind();
            (0..sim.nodes()).filter(|&i| kind[i] == 1).collect()
        };
        let before = fpm(&sim);
        sim.run(2).unwrap();
        assert_eq!(sim.switch_counts().switched, 0, "no scan before step 3");
        sim.run(1).unwrap();
        let after = fpm(&sim);
        if all {
            assert!(before.iter().filter(|&&i| !near_block(i)).count() > 500);
            assert!(
                after.iter().all(|&i| near_block(i)),
                "{strain:e}: FPM nodes off the front stayed: {after:?}"
            );
        } else {
            assert_eq!(after, before, "{strain:e}: below the threshold");
        }
    }
}

#[test]
fn a_coupled_body_switches_on_the_steps_the_check_runs() {
    let s0 = material().critical_stretch;
    let theta = 0.6 * s0;
    for (strain, check_every, buffer) in [
        (1.05 * theta, 3, 0.0),
        (1.05 * theta, 1, DX),
        (0.95 * theta, 1, DX),
    ] {
        let mut sim = coupled(strain, check_every, buffer, 2);
        let n = sim.nodes();
        let (cloud, _) = regular_grid_2d(
            [0.0, 0.0],
            [40.0 * DX, 24.0 * DX],
            [40, 24],
            Centring::Cell,
            1e-3,
        );
        let body = Body::new(&cloud, &[]);
        let cfg = SwitchingSetup {
            chi: 0.6,
            buffer,
            measure: Measure::Stretch,
            check_every,
            scan_every: 0,
        };
        let all = vec![true; n];
        let mut kinds = sim.node_kind();
        let mut switched = 0u64;
        for step in 1..=6u64 {
            sim.run(1).unwrap();
            let d = sim.displacement();
            let u: Vec<[f64; 2]> = (0..n).map(|i| [d[0][i], d[1][i]]).collect();
            let fpm: Vec<bool> = kinds.iter().map(|&k| k == 1).collect();
            // The check of a step sees the displacement at its end (the forces' own).
            let want = if step % check_every == 0 {
                body.predict(&u, &fpm, &all, &cfg, s0).0
            } else {
                vec![]
            };
            let now = sim.node_kind();
            let got: Vec<usize> = (0..n).filter(|&i| kinds[i] == 1 && now[i] == 0).collect();
            assert_eq!(
                got, want,
                "strain {strain:e}, every {check_every}, step {step}"
            );
            assert!((0..n).all(|i| !(kinds[i] == 0 && now[i] == 1)), "one-way");
            if strain < theta {
                assert!(got.is_empty());
            } else if step == check_every {
                assert!(got.len() > 50, "the whole front triggers: {}", got.len());
            }
            switched += got.len() as u64;
            assert_eq!(
                sim.switch_counts(),
                SwitchCounts {
                    switched,
                    late: 0,
                    blocked: 0
                }
            );
            // The switched nodes are PD nodes of the bond store.
            let st = sim.bonds().unwrap();
            for &i in &got {
                let lane = st.lane_of[i] as usize;
                assert!(
                    !st.fpm_node[i] && st.lane_active[lane / LANES] & (1 << (lane % LANES)) != 0
                );
            }
            kinds = now;
        }
    }
}

#[test]
fn a_pair_cut_by_a_notch_never_triggers() {
    // The FPM nodes (10, 11) and (10, 12) sit on either side of a notch along y = 6 mm (it
    // ends at x = 7.9 mm, inside the block); they open vertically by 3 chi s0 dx: their
    // pair is the only one past chi s0 (the bonds of each to the other side of the notch are
    // cut too, and stretch less). Without the notch both switch; with it, nothing.
    let cloud = grid();
    let n = cloud.len();
    let pmb = material();
    let theta = 0.6 * pmb.critical_stretch;
    let (lo, hi) = (node(10, 11), node(10, 12));
    let mut u = vec![[0.0; 2]; n];
    u[lo][1] = -1.5 * theta * DX;
    u[hi][1] = 1.5 * theta * DX;
    for notched in [false, true] {
        let notch: Vec<Box<dyn CrackSurface<2>>> = if notched {
            vec![Box::new(Segment {
                p: [-1e-3, 6.0e-3],
                q: [7.9e-3, 6.0e-3],
            })]
        } else {
            vec![]
        };
        let (mut st, x) = store(&cloud, &notch);
        let cfg = setup(0.6, 0.0, Measure::Stretch);
        let mut sw = Switching::new(cfg, &st, vec![true; n], HORIZON).unwrap();
        let new = check_and_commit(&mut sw, &mut st, &x, &u);
        let fpm: Vec<bool> = (0..n).map(|i| !block(i)).collect();
        let (want, _) =
            Body::new(&cloud, &notch).predict(&u, &fpm, &vec![true; n], &cfg, pmb.critical_stretch);
        assert_eq!(new, want);
        if notched {
            assert!(new.is_empty(), "{new:?}");
        } else {
            assert_eq!(new, vec![lo, hi]);
        }
    }
}
