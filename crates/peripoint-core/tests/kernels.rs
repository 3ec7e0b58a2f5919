//! The PD bond kernels (`pd::bond_forces`, `pd::SliceKernel`) against a plain scalar PMB
//! reference written from the equations, not from the engine:
//!
//!   f_i = sum_j c s_ij mu_ij beta_ij V_j e_ij,  s = (|xi + eta| - |xi|) / |xi|,
//!   e_ij = (xi + eta) / |xi + eta|,                      (Silling 2000; Silling & Askari 2005)
//!   W_i = 1/2 sum_j (c s_ij^2 |xi| / 2) mu_ij beta_ij V_j,  (micropotential w = c s^2 |xi| / 2)
//!
//! with the linear partial-volume factor beta of Ha & Bobaru 2010, the family of every
//! node within delta + dx/2, and mu_ij = 0 for good once s > s0 (bonds cut by a notch start
//! broken, bonds touching a no-fail node never break, bonds of FPM nodes never break). A bond
//! that breaks in a pass carries no force and no energy in that pass, and the node loses the
//! energy density 1/4 c beta V_j s^2 |xi| it stored (the dissipated energy).
//!
//! Each body is run through every path the kernel has: the stencil slices of regular grids
//! (full slices; slices at the grid edge with padding slots; with AVX2, half slices where the
//! PD lanes of a slice sit in one half; partly PD slices at the edge of a PD zone), the general
//! gathering path (contiguous and non-contiguous lanes, irregular clouds, 3D), the
//! switching-checked stencil variant, in the four kernel modes (breaking or not, energy or
//! not), through `bond_forces` (rayon) and slice by slice. Run with `cargo test --release`.
//!
//! Tolerance (per node i, derived in `Tolerance`): the kernel differs from the reference by
//! round-off only, bounded by eps * sum_j c V_j * (16 X / L_min + 16 + N_i) for the force
//! (X: the largest coordinate; L_min: the shortest bond; N_i: bonds of node i), and the same
//! with a factor |s| |xi| for energies. That is ~1e-13 of sum_j c V_j, while the forces
//! themselves are ~1e-3 of it: a factor 2, a wrong sign or missing partial volumes miss by
//! 1e8 tolerances or more (`a_wrong_law_fails_the_comparison` checks that they do).

// Index loops over nodes and dimensions, as the equations are written; `!(err <= tol)`
// is deliberate: it also rejects NaN (an entry the kernel should have written).
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use peripoint_core::bonds::{BondSpec, BondStore, LANES};
use peripoint_core::geometry::{regular_grid_2d, Centring, CrackSurface, NodeCloud, Segment};
use peripoint_core::material::{BondLaws, Pmb};
use peripoint_core::neighbours::find_families;
use peripoint_core::pd::{bond_forces, KernelMode, SliceKernel};
use peripoint_core::simd::half_of;
use peripoint_core::stencil::GENERAL;

const EPS: f64 = f64::EPSILON;

/// A deterministic generator (SplitMix64): the same fields on every machine.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    fn sym(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

/// Linear partial-volume factor of Ha & Bobaru 2010 (written here from the formula).
fn beta(len: f64, horizon: f64, dx: f64) -> f64 {
    if len <= horizon - 0.5 * dx {
        1.0
    } else if len <= horizon + 0.5 * dx {
        (horizon + 0.5 * dx - len) / dx
    } else {
        0.0
    }
}

/// Deliberately wrong laws: the comparison must reject each of them.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Law {
    Pmb,
    DoubleForce,
    FlippedSign,
    FullVolumes,
    /// W_i without the 1/2 of the pair counted from both ends.
    EnergyWithoutHalf,
}

#[derive(Clone, Debug)]
struct RefBond {
    j: usize,
    len: f64,
    beta: f64,
    vol: f64,
    breakable: bool,
    intact: bool,
    /// The stretch at which the bond broke in a pass (0 while intact or notch-cut).
    s_break: f64,
}

/// The scalar reference body: bonds, breaking state, dissipated energy.
#[derive(Clone)]
struct Reference<const D: usize> {
    x: Vec<[f64; D]>,
    c: f64,
    s0: f64,
    /// Node has a PD family (a lane in the store).
    family: Vec<bool>,
    /// Node's force is the PD one (the kernel writes it).
    pd: Vec<bool>,
    bonds: Vec<Vec<RefBond>>,
    broken: Vec<u32>,
    dissipated: Vec<f64>,
}

/// What a body is built from (the same for the reference and the store).
struct Spec<'a, const D: usize> {
    cloud: &'a NodeCloud<D>,
    horizon: f64,
    dx: f64,
    c: f64,
    s0: f64,
    cuts: &'a [Box<dyn CrackSurface<D>>],
    no_fail: &'a [bool],
    breaking: bool,
    pd_nodes: Option<&'a [bool]>,
    active: Option<&'a [bool]>,
}

impl<const D: usize> Reference<D> {
    fn new(spec: &Spec<D>) -> Self {
        let cloud = spec.cloud;
        let n = cloud.len();
        let x: Vec<[f64; D]> = (0..n).map(|i| cloud.point(i)).collect();
        let family: Vec<bool> = (0..n)
            .map(|i| spec.active.is_some() || spec.pd_nodes.is_none_or(|m| m[i]))
            .collect();
        let pd: Vec<bool> = (0..n)
            .map(|i| family[i] && spec.active.is_none_or(|a| a[i]))
            .collect();
        let cutoff = spec.horizon + 0.5 * spec.dx;
        let mut bonds = vec![Vec::new(); n];
        let mut broken = vec![0u32; n];
        for i in (0..n).filter(|&i| family[i]) {
            // Brute force: every node closer than delta + dx/2.
            for j in (0..n).filter(|&j| j != i) {
                let len = (0..D)
                    .map(|d| (x[j][d] - x[i][d]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                if len >= cutoff {
                    continue;
                }
                let cut = spec.cuts.iter().any(|c| c.cuts(x[i], x[j]));
                if cut {
                    broken[i] += 1;
                }
                bonds[i].push(RefBond {
                    j,
                    len,
                    beta: beta(len, spec.horizon, spec.dx),
                    vol: cloud.volumes[j],
                    breakable: spec.breaking && pd[i] && !spec.no_fail[i] && !spec.no_fail[j],
                    intact: !cut,
                    s_break: 0.0,
                });
            }
        }
        Reference {
            x,
            c: spec.c,
            s0: spec.s0,
            family,
            pd,
            bonds,
            broken,
            dissipated: vec![0.0; n],
        }
    }

    /// One kernel pass at displacement u: force density and strain-energy density of every
    /// node with a family; with `brk`, bonds with s > s0 break first.
    fn pass(&mut self, u: &[[f64; D]], brk: bool, law: Law) -> (Vec<[f64; D]>, Vec<f64>) {
        let n = self.x.len();
        let mut f = vec![[0.0; D]; n];
        let mut w = vec![0.0; n];
        let (c, s0) = (self.c, self.s0);
        for i in 0..n {
            for b in self.bonds[i].iter_mut().filter(|b| b.intact) {
                let j = b.j;
                let y: [f64; D] =
                    std::array::from_fn(|d| (self.x[j][d] - self.x[i][d]) + (u[j][d] - u[i][d]));
                let r = y.iter().map(|v| v * v).sum::<f64>().sqrt();
                let s = (r - b.len) / b.len;
                let beta = if law == Law::FullVolumes { 1.0 } else { b.beta };
                if brk && b.breakable {
                    assert!(
                        (s - s0).abs() > 1e-9 * s0,
                        "a bond at the critical stretch: the field is ambiguous"
                    );
                    if s > s0 {
                        b.intact = false;
                        b.s_break = s;
                        self.broken[i] += 1;
                        self.dissipated[i] += 0.25 * c * beta * b.vol * s * s * b.len;
                        continue;
                    }
                }
                let scale = match law {
                    Law::DoubleForce => 2.0,
                    Law::FlippedSign => -1.0,
                    _ => 1.0,
                };
                for d in 0..D {
                    f[i][d] += scale * c * s * beta * b.vol * y[d] / r;
                }
                let half = if law == Law::EnergyWithoutHalf {
                    1.0
                } else {
                    0.5
                };
                w[i] += half * (0.5 * c * s * s * b.len) * beta * b.vol;
            }
        }
        (f, w)
    }

    /// The stretch of every intact bond of node i at displacement u (for the tolerances).
    fn stretches(&self, i: usize, u: &[[f64; D]]) -> Vec<(f64, &RefBond)> {
        self.bonds[i]
            .iter()
            .filter(|b| b.intact)
            .map(|b| {
                let r = (0..D)
                    .map(|d| ((self.x[b.j][d] - self.x[i][d]) + (u[b.j][d] - u[i][d])).powi(2))
                    .sum::<f64>()
                    .sqrt();
                ((r - b.len) / b.len, b)
            })
            .collect()
    }
}

/// Round-off bounds of the kernel against the reference, per node.
///
/// Per bond the kernel and the reference can differ by:
/// - the bond vector: a stencil slice uses one xi per slot (the first lane's coordinates),
///   which differs from a lane's own x_j - x_i by a few ulp of the coordinates, |dy| <= 4 eps X;
///   the stretch then moves by 4 eps X / |xi|, the force by c beta V_j times that;
/// - the reciprocal square root (estimate + Newton steps or sqrt + division: a few ulp) and the
///   form w (1/|xi| - 1/r) y instead of c s beta V e: a few eps of c beta V_j;
/// - the stencil's canonical weights and lengths (equal to 1e-9 by construction, in practice
///   to the coordinates' round-off), which move a term by less than the above;
/// - summation order over the N_i bonds: N_i eps sum |terms| <= N_i eps sum c V_j.
///
/// So |df_i| <= eps sum_j c V_j (16 X / L_min + 16 + N_i), a 4x margin on each term. For the
/// energy, dW = 1/2 c beta V |xi| |s| ds + O(ds^2) with the same ds, hence the factor |s| |xi|.
struct Tolerance {
    factor: Vec<f64>,
    force: Vec<f64>,
    energy: Vec<f64>,
}

impl Tolerance {
    fn new<const D: usize>(r: &Reference<D>, u: &[[f64; D]]) -> Self {
        let n = r.x.len();
        let big_x =
            r.x.iter()
                .flat_map(|p| p.iter())
                .fold(0.0f64, |m, v| m.max(v.abs()));
        let l_min = r
            .bonds
            .iter()
            .flatten()
            .map(|b| b.len)
            .fold(f64::INFINITY, f64::min);
        let mut factor = vec![0.0; n];
        let mut force = vec![0.0; n];
        let mut energy = vec![0.0; n];
        for i in 0..n {
            let k = 16.0 * big_x / l_min + 16.0 + r.bonds[i].len() as f64;
            factor[i] = k;
            force[i] = EPS * k * r.bonds[i].iter().map(|b| r.c * b.vol).sum::<f64>();
            let ds = EPS * k;
            energy[i] = r
                .stretches(i, u)
                .iter()
                .map(|(s, b)| r.c * b.vol * b.len * (s.abs() * ds + ds * ds))
                .sum::<f64>();
        }
        Tolerance {
            factor,
            force,
            energy,
        }
    }

    /// The bound on the dissipated energy of node i: the energy bound of each bond that broke,
    /// at the stretch it broke at (every pass adds its breaks once).
    fn dissipated<const D: usize>(&self, r: &Reference<D>, i: usize) -> f64 {
        let ds = EPS * self.factor[i];
        r.bonds[i]
            .iter()
            .map(|b| r.c * b.vol * b.len * (b.s_break.abs() * ds + ds * ds))
            .sum::<f64>()
    }
}

/// The engine's body: the bond store and the padded positions.
struct Engine<const D: usize> {
    store: BondStore,
    x: [Vec<f64>; D],
}

fn engine<const D: usize>(spec: &Spec<D>) -> Engine<D> {
    let families = find_families(spec.cloud, spec.horizon + 0.5 * spec.dx);
    let laws = BondLaws::one(
        Pmb {
            micromodulus: spec.c,
            critical_stretch: spec.s0,
        }
        .into(),
    );
    let bs = BondSpec {
        laws: &laws,
        horizon: spec.horizon,
        spacing: spec.dx,
        cuts: spec.cuts,
        no_fail: spec.no_fail,
        breaking: spec.breaking,
        pd_nodes: spec.pd_nodes,
        active: spec.active,
        surface: None,
    };
    let (store, x) = BondStore::build(spec.cloud, &families, &bs).unwrap();
    Engine { store, x }
}

/// How the kernel is driven.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Driver {
    /// `bond_forces` on the rayon pool.
    Parallel,
    /// `SliceKernel::slice_in_mode` slice by slice.
    Slices,
    /// `SliceKernel::stencil_slice_checked` on stencil slices (the switching check at
    /// `limit` for the lanes `lanes(slice)`), `slice_in_mode` on the others.
    Checked,
}

/// Lanes of each slice the checked variant is asked to look at.
fn check_lanes(store: &BondStore, s: usize, which: usize) -> u8 {
    let real = (0..LANES)
        .filter(|&l| (store.lane_node[s * LANES + l] as usize) < store.nodes)
        .fold(0u8, |m, l| m | (1 << l));
    let active = store.lane_active[s] & real;
    match which % 3 {
        // Every real lane.
        0 => real,
        // The lanes that are not PD (the switching front of an adaptive body lies there).
        1 => real & !active,
        // Non-PD lanes in the half that holds the PD lanes: the half variant where it exists.
        _ => match half_of(active) {
            Some(off) => real & !active & (0x0f << off),
            None => real & !active,
        },
    }
}

struct PassOut<const D: usize> {
    f: [Vec<f64>; D],
    e: Vec<f64>,
    /// Per stencil slice (Checked only): the lanes of `check_lanes` at the limit.
    hits: Vec<Option<u8>>,
}

fn padded<const D: usize>(u: &[[f64; D]], len: usize) -> [Vec<f64>; D] {
    std::array::from_fn(|d| {
        let mut v: Vec<f64> = u.iter().map(|p| p[d]).collect();
        v.resize(len, 0.0);
        v
    })
}

fn kernel_pass<const D: usize>(
    eng: &mut Engine<D>,
    u: &[[f64; D]],
    mode: KernelMode,
    driver: Driver,
    limit: f64,
    which: usize,
) -> PassOut<D> {
    let p = eng.store.padded_nodes();
    let up = padded(u, p);
    // NaN sentinels: an entry the kernel must not write (FPM nodes) stays NaN.
    let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![f64::NAN; p]);
    let mut e = vec![f64::NAN; p];
    let mut hits = vec![None; eng.store.slices()];
    match driver {
        Driver::Parallel => bond_forces(&mut eng.store, &eng.x, &up, &mut f, &mut e, mode),
        Driver::Slices | Driver::Checked => {
            let lanes: Vec<u8> = (0..eng.store.slices())
                .map(|s| check_lanes(&eng.store, s, which + s))
                .collect();
            let stencil: Vec<bool> = eng
                .store
                .stencils
                .of_slice
                .iter()
                .map(|&t| t != GENERAL)
                .collect();
            let kernel = SliceKernel::new(&mut eng.store, &mut f, &mut e);
            for s in 0..kernel.slices() {
                // SAFETY: one slice at a time, padded arrays, an energy array of full length.
                unsafe {
                    if driver == Driver::Checked && stencil[s] {
                        let h = kernel.stencil_slice_checked(&up, s, mode, limit, lanes[s]);
                        hits[s] = Some(h.expect("a stencil slice is checked") & lanes[s]);
                    } else {
                        kernel.slice_in_mode(&eng.x, &up, s, mode);
                    }
                }
            }
        }
    }
    PassOut { f, e, hits }
}

/// The lanes of `check_lanes` with an intact bond at |xi + eta|^2 / |xi|^2 >= limit, before
/// the pass's breaks, from the reference state.
fn reference_hits<const D: usize>(
    r: &Reference<D>,
    store: &BondStore,
    u: &[[f64; D]],
    limit: f64,
    which: usize,
) -> Vec<Option<u8>> {
    (0..store.slices())
        .map(|s| {
            if store.stencils.of_slice[s] == GENERAL {
                return None;
            }
            let lanes = check_lanes(store, s, which + s);
            let mut hits = 0u8;
            for l in (0..LANES).filter(|&l| lanes & (1 << l) != 0) {
                let i = store.lane_node[s * LANES + l] as usize;
                for (st, _) in r.stretches(i, u) {
                    let ratio = (1.0 + st).powi(2);
                    // The kernel's ratio differs by ~1e-13 (see `Tolerance`).
                    assert!(
                        (ratio - limit).abs() > 1e-11 * limit,
                        "a bond at the check limit"
                    );
                    if ratio >= limit {
                        hits |= 1 << l;
                    }
                }
            }
            Some(hits)
        })
        .collect()
}

/// Worst |kernel - reference| / tolerance over the written nodes (forces and energies), and
/// checks that unwritten entries stay untouched; Err on the first structural mismatch.
fn compare<const D: usize>(
    r: &Reference<D>,
    out: &PassOut<D>,
    f_ref: &[[f64; D]],
    w_ref: &[f64],
    tol: &Tolerance,
    energy: bool,
) -> Result<f64, String> {
    let mut worst = 0.0f64;
    for i in 0..r.x.len() {
        if !r.pd[i] {
            // FPM nodes: their rows own these entries.
            if (0..D).any(|d| !out.f[d][i].is_nan()) || (energy && !out.e[i].is_nan()) {
                return Err(format!("node {i} is not PD, but the kernel wrote it"));
            }
            continue;
        }
        for d in 0..D {
            let err = (out.f[d][i] - f_ref[i][d]).abs();
            if !(err <= tol.force[i]) {
                return Err(format!(
                    "node {i} force[{d}]: kernel {:e}, reference {:e}, tolerance {:e}",
                    out.f[d][i], f_ref[i][d], tol.force[i]
                ));
            }
            worst = worst.max(err / tol.force[i]);
        }
        if energy {
            let err = (out.e[i] - w_ref[i]).abs();
            if !(err <= tol.energy[i]) {
                return Err(format!(
                    "node {i} energy: kernel {:e}, reference {:e}, tolerance {:e}",
                    out.e[i], w_ref[i], tol.energy[i]
                ));
            }
            worst = worst.max(err / tol.energy[i].max(f64::MIN_POSITIVE));
        }
    }
    Ok(worst)
}

/// The breaking state: the same bonds broken, node by node, and the same counts and
/// dissipated energies.
fn compare_bonds<const D: usize>(r: &Reference<D>, store: &BondStore, tol: &Tolerance) {
    for i in 0..r.x.len() {
        if !r.family[i] {
            assert_eq!(store.lane_of[i], u32::MAX, "node {i} has no family");
            continue;
        }
        let mut engine_broken: Vec<usize> = store
            .family(i)
            .filter(|&(e, ..)| store.weight_of(e) == 0.0)
            .map(|(_, j, _)| j)
            .collect();
        let mut ref_broken: Vec<usize> = r.bonds[i]
            .iter()
            .filter(|b| !b.intact)
            .map(|b| b.j)
            .collect();
        engine_broken.sort_unstable();
        ref_broken.sort_unstable();
        assert_eq!(engine_broken, ref_broken, "broken bonds of node {i}");
        assert_eq!(store.broken[i], r.broken[i], "broken count of node {i}");
        let err = (store.dissipated[i] - r.dissipated[i]).abs();
        assert!(
            err <= tol.dissipated(r, i),
            "node {i} dissipated {:e} vs {:e}",
            store.dissipated[i],
            r.dissipated[i]
        );
    }
}

/// The store's families are the reference's (the neighbour cut-off delta + dx/2), with the
/// weight c beta V_j (beta: the linear partial-volume rule of Ha & Bobaru 2010) on every intact
/// bond (to the stencils' 1e-9 canonicalisation).
fn compare_families<const D: usize>(r: &Reference<D>, store: &BondStore) {
    for i in (0..r.x.len()).filter(|&i| r.family[i]) {
        let mut got: Vec<(usize, usize)> = store.family(i).map(|(e, j, _)| (j, e)).collect();
        got.sort_unstable();
        let mut want: Vec<&RefBond> = r.bonds[i].iter().collect();
        want.sort_by_key(|b| b.j);
        assert_eq!(
            got.iter().map(|g| g.0).collect::<Vec<_>>(),
            want.iter().map(|b| b.j).collect::<Vec<_>>(),
            "family of node {i}"
        );
        for ((_, e), b) in got.iter().zip(want) {
            assert!(((store.inv_length_of(*e) * b.len) - 1.0).abs() < 1e-9);
            if b.intact {
                let w = r.c * b.beta * b.vol;
                assert!(
                    (store.weight_of(*e) - w).abs() <= 1e-9 * w,
                    "weight of bond {i}-{}: {:e} vs {w:e}",
                    b.j,
                    store.weight_of(*e)
                );
            } else {
                assert_eq!(store.weight_of(*e), 0.0);
            }
        }
    }
}

/// Random displacement fields of growing amplitude (an affine part and per-node noise), each
/// pass in a mode of the cycle, through `driver`, compared with the reference after each pass.
/// Returns the bonds broken and the worst error / tolerance seen.
fn exercise<const D: usize>(spec: &Spec<D>, driver: Driver, seed: u64) -> (u64, f64) {
    let mut r = Reference::new(spec);
    let mut eng = engine(spec);
    compare_families(&r, &eng.store);
    let n = spec.cloud.len();
    let mut rng = Rng(seed);
    let mut worst = 0.0f64;
    let modes = [(true, true), (false, true), (true, false), (false, false)];
    // Noise amplitudes in spacings: the shortest bonds reach 1.4 a / dx in stretch, so the
    // first pass stays below s0 ~ 2e-3 and the later ones break more and more bonds.
    let amplitudes = [2e-4, 8e-4, 1.6e-3, 3e-3, 5e-3];
    for (pass, &a) in amplitudes.iter().enumerate() {
        let g: [[f64; D]; D] = std::array::from_fn(|_| std::array::from_fn(|_| 4e-4 * rng.sym()));
        let u: Vec<[f64; D]> = (0..n)
            .map(|i| {
                let p = spec.cloud.point(i);
                std::array::from_fn(|d| {
                    (0..D).map(|k| g[d][k] * p[k]).sum::<f64>() + a * spec.dx * rng.sym()
                })
            })
            .collect();
        let (brk, energy) = modes[pass % modes.len()];
        let mode = KernelMode {
            break_bonds: brk,
            energy,
        };
        let limit = (1.0 + 0.6 * spec.s0).powi(2);
        let expected_hits = if driver == Driver::Checked {
            reference_hits(&r, &eng.store, &u, limit, pass)
        } else {
            vec![None; eng.store.slices()]
        };
        let tol = Tolerance::new(&r, &u);
        let (f_ref, w_ref) = r.pass(&u, brk, Law::Pmb);
        let out = kernel_pass(&mut eng, &u, mode, driver, limit, pass);
        match compare(&r, &out, &f_ref, &w_ref, &tol, energy) {
            Ok(w) => worst = worst.max(w),
            Err(e) => panic!(
                "{driver:?} pass {pass} ({mode_s}): {e}",
                mode_s = mode_name(mode)
            ),
        }
        compare_bonds(&r, &eng.store, &tol);
        if driver == Driver::Checked {
            assert_eq!(out.hits, expected_hits, "switching check, pass {pass}");
        }
        // The comparison means something: the forces are far above their tolerance.
        let mut ratios: Vec<f64> = (0..n)
            .filter(|&i| r.pd[i])
            .map(|i| f_ref[i].iter().map(|v| v * v).sum::<f64>().sqrt() / tol.force[i])
            .collect();
        ratios.sort_by(f64::total_cmp);
        assert!(
            ratios[ratios.len() / 2] > 1e6,
            "median force only {:e} tolerances",
            ratios[ratios.len() / 2]
        );
    }
    (eng.store.broken_bonds(), worst)
}

fn mode_name(mode: KernelMode) -> String {
    format!("break {} energy {}", mode.break_bonds, mode.energy)
}

/// The plate of most tests: nx x ny cell grid, dx = 0.25 mm, delta = 4 dx (m = 4), a notch
/// along y = ny/2 from the left edge over `notch` spacings, the top and bottom rows no-fail.
struct Plate {
    cloud: NodeCloud<2>,
    nx: usize,
    dx: f64,
    pmb: Pmb,
    cuts: Vec<Box<dyn CrackSurface<2>>>,
    no_fail: Vec<bool>,
}

fn plate(nx: usize, ny: usize, notch: f64) -> Plate {
    let dx = 0.25e-3;
    let (cloud, _) = regular_grid_2d(
        [0.0, 0.0],
        [nx as f64 * dx, ny as f64 * dx],
        [nx, ny],
        Centring::Cell,
        1e-3,
    );
    let n = cloud.len();
    let y = (ny / 2) as f64 * dx;
    let cuts: Vec<Box<dyn CrackSurface<2>>> = vec![Box::new(Segment {
        p: [-dx, y],
        q: [notch * dx, y],
    })];
    Plate {
        cloud,
        nx,
        dx,
        pmb: Pmb::plane_stress(65e9, 204.0, 1e-3, 4.0 * dx),
        cuts,
        no_fail: (0..n).map(|i| i < nx || i >= n - nx).collect(),
    }
}

impl Plate {
    fn spec<'a>(&'a self, pd_nodes: Option<&'a [bool]>, active: Option<&'a [bool]>) -> Spec<'a, 2> {
        Spec {
            cloud: &self.cloud,
            horizon: 4.0 * self.dx,
            dx: self.dx,
            c: self.pmb.micromodulus,
            s0: self.pmb.critical_stretch,
            cuts: &self.cuts,
            no_fail: &self.no_fail,
            breaking: true,
            pd_nodes,
            active,
        }
    }
}

const DRIVERS: [Driver; 3] = [Driver::Parallel, Driver::Slices, Driver::Checked];

#[test]
fn stencil_slices_of_a_regular_grid_follow_the_pmb_law() {
    // nx = 64: every slice is 8 nodes of one row, the edge ones with padding slots.
    let p = plate(64, 24, 20.0);
    let spec = p.spec(None, None);
    let eng = engine(&spec);
    assert_eq!(eng.store.stencils.stencil_slices(), eng.store.slices());
    for (k, driver) in DRIVERS.into_iter().enumerate() {
        let (broken, worst) = exercise(&spec, driver, 11 + k as u64);
        // Notch-cut bonds plus real breaks: the passes must break a good share.
        assert!(broken > 3000, "{driver:?}: only {broken} broken bonds");
        println!("{driver:?}: {broken} broken, worst error {worst:.2e} tolerances");
    }
}

#[test]
fn the_general_path_on_a_regular_grid_follows_the_pmb_law() {
    let p = plate(64, 24, 20.0);
    let spec = p.spec(None, None);
    // The same body through the gathering kernel only.
    let mut r = Reference::new(&spec);
    let mut eng = engine(&spec);
    eng.store.make_general();
    let n = p.cloud.len();
    let mut rng = Rng(5);
    for (pass, a) in [3e-4, 1.2e-3, 3e-3].into_iter().enumerate() {
        let u: Vec<[f64; 2]> = (0..n)
            .map(|_| [a * p.dx * rng.sym(), a * p.dx * rng.sym()])
            .collect();
        let tol = Tolerance::new(&r, &u);
        let (f_ref, w_ref) = r.pass(&u, true, Law::Pmb);
        let mode = KernelMode {
            break_bonds: true,
            energy: true,
        };
        let out = kernel_pass(&mut eng, &u, mode, Driver::Slices, 0.0, pass);
        compare(&r, &out, &f_ref, &w_ref, &tol, true).unwrap();
        compare_bonds(&r, &eng.store, &tol);
    }
    assert!(eng.store.broken_bonds() > 3000);
}

#[test]
fn an_irregular_cloud_takes_the_general_path_and_follows_the_pmb_law() {
    // A perturbed grid (up to 0.2 dx in each direction) of 37 x 19 nodes: no two lanes share
    // a bond vector, so no slice is a stencil, and rows of 37 do not fill slices of 8.
    let p = plate(37, 19, 15.0);
    let mut cloud = p.cloud.clone();
    let mut rng = Rng(99);
    for i in 0..cloud.len() {
        cloud.coords[0][i] += 0.2 * p.dx * rng.sym();
        cloud.coords[1][i] += 0.2 * p.dx * rng.sym();
    }
    let spec = Spec {
        cloud: &cloud,
        ..p.spec(None, None)
    };
    assert_eq!(engine(&spec).store.stencils.stencil_slices(), 0);
    for driver in [Driver::Parallel, Driver::Slices] {
        let (broken, _) = exercise(&spec, driver, 3);
        assert!(broken > 1000, "{driver:?}: {broken}");
    }
}

#[test]
fn a_coupled_body_gathers_pd_lanes_that_are_not_consecutive_nodes() {
    // Fixed coupling: only the PD zone (columns 5..11 of 40, all rows) has families; its nodes
    // fill the slices in index order, so slices span rows and their lanes are not consecutive
    // nodes. PD nodes keep their bonds to FPM partners; FPM nodes are never written.
    let p = plate(40, 20, 12.0);
    let pd: Vec<bool> = (0..p.cloud.len())
        .map(|i| (5..11).contains(&(i % p.nx)))
        .collect();
    let spec = p.spec(Some(&pd), None);
    let eng = engine(&spec);
    let scattered = eng.store.slice_contiguous.iter().filter(|&&c| !c).count();
    assert!(
        scattered * 2 > eng.store.slices(),
        "{scattered} non-contiguous slices"
    );
    for driver in [Driver::Parallel, Driver::Slices] {
        let (broken, _) = exercise(&spec, driver, 21);
        assert!(broken > 1000, "{driver:?}: {broken}");
    }
}

/// The PD zone of an adaptive body on a 64-wide grid: rows 2..10 columns 4..44 (PD lanes in the
/// upper half of the slice of columns 0..8 and the lower half of columns 40..48: half
/// slices), rows 10..18 columns 2..46 (partly PD slices over both halves), and the rest FPM
/// (slices without a PD lane).
fn adaptive_zone(nx: usize, n: usize) -> Vec<bool> {
    (0..n)
        .map(|i| {
            let (c, r) = (i % nx, i / nx);
            ((2..10).contains(&r) && (4..44).contains(&c))
                || ((10..18).contains(&r) && (2..46).contains(&c))
        })
        .collect()
}

#[test]
fn partly_pd_slices_of_an_adaptive_body_write_their_pd_lanes_only() {
    let p = plate(64, 24, 20.0);
    let active = adaptive_zone(p.nx, p.cloud.len());
    let spec = p.spec(None, Some(&active));
    let eng = engine(&spec);
    let st = &eng.store;
    assert_eq!(st.stencils.stencil_slices(), st.slices());
    // Every kind of slice occurs: full, none, one half, partly over both halves.
    let (mut full, mut none, mut half, mut partial) = (0, 0, 0, 0);
    for s in 0..st.slices() {
        match st.lane_active[s] {
            0xff => full += 1,
            0 => none += 1,
            0x0f | 0xf0 => half += 1,
            _ => partial += 1,
        }
    }
    assert!(full > 0 && none > 0 && half > 0 && partial > 0);
    println!(
        "{full} full, {none} FPM-only, {half} half, {partial} partial slices; half vectors: {}",
        half_of(0x0f).is_some()
    );
    for (k, driver) in DRIVERS.into_iter().enumerate() {
        let (broken, worst) = exercise(&spec, driver, 31 + k as u64);
        assert!(broken > 2000, "{driver:?}: {broken}");
        println!("{driver:?}: worst error {worst:.2e} tolerances");
    }
}

#[test]
fn a_three_dimensional_body_follows_the_pmb_law() {
    // 8 x 6 x 6 nodes, dx = 0.5 mm, delta = 2.5 dx: the slices are the x rows (stencils), and
    // the gathering path on the same body. The law and the partial volumes are the same in 3D.
    let dx = 0.5e-3;
    let mut points = Vec::new();
    for k in 0..6 {
        for j in 0..6 {
            for i in 0..8 {
                points.push([i as f64 * dx, j as f64 * dx, k as f64 * dx]);
            }
        }
    }
    let n = points.len();
    let cloud = NodeCloud::<3>::from_points(&points, vec![dx * dx * dx; n]).unwrap();
    let horizon = 2.5 * dx;
    let no_fail = vec![false; n];
    let cuts: Vec<Box<dyn CrackSurface<3>>> = vec![];
    let spec = Spec {
        cloud: &cloud,
        horizon,
        dx,
        // 3D PMB: c = 18 K / (pi delta^4) (Silling & Askari 2005), K = 40 GPa; s0 chosen directly.
        c: 18.0 * 40e9 / (std::f64::consts::PI * horizon.powi(4)),
        s0: 2e-3,
        cuts: &cuts,
        no_fail: &no_fail,
        breaking: true,
        pd_nodes: None,
        active: None,
    };
    let eng = engine(&spec);
    assert_eq!(eng.store.stencils.stencil_slices(), eng.store.slices());
    for driver in DRIVERS {
        let (broken, _) = exercise(&spec, driver, 41);
        assert!(broken > 500, "{driver:?}: {broken}");
    }
    let mut eng = engine(&spec);
    eng.store.make_general();
    let mut r = Reference::new(&spec);
    let mut rng = Rng(42);
    let u: Vec<[f64; 3]> = (0..n)
        .map(|_| std::array::from_fn(|_| 2e-3 * dx * rng.sym()))
        .collect();
    let tol = Tolerance::new(&r, &u);
    let (f_ref, w_ref) = r.pass(&u, true, Law::Pmb);
    let mode = KernelMode {
        break_bonds: true,
        energy: true,
    };
    let out = kernel_pass(&mut eng, &u, mode, Driver::Slices, 0.0, 0);
    compare(&r, &out, &f_ref, &w_ref, &tol, true).unwrap();
    compare_bonds(&r, &eng.store, &tol);
}

#[test]
fn a_wrong_law_fails_the_comparison() {
    // The tolerance must not hide a wrong law: against each mutated reference the engine's
    // forces (or energies) are rejected, on the stencil and on the general path.
    let p = plate(64, 24, 20.0);
    let spec = p.spec(None, None);
    let n = p.cloud.len();
    let mut rng = Rng(7);
    let u: Vec<[f64; 2]> = (0..n)
        .map(|_| [1e-3 * p.dx * rng.sym(), 1e-3 * p.dx * rng.sym()])
        .collect();
    for general in [false, true] {
        for law in [
            Law::DoubleForce,
            Law::FlippedSign,
            Law::FullVolumes,
            Law::EnergyWithoutHalf,
        ] {
            let mut r = Reference::new(&spec);
            let mut eng = engine(&spec);
            if general {
                eng.store.make_general();
            }
            let tol = Tolerance::new(&r, &u);
            let (f_ref, w_ref) = r.pass(&u, false, law);
            let mode = KernelMode {
                break_bonds: false,
                energy: true,
            };
            let out = kernel_pass(&mut eng, &u, mode, Driver::Parallel, 0.0, 0);
            let verdict = compare(&r, &out, &f_ref, &w_ref, &tol, true);
            assert!(verdict.is_err(), "{law:?} (general {general}) passed");
            // And the correct law passes on the same field.
            let mut r = Reference::new(&spec);
            let (f_ref, w_ref) = r.pass(&u, false, Law::Pmb);
            compare(&r, &out, &f_ref, &w_ref, &tol, true).unwrap();
        }
    }
}

#[test]
fn forces_do_not_depend_on_how_the_slices_are_shared() {
    // `bond_forces` hands slices to rayon tasks; slice by slice on one thread gives the same
    // bits (each node sums its own bonds in a fixed order), breaks and dissipation included.
    let p = plate(64, 24, 20.0);
    let active = adaptive_zone(p.nx, p.cloud.len());
    for act in [None, Some(&active[..])] {
        let spec = p.spec(None, act);
        let (mut a, mut b) = (engine(&spec), engine(&spec));
        let n = p.cloud.len();
        let mut rng = Rng(13);
        for amp in [5e-4, 2e-3, 4e-3] {
            let u: Vec<[f64; 2]> = (0..n)
                .map(|_| [amp * p.dx * rng.sym(), amp * p.dx * rng.sym()])
                .collect();
            let mode = KernelMode {
                break_bonds: true,
                energy: true,
            };
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(3)
                .build()
                .unwrap();
            let x = pool.install(|| kernel_pass(&mut a, &u, mode, Driver::Parallel, 0.0, 0));
            let y = kernel_pass(&mut b, &u, mode, Driver::Slices, 0.0, 0);
            for i in 0..n {
                for d in 0..2 {
                    assert_eq!(x.f[d][i].to_bits(), y.f[d][i].to_bits(), "node {i}");
                }
                assert_eq!(x.e[i].to_bits(), y.e[i].to_bits(), "node {i}");
            }
            assert_eq!(a.store.entry_values(), b.store.entry_values());
            assert_eq!(a.store.broken, b.store.broken);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a.store.dissipated), bits(&b.store.dissipated));
        }
        assert!(a.store.broken_bonds() > 1000);
    }
}
