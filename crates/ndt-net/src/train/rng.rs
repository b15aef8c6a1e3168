//! Counter-based random streams: every random choice of a run is drawn from a ChaCha8 stream
//! keyed by `(seed, purpose, epoch, step, slot)`.
//!
//! So the "RNG state" of a run is just its position `(epoch, step)`: a resumed run, a run with a
//! different prefetch depth or a different number of rayon threads draws exactly the same numbers.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What a stream is used for (keeps the streams of one step independent).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Purpose {
    /// The order of the queries in an epoch.
    EpochOrder = 1,
    /// Positives, negatives and other negative of one query tuple.
    Tuple = 2,
    /// Augmentation of one cloud of a batch.
    Augment = 3,
    /// Dropout masks of one training step.
    Dropout = 4,
}

/// The stream for `(seed, purpose, epoch, step, slot)`.
pub fn stream(seed: u64, purpose: Purpose, epoch: usize, step: usize, slot: usize) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[0..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&(epoch as u64).to_le_bytes());
    key[16..24].copy_from_slice(&(step as u64).to_le_bytes());
    key[24..28].copy_from_slice(&(purpose as u32).to_le_bytes());
    key[28..32].copy_from_slice(&(slot as u32).to_le_bytes());
    ChaCha8Rng::from_seed(key)
}

/// A 64-bit seed for `(seed, purpose, epoch, step, slot)` (e.g. handed to the model for dropout).
pub fn seed_u64(seed: u64, purpose: Purpose, epoch: usize, step: usize, slot: usize) -> u64 {
    use rand::RngCore;
    stream(seed, purpose, epoch, step, slot).next_u64()
}
