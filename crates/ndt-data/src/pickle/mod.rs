//! A small Python pickle reader and writer: enough of the pickle VM (protocols 0-5) to read the
//! benchmark's pickles (dicts, lists, tuples, ints, floats, strings, bytes, `numpy.float64` and
//! `numpy.int64` scalars) into a [`Value`] tree, and to write plain Python values that Python's
//! `pickle.load` reads back.
//!
//! Objects the reader does not know (other `REDUCE`/`NEWOBJ`/`BUILD` results) are kept as
//! [`Value::Object`] so a caller can inspect them; nothing is ever executed.

mod read;
mod value;
mod write;

pub use read::{parse, read};
pub use value::Value;
pub(crate) use write::Encoder;
pub use write::{to_bytes, write};
