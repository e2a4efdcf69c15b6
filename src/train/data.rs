//! Training data: the maps and expert trajectories of `dataset --expert` directories (every
//! `manifest*.jsonl` in each), held in memory, and batches drawn from them by seed and step,
//! each sample in one of the eight symmetries of the square (map and trajectory together).

use std::path::PathBuf;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Deserialize;

use crate::error::{Error, Result};
use crate::map::BeliefMap;
use crate::model::unet::UnetConfig;
use crate::planner::diffusion::sampler::encode_pose;
use crate::trajectory::{Pose, TrajectorySet};

/// The fields of a manifest line that training reads.
#[derive(Deserialize)]
struct Line {
    file: String,
    expert: Option<String>,
}

/// One map and its expert trajectory.
pub struct Sample {
    /// The map, row-major, removed cells 0 (the coverage loss's belief).
    pub belief: Vec<f32>,
    pub height: usize,
    pub width: usize,
    /// The expert's poses, `horizon` of them.
    pub poses: Vec<Pose>,
    /// Where it came from (for error messages and the model card).
    pub source: PathBuf,
}

/// The eight symmetries of a square grid of side `n` (cell centres at 0..n-1): the identity,
/// three rotations, and four reflections. Each maps a point and a heading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dihedral(pub u8);

impl Dihedral {
    pub const ALL: [Dihedral; 8] =
        [Dihedral(0), Dihedral(1), Dihedral(2), Dihedral(3), Dihedral(4), Dihedral(5), Dihedral(6), Dihedral(7)];

    /// The linear part (a, b, c, d): (x, y) -> (a x + b y, c x + d y) about the centre.
    fn matrix(self) -> [f64; 4] {
        match self.0 {
            0 => [1.0, 0.0, 0.0, 1.0],
            1 => [0.0, -1.0, 1.0, 0.0],
            2 => [-1.0, 0.0, 0.0, -1.0],
            3 => [0.0, 1.0, -1.0, 0.0],
            4 => [-1.0, 0.0, 0.0, 1.0],
            5 => [1.0, 0.0, 0.0, -1.0],
            6 => [0.0, 1.0, 1.0, 0.0],
            _ => [0.0, -1.0, -1.0, 0.0],
        }
    }

    /// The pose in a square map of side `n`.
    pub fn pose(self, p: &Pose, n: usize) -> Pose {
        let [a, b, c, d] = self.matrix();
        let m = (n - 1) as f64 / 2.0;
        let (x, y) = (p.x - m, p.y - m);
        let (dx, dy) = (p.theta.cos(), p.theta.sin());
        Pose::new(a * x + b * y + m, c * x + d * y + m, (c * dx + d * dy).atan2(a * dx + b * dy))
    }

    /// The map (square, side `n`) with every cell moved as [`Self::pose`] moves its centre.
    pub fn map(self, v: &[f32], n: usize) -> Vec<f32> {
        if self.0 == 0 {
            return v.to_vec();
        }
        let [a, b, c, d] = self.matrix().map(|f| f as i64);
        let m2 = n as i64 - 1; // twice the centre
        let mut out = vec![0f32; n * n];
        for i in 0..n as i64 {
            for j in 0..n as i64 {
                // (2x - m2, 2y - m2) about the centre, in integers
                let (x, y) = (2 * j - m2, 2 * i - m2);
                let (x2, y2) = ((a * x + b * y + m2) / 2, (c * x + d * y + m2) / 2);
                out[(y2 * n as i64 + x2) as usize] = v[(i * n as i64 + j) as usize];
            }
        }
        out
    }
}

/// Every sample of the training directories.
pub struct Dataset {
    pub samples: Vec<Sample>,
    pub horizon: usize,
}

impl Dataset {
    /// Loads every map with an expert trajectory of `dirs` (in parallel); each trajectory
    /// must have `horizon` poses. An error names the file.
    pub fn load(dirs: &[PathBuf], horizon: usize) -> Result<Self> {
        let mut items = Vec::new();
        for dir in dirs {
            for m in crate::io::shard_files(
                dir,
                "manifest",
                ".jsonl",
                "make them with `diffippo-gpu dataset --expert tigris`",
            )? {
                let text = std::fs::read_to_string(&m).map_err(|e| Error::io(&m, e))?;
                for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
                    let l: Line =
                        serde_json::from_str(line).map_err(|e| Error::format(&m, format!("line {}: {e}", n + 1)))?;
                    let expert = l.expert.ok_or_else(|| {
                        Error::format(&m, format!("line {}: no expert trajectory (make the set with --expert)", n + 1))
                    })?;
                    items.push((dir.join(l.file), dir.join(expert)));
                }
            }
        }
        // a map listed twice (a repeated line, a kind's whole manifest beside its shards'
        // lists, or a directory given twice) is one sample, as the benchmark scores it once
        let before = items.len();
        let mut seen = std::collections::HashSet::new();
        items.retain(|(map, _)| seen.insert(map.clone()));
        if items.len() < before {
            tracing::warn!(duplicates = before - items.len(), "maps listed more than once are trained on once");
        }
        if items.is_empty() {
            return Err(Error::invalid("dataset", "the training directories hold no maps"));
        }
        let samples = items
            .par_iter()
            .map(|(map, traj)| -> Result<Sample> {
                let b = BeliefMap::load(map)?;
                let set = TrajectorySet::read_csv(traj)?;
                let first = set.trajectories.first().ok_or_else(|| Error::format(traj, "no trajectory"))?;
                if first.poses.len() != horizon {
                    return Err(Error::format(
                        traj,
                        format!("{} poses; the network is trained on {horizon}", first.poses.len()),
                    ));
                }
                Ok(Sample {
                    belief: b.weights(),
                    height: b.height,
                    width: b.width,
                    poses: first.poses.clone(),
                    source: map.clone(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Dataset { samples, horizon })
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The batch of step `step` of a run seeded `seed`: `b` samples drawn with replacement,
    /// each in a random symmetry (square maps only) when `augment`. The same arguments give
    /// the same batch, so a resumed run sees the batches the uninterrupted one would have.
    pub fn batch(&self, cfg: &UnetConfig, b: usize, seed: u64, step: u64, augment: bool) -> HostBatch {
        let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::map_seed(seed ^ 0x5eed_da7a, step as usize));
        let picks: Vec<(usize, Dihedral)> =
            (0..b).map(|_| (rng.random_range(0..self.samples.len()), Dihedral(rng.random_range(0..8u8)))).collect();
        let parts: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = picks
            .par_iter()
            .map(|&(i, d)| {
                let s = &self.samples[i];
                let d = if augment && s.height == s.width { d } else { Dihedral(0) };
                let belief = d.map(&s.belief, s.height);
                let x0: Vec<f32> =
                    s.poses.iter().flat_map(|p| encode_pose(&d.pose(p, s.height), s.width, s.height)).collect();
                let (net, _, _) = cfg.network_belief(&belief, s.height, s.width);
                (x0, net, belief)
            })
            .collect();
        let s0 = &self.samples[picks[0].0];
        let (nh, nw) = cfg.network_dims(s0.height, s0.width);
        let mut out = HostBatch {
            b,
            t: self.horizon,
            height: s0.height,
            width: s0.width,
            planes: cfg.belief_planes(),
            net_height: nh,
            net_width: nw,
            x0: Vec::new(),
            net_belief: Vec::new(),
            belief: Vec::new(),
        };
        for (x0, net, full) in parts {
            out.x0.extend(x0);
            out.net_belief.extend(net);
            out.belief.push(full);
        }
        out
    }

    /// Checks that every map has the size of the first (one batch is one tensor).
    pub fn check_sizes(&self) -> Result<()> {
        let s0 = &self.samples[0];
        match self.samples.iter().find(|s| (s.height, s.width) != (s0.height, s0.width)) {
            Some(s) => Err(Error::format(
                &s.source,
                format!("{} x {}, the other maps are {} x {}", s.height, s.width, s0.height, s0.width),
            )),
            None => Ok(()),
        }
    }
}

/// A batch on the host: encoded expert trajectories (B, T, 4), the network's beliefs
/// (B, planes, net_height, net_width) and the full maps for the coverage loss.
pub struct HostBatch {
    pub b: usize,
    pub t: usize,
    pub height: usize,
    pub width: usize,
    /// Planes of each network belief (UnetConfig::belief_planes).
    pub planes: usize,
    pub net_height: usize,
    pub net_width: usize,
    pub x0: Vec<f32>,
    pub net_belief: Vec<f32>,
    pub belief: Vec<Vec<f32>>,
}
