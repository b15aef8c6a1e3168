//! Sensors: the push-broom SICK LMS-151 (541 beams over 270 degrees in the scan plane, returns as
//! `(x, y, reflectance)` in the sensor frame) and a 32-beam spinning lidar (returns as KITTI-style
//! `(x, y, z, intensity)` in a forward-left-up sensor frame). Range noise, random and material
//! dropouts, minimum and maximum range; every beam's randomness comes from the scan's own stream.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::config::SensorConfig;
use crate::scene::{Prim, Scene};

/// Velodyne pose in the vehicle frame (roof, flipped to forward-left-up): `x y z roll pitch yaw`.
pub const VELODYNE_XYZRPY: [f64; 6] = [0.0, 0.0, -0.35, std::f64::consts::PI, 0.0, 0.0];

fn reflectance(albedo: f64, cos_inc: f64, range: f64, r: &mut ChaCha8Rng) -> f64 {
    let v = albedo
        * (0.25 + 0.75 * cos_inc)
        * (1.0 - 0.004 * range)
        * (1.0 + 0.05 * (r.random::<f64>() - 0.5));
    v.clamp(0.0, 1.0)
}

#[allow(clippy::too_many_arguments)]
fn beam(
    scene: &Scene,
    dynamic: &[Prim],
    world_from_sensor: &Isometry3<f64>,
    dir_sensor: Vector3<f64>,
    cfg: &SensorConfig,
    key: u64,
    noise: &Normal<f64>,
    r: &mut ChaCha8Rng,
) -> Option<(f64, f64)> {
    let o = world_from_sensor.translation.vector;
    let u = world_from_sensor.rotation * dir_sensor;
    let hit = scene.cast(
        &[o.x, o.y, o.z],
        &[u.x, u.y, u.z],
        cfg.max_range_m,
        key,
        dynamic,
    );
    // Draw the random numbers of every beam in a fixed order, hit or not.
    let (drop_u, noise_v) = (r.random::<f64>(), noise.sample(r));
    let hit = hit?;
    if drop_u < cfg.dropout + hit.material.dropout() {
        return None;
    }
    let range = hit.t + noise_v;
    if range < cfg.min_range_m || range >= cfg.max_range_m {
        return None;
    }
    Some((
        range,
        reflectance(hit.material.albedo(), hit.cos_incidence, range, r),
    ))
}

fn normal(sd: f64) -> Normal<f64> {
    Normal::new(0.0, sd.max(0.0)).unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("zero normal"))
}

/// One LMS-151 scan: the valid returns as `[x, y, reflectance]` in the scan plane (sensor frame).
pub fn lms_scan(
    scene: &Scene,
    dynamic: &[Prim],
    world_from_sensor: &Isometry3<f64>,
    cfg: &SensorConfig,
    key: u64,
    r: &mut ChaCha8Rng,
) -> Vec<[f64; 3]> {
    let noise = normal(cfg.range_noise_m);
    let fov = cfg.lms_fov_deg.to_radians();
    let n = cfg.lms_beams;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let a = -fov / 2.0 + fov * i as f64 / (n - 1) as f64;
        let d = Vector3::new(a.cos(), a.sin(), 0.0);
        if let Some((range, refl)) = beam(
            scene,
            dynamic,
            world_from_sensor,
            d,
            cfg,
            key ^ ((i as u64) << 40),
            &noise,
            r,
        ) {
            out.push([range * a.cos(), range * a.sin(), refl]);
        }
    }
    out
}

/// One spinning-lidar revolution: returns `[x, y, z, intensity]` (sensor frame, forward-left-up).
pub fn velodyne_scan(
    scene: &Scene,
    dynamic: &[Prim],
    world_from_sensor: &Isometry3<f64>,
    cfg: &SensorConfig,
    key: u64,
    r: &mut ChaCha8Rng,
) -> Vec<[f32; 4]> {
    let noise = normal(cfg.range_noise_m);
    let (lo, hi) = ((-30.67f64).to_radians(), 10.67f64.to_radians());
    let nb = cfg.velodyne_beams;
    let na = cfg.velodyne_azimuths;
    let mut out = Vec::with_capacity(nb * na / 2);
    for ai in 0..na {
        let az = std::f64::consts::TAU * ai as f64 / na as f64;
        for bi in 0..nb {
            let el = lo + (hi - lo) * bi as f64 / (nb - 1) as f64;
            let d = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let k = key ^ (((ai * nb + bi) as u64) << 32);
            if let Some((range, refl)) =
                beam(scene, dynamic, world_from_sensor, d, cfg, k, &noise, r)
            {
                let p: Point3<f64> = Point3::from(d * range);
                out.push([p.x as f32, p.y as f32, p.z as f32, refl as f32]);
            }
        }
    }
    out
}
