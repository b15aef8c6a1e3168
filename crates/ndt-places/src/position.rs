//! [`Position`] (UTM metres) and [`Timestamp`] (Unix microseconds).

/// A position on the map: UTM northing and easting, metres. Serialized as
/// `{"northing_m": .., "easting_m": ..}`; containers with older field names (`northing`,
/// `easting`) keep them in their own serde form.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Position {
    /// UTM northing, metres.
    #[serde(alias = "northing")]
    pub northing_m: f64,
    /// UTM easting, metres.
    #[serde(alias = "easting")]
    pub easting_m: f64,
}

impl Position {
    /// The position at `northing_m`, `easting_m`.
    pub const fn new(northing_m: f64, easting_m: f64) -> Self {
        Self {
            northing_m,
            easting_m,
        }
    }

    /// `[northing_m, easting_m]`, the row order of the official KD-trees.
    pub const fn to_array(self) -> [f64; 2] {
        [self.northing_m, self.easting_m]
    }

    /// Whether both coordinates are finite.
    pub fn is_finite(self) -> bool {
        self.northing_m.is_finite() && self.easting_m.is_finite()
    }
}

/// A point in time: microseconds since the Unix epoch (UTC), as the Oxford RobotCar file names
/// and CSVs write it. Serialized as the bare integer; displayed and parsed as one.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(transparent)]
pub struct Timestamp(i64);

impl Timestamp {
    /// The "unknown" timestamp of database rows that have none: 0.
    pub const UNKNOWN: Timestamp = Timestamp(0);

    /// The timestamp `us` microseconds after the Unix epoch.
    pub const fn from_micros(us: i64) -> Self {
        Timestamp(us)
    }

    /// Microseconds since the Unix epoch.
    pub const fn as_micros(self) -> i64 {
        self.0
    }

    /// Seconds since the Unix epoch (`us / 1e6`).
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 / 1e6
    }
}

impl From<i64> for Timestamp {
    fn from(us: i64) -> Self {
        Timestamp(us)
    }
}

impl std::fmt::Display for Timestamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl std::str::FromStr for Timestamp {
    type Err = std::num::ParseIntError;

    /// An integer count of microseconds (`"1400000000000000"`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        s.parse().map(Timestamp)
    }
}
