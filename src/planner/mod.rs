//! Planners. For now the straight-line lawnmower used by the demo; the TIGRIS, greedy and
//! diffusion planners come in later issues and plug in beside it.

use crate::trajectory::{Pose, Trajectory, TrajectorySet};

/// Boustrophedon lawnmower for a team of `k`: the map is cut into `k` vertical strips and
/// each agent sweeps its strip in horizontal lanes `spacing` px apart, with a pose every
/// `step` px, heading along the direction of travel.
pub fn lawnmower(height: usize, width: usize, k: usize, spacing: f64, step: f64) -> TrajectorySet {
    let k = k.max(1);
    let strip = width as f64 / k as f64;
    let mut out = Vec::with_capacity(k);
    for a in 0..k {
        let x0 = a as f64 * strip + spacing * 0.5;
        let x1 = (a as f64 + 1.0) * strip - spacing * 0.5;
        let mut waypoints = Vec::new();
        let mut y = spacing * 0.5;
        let mut left_to_right = true;
        while y <= height as f64 - 1.0 {
            let (s, e) = if left_to_right { (x0, x1) } else { (x1, x0) };
            waypoints.push((s, y));
            waypoints.push((e, y));
            y += spacing;
            left_to_right = !left_to_right;
        }
        out.push(Trajectory {
            id: a as u32,
            poses: resample(&waypoints, step),
        });
    }
    TrajectorySet::new(out)
}

/// Poses every `step` px along a polyline, heading along the current segment.
fn resample(wp: &[(f64, f64)], step: f64) -> Vec<Pose> {
    let mut poses = Vec::new();
    for seg in wp.windows(2) {
        let ((ax, ay), (bx, by)) = (seg[0], seg[1]);
        let len = (bx - ax).hypot(by - ay);
        let th = (by - ay).atan2(bx - ax);
        let n = (len / step).ceil().max(1.0) as usize;
        for i in 0..n {
            let t = i as f64 / n as f64;
            poses.push(Pose::new(ax + (bx - ax) * t, ay + (by - ay) * t, th));
        }
    }
    if let (Some(&(x, y)), Some(last)) = (wp.last(), poses.last().copied()) {
        poses.push(Pose::new(x, y, last.theta));
    }
    poses
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lawnmower_stays_in_map_and_steps_evenly() {
        let t = lawnmower(64, 96, 3, 16.0, 4.0);
        assert_eq!(t.len(), 3);
        for tr in &t.trajectories {
            assert!(tr.poses.len() > 10);
            for p in &tr.poses {
                assert!(
                    p.x >= 0.0 && p.x <= 95.0 && p.y >= 0.0 && p.y <= 63.0,
                    "{p:?}"
                );
            }
            for w in tr.poses.windows(2) {
                let d = (w[1].x - w[0].x).hypot(w[1].y - w[0].y);
                assert!(d <= 4.0 + 1e-9, "step {d}");
            }
        }
    }
}
