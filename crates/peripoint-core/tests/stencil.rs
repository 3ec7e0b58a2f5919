//! The stencil slices (contiguous partner loads, shared slot data) against the general
//! gathering kernel: the same breaks, and forces, energies and dissipation to round-off.
//! Run with `cargo test --release`.

use peripoint_core::bonds::{BondSpec, BondStore};
use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, Segment};
use peripoint_core::material::{BondLaws, Pmb};
use peripoint_core::neighbours::find_families;
use peripoint_core::pd::{bond_forces, KernelMode, SliceKernel};
use peripoint_core::stencil::GENERAL;

/// A notched 64 x 24 plate (dx = 0.25 mm, m = 4) whose top and bottom rows never break, and
/// every node's PD family (so the stencil slices cover most of it).
fn store(breaking: bool, active: Option<&[bool]>) -> (BondStore, [Vec<f64>; 2]) {
    let dx = 0.25e-3;
    let delta = 4.0 * dx;
    let (nx, ny) = (64, 24);
    let (cloud, _) = regular_grid_2d(
        [0.0, 0.0],
        [nx as f64 * dx, ny as f64 * dx],
        [nx, ny],
        Centring::Cell,
        1.0,
    );
    let n = cloud.len();
    let no_fail: Vec<bool> = (0..n).map(|i| i < nx || i >= n - nx).collect();
    let cuts: Vec<Box<dyn CrackSurface<2>>> = vec![Box::new(Segment {
        p: [0.0, 12.0 * dx],
        q: [30.0 * dx, 12.0 * dx],
    })];
    let pmb = Pmb::plane_stress(65e9, 204.0, 1.0, delta);
    let families = find_families(&cloud, delta + 0.5 * dx);
    let spec = BondSpec {
        laws: &BondLaws::one(pmb.into()),
        horizon: delta,
        spacing: dx,
        cuts: &cuts,
        no_fail: &no_fail,
        breaking,
        pd_nodes: None,
        active,
        surface: None,
    };
    BondStore::build(&cloud, &families, &spec).unwrap()
}

/// An opening field around the notch tip with stretches well past s0 near it.
fn opening(x: &[Vec<f64>; 2], amplitude: f64) -> [Vec<f64>; 2] {
    let tip = [30.0 * 0.25e-3, 12.0 * 0.25e-3];
    let uy = x[0]
        .iter()
        .zip(&x[1])
        .map(|(&a, &b)| {
            let r = ((a - tip[0]).powi(2) + (b - tip[1]).powi(2)).sqrt();
            amplitude * (b - tip[1]).signum() * (1.0 - r / 0.02).max(0.0)
        })
        .collect();
    [x[0].iter().map(|&a| 1e-4 * a).collect(), uy]
}

fn run_passes(store: &mut BondStore, x: &[Vec<f64>; 2]) -> Vec<[Vec<f64>; 2]> {
    let p = store.padded_nodes();
    let mut out = vec![];
    for (pass, amplitude) in [0.0, 2e-7, 6e-7, 1.2e-6].into_iter().enumerate() {
        let u = opening(x, amplitude);
        let mut f = [vec![0.0; p], vec![0.0; p]];
        let mut e = vec![0.0; p];
        let mode = KernelMode {
            break_bonds: true,
            energy: pass % 2 == 1,
        };
        bond_forces(store, x, &u, &mut f, &mut e, mode);
        out.push(f);
        out.push([e, vec![]]);
    }
    out
}

fn compare(active: Option<&[bool]>) {
    let (mut fast, x) = store(true, active);
    let (mut general, _) = store(true, active);
    let covered = fast.stencils.stencil_slices();
    assert!(
        covered * 2 > fast.slices(),
        "only {covered} of {} slices are stencils",
        fast.slices()
    );
    general.make_general();
    let a = run_passes(&mut fast, &x);
    let b = run_passes(&mut general, &x);
    // Round-off only. The stencil kernel forms xi + (u_j - u_i) with one xi per slot, the general
    // one (x_j - x_i) + (u_j - u_i) per lane: the two reference vectors differ by the round-off
    // of the coordinates (~4e-18 m here), against bond elongations s |xi| ~ 2.5e-8 m at the
    // strain 1e-4 of the first pass: forces then agree to ~1e-10 of the largest.
    for (fa, fb) in a.iter().zip(&b) {
        for d in 0..2 {
            let scale = fb[d].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let worst = fa[d]
                .iter()
                .zip(&fb[d])
                .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
            assert!(
                worst <= 1e-9 * scale,
                "forces or energies differ by {worst:e} of {scale:e}"
            );
        }
    }
    assert!(fast.broken_bonds() > 400, "the passes must break bonds");
    assert_eq!(fast.broken, general.broken);
    assert_eq!(fast.entry_values(), general.entry_values());
    let worst = fast
        .dissipated
        .iter()
        .zip(&general.dissipated)
        .fold(0.0f64, |m, (p, q)| {
            m.max((p - q).abs() / q.abs().max(1e-300))
        });
    assert!(worst < 1e-9, "dissipated energy differs by {worst:e}");
    // Both kernels keep the intact bits with the weights.
    for st in [&fast, &general] {
        let (weight, _) = st.entry_values();
        assert!((0..weight.len()).all(|e| st.is_intact(e) == (weight[e] != 0.0)));
    }
}

#[test]
fn stencil_slices_match_the_general_kernel() {
    compare(None);
}

#[test]
fn stencil_slices_leave_fpm_lanes_silent_as_the_general_kernel() {
    // Adaptive switching: only a band around the notch tip is PD, the other lanes are silent.
    // Its edges leave PD lanes in one half of a slice only (lanes 4-7 of nodes 24..32, 0-3 of
    // 40..48): with AVX2 the kernel then computes that half alone.
    let n = 64 * 24;
    let active: Vec<bool> = (0..n)
        .map(|i| (28..44).contains(&(i % 64)) && (4..20).contains(&(i / 64)))
        .collect();
    compare(Some(&active));
}

#[test]
fn equal_bonds_of_a_stencil_slice_get_equal_data() {
    let (st, _) = store(false, None);
    assert_eq!(
        st.stencils.stencil_slices(),
        st.slices(),
        "a regular grid is all stencils"
    );
    // The numbers a general slice would hold per entry, as the kernels' comparison uses them.
    let mut st = st;
    st.make_general();
    let dummy = st.nodes;
    for sl in 0..st.slices() {
        let start = st.slice_start[sl];
        let first = st.lane_node[sl * 8] as usize;
        for k in 0..st.slice_width[sl] as usize {
            let row = start + k * 8;
            let lanes: Vec<usize> = (0..8)
                .filter(|&l| st.partner_of(row + l) != dummy)
                .collect();
            let l0 = lanes[0];
            for &l in &lanes {
                assert_eq!(
                    st.inv_length_of(row + l).to_bits(),
                    st.inv_length_of(row + l0).to_bits()
                );
                assert_eq!(
                    st.partner_of(row + l) as i64 - (first + l) as i64,
                    st.partner_of(row + l0) as i64 - (first + l0) as i64
                );
            }
        }
    }
    // Every node keeps its whole family, wherever its bonds sit in the slice.
    let total: usize = (0..st.nodes).map(|i| st.entries(i).count()).sum();
    assert_eq!(total, st.directed_bonds);
    assert!((0..st.nodes).all(|i| st.entries(i).count() == st.family_size[i] as usize));
}

/// `family` (slot tables and per-slot-row bytes where a slice is a stencil) reads what the
/// store holds per entry, and `reverse_entry` finds the bond back, on stencil and general
/// slices and after bonds broke; the stencil store holds the numbers the general one does.
#[test]
fn compact_family_reads_match_the_bond_arrays() {
    let mut families = vec![];
    for stencils in [true, false] {
        let (mut st, x) = store(true, None);
        if !stencils {
            st.make_general();
        }
        run_passes(&mut st, &x);
        assert!(st.broken_bonds() > 400);
        for i in 0..st.nodes {
            let from_arrays: Vec<(usize, usize, u64)> = st
                .entries(i)
                .map(|e| (e, st.partner_of(e), st.inv_length_of(e).to_bits()))
                .collect();
            let compact: Vec<(usize, usize, u64)> = st
                .family(i)
                .map(|(e, j, il)| (e, j, il.to_bits()))
                .collect();
            assert_eq!(compact, from_arrays, "node {i}");
            for &(e, j, _) in &compact {
                assert_eq!(st.is_intact(e), st.weight_of(e) != 0.0, "entry {e}");
                let reverse = st.entries(j).find(|&r| st.partner_of(r) == i);
                assert_eq!(st.reverse_entry(j, i), reverse, "bond {j} -> {i}");
            }
            families.push(compact);
        }
        // A node outside j's family has no reverse entry.
        assert_eq!(st.reverse_entry(0, st.nodes - 1), None);
    }
    let half = families.len() / 2;
    assert_eq!(families[..half], families[half..]);
}

/// The switching check that the bond loop of a stencil slice runs itself
/// (`SliceKernel::stencil_slice_checked`) finds the lanes with an intact bond at or above the
/// threshold, |xi + eta|^2 / |xi|^2 >= limit, as a bond-by-bond evaluation does.
#[test]
fn fused_switching_check_finds_the_lanes_at_the_threshold() {
    fused_check(None);
    // PD lanes in one half of some slices: the check then covers that half (and with AVX2
    // only that half is computed).
    let active: Vec<bool> = (0..64 * 24)
        .map(|i| (28..44).contains(&(i % 64)) && (2..22).contains(&(i / 64)))
        .collect();
    fused_check(Some(&active));
}

fn fused_check(active: Option<&[bool]>) {
    let (mut st, x) = store(true, active);
    let u = opening(&x, 6e-7);
    // Some bonds past the limit, most below: a squared stretch ratio (1 + 0.6 s0)^2.
    let limit = (1.0f64 + 0.6 * st.law.damage_onset_stretch()).powi(2);
    let expected: Vec<Option<u8>> = (0..st.slices())
        .map(|s| {
            if st.stencils.of_slice[s] == GENERAL {
                return None;
            }
            let mut hits = 0u8;
            for l in 0..8 {
                let i = st.lane_node[s * 8 + l] as usize;
                for (e, j, il) in st.family(i).filter(|&(e, ..)| st.is_intact(e)) {
                    let r2: f64 = (0..2)
                        .map(|d| ((x[d][j] - x[d][i]) + (u[d][j] - u[d][i])).powi(2))
                        .sum();
                    let ratio = r2 * il * il;
                    assert!(
                        (ratio - limit).abs() > 1e-9 * limit,
                        "a bond at the limit ({e})"
                    );
                    if ratio >= limit {
                        hits |= 1 << l;
                    }
                }
            }
            Some(hits)
        })
        .collect();
    let p = st.padded_nodes();
    let lane_active = st.lane_active.clone();
    let (mut f, mut w) = ([vec![0.0; p], vec![0.0; p]], vec![0.0; p]);
    let kernel = SliceKernel::new(&mut st, &mut f, &mut w);
    let mode = KernelMode {
        break_bonds: false,
        energy: false,
    };
    // The lanes to check: all of them, or (adaptive) the PD ones.
    let lanes: Vec<u8> = (0..expected.len())
        .map(|s| {
            if active.is_some() {
                lane_active[s]
            } else {
                0xff
            }
        })
        .collect();
    let found: Vec<Option<u8>> = (0..expected.len())
        .map(|s| {
            unsafe { kernel.stencil_slice_checked(&u, s, mode, limit, lanes[s]) }
                .map(|h| h & lanes[s])
        })
        .collect();
    let expected: Vec<Option<u8>> = (0..expected.len())
        .map(|s| expected[s].map(|h| h & lanes[s]))
        .collect();
    assert_eq!(found, expected);
    let hit_lanes: u32 = found.iter().flatten().map(|h| h.count_ones()).sum();
    assert!(
        hit_lanes > 20,
        "the opening must reach the threshold somewhere: {hit_lanes}"
    );
    assert!(
        found.iter().flatten().any(|&h| h == 0),
        "and stay below it elsewhere"
    );
}

/// A store's bond state written out per entry (`entry_values`, a checkpoint's arrays) and
/// taken back by a store built from the same case (after the same switches) continues bit for
/// bit; values a stencil bond cannot have are refused.
#[test]
fn entry_values_restore_the_bond_state_exactly() {
    let n = 64 * 24;
    let active: Vec<bool> = (0..n)
        .map(|i| (20..52).contains(&(i % 64)) && (4..20).contains(&(i / 64)))
        .collect();
    let switched: Vec<usize> = (0..n).filter(|&i| i % 64 == 19 && !active[i]).collect();
    let (mut st, x) = store(true, Some(&active));
    for &i in &switched {
        assert!(st.activate(i));
    }
    run_passes(&mut st, &x);
    assert!(st.broken_bonds() > 400);
    let (weight, break_length2) = st.entry_values();
    let (mut restored, _) = store(true, Some(&active));
    for &i in &switched {
        restored.activate(i);
    }
    assert_eq!(restored.misfit_entry(&weight, &break_length2), None);
    restored.set_entry_values(&weight, &break_length2);
    restored.broken.clone_from(&st.broken);
    restored.dissipated.clone_from(&st.dissipated);
    let bits = |(w, b): (Vec<f64>, Vec<f64>)| {
        let w: Vec<u64> = w.iter().map(|v| v.to_bits()).collect();
        (w, b.iter().map(|v| v.to_bits()).collect::<Vec<u64>>())
    };
    assert_eq!(bits(restored.entry_values()), bits(st.entry_values()));
    assert!((0..weight.len()).all(|e| restored.is_intact(e) == st.is_intact(e)));
    let (a, b) = (run_passes(&mut st, &x), run_passes(&mut restored, &x));
    for (fa, fb) in a.iter().zip(&b) {
        for d in 0..2 {
            assert!(fa[d]
                .iter()
                .zip(&fb[d])
                .all(|(p, q)| p.to_bits() == q.to_bits()));
        }
    }
    assert_eq!(bits(restored.entry_values()), bits(st.entry_values()));
    // An intact stencil bond whose weight is not its slot's.
    let e = (0..weight.len())
        .find(|&e| st.stencils.of_slice[slice_of(&st, e)] != GENERAL && st.is_intact(e))
        .unwrap();
    let mut wrong = weight.clone();
    wrong[e] *= 1.0 + 1e-12;
    assert_eq!(st.misfit_entry(&wrong, &break_length2), Some(e));
}

fn slice_of(st: &BondStore, e: usize) -> usize {
    st.slice_start.partition_point(|&start| start <= e) - 1
}
