//! The ego vehicle's drive: a random walk on the street grid, lane-following with rounded turns, a speed
//! profile with braking before turns and occasional stops, sampled at the sensor rate.

use rand::Rng;

/// A dense lane-centre path with its time law.
#[derive(Clone, Debug)]
pub struct Route {
    /// Path samples (x, y), at most `STEP_M` apart.
    pub xy: Vec<[f64; 2]>,
    /// Arc length of each sample, metres.
    pub s: Vec<f64>,
    /// Time (s) at which the ego passes each sample; non-decreasing (stops make it jump).
    pub t: Vec<f64>,
    /// Grid nodes visited, in order, with the heading (axis index 0..4) of the segment that leaves them.
    pub nodes: Vec<([i32; 2], usize)>,
}

const STEP_M: f64 = 0.25;
/// Unit headings: +x, +y, -x, -y; a left turn adds 1.
pub const DIRS: [[f64; 2]; 4] = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]];

/// Everything the walk needs to know about the street grid.
pub trait Grid {
    /// World position of grid node (i, j).
    fn node(&self, ij: [i32; 2]) -> [f64; 2];
    /// Lateral offset of the ego lane right of the centre line of the street leaving `ij` with heading `dir`.
    fn lane_offset(&self, ij: [i32; 2], dir: usize) -> f64;
    /// Whether a node lies inside the generated grid (with margin).
    fn inside(&self, ij: [i32; 2]) -> bool;
}

/// Random walk from `start` until the path is at least `length_m` long.
pub fn random_walk<R: Rng, G: Grid>(
    rng: &mut R,
    grid: &G,
    start: [i32; 2],
    dir0: usize,
    length_m: f64,
) -> Vec<([i32; 2], usize)> {
    let mut nodes = vec![(start, dir0)];
    let mut cur = start;
    let mut dir = dir0;
    let mut len = 0.0;
    while len < length_m {
        let d = DIRS[dir];
        let next = [cur[0] + d[0] as i32, cur[1] + d[1] as i32];
        let (a, b) = (grid.node(cur), grid.node(next));
        len += (b[0] - a[0]).abs() + (b[1] - a[1]).abs();
        cur = next;
        // Straight most of the time; turn where the grid ends.
        let mut choice = match rng.random_range(0..10) {
            0..=5 => dir,
            6 | 7 => (dir + 1) % 4,
            _ => (dir + 3) % 4,
        };
        for _ in 0..4 {
            let d = DIRS[choice];
            if grid.inside([cur[0] + d[0] as i32, cur[1] + d[1] as i32]) && choice != (dir + 2) % 4 {
                break;
            }
            choice = (choice + 1) % 4;
        }
        dir = choice;
        nodes.push((cur, dir));
    }
    nodes
}

/// Lane-centre polyline with quarter-circle turns, and its time law.
pub fn build<R: Rng, G: Grid>(rng: &mut R, grid: &G, nodes: Vec<([i32; 2], usize)>, cruise_mps: f64) -> Route {
    // Corners: where the incoming and outgoing lane lines cross.
    let mut corners: Vec<([f64; 2], usize, usize)> = Vec::new(); // (point, dir_in, dir_out)
    for w in 0..nodes.len() {
        let (ij, dout) = nodes[w];
        let din = if w == 0 { dout } else { nodes[w - 1].1 };
        let n = grid.node(ij);
        let r = |d: usize| [DIRS[d][1], -DIRS[d][0]];
        let off_in = grid.lane_offset(if w == 0 { ij } else { nodes[w - 1].0 }, din);
        let off_out = grid.lane_offset(ij, dout);
        let (ri, ro) = (r(din), r(dout));
        let p = if din == dout {
            [n[0] + ro[0] * off_out, n[1] + ro[1] * off_out]
        } else {
            [n[0] + ri[0] * off_in + ro[0] * off_out, n[1] + ri[1] * off_in + ro[1] * off_out]
        };
        corners.push((p, din, dout));
    }
    let mut xy: Vec<[f64; 2]> = Vec::new();
    let mut turn_marks: Vec<(usize, usize)> = Vec::new(); // sample ranges of turns
    let push_line = |xy: &mut Vec<[f64; 2]>, a: [f64; 2], b: [f64; 2]| {
        let l = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let n = (l / STEP_M).ceil().max(1.0) as usize;
        for k in 0..n {
            let f = k as f64 / n as f64;
            xy.push([a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]);
        }
    };
    let mut cursor = corners[0].0;
    for (k, &(c, din, dout)) in corners.iter().enumerate().skip(1) {
        if din == dout || k == corners.len() - 1 {
            push_line(&mut xy, cursor, c);
            cursor = c;
            continue;
        }
        let left = dout == (din + 1) % 4;
        let radius = if left { 9.0 } else { 5.5 };
        let (a, b) = (DIRS[din], DIRS[dout]);
        let start = [c[0] - a[0] * radius, c[1] - a[1] * radius];
        let end = [c[0] + b[0] * radius, c[1] + b[1] * radius];
        push_line(&mut xy, cursor, start);
        let centre = [start[0] + b[0] * radius, start[1] + b[1] * radius];
        let a0 = (start[1] - centre[1]).atan2(start[0] - centre[0]);
        let sweep = if left { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
        let n = ((radius * sweep.abs()) / STEP_M).ceil() as usize;
        let first = xy.len();
        for q in 0..n {
            let ang = a0 + sweep * q as f64 / n as f64;
            xy.push([centre[0] + radius * ang.cos(), centre[1] + radius * ang.sin()]);
        }
        turn_marks.push((first, xy.len()));
        cursor = end;
    }
    xy.push(cursor);
    let mut s = vec![0.0; xy.len()];
    for k in 1..xy.len() {
        s[k] = s[k - 1] + ((xy[k][0] - xy[k - 1][0]).powi(2) + (xy[k][1] - xy[k - 1][1]).powi(2)).sqrt();
    }
    // Speed limits: cruise, slow in turns, a stop before some turns and crossings.
    let mut vmax = vec![cruise_mps; xy.len()];
    let mut dwell = vec![0.0; xy.len()];
    for &(a, b) in &turn_marks {
        for v in &mut vmax[a..b] {
            *v = v.min(4.5);
        }
        if rng.random_bool(0.25) {
            let stop = a.saturating_sub((6.0 / STEP_M) as usize);
            vmax[stop] = 0.3;
            dwell[stop] = rng.random_range(2.0..6.0);
        }
    }
    // Braking (2.5 m/s^2) and acceleration (1.5 m/s^2) limits as backward / forward passes.
    for k in (0..xy.len() - 1).rev() {
        let ds = s[k + 1] - s[k];
        vmax[k] = vmax[k].min((vmax[k + 1].powi(2) + 2.0 * 2.5 * ds).sqrt());
    }
    let mut v = vmax.clone();
    v[0] = vmax[0];
    for k in 1..xy.len() {
        let ds = s[k] - s[k - 1];
        v[k] = v[k].min((v[k - 1].powi(2) + 2.0 * 1.5 * ds).sqrt()).max(0.3);
    }
    let mut t = vec![0.0; xy.len()];
    for k in 1..xy.len() {
        let ds = s[k] - s[k - 1];
        t[k] = t[k - 1] + 2.0 * ds / (v[k] + v[k - 1]) + dwell[k - 1];
    }
    Route { xy, s, t, nodes }
}

impl Route {
    pub fn duration(&self) -> f64 {
        *self.t.last().unwrap_or(&0.0)
    }

    /// Position and heading (radians) at time `time`.
    pub fn at_time(&self, time: f64) -> ([f64; 2], f64) {
        let k = self.t.partition_point(|&tk| tk <= time).clamp(1, self.t.len() - 1);
        let (t0, t1) = (self.t[k - 1], self.t[k]);
        let f = if t1 > t0 { ((time - t0) / (t1 - t0)).clamp(0.0, 1.0) } else { 1.0 };
        let (a, b) = (self.xy[k - 1], self.xy[k]);
        let p = [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f];
        // Heading from a chord of a few samples, so the stop dwell (no motion) keeps its heading.
        let (i0, i1) = (k.saturating_sub(2), (k + 2).min(self.xy.len() - 1));
        let yaw = (self.xy[i1][1] - self.xy[i0][1]).atan2(self.xy[i1][0] - self.xy[i0][0]);
        (p, yaw)
    }

    /// Time at which the ego passes arc length `s`.
    pub fn time_at_s(&self, s: f64) -> f64 {
        let k = self.s.partition_point(|&sk| sk <= s).clamp(1, self.s.len() - 1);
        self.t[k - 1]
    }

    /// Arc length (m) the ego has driven by time `t` (s): that of the first route point reached at `t` or
    /// later, the whole route if it ends before.
    pub fn s_at_time(&self, t: f64) -> f64 {
        let route_len = self.s.last().copied().unwrap_or(0.0);
        self.s[self.t.partition_point(|&tk| tk < t).min(self.s.len() - 1)].min(route_len)
    }
}
