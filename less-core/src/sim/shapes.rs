//! The shaped edition of the procedural object models: the same models as [`super::objects`], with the same
//! names, arguments, local frame (x forward, y left, z up, origin on the ground under the object's centre),
//! surfaces, reflectance ranges and porosity, built so that a LiDAR scan shows each object's kind in its
//! outline rather than a box. A car has a side profile with a low nose, a raked windscreen, a roof and wheel
//! arches over round wheels; a person has legs, arms and a head in a pose; a bicycle has rims, spokes and a
//! frame; a building has piers, recessed windows, a door and balconies.
//!
//! `objects.rs` stays the frozen legacy edition (its output is pinned by existing run keys); a world picks
//! one edition and calls the same function names in either.
//!
//! Geometry: triangle meshes (outlines extruded into prisms, polygonal wheels, quads, thin limbs) where a
//! box cannot follow the outline, and the scene's own primitives (yawed boxes, vertical cylinders, spheres)
//! wherever they do the job, since a box is one primitive and has a volume. Triangles have no volume, so a
//! porous surface (foliage, chain-link, spokes) is only ever given to a box or an ellipsoid, never to a
//! triangle. Ellipsoids have equal horizontal radii, so that [`Place`](super::objects::Place) turns them
//! exactly. Primitive counts stay moderate (a car about 110, a person at most 22, a building at most a few
//! hundred) because the world holds thousands of objects and the ray caster must stay fast.
//!
//! Every model draws only from the generator it is given, so a seed gives the same parts.

use std::f32::consts::TAU;

use glam::Vec3;
use rand::Rng;

use super::objects::{bx, Part, Surfaces};
use super::scene::{Sem, Shape};

// ---------------------------------------------------------------------------------------------------------
// Mesh helpers.

fn part(shape: Shape, surf: u32) -> Part {
    Part { shape, surf }
}

fn v3(x: f32, y: f32, z: f32) -> Vec3 {
    Vec3::new(x, y, z)
}

/// An axis-aligned box from its extent on each axis.
fn span(x: [f32; 2], y: [f32; 2], z: [f32; 2]) -> Shape {
    bx([(x[0] + x[1]) * 0.5, (y[0] + y[1]) * 0.5, (z[0] + z[1]) * 0.5], [x[1] - x[0], y[1] - y[0], z[1] - z[0]])
}

/// A box of full size `size` centred at `c`, turned by `yaw` about z.
fn ybx(c: Vec3, size: [f32; 3], yaw: f32) -> Shape {
    let (s, co) = yaw.sin_cos();
    Shape::Box { c, h: Vec3::from(size) * 0.5, cos: co, sin: s }
}

fn cyl(x: f32, y: f32, r: f32, z0: f32, z1: f32) -> Shape {
    Shape::Cyl { c: [x, y], r, z0, z1 }
}

/// An ellipsoid with equal horizontal radii, which `Place` turns exactly.
fn blob(c: Vec3, rh: f32, rz: f32) -> Shape {
    Shape::Ellipsoid { c, r: Vec3::new(rh, rh, rz) }
}

/// Triangle a-b-c (the ray caster hits a triangle from both sides).
fn tri(out: &mut Vec<Part>, a: Vec3, b: Vec3, c: Vec3, surf: u32) {
    out.push(part(Shape::Tri { v0: a, e1: b - a, e2: c - a }, surf));
}

/// Planar quad a-b-c-d (in order round its edge) as two triangles.
fn quad(out: &mut Vec<Part>, a: Vec3, b: Vec3, c: Vec3, d: Vec3, surf: u32) {
    tri(out, a, b, c, surf);
    tri(out, a, c, d, surf);
}

/// Convex planar polygon as triangles, zig-zagging across it (0, 1, n-1, 2, n-2, ...) rather than fanning
/// from one corner: compact triangles whose bounding boxes overlap less, so fewer ray tests in the BVH.
fn fan(out: &mut Vec<Part>, poly: &[Vec3], surf: u32) {
    let n = poly.len();
    if n < 3 {
        return;
    }
    let (mut lo, mut hi) = (1usize, n - 1);
    let mut prev = (0usize, 1usize);
    let mut take_lo = false;
    lo += 1;
    while lo <= hi {
        let next = if take_lo { lo } else { hi };
        tri(out, poly[prev.0], poly[prev.1], poly[next], surf);
        prev = (prev.1, next);
        if take_lo {
            lo += 1;
        } else {
            hi -= 1;
        }
        take_lo = !take_lo;
    }
}

/// Points of a regular `n`-gon of circumradius `r` round `c` in the plane spanned by the unit vectors `u`
/// and `w`, the first at angle `phase` (radians) from `u`.
fn ngon(c: Vec3, r: f32, n: usize, u: Vec3, w: Vec3, phase: f32) -> Vec<Vec3> {
    (0..n)
        .map(|k| {
            let a = phase + TAU * k as f32 / n as f32;
            c + r * (a.cos() * u + a.sin() * w)
        })
        .collect()
}

fn cross2(a: [f32; 2], b: [f32; 2], c: [f32; 2]) -> f32 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Ear-clipping triangulation of a simple polygon (either orientation): indices of its triangles, counter-
/// clockwise. Of the ears it clips the one with the shortest new edge first, which keeps triangles compact
/// (long slivers across an outline would overlap in the BVH and cost every ray near them).
fn triangulate(p: &[[f32; 2]]) -> Vec<[usize; 3]> {
    let n = p.len();
    let area: f32 = (0..n).map(|i| cross2([0.0, 0.0], p[i], p[(i + 1) % n])).sum();
    let mut idx: Vec<usize> = (0..n).collect();
    if area < 0.0 {
        idx.reverse();
    }
    let inside = |q: [f32; 2], a: [f32; 2], b: [f32; 2], c: [f32; 2]| {
        cross2(a, b, q) >= -1e-7 && cross2(b, c, q) >= -1e-7 && cross2(c, a, q) >= -1e-7
    };
    let mut out = Vec::with_capacity(n.saturating_sub(2));
    while idx.len() > 3 {
        let m = idx.len();
        let corner = |i: usize| (idx[(i + m - 1) % m], idx[i], idx[(i + 1) % m]);
        let d2 = |i: usize| {
            let (a, _, c) = corner(i);
            (p[a][0] - p[c][0]).powi(2) + (p[a][1] - p[c][1]).powi(2)
        };
        let ear = (0..m)
            .filter(|&i| {
                let (a, b, c) = corner(i);
                cross2(p[a], p[b], p[c]) > 1e-7
                    && !idx.iter().any(|&j| j != a && j != b && j != c && inside(p[j], p[a], p[b], p[c]))
            })
            .min_by(|&i, &j| d2(i).total_cmp(&d2(j)));
        if let Some(i) = ear {
            let (a, b, c) = corner(i);
            out.push([a, b, c]);
            idx.remove(i);
        } else if let Some(i) = (0..m).find(|&i| {
            let (a, b, c) = corner(i);
            cross2(p[a], p[b], p[c]).abs() <= 1e-7
        }) {
            // A straight corner (three points on a line) covers no area: drop it.
            idx.remove(i);
        } else {
            // Not a simple polygon; none of the outlines here is one.
            break;
        }
    }
    if idx.len() == 3 {
        out.push([idx[0], idx[1], idx[2]]);
    }
    out
}

/// A closed 2-D outline with the surface of the wall that runs from each vertex to the next (`None` leaves
/// that face open: undersides no sensor on a car roof can see, faces hidden under another part).
struct Outline {
    pts: Vec<[f32; 2]>,
    walls: Vec<Option<u32>>,
}

impl Outline {
    fn new() -> Outline {
        Outline { pts: Vec::new(), walls: Vec::new() }
    }

    fn to(&mut self, u: f32, v: f32, wall: Option<u32>) {
        self.pts.push([u, v]);
        self.walls.push(wall);
    }

    /// Cut up over a wheel centred at (`xa`, `zw`): from the line z = `z_line` at `xa - ra` over three points
    /// of the circle of radius `ra` and back down at `xa + ra`. The arch's faces get `wall`, the edge that
    /// leaves it `after`.
    fn arch(&mut self, xa: f32, zw: f32, ra: f32, z_line: f32, wall: Option<u32>, after: Option<u32>) {
        self.to(xa - ra, z_line, wall);
        for deg in [150.0f32, 90.0, 30.0] {
            let a = deg.to_radians();
            self.to(xa + ra * a.cos(), zw + ra * a.sin(), wall);
        }
        self.to(xa + ra, z_line, after);
    }
}

/// Extrude an outline into a prism between `s[0]` and `s[1]`; `at(u, v, s)` places an outline point in 3-D.
/// Both caps get `cap` (None: open ends), each side wall its outline edge's surface.
fn extrude(out: &mut Vec<Part>, o: &Outline, s: [f32; 2], at: impl Fn(f32, f32, f32) -> Vec3, cap: Option<u32>) {
    let n = o.pts.len();
    let p = |i: usize, s: f32| at(o.pts[i][0], o.pts[i][1], s);
    if let Some(c) = cap {
        for [a, b, d] in triangulate(&o.pts) {
            for sv in s {
                tri(out, p(a, sv), p(b, sv), p(d, sv), c);
            }
        }
    }
    for i in 0..n {
        if let Some(w) = o.walls[i] {
            let j = (i + 1) % n;
            quad(out, p(i, s[0]), p(j, s[0]), p(j, s[1]), p(i, s[1]), w);
        }
    }
}

/// Outline in the side view (u = x, v = z), extruded across y.
fn side(u: f32, v: f32, s: f32) -> Vec3 {
    v3(u, s, v)
}

/// Outline in the cross-section (u = y, v = z), extruded along x.
fn section(u: f32, v: f32, s: f32) -> Vec3 {
    v3(s, u, v)
}

/// A wheel turning about an axis along y, centred at (x, z): a `sides`-gon disc of radius `r` in the plane
/// y = `face` (the side a sensor sees) and, for the tread seen end-on, two crossed boxes inside the disc,
/// `width` wide about y = `yc`. 10 primitives for ten sides, where a closed prism would take 36.
#[allow(clippy::too_many_arguments)]
fn wheel(out: &mut Vec<Part>, x: f32, z: f32, r: f32, yc: f32, width: f32, face: f32, sides: usize, surf: u32) {
    // A vertex at the bottom, on the ground.
    let poly = ngon(v3(x, face, z), r, sides, Vec3::X, Vec3::Z, -TAU / 4.0);
    fan(out, &poly, surf);
    out.push(part(bx([x, yc, z], [1.9 * r, width, 0.6 * r]), surf));
    out.push(part(bx([x, yc, z], [0.6 * r, width, 1.9 * r]), surf));
}

/// A flat ring in the plane y = `y` (a bicycle's tyre and rim seen from the side): `sides` quads between the
/// radii `r_in` and `r_out` round (x, z).
#[allow(clippy::too_many_arguments)]
fn ring(out: &mut Vec<Part>, x: f32, z: f32, r_out: f32, r_in: f32, y: f32, sides: usize, surf: u32) {
    let c = v3(x, y, z);
    let o = ngon(c, r_out, sides, Vec3::X, Vec3::Z, 0.0);
    let i = ngon(c, r_in, sides, Vec3::X, Vec3::Z, 0.0);
    for k in 0..sides {
        let k1 = (k + 1) % sides;
        quad(out, o[k], o[k1], i[k1], i[k], surf);
    }
}

/// Two unit vectors across the direction `t`, the first horizontal unless `t` is vertical.
fn across(t: Vec3) -> (Vec3, Vec3) {
    let p = t.cross(Vec3::Z);
    let p1 = if p.length_squared() > 1e-6 { p.normalize() } else { Vec3::Y };
    (p1, t.cross(p1).normalize())
}

/// A prism of triangular section (circumradius `r`) round the segment a-b, without end caps: a limb or strut
/// that shows about the same width (1.5 to 1.7 r) from every side, for six triangles.
fn limb(out: &mut Vec<Part>, a: Vec3, b: Vec3, r: f32, surf: u32) {
    let (p1, p2) = across((b - a).normalize());
    let off = |k: usize| {
        let ang = TAU * k as f32 / 3.0;
        r * (ang.cos() * p1 + ang.sin() * p2)
    };
    for k in 0..3 {
        let (o0, o1) = (off(k), off((k + 1) % 3));
        quad(out, a + o0, a + o1, b + o1, b + o0, surf);
    }
}

/// A beam of rectangular section from a to b (half sizes `hw` across, horizontally where it can be, and `hd`
/// in the other direction), without end caps: eight triangles.
fn beam(out: &mut Vec<Part>, a: Vec3, b: Vec3, hw: f32, hd: f32, surf: u32) {
    let (p1, p2) = across((b - a).normalize());
    let c = [hw * p1 + hd * p2, -hw * p1 + hd * p2, -hw * p1 - hd * p2, hw * p1 - hd * p2];
    for k in 0..4 {
        let (o0, o1) = (c[k], c[(k + 1) % 4]);
        quad(out, a + o0, a + o1, b + o1, b + o0, surf);
    }
}

/// A flat strip of width `w` from a to b in the vertical plane through both, facing ±y (a thin tube seen
/// from the side). `a` and `b` must not differ in y only.
fn strip(out: &mut Vec<Part>, a: Vec3, b: Vec3, w: f32, surf: u32) {
    let t = (b - a).normalize();
    let q = t.cross(Vec3::Y).normalize() * (w * 0.5);
    quad(out, a + q, b + q, b - q, a - q, surf);
}

/// Two crossed strips from a to b, one facing ±y and one across it: a thin limb seen from the side and from
/// the front, for four triangles.
fn xstrip(out: &mut Vec<Part>, a: Vec3, b: Vec3, w: f32, surf: u32) {
    strip(out, a, b, w, surf);
    let q = Vec3::Y * (w * 0.5);
    quad(out, a + q, b + q, b - q, a - q, surf);
}

/// A quad in the plane through the segment a-b (lying in a vertical x-z plane) and the y axis, offset by `lift`
/// along the segment's outward normal (the side facing +x): glass on a sloped windscreen. The ends are pulled
/// in by `inset` along the segment; the quad spans y in ±`hy`.
fn pane(out: &mut Vec<Part>, a: Vec3, b: Vec3, hy: f32, inset: f32, lift: f32, surf: u32) {
    let t = (b - a).normalize();
    let mut n = v3(t.z, 0.0, -t.x);
    if n.x < 0.0 {
        n = -n;
    }
    let (a, b) = (a + t * inset + n * lift, b - t * inset + n * lift);
    let q = Vec3::Y * hy;
    quad(out, a + q, b + q, b - q, a - q, surf);
}

/// A rectangle in the plane y = `y` with corners at x in `x` and z in `z` (a side window on a body).
fn side_rect(out: &mut Vec<Part>, x: [f32; 2], z: [f32; 2], y: f32, surf: u32) {
    quad(out, v3(x[0], y, z[0]), v3(x[1], y, z[0]), v3(x[1], y, z[1]), v3(x[0], y, z[1]), surf);
}

/// Knee of a two-link leg in its vertical plane: hip `a`, foot `b`, thigh `l1`, shin `l2`; the knee bends
/// forward (+x). A foot out of reach gives a straight leg.
fn knee(a: Vec3, b: Vec3, l1: f32, l2: f32) -> Vec3 {
    let d = b - a;
    let dist = d.length();
    if dist >= l1 + l2 - 1e-4 || dist < 1e-4 {
        return a + d * (l1 / (l1 + l2));
    }
    let cos_a = ((l1 * l1 + dist * dist - l2 * l2) / (2.0 * l1 * dist)).clamp(-1.0, 1.0);
    let (sa, ca) = cos_a.acos().sin_cos();
    let u = d / dist;
    // Rotate u by ±alpha about y (in the x-z plane); keep the candidate further forward.
    let r1 = v3(u.x * ca + u.z * sa, u.y, -u.x * sa + u.z * ca);
    let r2 = v3(u.x * ca - u.z * sa, u.y, u.x * sa + u.z * ca);
    a + l1 * if r1.x >= r2.x { r1 } else { r2 }
}

// ---------------------------------------------------------------------------------------------------------
// Vehicles.

/// A vehicle's glass: dark to the LiDAR (most of the beam passes or reflects away), as the legacy models have it.
fn glass_surface(sf: &mut Surfaces, sem: Sem, inst: u32) -> u32 {
    sf.add(sem, inst, 0.05, 0.0)
}

/// A vehicle's tyres: black rubber.
fn tyre_surface(sf: &mut Surfaces, sem: Sem, inst: u32) -> u32 {
    sf.add(sem, inst, 0.08, 0.0)
}

/// Passenger car: sedan, hatchback or SUV/estate side profile (low nose, hood rising to a raked windscreen,
/// roof, rear window, boot on sedans), wheel arches cut up over four ten-sided wheels, glass of its own low
/// reflectance. About 110 primitives.
///
/// sensors-and-scenes: car about 4.5 x 1.8 x 1.5 m. Passenger-car figures: length 3.9-4.9 m, wheelbase about
/// 0.6 of the length, ground clearance 0.13-0.17 m (SUVs about 0.2), tyre 205/55 R16 of radius 0.32 m
/// (SUVs 225/65 R17, 0.36 m), windscreen raked about 30 degrees.
pub fn car<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    // 0 sedan (hood, cabin, boot), 1 hatchback (cut off behind the cabin), 2 SUV or estate (tall, roof to the tail).
    let style = match rng.random_range(0..20) {
        0..=6 => 0,
        7..=14 => 1,
        _ => 2,
    };
    let tall = style == 2;
    let l = if style == 1 { rng.random_range(3.9..4.4f32) } else { rng.random_range(4.3..4.9f32) };
    let w = rng.random_range(1.7..1.9f32);
    let h = match style {
        0 => rng.random_range(1.40..1.50f32),
        1 => rng.random_range(1.42..1.56f32),
        _ => rng.random_range(1.58..1.70f32),
    };
    let rw = if tall { rng.random_range(0.34..0.36f32) } else { rng.random_range(0.31..0.33f32) };
    let zc = if tall { rng.random_range(0.18..0.21f32) } else { rng.random_range(0.13..0.17f32) };
    // Beltline (hood rear and window sills) and the hood's leading edge.
    let zb = if tall { rng.random_range(1.02..1.10f32) } else { rng.random_range(0.90..0.98f32) };
    let zn = if tall { rng.random_range(0.82..0.90f32) } else { rng.random_range(0.68..0.76f32) };
    let wb = l * rng.random_range(0.59..0.62f32);
    let paint = sf.add(sem, inst, rng.random_range(0.05..0.6), 0.0);
    let glass = glass_surface(sf, sem, inst);
    let tyre = tyre_surface(sf, sem, inst);

    let (xr, xf) = (-l / 2.0, l / 2.0);
    let xa_f = xf - (l - wb) * 0.53;
    let xa_r = xa_f - wb;
    let ra = rw + 0.07;
    let xw = xf - l * [0.25, 0.22, 0.23][style];
    let rise = h - zb;
    let x_rf = xw - rise * if tall { rng.random_range(1.2..1.45f32) } else { rng.random_range(1.5..1.9f32) };
    let (xd, x_rr) = match style {
        0 => {
            let xd = xr + l * rng.random_range(0.16..0.19f32);
            (xd, xd + rise * rng.random_range(1.1..1.5f32))
        }
        1 => (xr + 0.12, xr + rng.random_range(0.3..0.42f32)),
        _ => (xr + 0.08, xr + rng.random_range(0.15..0.22f32)),
    };
    let x_rr = x_rr.min(x_rf - 0.6);

    let mut v = Vec::with_capacity(120);
    let p = Some(paint);
    // The side profile in three sections: a box between the wheel arches and an extruded outline at each end.
    // One outline for the whole side would lay long thin triangles across it, whose overlapping bounding
    // boxes every ray near the car would have to test.
    let (xm0, xm1) = (xa_r + ra, xa_f - ra);
    // Rear: from under the tail over the rear arch to the middle; back (under the glasshouse, hidden) to the
    // boot deck or the tail, and down the tail.
    let mut o = Outline::new();
    o.to(xr + 0.22, zc, None);
    o.arch(xa_r, rw, ra, zc, p, None);
    o.to(xm0, zb, None);
    if style == 0 {
        o.to(xd, zb, p);
        o.to(xr + 0.06, zb - 0.04, p);
    } else {
        o.to(xr + 0.06, zb, p);
    }
    o.to(xr, zc + 0.32, p);
    extrude(&mut v, &o, [-w / 2.0, w / 2.0], side, p);
    v.push(part(span([xm0, xm1], [-w / 2.0, w / 2.0], [zc, zb]), paint));
    // Front: over the front arch, the low nose and the hood up to the windscreen foot.
    let mut o = Outline::new();
    o.arch(xa_f, rw, ra, zc, p, None);
    o.to(xf - 0.18, zc, p);
    o.to(xf, zc + 0.3, p);
    o.to(xf - 0.06, zn, p);
    o.to(xw, zb, None);
    o.to(xm1, zb, None);
    extrude(&mut v, &o, [-w / 2.0, w / 2.0], side, p);

    // Glasshouse, set in from the body sides (tumblehome): a windscreen wedge, side windows under a painted
    // roof, and a rear-window wedge, all glass but the roof.
    let gw = w / 2.0 - 0.08;
    let mut g = Outline::new();
    g.to(xw, zb, Some(glass));
    g.to(x_rf, h, None);
    g.to(x_rf, zb, None);
    extrude(&mut v, &g, [-gw, gw], side, Some(glass));
    v.push(part(span([x_rr, x_rf], [-gw, gw], [zb, h - 0.03]), glass));
    v.push(part(span([x_rr, x_rf], [-gw, gw], [h - 0.03, h]), paint));
    let mut g = Outline::new();
    g.to(x_rr, h, Some(glass));
    g.to(xd, zb, None);
    g.to(x_rr, zb, None);
    extrude(&mut v, &g, [-gw, gw], side, Some(glass));
    // B pillar between the side windows.
    let xb = 0.5 * (x_rf + x_rr);
    v.push(part(span([xb - 0.06, xb + 0.06], [-gw - 0.01, gw + 0.01], [zb, h - 0.01]), paint));

    for xa in [xa_r, xa_f] {
        for sy in [-1.0f32, 1.0] {
            wheel(&mut v, xa, rw, rw, sy * (w / 2.0 - 0.12), 0.2, sy * (w / 2.0 - 0.02), 10, tyre);
        }
    }
    v
}

/// Truck: cab over the front axle (upright front, windscreen leaning back), a gap, then a box, flatbed or
/// tipper body on a chassis, with a fuel tank and twin rear tyres on one or two rear axles. About 100
/// primitives.
///
/// sensors-and-scenes: truck 6 to 12 m long, 2.5 m wide, 3 to 4 m high. Truck tyres 315/80 R22.5
/// (radius about 0.53 m); deck height about 1.2 m.
pub fn truck<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(6.0..11.5f32);
    let h = rng.random_range(3.0..3.8f32);
    let body = rng.random_range(0..20);
    let rw = rng.random_range(0.5..0.53f32);
    let cab_l = rng.random_range(2.0..2.3f32);
    let cab_top = rng.random_range(2.75..3.1f32).min(h);
    let paint = sf.add(sem, inst, rng.random_range(0.2..0.6), 0.0);
    let load = sf.add(sem, inst, rng.random_range(0.2..0.6), 0.0);
    let glass = glass_surface(sf, sem, inst);
    let tyre = tyre_surface(sf, sem, inst);
    let (xr, xf, w) = (-l / 2.0, l / 2.0, 2.5f32);
    let xc = xf - cab_l;
    let xa_f = xf - rng.random_range(1.2..1.35f32);
    let deck = 1.2f32;
    let mut v = Vec::with_capacity(120);
    let p = Some(paint);

    // Cab: floor arched over the front wheel, bumper, upright front, windscreen, roof, back wall.
    let z0 = 0.55;
    let mut o = Outline::new();
    o.to(xc, z0, None);
    o.arch(xa_f, rw, rw + 0.06, z0, p, None);
    o.to(xf - 0.05, z0, p);
    o.to(xf, z0 + 0.35, p);
    o.to(xf, 1.75, p);
    o.to(xf - 0.18, cab_top, p);
    o.to(xc, cab_top, p);
    extrude(&mut v, &o, [-1.2, 1.2], side, p);
    pane(&mut v, v3(xf, 0.0, 1.75), v3(xf - 0.18, 0.0, cab_top), 1.08, 0.08, 0.015, glass);
    for sy in [-1.0f32, 1.0] {
        side_rect(&mut v, [xc + 0.3, xf - 0.35], [1.85, cab_top - 0.2], sy * 1.21, glass);
    }

    // Body behind a 0.3 m gap.
    let xb1 = xc - 0.3;
    let bx0 = xr;
    match body {
        0..=10 => v.push(part(span([bx0, xb1], [-w / 2.0, w / 2.0], [deck - 0.15, h]), load)),
        11..=15 => {
            // Flatbed with drop sides, a headboard protecting the cab and sometimes a load.
            let hb = rng.random_range(0.4..0.6f32);
            v.push(part(span([bx0, xb1], [-w / 2.0, w / 2.0], [deck - 0.15, deck]), load));
            for sy in [-1.0f32, 1.0] {
                let y = sy * (w / 2.0 - 0.025);
                v.push(part(span([bx0, xb1], [y - 0.025, y + 0.025], [deck, deck + hb]), load));
            }
            v.push(part(span([bx0, bx0 + 0.05], [-w / 2.0, w / 2.0], [deck, deck + hb]), load));
            v.push(part(span([xb1 - 0.08, xb1], [-w / 2.0, w / 2.0], [deck, cab_top - 0.2]), load));
            if rng.random_bool(0.5) {
                let ll = (xb1 - bx0 - 0.8) * rng.random_range(0.3..0.9f32);
                let lh = rng.random_range(0.6..1.4f32);
                v.push(part(span([xb1 - 0.3 - ll, xb1 - 0.3], [-1.0, 1.0], [deck, deck + lh]), load));
            }
        }
        _ => {
            // Tipper: an open-topped box.
            let top = deck + rng.random_range(1.0..1.4f32);
            v.push(part(span([bx0, xb1], [-w / 2.0, w / 2.0], [deck - 0.15, deck]), load));
            for sy in [-1.0f32, 1.0] {
                let y = sy * (w / 2.0 - 0.04);
                v.push(part(span([bx0, xb1], [y - 0.04, y + 0.04], [deck, top]), load));
            }
            v.push(part(span([bx0, bx0 + 0.08], [-w / 2.0, w / 2.0], [deck, top]), load));
            v.push(part(span([xb1 - 0.08, xb1], [-w / 2.0, w / 2.0], [deck, top]), load));
        }
    }
    // Chassis rails, fuel tank on the right, rear under-run bar.
    v.push(part(span([xr + 0.2, xf - 0.5], [-0.45, 0.45], [0.6, deck - 0.15]), paint));
    v.push(part(span([xc - 0.9, xc - 0.3], [-1.15, -0.55], [0.5, 1.0]), paint));
    v.push(part(span([xr, xr + 0.1], [-1.1, 1.1], [0.4, 0.55]), paint));

    // Single front tyres, twin rear tyres (one wide wheel each side); two rear axles from 8 m.
    let xa_r0 = xr + rng.random_range(1.4..2.2f32);
    let mut axles = vec![(xa_f, 0.32f32), (xa_r0, 0.5)];
    if l >= 8.0 {
        axles.push((xa_r0 + 1.35, 0.5));
    }
    for (xa, tw) in axles {
        for sy in [-1.0f32, 1.0] {
            wheel(&mut v, xa, rw, rw, sy * (w / 2.0 - 0.05 - tw / 2.0), tw, sy * (w / 2.0 - 0.05), 10, tyre);
        }
    }
    v
}

/// Bus: low body on 0.3 m clearance with arches over the wheels, a window band of glass set 4 cm in from
/// the sides and ends between pillars, a roof with chamfered (rounded-looking) edges and a roof-top unit.
/// About 130 primitives (165 with a third axle).
///
/// Public bus figures: 10-13.5 m long, 2.55 m wide, about 3.1-3.3 m high; tyres 275/70 R22.5 (radius about
/// 0.48 m); front overhang about 2.6 m, rear about 3.2 m.
pub fn bus<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(10.0..13.5f32);
    let h = rng.random_range(3.0..3.3f32);
    let zs = rng.random_range(1.0..1.2f32);
    let paint = sf.add(sem, inst, rng.random_range(0.2..0.5), 0.0);
    let glass = glass_surface(sf, sem, inst);
    let tyre = tyre_surface(sf, sem, inst);
    let (xr, xf, w) = (-l / 2.0, l / 2.0, 2.5f32);
    let (rw, zc) = (0.48f32, 0.3f32);
    let ra = rw + 0.08;
    let zt = h - 0.35;
    let xa_f = xf - rng.random_range(2.5..2.8f32);
    // Long buses carry a tag axle behind the drive axle.
    let tag = l > 12.6;
    let xa_t = xr + rng.random_range(2.9..3.2f32);
    let xa_r = if tag { xa_t + 1.4 } else { xr + rng.random_range(3.0..3.4f32) };
    let mut v = Vec::with_capacity(160);
    let p = Some(paint);

    // Lower body: a box between the arches and an outline at each end, as for cars.
    let (xm0, xm1) = (xa_r + ra, xa_f - ra);
    let mut o = Outline::new();
    o.to(xr + 0.15, zc, None);
    if tag {
        o.arch(xa_t, rw, ra, zc, p, None);
    }
    o.arch(xa_r, rw, ra, zc, p, None);
    o.to(xm0, zs, p);
    o.to(xr, zs, p);
    o.to(xr, zc + 0.25, p);
    extrude(&mut v, &o, [-w / 2.0, w / 2.0], side, p);
    v.push(part(span([xm0, xm1], [-w / 2.0, w / 2.0], [zc, zs]), paint));
    let mut o = Outline::new();
    o.arch(xa_f, rw, ra, zc, p, None);
    o.to(xf - 0.15, zc, p);
    o.to(xf, zc + 0.25, p);
    o.to(xf, zs, p);
    o.to(xm1, zs, None);
    extrude(&mut v, &o, [-w / 2.0, w / 2.0], side, p);

    v.push(part(span([xr + 0.04, xf - 0.04], [-w / 2.0 + 0.04, w / 2.0 - 0.04], [zs, zt]), glass));
    for x in [xr + 0.06, xf - 0.06] {
        for sy in [-1.0f32, 1.0] {
            v.push(part(bx([x, sy * (w / 2.0 - 0.06), (zs + zt) / 2.0], [0.12, 0.12, zt - zs]), paint));
        }
    }
    // Pillars between the side windows; the front door stays clear.
    let (p0, p1) = (xr + 1.0, xf - 1.8);
    let n = ((p1 - p0) / 1.5).round().max(1.0) as usize;
    for k in 0..=n {
        let x = p0 + (p1 - p0) * k as f32 / n as f32;
        v.push(part(span([x - 0.06, x + 0.06], [-w / 2.0, w / 2.0], [zs, zt]), paint));
    }
    let mut r = Outline::new();
    r.to(-w / 2.0, zt, None);
    r.to(w / 2.0, zt, p);
    r.to(w / 2.0, h - 0.12, p);
    r.to(w / 2.0 - 0.15, h, p);
    r.to(-w / 2.0 + 0.15, h, p);
    r.to(-w / 2.0, h - 0.12, p);
    extrude(&mut v, &r, [xr, xf], section, p);
    let xu = rng.random_range(-2.0..1.0f32);
    v.push(part(span([xu - 1.0, xu + 1.0], [-0.8, 0.8], [h, h + 0.25]), paint));

    let mut axles = vec![(xa_f, 0.3f32), (xa_r, 0.55)];
    if tag {
        axles.push((xa_t, 0.3));
    }
    for (xa, tw) in axles {
        for sy in [-1.0f32, 1.0] {
            wheel(&mut v, xa, rw, rw, sy * (w / 2.0 - 0.05 - tw / 2.0), tw, sy * (w / 2.0 - 0.05), 10, tyre);
        }
    }
    v
}

/// Van or small other-vehicle: a side profile with a short hood, a raked windscreen and a tall roof, wheel
/// arches, glass on the windscreen and cab doors (and along the sides of minibuses). About 110 primitives.
///
/// Public van figures (panel vans and minibuses): 4.8-6.2 m long, about 2 m wide, 1.95-2.5 m high;
/// wheelbase about 0.6 of the length; tyres 235/65 R16 (radius about 0.35 m).
pub fn van<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(4.8..6.2f32);
    let w = rng.random_range(1.95..2.05f32);
    let h = rng.random_range(1.95..2.5f32);
    let rw = rng.random_range(0.34..0.36f32);
    let zc = rng.random_range(0.17..0.21f32);
    let zh = rng.random_range(0.95..1.05f32);
    let zb = zh + rng.random_range(0.1..0.15f32);
    let xw = l / 2.0 - rng.random_range(0.55..0.8f32);
    let x_rf = xw - (h - zb) * rng.random_range(0.65..0.85f32);
    let xa_f = l / 2.0 - rng.random_range(0.85..1.0f32);
    let xa_r = xa_f - l * rng.random_range(0.58..0.62f32);
    let minibus = rng.random_bool(0.4);
    let paint = sf.add(sem, inst, rng.random_range(0.2..0.6), 0.0);
    let glass = glass_surface(sf, sem, inst);
    let tyre = tyre_surface(sf, sem, inst);
    let (xr, xf) = (-l / 2.0, l / 2.0);
    let ra = rw + 0.07;
    let mut v = Vec::with_capacity(120);
    let p = Some(paint);

    // A box between the arches (up to the roof, behind the windscreen) and an outline at each end, as for
    // cars.
    let (xm0, xm1) = (xa_r + ra, (xa_f - ra).min(x_rf));
    let mut o = Outline::new();
    o.to(xr + 0.15, zc, None);
    o.arch(xa_r, rw, ra, zc, p, None);
    o.to(xm0, h, p);
    o.to(xr + 0.04, h, p);
    o.to(xr, zc + 0.3, p);
    extrude(&mut v, &o, [-w / 2.0, w / 2.0], side, p);
    v.push(part(span([xm0, xm1], [-w / 2.0, w / 2.0], [zc, h]), paint));
    let mut o = Outline::new();
    if xm1 < xa_f - ra - 0.01 {
        o.to(xm1, zc, None);
    }
    o.arch(xa_f, rw, ra, zc, p, None);
    o.to(xf - 0.15, zc, p);
    o.to(xf, zc + 0.3, p);
    o.to(xf - 0.04, zh, p);
    o.to(xw, zb, p);
    if x_rf > xm1 + 0.01 {
        o.to(x_rf, h, p);
    }
    o.to(xm1, h, None);
    extrude(&mut v, &o, [-w / 2.0, w / 2.0], side, p);

    pane(&mut v, v3(xw, 0.0, zb), v3(x_rf, 0.0, h), w / 2.0 - 0.1, 0.06, 0.015, glass);
    for sy in [-1.0f32, 1.0] {
        let y = sy * (w / 2.0 + 0.01);
        let (a, b) = (v3(xw - 0.15, y, zb + 0.08), v3(x_rf - 0.08, y, h - 0.12));
        let (c, d) = (v3(x_rf - 0.85, y, h - 0.12), v3(x_rf - 0.85, y, zb + 0.08));
        quad(&mut v, a, b, c, d, glass);
        if minibus {
            side_rect(&mut v, [xr + 0.4, x_rf - 0.95], [zb + 0.08, h - 0.15], y, glass);
        }
    }
    for xa in [xa_r, xa_f] {
        for sy in [-1.0f32, 1.0] {
            wheel(&mut v, xa, rw, rw, sy * (w / 2.0 - 0.13), 0.22, sy * (w / 2.0 - 0.02), 10, tyre);
        }
    }
    v
}

/// Trailer: a drawbar trailer (one or two axles near the middle, an A-frame drawbar to the hitch) or a
/// semi-trailer (two or three axles at the rear, landing legs at the front), with a closed box or a flatbed
/// with boards. At most about 80 primitives.
///
/// Public trailer figures: 4-9 m long, 2.4-2.55 m wide; semi-trailer deck about 1.2 m, tyres 385/65 R22.5
/// (radius 0.54 m) spaced 1.31 m; small drawbar trailers on 0.33-0.4 m wheels.
pub fn trailer<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let l = rng.random_range(4.0..9.0f32);
    let semi = l > 7.0 && rng.random_bool(0.5);
    let boxed = rng.random_bool(0.6);
    let w = 2.4f32;
    let rw = if semi { rng.random_range(0.5..0.54f32) } else { rng.random_range(0.33..0.4f32) };
    let deck = if semi { rng.random_range(1.1..1.3f32) } else { rng.random_range(0.85..1.0f32) };
    let s = sf.add(sem, inst, rng.random_range(0.2..0.5), 0.0);
    let tyre = tyre_surface(sf, sem, inst);
    let (xr, xf) = (-l / 2.0, l / 2.0);
    // A drawbar trailer's body ends 1.3 m short of its front, where the drawbar meets the hitch.
    let xb1 = if semi { xf } else { xf - 1.3 };
    let mut v = Vec::with_capacity(80);
    if boxed {
        let top = deck + rng.random_range(2.0..2.5f32);
        v.push(part(span([xr, xb1], [-w / 2.0, w / 2.0], [deck - 0.12, top]), s));
    } else {
        let hb = rng.random_range(0.4..0.6f32);
        v.push(part(span([xr, xb1], [-w / 2.0, w / 2.0], [deck - 0.12, deck]), s));
        for sy in [-1.0f32, 1.0] {
            let y = sy * (w / 2.0 - 0.025);
            v.push(part(span([xr, xb1], [y - 0.025, y + 0.025], [deck, deck + hb]), s));
        }
        for x in [xr + 0.025, xb1 - 0.025] {
            v.push(part(span([x - 0.025, x + 0.025], [-w / 2.0, w / 2.0], [deck, deck + hb]), s));
        }
    }
    v.push(part(span([xr + 0.3, xb1 - 0.1], [-0.5, 0.5], [deck - 0.35, deck - 0.12]), s));
    v.push(part(span([xr, xr + 0.1], [-w / 2.0 + 0.1, w / 2.0 - 0.1], [deck - 0.55, deck - 0.4]), s));
    let axles: Vec<f32> = if semi {
        let x0 = xr + rng.random_range(1.2..1.6f32);
        let n = rng.random_range(2..=3);
        (0..n).map(|k| x0 + 1.31 * k as f32).collect()
    } else {
        let xm = 0.5 * (xr + xb1) - rng.random_range(0.0..0.3f32);
        if l > 5.5 {
            vec![xm - 0.55, xm + 0.55]
        } else {
            vec![xm]
        }
    };
    for xa in axles {
        for sy in [-1.0f32, 1.0] {
            wheel(&mut v, xa, rw, rw, sy * (w / 2.0 - 0.2), 0.3, sy * (w / 2.0 - 0.05), 10, tyre);
        }
    }
    if semi {
        // Landing legs behind the king pin.
        for sy in [-1.0f32, 1.0] {
            let y = sy * 0.85;
            v.push(part(span([xf - 1.6, xf - 1.5], [y - 0.05, y + 0.05], [0.0, deck - 0.12]), s));
        }
    } else {
        // A-frame drawbar from the chassis to the hitch eye at about 0.5 m, and the jockey wheel's post.
        let hitch = v3(xf - 0.05, 0.0, 0.5);
        for sy in [-1.0f32, 1.0] {
            let a = v3(xb1 - 0.2, sy * 0.5, 0.5);
            let d = hitch - a;
            let c = (a + hitch) * 0.5;
            v.push(part(ybx(c, [d.truncate().length(), 0.1, 0.12], d.y.atan2(d.x)), s));
        }
        v.push(part(cyl(xf - 0.5, 0.0, 0.04, 0.0, 0.5), s));
    }
    v
}

/// Construction vehicle: a tracked excavator (tracks, slewed upper structure, cab, boom, stick and bucket)
/// or a wheel loader (four big wheels, articulated frame, cab, lift arms and a wide bucket). About 70-80
/// primitives.
///
/// Public figures of a 20 t excavator: tracks about 4 m long and 0.6 m wide, 2.6 m over tracks, cab top at
/// about 3 m, boom 5.7 m; of a mid-size wheel loader: tyres 23.5 R25 (radius 0.8 m), 2.6 m wide, cab at 3.3 m.
pub fn construction_vehicle<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.3..0.7), 0.0);
    let dark = sf.add(sem, inst, 0.08, 0.0);
    let mut v = Vec::with_capacity(90);
    if rng.random_bool(0.6) {
        let lt = rng.random_range(3.6..4.2f32);
        let w = rng.random_range(2.5..2.6f32);
        let (tw, ht) = (0.6f32, 0.85f32);
        // Track units: long hexagons in the side view.
        let mut o = Outline::new();
        o.to(-lt / 2.0 + 0.3, 0.0, None);
        o.to(lt / 2.0 - 0.3, 0.0, Some(dark));
        o.to(lt / 2.0, 0.42, Some(dark));
        o.to(lt / 2.0 - 0.22, ht, Some(dark));
        o.to(-lt / 2.0 + 0.22, ht, Some(dark));
        o.to(-lt / 2.0, 0.42, Some(dark));
        for sy in [-1.0f32, 1.0] {
            let (y0, y1) = (sy * (w / 2.0 - tw), sy * w / 2.0);
            extrude(&mut v, &o, [y0.min(y1), y0.max(y1)], side, Some(dark));
        }
        v.push(part(span([-lt * 0.3, lt * 0.3], [-(w / 2.0 - tw), w / 2.0 - tw], [0.45, 0.85]), s));
        v.push(part(cyl(0.0, 0.0, 0.9, 0.85, 1.05), dark));
        // Upper structure, slewed about the swing ring; the boom works over its front.
        let slew = rng.random_range(-0.6..0.6f32);
        let (sn, cs) = slew.sin_cos();
        let rot = |p: Vec3| v3(p.x * cs - p.y * sn, p.x * sn + p.y * cs, p.z);
        v.push(part(ybx(rot(v3(-0.3, 0.0, 1.6)), [2.6, 2.4, 1.1], slew), s));
        v.push(part(ybx(rot(v3(-1.75, 0.0, 1.55)), [0.5, 2.4, 1.0], slew), s));
        v.push(part(ybx(rot(v3(0.45, 0.7, 2.6)), [1.0, 0.95, 0.95], slew), s));
        let base = v3(1.0, -0.2, 1.9);
        let a1 = rng.random_range(0.45..0.95f32);
        let elbow = base + rng.random_range(3.0..3.6f32) * v3(a1.cos(), 0.0, a1.sin());
        let a2 = -rng.random_range(1.0..1.5f32);
        let mut tip = elbow + rng.random_range(1.8..2.2f32) * v3(a2.cos(), 0.0, a2.sin());
        tip.z = tip.z.max(0.9);
        beam(&mut v, rot(base), rot(elbow), 0.22, 0.25, s);
        beam(&mut v, rot(elbow), rot(tip), 0.15, 0.18, s);
        let mut b = Outline::new();
        for (dx, dz) in [(0.0f32, 0.0f32), (0.5, -0.2), (0.4, -0.75), (-0.05, -0.6)] {
            b.to(tip.x + dx, tip.z + dz, Some(s));
        }
        extrude(&mut v, &b, [-0.7, 0.3], |u, z, y| rot(v3(u, y, z)), Some(s));
    } else {
        let rw = rng.random_range(0.75..0.82f32);
        let w = 2.6f32;
        for xa in [-1.5f32, 1.5] {
            for sy in [-1.0f32, 1.0] {
                wheel(&mut v, xa, rw, rw, sy * (w / 2.0 - 0.3), 0.6, sy * w / 2.0, 10, dark);
            }
        }
        v.push(part(span([0.2, 2.0], [-0.6, 0.6], [0.6, 1.5]), s));
        v.push(part(span([-2.9, -0.2], [-0.9, 0.9], [0.7, 1.9]), s));
        v.push(part(span([-3.2, -2.9], [-1.0, 1.0], [0.6, 1.7]), s));
        let cab_top = rng.random_range(3.2..3.4f32);
        v.push(part(span([-0.9, 0.3], [-0.65, 0.65], [1.9, cab_top]), s));
        let bz = rng.random_range(0.1..2.2f32);
        for sy in [-1.0f32, 1.0] {
            beam(&mut v, v3(0.1, sy * 0.6, 1.9), v3(2.6, sy * 0.6, bz + 0.45), 0.08, 0.16, s);
        }
        let mut b = Outline::new();
        for (x, dz) in [(2.5f32, 0.0f32), (3.4, 0.0), (3.35, 0.25), (2.7, 1.0), (2.4, 0.85)] {
            b.to(x, bz + dz, Some(s));
        }
        extrude(&mut v, &b, [-1.3, 1.3], side, Some(s));
    }
    v
}

// ---------------------------------------------------------------------------------------------------------
// People and two-wheelers.

/// How a person stands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pose {
    /// Legs together, arms hanging.
    Standing,
    /// Mid-stride: feet `stride` apart along x and hands `swing` forward and back (both as fractions of the
    /// height), arms swinging opposite to the legs.
    Walking { stride: f32, swing: f32 },
    /// Standing with the right forearm raised in front (a phone, a cup).
    Holding,
}

/// Pedestrian of height `h` standing with legs together and arms down; `base` is the ground point under the
/// body. The shaped twin of the legacy `person_parts`.
pub fn person_parts(surf: u32, h: f32, base: [f32; 3]) -> Vec<Part> {
    person_pose(surf, h, base, Pose::Standing)
}

/// Pedestrian of height `h` in `pose`, facing +x: legs, torso, arms and a round head. 7 primitives standing,
/// 8 holding, 22 walking.
///
/// Adult body proportions (fractions of the height): leg length (crotch height) 0.47, shoulder height 0.82,
/// shoulder width 0.26, head height 0.13, shoulder to fingertips 0.44; chest about 0.2 wide and 0.12 deep.
pub fn person_pose(surf: u32, h: f32, base: [f32; 3], pose: Pose) -> Vec<Part> {
    let b = Vec3::from(base);
    let at = |x: f32, y: f32, z: f32| b + v3(x, y, z) * h;
    let (leg_y, leg_r, hip) = (0.055f32, 0.04f32, 0.49f32);
    let (arm_y, arm_w, sh, hand) = (0.128f32, 0.05f32, 0.82f32, 0.40f32);
    let mut v = Vec::with_capacity(22);
    let upright_legs = |v: &mut Vec<Part>| {
        for sy in [-1.0f32, 1.0] {
            let c = at(0.0, sy * leg_y, 0.0);
            v.push(part(cyl(c.x, c.y, leg_r * h, b.z, b.z + hip * h), surf));
        }
    };
    let hanging_arm = |v: &mut Vec<Part>, sy: f32| {
        let c = at(0.0, sy * arm_y, (sh + hand) / 2.0);
        v.push(part(bx(c.into(), [0.06 * h, arm_w * h, (sh - hand) * h]), surf));
    };
    match pose {
        Pose::Standing => {
            upright_legs(&mut v);
            for sy in [-1.0f32, 1.0] {
                hanging_arm(&mut v, sy);
            }
        }
        Pose::Walking { stride, swing } => {
            for sy in [-1.0f32, 1.0] {
                // Left foot forward, right arm forward. The leg's centre line ends a little above the sole, so
                // the slanted prism stays above the ground.
                let foot = at(sy * stride / 2.0, sy * leg_y, 0.025);
                limb(&mut v, at(0.0, sy * leg_y, hip + 0.02), foot, 0.048 * h, surf);
                let hand_at = at(-sy * swing, sy * arm_y, hand + 0.01);
                xstrip(&mut v, at(0.0, sy * arm_y, sh - 0.01), hand_at, arm_w * h, surf);
            }
        }
        Pose::Holding => {
            upright_legs(&mut v);
            hanging_arm(&mut v, 1.0);
            let elbow = 0.64f32;
            let c = at(0.0, -arm_y, (sh + elbow) / 2.0);
            v.push(part(bx(c.into(), [0.06 * h, arm_w * h, (sh - elbow) * h]), surf));
            let c = at(0.08, -arm_y, elbow + 0.02);
            v.push(part(bx(c.into(), [0.2 * h, arm_w * h, 0.05 * h]), surf));
        }
    }
    let c = at(0.0, 0.0, (0.46 + 0.84) / 2.0);
    v.push(part(bx(c.into(), [0.12 * h, 0.2 * h, 0.38 * h]), surf));
    v.push(part(blob(at(0.0, 0.0, 0.935), 0.065 * h, 0.065 * h), surf));
    v
}

/// A pedestrian: standing (half), walking (about four in ten) or holding something up in front.
///
/// sensors-and-scenes: person about 0.5 x 0.5 x 1.75 m; adults 1.55-1.9 m tall.
pub fn person<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.1..0.5), 0.0);
    let h = rng.random_range(1.55..1.9f32);
    let pose = match rng.random_range(0..10) {
        0..=4 => Pose::Standing,
        5..=8 => Pose::Walking { stride: rng.random_range(0.3..0.4), swing: rng.random_range(0.06..0.14) },
        _ => Pose::Holding,
    };
    person_pose(s, h, [0.0, 0.0, 0.0], pose)
}

/// Key points of a bicycle in its side view (x forward, z up, mid-plane y = 0).
#[derive(Clone, Copy, Debug)]
struct Bike {
    wb: f32,
    r: f32,
    bb: Vec3,
    /// Top of the saddle.
    saddle: Vec3,
    /// Handlebar centre and half width.
    bar: Vec3,
    bar_half: f32,
}

impl Bike {
    /// A bicycle of wheelbase `wb` and wheel radius `r` whose saddle top is `seat` above the bottom bracket,
    /// along a seat tube at 73 degrees; handlebar `bar_dz` above the saddle.
    fn new(wb: f32, r: f32, seat: f32, bar_dz: f32, bar_half: f32) -> Bike {
        let bb = v3(-0.05, 0.0, r - 0.07);
        let saddle = bb + seat * Self::seat_dir();
        Bike { wb, r, bb, saddle, bar: v3(wb / 2.0 - 0.2, 0.0, saddle.z + bar_dz), bar_half }
    }

    fn seat_dir() -> Vec3 {
        let a = 73f32.to_radians();
        v3(-a.cos(), 0.0, a.sin())
    }
}

/// Bicycle of the default size (1.06 m wheelbase, 0.34 m wheels): the shaped twin of the legacy
/// `bicycle_parts`; `spokes` must be the porous surface, which only boxes get here.
pub fn bicycle_parts(surf: u32, spokes: u32) -> Vec<Part> {
    bicycle_shaped(surf, spokes, surf, &Bike::new(1.06, 0.34, 0.73, 0.02, 0.3))
}

/// Tyres and rims as rings of quads in the mid-plane, spokes as a sparse porous box inside each rim (the only
/// volume there), the frame tubes as strips, stem, handlebar, saddle and pedals as boxes. 58 primitives.
fn bicycle_shaped(frame: u32, spokes: u32, tyre: u32, g: &Bike) -> Vec<Part> {
    let mut v = Vec::with_capacity(60);
    let (ra, fa) = (v3(-g.wb / 2.0, 0.0, g.r), v3(g.wb / 2.0, 0.0, g.r));
    // Tyre and rim together about 5 cm deep.
    let r_in = g.r - 0.05;
    for a in [ra, fa] {
        ring(&mut v, a.x, a.z, g.r, r_in, 0.0, 10, tyre);
        // Square inside the rim with its corners at 0.96 of the rim's radius.
        let sq = r_in * 1.36;
        v.push(part(bx(a.into(), [sq, 0.05, sq]), spokes));
    }
    let st_top = g.bb + 0.52 * Bike::seat_dir();
    let ht_top = v3(g.wb / 2.0 - 0.15, 0.0, st_top.z + 0.06);
    let ht_bot = v3(g.wb / 2.0 - 0.11, 0.0, st_top.z - 0.1);
    strip(&mut v, g.bb, g.saddle - Vec3::Z * 0.03, 0.035, frame);
    strip(&mut v, st_top, ht_top, 0.035, frame);
    strip(&mut v, g.bb, ht_bot, 0.045, frame);
    strip(&mut v, st_top, ra, 0.022, frame);
    strip(&mut v, g.bb, ra, 0.025, frame);
    strip(&mut v, ht_top, fa, 0.035, frame);
    let stem_x = ht_top.x;
    v.push(part(span([stem_x - 0.02, stem_x + 0.02], [-0.02, 0.02], [ht_top.z, g.bar.z]), frame));
    v.push(part(bx([g.bar.x, 0.0, g.bar.z], [0.04, 2.0 * g.bar_half, 0.04]), frame));
    v.push(part(bx([g.saddle.x - 0.03, 0.0, g.saddle.z - 0.03], [0.26, 0.14, 0.06]), frame));
    v.push(part(bx(g.bb.into(), [0.1, 0.32, 0.1]), frame));
    v
}

/// A bicycle parked or ridden: city and trekking sizes.
///
/// sensors-and-scenes: bicycle about 1.8 x 0.6 x 1.1 m. 700C wheels with 35 mm tyres (radius about 0.34 m),
/// wheelbase 1.0-1.12 m, handlebars 0.56-0.62 m wide.
pub fn bicycle<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.15..0.5), 0.0);
    let sp = sf.add(sem, inst, 0.3, 6.0);
    let tyre = sf.add(sem, inst, 0.1, 0.0);
    let g = Bike::new(
        rng.random_range(1.0..1.12),
        rng.random_range(0.33..0.35),
        rng.random_range(0.68..0.78),
        rng.random_range(-0.05..0.08),
        rng.random_range(0.28..0.31),
    );
    bicycle_shaped(s, sp, tyre, &g)
}

/// Key points of a motorcycle's side view.
#[derive(Clone, Copy, Debug)]
struct Moto {
    wb: f32,
    r: f32,
    seat: Vec3,
    /// Grip centre height and x; the bar's half width.
    grip: Vec3,
    bar_half: f32,
    /// Foot peg (left one; the right mirrors it).
    peg: Vec3,
}

impl Moto {
    fn new(wb: f32, r: f32, seat_z: f32, bar_z: f32, bar_half: f32) -> Moto {
        Moto {
            wb,
            r,
            seat: v3(-0.3, 0.0, seat_z),
            grip: v3(wb / 2.0 - 0.28, 0.0, bar_z),
            bar_half,
            peg: v3(-0.12, 0.2, 0.36),
        }
    }
}

/// Motorcycle of the default size (1.44 m wheelbase): the shaped twin of the legacy `motorcycle_parts`.
pub fn motorcycle_parts(surf: u32) -> Vec<Part> {
    motorcycle_shaped(surf, surf, &Moto::new(1.44, 0.31, 0.84, 1.08, 0.38))
}

/// Wheels as ten-sided discs in the mid-plane with crossed tread boxes, engine block, tank (a side-view
/// prism), seat, tail, swingarm, fork legs, headlight, handlebar and exhaust. About 45 primitives.
fn motorcycle_shaped(surf: u32, tyre: u32, g: &Moto) -> Vec<Part> {
    let mut v = Vec::with_capacity(48);
    let (xr, xf) = (-g.wb / 2.0, g.wb / 2.0);
    wheel(&mut v, xr, g.r, g.r, 0.0, 0.18, 0.0, 10, tyre);
    wheel(&mut v, xf, g.r, g.r, 0.0, 0.12, 0.0, 10, tyre);
    v.push(part(span([-0.25, 0.3], [-0.18, 0.18], [0.25, 0.68]), surf));
    let head = v3(xf - 0.24, 0.0, g.grip.z - 0.12);
    let mut t = Outline::new();
    t.to(-0.12, 0.72, None);
    t.to(head.x - 0.05, 0.74, Some(surf));
    t.to(head.x - 0.02, g.seat.z + 0.16, Some(surf));
    t.to(0.0, g.seat.z + 0.14, Some(surf));
    extrude(&mut v, &t, [-0.16, 0.16], side, Some(surf));
    v.push(part(span([g.seat.x - 0.32, g.seat.x + 0.22], [-0.14, 0.14], [g.seat.z - 0.1, g.seat.z]), surf));
    v.push(part(span([xr - 0.12, g.seat.x - 0.32], [-0.1, 0.1], [g.seat.z - 0.1, g.seat.z + 0.04]), surf));
    v.push(part(span([xr, -0.2], [-0.12, 0.12], [g.r - 0.04, g.r + 0.06]), surf));
    for sy in [-1.0f32, 1.0] {
        strip(&mut v, head + Vec3::Y * (sy * 0.1), v3(xf, sy * 0.1, g.r), 0.05, surf);
    }
    v.push(part(blob(head + v3(0.12, 0.0, -0.05), 0.1, 0.1), surf));
    v.push(part(bx([g.grip.x, 0.0, g.grip.z], [0.04, 2.0 * g.bar_half, 0.04]), surf));
    v.push(part(span([-0.8, -0.1], [-0.27, -0.17], [0.3, 0.42]), surf));
    v
}

/// A motorcycle parked or ridden.
///
/// sensors-and-scenes: motorcycle about 2.1 x 0.8 x 1.2 m. Tyres 120/70 ZR17 front and 180/55 ZR17 rear
/// (radius about 0.30-0.31 m); wheelbase 1.38-1.5 m; seat about 0.8-0.87 m high.
pub fn motorcycle<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.1..0.6), 0.0);
    let tyre = tyre_surface(sf, sem, inst);
    let g = moto_draw(rng);
    motorcycle_shaped(s, tyre, &g)
}

fn moto_draw<R: Rng>(rng: &mut R) -> Moto {
    Moto::new(
        rng.random_range(1.38..1.5),
        rng.random_range(0.3..0.32),
        rng.random_range(0.8..0.87),
        rng.random_range(1.0..1.12),
        rng.random_range(0.35..0.4),
    )
}

/// A rider on a bicycle or motorcycle, seated: torso leaning forward to the handlebar, arms to the grips,
/// thighs and shins to the pedals (at a drawn crank angle) or foot pegs, round head. SemanticKITTI labels
/// rider and vehicle with one class, so they share one surface class (and instance). About 100 primitives
/// on a bicycle, 85 on a motorcycle.
///
/// Saddle height: the bottom bracket to saddle top about 0.88 of the inseam (inseam about 0.45 of the
/// height); crank 0.17 m. Body proportions as for [`person_pose`].
pub fn rider<R: Rng>(rng: &mut R, sf: &mut Surfaces, sem: Sem, inst: u32, motor: bool) -> Vec<Part> {
    let s = sf.add(sem, inst, rng.random_range(0.1..0.5), 0.0);
    let h = rng.random_range(1.6..1.9f32);
    let (mut v, hip, grip, bar_half, feet) = if motor {
        let tyre = tyre_surface(sf, sem, inst);
        let g = moto_draw(rng);
        let feet = [g.peg, v3(g.peg.x, -g.peg.y, g.peg.z)];
        (motorcycle_shaped(s, tyre, &g), g.seat + Vec3::Z * 0.04, g.grip, g.bar_half, feet)
    } else {
        let sp = sf.add(sem, inst, 0.3, 6.0);
        let tyre = sf.add(sem, inst, 0.1, 0.0);
        let g = Bike::new(
            rng.random_range(1.0..1.12),
            rng.random_range(0.33..0.35),
            0.88 * 0.45 * h + rng.random_range(-0.02..0.02),
            rng.random_range(-0.05..0.06),
            rng.random_range(0.28..0.31),
        );
        let crank = rng.random_range(0.0..TAU);
        let c = 0.17 * v3(crank.cos(), 0.0, crank.sin());
        let feet = [g.bb + c + Vec3::Y * 0.12, g.bb - c - Vec3::Y * 0.12];
        (bicycle_shaped(s, sp, tyre, &g), g.saddle + Vec3::Z * 0.04, g.bar, g.bar_half, feet)
    };
    // Lean the torso until the grips are within reach of straight-ish arms (about 0.36 of the height).
    let torso = 0.31 * h;
    let reach = 0.36 * h * rng.random_range(0.9..1.0f32);
    let grip_at = |sy: f32| grip + Vec3::Y * (sy * bar_half * 0.8);
    let shoulder_at = |lean: f32| hip + torso * v3(lean.sin(), 0.0, lean.cos());
    let mut lean = 0.15f32;
    while lean < 1.3 && (shoulder_at(lean) - grip).length() > reach {
        lean += 0.02;
    }
    let sh = shoulder_at(lean);
    beam(&mut v, hip, sh, 0.1 * h, 0.06 * h, s);
    v.push(part(blob(sh + v3(0.04 * h, 0.0, 0.1 * h), 0.065 * h, 0.065 * h), s));
    for (k, sy) in [1.0f32, -1.0].into_iter().enumerate() {
        xstrip(&mut v, sh + Vec3::Y * (sy * 0.12 * h), grip_at(sy), 0.05 * h, s);
        let hip_s = hip + Vec3::Y * (sy * 0.06 * h);
        let foot = feet[k];
        let kn = knee(hip_s, foot, 0.245 * h, 0.25 * h);
        limb(&mut v, hip_s, kn, 0.05 * h, s);
        limb(&mut v, kn, foot, 0.04 * h, s);
    }
    v
}

// ---------------------------------------------------------------------------------------------------------
// Vegetation.

/// A tree: trunk (its own class) under an irregular porous crown of three to seven overlapping blobs, with
/// a few branches running from the trunk into it. At most 27 primitives.
///
/// sensors-and-scenes: tree trunk 0.2 to 0.6 m across under a crown of 3 to 8 m.
pub fn tree<R: Rng>(rng: &mut R, sf: &mut Surfaces, big: bool) -> Vec<Part> {
    let trunk_r = rng.random_range(0.1..0.25f32) * if big { 1.0 } else { 0.6 };
    let crown_r = if big { rng.random_range(2.5..4.0f32) } else { rng.random_range(1.5..2.5f32) };
    let trunk_h = rng.random_range(1.0..2.2f32) + if big { 0.6 } else { 0.0 };
    let bark = sf.add(Sem::Trunk, 0, rng.random_range(0.15..0.35), 0.0);
    let leaves = sf.add(Sem::Vegetation, 0, rng.random_range(0.3..0.55), rng.random_range(1.2..3.0));
    let cz = trunk_h + crown_r * 0.8;
    let mut v = vec![
        part(cyl(0.0, 0.0, trunk_r, 0.0, trunk_h), bark),
        part(cyl(0.0, 0.0, trunk_r * 0.7, trunk_h, cz), bark),
        part(blob(v3(0.0, 0.0, cz), crown_r * 0.75, crown_r * 0.7), leaves),
    ];
    let n = rng.random_range(3..=7);
    for _ in 1..n {
        let phi = rng.random_range(0.0..TAU);
        let d = crown_r * rng.random_range(0.25..0.45f32);
        let rr = (crown_r * rng.random_range(0.45..0.6f32)).min(crown_r - d);
        let rz = rr * rng.random_range(0.8..1.0f32);
        let z = (cz + crown_r * rng.random_range(-0.3..0.35f32)).max(trunk_h * 0.9 + rz);
        v.push(part(blob(v3(d * phi.cos(), d * phi.sin(), z), rr, rz), leaves));
    }
    for _ in 0..rng.random_range(0..=3) {
        let phi = rng.random_range(0.0..TAU);
        let reach = crown_r * rng.random_range(0.35..0.6f32);
        let a = v3(0.0, 0.0, trunk_h * rng.random_range(0.9..1.1f32));
        let b = v3(reach * phi.cos(), reach * phi.sin(), cz + crown_r * rng.random_range(-0.1..0.3f32));
        limb(&mut v, a, b, trunk_r * 0.5, bark);
    }
    v
}

/// A bush: one to three porous half-buried blobs side by side along x.
pub fn bush<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let r = rng.random_range(0.5..1.4f32);
    let leaves = sf.add(Sem::Vegetation, 0, rng.random_range(0.3..0.55), rng.random_range(2.0..5.0));
    let mut v = vec![part(blob(v3(0.0, 0.0, r * 0.4), r, r * 0.9), leaves)];
    for _ in 1..rng.random_range(1..=3) {
        let rr = r * rng.random_range(0.5..0.85f32);
        let x = rng.random_range(-1.0..1.0f32) * r;
        let y = rng.random_range(-0.3..0.3f32) * r;
        v.push(part(blob(v3(x, y, rr * 0.4), rr, rr * rng.random_range(0.7..1.0f32)), leaves));
    }
    v
}

/// A hedge along local x with an uneven top: porous segments of 1.2 to 2.5 m (longer for very long hedges,
/// at most about 60), each of its own height and width.
pub fn hedge<R: Rng>(rng: &mut R, sf: &mut Surfaces, l: f32) -> Vec<Part> {
    let h = rng.random_range(0.8..2.2f32);
    let w = rng.random_range(0.6..1.2f32);
    let s = sf.add(Sem::Vegetation, 0, rng.random_range(0.3..0.55), rng.random_range(2.5..5.0));
    let seg = (l / 60.0).max(1.2);
    let mut v = Vec::new();
    let mut x = -l / 2.0;
    while x < l / 2.0 - 1e-3 {
        let len = (seg * rng.random_range(1.0..2.0f32)).min(l / 2.0 - x);
        let hh = h * rng.random_range(0.85..1.1f32);
        let ww = w * rng.random_range(0.9..1.05f32);
        let y = rng.random_range(-0.05..0.05f32);
        v.push(part(bx([x + len / 2.0, y, hh / 2.0], [len, ww, hh]), s));
        x += len;
    }
    v
}

// ---------------------------------------------------------------------------------------------------------
// Street furniture.

/// Street lamp: tapered pole (two cylinders) with an arm over the road (+x) rising to a flat luminaire, a
/// double arm, or a post-top lantern.
///
/// Public figures: street lighting columns 6-9 m (the legacy range), 0.16-0.3 m across at the base,
/// outreach of the bracket 1-2 m.
pub fn lamp<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let h = rng.random_range(6.0..9.0f32);
    let s = sf.add(Sem::Pole, 0, rng.random_range(0.25..0.45), 0.0);
    let r = rng.random_range(0.08..0.15f32);
    let kind = rng.random_range(0..20);
    let mut v = vec![part(cyl(0.0, 0.0, r, 0.0, h * 0.45), s), part(cyl(0.0, 0.0, r * 0.7, h * 0.45, h - 0.1), s)];
    if kind < 15 {
        let reach = rng.random_range(1.0..2.0f32);
        let sides: &[f32] = if kind < 12 { &[1.0] } else { &[1.0, -1.0] };
        for &sx in sides {
            let end = v3(sx * reach, 0.0, h);
            beam(&mut v, v3(0.0, 0.0, h - 0.35), end, 0.05, 0.04, s);
            v.push(part(bx([sx * (reach + 0.2), 0.0, h - 0.02], [0.6, 0.28, 0.12]), s));
        }
    } else {
        let lr = rng.random_range(0.22..0.3f32);
        v.push(part(cyl(0.0, 0.0, lr, h - 0.7, h - 0.1), s));
        v.push(part(cyl(0.0, 0.0, lr + 0.05, h - 0.1, h), s));
    }
    v
}

/// Traffic sign: thin pole with a retro-reflective plate facing +x, of one of the common shapes (rectangle,
/// warning triangle, give-way triangle, circle, octagon, diamond), sometimes an additional plate below.
///
/// sensors-and-scenes: traffic sign plate 0.6 to 0.9 m, mounted at about 2 to 3 m.
pub fn sign<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let h = rng.random_range(2.0..3.0f32);
    let w = rng.random_range(0.6..0.9f32);
    let pole = sf.add(Sem::Pole, 0, 0.35, 0.0);
    let plate = sf.add(Sem::TrafficSign, 0, rng.random_range(0.85..1.0), 0.0);
    let zc = h + w * 0.5;
    let x = 0.06f32;
    let c = v3(x, 0.0, zc);
    let mut v = Vec::new();
    let top = match rng.random_range(0..6) {
        0 => {
            let ph = w * rng.random_range(0.7..1.0f32);
            v.push(part(bx([x, 0.0, zc], [0.03, w, ph]), plate));
            zc + ph / 2.0
        }
        1 => {
            // Equilateral, point up; centroid at the plate centre.
            let t = ngon(c, w / 3f32.sqrt(), 3, Vec3::Y, Vec3::Z, TAU / 4.0);
            fan(&mut v, &t, plate);
            zc + w / 3f32.sqrt()
        }
        2 => {
            let t = ngon(c, w / 3f32.sqrt(), 3, Vec3::Y, Vec3::Z, -TAU / 4.0);
            fan(&mut v, &t, plate);
            zc + w / 3f32.sqrt() * 0.5
        }
        3 => {
            fan(&mut v, &ngon(c, w / 2.0, 12, Vec3::Y, Vec3::Z, 0.0), plate);
            zc + w / 2.0
        }
        4 => {
            // Across the flats w.
            let rr = w / 2.0 / (TAU / 16.0).cos();
            fan(&mut v, &ngon(c, rr, 8, Vec3::Y, Vec3::Z, TAU / 16.0), plate);
            zc + w / 2.0
        }
        _ => {
            fan(&mut v, &ngon(c, w / 2.0, 4, Vec3::Y, Vec3::Z, 0.0), plate);
            zc + w / 2.0
        }
    };
    if rng.random_bool(0.25) {
        let ph = w * 0.3;
        v.push(part(bx([x, 0.0, h - 0.05 - ph / 2.0], [0.03, w * 0.8, ph]), plate));
    }
    v.push(part(cyl(0.0, 0.0, 0.04, 0.0, top - 0.02), pole));
    v
}

/// A straight fence segment along local x of length `l`, posts every 2-3 m: chain-link (a porous mesh
/// between thin steel posts, as often as in the legacy edition), close-boarded panels, horizontal rails
/// with gaps, or a picket fence of slats with gaps (rails instead where that would take too many slats).
pub fn fence<R: Rng>(rng: &mut R, sf: &mut Surfaces, l: f32) -> Vec<Part> {
    let h = rng.random_range(0.9..2.0f32);
    let porous = rng.random_bool(0.4);
    let refl = rng.random_range(0.2..0.45f32);
    let s = sf.add(Sem::Fence, 0, refl, 0.0);
    let spacing = rng.random_range(2.0..3.0f32);
    let n = (l / spacing).ceil().max(1.0) as usize;
    let post_x = |k: usize| -l / 2.0 + l * k as f32 / n as f32;
    let mut v = Vec::new();
    if porous {
        let mesh = sf.add(Sem::Fence, 0, refl, 25.0);
        v.push(part(bx([0.0, 0.0, h / 2.0], [l, 0.05, h]), mesh));
        for k in 0..=n {
            v.push(part(cyl(post_x(k), 0.0, 0.03, 0.0, h + 0.05), s));
        }
        v.push(part(bx([0.0, 0.0, h], [l, 0.04, 0.04]), s));
        return v;
    }
    for k in 0..=n {
        v.push(part(bx([post_x(k), 0.0, h / 2.0], [0.1, 0.1, h]), s));
    }
    let pitch = rng.random_range(0.12..0.17f32);
    let kind = match rng.random_range(0..20) {
        0..=7 => 0,
        8..=14 => 1,
        _ if l / pitch <= 160.0 => 2,
        _ => 1,
    };
    match kind {
        0 => v.push(part(bx([0.0, 0.07, (h - 0.05) / 2.0 + 0.05], [l, 0.03, h - 0.05]), s)),
        1 => {
            let rails = rng.random_range(3..=5);
            let rh = rng.random_range(0.1..0.15f32);
            for k in 0..rails {
                let z = 0.2 + (h - 0.2 - rh / 2.0) * k as f32 / (rails - 1) as f32;
                v.push(part(bx([0.0, 0.065, z], [l, 0.03, rh]), s));
            }
        }
        _ => {
            let sw = pitch * rng.random_range(0.5..0.65f32);
            let m = (l / pitch).floor().max(1.0) as usize;
            for k in 0..m {
                let x = -l / 2.0 + pitch * (k as f32 + 0.5);
                v.push(part(bx([x, 0.08, h / 2.0 + 0.025], [sw, 0.02, h - 0.05]), s));
            }
            for z in [0.25, h - 0.2] {
                v.push(part(bx([0.0, 0.06, z], [l, 0.02, 0.08]), s));
            }
        }
    }
    v
}

/// A building of footprint `l` x `d` (x along the street) and height `h`, street facade at local y = 0
/// facing -y, body towards +y. The facade has relief: piers between window columns and spandrels between
/// window rows stand 0.15-0.3 m proud of the glass, storeys of about 3 m, a ground floor with a door (shop
/// windows on some), balconies on some; the roof has an edge, sometimes a setback top storey; long
/// buildings sometimes step to a second height; low buildings are often gabled houses. At most about 200
/// primitives.
///
/// Public figures: storey height 2.9-3.3 m (shops 3.5-4.5 m), sill 0.9 m, window head 0.6 m under the next
/// floor, balconies 0.9-1.5 m deep with 1 m railings, roof pitch 30-45 degrees.
pub fn building<R: Rng>(rng: &mut R, sf: &mut Surfaces, l: f32, d: f32, h: f32) -> Vec<Part> {
    let wall = sf.add(Sem::Building, 0, rng.random_range(0.15..0.5), 0.0);
    let glass = sf.add(Sem::Building, 0, rng.random_range(0.05..0.12), 0.0);
    let mut v = Vec::new();
    if h <= 9.5 && rng.random_bool(0.6) {
        // A house: the ridge along the street, eaves at least one storey up.
        let pitch = rng.random_range(30f32..45.0).to_radians();
        let rise = (0.5 * d * pitch.tan()).min(h - 2.8).max(0.0);
        // Too flat a roof to draw: the house keeps a flat top at its full height.
        let rise = if rise > 0.5 { rise } else { 0.0 };
        let ze = h - rise;
        facade(rng, &mut v, wall, glass, [-l / 2.0, l / 2.0], d, ze);
        if rise > 0.5 {
            let roof = sf.add(Sem::Building, 0, rng.random_range(0.1..0.3), 0.0);
            let o = rng.random_range(0.3..0.5f32);
            let drop = o * rise / (0.5 * d);
            let (x0, x1, ym) = (-l / 2.0 - o, l / 2.0 + o, d / 2.0);
            for ye in [-o, d + o] {
                quad(&mut v, v3(x0, ye, ze - drop), v3(x1, ye, ze - drop), v3(x1, ym, h), v3(x0, ym, h), roof);
            }
            for x in [-l / 2.0, l / 2.0] {
                tri(&mut v, v3(x, 0.0, ze), v3(x, d, ze), v3(x, ym, h), wall);
            }
        }
        return v;
    }
    if l >= 14.0 && h >= 9.0 && rng.random_bool(0.3) {
        let xs = -l / 2.0 + l * rng.random_range(0.35..0.65f32);
        let h2 = (h - 3.0 * rng.random_range(1..=2) as f32).max(6.0);
        let (ha, hb) = if rng.random_bool(0.5) { (h, h2) } else { (h2, h) };
        block(rng, &mut v, wall, glass, [-l / 2.0, xs], d, ha);
        block(rng, &mut v, wall, glass, [xs, l / 2.0], d, hb);
    } else {
        block(rng, &mut v, wall, glass, [-l / 2.0, l / 2.0], d, h);
    }
    v
}

/// A flat-roofed block between `xs[0]` and `xs[1]`: facade, roof edge (cornice), sometimes a top storey set
/// back behind a terrace railing.
fn block<R: Rng>(rng: &mut R, v: &mut Vec<Part>, wall: u32, glass: u32, xs: [f32; 2], d: f32, h: f32) {
    let setback = h >= 9.0 && rng.random_bool(0.25);
    let top = if setback { h - 3.0 } else { h };
    facade(rng, v, wall, glass, xs, d, top);
    let proj = rng.random_range(0.1..0.35f32);
    v.push(part(span(xs, [-proj, 0.5], [top - 0.35, top]), wall));
    if setback {
        let sb = rng.random_range(1.5..2.5f32).min(d * 0.5);
        v.push(part(span(xs, [sb, d], [top, h]), wall));
        v.push(part(span([xs[0] + 0.3, xs[1] - 0.3], [sb - 0.02, sb], [top + 0.9, h - 0.5]), glass));
        v.push(part(span(xs, [0.0, 0.05], [top, top + 1.0]), wall));
    }
}

/// Street facade and body of one block up to `top`: the body's wall behind a glass plane, in front of it a
/// grid of piers and spandrels (so windows are recessed), a plinth open at the door, balconies on some.
fn facade<R: Rng>(rng: &mut R, v: &mut Vec<Part>, wall: u32, glass: u32, xs: [f32; 2], d: f32, top: f32) {
    let [x0, x1] = xs;
    let rec = rng.random_range(0.15..0.3f32);
    let shop = top >= 8.0 && rng.random_bool(0.5);
    let gf = if shop { rng.random_range(3.5..4.5f32) } else { rng.random_range(2.9..3.3f32) };
    let fl = rng.random_range(2.9..3.3f32);
    let len = x1 - x0;
    let nb = ((len - 0.6) / rng.random_range(2.4..3.4f32)).floor().max(1.0) as usize;
    let bay = len / nb as f32;
    let win = bay * rng.random_range(0.4..0.6f32);
    let pw = (bay - win) / 2.0;
    v.push(part(span(xs, [rec + 0.03, d], [0.0, top]), wall));
    v.push(part(span(xs, [rec, rec + 0.03], [0.0, top]), glass));
    for k in 0..=nb {
        let xc = x0 + k as f32 * bay;
        v.push(part(span([(xc - pw).max(x0), (xc + pw).min(x1)], [0.0, rec], [0.0, top]), wall));
    }
    let (sill0, head0) = if shop { (0.4f32, gf - 0.5) } else { (0.9f32, gf - 0.6) };
    let door = rng.random_range(0..nb);
    let (da, db) = (x0 + door as f32 * bay + pw, x0 + (door + 1) as f32 * bay - pw);
    v.push(part(span([x0, da], [0.0, rec], [0.0, sill0.min(top)]), wall));
    v.push(part(span([db, x1], [0.0, rec], [0.0, sill0.min(top)]), wall));
    let mut head = head0.min(top);
    let mut zf = gf;
    let mut floors = Vec::new();
    while zf + 2.5 <= top {
        v.push(part(span(xs, [0.0, rec], [head, zf + 0.9]), wall));
        floors.push(zf);
        head = (zf + fl - 0.6).min(top - 0.4);
        zf += fl;
    }
    if head < top - 0.05 {
        v.push(part(span(xs, [0.0, rec], [head, top]), wall));
    }
    if !floors.is_empty() && rng.random_bool(0.35) {
        let depth = rng.random_range(0.9..1.5f32);
        let rail = rng.random_range(0.9..1.1f32);
        let spans: Vec<[f32; 2]> = if rng.random_bool(0.4) {
            vec![[x0 + 0.3, x1 - 0.3]]
        } else {
            let every = rng.random_range(1..=2);
            (0..nb)
                .step_by(every)
                .map(|k| x0 + (k as f32 + 0.5) * bay)
                .map(|c| [c - win / 2.0 - 0.3, c + win / 2.0 + 0.3])
                .collect()
        };
        for &zf in &floors {
            for &sx in &spans {
                v.push(part(span(sx, [-depth, 0.0], [zf - 0.15, zf + 0.05]), wall));
                v.push(part(span(sx, [-depth, -depth + 0.05], [zf + 0.05, zf + rail]), wall));
            }
        }
    }
}

/// Small clutter SemanticKITTI leaves unlabelled (other-object): a wheelie bin with its lid, a round litter
/// bin on a post, a bench (legs, seat, backrest), a bollard with a round top, or a utility cabinet.
///
/// Public figures: 240 l wheelie bin 0.58 x 0.74 x 1.07 m; bench seat 0.45 m high; bollards 0.8-1.0 m.
pub fn clutter<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let s = sf.add(Sem::OtherObject, 0, rng.random_range(0.1..0.5), 0.0);
    match rng.random_range(0..5) {
        0 => vec![part(bx([0.0, 0.0, 0.5], [0.58, 0.72, 1.0]), s), part(bx([-0.02, 0.0, 1.03], [0.64, 0.76, 0.06]), s)],
        1 => {
            let r = rng.random_range(0.22..0.3f32);
            vec![part(cyl(0.0, 0.0, 0.04, 0.0, 0.5), s), part(cyl(0.0, 0.0, r, 0.4, 1.0), s)]
        }
        2 => {
            let l = rng.random_range(1.5..2.0f32);
            let mut v =
                vec![part(bx([0.0, 0.0, 0.45], [l, 0.45, 0.06]), s), part(bx([0.0, 0.21, 0.7], [l, 0.05, 0.4]), s)];
            for sx in [-1.0f32, 1.0] {
                v.push(part(bx([sx * (l / 2.0 - 0.15), 0.0, 0.21], [0.06, 0.42, 0.42]), s));
            }
            v
        }
        3 => {
            let r = rng.random_range(0.08..0.12f32);
            let h = rng.random_range(0.8..1.0f32);
            vec![part(cyl(0.0, 0.0, r, 0.0, h - r * 0.5), s), part(blob(v3(0.0, 0.0, h - r * 0.5), r, r * 0.5), s)]
        }
        _ => vec![part(bx([0.0, 0.0, 0.6], [0.8, 0.35, 1.2]), s)],
    }
}

/// A bus shelter (other-structure): roof on four posts, a glass back wall, a glass or advertising side panel,
/// a bench inside; open towards the street (-y).
///
/// Public figures: shelters 3-4 m long, 1.4-1.6 m deep, 2.3-2.5 m high.
pub fn shelter<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let s = sf.add(Sem::OtherStructure, 0, rng.random_range(0.1..0.4), 0.0);
    let glass = sf.add(Sem::OtherStructure, 0, rng.random_range(0.05..0.1), 0.0);
    let l = rng.random_range(3.0..4.0f32);
    let h = rng.random_range(2.3..2.5f32);
    let mut v = vec![
        part(span([-l / 2.0 - 0.05, l / 2.0 + 0.05], [-0.8, 0.8], [h, h + 0.12]), s),
        part(span([-l / 2.0, l / 2.0], [0.68, 0.72], [0.1, h]), glass),
        part(span([-l / 2.0 + 0.4, l / 2.0 - 0.4], [0.4, 0.65], [0.42, 0.48]), s),
    ];
    for sx in [-1.0f32, 1.0] {
        for y in [-0.65f32, 0.7] {
            v.push(part(bx([sx * l / 2.0, y, h / 2.0], [0.08, 0.08, h]), s));
        }
    }
    let side_panel = if rng.random_bool(0.5) { s } else { glass };
    v.push(part(span([-l / 2.0 - 0.03, -l / 2.0 + 0.03], [-0.45, 0.68], [0.1, h]), side_panel));
    v
}

/// A construction-zone barrier of length `l` along x: a concrete jersey barrier (sloped safety-shape
/// section) or a plastic barrier board on two feet.
///
/// Public figures: jersey barrier 0.81 m high, 0.61 m at the base, 0.15 m at the top, the slope breaking
/// at 0.33 m; barrier boards 0.25-0.3 m tall at about 1 m.
pub fn barrier<R: Rng>(rng: &mut R, sf: &mut Surfaces, l: f32) -> Vec<Part> {
    let s = sf.add(Sem::Barrier, 0, rng.random_range(0.3..0.6), 0.0);
    let mut v = Vec::new();
    if rng.random_bool(0.7) {
        let h = rng.random_range(0.8..0.9f32);
        let p = Some(s);
        let mut o = Outline::new();
        for (y, z, wall) in [
            (-0.3f32, 0.0f32, None),
            (0.3, 0.0, p),
            (0.3, 0.075, p),
            (0.2, 0.33, p),
            (0.08, h, p),
            (-0.08, h, p),
            (-0.2, 0.33, p),
            (-0.3, 0.075, p),
        ] {
            o.to(y, z, wall);
        }
        extrude(&mut v, &o, [-l / 2.0, l / 2.0], section, p);
    } else {
        v.push(part(bx([0.0, 0.0, 0.9], [l, 0.05, 0.28]), s));
        for sx in [-1.0f32, 1.0] {
            let x = sx * (l / 2.0 - 0.2);
            v.push(part(bx([x, 0.0, 0.4], [0.06, 0.06, 0.8]), s));
            v.push(part(bx([x, 0.0, 0.04], [0.1, 0.6, 0.08]), s));
        }
    }
    v
}

/// Traffic cone: an eight-sided taper from a square base to the tip.
///
/// Public figures: cones 0.5-0.75 m high on a 0.38 m base.
pub fn cone<R: Rng>(rng: &mut R, sf: &mut Surfaces) -> Vec<Part> {
    let s = sf.add(Sem::TrafficCone, 0, rng.random_range(0.7..0.95), 0.0);
    let h = rng.random_range(0.5..0.75f32);
    let mut v = vec![part(bx([0.0, 0.0, 0.02], [0.38, 0.38, 0.04]), s)];
    let base = ngon(v3(0.0, 0.0, 0.04), 0.15, 8, Vec3::X, Vec3::Y, 0.0);
    let tip = v3(0.0, 0.0, h);
    for k in 0..8 {
        tri(&mut v, base[k], base[(k + 1) % 8], tip, s);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::super::objects::Place;
    use super::super::scene::{Prim, Scene, Surface};
    use super::super::sensor::SensorModel;
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    type Model = fn(&mut ChaCha8Rng, &mut Surfaces) -> Vec<Part>;

    const INST: u32 = 7;

    /// Every model, with the classes its surfaces may carry and the instance id they must carry.
    fn models() -> Vec<(&'static str, Model, &'static [Sem], u32)> {
        vec![
            ("car", |r, s| car(r, s, Sem::Car, INST), &[Sem::Car], INST),
            ("truck", |r, s| truck(r, s, Sem::Truck, INST), &[Sem::Truck], INST),
            ("bus", |r, s| bus(r, s, Sem::Bus, INST), &[Sem::Bus], INST),
            ("van", |r, s| van(r, s, Sem::OtherVehicle, INST), &[Sem::OtherVehicle], INST),
            ("trailer", |r, s| trailer(r, s, Sem::Trailer, INST), &[Sem::Trailer], INST),
            (
                "construction_vehicle",
                |r, s| construction_vehicle(r, s, Sem::ConstructionVehicle, INST),
                &[Sem::ConstructionVehicle],
                INST,
            ),
            ("person", |r, s| person(r, s, Sem::Person, INST), &[Sem::Person], INST),
            ("bicycle", |r, s| bicycle(r, s, Sem::Bicycle, INST), &[Sem::Bicycle], INST),
            ("motorcycle", |r, s| motorcycle(r, s, Sem::Motorcycle, INST), &[Sem::Motorcycle], INST),
            ("bicyclist", |r, s| rider(r, s, Sem::Bicyclist, INST, false), &[Sem::Bicyclist], INST),
            ("motorcyclist", |r, s| rider(r, s, Sem::Motorcyclist, INST, true), &[Sem::Motorcyclist], INST),
            ("tree", |r, s| tree(r, s, true), &[Sem::Trunk, Sem::Vegetation], 0),
            ("small tree", |r, s| tree(r, s, false), &[Sem::Trunk, Sem::Vegetation], 0),
            ("bush", |r, s| bush(r, s), &[Sem::Vegetation], 0),
            ("hedge", |r, s| hedge(r, s, 17.0), &[Sem::Vegetation], 0),
            ("long hedge", |r, s| hedge(r, s, 180.0), &[Sem::Vegetation], 0),
            ("lamp", |r, s| lamp(r, s), &[Sem::Pole], 0),
            ("sign", |r, s| sign(r, s), &[Sem::Pole, Sem::TrafficSign], 0),
            ("fence", |r, s| fence(r, s, 12.0), &[Sem::Fence], 0),
            ("short fence", |r, s| fence(r, s, 2.5), &[Sem::Fence], 0),
            ("long fence", |r, s| fence(r, s, 150.0), &[Sem::Fence], 0),
            ("urban building", |r, s| building(r, s, 28.0, 18.0, 22.0), &[Sem::Building], 0),
            ("building", |r, s| building(r, s, 14.0, 12.0, 12.0), &[Sem::Building], 0),
            ("house", |r, s| building(r, s, 9.0, 10.0, 7.0), &[Sem::Building], 0),
            ("clutter", |r, s| clutter(r, s), &[Sem::OtherObject], 0),
            ("shelter", |r, s| shelter(r, s), &[Sem::OtherStructure], 0),
            ("barrier", |r, s| barrier(r, s, 2.0), &[Sem::Barrier], 0),
            ("cone", |r, s| cone(r, s), &[Sem::TrafficCone], 0),
        ]
    }

    fn build(f: Model, seed: u64) -> (Vec<Part>, Surfaces) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut sf = Surfaces::default();
        // A surface from before the call, which no part may use.
        sf.add(Sem::Road, 0, 0.1, 0.0);
        let parts = f(&mut rng, &mut sf);
        (parts, sf)
    }

    fn local_bounds(parts: &[Part]) -> (Vec3, Vec3) {
        parts.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), p| {
            let (a, b) = p.shape.aabb();
            (lo.min(a), hi.max(b))
        })
    }

    #[test]
    fn triangulation_covers_the_outline() {
        // A car-like outline with two arches (non-convex) in both orientations: the triangles' areas add up
        // to the polygon's and none is flipped.
        let mut o = Outline::new();
        o.to(-2.0, 0.15, None);
        o.arch(-1.3, 0.32, 0.39, 0.15, None, None);
        o.arch(1.3, 0.32, 0.39, 0.15, None, None);
        o.to(2.2, 0.15, None);
        o.to(2.25, 0.45, None);
        o.to(2.2, 0.72, None);
        o.to(1.1, 0.95, None);
        o.to(-2.2, 0.95, None);
        o.to(-2.25, 0.47, None);
        for pts in [o.pts.clone(), o.pts.iter().rev().copied().collect::<Vec<_>>()] {
            let n = pts.len();
            let area: f32 = (0..n).map(|i| cross2([0.0, 0.0], pts[i], pts[(i + 1) % n])).sum::<f32>() / 2.0;
            let tris = triangulate(&pts);
            assert_eq!(tris.len(), n - 2);
            let sum: f32 = tris.iter().map(|t| cross2(pts[t[0]], pts[t[1]], pts[t[2]]) / 2.0).sum();
            assert!((sum - area.abs()).abs() < 1e-3 * area.abs(), "triangles {sum} vs outline {area}");
            // Counter-clockwise whatever the outline's orientation: no triangle is flipped or empty.
            assert!(tris.iter().all(|t| cross2(pts[t[0]], pts[t[1]], pts[t[2]]) > 0.0));
        }
    }

    #[test]
    fn models_are_deterministic_and_label_their_parts() {
        for (name, f, sems, inst) in models() {
            for seed in 0..12 {
                let (a, sa) = build(f, seed);
                let (b, sb) = build(f, seed);
                assert_eq!(a.len(), b.len(), "{name} seed {seed}");
                for (p, q) in a.iter().zip(&b) {
                    assert_eq!((p.shape, p.surf), (q.shape, q.surf), "{name} seed {seed}");
                }
                assert_eq!(sa.list, sb.list, "{name} seed {seed}");
                assert!(!a.is_empty(), "{name}");
                for p in &a {
                    assert!(
                        p.surf >= 1 && (p.surf as usize) < sa.list.len(),
                        "{name}: part on a surface it did not make"
                    );
                    let s = &sa.list[p.surf as usize];
                    assert!(sems.contains(&s.sem), "{name}: {:?}", s.sem);
                    assert_eq!(s.instance, inst, "{name}");
                    assert!(!s.moving);
                    assert!((0.0..=1.0).contains(&s.reflectance), "{name}");
                }
                // Every shape is finite and not degenerate.
                for p in &a {
                    let (lo, hi) = p.shape.aabb();
                    assert!(lo.is_finite() && hi.is_finite(), "{name}");
                    if let Shape::Tri { e1, e2, .. } = p.shape {
                        assert!(e1.cross(e2).length() > 1e-6, "{name}: degenerate triangle");
                    }
                    if let Shape::Ellipsoid { r, .. } = p.shape {
                        assert_eq!(r.x, r.y, "{name}: an ellipsoid Place cannot turn exactly");
                    }
                }
            }
        }
    }

    #[test]
    fn no_porous_surface_on_a_triangle() {
        for (name, f, _, _) in models() {
            for seed in 0..20 {
                let (parts, sf) = build(f, seed);
                for p in &parts {
                    if matches!(p.shape, Shape::Tri { .. }) {
                        assert_eq!(sf.list[p.surf as usize].extinction, 0.0, "{name} seed {seed}: porous triangle");
                    }
                }
            }
        }
        // The porous parts that must exist still do (spokes, foliage, chain-link somewhere over the draws).
        let porous = |f: Model| {
            (0..20).any(|seed| {
                let (parts, sf) = build(f, seed);
                parts.iter().any(|p| sf.list[p.surf as usize].extinction > 0.0)
            })
        };
        for name in ["bicycle", "bicyclist", "tree", "bush", "hedge", "fence"] {
            let f = models().into_iter().find(|m| m.0 == name).unwrap().1;
            assert!(porous(f), "{name} has no porous part");
        }
    }

    #[test]
    fn sizes_match_public_figures() {
        // (model, length x, width y, height z) ranges of the local bounding box.
        type R = [f32; 2];
        let table: [(&str, R, R, R); 15] = [
            ("car", [3.9, 4.9], [1.7, 1.9], [1.4, 1.7]),
            ("truck", [6.0, 12.0], [2.4, 2.6], [2.7, 3.8]),
            ("bus", [10.0, 14.0], [2.4, 2.6], [2.9, 3.6]),
            ("van", [4.8, 6.2], [1.9, 2.1], [1.95, 2.5]),
            ("trailer", [4.0, 9.0], [2.3, 2.5], [1.2, 3.9]),
            ("construction_vehicle", [4.0, 9.0], [2.4, 5.0], [2.5, 5.5]),
            ("person", [0.15, 1.0], [0.4, 0.6], [1.55, 1.9]),
            ("bicycle", [1.6, 1.9], [0.5, 0.7], [0.9, 1.2]),
            ("motorcycle", [1.9, 2.3], [0.6, 0.9], [1.0, 1.3]),
            ("bicyclist", [1.6, 1.95], [0.5, 0.7], [1.45, 2.0]),
            ("motorcyclist", [1.9, 2.3], [0.6, 0.9], [1.45, 2.0]),
            ("tree", [3.0, 8.0], [3.0, 8.0], [4.5, 12.0]),
            ("small tree", [2.2, 5.0], [2.2, 5.0], [3.0, 7.5]),
            ("sign", [0.08, 0.2], [0.6, 0.9], [2.4, 4.0]),
            ("lamp", [0.15, 5.1], [0.15, 0.75], [6.0, 9.1]),
        ];
        let all = models();
        for (name, lx, ly, lz) in table {
            let f = all.iter().find(|m| m.0 == name).unwrap().1;
            for seed in 0..30 {
                let (parts, _) = build(f, seed);
                let (lo, hi) = local_bounds(&parts);
                let e = hi - lo;
                let ok = |v: f32, r: R| v >= r[0] - 1e-3 && v <= r[1] + 1e-3;
                assert!(ok(e.x, lx) && ok(e.y, ly) && ok(e.z, lz), "{name} seed {seed}: {e:?}");
                assert!(lo.z > -1e-3 && lo.z < 0.05, "{name} seed {seed}: stands at {}", lo.z);
                // Centred on the origin (within a third of the size); a lamp's arm reaches out over the road.
                let c = (lo + hi) * 0.5;
                assert!(
                    name == "lamp" || c.x.abs() < e.x / 3.0 + 0.05 && c.y.abs() < e.y / 3.0 + 0.05,
                    "{name} seed {seed}: centre {c:?}"
                );
            }
        }
        // Wheels of cars: radius 0.31-0.33 m (SUVs to 0.36): the lowest tread box ends on the ground.
        for seed in 0..20 {
            let (parts, _) = build(models()[0].1, seed);
            let r = parts
                .iter()
                .filter_map(|p| match p.shape {
                    Shape::Box { c, h, .. } if h.z > h.x && c.z < 0.4 => Some(c.z),
                    _ => None,
                })
                .fold(0.0f32, f32::max);
            assert!((0.31..=0.36).contains(&r), "wheel radius {r}");
        }
        // Buildings keep their footprint (relief and roof edges may stand up to 1.5 m proud of the facade and
        // eaves 0.5 m beyond the ends) and height.
        for (l, d, h) in [(28.0f32, 18.0f32, 22.0f32), (14.0, 12.0, 12.0), (9.0, 10.0, 7.0), (6.0, 8.0, 5.0)] {
            for seed in 0..30 {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let mut sf = Surfaces::default();
                let parts = building(&mut rng, &mut sf, l, d, h);
                let (lo, hi) = local_bounds(&parts);
                assert!(lo.x >= -l / 2.0 - 0.51 && hi.x <= l / 2.0 + 0.51, "building x {lo} {hi}");
                assert!(lo.y >= -1.51 && hi.y <= d + 0.51, "building y {lo} {hi}");
                assert!(lo.z >= 0.0 && (hi.z - h).abs() < 1e-3, "building z {lo} {hi} (h {h})");
            }
        }
    }

    #[test]
    fn primitive_counts_stay_moderate() {
        let budget = |name: &str| match name {
            "car" => 120,
            "person" => 22,
            "bicycle" => 60,
            "urban building" | "building" | "house" => 300,
            "bus" => 170,
            _ => 200,
        };
        for (name, f, _, _) in models() {
            let counts: Vec<usize> = (0..40).map(|seed| build(f, seed).0.len()).collect();
            let (min, max) = (counts.iter().min().unwrap(), counts.iter().max().unwrap());
            let mean = counts.iter().sum::<usize>() as f32 / counts.len() as f32;
            eprintln!("primitives {name:>22}: {min:>3} to {max:>3} (mean {mean:.0})");
            assert!(*max <= budget(name), "{name}: {max} primitives");
        }
    }

    /// Rays of the KITTI HDL-64E at 1.73 m that hit `parts` placed at `place`, and rays that hit the placed
    /// parts' bounding box (the bounding-silhouette count). Every beam and every column of the object's
    /// azimuth window; no ground, noise or dropout.
    fn scan_hits(parts: &[Part], sf: &Surfaces, place: Place) -> (usize, usize) {
        let mut prims = Vec::new();
        place.apply(parts, &mut prims);
        let (lo, hi) =
            prims.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), p| {
                let (a, b) = p.shape.aabb();
                (lo.min(a), hi.max(b))
            });
        let bbox = Scene::new(vec![Prim { shape: bx(((lo + hi) * 0.5).into(), (hi - lo).into()), surf: 0 }]);
        let solid = [Surface { sem: Sem::Car, moving: false, instance: 0, reflectance: 0.5, extinction: 0.0 }];
        let scene = Scene::new(prims);
        let sensor = SensorModel::Kitti64.sensor();
        let o = Vec3::new(0.0, 0.0, 1.73);
        let corners = [[lo.x, lo.y], [lo.x, hi.y], [hi.x, lo.y], [hi.x, hi.y]];
        let az: Vec<f32> = corners.iter().map(|c| c[1].atan2(c[0])).collect();
        let (a0, a1) = (
            az.iter().cloned().fold(f32::INFINITY, f32::min) - 0.01,
            az.iter().cloned().fold(f32::NEG_INFINITY, f32::max) + 0.01,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut n, mut nb) = (0, 0);
        for col in 0..sensor.columns {
            let mut a = TAU * col as f32 / sensor.columns as f32;
            if a > std::f32::consts::PI {
                a -= TAU;
            }
            if a < a0 || a > a1 {
                continue;
            }
            let (sa, ca) = a.sin_cos();
            for &e in &sensor.elevations {
                let (se, ce) = e.sin_cos();
                let d = Vec3::new(ce * ca, ce * sa, se);
                n += scene.cast(o, d, sensor.max_range_m, &sf.list, &mut rng).is_some() as usize;
                nb += bbox.cast(o, d, sensor.max_range_m, &solid, &mut rng).is_some() as usize;
            }
        }
        (n, nb)
    }

    /// Returns of single objects at 10 m (centre 10 m ahead of the sensor) for the KITTI HDL-64E.
    ///
    /// Reference: the HDL-64E steps 0.1728 deg in azimuth and about 0.33 deg (upper block, +2 to -8.33 deg)
    /// and 0.52 deg (lower block) in elevation, so one return covers about 3.0 x 5.8 cm at 10 m (9 cm in the
    /// lower block, which at 1.73 m starts 0.27 m above the ground at 10 m). Expected counts, worked out
    /// from the public sizes before running:
    /// - car broadside (4.5 x 1.45 m side, near face at 9.1 m): the box silhouette is about 160 columns x
    ///   22 beams, ~3500 returns; the side profile fills 0.7-0.8 of it (lost: the 0.15 m clearance between
    ///   the wheels and the corners above the beltline, where the glasshouse slopes in), so ~2700: assert
    ///   1800-4000 and 55-95% of the box count.
    /// - car end-on (1.8 x 1.45 m face at 7.75 m, with hood and roof seen from above): box about 76 columns
    ///   x 28 beams, ~2000; the front fills 0.75-0.9 (clearance, narrower glasshouse, rays over the rear
    ///   window): assert 1000-2400 and 55-100%.
    /// - standing pedestrian facing the sensor (0.53 x 1.75 m): box ~17 columns x 27 beams, ~450; legs,
    ///   torso, arms and head fill about 0.6-0.7 (gaps between legs and beside the torso): assert 180-500
    ///   and 35-90%.
    /// - bicycle broadside (1.75 x 1.05 m): box ~60 columns x 15 beams, ~900; tyres and rims (0.2 m2), thin
    ///   tubes (0.12 m2), saddle and cranks and the spokes (0.2 m2 stopping a quarter of the rays) make
    ///   ~0.45 m2 of 1.84 m2, a quarter: assert 100-400 and 12-45%.
    #[test]
    fn scan_counts_at_ten_metres() {
        let place = |yaw: f32| Place { x: 10.0, y: 0.0, z: 0.0, yaw };
        let quarter = std::f32::consts::FRAC_PI_2;
        let check = |what: &str, parts: &[Part], sf: &Surfaces, yaw: f32, abs: [usize; 2], rel: [f32; 2]| {
            let (n, nb) = scan_hits(parts, sf, place(yaw));
            let share = n as f32 / nb as f32;
            eprintln!("{what:>28}: {n:>5} returns ({:.0}% of {nb} on its bounding box)", share * 100.0);
            assert!(n >= abs[0] && n <= abs[1], "{what}: {n} returns");
            assert!(share >= rel[0] && share <= rel[1], "{what}: {share} of the box");
        };
        for seed in 0..3 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut sf = Surfaces::default();
            let parts = car(&mut rng, &mut sf, Sem::Car, 1);
            let (lo, hi) = local_bounds(&parts);
            eprintln!("car seed {seed}: {:.2} x {:.2} x {:.2} m", hi.x - lo.x, hi.y - lo.y, hi.z - lo.z);
            check("car broadside", &parts, &sf, quarter, [1800, 4000], [0.55, 0.95]);
            check("car end-on", &parts, &sf, 0.0, [1000, 2400], [0.55, 1.0]);
        }
        let mut sf = Surfaces::default();
        let s = sf.add(Sem::Person, 1, 0.3, 0.0);
        // Facing the sensor: the person's front (+x) towards -x.
        check(
            "pedestrian (1.75 m) standing",
            &person_parts(s, 1.75, [0.0; 3]),
            &sf,
            std::f32::consts::PI,
            [180, 500],
            [0.35, 0.9],
        );
        for seed in 0..3 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut sf = Surfaces::default();
            let parts = bicycle(&mut rng, &mut sf, Sem::Bicycle, 1);
            check("bicycle broadside", &parts, &sf, quarter, [100, 400], [0.12, 0.45]);
        }
    }
}
