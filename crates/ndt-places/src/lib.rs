//! `ndt-places`: the plain place types every layer shares.
//!
//! One position type ([`Position`]: UTM northing and easting in metres), one timestamp type
//! ([`Timestamp`]: microseconds since the Unix epoch, as the Oxford file names), a benchmark
//! [`Place`] (a submap file and its position) and the evaluation sets the benchmark protocol
//! scores ([`EvalSets`], [`EvalQuery`]), with their versioned JSON files ([`json`]), and the one
//! reader of CSV tables of places ([`CsvTable`], the `csv` crate). Dataset
//! readers (`ndt-data`), descriptor databases (`ndt-index`) and the protocol (`ndt-eval`) all
//! speak these types, so none of them needs another's code.
//!
//! No dataset code and no maths live here: the types, their serde forms (stable: files written
//! before this crate existed read unchanged) and the set files.
//!
//! ```
//! use ndt_places::{Place, Position, Timestamp};
//! let place = Place::new("oxford/run/pointcloud_20m/1400000000000000.bin",
//!     Position::new(5_735_712.8, 620_084.5));
//! assert_eq!(place.position.northing_m, 5_735_712.8);
//! assert_eq!(Timestamp::from_micros(1_400_000_000_000_000).to_string(), "1400000000000000");
//! ```

mod error;
mod eval_sets;
pub mod json;
mod place;
mod position;
mod table;

pub use error::PlacesError;
pub use eval_sets::{EvalQuery, EvalSets};
pub use place::Place;
pub use position::{Position, Timestamp};
pub use table::{Column, CsvRow, CsvTable, MAX_ABS_COORDINATE_M};
