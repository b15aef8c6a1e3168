//! The bincode cache of a prepared directory's set files (`training.json`, `evaluation.json`):
//! `cache/<name>.bincode` beside them, a compact binary copy that loads several times faster
//! than parsing the JSON (`examples/sets_cache_timing.rs` measures it).
//!
//! The JSON stays the source of truth: a cache file records the length and a 64-bit hash of
//! the JSON bytes it was made from and is used only if both still match (any edit, copy or
//! re-preparation invalidates it), and a hash of its own payload, checked before decoding. A
//! missing, stale or unreadable cache is never an error: the JSON is parsed and the cache
//! rewritten (atomically, best effort: a read-only directory simply gets no cache).

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::DataError;

/// Folder of the cache files inside a prepared directory.
pub const CACHE_DIR: &str = "cache";

/// First bytes of a cache file.
const MAGIC: &[u8; 8] = b"NDTCACHE";
/// Layout version of the cache files (header and bincode configuration).
const VERSION: u32 = 1;
/// Header: magic, version, source length, source hash, payload length, payload hash.
const HEADER: usize = 8 + 4 + 8 * 4;

/// What a load did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CacheOutcome {
    /// The cache matched the JSON and was decoded.
    Hit,
    /// The JSON was parsed (no cache, or a stale or broken one); the cache was rewritten if
    /// the directory allows it.
    Miss,
}

/// A 64-bit hash of `bytes` (FNV-1a over 8-byte little-endian words, then the tail bytes, then
/// the length): fast enough to be a small part of a load, and any change of content or length
/// changes it with overwhelming probability. Not cryptographic.
fn hash64(bytes: &[u8]) -> u64 {
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let words = bytes.chunks_exact(8);
    let tail = words.remainder();
    for w in words {
        let v = u64::from_le_bytes(w.try_into().unwrap_or([0; 8]));
        h = (h ^ v).wrapping_mul(PRIME);
        h ^= h >> 29;
    }
    for &b in tail {
        h = (h ^ b as u64).wrapping_mul(PRIME);
    }
    (h ^ bytes.len() as u64).wrapping_mul(PRIME)
}

/// `<dir>/cache/<stem>.bincode` for the set file `<dir>/<stem>.json`.
pub fn cache_path(json: &Path) -> PathBuf {
    let dir = json.parent().unwrap_or(Path::new("."));
    let stem = json
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    dir.join(CACHE_DIR).join(format!("{stem}.bincode"))
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut w = [0u8; 8];
    w.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(w)
}

/// The cached value if `cache` was made from exactly `source` (its bytes).
fn read_cache<T: DeserializeOwned>(cache: &Path, source: &[u8]) -> Option<T> {
    let bytes = std::fs::read(cache).ok()?;
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return None;
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    let payload = &bytes[HEADER..];
    let fresh = version == VERSION
        && u64_at(&bytes, 12) == source.len() as u64
        && u64_at(&bytes, 20) == hash64(source)
        && u64_at(&bytes, 28) == payload.len() as u64
        && u64_at(&bytes, 36) == hash64(payload);
    if !fresh {
        return None;
    }
    let (value, used) =
        bincode::serde::decode_from_slice::<T, _>(payload, bincode::config::standard()).ok()?;
    (used == payload.len()).then_some(value)
}

/// Writes the cache of `value`, made from `source`, atomically.
fn write_cache<T: Serialize>(cache: &Path, source: &[u8], value: &T) -> Result<(), DataError> {
    let payload =
        bincode::serde::encode_to_vec(value, bincode::config::standard()).map_err(|e| {
            DataError::Format {
                path: cache.to_path_buf(),
                message: format!("cannot encode the cache: {e}"),
            }
        })?;
    let mut bytes = Vec::with_capacity(HEADER + payload.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&VERSION.to_le_bytes());
    for v in [
        source.len() as u64,
        hash64(source),
        payload.len() as u64,
        hash64(&payload),
    ] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    bytes.extend_from_slice(&payload);
    if let Some(dir) = cache.parent() {
        std::fs::create_dir_all(dir).map_err(|source| DataError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    crate::atomic::write_atomic(cache, &bytes)
}

/// Loads the set file `json` through its cache: `parse(bytes)` parses the JSON bytes when the
/// cache is missing or stale (its errors are returned as they are).
pub fn load<T, F>(json: &Path, parse: F) -> Result<(T, CacheOutcome), DataError>
where
    T: Serialize + DeserializeOwned,
    F: FnOnce(&[u8]) -> Result<T, DataError>,
{
    let source = std::fs::read(json).map_err(|source| DataError::Io {
        path: json.to_path_buf(),
        source,
    })?;
    let cache = cache_path(json);
    if let Some(value) = read_cache(&cache, &source) {
        return Ok((value, CacheOutcome::Hit));
    }
    let value = parse(&source)?;
    // Best effort: a failed cache write leaves the load as it is.
    let _ = write_cache(&cache, &source, &value);
    Ok((value, CacheOutcome::Miss))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_lines(b: &[u8]) -> Result<Vec<String>, DataError> {
        Ok(String::from_utf8_lossy(b)
            .lines()
            .map(String::from)
            .collect())
    }

    #[test]
    fn cache_hits_until_the_source_changes() -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let json = dir.path().join("sets.json");
        std::fs::write(&json, "a\nb\n")?;
        let ab = vec!["a".to_string(), "b".into()];
        assert_eq!(load(&json, parse_lines)?, (ab.clone(), CacheOutcome::Miss));
        assert!(cache_path(&json).is_file());
        let hit = load(&json, |_| panic!("the cache must answer"))?;
        assert_eq!(hit, (ab, CacheOutcome::Hit));
        // Same length, other content: stale.
        std::fs::write(&json, "a\nc\n")?;
        let (v, o) = load(&json, parse_lines)?;
        assert_eq!(
            (v, o),
            (vec!["a".to_string(), "c".into()], CacheOutcome::Miss)
        );
        // A corrupted cache is ignored and rewritten.
        let cache = cache_path(&json);
        let mut bytes = std::fs::read(&cache)?;
        let last = bytes.len() - 1;
        bytes[last] ^= 0x55;
        std::fs::write(&cache, &bytes)?;
        assert_eq!(load(&json, parse_lines)?.1, CacheOutcome::Miss);
        assert_eq!(load(&json, parse_lines)?.1, CacheOutcome::Hit);
        Ok(())
    }

    #[test]
    fn hash_sees_every_byte_and_the_length() {
        let base = vec![7u8; 37];
        let h = hash64(&base);
        for i in 0..base.len() {
            let mut b = base.clone();
            b[i] ^= 1;
            assert_ne!(hash64(&b), h, "byte {i}");
        }
        assert_ne!(hash64(&base[..36]), h);
        assert_ne!(hash64(&[0u8; 8]), hash64(&[0u8; 9]));
    }
}
