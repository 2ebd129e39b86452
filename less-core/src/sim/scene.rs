//! Geometry the simulated LiDAR sees: primitives with a surface (semantic tag, instance, reflectance,
//! porosity), gathered in a BVH (obvhs CWBVH) for nearest-hit ray casting.

use glam::{Vec3, Vec3A};
use obvhs::{aabb::Aabb, cwbvh::CwBvh, ray::RayHit, BvhBuildParams};
use rand::Rng;

/// What a surface is, in the simulator's own vocabulary; each dataset flavour maps it to its raw label ids.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Sem {
    Road,
    LaneMarking,
    Parking,
    Sidewalk,
    OtherGround,
    Terrain,
    Building,
    Fence,
    Vegetation,
    Trunk,
    Pole,
    TrafficSign,
    Car,
    Truck,
    Bus,
    OtherVehicle,
    Trailer,
    ConstructionVehicle,
    Bicycle,
    Motorcycle,
    Person,
    /// Rider and ridden bicycle together, as SemanticKITTI labels them.
    Bicyclist,
    /// Rider and ridden motorcycle together.
    Motorcyclist,
    OtherStructure,
    OtherObject,
    Barrier,
    TrafficCone,
}

/// The material and identity shared by the primitives of one object part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    pub sem: Sem,
    /// Whether the object moves in this sequence (SemanticKITTI has moving-* raw ids).
    pub moving: bool,
    /// Object instance (unique in the sequence, 0 for stuff).
    pub instance: u32,
    /// Diffuse reflectance at normal incidence, 0..1 (becomes the remission channel).
    pub reflectance: f32,
    /// 0 for solid surfaces; else a porous volume (foliage, chain-link, spokes) that stops a ray with this
    /// rate per metre travelled inside it.
    pub extinction: f32,
}

/// A primitive in world coordinates (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    Tri {
        v0: Vec3,
        e1: Vec3,
        e2: Vec3,
    },
    /// A box of half extents `h` centred at `c`, rotated by `yaw` (given as cos, sin) about z.
    Box {
        c: Vec3,
        h: Vec3,
        cos: f32,
        sin: f32,
    },
    /// A vertical cylinder.
    Cyl {
        c: [f32; 2],
        r: f32,
        z0: f32,
        z1: f32,
    },
    /// An axis-aligned ellipsoid with radii `r`.
    Ellipsoid {
        c: Vec3,
        r: Vec3,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prim {
    pub shape: Shape,
    /// Index into the world's surface table.
    pub surf: u32,
}

/// The nearest hit of a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f32,
    /// Unit normal facing the ray (for porous volumes: against the ray).
    pub normal: Vec3,
    pub surf: u32,
}

impl Shape {
    pub fn aabb(&self) -> (Vec3, Vec3) {
        match *self {
            Shape::Tri { v0, e1, e2 } => {
                let (a, b) = (v0 + e1, v0 + e2);
                (v0.min(a).min(b), v0.max(a).max(b))
            }
            Shape::Box { c, h, cos, sin } => {
                let ex = (h.x * cos).abs() + (h.y * sin).abs();
                let ey = (h.x * sin).abs() + (h.y * cos).abs();
                let e = Vec3::new(ex, ey, h.z);
                (c - e, c + e)
            }
            Shape::Cyl { c, r, z0, z1 } => (Vec3::new(c[0] - r, c[1] - r, z0), Vec3::new(c[0] + r, c[1] + r, z1)),
            Shape::Ellipsoid { c, r } => (c - r, c + r),
        }
    }

    /// Entry and exit distance along the ray (direction of unit length) and the entry normal, if the ray meets
    /// the shape beyond `tmin`. Triangles have no volume: exit equals entry.
    pub fn intersect(&self, o: Vec3, d: Vec3, tmin: f32) -> Option<(f32, f32, Vec3)> {
        match *self {
            Shape::Tri { v0, e1, e2 } => {
                let p = d.cross(e2);
                let det = e1.dot(p);
                if det.abs() < 1e-12 {
                    return None;
                }
                let inv = 1.0 / det;
                let s = o - v0;
                let u = s.dot(p) * inv;
                if !(0.0..=1.0).contains(&u) {
                    return None;
                }
                let q = s.cross(e1);
                let v = d.dot(q) * inv;
                if v < 0.0 || u + v > 1.0 {
                    return None;
                }
                let t = e2.dot(q) * inv;
                if t <= tmin {
                    return None;
                }
                let n = e1.cross(e2).normalize();
                Some((t, t, if n.dot(d) > 0.0 { -n } else { n }))
            }
            Shape::Box { c, h, cos, sin } => {
                // Into the box frame: rotate by -yaw.
                let rel = o - c;
                let lo = Vec3::new(rel.x * cos + rel.y * sin, -rel.x * sin + rel.y * cos, rel.z);
                let ld = Vec3::new(d.x * cos + d.y * sin, -d.x * sin + d.y * cos, d.z);
                let inv = ld.recip();
                let t1 = (-h - lo) * inv;
                let t2 = (h - lo) * inv;
                let tn = t1.min(t2);
                let tf = t1.max(t2);
                let t_enter = tn.max_element();
                let t_exit = tf.min_element();
                if t_enter > t_exit || t_exit <= tmin {
                    return None;
                }
                let t = if t_enter > tmin { t_enter } else { tmin };
                // Normal of the entry face (the axis whose slab was entered last).
                let axis = if tn.x >= tn.y && tn.x >= tn.z {
                    0
                } else if tn.y >= tn.z {
                    1
                } else {
                    2
                };
                let sign = -ld[axis].signum();
                let ln = match axis {
                    0 => Vec3::new(sign, 0.0, 0.0),
                    1 => Vec3::new(0.0, sign, 0.0),
                    _ => Vec3::new(0.0, 0.0, sign),
                };
                let n = Vec3::new(ln.x * cos - ln.y * sin, ln.x * sin + ln.y * cos, ln.z);
                Some((t, t_exit, n))
            }
            Shape::Cyl { c, r, z0, z1 } => {
                let (ox, oy) = (o.x - c[0], o.y - c[1]);
                let a = d.x * d.x + d.y * d.y;
                // Slab in z.
                let (mut tz0, mut tz1) = if d.z.abs() < 1e-12 {
                    if o.z < z0 || o.z > z1 {
                        return None;
                    }
                    (f32::NEG_INFINITY, f32::INFINITY)
                } else {
                    let (a0, a1) = ((z0 - o.z) / d.z, (z1 - o.z) / d.z);
                    (a0.min(a1), a0.max(a1))
                };
                // Infinite cylinder in xy.
                let (tc0, tc1) = if a < 1e-12 {
                    if ox * ox + oy * oy > r * r {
                        return None;
                    }
                    (f32::NEG_INFINITY, f32::INFINITY)
                } else {
                    let b = ox * d.x + oy * d.y;
                    let cc = ox * ox + oy * oy - r * r;
                    let disc = b * b - a * cc;
                    if disc < 0.0 {
                        return None;
                    }
                    let sq = disc.sqrt();
                    ((-b - sq) / a, (-b + sq) / a)
                };
                let side_enters_last = tc0 > tz0;
                tz0 = tz0.max(tc0);
                tz1 = tz1.min(tc1);
                if tz0 > tz1 || tz1 <= tmin {
                    return None;
                }
                let t = tz0.max(tmin);
                let n = if side_enters_last {
                    let p = o + d * t;
                    Vec3::new(p.x - c[0], p.y - c[1], 0.0).normalize_or_zero()
                } else {
                    Vec3::new(0.0, 0.0, -d.z.signum())
                };
                Some((t, tz1, n))
            }
            Shape::Ellipsoid { c, r } => {
                let inv = r.recip();
                let lo = (o - c) * inv;
                let ld = d * inv;
                let a = ld.dot(ld);
                let b = lo.dot(ld);
                let cc = lo.dot(lo) - 1.0;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let (t0, t1) = ((-b - sq) / a, (-b + sq) / a);
                if t1 <= tmin {
                    return None;
                }
                let t = t0.max(tmin);
                let p = lo + ld * t;
                let n = (p * inv).normalize_or_zero();
                Some((t, t1, n))
            }
        }
    }
}

/// A set of primitives with a BVH over them.
pub struct Scene {
    prims: Vec<Prim>,
    bvh: Option<CwBvh>,
}

impl Scene {
    pub fn new(prims: Vec<Prim>) -> Scene {
        if prims.is_empty() {
            return Scene { prims, bvh: None };
        }
        let aabbs: Vec<Aabb> = prims
            .iter()
            .map(|p| {
                // Padded: flat primitives (ground, paint) have zero-thickness boxes, which the quantised
                // node bounds and axis-parallel rays handle badly.
                let (lo, hi) = p.shape.aabb();
                Aabb::new(Vec3A::from(lo - 1e-3), Vec3A::from(hi + 1e-3))
            })
            .collect();
        let bvh = obvhs::cwbvh::builder::build_cwbvh(
            &aabbs,
            BvhBuildParams::fast_build(),
            &mut std::time::Duration::default(),
        );
        Scene { prims, bvh: Some(bvh) }
    }

    pub fn len(&self) -> usize {
        self.prims.len()
    }

    pub fn is_empty(&self) -> bool {
        self.prims.is_empty()
    }

    /// Nearest hit of the ray `o + t d` (unit `d`) with `t` in (0, tmax). Porous surfaces stop the ray at an
    /// exponentially distributed depth drawn from `rng`, or let it through.
    pub fn cast<R: Rng>(&self, o: Vec3, d: Vec3, tmax: f32, surfaces: &[Surface], rng: &mut R) -> Option<Hit> {
        let bvh = self.bvh.as_ref()?;
        // -0.0 + 0.0 = +0.0: obvhs takes the sign of a zero component two ways (signum for the inverse,
        // `< 0.0` for the octant), and a negative zero makes it miss.
        let d = d + Vec3::ZERO;
        let ray = obvhs::ray::Ray::new(Vec3A::from(o), Vec3A::from(d), 0.0, tmax);
        let mut hit = RayHit::none();
        let mut best_normal = Vec3::ZERO;
        let mut best_surf = 0u32;
        bvh.ray_traverse(ray, &mut hit, |ray, id| {
            let prim = &self.prims[bvh.primitive_indices[id] as usize];
            let Some((t0, t1, n)) = prim.shape.intersect(o, d, 1e-4) else {
                return f32::INFINITY;
            };
            if t0 >= ray.tmax {
                return f32::INFINITY;
            }
            let surf = &surfaces[prim.surf as usize];
            // A sensor inside a solid (an agent driving through the ego) sees out of it, not its inside.
            if surf.extinction == 0.0 && t0 <= 1e-4 {
                return f32::INFINITY;
            }
            let (t, n) = if surf.extinction > 0.0 {
                let u: f32 = rng.random::<f32>().max(1e-12);
                let depth = -u.ln() / surf.extinction;
                if t0 + depth > t1 {
                    return f32::INFINITY;
                }
                (t0 + depth, -d)
            } else {
                (t0, n)
            };
            if t < ray.tmax {
                best_normal = n;
                best_surf = prim.surf;
            }
            t
        });
        (hit.t < tmax).then_some(Hit { t: hit.t, normal: best_normal, surf: best_surf })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn solid(sem: Sem) -> Surface {
        Surface { sem, moving: false, instance: 0, reflectance: 0.5, extinction: 0.0 }
    }

    #[test]
    fn nearest_hit_among_shapes() {
        let surfaces = vec![solid(Sem::Building), solid(Sem::Pole), solid(Sem::Vegetation), solid(Sem::Road)];
        let prims = vec![
            // A wall 10 m ahead, rotated 90 degrees (so its long side faces the ray).
            Prim {
                shape: Shape::Box { c: Vec3::new(10.0, 0.0, 0.0), h: Vec3::new(5.0, 0.5, 3.0), cos: 0.0, sin: 1.0 },
                surf: 0,
            },
            // A pole 5 m ahead.
            Prim { shape: Shape::Cyl { c: [5.0, 0.0], r: 0.2, z0: -1.0, z1: 4.0 }, surf: 1 },
            // A bush behind the wall.
            Prim { shape: Shape::Ellipsoid { c: Vec3::new(20.0, 0.0, 0.0), r: Vec3::splat(1.0) }, surf: 2 },
            // Ground triangle under everything.
            Prim {
                shape: Shape::Tri {
                    v0: Vec3::new(-50.0, -50.0, -1.7),
                    e1: Vec3::new(200.0, 0.0, 0.0),
                    e2: Vec3::new(0.0, 200.0, 0.0),
                },
                surf: 3,
            },
        ];
        let scene = Scene::new(prims);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let h = scene.cast(Vec3::ZERO, Vec3::X, 100.0, &surfaces, &mut rng).unwrap();
        assert_eq!(h.surf, 1);
        assert!((h.t - 4.8).abs() < 1e-4, "pole surface at 4.8 m, got {}", h.t);
        assert!((h.normal - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-4);
        // Aside the pole the wall is hit at x = 9.5.
        let d = Vec3::new(1.0, 0.1, 0.0).normalize();
        let h = scene.cast(Vec3::ZERO, d, 100.0, &surfaces, &mut rng).unwrap();
        assert_eq!(h.surf, 0);
        assert!((h.t * d.x - 9.5).abs() < 1e-3);
        // Down to the ground: 1.7 m below.
        let h = scene.cast(Vec3::ZERO, -Vec3::Z, 100.0, &surfaces, &mut rng).unwrap();
        assert_eq!(h.surf, 3);
        assert!((h.t - 1.7).abs() < 1e-5);
        // Up into the sky: nothing.
        assert!(scene.cast(Vec3::ZERO, Vec3::Z, 100.0, &surfaces, &mut rng).is_none());
    }

    #[test]
    fn porous_volume_lets_the_expected_share_through() {
        // A slab of foliage 1 m thick with extinction 1/m stops exp(-1) ~ 63% of rays... and passes 37%.
        let mut s = solid(Sem::Vegetation);
        s.extinction = 1.0;
        let scene = Scene::new(vec![Prim {
            shape: Shape::Box { c: Vec3::new(5.0, 0.0, 0.0), h: Vec3::new(0.5, 10.0, 10.0), cos: 1.0, sin: 0.0 },
            surf: 0,
        }]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let n = 20_000;
        let mut through = 0;
        for _ in 0..n {
            match scene.cast(Vec3::ZERO, Vec3::X, 100.0, &[s], &mut rng) {
                None => through += 1,
                Some(h) => assert!(h.t >= 4.5 && h.t <= 5.5),
            }
        }
        let share = through as f64 / n as f64;
        assert!((share - (-1.0f64).exp()).abs() < 0.015, "share through {share}");
    }
}
