//! Shared fixtures of the criterion benchmarks: deterministic, realistic inputs.
//!
//! Every generator is seeded (ChaCha8) and uses only its own arithmetic (Box-Muller normals), so a
//! seed gives the same cloud on every machine and rand_distr version.

use ndt_core::Cloud;
use ndt_core::nalgebra::{self, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Standard normal by Box-Muller.
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// Appends `n` points on a building facade in the plane `y = y0` facing `facing` (+1 or -1):
/// a wall over `x in [x0, x1]`, `z in [0, height]`, with windows recessed by 0.25 m, window sills
/// and balconies sticking out by 0.4-1.2 m every other floor.
fn facade(
    rng: &mut ChaCha8Rng,
    out: &mut Vec<Point3<f64>>,
    n: usize,
    (x0, x1): (f64, f64),
    y0: f64,
    facing: f64,
    height: f64,
) {
    let floor_h = 3.0;
    let bay_w = 2.5;
    for _ in 0..n {
        let x = uniform(rng, x0, x1);
        let z = uniform(rng, 0.0, height);
        let (fx, fz) = ((x - x0) % bay_w, z % floor_h);
        let floor = (z / floor_h) as i64;
        let in_window = (0.6..1.9).contains(&fx) && (0.9..2.4).contains(&fz) && floor >= 1;
        let in_balcony = floor % 2 == 0 && floor >= 2 && fz < 0.15 && (0.2..2.3).contains(&fx);
        let depth = if in_window {
            -0.25
        } else if in_balcony {
            uniform(rng, 0.0, 1.2)
        } else if (fz - 0.9).abs() < 0.06 && (0.5..2.0).contains(&fx) {
            0.08 // sill
        } else {
            0.0
        };
        let y = y0 + facing * (depth + 0.01 * normal(rng));
        out.push(Point3::new(x, y, z + 0.01 * normal(rng)));
    }
}

/// Appends a vertical pole (cylinder of radius `r`) with a lamp arm.
fn pole(
    rng: &mut ChaCha8Rng,
    out: &mut Vec<Point3<f64>>,
    n: usize,
    x: f64,
    y: f64,
    r: f64,
    h: f64,
) {
    for i in 0..n {
        if i % 5 == 4 {
            // Arm: horizontal bar at the top.
            let t = uniform(rng, 0.0, 1.5);
            out.push(Point3::new(
                x + 0.03 * normal(rng),
                y + t.copysign(-y),
                h + 0.03 * normal(rng),
            ));
        } else {
            let a = uniform(rng, 0.0, std::f64::consts::TAU);
            out.push(Point3::new(
                x + r * a.cos(),
                y + r * a.sin(),
                uniform(rng, 0.0, h),
            ));
        }
    }
}

/// Appends a tree: a trunk and an ellipsoidal, scattered crown.
fn tree(rng: &mut ChaCha8Rng, out: &mut Vec<Point3<f64>>, n: usize, x: f64, y: f64, crown: f64) {
    for i in 0..n {
        if i % 6 == 0 {
            let a = uniform(rng, 0.0, std::f64::consts::TAU);
            out.push(Point3::new(
                x + 0.15 * a.cos(),
                y + 0.15 * a.sin(),
                uniform(rng, 0.0, 2.5),
            ));
        } else {
            // Points biased to the crown's outer shell (foliage seen from outside).
            let (u, v, w) = (normal(rng), normal(rng), normal(rng));
            let norm = (u * u + v * v + w * w).sqrt().max(1e-9);
            let rad = crown * (0.6 + 0.4 * rng.random::<f64>().sqrt());
            out.push(Point3::new(
                x + rad * u / norm,
                y + rad * v / norm,
                2.5 + crown + 0.8 * rad * w / norm,
            ));
        }
    }
}

/// Appends a parked car: points on the top and the street-side of a 4.2 x 1.8 x 1.5 m box.
fn car(rng: &mut ChaCha8Rng, out: &mut Vec<Point3<f64>>, n: usize, x: f64, y: f64) {
    for _ in 0..n {
        let side = rng.random::<f64>();
        let (px, py, pz) = if side < 0.4 {
            (uniform(rng, -2.1, 2.1), uniform(rng, -0.9, 0.9), 1.5)
        } else if side < 0.8 {
            (
                uniform(rng, -2.1, 2.1),
                -0.9f64.copysign(y),
                uniform(rng, 0.3, 1.5),
            )
        } else {
            (
                2.1f64.copysign(uniform(rng, -1.0, 1.0)),
                uniform(rng, -0.9, 0.9),
                uniform(rng, 0.3, 1.5),
            )
        };
        out.push(Point3::new(x + px, y + py, pz + 0.01 * normal(rng)));
    }
}

/// A dense urban submap in metres, about 50,000 points over 20 m of street (x in [-10, 10]):
/// ground with a camber and kerbs, two building facades with windows and balconies, poles,
/// trees, parked cars and 1% scattered noise. Deterministic in `seed`.
pub fn urban_submap(seed: u64) -> Cloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pts = Vec::with_capacity(50_000);
    // Ground: road (camber) and raised pavements; denser near the sensor track (y = 0).
    for _ in 0..20_000 {
        let x = uniform(&mut rng, -10.0, 10.0);
        let y =
            9.0 * normal(&mut rng).clamp(-1.0, 1.0) * if rng.random::<bool>() { 1.0 } else { 0.6 };
        let z = if y.abs() > 5.0 { 0.15 } else { -0.002 * y * y } + 0.015 * normal(&mut rng);
        pts.push(Point3::new(x, y, z));
    }
    facade(&mut rng, &mut pts, 10_500, (-10.0, 10.0), 9.0, 1.0, 14.0);
    facade(&mut rng, &mut pts, 9_500, (-10.0, 10.0), -9.0, -1.0, 11.0);
    for (i, x) in [-8.0, -2.5, 3.0, 8.5].into_iter().enumerate() {
        let y = if i % 2 == 0 { 5.5 } else { -5.5 };
        pole(&mut rng, &mut pts, 500, x, y, 0.08, 6.0);
    }
    for (x, y, crown) in [
        (-6.0, 6.8, 1.6),
        (0.5, 7.0, 2.0),
        (6.0, -6.8, 1.4),
        (-3.5, -7.0, 1.8),
    ] {
        tree(&mut rng, &mut pts, 1_500, x, y, crown);
    }
    for (x, y) in [(-4.5, 4.2), (2.0, -4.2), (7.0, 4.2)] {
        car(&mut rng, &mut pts, 800, x, y);
    }
    let n_noise = 50_000usize.saturating_sub(pts.len());
    for _ in 0..n_noise {
        pts.push(Point3::new(
            uniform(&mut rng, -10.0, 10.0),
            uniform(&mut rng, -9.0, 9.0),
            uniform(&mut rng, 0.0, 12.0),
        ));
    }
    Cloud::new(pts).expect("generated points are finite")
}

/// `tiles` urban submaps ([`urban_submap`] seeds 100, 101, ...) side by side along x, 20 m apart
/// (a street of `20 * tiles` m), cut to `max_points`: the million-point cloud of the sampler's
/// scaling test and benchmarks is `tiled_urban(20, 1_000_000)`.
pub fn tiled_urban(tiles: u64, max_points: usize) -> Cloud {
    let mut pts = Vec::with_capacity(max_points.min(50_000 * tiles as usize));
    for tile in 0..tiles {
        let c = urban_submap(100 + tile);
        pts.extend(
            c.points()
                .iter()
                .map(|p| Point3::new(p.x + 20.0 * tile as f64, p.y, p.z)),
        );
    }
    pts.truncate(max_points);
    Cloud::new(pts).expect("generated points are finite")
}

/// A PointNetVLAD-style benchmark cloud: 4096 points of a ground-removed street scene, centroid 0,
/// mean distance to the centroid 0.5, negated, inside `[-1, 1]^3` (oxford.md section 1).
/// Deterministic in `seed`.
pub fn pointnetvlad_cloud(seed: u64) -> Cloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x005e_ed0f_4096);
    // A wider scene (40 m) without ground, as the benchmark's submaps.
    let mut pts = Vec::with_capacity(8_000);
    facade(&mut rng, &mut pts, 2_600, (-20.0, 20.0), 9.0, 1.0, 14.0);
    facade(&mut rng, &mut pts, 2_400, (-20.0, 20.0), -9.0, -1.0, 11.0);
    for (i, x) in [-16.0, -8.0, 0.0, 8.0, 16.0].into_iter().enumerate() {
        pole(
            &mut rng,
            &mut pts,
            120,
            x,
            if i % 2 == 0 { 5.5 } else { -5.5 },
            0.08,
            6.0,
        );
    }
    for (x, y, c) in [
        (-12.0, 6.8, 1.6),
        (4.0, 7.0, 2.0),
        (12.0, -6.8, 1.4),
        (-4.0, -7.0, 1.8),
    ] {
        tree(&mut rng, &mut pts, 400, x, y, c);
    }
    for (x, y) in [(-10.0, 4.2), (6.0, -4.2), (14.0, 4.2)] {
        car(&mut rng, &mut pts, 250, x, y);
    }
    let n = pts.len() as f64;
    let centroid = pts
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
        / n;
    let mean_dist = pts
        .iter()
        .map(|p| (p.coords - centroid).norm())
        .sum::<f64>()
        / n;
    let scale = 0.5 / mean_dist;
    let normalised: Vec<Point3<f64>> = pts
        .iter()
        .map(|p| Point3::from(-(p.coords - centroid) * scale))
        .filter(|p| p.iter().all(|v| v.abs() <= 1.0))
        .collect();
    // Exactly 4096: take a deterministic random subset (the benchmark voxel-averaged and padded).
    let mut idx: Vec<usize> = (0..normalised.len()).collect();
    for i in 0..4096.min(idx.len()) {
        let j = rng.random_range(i..idx.len());
        idx.swap(i, j);
    }
    let mut chosen: Vec<usize> = idx.into_iter().take(4096).collect();
    chosen.sort_unstable();
    let mut out: Vec<Point3<f64>> = chosen.into_iter().map(|i| normalised[i]).collect();
    // Re-centre after the subset so the centroid is 0 and the mean distance 0.5 exactly.
    let m = out.len() as f64;
    let c = out
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
        / m;
    let d = out.iter().map(|p| (p.coords - c).norm()).sum::<f64>() / m;
    for p in &mut out {
        *p = Point3::from((p.coords - c) * (0.5 / d));
    }
    Cloud::new(out).expect("generated points are finite")
}
