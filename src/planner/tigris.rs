//! TIGRIS (Moon et al. 2022): informed sampling-based informative path planning, as the
//! paper's baseline uses it, plus TIGRIS's Near-set expansion, pruning of dominated nodes
//! and closed nodes (each switchable).
//!
//! The belief is read as a per-cell probability of target presence. A sector sensor (range,
//! field of view) observes every cell inside it with a true-positive rate TPR and a true-
//! negative rate TNR. Along a branch, observations are assumed negative (no detection), so a
//! cell seen k times has the posterior p_k = (1-TPR)^k p / ((1-TPR)^k p + TNR^k (1-p)). The
//! reward of one more observation is optimistic: the larger of the entropy reductions under
//! a detection and under no detection (never negative). Edges are observed every
//! `edge_res` px (path-integrated). Each round grows a tree for a fixed number of iterations
//! under the round's path-length budget; the next round starts at the end of the best
//! branch, on the belief that branch's observations leave.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::{path_length, resample_spacing, savitzky_golay, PlanInput, Planner};
use crate::trajectory::Pose;

#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct TigrisParams {
    /// Steering step, px.
    pub step: f64,
    /// Spacing of the observations along an edge, px.
    pub edge_res: f64,
    pub tpr: f64,
    pub tnr: f64,
    /// Tree-growing iterations per round.
    pub iterations: usize,
    /// Planning rounds (the first one included).
    pub replans: usize,
    /// Near-set expansion: the open nodes within `near_radius` of the sample are extended
    /// too (the `near_max` closest of them).
    pub near: bool,
    pub near_radius: f64,
    pub near_max: usize,
    /// Upper bound on the tree size per round (Near without pruning grows it fast).
    pub max_nodes: usize,
    /// Drop new nodes dominated (less reward, more cost) by a node within `prune_radius`.
    pub prune: bool,
    pub prune_radius: f64,
    /// Close nodes that can no longer be expanded (budget spent, or dominated).
    pub closed: bool,
    /// Savitzky-Golay smoothing of the result.
    pub smooth: bool,
    /// Take the shortest branch whose reward reaches this fraction of the best (1 = the best
    /// branch, as TIGRIS does).
    pub reward_fraction: f64,
    /// The prior probability of presence is belief x prior_scale.
    pub prior_scale: f64,
    pub reward: TigrisReward,
}

/// What a branch collects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TigrisReward {
    /// TIGRIS's optimistic entropy reduction; samples drawn in proportion to entropy.
    Entropy,
    /// Expected first detections: an observation of a cell seen k times before gains
    /// p TPR (1 - TPR)^k, the share of the cell's mass still undetected that it detects;
    /// samples drawn in proportion to the undetected mass. The objective the detection
    /// metric scores.
    Detection,
}

impl crate::named::Named for TigrisReward {
    const NAMES: &'static [(&'static str, Self)] =
        &[("entropy", TigrisReward::Entropy), ("detection", TigrisReward::Detection)];
}

impl Default for TigrisParams {
    fn default() -> Self {
        TigrisParams {
            step: 8.0,
            edge_res: 2.0,
            tpr: 0.9,
            tnr: 0.9,
            iterations: 400,
            replans: 4,
            near: true,
            near_radius: 12.0,
            near_max: 3,
            max_nodes: 4000,
            prune: true,
            prune_radius: 4.0,
            closed: true,
            smooth: true,
            reward_fraction: 1.0,
            prior_scale: 1.0,
            reward: TigrisReward::Entropy,
        }
    }
}

pub struct Tigris {
    pub params: TigrisParams,
}

fn entropy(p: f64) -> f64 {
    if p <= 0.0 || p >= 1.0 {
        0.0
    } else {
        -(p * p.ln() + (1.0 - p) * (1.0 - p).ln())
    }
}

/// Posterior of presence after `k` negative observations of a cell with prior `p`.
pub fn negative_posterior(p: f64, k: u32, tpr: f64, tnr: f64) -> f64 {
    if k == 0 {
        return p;
    }
    let a = (1.0 - tpr).powi(k as i32) * p;
    let b = tnr.powi(k as i32) * (1.0 - p);
    if a + b > 0.0 {
        a / (a + b)
    } else {
        0.0
    }
}

/// Optimistic entropy reduction of one observation of a cell at posterior `p`: the larger of
/// the reductions under a detection and under no detection, never negative.
pub fn optimistic_reward(p: f64, tpr: f64, tnr: f64) -> f64 {
    let pos = tpr * p + (1.0 - tnr) * (1.0 - p);
    let neg = 1.0 - pos;
    let h = entropy(p);
    let after_pos = if pos > 0.0 { entropy(tpr * p / pos) } else { h };
    let after_neg = if neg > 0.0 { entropy((1.0 - tpr) * p / neg) } else { h };
    (h - after_pos).max(h - after_neg).max(0.0)
}

/// Mass of a cell of prior `p` still undetected after `k` looks that each detect with TPR.
pub fn undetected(p: f64, k: u32, tpr: f64) -> f64 {
    p * (1.0 - tpr).powi(k as i32)
}

/// Expected first detections of one more look at a cell of prior `p` seen `k` times.
pub fn detection_gain(p: f64, k: u32, tpr: f64) -> f64 {
    undetected(p, k, tpr) * tpr
}

struct Node {
    pose: Pose,
    parent: Option<usize>,
    cost: f64,
    reward: f64,
    /// Cells this branch has observed and how often, sorted by cell.
    seen: Vec<(u32, u32)>,
    closed: bool,
}

struct Round<'a> {
    h: usize,
    w: usize,
    prior: &'a [f64],
    prm: &'a TigrisParams,
    range: f64,
    half_fov: f64,
}

impl Round<'_> {
    fn posterior(&self, p: f64, k: u32) -> f64 {
        negative_posterior(p, k, self.prm.tpr, self.prm.tnr)
    }

    /// The reward of observing a cell of round prior `p0` once more after `k` times.
    fn reward(&self, p0: f64, k: u32) -> f64 {
        match self.prm.reward {
            TigrisReward::Entropy => optimistic_reward(self.posterior(p0, k), self.prm.tpr, self.prm.tnr),
            TigrisReward::Detection => detection_gain(p0, k, self.prm.tpr),
        }
    }

    /// What a cell of round prior `p0` seen `k` times carries into the next round.
    fn carry(&self, p0: f64, k: u32) -> f64 {
        match self.prm.reward {
            TigrisReward::Entropy => self.posterior(p0, k),
            TigrisReward::Detection => undetected(p0, k, self.prm.tpr),
        }
    }

    fn sample_weight(&self, p: f64) -> f64 {
        match self.prm.reward {
            TigrisReward::Entropy => entropy(p),
            TigrisReward::Detection => p,
        }
    }

    /// Cells inside the sector of `pose`.
    fn footprint(&self, pose: &Pose, out: &mut Vec<u32>) {
        let r = self.range;
        let (i0, i1) = ((pose.y - r).floor().max(0.0) as i64, (pose.y + r).ceil().min(self.h as f64 - 1.0) as i64);
        let (j0, j1) = ((pose.x - r).floor().max(0.0) as i64, (pose.x + r).ceil().min(self.w as f64 - 1.0) as i64);
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        let cos_half = self.half_fov.cos();
        for i in i0..=i1 {
            for j in j0..=j1 {
                let (dx, dy) = (j as f64 - pose.x, i as f64 - pose.y);
                let d2 = dx * dx + dy * dy;
                if d2 > r * r {
                    continue;
                }
                // inside the field of view: cos(angle to heading) >= cos(half fov)
                if d2 > 0.0 && (c * dx + s * dy) < cos_half * d2.sqrt() {
                    continue;
                }
                out.push((i as usize * self.w + j as usize) as u32);
            }
        }
    }

    /// Extends `parent` along the straight edge to `to`: the edge's reward and the branch's
    /// new observation counts.
    fn extend(&self, parent: &Node, to: Pose) -> (f64, Vec<(u32, u32)>) {
        let (dx, dy) = (to.x - parent.pose.x, to.y - parent.pose.y);
        let len = dx.hypot(dy);
        let n = ((len / self.prm.edge_res).ceil() as usize).max(1);
        let mut cells = Vec::new();
        for k in 1..=n {
            let t = k as f64 / n as f64;
            self.footprint(&Pose::new(parent.pose.x + dx * t, parent.pose.y + dy * t, to.theta), &mut cells);
        }
        cells.sort_unstable();
        // merge the edge's observations into the branch's, rewarding each in turn
        let mut seen = Vec::with_capacity(parent.seen.len() + cells.len());
        let mut reward = 0.0;
        let (mut a, mut b) = (0, 0);
        while a < parent.seen.len() || b < cells.len() {
            if b >= cells.len() || (a < parent.seen.len() && parent.seen[a].0 < cells[b]) {
                seen.push(parent.seen[a]);
                a += 1;
                continue;
            }
            let cell = cells[b];
            let mut k = if a < parent.seen.len() && parent.seen[a].0 == cell {
                a += 1;
                parent.seen[a - 1].1
            } else {
                0
            };
            let p0 = self.prior[cell as usize];
            while b < cells.len() && cells[b] == cell {
                reward += self.reward(p0, k);
                k += 1;
                b += 1;
            }
            seen.push((cell, k));
        }
        (reward, seen)
    }

    fn grow(&self, start: Pose, budget: f64, rng: &mut ChaCha8Rng) -> Vec<Pose> {
        let prm = self.prm;
        // informed sampling of cells (entropy- or mass-proportional)
        let mut cdf = Vec::with_capacity(self.prior.len());
        let mut acc = 0.0;
        for &p in self.prior {
            acc += self.sample_weight(p);
            cdf.push(acc);
        }
        let uniform = acc <= 0.0;
        let mut nodes =
            vec![Node { pose: start, parent: None, cost: 0.0, reward: 0.0, seen: Vec::new(), closed: false }];
        for _ in 0..prm.iterations {
            let cell = if uniform {
                rng.random_range(0..self.prior.len())
            } else {
                let u = rng.random_range(0.0..acc);
                cdf.partition_point(|&c| c <= u).min(self.prior.len() - 1)
            };
            let sample = (
                (cell % self.w) as f64 + rng.random_range(-0.5..0.5),
                (cell / self.w) as f64 + rng.random_range(-0.5..0.5),
            );
            let open = |n: &Node| !(prm.closed && n.closed);
            let dist = |n: &Node| (n.pose.x - sample.0).hypot(n.pose.y - sample.1);
            let Some(nearest) = (0..nodes.len())
                .filter(|&i| open(&nodes[i]))
                .min_by(|&a, &b| dist(&nodes[a]).total_cmp(&dist(&nodes[b])))
            else {
                break;
            };
            let mut parents = vec![nearest];
            if prm.near {
                let mut near: Vec<usize> = (0..nodes.len())
                    .filter(|&i| i != nearest && open(&nodes[i]) && dist(&nodes[i]) <= prm.near_radius)
                    .collect();
                near.sort_by(|&a, &b| dist(&nodes[a]).total_cmp(&dist(&nodes[b])).then(a.cmp(&b)));
                parents.extend(near.into_iter().take(prm.near_max));
            }
            if nodes.len() >= prm.max_nodes {
                break;
            }
            // steer every parent one step towards the sample; evaluate the edges in parallel
            let proposals: Vec<Option<(usize, Pose, f64, f64, Vec<(u32, u32)>)>> = parents
                .par_iter()
                .map(|&pi| {
                    let par = &nodes[pi];
                    let (dx, dy) = (sample.0 - par.pose.x, sample.1 - par.pose.y);
                    let d = dx.hypot(dy);
                    if d < 1e-6 {
                        return None;
                    }
                    let l = d.min(prm.step);
                    if par.cost + l > budget {
                        return None;
                    }
                    let to = Pose::new(par.pose.x + dx / d * l, par.pose.y + dy / d * l, dy.atan2(dx));
                    let (r, seen) = self.extend(par, to);
                    Some((pi, to, par.cost + l, par.reward + r, seen))
                })
                .collect();
            for (k, prop) in proposals.into_iter().enumerate() {
                let Some((pi, pose, cost, reward, seen)) = prop else {
                    // this parent cannot move one more step within the budget
                    if prm.closed && nodes[parents[k]].cost + prm.step > budget {
                        nodes[parents[k]].closed = true;
                    }
                    continue;
                };
                if prm.prune {
                    let near = |n: &Node| {
                        (n.pose.x - pose.x).hypot(n.pose.y - pose.y) <= prm.prune_radius
                            && (n.pose.theta - pose.theta).sin().abs() < 0.7
                            && (n.pose.theta - pose.theta).cos() > 0.0
                    };
                    if nodes.iter().any(|n| near(n) && n.reward >= reward && n.cost <= cost) {
                        continue;
                    }
                    if prm.closed {
                        for n in nodes.iter_mut() {
                            if near(n) && n.reward < reward && n.cost >= cost {
                                n.closed = true;
                            }
                        }
                    }
                }
                nodes.push(Node { pose, parent: Some(pi), cost, reward, seen, closed: false });
            }
        }
        // best branch: the highest reward (ties: the shorter); with reward_fraction < 1, the
        // shortest branch that reaches that fraction of the highest reward
        let top = nodes.iter().map(|n| n.reward).fold(0.0f64, f64::max);
        let best = (0..nodes.len())
            .filter(|&i| nodes[i].reward >= prm.reward_fraction * top)
            .min_by(|&a, &b| {
                let (na, nb) = (&nodes[a], &nodes[b]);
                if prm.reward_fraction >= 1.0 {
                    nb.reward.total_cmp(&na.reward).then(na.cost.total_cmp(&nb.cost))
                } else {
                    na.cost.total_cmp(&nb.cost).then(nb.reward.total_cmp(&na.reward))
                }
            })
            .unwrap_or(0);
        let mut branch = Vec::new();
        let mut at = Some(best);
        while let Some(i) = at {
            branch.push(nodes[i].pose);
            at = nodes[i].parent;
        }
        branch.reverse();
        branch
    }
}

impl Tigris {
    /// Plans `replans` rounds, each from the end of the last round's best branch.
    pub fn plan_rounds(&self, inp: &PlanInput, rng: &mut ChaCha8Rng) -> Vec<Pose> {
        let prm = &self.params;
        let mut prior: Vec<f64> = inp.belief.iter().map(|&b| (b * prm.prior_scale).clamp(0.0, 1.0 - 1e-9)).collect();
        let mut path = vec![inp.start];
        let mut start = inp.start;
        // with a total budget the rounds may run 10 % past it, since smoothing and resampling
        // shorten the path; plan_team cuts the result to it
        let cap = inp.total_budget * 1.1;
        let mut used = 0.0;
        for _ in 0..prm.replans.max(1) {
            let budget = inp.budget.min(cap - used);
            if budget < prm.step {
                break;
            }
            let round = Round {
                h: inp.height,
                w: inp.width,
                prior: &prior,
                prm,
                range: inp.sensor.r_max,
                half_fov: inp.sensor.half_fov(),
            };
            let branch = round.grow(start, budget, rng);
            if branch.len() < 2 {
                break;
            }
            // the belief this branch leaves, for the next round
            let mut leaf =
                Node { pose: branch[0], parent: None, cost: 0.0, reward: 0.0, seen: Vec::new(), closed: false };
            for w in branch.windows(2) {
                let (_, seen) = round.extend(&leaf, w[1]);
                leaf = Node { pose: w[1], parent: None, cost: 0.0, reward: 0.0, seen, closed: false };
            }
            let next: Vec<f64> = {
                let mut p = prior.clone();
                for &(c, k) in &leaf.seen {
                    p[c as usize] = round.carry(prior[c as usize], k);
                }
                p
            };
            prior = next;
            start = *branch.last().unwrap_or(&start);
            used += path_length(&branch);
            path.extend_from_slice(&branch[1..]);
        }
        if prm.smooth && path.len() > 2 {
            let mut fine = resample_spacing(&path, 2.0);
            fine[0].theta = inp.start.theta;
            path = savitzky_golay(&fine);
            path[0] = inp.start;
        }
        path
    }
}

impl Planner for Tigris {
    fn name(&self) -> &'static str {
        "tigris"
    }

    fn plan(&self, inp: &PlanInput, rng: &mut ChaCha8Rng) -> Vec<Pose> {
        self.plan_rounds(inp, rng)
    }
}
