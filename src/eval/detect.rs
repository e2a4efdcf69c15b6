//! First detection along flown states: a target counts as found once it has stayed inside
//! the camera's footprint (ground range and field of view around the drone's yaw, the
//! planner's sector sensor in metres) for `dwell_s` seconds of flight without a break, with
//! the drone at least `min_alt_m` up (not while it climbs from take-off).

use serde::Serialize;

/// The camera as detection sees it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Camera {
    /// Ground range, m.
    pub range_m: f64,
    /// Total field of view, degrees, centred on the drone's yaw.
    pub fov_deg: f64,
    /// How long the target must stay in view, s.
    pub dwell_s: f64,
    /// Lowest altitude at which the camera counts, m.
    pub min_alt_m: f64,
}

/// One flown state: time (s), ENU position (m), ENU yaw (radians counter-clockwise from east).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub p: [f64; 3],
    pub yaw: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Detection {
    /// When the dwell completed, s.
    pub time_s: f64,
    /// Which target (index into the list given).
    pub target: usize,
    /// Where the drone was then, ENU m.
    pub at: [f64; 3],
}

impl Camera {
    /// Whether `target` (ENU east, north) is in view from `s`.
    pub fn sees(&self, s: &Sample, target: [f64; 2]) -> bool {
        let (dx, dy) = (target[0] - s.p[0], target[1] - s.p[1]);
        let d = dx.hypot(dy);
        if !(s.p[2] >= self.min_alt_m && d <= self.range_m) {
            return false;
        }
        if d < 1e-9 {
            return true;
        }
        let off =
            (dy.atan2(dx) - s.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        off.abs() <= (self.fov_deg / 2.0).to_radians()
    }

    /// The first detection of any of `targets` along `track` (in time order).
    pub fn first_detection(&self, track: &[Sample], targets: &[[f64; 2]]) -> Option<Detection> {
        let mut since: Vec<Option<f64>> = vec![None; targets.len()];
        track.iter().find_map(|s| self.step(&mut since, s, targets))
    }

    /// One state of a track flown in time order: `since` (one per target, None to start)
    /// holds when each target came into view; returns the detection this state completes.
    pub fn step(&self, since: &mut [Option<f64>], s: &Sample, targets: &[[f64; 2]]) -> Option<Detection> {
        for (k, &tg) in targets.iter().enumerate() {
            if self.sees(s, tg) {
                let t0 = *since[k].get_or_insert(s.t);
                if s.t - t0 >= self.dwell_s - 1e-9 {
                    return Some(Detection { time_s: s.t, target: k, at: s.p });
                }
            } else {
                since[k] = None;
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        Camera { range_m: 100.0, fov_deg: 60.0, dwell_s: 1.0, min_alt_m: 10.0 }
    }

    #[test]
    fn a_drone_flying_east_at_5_m_s_finds_a_target_ahead_when_the_dwell_completes() {
        // flying east along y = 0 at 40 m from x = -500; target at (0, 30): it enters the
        // 100 m range where the bearing is inside +-30 deg of east: at x = -sqrt(100^2 - 30^2)
        // = -95.39 the bearing is 17.5 deg, so in view from t = (500 - 95.39) / 5 = 80.92 s;
        // samples every 0.1 s: first inside at t = 81.0, dwell complete at t = 82.0
        let track: Vec<Sample> = (0..3000)
            .map(|i| i as f64 * 0.1)
            .map(|t| Sample { t, p: [-500.0 + 5.0 * t, 0.0, 40.0], yaw: 0.0 })
            .collect();
        let d = cam().first_detection(&track, &[[0.0, 30.0]]).unwrap();
        assert!((d.time_s - 82.0).abs() < 1e-9, "{d:?}");
        assert!((d.at[0] - (-90.0)).abs() < 1e-6);
        // flying west (yaw pi) away from it, from 100 m west of it: never
        let away: Vec<Sample> = track
            .iter()
            .map(|s| Sample { p: [-100.0 - 5.0 * s.t, 0.0, 40.0], yaw: std::f64::consts::PI, ..*s })
            .collect();
        assert_eq!(cam().first_detection(&away, &[[0.0, 30.0]]), None);
        // a glimpse shorter than the dwell is not a detection
        let brief: Vec<Sample> = (0..6).map(|i| Sample { t: i as f64 * 0.2, p: [0.0, 0.0, 40.0], yaw: 0.0 }).collect();
        assert_eq!(cam().first_detection(&brief[..3], &[[50.0, 0.0]]), None);
        assert!((cam().first_detection(&brief, &[[50.0, 0.0]]).unwrap().time_s - 1.0).abs() < 1e-9);
        // on the ground (climbing from take-off) the camera does not count
        let low: Vec<Sample> = brief.iter().map(|s| Sample { p: [0.0, 0.0, 5.0], ..*s }).collect();
        assert_eq!(cam().first_detection(&low, &[[50.0, 0.0]]), None);
        // the second of two targets, straight below
        let d = cam().first_detection(&brief, &[[1e4, 0.0], [0.0, 0.0]]).unwrap();
        assert_eq!(d.target, 1);
    }
}
