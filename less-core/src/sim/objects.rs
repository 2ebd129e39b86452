//! Procedural object models in a local frame (x forward, y left, z up, origin on the ground under the
//! object's centre). Sizes follow paper/sensors-and-scenes.md.

use glam::Vec3;
use rand::Rng;

use super::scene::{Prim, Sem, Shape, Surface};

/// A primitive in an object's local frame, with the surface it belongs to.
#[derive(Clone, Copy, Debug)]
pub struct Part {
    pub shape: Shape,
    pub surf: u32,
}

/// Where an object stands: ground point and heading.
#[derive(Clone, Copy, Debug)]
pub struct Place {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub yaw: f32,
}

impl Place {
    /// The object's parts in world coordinates.
    pub fn apply(&self, parts: &[Part], out: &mut Vec<Prim>) {
        let (s, c) = self.yaw.sin_cos();
        let rot = |v: Vec3| Vec3::new(v.x * c - v.y * s, v.x * s + v.y * c, v.z);
        let t = Vec3::new(self.x, self.y, self.z);
        for p in parts {
            let shape = match p.shape {
                Shape::Tri { v0, e1, e2 } => Shape::Tri { v0: rot(v0) + t, e1: rot(e1), e2: rot(e2) },
                Shape::Box { c: bc, h, cos, sin } => {
                    // Compose the part's own yaw with the placement's.
                    Shape::Box { c: rot(bc) + t, h, cos: cos * c - sin * s, sin: sin * c + cos * s }
                }
                Shape::Cyl { c: cc, r, z0, z1 } => {
                    let w = rot(Vec3::new(cc[0], cc[1], 0.0)) + t;
                    Shape::Cyl { c: [w.x, w.y], r, z0: z0 + t.z, z1: z1 + t.z }
                }
                Shape::Ellipsoid { c: ec, r } => {
                    // Axis-aligned: a quarter turn swaps the horizontal radii; other yaws keep the larger one
                    // on both axes so the volume still covers the object.
                    let r = if s.abs() > 0.92 {
                        Vec3::new(r.y, r.x, r.z)
                    } else if s.abs() > 0.38 {
                        let m = r.x.max(r.y);
                        Vec3::new(m, m, r.z)
                    } else {
                        r
                    };
                    Shape::Ellipsoid { c: rot(ec) + t, r }
                }
            };
            out.push(Prim { shape, surf: p.surf });
        }
    }
}

/// The world's surface table; every object part gets its own entry (it carries the instance id).
#[derive(Default)]
pub struct Surfaces {
    pub list: Vec<Surface>,
}

impl Surfaces {
    pub fn add(&mut self, sem: Sem, instance: u32, reflectance: f32, extinction: f32) -> u32 {
        self.list.push(Surface { sem, moving: false, instance, reflectance, extinction });
        (self.list.len() - 1) as u32
    }

    /// Mark every surface of `parts` as belonging to a moving object.
    pub fn set_moving(&mut self, parts: &[Part]) {
        for p in parts {
            self.list[p.surf as usize].moving = true;
        }
    }
}

/// An axis-aligned local box from its centre and full size.
pub fn bx(center: [f32; 3], size: [f32; 3]) -> Shape {
    Shape::Box { c: Vec3::from(center), h: Vec3::from(size) * 0.5, cos: 1.0, sin: 0.0 }
}

fn part(shape: Shape, surf: u32) -> Part {
    Part { shape, surf }
}

/// Passenger car: body with ground clearance, cabin, four wheels. Length about 4.5 m.
pub fn car<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(3.9..4.9f32);
    let w = rng.random_range(1.7..1.9f32);
    let h = rng.random_range(1.4..1.6f32);
    let paint = sf.add(sem, inst, rng.random_range(0.05..0.6), 0.0);
    let glass = sf.add(sem, inst, 0.05, 0.0);
    let tyre = sf.add(sem, inst, 0.08, 0.0);
    let mut v = vec![
        part(bx([0.0, 0.0, 0.62], [l, w, 0.8]), paint),
        part(bx([-0.2, 0.0, 0.02 + (h + 1.02) / 2.0], [l * 0.55, w * 0.9, h - 1.02]), glass),
    ];
    for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        v.push(part(bx([sx * (l / 2.0 - 0.75), sy * (w / 2.0 - 0.12), 0.32], [0.64, 0.22, 0.64]), tyre));
    }
    v
}

/// Truck: cab and cargo box, 6 to 12 m long.
pub fn truck<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(6.0..11.0f32);
    let h = rng.random_range(3.0..3.8f32);
    let s = sf.add(sem, inst, rng.random_range(0.2..0.6), 0.0);
    vec![
        part(bx([l / 2.0 - 1.1, 0.0, 1.6], [2.2, 2.4, 2.6]), s),
        part(bx([-1.1, 0.0, 0.5 + h / 2.0], [l - 2.2, 2.5, h - 0.5]), s),
        part(bx([0.0, 0.0, 0.45], [l * 0.9, 2.2, 0.5]), s),
    ]
}

/// Bus, tram or other long vehicle: one long box, 10 to 14 m.
pub fn bus<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(9.0..14.0f32);
    let s = sf.add(sem, inst, rng.random_range(0.2..0.5), 0.0);
    vec![part(bx([0.0, 0.0, 0.35 + 1.5], [l, 2.5, 3.0]), s)]
}

/// Van or small other-vehicle: 5 to 6 m box.
pub fn van<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(4.8..6.2f32);
    let s = sf.add(sem, inst, rng.random_range(0.2..0.6), 0.0);
    vec![part(bx([0.0, 0.0, 0.3 + 1.05], [l, 2.0, 2.1]), s)]
}

/// Trailer: flat bed and box, no cab.
pub fn trailer<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(4.0..9.0f32);
    let s = sf.add(sem, inst, rng.random_range(0.2..0.5), 0.0);
    vec![part(bx([0.0, 0.0, 0.9 + 1.2], [l, 2.4, 2.4]), s), part(bx([0.0, 0.0, 0.7], [l, 2.2, 0.4]), s)]
}

/// Construction vehicle: tracked body with an arm.
pub fn construction_vehicle<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.3..0.7), 0.0);
    vec![
        part(bx([0.0, 0.0, 0.5], [4.5, 2.6, 1.0]), s),
        part(bx([-0.3, 0.0, 1.8], [3.0, 2.4, 1.6]), s),
        part(Shape::Box { c: Vec3::new(2.2, 0.0, 2.4), h: Vec3::new(1.6, 0.2, 0.2), cos: 1.0, sin: 0.0 }, s),
    ]
}

/// Pedestrian of height `h` (about 1.75 m): legs, torso, arms and head.
pub fn person_parts(surf: u32, h: f32, base: [f32; 3]) -> Vec<Part> {
    let k = h / 1.75;
    let [bx0, by0, bz0] = base;
    let mut v = Vec::new();
    for sy in [-0.1f32, 0.1] {
        v.push(part(Shape::Cyl { c: [bx0, by0 + sy * k], r: 0.075 * k, z0: bz0, z1: bz0 + 0.85 * k }, surf));
    }
    v.push(part(bx([bx0, by0, bz0 + 1.15 * k], [0.25 * k, 0.42 * k, 0.62 * k]), surf));
    for sy in [-0.26f32, 0.26] {
        v.push(part(bx([bx0, by0 + sy * k, bz0 + 1.1 * k], [0.12 * k, 0.1 * k, 0.6 * k]), surf));
    }
    v.push(part(Shape::Ellipsoid { c: Vec3::new(bx0, by0, bz0 + 1.62 * k), r: Vec3::splat(0.12 * k) }, surf));
    v
}

pub fn person<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.1..0.5), 0.0);
    person_parts(s, rng.random_range(1.55..1.9), [0.0, 0.0, 0.0])
}

/// Bicycle (1.8 x 0.6 x 1.1 m): spoked wheels are porous, the frame thin.
pub fn bicycle_parts(surf: u32, spokes: u32) -> Vec<Part> {
    vec![
        part(bx([0.55, 0.0, 0.35], [0.7, 0.05, 0.7]), spokes),
        part(bx([-0.55, 0.0, 0.35], [0.7, 0.05, 0.7]), spokes),
        part(bx([0.0, 0.0, 0.62], [0.95, 0.05, 0.06]), surf),
        part(bx([0.1, 0.0, 0.48], [0.7, 0.05, 0.05]), surf),
        part(bx([-0.3, 0.0, 0.7], [0.06, 0.05, 0.55]), surf),
        part(bx([-0.3, 0.0, 0.97], [0.25, 0.12, 0.06]), surf),
        part(bx([0.5, 0.0, 1.05], [0.06, 0.6, 0.05]), surf),
        part(bx([0.5, 0.0, 0.8], [0.05, 0.05, 0.5]), surf),
    ]
}

pub fn bicycle<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.15..0.5), 0.0);
    let sp = sf.add(sem, inst, 0.3, 6.0);
    bicycle_parts(s, sp)
}

/// Motorcycle (2.1 x 0.8 x 1.2 m).
pub fn motorcycle_parts(surf: u32) -> Vec<Part> {
    vec![
        part(bx([0.75, 0.0, 0.32], [0.64, 0.14, 0.64]), surf),
        part(bx([-0.75, 0.0, 0.32], [0.64, 0.16, 0.64]), surf),
        part(bx([0.0, 0.0, 0.62], [1.3, 0.42, 0.5]), surf),
        part(bx([-0.25, 0.0, 0.92], [0.7, 0.3, 0.15]), surf),
        part(bx([0.6, 0.0, 1.1], [0.1, 0.78, 0.08]), surf),
    ]
}

pub fn motorcycle<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.1..0.6), 0.0);
    motorcycle_parts(s)
}

/// A rider on a bicycle or motorcycle; SemanticKITTI labels rider and vehicle with one class.
pub fn rider<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32, motor: bool) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.1..0.5), 0.0);
    let mut v = if motor {
        motorcycle_parts(s)
    } else {
        let sp = sf.add(sem, inst, 0.3, 6.0);
        bicycle_parts(s, sp)
    };
    // Seated: torso and head above the seat, legs down to the pedals.
    let seat = if motor { 0.95 } else { 1.0 };
    v.push(part(bx([-0.2, 0.0, seat + 0.32], [0.3, 0.4, 0.62]), s));
    v.push(part(Shape::Ellipsoid { c: Vec3::new(-0.1, 0.0, seat + 0.78), r: Vec3::splat(0.13) }, s));
    for sy in [-0.14f32, 0.14] {
        v.push(part(bx([0.0, sy, seat - 0.3], [0.14, 0.12, 0.62]), s));
    }
    v
}

/// A tree: trunk (its own class) under a porous crown of 3 to 8 m.
pub fn tree<R: Rng>(rng: &mut R, sf: &mut Surfaces, big: bool) -> Vec<Part> {
    // sensors-and-scenes.md: trunk 0.2 to 0.6 m across under a crown of 3 to 8 m.
    let trunk_r = rng.random_range(0.1..0.25f32) * if big { 1.0 } else { 0.6 };
    let crown_r = if big { rng.random_range(2.5..4.0f32) } else { rng.random_range(1.5..2.5f32) };
    let trunk_h = rng.random_range(1.0..2.2f32) + if big { 0.6 } else { 0.0 };
    let bark = sf.add(Sem::Trunk, 0, rng.random_range(0.15..0.35), 0.0);
    let leaves = sf.add(Sem::Vegetation, 0, rng.random_range(0.3..0.55), rng.random_range(1.2..3.0));
    let cz = trunk_h + crown_r * 0.8;
    vec![
        part(Shape::Cyl { c: [0.0, 0.0], r: trunk_r, z0: 0.0, z1: trunk_h + crown_r * 0.5 }, bark),
        part(Shape::Ellipsoid { c: Vec3::new(0.0, 0.0, cz), r: Vec3::new(crown_r, crown_r, crown_r * 0.85) }, leaves),
    ]
}

/// A bush: porous half-buried ellipsoid.
pub fn bush<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let r = rng.random_range(0.5..1.4f32);
    let leaves = sf.add(Sem::Vegetation, 0, rng.random_range(0.3..0.55), rng.random_range(2.0..5.0));
    vec![part(Shape::Ellipsoid { c: Vec3::new(0.0, 0.0, r * 0.4), r: Vec3::new(r, r * 0.8, r * 0.9) }, leaves)]
}

/// Street lamp: pole with an arm over the road (+x).
pub fn lamp<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let h = rng.random_range(6.0..9.0f32);
    let s = sf.add(Sem::Pole, 0, rng.random_range(0.25..0.45), 0.0);
    vec![
        part(Shape::Cyl { c: [0.0, 0.0], r: rng.random_range(0.08..0.15), z0: 0.0, z1: h }, s),
        part(bx([0.8, 0.0, h - 0.1], [1.6, 0.12, 0.12]), s),
    ]
}

/// Traffic sign: thin pole and a retro-reflective plate facing +x.
pub fn sign<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let h = rng.random_range(2.0..3.0f32);
    let w = rng.random_range(0.6..0.9f32);
    let pole = sf.add(Sem::Pole, 0, 0.35, 0.0);
    let plate = sf.add(Sem::TrafficSign, 0, rng.random_range(0.85..1.0), 0.0);
    vec![
        part(Shape::Cyl { c: [0.0, 0.0], r: 0.04, z0: 0.0, z1: h + w * 0.5 }, pole),
        part(bx([0.06, 0.0, h + w * 0.5], [0.03, w, w]), plate),
    ]
}

/// A straight fence segment along local x of length `l`; chain-link fences are porous.
pub fn fence<R: Rng>(rng: &mut R, sf: &mut Surfaces, l: f32) -> Vec<Part> {
    let h = rng.random_range(0.9..2.0f32);
    let porous = rng.random_bool(0.4);
    let s = sf.add(Sem::Fence, 0, rng.random_range(0.2..0.45), if porous { 25.0 } else { 0.0 });
    vec![part(bx([0.0, 0.0, h / 2.0], [l, 0.05, h]), s)]
}

/// A hedge along local x.
pub fn hedge<R: Rng>(rng: &mut R, sf: &mut Surfaces, l: f32) -> Vec<Part> {
    let h = rng.random_range(0.8..2.2f32);
    let w = rng.random_range(0.6..1.2f32);
    let s = sf.add(Sem::Vegetation, 0, rng.random_range(0.3..0.55), rng.random_range(2.5..5.0));
    vec![part(bx([0.0, 0.0, h / 2.0], [l, w, h]), s)]
}

/// A building of footprint `l` x `d` (x along the street) and height `h`, facade at local y = 0 facing -y.
pub fn building<R: Rng>(rng: &mut R, sf: &mut Surfaces, l: f32, d: f32, h: f32) -> Vec<Part> {
    let s = sf.add(Sem::Building, 0, rng.random_range(0.15..0.5), 0.0);
    let mut v = vec![part(bx([0.0, d / 2.0, h / 2.0], [l, d, h]), s)];
    // Balconies or bay windows break up some facades.
    if rng.random_bool(0.35) && h > 6.0 {
        let mut z = 3.5;
        while z < h - 1.0 {
            v.push(part(bx([0.0, -0.6, z], [l * 0.8, 1.2, 0.2]), s));
            z += 3.0;
        }
    }
    v
}

/// Small clutter SemanticKITTI leaves unlabelled: bins, benches, bollards (other-object).
pub fn clutter<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let s = sf.add(Sem::OtherObject, 0, rng.random_range(0.1..0.5), 0.0);
    match rng.random_range(0..3) {
        0 => vec![part(bx([0.0, 0.0, 0.5], [0.6, 0.6, 1.0]), s)],
        1 => vec![part(bx([0.0, 0.0, 0.45], [1.8, 0.5, 0.9]), s)],
        _ => vec![part(Shape::Cyl { c: [0.0, 0.0], r: 0.1, z0: 0.0, z1: 0.9 }, s)],
    }
}

/// A bus shelter or kiosk (other-structure).
pub fn shelter<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let s = sf.add(Sem::OtherStructure, 0, rng.random_range(0.1..0.4), 0.0);
    vec![
        part(bx([0.0, 0.7, 1.2], [3.5, 0.05, 2.4]), s),
        part(bx([0.0, 0.0, 2.45], [3.6, 1.6, 0.1]), s),
        part(bx([-1.75, 0.0, 1.2], [0.05, 1.5, 2.4]), s),
    ]
}

/// A jersey barrier or traffic cone (construction zones).
pub fn barrier<R: Rng>(rng: &mut R, sf: &mut Surfaces, l: f32) -> Vec<Part> {
    let s = sf.add(Sem::Barrier, 0, rng.random_range(0.3..0.6), 0.0);
    vec![part(bx([0.0, 0.0, 0.45], [l, 0.5, 0.9]), s)]
}

pub fn cone<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let s = sf.add(Sem::TrafficCone, 0, rng.random_range(0.7..0.95), 0.0);
    vec![part(Shape::Cyl { c: [0.0, 0.0], r: 0.15, z0: 0.0, z1: 0.7 }, s)]
}
