//! Poses from RobotCar components `x y z roll pitch yaw` (R = Rz(yaw) Ry(pitch) Rx(roll)) and
//! their interpolation in time (linear position, SLERP rotation, real-valued fractions).

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// The pose `SE3(x, y, z, roll, pitch, yaw)` of the RobotCar SDK: rotation
/// `Rz(yaw) Ry(pitch) Rx(roll)` (radians), then translation.
pub fn pose_from_components(c: &[f64; 6]) -> Isometry3<f64> {
    // nalgebra applies roll, then pitch, then yaw: R = Rz(yaw) * Ry(pitch) * Rx(roll).
    Isometry3::from_parts(
        Translation3::new(c[0], c[1], c[2]),
        UnitQuaternion::from_euler_angles(c[3], c[4], c[5]),
    )
}

/// A timestamped pose of a sensor in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    /// UNIX microseconds.
    pub timestamp: i64,
    /// The pose.
    pub world_from_sensor: Isometry3<f64>,
}

/// The pose at `timestamp_us` interpolated between the two samples around it (`poses` sorted by
/// time): linear in position, SLERP in rotation, with the real fraction
/// `(t - t0) / (t1 - t0)` (the Python SDK divides integers here). `None` outside the samples.
pub fn interpolate_pose(poses: &[StampedPose], timestamp_us: i64) -> Option<Isometry3<f64>> {
    let first = poses.first()?;
    let last = poses.last()?;
    if timestamp_us < first.timestamp || timestamp_us > last.timestamp {
        return None;
    }
    // First sample strictly after t; the bracket is [i - 1, i].
    let i = poses.partition_point(|p| p.timestamp <= timestamp_us);
    if i == poses.len() {
        return Some(last.world_from_sensor);
    }
    let (a, b) = (&poses[i - 1], &poses[i]);
    let span = (b.timestamp - a.timestamp) as f64;
    let frac = if span > 0.0 {
        (timestamp_us - a.timestamp) as f64 / span
    } else {
        0.0
    };
    let ta = a.world_from_sensor.translation.vector;
    let tb = b.world_from_sensor.translation.vector;
    let rotation = a
        .world_from_sensor
        .rotation
        .slerp(&b.world_from_sensor.rotation, frac);
    Some(Isometry3::from_parts(
        Translation3::from(ta + (tb - ta) * frac),
        rotation,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector3};

    fn rx(a: f64) -> Matrix3<f64> {
        Matrix3::new(1.0, 0.0, 0.0, 0.0, a.cos(), -a.sin(), 0.0, a.sin(), a.cos())
    }
    fn ry(a: f64) -> Matrix3<f64> {
        Matrix3::new(a.cos(), 0.0, a.sin(), 0.0, 1.0, 0.0, -a.sin(), 0.0, a.cos())
    }
    fn rz(a: f64) -> Matrix3<f64> {
        Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn rotation_order_is_zyx() {
        let c = [1.7589, 0.2268, 1.0411, -0.0437, -1.4572, 0.0356];
        let pose = pose_from_components(&c);
        let expected = rz(c[5]) * ry(c[4]) * rx(c[3]);
        let got = pose.rotation.to_rotation_matrix().into_inner();
        assert!((got - expected).abs().max() < 1e-12, "{got} vs {expected}");
        assert_eq!(pose.translation.vector, Vector3::new(c[0], c[1], c[2]));
    }

    #[test]
    fn interpolation_uses_real_fractions() {
        let a = StampedPose {
            timestamp: 0,
            world_from_sensor: pose_from_components(&[0.0; 6]),
        };
        let b = StampedPose {
            timestamp: 3,
            world_from_sensor: pose_from_components(&[3.0, 6.0, 0.0, 0.0, 0.0, 0.9]),
        };
        let p = interpolate_pose(&[a, b], 1).map(|p| (p.translation.vector, p.rotation.angle()));
        let (t, yaw) = p.unwrap_or_default();
        assert!((t - Vector3::new(1.0, 2.0, 0.0)).norm() < 1e-12, "{t}");
        assert!((yaw - 0.3).abs() < 1e-12, "{yaw}");
        assert!(interpolate_pose(&[a, b], 4).is_none());
        assert!(interpolate_pose(&[a, b], -1).is_none());
        assert!(interpolate_pose(&[a, b], 3).is_some());
    }
}
