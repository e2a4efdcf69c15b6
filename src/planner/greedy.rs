//! Greedy baseline: from the current pose, repeatedly move one step to the reachable pose of
//! highest expected detection gain on the belief left so far, until the budget is spent.

use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::{PlanInput, Planner};
use crate::reference::visibility::{observe, pose_gain};
use crate::trajectory::Pose;

pub struct Greedy {
    /// Length of one move, px.
    pub step: f64,
    /// Turn options per move, spread over +-`max_turn` around the current heading.
    pub turns: usize,
    pub max_turn: f64,
}

impl Default for Greedy {
    fn default() -> Self {
        Greedy { step: 8.0, turns: 9, max_turn: std::f64::consts::FRAC_PI_2 }
    }
}

impl Planner for Greedy {
    fn name(&self) -> &'static str {
        "greedy"
    }

    fn plan(&self, inp: &PlanInput, _rng: &mut ChaCha8Rng) -> Vec<Pose> {
        let (h, w) = (inp.height, inp.width);
        let mut belief = inp.belief.to_vec();
        let mut poses = vec![inp.start];
        observe(&mut belief, h, w, &poses, &inp.sensor);
        let mut used = 0.0;
        let n = self.turns.max(1);
        while used + self.step <= inp.budget + 1e-9 {
            let cur = *poses.last().unwrap_or(&inp.start);
            let candidates: Vec<Pose> = (0..n)
                .map(|k| {
                    let d = if n == 1 { 0.0 } else { -self.max_turn + 2.0 * self.max_turn * k as f64 / (n - 1) as f64 };
                    let th = cur.theta + d;
                    Pose::new(cur.x + self.step * th.cos(), cur.y + self.step * th.sin(), th)
                })
                .filter(|p| p.x >= 0.0 && p.y >= 0.0 && p.x <= (w - 1) as f64 && p.y <= (h - 1) as f64)
                .collect();
            let gains: Vec<f64> = candidates.par_iter().map(|p| pose_gain(&belief, h, w, p, &inp.sensor)).collect();
            // sequential argmax: ties (nothing left to see) go to the straightest move
            let mut best: Option<usize> = None;
            for (k, g) in gains.iter().enumerate() {
                let better = match best {
                    None => true,
                    Some(b) => {
                        *g > gains[b]
                            || (*g == gains[b]
                                && (candidates[k].theta - cur.theta).abs() < (candidates[b].theta - cur.theta).abs())
                    }
                };
                if better {
                    best = Some(k);
                }
            }
            let next = match best {
                Some(k) => candidates[k],
                // boxed in by the map edge: turn around in place of a move
                None => Pose::new(cur.x, cur.y, cur.theta + std::f64::consts::PI),
            };
            used += (next.x - cur.x).hypot(next.y - cur.y);
            observe(&mut belief, h, w, std::slice::from_ref(&next), &inp.sensor);
            poses.push(next);
            if poses.len() > 100_000 {
                break;
            }
        }
        poses
    }
}
