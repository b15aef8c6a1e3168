//! Raw Oxford RobotCar runs to dense submaps in metres (oxford.md section 6): scans, INS poses,
//! extrinsics, pose interpolation, ground removal, submaps in the benchmark layout.

mod extrinsics;
mod ins;
mod lms;
mod se3;
mod submaps;

pub use extrinsics::{Extrinsics, read_extrinsics_file};
pub use ins::read_ins_csv;
pub use lms::{ScanStamp, read_scan, read_timestamps};
pub use se3::{StampedPose, interpolate_pose, pose_from_components};
pub use submaps::{DenseSubmap, DenseSubmapConfig, RawRun, list_raw_runs, write_dense_layout};
