//! The tests' linear congruential generator (Knuth's MMIX constants): deterministic inputs
//! without an RNG crate, the same stream everywhere. Not for anything but test data.

/// Knuth's MMIX multiplier.
const MUL: u64 = 6_364_136_223_846_793_005;
/// Knuth's MMIX increment.
const INC: u64 = 1_442_695_040_888_963_407;

/// A 64-bit LCG, `state = state * 6364136223846793005 + 1442695040888963407`; each draw
/// advances the state once and maps its high bits.
#[derive(Debug, Clone)]
pub struct Lcg {
    state: u64,
}

impl Lcg {
    /// A generator for `seed` (state `seed * MUL + 1`, so nearby seeds start far apart).
    pub fn new(seed: u64) -> Self {
        Self::from_state(seed.wrapping_mul(MUL).wrapping_add(1))
    }

    /// A generator whose state is exactly `state` before the first draw.
    pub fn from_state(state: u64) -> Self {
        Self { state }
    }

    /// The next raw state.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_mul(MUL).wrapping_add(INC);
        self.state
    }

    /// Uniform in `[0, 1)` from the top 53 bits.
    pub fn unit_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[0, 1)` from the top 24 bits (exact in f32).
    pub fn unit_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in `[-1, 1)` from the top 31 bits.
    pub fn signed_f32(&mut self) -> f32 {
        ((self.next_u64() >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stream_is_knuths_mmix_lcg() {
        // Values by hand: state 0 -> INC; INC * MUL + INC (mod 2^64).
        let mut r = Lcg::from_state(0);
        assert_eq!(r.next_u64(), INC);
        assert_eq!(r.next_u64(), INC.wrapping_mul(MUL).wrapping_add(INC));
        assert_eq!(Lcg::new(3).state, 3u64.wrapping_mul(MUL) + 1);
    }

    #[test]
    fn draws_stay_in_their_ranges() {
        let mut r = Lcg::new(11);
        for _ in 0..10_000 {
            assert!((0.0..1.0).contains(&r.unit_f64()));
            assert!((0.0..1.0).contains(&r.unit_f32()));
            assert!((-1.0..1.0).contains(&r.signed_f32()));
        }
    }
}
