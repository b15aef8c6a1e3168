//! Runs ("dates"): run names `YYYY-MM-DD-HH-MM-SS` and start times, per-run plans (route variant,
//! partial coverage, lane offset, cruise speed, traffic-light stops, season), the simulated
//! vehicle motion along the route, and the moving objects (oncoming cars, pedestrians) and
//! parked cars of each run.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::Rng;

use crate::SynthError;
use crate::city::{City, Polyline};
use crate::config::SynthConfig;
use crate::rng::{self, Domain};
use crate::scene::{Material, Prim, Shape, yaw_box};

/// Height of the vehicle frame origin (Oxford: the roof-mounted stereo camera) above ground, metres.
pub const VEHICLE_ORIGIN_HEIGHT_M: f64 = 2.1;

/// Days since 1970-01-01 of a civil date (proleptic Gregorian).
pub fn days_from_civil(y: i64, m: u32, d: u32) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m as i64 + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Civil date of days since 1970-01-01.
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

fn parse_date(s: &str) -> Result<i64, SynthError> {
    let bad = || SynthError::Config(format!("invalid date {s:?} (expected YYYY-MM-DD)"));
    let mut it = s.split('-');
    let y: i64 = it.next().and_then(|v| v.parse().ok()).ok_or_else(bad)?;
    let m: u32 = it.next().and_then(|v| v.parse().ok()).ok_or_else(bad)?;
    let d: u32 = it.next().and_then(|v| v.parse().ok()).ok_or_else(bad)?;
    if it.next().is_some() || !(1..=12).contains(&m) || !(1..=31).contains(&d) {
        return Err(bad());
    }
    Ok(days_from_civil(y, m, d))
}

/// The plan of one run.
#[derive(Debug, Clone)]
pub struct RunPlan {
    /// Index in date order.
    pub index: usize,
    /// Folder name `YYYY-MM-DD-HH-MM-SS` (UTC).
    pub name: String,
    /// UNIX microseconds of the run start.
    pub start_us: i64,
    /// Route variant (0 main, 1 with detours).
    pub variant: usize,
    /// Arc-length range driven, metres.
    pub s_range_m: [f64; 2],
    /// Lateral offset of the lane centre from the street centreline (negative: left), metres.
    pub lane_offset_m: f64,
    /// Cruise speed, metres per second.
    pub cruise_mps: f64,
    /// Traffic-light stops `(arc length m, seconds)`.
    pub stops: Vec<(f64, f64)>,
    /// Foliage density factor of the season (0.35 winter to 1 summer).
    pub foliage: f64,
}

/// Plans all runs of `cfg` (date order).
pub fn plan_runs(cfg: &SynthConfig, city: &City) -> Result<Vec<RunPlan>, SynthError> {
    let rc = &cfg.runs;
    let (d0, d1) = (parse_date(&rc.first_date)?, parse_date(&rc.last_date)?);
    if d1 < d0 {
        return Err(SynthError::Config(format!(
            "last_date {} before first_date {}",
            rc.last_date, rc.first_date
        )));
    }
    let n = rc.n_runs;
    let span = (d1 - d0) as f64;
    let mut plans = Vec::with_capacity(n);
    for i in 0..n {
        let mut r = rng::stream(cfg.seed, Domain::RunPlan, i as u64, 0);
        let slot = if n > 1 { span / (n - 1) as f64 } else { 0.0 };
        let jitter = if slot >= 2.0 && i + 1 < n {
            r.random_range(0.0..(slot * 0.5).floor().max(1.0))
        } else {
            0.0
        };
        let day = d0 + (i as f64 * slot + jitter).floor() as i64;
        let secs = r.random_range(8 * 3600..18 * 3600) as i64;
        let (y, m, d) = civil_from_days(day);
        let name = format!(
            "{y:04}-{m:02}-{d:02}-{:02}-{:02}-{:02}",
            secs / 3600,
            secs / 60 % 60,
            secs % 60
        );
        let start_us = (day * 86_400 + secs) * 1_000_000 + r.random_range(0..1_000_000);
        let variant = if city.routes.len() > 1 && r.random::<f64>() < rc.detour_fraction {
            1
        } else {
            0
        };
        let len = city.routes[variant].len_m();
        let s_range_m = if r.random::<f64>() < rc.partial_fraction {
            let keep = r.random_range(0.5..0.8) * len;
            let s0 = r.random_range(0.0..(len - keep));
            [s0, s0 + keep]
        } else {
            [0.0, len]
        };
        let outer = r.random::<f64>() < rc.outer_lane_probability;
        let lane_offset_m =
            if outer { -1.25 } else { -3.75 } + r.random_range(-1.0..1.0) * rc.lane_offset_sd_m;
        let cruise_mps = r.random_range(rc.speed_mps[0]..=rc.speed_mps[1]);
        let n_stops = ((s_range_m[1] - s_range_m[0]) / 1000.0 * rc.stops_per_km).round() as usize;
        let mut stops: Vec<(f64, f64)> = (0..n_stops)
            .map(|_| {
                (
                    r.random_range(
                        s_range_m[0] + 50.0..(s_range_m[1] - 50.0).max(s_range_m[0] + 51.0),
                    ),
                    r.random_range(4.0..15.0),
                )
            })
            .collect();
        stops.sort_by(|a, b| a.0.total_cmp(&b.0));
        let doy = (day - days_from_civil(y, 1, 1)) as f64;
        let foliage = 0.675 + 0.325 * (2.0 * std::f64::consts::PI * (doy - 200.0) / 365.25).cos();
        plans.push(RunPlan {
            index: i,
            name,
            start_us,
            variant,
            s_range_m,
            lane_offset_m,
            cruise_mps,
            stops,
            foliage,
        });
    }
    Ok(plans)
}

/// The simulated motion of one run: arc length sampled every `dt_s` from the run start.
pub struct Motion {
    /// Seconds between samples.
    pub dt_s: f64,
    /// Arc length at each sample, metres.
    pub s_m: Vec<f64>,
    lane: f64,
    wander_phase: f64,
    sway_phase: f64,
}

/// Simulates the vehicle's arc length over time: cruise speed modulated by a slow wave, slowed in
/// curves (lateral acceleration <= 2 m/s^2), acceleration limited, stopping at traffic lights.
pub fn simulate(cfg: &SynthConfig, plan: &RunPlan, route: &Polyline) -> Motion {
    let mut r = rng::stream(cfg.seed, Domain::RunPlan, plan.index as u64, 1);
    let phase = r.random_range(0.0..std::f64::consts::TAU);
    let dt = 0.02;
    let (mut s, mut v) = (plan.s_range_m[0], 0.0f64);
    let mut out = vec![s];
    let mut stop_i = 0;
    let mut hold = 0.0;
    let limit = 1.5;
    while s < plan.s_range_m[1] && out.len() < 50_000_000 {
        let curv = {
            let (_, h0) = route.at(s - 8.0);
            let (_, h1) = route.at(s + 12.0);
            let mut dh = (h1 - h0).abs();
            if dh > std::f64::consts::PI {
                dh = std::f64::consts::TAU - dh;
            }
            dh / 20.0
        };
        let mut target =
            plan.cruise_mps * (1.0 + 0.12 * (s / 230.0 * std::f64::consts::TAU + phase).sin());
        if curv > 1e-4 {
            target = target.min((2.0 / curv).sqrt()).max(3.0);
        }
        if let Some(&(ss, dur)) = plan.stops.get(stop_i) {
            let dist = ss - s;
            if dist <= 0.3 {
                target = 0.0;
                if v < 0.05 {
                    v = 0.0;
                    hold += dt;
                    if hold >= dur {
                        stop_i += 1;
                        hold = 0.0;
                    }
                }
            } else {
                target = target.min((2.0 * limit * dist).sqrt());
            }
        }
        v += (target - v).clamp(-limit * 2.0 * dt, limit * dt);
        v = v.max(0.0);
        if v == 0.0 && target > 0.0 {
            v = limit * dt;
        }
        s += v * dt;
        out.push(s.min(plan.s_range_m[1]));
    }
    Motion {
        dt_s: dt,
        s_m: out,
        lane: plan.lane_offset_m,
        wander_phase: r.random_range(0.0..std::f64::consts::TAU),
        sway_phase: r.random_range(0.0..std::f64::consts::TAU),
    }
}

impl Motion {
    /// Duration, seconds.
    pub fn duration_s(&self) -> f64 {
        (self.s_m.len() - 1) as f64 * self.dt_s
    }

    /// Arc length at `t_s` seconds after the run start (linear between samples).
    pub fn s_at(&self, t_s: f64) -> f64 {
        let x = (t_s / self.dt_s).max(0.0);
        let k = (x.floor() as usize).min(self.s_m.len() - 1);
        let k1 = (k + 1).min(self.s_m.len() - 1);
        let f = (x - k as f64).clamp(0.0, 1.0);
        self.s_m[k] + f * (self.s_m[k1] - self.s_m[k])
    }

    /// The true vehicle pose (`world_from_vehicle`, local NED) at `t_s`.
    pub fn vehicle_pose(&self, route: &Polyline, t_s: f64) -> Isometry3<f64> {
        let s = self.s_at(t_s);
        let lateral = |s: f64| {
            self.lane + 0.25 * (s / 150.0 * std::f64::consts::TAU + self.wander_phase).sin()
        };
        let place = |s: f64| {
            let (p, h) = route.at(s);
            let l = lateral(s);
            [p[0] - h.sin() * l, p[1] + h.cos() * l]
        };
        let (a, b) = (place(s - 1.5), place(s + 1.5));
        let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
        let p = place(s);
        let pitch = 0.006 * (t_s / 3.1 * std::f64::consts::TAU + self.sway_phase).sin();
        let roll = 0.004 * (t_s / 2.3 * std::f64::consts::TAU + 2.0 * self.sway_phase).sin();
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], -VEHICLE_ORIGIN_HEIGHT_M),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        )
    }
}

/// A moving object along the route: arc length at t = 0, signed speed, lateral offset, kind.
#[derive(Debug, Clone, Copy)]
struct Mover {
    s0: f64,
    v: f64,
    lateral: f64,
    car: bool,
}

/// The per-run changing objects: parked cars (static within the run) and moving objects.
pub struct RunObjects {
    /// Parked cars of this run.
    pub(crate) parked: Vec<Prim>,
    movers: Vec<Mover>,
    route_len: f64,
}

fn car_prims(ne: [f64; 2], yaw: f64, van: bool, out: &mut Vec<Prim>) {
    if van {
        out.push(yaw_box(
            ne[0],
            ne[1],
            -0.3,
            [5.0, 2.0, 1.9],
            yaw,
            Material::CarPaint,
        ));
    } else {
        out.push(yaw_box(
            ne[0],
            ne[1],
            -0.3,
            [4.4, 1.8, 0.8],
            yaw,
            Material::CarPaint,
        ));
        let (c, s) = (yaw.cos(), yaw.sin());
        out.push(yaw_box(
            ne[0] - 0.3 * c,
            ne[1] - 0.3 * s,
            -1.1,
            [2.4, 1.6, 0.45],
            yaw,
            Material::Glass,
        ));
    }
}

impl RunObjects {
    /// Draws the parked cars and moving objects of `plan`.
    pub fn new(cfg: &SynthConfig, city: &City, plan: &RunPlan) -> Self {
        let mut parked = Vec::new();
        for (k, slot) in city.parking.iter().enumerate() {
            let mut r = rng::stream(cfg.seed, Domain::Parking, plan.index as u64, k as u64);
            if r.random::<f64>() < cfg.city.parked_occupancy {
                let shift = r.random_range(-0.8..0.8);
                let ne = [
                    slot.ne[0] + shift * slot.yaw.cos(),
                    slot.ne[1] + shift * slot.yaw.sin(),
                ];
                car_prims(
                    ne,
                    slot.yaw + r.random_range(-0.03..0.03),
                    r.random::<f64>() < 0.15,
                    &mut parked,
                );
            }
        }
        for p in &mut parked {
            p.id = 0x4000_0000;
        }
        let route_len = city.routes[plan.variant].len_m();
        let km = route_len / 1000.0;
        let mut r = rng::stream(cfg.seed, Domain::Dynamic, plan.index as u64, 0);
        let mut movers = Vec::new();
        for _ in 0..(km * cfg.runs.cars_per_km).round() as usize {
            let lateral = if r.random::<f64>() < 0.5 { 3.75 } else { 1.25 };
            movers.push(Mover {
                s0: r.random_range(0.0..route_len),
                v: -r.random_range(7.0..12.0),
                lateral,
                car: true,
            });
        }
        let sidewalk = cfg.city.street_half_width_m + cfg.city.sidewalk_m / 2.0;
        for _ in 0..(km * cfg.runs.pedestrians_per_km).round() as usize {
            let side = if r.random::<f64>() < 0.5 { 1.0 } else { -1.0 };
            let v = r.random_range(1.1..1.6) * if r.random::<f64>() < 0.5 { 1.0 } else { -1.0 };
            movers.push(Mover {
                s0: r.random_range(0.0..route_len),
                v,
                lateral: side * (sidewalk + r.random_range(-1.0..1.0)),
                car: false,
            });
        }
        Self {
            parked,
            movers,
            route_len,
        }
    }

    /// The moving objects within `radius_m` of arc length `s_vehicle` at `t_s` seconds.
    pub(crate) fn dynamic_at(
        &self,
        route: &Polyline,
        t_s: f64,
        s_vehicle: f64,
        radius_m: f64,
    ) -> Vec<Prim> {
        let mut out = Vec::new();
        for (k, m) in self.movers.iter().enumerate() {
            let s = (m.s0 + m.v * t_s).rem_euclid(self.route_len);
            if (s - s_vehicle).abs() > radius_m {
                continue;
            }
            let (p, h) = route.at(s);
            let ne = [p[0] - h.sin() * m.lateral, p[1] + h.cos() * m.lateral];
            let first = out.len();
            if m.car {
                car_prims(
                    ne,
                    h + if m.v < 0.0 { std::f64::consts::PI } else { 0.0 },
                    k % 7 == 0,
                    &mut out,
                );
            } else {
                out.push(Prim {
                    shape: Shape::VCyl {
                        c: ne,
                        r: 0.25,
                        d_top: -1.5,
                        d_bot: 0.0,
                    },
                    material: Material::Person,
                    hit_prob: 1.0,
                    id: 0,
                });
                out.push(Prim {
                    shape: Shape::Sphere {
                        c: [ne[0], ne[1], -1.62],
                        r: 0.13,
                    },
                    material: Material::Person,
                    hit_prob: 1.0,
                    id: 0,
                });
            }
            for p in &mut out[first..] {
                p.id = 0x5000_0000 + k as u32;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates_round_trip() {
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        assert_eq!(days_from_civil(2014, 11, 14), 16_388);
        for z in [-1000, 0, 16_388, 16_500, 20_000] {
            let (y, m, d) = civil_from_days(z);
            assert_eq!(days_from_civil(y, m, d), z);
        }
        assert!(parse_date("2014-13-01").is_err());
    }
}
