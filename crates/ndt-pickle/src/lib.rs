//! `ndt-pickle`: a small Python pickle reader and writer, used by `ndt-data` for the benchmark
//! pickles and by `ndt-net` to check a `.pth.tar` checkpoint before candle reads it. Enough of
//! the pickle VM (protocols 0-5) to read the benchmark's pickles (dicts, lists, tuples, ints,
//! floats, strings, bytes, `numpy.float64` and `numpy.int64` scalars) and `torch.save`'s
//! persistent ids into a [`Value`] tree, and to write plain Python values that Python's
//! `pickle.load` reads back.
//!
//! Limits: a pickle is read whole into memory; its decoded tree may hold at most
//! [`expansion_limit`] bytes ([`EXPANSION_PER_BYTE`] per byte of file plus [`EXPANSION_FLOOR`]),
//! which refuses "pickle bombs" of shared objects; nesting is limited to [`MAX_DEPTH`] levels.
//!
//! Objects the reader does not know (other `REDUCE`/`NEWOBJ`/`BUILD` results) are kept as
//! [`Value::Object`] so a caller can inspect them; nothing is ever executed.

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

mod error;
mod read;
mod value;
mod write;

pub use error::PickleError;
pub use read::{
    EXPANSION_FLOOR, EXPANSION_PER_BYTE, MAX_DEPTH, PERSISTENT_LOAD, expansion_limit, parse, read,
};
pub use value::Value;
pub use write::{Encoder, to_bytes, write};

/// Whether a file that starts with `head` is a pickle (any protocol 0-5) rather than JSON.
///
/// Protocols 2-5 start with the `PROTO` byte 0x80, protocols 0 and 1 with an opcode such as `(`,
/// `]` or `}`. JSON starts (after whitespace and a UTF-8 BOM) with `{` or `[`, which are no pickle
/// opcodes. Anything else is taken as a pickle, so that its reader names what is wrong.
pub fn looks_like_pickle(head: &[u8]) -> bool {
    let head = head.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(head);
    match head.iter().find(|b| !b.is_ascii_whitespace()) {
        Some(b'{' | b'[') => false,
        Some(_) => true,
        None => head.is_empty(),
    }
}
