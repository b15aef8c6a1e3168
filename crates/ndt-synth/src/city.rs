//! The procedural city: the jittered street grid and curved roads, the route and its detour
//! variant, and the static scene along the streets near the route (buildings from a few reused
//! archetypes with facade relief, green lots, street trees, hedges, walls, fences, lamp posts,
//! signs), parking slots and construction sites. All in the local NED frame.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::SynthConfig;
use crate::rng::{self, Domain};
use crate::scene::{Material, Prim, Shape, yaw_box};

/// Northing and easting of the local frame's origin (UTM-like, near Oxford's test regions).
pub const ORIGIN_NE: [f64; 2] = [5_735_000.0, 620_000.0];

/// A polyline in the north-east plane with cumulative arc length.
#[derive(Debug, Clone)]
pub struct Polyline {
    pts: Vec<[f64; 2]>,
    cum: Vec<f64>,
}

impl Polyline {
    /// Builds from points (consecutive duplicates dropped).
    pub fn new(points: Vec<[f64; 2]>) -> Self {
        let mut pts: Vec<[f64; 2]> = Vec::with_capacity(points.len());
        for p in points {
            if pts
                .last()
                .is_none_or(|q| (q[0] - p[0]).hypot(q[1] - p[1]) > 1e-6)
            {
                pts.push(p);
            }
        }
        let mut cum = vec![0.0];
        for w in pts.windows(2) {
            let l = cum[cum.len() - 1] + (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
            cum.push(l);
        }
        Self { pts, cum }
    }

    /// Length, metres.
    pub fn len_m(&self) -> f64 {
        *self.cum.last().unwrap_or(&0.0)
    }

    /// The points.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.pts
    }

    /// Position and heading (radians from north towards east) at arc length `s` (clamped).
    pub fn at(&self, s: f64) -> ([f64; 2], f64) {
        if self.pts.len() < 2 {
            return (self.pts.first().copied().unwrap_or([0.0, 0.0]), 0.0);
        }
        let s = s.clamp(0.0, self.len_m());
        let k = match self.cum.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(k) => k.min(self.pts.len() - 2),
            Err(k) => (k.max(1) - 1).min(self.pts.len() - 2),
        };
        let (a, b) = (self.pts[k], self.pts[k + 1]);
        let seg = self.cum[k + 1] - self.cum[k];
        let f = if seg > 0.0 {
            (s - self.cum[k]) / seg
        } else {
            0.0
        };
        (
            [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])],
            (b[1] - a[1]).atan2(b[0] - a[0]),
        )
    }

    /// Resamples every `step_m` metres.
    fn sampled(&self, step_m: f64) -> Vec<[f64; 2]> {
        let n = (self.len_m() / step_m).ceil() as usize;
        (0..=n).map(|i| self.at(i as f64 * step_m).0).collect()
    }
}

/// When a static primitive exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Presence {
    Always,
    /// In runs with index `< r`.
    Before(usize),
    /// In runs with index `>= r`.
    From(usize),
}

impl Presence {
    pub(crate) fn in_run(self, run: usize) -> bool {
        match self {
            Presence::Always => true,
            Presence::Before(r) => run < r,
            Presence::From(r) => run >= r,
        }
    }
}

/// A parking slot at the curb: centre and heading.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ParkingSlot {
    pub ne: [f64; 2],
    pub yaw: f64,
}

/// The generated city.
pub struct City {
    pub(crate) prims: Vec<(Prim, Presence)>,
    pub(crate) parking: Vec<ParkingSlot>,
    /// Building footprints (4 corners, local NE) for rendering.
    pub footprints: Vec<[[f64; 2]; 4]>,
    /// Tree crowns `[n, e, radius]` for rendering.
    pub trees: Vec<[f64; 3]>,
    /// Street centrelines.
    pub streets: Vec<Polyline>,
    /// Route variants: 0 = main route, 1 = with detours (if the config has detour legs).
    pub routes: Vec<Polyline>,
}

/// Building archetypes: reused on many streets so that places are not trivially distinct.
#[derive(Debug, Clone, Copy)]
struct Archetype {
    width: f64,
    depth: f64,
    height: f64,
    setback: f64,
    material: Material,
    style: Style,
}

#[derive(Debug, Clone, Copy)]
enum Style {
    /// Terraced houses: protruding bay window, low front wall.
    Terrace,
    /// Alternating recessed bays, front railings.
    Recessed,
    /// Recessed glazed shop front with an awning.
    Shops,
    /// Balconies on every floor.
    Balconies,
    /// Glass facade with stone columns and a colonnade.
    Office,
    /// Stone college: corner towers, a high wall in front.
    College,
}

const ARCHETYPES: [Archetype; 6] = [
    Archetype {
        width: 6.0,
        depth: 9.0,
        height: 8.5,
        setback: 3.0,
        material: Material::Brick,
        style: Style::Terrace,
    },
    Archetype {
        width: 18.0,
        depth: 14.0,
        height: 13.0,
        setback: 2.0,
        material: Material::Render,
        style: Style::Recessed,
    },
    Archetype {
        width: 10.0,
        depth: 12.0,
        height: 10.0,
        setback: 0.0,
        material: Material::Brick,
        style: Style::Shops,
    },
    Archetype {
        width: 24.0,
        depth: 14.0,
        height: 18.0,
        setback: 4.0,
        material: Material::Render,
        style: Style::Balconies,
    },
    Archetype {
        width: 32.0,
        depth: 20.0,
        height: 22.0,
        setback: 5.0,
        material: Material::Glass,
        style: Style::Office,
    },
    Archetype {
        width: 40.0,
        depth: 16.0,
        height: 12.0,
        setback: 6.0,
        material: Material::Stone,
        style: Style::College,
    },
];

/// A 1 m raster over the city: 0 free, 1 road/sidewalk, 2 built; plus a coarse "near a route" mask.
struct Raster {
    origin: [f64; 2],
    dims: [usize; 2],
    cells: Vec<u8>,
    near: Vec<bool>,
    near_cell_m: f64,
    near_dims: [usize; 2],
}

impl Raster {
    fn idx(&self, p: [f64; 2]) -> Option<usize> {
        let i = (p[0] - self.origin[0]).floor();
        let j = (p[1] - self.origin[1]).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.dims[0] && (j as usize) < self.dims[1])
            .then(|| i as usize * self.dims[1] + j as usize)
    }
    fn stamp_disk(&mut self, c: [f64; 2], r: f64, v: u8) {
        let ri = r.ceil() as i64;
        for di in -ri..=ri {
            for dj in -ri..=ri {
                if ((di * di + dj * dj) as f64) <= r * r
                    && let Some(k) = self.idx([c[0] + di as f64, c[1] + dj as f64])
                {
                    self.cells[k] = self.cells[k].max(v);
                }
            }
        }
    }
    fn near_idx(&self, p: [f64; 2]) -> Option<usize> {
        let i = ((p[0] - self.origin[0]) / self.near_cell_m).floor();
        let j = ((p[1] - self.origin[1]) / self.near_cell_m).floor();
        (i >= 0.0
            && j >= 0.0
            && (i as usize) < self.near_dims[0]
            && (j as usize) < self.near_dims[1])
            .then(|| i as usize * self.near_dims[1] + j as usize)
    }
    fn is_near(&self, p: [f64; 2]) -> bool {
        self.near_idx(p).is_some_and(|k| self.near[k])
    }
}

/// Points of a lot-local rectangle: `u` along the street from `s_mid`, `v` from the centreline
/// towards the lot side; returns the 4 world corners.
fn rect_corners(
    p: [f64; 2],
    yaw: f64,
    side: f64,
    u0: f64,
    u1: f64,
    v0: f64,
    v1: f64,
) -> [[f64; 2]; 4] {
    let t = [yaw.cos(), yaw.sin()];
    let nrm = [-yaw.sin() * side, yaw.cos() * side];
    let c = |u: f64, v: f64| [p[0] + t[0] * u + nrm[0] * v, p[1] + t[1] * u + nrm[1] * v];
    [c(u0, v0), c(u1, v0), c(u1, v1), c(u0, v1)]
}

/// A frame for placing boxes along a street side.
struct LotFrame {
    p: [f64; 2],
    yaw: f64,
    side: f64,
}

impl LotFrame {
    /// A box spanning `u0..u1` along the street, `v0..v1` away from the centreline, `z0..z1` up.
    #[allow(clippy::too_many_arguments)]
    fn boxed(
        &self,
        u0: f64,
        u1: f64,
        v0: f64,
        v1: f64,
        z0: f64,
        z1: f64,
        m: Material,
        hit_prob: f64,
    ) -> Prim {
        let (u, v) = ((u0 + u1) / 2.0, (v0 + v1) / 2.0);
        let t = [self.yaw.cos(), self.yaw.sin()];
        let nrm = [-self.yaw.sin() * self.side, self.yaw.cos() * self.side];
        let c = [
            self.p[0] + t[0] * u + nrm[0] * v,
            self.p[1] + t[1] * u + nrm[1] * v,
        ];
        let mut b = yaw_box(
            c[0],
            c[1],
            -z0,
            [(u1 - u0).abs(), (v1 - v0).abs(), z1 - z0],
            self.yaw,
            m,
        );
        b.hit_prob = hit_prob;
        b
    }
    fn at(&self, u: f64, v: f64) -> [f64; 2] {
        let t = [self.yaw.cos(), self.yaw.sin()];
        let nrm = [-self.yaw.sin() * self.side, self.yaw.cos() * self.side];
        [
            self.p[0] + t[0] * u + nrm[0] * v,
            self.p[1] + t[1] * u + nrm[1] * v,
        ]
    }
}

fn cyl(ne: [f64; 2], r: f64, z0: f64, z1: f64, m: Material) -> Prim {
    Prim {
        shape: Shape::VCyl {
            c: ne,
            r,
            d_top: -z1,
            d_bot: -z0,
        },
        material: m,
        hit_prob: 1.0,
        id: 0,
    }
}

fn sphere(ne: [f64; 2], z: f64, r: f64, m: Material, hit_prob: f64) -> Prim {
    Prim {
        shape: Shape::Sphere {
            c: [ne[0], ne[1], -z],
            r,
        },
        material: m,
        hit_prob,
        id: 0,
    }
}

/// A tree: trunk and a crown of 2-3 porous spheres (foliage density scaled per run by season).
fn tree(ne: [f64; 2], rng: &mut ChaCha8Rng, out: &mut Vec<Prim>, render: &mut Vec<[f64; 3]>) {
    let h = rng.random_range(3.0..5.0);
    let r = rng.random_range(1.8..3.4);
    out.push(cyl(
        ne,
        rng.random_range(0.15..0.3),
        0.0,
        h + r * 0.5,
        Material::Bark,
    ));
    let n = rng.random_range(2..4);
    for k in 0..n {
        let a = k as f64 * 2.1 + rng.random_range(0.0..1.0);
        let off = if k == 0 { 0.0 } else { r * 0.45 };
        let c = [ne[0] + off * a.cos(), ne[1] + off * a.sin()];
        out.push(sphere(
            c,
            h + r * rng.random_range(0.6..1.0),
            r * rng.random_range(0.7..1.0),
            Material::Foliage,
            0.6,
        ));
    }
    render.push([ne[0], ne[1], r]);
}

/// Builds one building of `a` on a lot `u0..u0+width` at front distance `front` from the centreline.
fn building(a: &Archetype, f: &LotFrame, u0: f64, front: f64, out: &mut Vec<Prim>) {
    let (w, d, h) = (a.width, a.depth, a.height);
    let u1 = u0 + w;
    let m = a.material;
    match a.style {
        Style::Terrace => {
            out.push(f.boxed(u0, u1, front + 0.9, front + d, 0.0, h, m, 1.0));
            // Roof ridge (pitched roof approximated by a narrower box).
            out.push(f.boxed(
                u0,
                u1,
                front + 3.0,
                front + d - 2.0,
                h,
                h + 1.8,
                Material::Stone,
                1.0,
            ));
            out.push(f.boxed(u0 + 1.0, u0 + 3.4, front, front + 0.9, 0.0, 5.5, m, 1.0));
            out.push(f.boxed(
                u0 + 3.6,
                u0 + 4.8,
                front + 0.9,
                front + 1.2,
                0.0,
                2.2,
                Material::Glass,
                1.0,
            ));
            out.push(f.boxed(
                u0,
                u1,
                front - a.setback + 0.3,
                front - a.setback + 0.6,
                0.0,
                0.9,
                Material::Brick,
                1.0,
            ));
        }
        Style::Recessed => {
            out.push(f.boxed(u0, u1, front + 0.7, front + d, 0.0, h, m, 1.0));
            let bays = 5;
            let bw = w / bays as f64;
            for b in (0..bays).step_by(2) {
                let b0 = u0 + b as f64 * bw;
                out.push(f.boxed(b0, b0 + bw, front, front + 0.7, 0.0, h, m, 1.0));
            }
            out.push(f.boxed(
                u0,
                u1,
                front - a.setback + 0.2,
                front - a.setback + 0.3,
                0.0,
                1.1,
                Material::Metal,
                0.45,
            ));
            out.push(f.boxed(u0, u1, front, front + d, h, h + 0.8, Material::Stone, 1.0));
        }
        Style::Shops => {
            out.push(f.boxed(
                u0,
                u1,
                front + 1.2,
                front + d,
                0.0,
                3.6,
                Material::Glass,
                1.0,
            ));
            out.push(f.boxed(u0, u1, front, front + d, 3.6, h, m, 1.0));
            out.push(f.boxed(
                u0 + 0.3,
                u1 - 0.3,
                front - 1.5,
                front,
                3.0,
                3.25,
                Material::Metal,
                1.0,
            ));
            out.push(f.boxed(u0, u0 + 0.5, front, front + 1.2, 0.0, 3.6, m, 1.0));
        }
        Style::Balconies => {
            out.push(f.boxed(u0, u1, front + 1.4, front + d, 0.0, h, m, 1.0));
            let floors = (h / 3.0) as usize;
            for fl in 1..floors {
                let z = fl as f64 * 3.0;
                for b in 0..4 {
                    let b0 = u0 + 0.8 + b as f64 * 6.0;
                    out.push(f.boxed(
                        b0,
                        b0 + 4.4,
                        front,
                        front + 1.4,
                        z,
                        z + 0.2,
                        Material::Stone,
                        1.0,
                    ));
                    out.push(f.boxed(
                        b0,
                        b0 + 4.4,
                        front,
                        front + 0.08,
                        z + 0.2,
                        z + 1.1,
                        Material::Metal,
                        0.55,
                    ));
                }
            }
        }
        Style::Office => {
            out.push(f.boxed(
                u0,
                u1,
                front + 2.0,
                front + d,
                0.0,
                4.5,
                Material::Glass,
                1.0,
            ));
            out.push(f.boxed(u0, u1, front + 0.4, front + d, 4.5, h, Material::Glass, 1.0));
            let mut u = u0;
            while u <= u1 - 0.6 {
                out.push(f.boxed(u, u + 0.6, front, front + 0.6, 0.0, h, Material::Stone, 1.0));
                u += 4.0;
            }
        }
        Style::College => {
            out.push(f.boxed(u0 + 2.0, u1 - 2.0, front + 1.0, front + d, 0.0, h, m, 1.0));
            out.push(f.boxed(u0, u0 + 5.0, front, front + 5.0, 0.0, h + 4.0, m, 1.0));
            out.push(f.boxed(u1 - 5.0, u1, front, front + 5.0, 0.0, h + 4.0, m, 1.0));
            let wall = front - a.setback + 0.5;
            let gate = u0 + w * 0.5;
            out.push(f.boxed(
                u0,
                gate - 2.0,
                wall,
                wall + 0.6,
                0.0,
                3.5,
                Material::Stone,
                1.0,
            ));
            out.push(f.boxed(
                gate + 2.0,
                u1,
                wall,
                wall + 0.6,
                0.0,
                3.5,
                Material::Stone,
                1.0,
            ));
        }
    }
}

/// Expands the route nodes to every grid crossing on straight legs; returns (nodes, curved flags).
fn expand_nodes(cfg: &SynthConfig) -> (Vec<[usize; 2]>, Vec<bool>) {
    let r = &cfg.route;
    let mut nodes = vec![r.nodes[0]];
    let mut curved = Vec::new();
    for (li, w) in r.nodes.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        if r.curved_legs.contains(&li) || (a[0] != b[0] && a[1] != b[1]) {
            nodes.push(b);
            curved.push(true);
            continue;
        }
        let (k, dk) = if a[0] == b[0] {
            (1, b[1] as i64 - a[1] as i64)
        } else {
            (0, b[0] as i64 - a[0] as i64)
        };
        for step in 1..=dk.abs() {
            let mut n = a;
            n[k] = (a[k] as i64 + step * dk.signum()) as usize;
            nodes.push(n);
            curved.push(false);
        }
    }
    (nodes, curved)
}

/// The same, with every detour leg replaced by a detour around its middle block.
fn detour_nodes(cfg: &SynthConfig) -> Option<(Vec<[usize; 2]>, Vec<bool>)> {
    let r = &cfg.route;
    if r.detour_legs.is_empty() {
        return None;
    }
    let mut nodes = vec![r.nodes[0]];
    let mut curved = Vec::new();
    for (li, w) in r.nodes.windows(2).enumerate() {
        let is_curved = r.curved_legs.contains(&li) || (w[0][0] != w[1][0] && w[0][1] != w[1][1]);
        let (mut sn, mut sc) = if is_curved {
            (vec![w[0], w[1]], vec![true])
        } else {
            let mut sub = cfg.clone();
            sub.route.nodes = w.to_vec();
            sub.route.curved_legs.clear();
            expand_nodes(&sub)
        };
        if r.detour_legs.contains(&li) && !is_curved && sn.len() >= 3 {
            let mid = sn.len() / 2 - 1;
            let (a, b) = (sn[mid], sn[mid + 1]);
            let k = if a[0] == b[0] { 0 } else { 1 };
            let lim = if k == 0 {
                cfg.grid.n_north_lines
            } else {
                cfg.grid.n_east_lines
            };
            let shifted = |n: [usize; 2]| {
                let mut m = n;
                m[k] = if n[k] + 1 < lim { n[k] + 1 } else { n[k] - 1 };
                m
            };
            sn.splice(mid + 1..mid + 1, [shifted(a), shifted(b)]);
            sc = vec![false; sn.len() - 1];
        }
        nodes.extend_from_slice(&sn[1..]);
        curved.extend(sc);
    }
    Some((nodes, curved))
}

/// Builds a dense (1 m) route polyline: straight legs, Bezier curved legs, filleted corners.
fn route_polyline(
    nodes: &[[usize; 2]],
    curved: &[bool],
    pos: &dyn Fn([usize; 2]) -> [f64; 2],
    radius: f64,
) -> (Polyline, Vec<Polyline>) {
    let p: Vec<[f64; 2]> = nodes.iter().map(|&n| pos(n)).collect();
    let dir = |a: [f64; 2], b: [f64; 2]| {
        let l = (b[0] - a[0]).hypot(b[1] - a[1]).max(1e-9);
        [(b[0] - a[0]) / l, (b[1] - a[1]) / l]
    };
    let mut legs: Vec<Vec<[f64; 2]>> = Vec::new();
    for i in 0..p.len() - 1 {
        let (a, b) = (p[i], p[i + 1]);
        let l = (b[0] - a[0]).hypot(b[1] - a[1]);
        let n = (l.ceil() as usize).max(2);
        if curved[i] {
            let t0 = if i > 0 { dir(p[i - 1], a) } else { dir(a, b) };
            let t1 = if i + 2 < p.len() {
                dir(b, p[i + 2])
            } else {
                dir(a, b)
            };
            let (c1, c2) = (
                [a[0] + t0[0] * l / 2.5, a[1] + t0[1] * l / 2.5],
                [b[0] - t1[0] * l / 2.5, b[1] - t1[1] * l / 2.5],
            );
            let n = n * 2;
            legs.push(
                (0..=n)
                    .map(|k| {
                        let t = k as f64 / n as f64;
                        let s = 1.0 - t;
                        let w = [s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t];
                        [
                            w[0] * a[0] + w[1] * c1[0] + w[2] * c2[0] + w[3] * b[0],
                            w[0] * a[1] + w[1] * c1[1] + w[2] * c2[1] + w[3] * b[1],
                        ]
                    })
                    .collect(),
            );
        } else {
            legs.push(
                (0..=n)
                    .map(|k| {
                        let t = k as f64 / n as f64;
                        [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
                    })
                    .collect(),
            );
        }
    }
    let curved_legs: Vec<Polyline> = legs
        .iter()
        .zip(curved)
        .filter(|(_, c)| **c)
        .map(|(l, _)| Polyline::new(l.clone()))
        .collect();
    // Fillet corners: trim `radius` from both legs, join with a quadratic Bezier via the corner.
    let mut out: Vec<[f64; 2]> = Vec::new();
    for i in 0..legs.len() {
        let mut leg = legs[i].clone();
        if i > 0 && !out.is_empty() {
            let corner = p[i];
            let din = dir(out[out.len().saturating_sub(2)], corner);
            let dout = dir(corner, leg[1.min(leg.len() - 1)]);
            if din[0] * dout[0] + din[1] * dout[1] < 0.996 {
                let trim = |pts: &mut Vec<[f64; 2]>, from_end: bool| {
                    let keep = |q: &[f64; 2]| (q[0] - corner[0]).hypot(q[1] - corner[1]) > radius;
                    if from_end {
                        while pts.len() > 1 && !keep(&pts[pts.len() - 1]) {
                            pts.pop();
                        }
                    } else {
                        let k = pts.iter().position(keep).unwrap_or(pts.len() - 1);
                        pts.drain(..k);
                    }
                };
                trim(&mut out, true);
                trim(&mut leg, false);
                let (a, b) = (out[out.len() - 1], leg[0]);
                for k in 1..16 {
                    let t = k as f64 / 16.0;
                    let s = 1.0 - t;
                    out.push([
                        s * s * a[0] + 2.0 * s * t * corner[0] + t * t * b[0],
                        s * s * a[1] + 2.0 * s * t * corner[1] + t * t * b[1],
                    ]);
                }
            }
        }
        out.extend(leg);
    }
    (Polyline::new(out), curved_legs)
}

impl City {
    /// Generates the city of `cfg` (deterministic in `cfg.seed`).
    pub fn generate(cfg: &SynthConfig) -> City {
        let g = &cfg.grid;
        let cc = &cfg.city;
        let mut rng = rng::stream(cfg.seed, Domain::City, 0, 0);
        let north: Vec<f64> = (0..g.n_north_lines)
            .map(|k| {
                g.north0_m
                    + k as f64 * g.north_spacing_m
                    + rng.random_range(-g.jitter_m..=g.jitter_m)
                    - ORIGIN_NE[0]
            })
            .collect();
        let east: Vec<f64> = (0..g.n_east_lines)
            .map(|j| {
                g.east0_m + j as f64 * g.east_spacing_m + rng.random_range(-g.jitter_m..=g.jitter_m)
                    - ORIGIN_NE[1]
            })
            .collect();
        let pos = |n: [usize; 2]| [north[n[0]], east[n[1]]];
        let (main_nodes, main_curved) = expand_nodes(cfg);
        let (main_route, curved_streets) =
            route_polyline(&main_nodes, &main_curved, &pos, cfg.route.corner_radius_m);
        let mut routes = vec![main_route];
        if let Some((dn, dc)) = detour_nodes(cfg) {
            routes.push(route_polyline(&dn, &dc, &pos, cfg.route.corner_radius_m).0);
        }
        // Streets: the full grid lines plus the curved legs of the main route.
        let margin = 60.0;
        let (n_lo, n_hi) = (north[0] - margin, north[north.len() - 1] + margin);
        let (e_lo, e_hi) = (east[0] - margin, east[east.len() - 1] + margin);
        let mut streets: Vec<Polyline> = Vec::new();
        for &n in &north {
            streets.push(Polyline::new(vec![[n, e_lo], [n, e_hi]]));
        }
        for &e in &east {
            streets.push(Polyline::new(vec![[n_lo, e], [n_hi, e]]));
        }
        streets.extend(curved_streets);
        // Raster of roads and the near-route mask.
        let origin = [n_lo - 20.0, e_lo - 20.0];
        let dims = [
            (n_hi - n_lo + 40.0) as usize + 1,
            (e_hi - e_lo + 40.0) as usize + 1,
        ];
        let near_cell_m = 5.0;
        let near_dims = [dims[0] / 5 + 1, dims[1] / 5 + 1];
        let mut raster = Raster {
            origin,
            dims,
            cells: vec![0; dims[0] * dims[1]],
            near: vec![false; near_dims[0] * near_dims[1]],
            near_cell_m,
            near_dims,
        };
        let road_r = cc.street_half_width_m + cc.sidewalk_m;
        // The routes too (fillets at corners), so nothing is ever built on the driven path.
        for st in streets.iter().chain(&routes) {
            for p in st.sampled(1.0) {
                raster.stamp_disk(p, road_r, 1);
            }
        }
        let mr = (cc.visible_margin_m / near_cell_m).ceil() as i64;
        for route in &routes {
            for p in route.sampled(4.0) {
                for di in -mr..=mr {
                    for dj in -mr..=mr {
                        if ((di * di + dj * dj) as f64) * near_cell_m * near_cell_m
                            <= cc.visible_margin_m * cc.visible_margin_m
                            && let Some(k) = raster.near_idx([
                                p[0] + di as f64 * near_cell_m,
                                p[1] + dj as f64 * near_cell_m,
                            ])
                        {
                            raster.near[k] = true;
                        }
                    }
                }
            }
        }
        let mut prims: Vec<(Prim, Presence)> = Vec::new();
        let mut parking = Vec::new();
        let mut footprints = Vec::new();
        let mut trees = Vec::new();
        let mut building_lots: Vec<(usize, usize, [f64; 2])> = Vec::new(); // (first prim, end prim, centre)
        let n_arch = cc.n_archetypes;
        for (si, st) in streets.iter().enumerate() {
            for side in [1.0f64, -1.0] {
                let mut srng = rng::stream(
                    cfg.seed,
                    Domain::City,
                    1 + si as u64,
                    if side > 0.0 { 1 } else { 2 },
                );
                let mut s = srng.random_range(0.0..8.0);
                let mut dominant = srng.random_range(0..n_arch);
                let mut next_switch = s + srng.random_range(80.0..200.0);
                let len = st.len_m();
                while s < len {
                    if s > next_switch {
                        dominant = srng.random_range(0..n_arch);
                        next_switch = s + srng.random_range(80.0..200.0);
                    }
                    let arch_i = if srng.random::<f64>() < 0.75 {
                        dominant
                    } else {
                        srng.random_range(0..n_arch)
                    };
                    let green = srng.random::<f64>() < cc.green_lot_probability;
                    let a = ARCHETYPES[arch_i];
                    let width = if green { 15.0 } else { a.width };
                    let (p, yaw) = st.at(s);
                    let f = LotFrame { p, yaw, side };
                    let front = cc.street_half_width_m
                        + cc.sidewalk_m
                        + if green { 1.0 } else { a.setback };
                    let centre = f.at(width / 2.0, front + a.depth / 2.0);
                    let corners = rect_corners(
                        p,
                        yaw,
                        side,
                        0.0,
                        width,
                        front - 0.5,
                        front + if green { 12.0 } else { a.depth },
                    );
                    let near = raster.is_near(centre);
                    let v_start = front.max(road_r + 1.5);
                    let free = near && {
                        let mut ok = true;
                        let steps_u = width.ceil() as usize;
                        let steps_v = (corners_depth(&corners)).ceil() as usize;
                        'outer: for iu in 0..=steps_u {
                            for iv in 0..=steps_v {
                                let q = f.at(
                                    0.8 + iu as f64 * (width - 1.6) / steps_u as f64,
                                    v_start + iv as f64,
                                );
                                if raster.idx(q).is_none_or(|k| raster.cells[k] != 0) {
                                    ok = false;
                                    break 'outer;
                                }
                            }
                        }
                        ok
                    };
                    if free {
                        let steps_u = width.ceil() as usize;
                        let steps_v = corners_depth(&corners).ceil() as usize;
                        for iu in 0..=steps_u {
                            for iv in 0..=steps_v {
                                let q = f.at(
                                    0.8 + iu as f64 * (width - 1.6) / steps_u as f64,
                                    v_start + iv as f64,
                                );
                                if let Some(k) = raster.idx(q) {
                                    raster.cells[k] = 2;
                                }
                            }
                        }
                        let first = prims.len();
                        let mut out = Vec::new();
                        if green {
                            for k in 0..srng.random_range(2..5) {
                                let q = f.at(
                                    2.5 + k as f64 * 3.5 + srng.random_range(-0.8..0.8),
                                    front + srng.random_range(3.0..10.0),
                                );
                                tree(q, &mut srng, &mut out, &mut trees);
                            }
                            if srng.random::<f64>() < 0.5 {
                                out.push(f.boxed(
                                    0.0,
                                    width,
                                    front - 0.5,
                                    front + 0.4,
                                    0.0,
                                    1.4,
                                    Material::Foliage,
                                    0.85,
                                ));
                            } else {
                                out.push(f.boxed(
                                    0.0,
                                    width,
                                    front - 0.5,
                                    front - 0.4,
                                    0.0,
                                    1.8,
                                    Material::Metal,
                                    0.35,
                                ));
                            }
                        } else {
                            building(&a, &f, 0.0, front, &mut out);
                            footprints.push(rect_corners(
                                p,
                                yaw,
                                side,
                                0.0,
                                width,
                                front,
                                front + a.depth,
                            ));
                        }
                        prims.extend(out.into_iter().map(|p| (p, Presence::Always)));
                        if !green {
                            building_lots.push((first, prims.len(), centre));
                        }
                    }
                    s += width
                        + if srng.random::<f64>() < 0.3 {
                            srng.random_range(2.0..6.0)
                        } else {
                            0.0
                        };
                }
                // Street furniture on this side: trees, lamp posts, signs, parking.
                let mut s = srng.random_range(0.0..12.0);
                let curb = cc.street_half_width_m + 0.8;
                let parked_street = srng.random::<f64>() < 0.6;
                while s < len {
                    let (p, yaw) = st.at(s);
                    let f = LotFrame { p, yaw, side };
                    let q = f.at(0.0, curb);
                    if raster.is_near(q) && !near_junction(q, &north, &east, road_r + 2.0) {
                        let slot = (s / 12.0) as u64;
                        if srng.random::<f64>() < cc.street_tree_probability {
                            let mut out = Vec::new();
                            tree(q, &mut srng, &mut out, &mut trees);
                            prims.extend(out.into_iter().map(|p| (p, Presence::Always)));
                        } else if slot.is_multiple_of(3) {
                            let lamp = f.at(0.0, curb - 0.3);
                            prims.push((
                                cyl(lamp, 0.1, 0.0, 6.0, Material::Metal),
                                Presence::Always,
                            ));
                            prims.push((
                                f.boxed(
                                    -0.1,
                                    0.1,
                                    curb - 1.5,
                                    curb - 0.3,
                                    5.8,
                                    6.0,
                                    Material::Metal,
                                    1.0,
                                ),
                                Presence::Always,
                            ));
                        } else if srng.random::<f64>() < 0.15 {
                            prims.push((cyl(q, 0.05, 0.0, 2.6, Material::Metal), Presence::Always));
                            prims.push((
                                f.boxed(
                                    -0.35,
                                    0.35,
                                    curb - 0.05,
                                    curb + 0.05,
                                    1.9,
                                    2.6,
                                    Material::Metal,
                                    1.0,
                                ),
                                Presence::Always,
                            ));
                        }
                        if parked_street {
                            for k in 0..2 {
                                let (pp, yy) = st.at(s + 3.0 + k as f64 * 6.0);
                                let pf = LotFrame {
                                    p: pp,
                                    yaw: yy,
                                    side,
                                };
                                let c = pf.at(0.0, cc.street_half_width_m - 1.0);
                                if !near_junction(c, &north, &east, road_r + 4.0) {
                                    parking.push(ParkingSlot { ne: c, yaw: yy });
                                }
                            }
                        }
                    }
                    s += 12.0;
                }
            }
        }
        // Construction sites: building lots close to the main route change state mid-sequence.
        let n_runs = cfg.runs.n_runs;
        let route_pts = routes[0].sampled(5.0);
        let mut candidates: Vec<usize> = building_lots
            .iter()
            .enumerate()
            .filter(|(_, l)| {
                route_pts
                    .iter()
                    .any(|q| (q[0] - l.2[0]).hypot(q[1] - l.2[1]) < 30.0)
            })
            .map(|(i, _)| i)
            .collect();
        let mut crng = rng::stream(cfg.seed, Domain::City, u64::MAX, 7);
        for c in 0..cc.n_construction_sites.min(candidates.len()) {
            let pick = crng.random_range(0..candidates.len());
            let lot = building_lots[candidates.swap_remove(pick)];
            let change = (n_runs / 3 + crng.random_range(0..=n_runs / 3)).max(1);
            let (before, after) = if c % 2 == 0 {
                (Presence::Before(change), Presence::From(change))
            } else {
                (Presence::From(change), Presence::Before(change))
            };
            for p in &mut prims[lot.0..lot.1] {
                p.1 = before;
            }
            // Hoarding and a site cabin in the other state.
            let c0 = lot.2;
            let yaw = crng.random_range(0.0..std::f64::consts::PI);
            prims.push((
                yaw_box(c0[0], c0[1], 0.0, [14.0, 0.3, 2.4], yaw, Material::Metal),
                after,
            ));
            prims.push((
                yaw_box(
                    c0[0] + 2.0,
                    c0[1] + 1.5,
                    0.0,
                    [6.0, 2.5, 2.7],
                    yaw,
                    Material::Metal,
                ),
                after,
            ));
            prims.push((
                cyl([c0[0] - 3.0, c0[1]], 0.6, 0.0, 25.0, Material::Metal),
                after,
            ));
        }
        City {
            prims,
            parking,
            footprints,
            trees,
            streets,
            routes,
        }
    }
}

fn corners_depth(c: &[[f64; 2]; 4]) -> f64 {
    (c[3][0] - c[0][0]).hypot(c[3][1] - c[0][1])
}

fn near_junction(q: [f64; 2], north: &[f64], east: &[f64], r: f64) -> bool {
    north.iter().any(|n| (q[0] - n).abs() < r) && east.iter().any(|e| (q[1] - e).abs() < r)
}
