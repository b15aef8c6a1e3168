//! The command-line spellings of the prepare options ([`FromStr`] for [`CellsMode`],
//! [`CellCountPolicy`] and [`RunSelection`]), so every tool parses them the same way. Errors
//! list the accepted spellings.

use std::str::FromStr;

use super::{CellCountPolicy, CellsMode, POINTNETVLAD_EVAL_RUN_NAMES, RunSelection};

impl FromStr for CellsMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "official" => Ok(CellsMode::Official),
            "dense" => Ok(CellsMode::Dense),
            "benchmark" => Ok(CellsMode::Benchmark),
            _ => Err(format!("{s:?}: expected official, dense or benchmark")),
        }
    }
}

impl FromStr for CellCountPolicy {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "error" => Ok(CellCountPolicy::Error),
            "skip" => Ok(CellCountPolicy::Skip),
            "keep" => Ok(CellCountPolicy::Keep),
            _ => Err(format!("{s:?}: expected error, skip or keep")),
        }
    }
}

/// `all`, `all-but-last`, `pointnetvlad` (the 23 official indices), `pointnetvlad-names` (the
/// same 23 runs by name), `ndt` (22), `idx:5,6,7` (0-based into the sorted folders) or
/// comma-separated folder names.
impl FromStr for RunSelection {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s.is_empty() {
            return Err("an empty run list: give all, pointnetvlad, ndt, idx:... or names".into());
        }
        Ok(match s {
            "all" => RunSelection::All,
            "all-but-last" => RunSelection::AllButLast,
            "pointnetvlad" => RunSelection::PointNetVlad23,
            "ndt" => RunSelection::Ndt22,
            "pointnetvlad-names" => RunSelection::Names(
                POINTNETVLAD_EVAL_RUN_NAMES
                    .iter()
                    .map(|s| s.to_string())
                    .collect(),
            ),
            _ => match s.strip_prefix("idx:") {
                Some(list) => RunSelection::Indices(
                    list.split(',')
                        .map(|i| {
                            i.trim()
                                .parse::<usize>()
                                .map_err(|_| format!("{i:?} is not a run index"))
                        })
                        .collect::<Result<_, _>>()?,
                ),
                None => {
                    let names: Vec<String> = s.split(',').map(|n| n.trim().to_string()).collect();
                    if names.iter().any(String::is_empty) {
                        return Err(format!("{s:?}: an empty run name in the list"));
                    }
                    RunSelection::Names(names)
                }
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_spelling_parses_to_its_variant() {
        assert_eq!("official".parse(), Ok(CellsMode::Official));
        assert_eq!("dense".parse(), Ok(CellsMode::Dense));
        assert_eq!("benchmark".parse(), Ok(CellsMode::Benchmark));
        assert!("Dense".parse::<CellsMode>().is_err());
        assert_eq!("error".parse(), Ok(CellCountPolicy::Error));
        assert_eq!("skip".parse(), Ok(CellCountPolicy::Skip));
        assert_eq!("keep".parse(), Ok(CellCountPolicy::Keep));
        assert!("drop".parse::<CellCountPolicy>().is_err());
        assert_eq!("all".parse(), Ok(RunSelection::All));
        assert_eq!("all-but-last".parse(), Ok(RunSelection::AllButLast));
        assert_eq!("pointnetvlad".parse(), Ok(RunSelection::PointNetVlad23));
        assert_eq!("ndt".parse(), Ok(RunSelection::Ndt22));
        assert_eq!(
            "idx:5, 6,7".parse(),
            Ok(RunSelection::Indices(vec![5, 6, 7]))
        );
        assert_eq!(
            "a, b".parse(),
            Ok(RunSelection::Names(vec!["a".into(), "b".into()]))
        );
        match "pointnetvlad-names".parse::<RunSelection>() {
            Ok(RunSelection::Names(n)) => assert_eq!(n.len(), 23),
            other => panic!("{other:?}"),
        }
        let err = "idx:1,x".parse::<RunSelection>().unwrap_err();
        assert!(err.contains("\"x\" is not a run index"), "{err}");
        assert!("a,,b".parse::<RunSelection>().is_err());
        assert!("".parse::<RunSelection>().is_err());
    }
}
