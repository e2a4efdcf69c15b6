//! Waypoint following: a planar plan (grid frame, px) lifted to (x, y, z0, yaw) in metres,
//! preceded by a vertical take-off from the ground, and a reference that moves along the
//! whole path by arc length with a trapezoidal speed profile (cruise speed, bounded
//! acceleration, at rest at both ends).

use super::Setpoint;
use crate::trajectory::Trajectory;

/// The grid-to-world mapping: world x = origin.x + col mpp (east), world y = origin.y - row mpp
/// (north is up the image), heading theta (grid frame) -> yaw -theta.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lift {
    pub metres_per_px: f64,
    pub origin: [f64; 2],
    pub altitude: f64,
}

/// Path vertices (x, y, z, yaw) in metres, take-off vertex first (on the ground under the
/// first pose).
pub fn lift(t: &Trajectory, l: &Lift) -> Vec<[f64; 4]> {
    let w = |x: f64, y: f64| [l.origin[0] + x * l.metres_per_px, l.origin[1] - y * l.metres_per_px];
    let first = t.poses[0];
    let g = w(first.x, first.y);
    // yaw = -theta reduced to (-pi, pi] in f64 (the GPU holds it in f32)
    let yaw = |th: f64| (-th).sin().atan2((-th).cos());
    let mut v = vec![[g[0], g[1], 0.0, yaw(first.theta)]];
    for p in &t.poses {
        let q = w(p.x, p.y);
        v.push([q[0], q[1], l.altitude, yaw(p.theta)]);
    }
    v
}

/// A trapezoidal speed profile over length `len`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    pub len: f64,
    pub vmax: f64,
    pub amax: f64,
    /// Acceleration time, cruise time.
    pub ta: f64,
    pub tc: f64,
}

impl Profile {
    pub fn new(len: f64, vmax: f64, amax: f64) -> Self {
        let ta_full = vmax / amax;
        let da = 0.5 * amax * ta_full * ta_full;
        if 2.0 * da >= len {
            let ta = (len / amax).sqrt();
            Profile { len, vmax: amax * ta, amax, ta, tc: 0.0 }
        } else {
            Profile { len, vmax, amax, ta: ta_full, tc: (len - 2.0 * da) / vmax }
        }
    }

    pub fn duration(&self) -> f64 {
        2.0 * self.ta + self.tc
    }

    /// (s, ds/dt, d2s/dt2) at time t.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let (a, v, ta, tc) = (self.amax, self.vmax, self.ta, self.tc);
        if t <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if t < ta {
            (0.5 * a * t * t, a * t, a)
        } else if t < ta + tc {
            (0.5 * a * ta * ta + v * (t - ta), v, 0.0)
        } else if t < 2.0 * ta + tc {
            let u = 2.0 * ta + tc - t;
            (self.len - 0.5 * a * u * u, a * u, -a)
        } else {
            (self.len, 0.0, 0.0)
        }
    }
}

/// Vertices with cumulative arc length, and the profile over them.
#[derive(Debug, Clone)]
pub struct PathRef {
    pub verts: Vec<[f64; 4]>,
    pub cum: Vec<f64>,
    pub profile: Profile,
}

impl PathRef {
    pub fn new(verts: Vec<[f64; 4]>, speed: f64, accel: f64) -> Self {
        let mut cum = vec![0.0];
        for w in verts.windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2) + (w[1][2] - w[0][2]).powi(2)).sqrt();
            cum.push(cum.last().unwrap() + d);
        }
        let profile = Profile::new(*cum.last().unwrap(), speed, accel);
        PathRef { verts, cum, profile }
    }

    /// The setpoint at time t (segment searched from the start).
    pub fn setpoint_at(&self, t: f64) -> Setpoint {
        self.setpoint(t, &mut 0)
    }

    /// The setpoint at time t; `seg` caches the segment index (it only moves forward).
    pub fn setpoint(&self, t: f64, seg: &mut usize) -> Setpoint {
        let (s, v, a) = self.profile.at(t);
        let last = self.verts.len() - 1;
        while *seg + 1 < last && self.cum[*seg + 1] <= s {
            *seg += 1;
        }
        if last == 0 {
            let p = self.verts[0];
            return Setpoint { p: [p[0], p[1], p[2]], yaw: p[3], ..Default::default() };
        }
        let (p0, p1) = (self.verts[*seg], self.verts[*seg + 1]);
        let l = self.cum[*seg + 1] - self.cum[*seg];
        let u = if l > 0.0 { ((s - self.cum[*seg]) / l).clamp(0.0, 1.0) } else { 0.0 };
        let dir = if l > 0.0 { [0, 1, 2].map(|i| (p1[i] - p0[i]) / l) } else { [0.0; 3] };
        // the take-off leg keeps the first pose's yaw; then each segment's end heading
        let yaw = if *seg == 0 { p0[3] } else { p1[3] };
        Setpoint {
            p: [0, 1, 2].map(|i| p0[i] + u * (p1[i] - p0[i])),
            v: dir.map(|d| d * v),
            a: dir.map(|d| d * a),
            yaw,
        }
    }
}
