//! The INS: true INS poses from the vehicle motion, plus slow drift (a few sinusoids per axis with
//! periods of minutes) and white noise, sampled at the INS rate; and the interpolation that
//! consumers of `gps/ins.csv` apply (linear position, SLERP rotation, real-valued fractions).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::city::Polyline;
use crate::config::SynthConfig;
use crate::rng::{self, Domain};
use crate::runs::{Motion, RunPlan};

/// `SE3(x, y, z, roll, pitch, yaw)` with `R = Rz(yaw) Ry(pitch) Rx(roll)` (oxford.md section 6).
pub fn se3(xyzrpy: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyzrpy[0], xyzrpy[1], xyzrpy[2]),
        UnitQuaternion::from_euler_angles(xyzrpy[3], xyzrpy[4], xyzrpy[5]),
    )
}

/// Oxford `ins.txt` extrinsics (INS pose in the vehicle frame).
pub const INS_XYZRPY: [f64; 6] = [-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050];
/// Oxford `lms_rear.txt` extrinsics (written for completeness; not simulated).
pub const LMS_REAR_XYZRPY: [f64; 6] = [-2.5850, 0.2852, 1.0885, -2.8405, -1.5090, -0.3614];

/// One INS sample: UNIX microseconds, pose `world_from_ins` (local NED) and NED velocity.
#[derive(Debug, Clone, Copy)]
pub struct InsSample {
    /// UNIX microseconds.
    pub t_us: i64,
    /// `world_from_ins`, local NED frame.
    pub pose: Isometry3<f64>,
    /// Velocity north, east, down, metres per second.
    pub velocity_ned: [f64; 3],
}

struct Drift {
    terms: Vec<[f64; 3]>, // per axis (n, e, d, roll, pitch, yaw): amplitude, period, phase; 3 terms each
}

impl Drift {
    fn new(cfg: &SynthConfig, run: usize) -> Self {
        let mut r = rng::stream(cfg.seed, Domain::Ins, run as u64, 0);
        let ic = &cfg.ins;
        let amps = [
            ic.drift_m,
            ic.drift_m,
            ic.drift_down_m,
            0.05f64.to_radians(),
            0.05f64.to_radians(),
            ic.drift_yaw_deg.to_radians(),
        ];
        let mut terms = Vec::new();
        for a in amps {
            for k in 0..3 {
                terms.push([
                    a * r.random_range(0.3..1.0) / (k + 1) as f64,
                    r.random_range(120.0..600.0) / (k + 1) as f64,
                    r.random_range(0.0..std::f64::consts::TAU),
                ]);
            }
        }
        Self { terms }
    }
    fn at(&self, t_s: f64) -> [f64; 6] {
        let mut out = [0.0; 6];
        for (i, t) in self.terms.iter().enumerate() {
            out[i / 3] += t[0] * (t_s / t[1] * std::f64::consts::TAU + t[2]).sin();
        }
        out
    }
}

/// The noisy INS samples of a run covering `[0, duration]` seconds (plus one sample either side).
pub fn ins_samples(
    cfg: &SynthConfig,
    plan: &RunPlan,
    motion: &Motion,
    route: &Polyline,
) -> Vec<InsSample> {
    let dt = 1.0 / cfg.ins.rate_hz;
    let ins_in_vehicle = se3(&INS_XYZRPY);
    let drift = Drift::new(cfg, plan.index);
    let white_p = Normal::new(0.0, cfg.ins.white_m.max(0.0))
        .unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("zero normal"));
    let white_a = Normal::new(0.0, cfg.ins.white_deg.max(0.0).to_radians())
        .unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("zero normal"));
    let mut r = rng::stream(cfg.seed, Domain::Ins, plan.index as u64, 1);
    let n = (motion.duration_s() / dt).ceil() as i64 + 2;
    let offset_s = 0.007;
    let true_at = |t: f64| motion.vehicle_pose(route, t) * ins_in_vehicle;
    (-1..n)
        .map(|k| {
            let t = k as f64 * dt + offset_s;
            let truth = true_at(t);
            let e = drift.at(t);
            let (roll, pitch, yaw) = truth.rotation.euler_angles();
            let tr = truth.translation.vector;
            let pose = Isometry3::from_parts(
                Translation3::new(
                    tr.x + e[0] + white_p.sample(&mut r),
                    tr.y + e[1] + white_p.sample(&mut r),
                    tr.z + e[2] + white_p.sample(&mut r),
                ),
                UnitQuaternion::from_euler_angles(
                    roll + e[3] + white_a.sample(&mut r),
                    pitch + e[4] + white_a.sample(&mut r),
                    yaw + e[5] + white_a.sample(&mut r),
                ),
            );
            let a = true_at(t - 0.01).translation.vector;
            let b = true_at(t + 0.01).translation.vector;
            let v: Vector3<f64> = (b - a) / 0.02;
            InsSample {
                t_us: plan.start_us + (t * 1e6).round() as i64,
                pose,
                velocity_ned: [v.x, v.y, v.z],
            }
        })
        .collect()
}

/// Interpolates `world_from_ins` at `t_us` (linear position, SLERP rotation; clamped at the ends).
pub fn interpolate(samples: &[InsSample], t_us: i64) -> Isometry3<f64> {
    let k = samples.partition_point(|s| s.t_us <= t_us);
    if k == 0 {
        return samples[0].pose;
    }
    if k >= samples.len() {
        return samples[samples.len() - 1].pose;
    }
    let (a, b) = (&samples[k - 1], &samples[k]);
    let f = (t_us - a.t_us) as f64 / (b.t_us - a.t_us).max(1) as f64;
    let ta = a.pose.translation.vector;
    let tb = b.pose.translation.vector;
    let rot = a
        .pose
        .rotation
        .try_slerp(&b.pose.rotation, f, 1e-12)
        .unwrap_or(a.pose.rotation);
    Isometry3::from_parts(Translation3::from(ta + (tb - ta) * f), rot)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn se3_matches_oxford_convention() {
        let t = se3(&[1.0, 2.0, 3.0, 0.1, -0.2, 0.3]);
        let r = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3)
            * nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), -0.2)
            * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 0.1);
        assert!((t.rotation.to_rotation_matrix().matrix() - r.matrix()).norm() < 1e-12);
        let (roll, pitch, yaw) = t.rotation.euler_angles();
        assert!(
            (roll - 0.1).abs() < 1e-12 && (pitch + 0.2).abs() < 1e-12 && (yaw - 0.3).abs() < 1e-12
        );
    }

    #[test]
    fn interpolation_is_linear_between_samples() {
        let mk = |t_us, x| InsSample {
            t_us,
            pose: se3(&[x, 0.0, 0.0, 0.0, 0.0, 0.0]),
            velocity_ned: [0.0; 3],
        };
        let s = [mk(0, 0.0), mk(100, 1.0)];
        assert!((interpolate(&s, 25).translation.x - 0.25).abs() < 1e-12);
        assert!((interpolate(&s, 200).translation.x - 1.0).abs() < 1e-12);
    }
}
