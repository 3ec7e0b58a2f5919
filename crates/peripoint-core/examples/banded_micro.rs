//! Time the banded LU solve of the FPM traction system on a ring of boundary dofs like the
//! benchmark's (scrambled numbering, 7 neighbours either side):
//!     cargo run --release --example banded_micro -- [dofs] [repeats]
use peripoint_core::fpm::banded::BandedLu;
use std::time::Instant;

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let n = *args.first().unwrap_or(&728);
    let reps = *args.get(1).unwrap_or(&20000);
    let half = *args.get(2).unwrap_or(&3);
    // Fixed pseudo-random coefficients in [-0.5, 0.5).
    let rnd = |k: usize| ((k * 7919) % 997) as f64 / 997.0 - 0.5;
    let perm: Vec<usize> = (0..n).map(|i| (i * 37) % n).collect();
    let mut entries = Vec::new();
    // An open chain (the ring cut at the notch mouth): half-width 3 (or the third argument), strong diagonal.
    for i in 0..n {
        for d in -(half as i64)..=half as i64 {
            let j = i as i64 + d;
            if j >= 0 && (j as usize) < n {
                let k = entries.len();
                let v = if d == 0 { 4.0 + rnd(k) } else { rnd(k) };
                entries.push((perm[i], perm[j as usize], v));
            }
        }
    }
    let lu = BandedLu::factor(n, &entries).unwrap();
    let b: Vec<f64> = (0..n).map(|i| rnd(n + 3 * i)).collect();
    let mut x = b.clone();
    let mut work = Vec::new();
    let t = Instant::now();
    let mut check = 0.0;
    for _ in 0..reps {
        x.copy_from_slice(&b);
        lu.solve(&mut x, &mut work);
        check += x[0];
    }
    let el = t.elapsed().as_secs_f64();
    println!(
        "n = {n}, band {:?}: {:.2} us per solve (check {check:.3e})",
        lu.bandwidth(),
        el / reps as f64 * 1e6
    );
}
