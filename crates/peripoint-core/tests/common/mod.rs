//! Helpers shared by the integration tests.

/// A seeded stream of numbers uniform in [-1, 1): Knuth's MMIX linear congruential generator,
/// its top 53 bits. Seeded, so every run perturbs the same clouds the same way.
pub fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}
