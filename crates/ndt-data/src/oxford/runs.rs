//! Run selection: which run folders of `benchmark_datasets/oxford/` take part, by name or by the
//! official index lists.
//!
//! The two official evaluation lists index the SORTED folder list and differ in their base:
//! - PointNetVLAD `generate_test_sets.py` writes `index_list = [5, 6, 7, 9, ..., 39, 43, 44]` and uses
//!   it as `all_folders[index]`, i.e. as 0-based indices: [`POINTNETVLAD_EVAL_RUNS_0BASED`] is that
//!   list unchanged. Applied to the 45 sorted benchmark folders ([`OXFORD_BENCHMARK_RUNS`]) it gives
//!   exactly the 23 names of [`POINTNETVLAD_EVAL_RUN_NAMES`] (checked by a test).
//! - NDT-Transformer `generate_test_sets.py` writes the same list without 39 and uses
//!   `all_folders[index - 1]`, i.e. as 1-based indices: [`NDT_EVAL_RUNS_0BASED`] is that list minus 1.
//!   (Its folder listing may have held other entries; we apply its indices to ours as written.)

use std::path::Path;

use crate::DataError;

/// The 45 run folders of the PointNetVLAD `benchmark_datasets/oxford/`, sorted (as printed by a
/// third-party copy of `generate_training_tuples_baseline.py`).
pub const OXFORD_BENCHMARK_RUNS: [&str; 45] = [
    "2014-05-19-13-20-57",
    "2014-06-26-09-31-18",
    "2014-06-26-09-53-12",
    "2014-07-14-14-49-50",
    "2014-07-14-15-16-36",
    "2014-11-14-16-34-33",
    "2014-11-18-13-20-12",
    "2014-12-02-15-30-08",
    "2014-12-05-15-42-07",
    "2014-12-09-13-21-02",
    "2014-12-10-18-10-50",
    "2014-12-12-10-45-15",
    "2014-12-16-09-14-09",
    "2014-12-16-18-44-24",
    "2015-02-03-08-45-10",
    "2015-02-10-11-58-05",
    "2015-02-13-09-16-26",
    "2015-02-17-14-42-12",
    "2015-03-10-14-18-10",
    "2015-03-17-11-08-44",
    "2015-04-17-09-06-25",
    "2015-04-24-08-15-07",
    "2015-05-19-14-06-38",
    "2015-05-22-11-14-30",
    "2015-06-09-15-06-29",
    "2015-06-12-08-52-55",
    "2015-06-26-08-09-43",
    "2015-07-03-15-23-28",
    "2015-07-08-13-37-17",
    "2015-07-10-10-01-59",
    "2015-07-14-16-17-39",
    "2015-08-12-15-04-18",
    "2015-08-13-16-02-58",
    "2015-08-14-14-54-57",
    "2015-08-17-10-26-38",
    "2015-08-17-10-42-18",
    "2015-08-17-13-30-19",
    "2015-08-20-12-00-47",
    "2015-08-28-09-50-22",
    "2015-10-30-13-52-14",
    "2015-11-10-10-32-52",
    "2015-11-10-11-55-47",
    "2015-11-10-14-15-57",
    "2015-11-12-11-22-05",
    "2015-11-13-10-28-08",
];

/// PointNetVLAD's 23 evaluation runs as 0-based indices into the sorted folder list (its code's
/// `all_folders[index]`; oxford.md section 2 prints the same numbers).
pub const POINTNETVLAD_EVAL_RUNS_0BASED: [usize; 23] = [
    5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 22, 24, 31, 32, 33, 38, 39, 43, 44,
];

/// NDT-Transformer's 22 evaluation runs as 0-based indices: its code's list
/// `[5, 6, 7, 9, ..., 38, 43, 44]` (39 missing) used as `all_folders[index - 1]`, minus 1.
pub const NDT_EVAL_RUNS_0BASED: [usize; 22] = [
    4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 21, 23, 30, 31, 32, 37, 42, 43,
];

/// The 23 PointNetVLAD test runs by name (a third-party list; equal to
/// [`POINTNETVLAD_EVAL_RUNS_0BASED`] applied to [`OXFORD_BENCHMARK_RUNS`]).
pub const POINTNETVLAD_EVAL_RUN_NAMES: [&str; 23] = [
    "2014-11-14-16-34-33",
    "2014-11-18-13-20-12",
    "2014-12-02-15-30-08",
    "2014-12-09-13-21-02",
    "2014-12-10-18-10-50",
    "2014-12-12-10-45-15",
    "2014-12-16-09-14-09",
    "2014-12-16-18-44-24",
    "2015-02-03-08-45-10",
    "2015-02-10-11-58-05",
    "2015-02-13-09-16-26",
    "2015-02-17-14-42-12",
    "2015-03-10-14-18-10",
    "2015-03-17-11-08-44",
    "2015-05-19-14-06-38",
    "2015-06-09-15-06-29",
    "2015-08-12-15-04-18",
    "2015-08-13-16-02-58",
    "2015-08-14-14-54-57",
    "2015-08-28-09-50-22",
    "2015-10-30-13-52-14",
    "2015-11-12-11-22-05",
    "2015-11-13-10-28-08",
];

/// Which runs of the sorted folder list take part in a set.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunSelection {
    /// Every run folder.
    All,
    /// Every run folder except the last one: PointNetVLAD's training quirk
    /// `range(len(all_folders) - 1)`.
    AllButLast,
    /// Runs by folder name (each must exist), in sorted order.
    Names(Vec<String>),
    /// 0-based indices into the sorted folder list (each must be in range), in the given order.
    Indices(Vec<usize>),
    /// [`POINTNETVLAD_EVAL_RUNS_0BASED`]; only on the 45 official folders
    /// ([`OXFORD_BENCHMARK_RUNS`]), where indices are meaningful (else an error).
    PointNetVlad23,
    /// [`NDT_EVAL_RUNS_0BASED`]; only on the 45 official folders, as `PointNetVlad23`.
    Ndt22,
}

impl RunSelection {
    /// Applies the selection to the sorted folder list `all_runs`; `root` names the dataset in
    /// errors. The result keeps the order of `all_runs` for names, of the list for indices.
    pub fn select(&self, root: &Path, all_runs: &[String]) -> Result<Vec<String>, DataError> {
        let by_index = |indices: &[usize]| {
            indices
                .iter()
                .map(|&i| {
                    all_runs.get(i).cloned().ok_or_else(|| DataError::Dataset {
                        path: root.to_path_buf(),
                        message: format!(
                            "run index {i} (0-based) is out of range: the dataset has {} runs",
                            all_runs.len()
                        ),
                    })
                })
                .collect::<Result<Vec<_>, _>>()
        };
        match self {
            Self::All => Ok(all_runs.to_vec()),
            Self::AllButLast => Ok(all_runs[..all_runs.len().saturating_sub(1)].to_vec()),
            Self::Names(names) => {
                if let Some(missing) = names.iter().find(|n| !all_runs.contains(n)) {
                    return Err(DataError::Dataset {
                        path: root.to_path_buf(),
                        message: format!("run {missing:?} is not in the dataset"),
                    });
                }
                Ok(all_runs
                    .iter()
                    .filter(|r| names.contains(r))
                    .cloned()
                    .collect())
            }
            Self::Indices(indices) => by_index(indices),
            Self::PointNetVlad23 | Self::Ndt22 if all_runs != OXFORD_BENCHMARK_RUNS => {
                Err(DataError::Dataset {
                    path: root.to_path_buf(),
                    message: format!(
                        "the official run index lists (the default evaluation runs) refer to the \
                         45 official run folders, but this dataset has {} other ones: select the \
                         runs by name or by index (`--runs all`, `--runs idx:0,1` or `--runs \
                         NAME,NAME` on the command line)",
                        all_runs.len()
                    ),
                })
            }
            Self::PointNetVlad23 => by_index(&POINTNETVLAD_EVAL_RUNS_0BASED),
            Self::Ndt22 => by_index(&NDT_EVAL_RUNS_0BASED),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all() -> Vec<String> {
        OXFORD_BENCHMARK_RUNS
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    #[test]
    fn pointnetvlad_indices_are_the_23_named_runs() -> Result<(), DataError> {
        let runs = RunSelection::PointNetVlad23.select(Path::new("root"), &all())?;
        assert_eq!(runs, POINTNETVLAD_EVAL_RUN_NAMES.to_vec());
        let mut sorted = OXFORD_BENCHMARK_RUNS.to_vec();
        sorted.sort();
        assert_eq!(sorted, OXFORD_BENCHMARK_RUNS.to_vec());
        Ok(())
    }

    #[test]
    fn ndt_list_is_one_based_without_39() -> Result<(), DataError> {
        let runs = RunSelection::Ndt22.select(Path::new("root"), &all())?;
        assert_eq!(runs.len(), 22);
        assert_eq!(runs[0], "2014-07-14-15-16-36");
        let one_based: Vec<usize> = NDT_EVAL_RUNS_0BASED.iter().map(|i| i + 1).collect();
        let expected: Vec<usize> = POINTNETVLAD_EVAL_RUNS_0BASED
            .iter()
            .copied()
            .filter(|&i| i != 39)
            .collect();
        assert_eq!(one_based, expected);
        Ok(())
    }

    #[test]
    fn names_and_bad_selections() -> Result<(), DataError> {
        let root = Path::new("root");
        let runs = vec!["a".to_string(), "b".to_string(), "c".to_string()];
        let names = RunSelection::Names(vec!["c".into(), "a".into()]);
        assert_eq!(names.select(root, &runs)?, vec!["a", "c"]);
        assert_eq!(
            RunSelection::AllButLast.select(root, &runs)?,
            vec!["a", "b"]
        );
        assert!(
            RunSelection::Names(vec!["x".into()])
                .select(root, &runs)
                .is_err()
        );
        let err = RunSelection::Indices(vec![3]).select(root, &runs);
        assert!(err.is_err_and(|e| e.to_string().contains("index 3")));
        Ok(())
    }
}
