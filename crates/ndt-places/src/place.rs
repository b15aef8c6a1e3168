//! [`Place`]: a benchmark submap and where it is.

use crate::Position;

/// One submap and where it is (its centroid).
///
/// Serialized as `{"file": .., "northing": .., "easting": ..}`, the form of the set files written
/// before [`Position`] existed (`northing_m` / `easting_m` are accepted too).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(from = "PlaceRepr", into = "PlaceRepr")]
pub struct Place {
    /// Path of the submap relative to the benchmark root, as the pickles' `"query"` field.
    pub file: String,
    /// UTM position of the submap centroid.
    pub position: Position,
}

impl Place {
    /// The place of `file` at `position`.
    pub fn new(file: impl Into<String>, position: Position) -> Self {
        Self {
            file: file.into(),
            position,
        }
    }
}

/// The stable serde form of [`Place`].
#[derive(serde::Serialize, serde::Deserialize)]
struct PlaceRepr {
    file: String,
    #[serde(alias = "northing_m")]
    northing: f64,
    #[serde(alias = "easting_m")]
    easting: f64,
}

impl From<PlaceRepr> for Place {
    fn from(r: PlaceRepr) -> Self {
        Place::new(r.file, Position::new(r.northing, r.easting))
    }
}

impl From<Place> for PlaceRepr {
    fn from(p: Place) -> Self {
        PlaceRepr {
            file: p.file,
            northing: p.position.northing_m,
            easting: p.position.easting_m,
        }
    }
}
