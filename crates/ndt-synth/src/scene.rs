//! Scene primitives (yawed boxes, vertical cylinders, spheres, the ground plane) in the local NED
//! frame (`[north, east, down]` metres from the config origin, ground at `down = 0`), a uniform
//! 2-D grid over them, and ray casting. Porous primitives (foliage, fences) let a ray through with
//! a probability decided by a stateless hash of (ray, primitive), so casting is deterministic and
//! order-free.

use crate::rng;

/// Surface materials: albedo for the reflectance channel and extra dropout (glass).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Material {
    Ground,
    Brick,
    Render,
    Glass,
    Stone,
    Foliage,
    Bark,
    Metal,
    CarPaint,
    Person,
}

impl Material {
    /// Diffuse albedo in `[0, 1]`.
    pub(crate) fn albedo(self) -> f64 {
        match self {
            Material::Ground => 0.25,
            Material::Brick => 0.45,
            Material::Render => 0.7,
            Material::Glass => 0.1,
            Material::Stone => 0.55,
            Material::Foliage => 0.35,
            Material::Bark => 0.3,
            Material::Metal => 0.8,
            Material::CarPaint => 0.6,
            Material::Person => 0.4,
        }
    }

    /// Probability that a beam hitting this material returns nothing.
    pub(crate) fn dropout(self) -> f64 {
        match self {
            Material::Glass => 0.6,
            Material::CarPaint => 0.05,
            _ => 0.0,
        }
    }
}

/// A geometric shape in the local NED frame.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Shape {
    /// A box with centre `c`, half-extents `h` along its local axes; its local x axis is at
    /// heading `yaw` (cos, sin) in the north-east plane; z is down.
    Box {
        c: [f64; 3],
        h: [f64; 3],
        cos: f64,
        sin: f64,
    },
    /// A vertical cylinder: centre `(n, e)`, radius, from `d_top` (higher, more negative) to `d_bot`.
    VCyl {
        c: [f64; 2],
        r: f64,
        d_top: f64,
        d_bot: f64,
    },
    /// A sphere.
    Sphere { c: [f64; 3], r: f64 },
}

/// A primitive: a shape, a material, the probability a ray stops on it (1 = solid) and an id.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Prim {
    pub shape: Shape,
    pub material: Material,
    pub hit_prob: f64,
    pub id: u32,
}

/// A box primitive with heading `yaw_rad`, given its base centre (on the ground at `ground_d`)
/// and full sizes `[length along heading, width, height]`.
pub(crate) fn yaw_box(
    n: f64,
    e: f64,
    bottom_d: f64,
    size: [f64; 3],
    yaw_rad: f64,
    material: Material,
) -> Prim {
    Prim {
        shape: Shape::Box {
            c: [n, e, bottom_d - size[2] / 2.0],
            h: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0],
            cos: yaw_rad.cos(),
            sin: yaw_rad.sin(),
        },
        material,
        hit_prob: 1.0,
        id: 0,
    }
}

impl Prim {
    /// Axis-aligned bounds in the north-east plane `[n_min, e_min, n_max, e_max]`.
    pub(crate) fn bounds_ne(&self) -> [f64; 4] {
        match self.shape {
            Shape::Box { c, h, cos, sin } => {
                let rn = h[0] * cos.abs() + h[1] * sin.abs();
                let re = h[0] * sin.abs() + h[1] * cos.abs();
                [c[0] - rn, c[1] - re, c[0] + rn, c[1] + re]
            }
            Shape::VCyl { c, r, .. } => [c[0] - r, c[1] - r, c[0] + r, c[1] + r],
            Shape::Sphere { c, r } => [c[0] - r, c[1] - r, c[0] + r, c[1] + r],
        }
    }

    /// Nearest intersection `t >= t_min` of the ray `o + t u` (u unit) and `|cos incidence|`.
    pub(crate) fn intersect(&self, o: &[f64; 3], u: &[f64; 3], t_min: f64) -> Option<(f64, f64)> {
        match self.shape {
            Shape::Box { c, h, cos, sin } => {
                let (dn, de, dd) = (o[0] - c[0], o[1] - c[1], o[2] - c[2]);
                let lo = [dn * cos + de * sin, -dn * sin + de * cos, dd];
                let lu = [u[0] * cos + u[1] * sin, -u[0] * sin + u[1] * cos, u[2]];
                let (mut t0, mut t1, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0usize);
                for k in 0..3 {
                    if lu[k].abs() < 1e-12 {
                        if lo[k].abs() > h[k] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / lu[k];
                    let (mut a, mut b) = ((-h[k] - lo[k]) * inv, (h[k] - lo[k]) * inv);
                    if a > b {
                        std::mem::swap(&mut a, &mut b);
                    }
                    if a > t0 {
                        t0 = a;
                        axis = k;
                    }
                    t1 = t1.min(b);
                    if t0 > t1 {
                        return None;
                    }
                }
                (t0 >= t_min).then(|| (t0, lu[axis].abs()))
            }
            Shape::VCyl { c, r, d_top, d_bot } => {
                let (dn, de) = (o[0] - c[0], o[1] - c[1]);
                let a = u[0] * u[0] + u[1] * u[1];
                if a < 1e-12 {
                    return None;
                }
                let b = dn * u[0] + de * u[1];
                let cc = dn * dn + de * de - r * r;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                if t < t_min {
                    return None;
                }
                let d = o[2] + t * u[2];
                if d < d_top || d > d_bot {
                    return None;
                }
                let (pn, pe) = ((dn + t * u[0]) / r, (de + t * u[1]) / r);
                Some((t, (pn * u[0] + pe * u[1]).abs()))
            }
            Shape::Sphere { c, r } => {
                let oc = [o[0] - c[0], o[1] - c[1], o[2] - c[2]];
                let b = oc[0] * u[0] + oc[1] * u[1] + oc[2] * u[2];
                let cc = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - r * r;
                let disc = b * b - cc;
                if disc < 0.0 {
                    return None;
                }
                let t = -b - disc.sqrt();
                if t < t_min {
                    return None;
                }
                let nrm = [
                    (oc[0] + t * u[0]) / r,
                    (oc[1] + t * u[1]) / r,
                    (oc[2] + t * u[2]) / r,
                ];
                Some((t, (nrm[0] * u[0] + nrm[1] * u[1] + nrm[2] * u[2]).abs()))
            }
        }
    }
}

/// A ray hit: distance, material and `|cos incidence|`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hit {
    pub t: f64,
    pub material: Material,
    pub cos_incidence: f64,
}

/// Tests `prim` against the ray and keeps the nearer hit in `best` (porous prims by hash).
#[inline]
pub(crate) fn test_prim(prim: &Prim, o: &[f64; 3], u: &[f64; 3], ray_key: u64, best: &mut Hit) {
    if let Some((t, ci)) = prim.intersect(o, u, 1e-3)
        && t < best.t
        && (prim.hit_prob >= 1.0
            || rng::unit(ray_key ^ (prim.id as u64).wrapping_mul(0x9E37_79B9)) < prim.hit_prob)
    {
        *best = Hit {
            t,
            material: prim.material,
            cos_incidence: ci,
        };
    }
}

/// Static primitives in a uniform 2-D grid (compressed rows of primitive indices per cell).
pub(crate) struct Scene {
    prims: Vec<Prim>,
    origin: [f64; 2],
    cell_m: f64,
    dims: [usize; 2],
    offsets: Vec<u32>,
    indices: Vec<u32>,
}

impl Scene {
    /// Builds the grid; primitive ids are their indices.
    pub(crate) fn new(mut prims: Vec<Prim>, cell_m: f64) -> Self {
        for (i, p) in prims.iter_mut().enumerate() {
            p.id = i as u32;
        }
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in &prims {
            let b = p.bounds_ne();
            lo = [lo[0].min(b[0]), lo[1].min(b[1])];
            hi = [hi[0].max(b[2]), hi[1].max(b[3])];
        }
        if prims.is_empty() {
            lo = [0.0, 0.0];
            hi = [1.0, 1.0];
        }
        let origin = [lo[0] - cell_m, lo[1] - cell_m];
        let dims = [
            ((hi[0] - origin[0]) / cell_m).ceil() as usize + 2,
            ((hi[1] - origin[1]) / cell_m).ceil() as usize + 2,
        ];
        let cell_of = |v: f64, k: usize| {
            (((v - origin[k]) / cell_m).floor().max(0.0) as usize).min(dims[k] - 1)
        };
        let mut counts = vec![0u32; dims[0] * dims[1] + 1];
        let mut ranges = Vec::with_capacity(prims.len());
        for p in &prims {
            let b = p.bounds_ne();
            let r = [
                cell_of(b[0], 0),
                cell_of(b[1], 1),
                cell_of(b[2], 0),
                cell_of(b[3], 1),
            ];
            for i in r[0]..=r[2] {
                for j in r[1]..=r[3] {
                    counts[i * dims[1] + j + 1] += 1;
                }
            }
            ranges.push(r);
        }
        for k in 1..counts.len() {
            counts[k] += counts[k - 1];
        }
        let mut fill = counts.clone();
        let mut indices = vec![0u32; *counts.last().unwrap_or(&0) as usize];
        for (pi, r) in ranges.iter().enumerate() {
            for i in r[0]..=r[2] {
                for j in r[1]..=r[3] {
                    let c = i * dims[1] + j;
                    indices[fill[c] as usize] = pi as u32;
                    fill[c] += 1;
                }
            }
        }
        Self {
            prims,
            origin,
            cell_m,
            dims,
            offsets: counts,
            indices,
        }
    }

    /// Casts a ray from `o` along unit `u` up to `t_max` against the ground plane (`down = 0`),
    /// the static primitives and `dynamic` (tested brute force). `None` means no return.
    pub(crate) fn cast(
        &self,
        o: &[f64; 3],
        u: &[f64; 3],
        t_max: f64,
        ray_key: u64,
        dynamic: &[Prim],
    ) -> Option<Hit> {
        let mut best = Hit {
            t: t_max,
            material: Material::Ground,
            cos_incidence: 0.0,
        };
        if u[2] > 1e-9 && o[2] < 0.0 {
            let tg = -o[2] / u[2];
            if tg < best.t {
                best = Hit {
                    t: tg,
                    material: Material::Ground,
                    cos_incidence: u[2],
                };
            }
        }
        for p in dynamic {
            test_prim(p, o, u, ray_key, &mut best);
        }
        // 2-D DDA (Amanatides-Woo) over the grid cells the ray's ground track crosses.
        let cell = self.cell_m;
        let gx = (o[0] - self.origin[0]) / cell;
        let gy = (o[1] - self.origin[1]) / cell;
        let (mut i, mut j) = (gx.floor() as i64, gy.floor() as i64);
        let horiz = (u[0] * u[0] + u[1] * u[1]).sqrt();
        let step = |d: f64| if d > 0.0 { 1i64 } else { -1 };
        let (si, sj) = (step(u[0]), step(u[1]));
        let t_delta = |d: f64| {
            if d.abs() < 1e-12 {
                f64::INFINITY
            } else {
                cell / d.abs()
            }
        };
        let (dti, dtj) = (t_delta(u[0]), t_delta(u[1]));
        let first = |g: f64, idx: i64, d: f64| {
            if d.abs() < 1e-12 {
                f64::INFINITY
            } else if d > 0.0 {
                ((idx + 1) as f64 - g) * cell / d
            } else {
                (g - idx as f64) * cell / -d
            }
        };
        let (mut ti, mut tj) = (first(gx, i, u[0]), first(gy, j, u[1]));
        loop {
            if i < 0 || j < 0 || i as usize >= self.dims[0] || j as usize >= self.dims[1] {
                break;
            }
            let c = i as usize * self.dims[1] + j as usize;
            for &pi in &self.indices[self.offsets[c] as usize..self.offsets[c + 1] as usize] {
                test_prim(&self.prims[pi as usize], o, u, ray_key, &mut best);
            }
            let t_exit = ti.min(tj);
            if best.t <= t_exit || horiz < 1e-9 || t_exit >= t_max {
                break;
            }
            if ti < tj {
                ti += dti;
                i += si;
            } else {
                tj += dtj;
                j += sj;
            }
        }
        (best.t < t_max).then_some(best)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_cylinder_sphere_and_ground_hits() {
        let prims = vec![
            yaw_box(10.0, 0.0, 0.0, [2.0, 2.0, 4.0], 0.3, Material::Brick),
            Prim {
                shape: Shape::VCyl {
                    c: [0.0, 10.0],
                    r: 0.5,
                    d_top: -5.0,
                    d_bot: 0.0,
                },
                material: Material::Bark,
                hit_prob: 1.0,
                id: 0,
            },
            Prim {
                shape: Shape::Sphere {
                    c: [-10.0, 0.0, -2.0],
                    r: 1.0,
                },
                material: Material::Foliage,
                hit_prob: 1.0,
                id: 0,
            },
        ];
        let scene = Scene::new(prims, 4.0);
        let o = [0.0, 0.0, -2.0];
        let h = scene.cast(&o, &[1.0, 0.0, 0.0], 50.0, 1, &[]).expect("box");
        assert!(
            h.t > 8.5 && h.t < 9.1 && h.material == Material::Brick,
            "{h:?}"
        );
        let h = scene.cast(&o, &[0.0, 1.0, 0.0], 50.0, 1, &[]).expect("cyl");
        assert!((h.t - 9.5).abs() < 1e-9 && h.material == Material::Bark);
        let h = scene
            .cast(&o, &[-1.0, 0.0, 0.0], 50.0, 1, &[])
            .expect("sphere");
        assert!((h.t - 9.0).abs() < 1e-9 && h.material == Material::Foliage);
        let s = 0.5f64.sqrt();
        let h = scene.cast(&o, &[0.0, -s, s], 50.0, 1, &[]).expect("ground");
        assert!((h.t - 2.0 / s).abs() < 1e-9 && h.material == Material::Ground);
        assert!(scene.cast(&o, &[0.0, -s, -s], 50.0, 1, &[]).is_none());
        // Beyond max range: nothing.
        assert!(scene.cast(&o, &[1.0, 0.0, 0.0], 5.0, 1, &[]).is_none());
    }

    #[test]
    fn grid_cast_matches_brute_force() {
        let mut prims = Vec::new();
        for k in 0..60 {
            let a = k as f64 * 0.7;
            prims.push(yaw_box(
                30.0 * a.cos(),
                30.0 * a.sin(),
                0.0,
                [3.0, 1.0 + (k % 3) as f64, 6.0],
                a,
                Material::Stone,
            ));
        }
        let scene = Scene::new(prims.clone(), 4.0);
        for k in 0..500 {
            let az = k as f64 * 0.0131;
            let el = -0.3 + (k % 7) as f64 * 0.05;
            let u = [az.cos() * el.cos(), az.sin() * el.cos(), -el.sin()];
            let o = [1.0, -2.0, -1.5];
            let mut best = Hit {
                t: 60.0,
                material: Material::Ground,
                cos_incidence: 0.0,
            };
            for p in &prims {
                test_prim(p, &o, &u, k, &mut best);
            }
            let grid = scene.cast(&o, &u, 60.0, k, &[]);
            let ground = if u[2] > 0.0 {
                1.5 / u[2]
            } else {
                f64::INFINITY
            };
            let expect = best.t.min(ground);
            match grid {
                Some(h) => assert!((h.t - expect).abs() < 1e-9, "ray {k}: {} vs {expect}", h.t),
                None => assert!(expect >= 60.0, "ray {k}: missed {expect}"),
            }
        }
    }
}
