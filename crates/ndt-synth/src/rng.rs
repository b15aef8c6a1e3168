//! Seed derivation: every random stream of the generator is derived from the config seed and a
//! tuple of indices (domain, run, scan, ...), never from a shared sequential generator, so rayon
//! parallelism cannot change the output.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Domains of the derived streams (one per use, so streams never collide).
#[derive(Debug, Clone, Copy)]
#[repr(u64)]
pub(crate) enum Domain {
    City = 1,
    RunPlan = 2,
    Ins = 3,
    Scan = 4,
    Submap = 5,
    Parking = 6,
    Dynamic = 7,
}

/// SplitMix64 finaliser: a good 64-bit mixing function.
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A 64-bit key from the seed, a domain and indices.
pub(crate) fn key(seed: u64, domain: Domain, a: u64, b: u64) -> u64 {
    mix64(mix64(mix64(seed ^ mix64(domain as u64)) ^ a) ^ b.wrapping_mul(0x2545_F491_4F6C_DD1D))
}

/// A ChaCha8 stream for `(seed, domain, a, b)`.
pub(crate) fn stream(seed: u64, domain: Domain, a: u64, b: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(key(seed, domain, a, b))
}

/// A uniform number in `[0, 1)` from a hash key (stateless; used inside ray casting).
pub(crate) fn unit(key: u64) -> f64 {
    (mix64(key) >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_differ_by_index_and_repeat_by_key() {
        let a: u64 = stream(7, Domain::Scan, 1, 2).random();
        let b: u64 = stream(7, Domain::Scan, 1, 2).random();
        let c: u64 = stream(7, Domain::Scan, 2, 1).random();
        let d: u64 = stream(8, Domain::Scan, 1, 2).random();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
        let u = unit(12345);
        assert!((0.0..1.0).contains(&u));
    }
}
