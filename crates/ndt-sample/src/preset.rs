//! [`SamplerPreset`]: the named base configurations (`paper`, `pointnetvlad`) that command lines
//! choose with `--preset`, parsed here (`FromStr`, and `clap::ValueEnum` with the `clap` feature)
//! so that every front end spells them the same way.

use std::fmt;
use std::str::FromStr;

use crate::{SampleError, SamplerConfig};

/// A named base [`SamplerConfig`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum SamplerPreset {
    /// The paper: k = 2000, r = 0.8 m (dense submaps in metres).
    #[default]
    Paper,
    /// PointNetVLAD benchmark clouds (normalised to [-1, 1], 4096 points).
    Pointnetvlad,
}

impl SamplerPreset {
    /// Every preset, in CLI order.
    pub const ALL: [Self; 2] = [Self::Paper, Self::Pointnetvlad];

    /// The spelling on a command line and in configs: `paper`, `pointnetvlad`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Pointnetvlad => "pointnetvlad",
        }
    }

    /// The configuration: [`SamplerConfig::paper`] or [`SamplerConfig::pointnetvlad`].
    pub fn config(self) -> SamplerConfig {
        match self {
            Self::Paper => SamplerConfig::paper(),
            Self::Pointnetvlad => SamplerConfig::pointnetvlad(),
        }
    }
}

impl fmt::Display for SamplerPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SamplerPreset {
    type Err = SampleError;

    /// `paper` or `pointnetvlad` (exact, lower case, as `--preset` takes them).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| SampleError::UnknownPreset {
                given: s.to_owned(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_cli_spellings_and_round_trips() -> Result<(), SampleError> {
        assert_eq!("paper".parse::<SamplerPreset>()?, SamplerPreset::Paper);
        assert_eq!(
            "pointnetvlad".parse::<SamplerPreset>()?,
            SamplerPreset::Pointnetvlad
        );
        for p in SamplerPreset::ALL {
            assert_eq!(p.to_string().parse::<SamplerPreset>()?, p);
        }
        Ok(())
    }

    #[test]
    fn rejects_unknown_names_and_names_them() {
        for bad in ["", "Paper", "pnv", "paper "] {
            let err = bad.parse::<SamplerPreset>().err().map(|e| e.to_string());
            let msg = err.unwrap_or_default();
            assert!(msg.contains(&format!("{bad:?}")), "{msg}");
            assert!(msg.contains("paper, pointnetvlad"), "{msg}");
        }
    }

    #[test]
    fn configs_are_the_named_constructors() {
        assert_eq!(SamplerPreset::Paper.config(), SamplerConfig::paper());
        assert_eq!(
            SamplerPreset::Pointnetvlad.config(),
            SamplerConfig::pointnetvlad()
        );
        assert_eq!(SamplerPreset::default(), SamplerPreset::Paper);
    }
}
