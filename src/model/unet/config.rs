//! The ConditionalTemporalUnet's hyper-parameters and the exact list of its tensors
//! (PyTorch module paths and shapes, DESIGN.md "The diffusion network").

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Hyper-parameters, stored in the safetensors `__metadata__` (one key each, values JSON).
/// The defaults are the authors'.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct UnetConfig {
    /// Channels of a pose: (x/W - 0.5, y/H - 0.5, sin theta, cos theta).
    pub transition_dim: usize,
    /// Channels of the first level; level l has dim * dim_mults[l].
    pub dim: usize,
    pub dim_mults: Vec<usize>,
    /// Width of the sinusoidal step embedding and of the context `emb`.
    pub time_dim: usize,
    /// Output width of `belief_encoder` (its Linear).
    pub belief_dim: usize,
    /// Channels of the three stride-2 convolutions of `belief_encoder`.
    pub belief_channels: Vec<usize>,
    /// Channels of the first two convolutions of `belief_token_encoder` (the third gives the
    /// bottleneck width).
    pub token_channels: Vec<usize>,
    /// Side of the adaptive-average-pooled token grid (32 -> 1024 tokens).
    pub token_grid: usize,
    pub attn_heads: usize,
    pub attn_dim_head: usize,
    pub cross_heads: usize,
    pub cross_dim_head: usize,
    pub groups: usize,
    /// Horizon the model was trained with (plans may use any multiple of 8).
    pub horizon: usize,
    /// Training diffusion steps of the schedule.
    pub n_timesteps: usize,
    /// Last beta of the "scaled_linear" schedule (the authors': 0.02, with which 150 steps end
    /// at abar = 0.36, so the noisiest training sample is still 0.60 x0 + 0.80 eps).
    pub beta_end: f64,
    /// Side the belief is box-filtered down to before the encoders see it (0: the map as it
    /// comes, the authors' choice). The planner's guidance and scores always use the full map.
    pub belief_size: usize,
    /// Whether the belief encoders also see two coordinate planes (x and y of each cell's
    /// centre, encoded as poses are: x/W - 0.5, y/H - 0.5) beside the belief (CoordConv).
    /// The authors' encoders (false) are convolutions followed by a global average pool and
    /// position-free attention tokens, so they can tell what a belief holds but hardly where.
    pub coord_channels: bool,
    /// Side of the grid of the pose features (0: none, the authors' network): with it the
    /// network's input carries, beside each pose, the belief around it and its slope at three
    /// scales ([`super::pose`]), and the first block takes [`Self::input_dim`] channels.
    pub pose_grid: usize,
}

impl Default for UnetConfig {
    fn default() -> Self {
        UnetConfig {
            transition_dim: 4,
            dim: 64,
            dim_mults: vec![1, 2, 4, 8],
            time_dim: 64,
            belief_dim: 256,
            belief_channels: vec![32, 64, 128],
            token_channels: vec![32, 64],
            token_grid: 32,
            attn_heads: 4,
            attn_dim_head: 32,
            cross_heads: 6,
            cross_dim_head: 32,
            groups: 8,
            horizon: 144,
            n_timesteps: 150,
            beta_end: 0.02,
            belief_size: 0,
            coord_channels: false,
            pose_grid: 0,
        }
    }
}

/// One tensor the network expects.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<usize>,
}

impl UnetConfig {
    /// A small configuration for tests (every layer kind present, few channels).
    pub fn tiny() -> Self {
        UnetConfig {
            transition_dim: 4,
            dim: 8,
            dim_mults: vec![1, 2, 4, 8],
            time_dim: 16,
            belief_dim: 16,
            belief_channels: vec![4, 8, 8],
            token_channels: vec![4, 8],
            token_grid: 4,
            attn_heads: 2,
            attn_dim_head: 8,
            cross_heads: 2,
            cross_dim_head: 8,
            groups: 4,
            horizon: 16,
            n_timesteps: 150,
            beta_end: 0.02,
            belief_size: 0,
            coord_channels: false,
            pose_grid: 0,
        }
    }

    /// The shipped planner's size (`train --config small`): the authors' structure at half
    /// the width, narrower belief encoders over the belief box-filtered to 128 x 128 with
    /// coordinate planes, 256 tokens, pose features on a 64-cell grid, and a noise schedule
    /// that ends near pure noise (beta_end 0.1). Sizes chosen from `bench train`
    /// (docs/decisions.md).
    pub fn small() -> Self {
        UnetConfig {
            dim: 32,
            belief_dim: 128,
            belief_channels: vec![16, 32, 64],
            token_channels: vec![16, 32],
            token_grid: 16,
            cross_heads: 4,
            belief_size: 128,
            coord_channels: true,
            pose_grid: 64,
            beta_end: 0.1,
            ..UnetConfig::default()
        }
    }

    /// Input planes of the belief encoders: the belief, then x and y with `coord_channels`.
    pub fn belief_planes(&self) -> usize {
        if self.coord_channels {
            3
        } else {
            1
        }
    }

    /// The size of [`Self::network_belief`] for an `h` x `w` map (per plane).
    pub fn network_dims(&self, h: usize, w: usize) -> (usize, usize) {
        crate::map::reduced_dims(h, w, self.belief_size)
    }

    /// Channels of the network's input: a pose's, then its pose features when the config has
    /// them.
    pub fn input_dim(&self) -> usize {
        self.transition_dim + if self.pose_grid > 0 { super::pose::COUNT } else { 0 }
    }

    /// The pose-feature planes of a belief, when the config has them.
    pub fn pose_maps(&self, weights: &[f32], h: usize, w: usize) -> Option<super::pose::PoseMaps> {
        (self.pose_grid > 0).then(|| super::pose::PoseMaps::new(weights, h, w, self.pose_grid))
    }

    /// The belief as the encoders see it: `weights` (row-major `h` x `w`, removed cells 0)
    /// box-filtered to `belief_size` on its longer side when that is smaller than the map
    /// (each output cell the mean of the input cells it covers), else unchanged; followed by
    /// the coordinate planes when the config has them ([`Self::belief_planes`] planes of
    /// oh x ow, channel-major).
    pub fn network_belief(&self, weights: &[f32], h: usize, w: usize) -> (Vec<f32>, usize, usize) {
        let (mut out, oh, ow) = self.filtered_belief(weights, h, w);
        if self.coord_channels {
            out.reserve(2 * oh * ow);
            out.extend((0..oh * ow).map(|i| ((i % ow) as f32 + 0.5) / ow as f32 - 0.5));
            out.extend((0..oh * ow).map(|i| ((i / ow) as f32 + 0.5) / oh as f32 - 0.5));
        }
        (out, oh, ow)
    }

    fn filtered_belief(&self, weights: &[f32], h: usize, w: usize) -> (Vec<f32>, usize, usize) {
        let (oh, ow) = self.network_dims(h, w);
        (crate::map::box_filter(weights, h, w, oh, ow), oh, ow)
    }

    /// Level widths: [transition_dim, dim * m for m in dim_mults].
    pub fn dims(&self) -> Vec<usize> {
        std::iter::once(self.transition_dim).chain(self.dim_mults.iter().map(|m| self.dim * m)).collect()
    }

    pub fn mid_dim(&self) -> usize {
        *self.dims().last().unwrap()
    }

    /// How many times T is halved (every level but the last downsamples).
    pub fn n_down(&self) -> usize {
        self.dim_mults.len() - 1
    }

    /// The range a schedule's last beta may take (the message names the value).
    pub fn check_beta_end(beta_end: f64) -> std::result::Result<(), String> {
        if beta_end > 1e-7 && beta_end < 1.0 {
            Ok(())
        } else {
            Err(format!("{beta_end} must lie in (1e-7, 1)"))
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::invalid("network config", m));
        if self.dim_mults.len() < 2 {
            return bad(format!("dim_mults {:?} needs at least two levels", self.dim_mults));
        }
        if self.belief_channels.len() != 3 || self.token_channels.len() != 2 {
            return bad("belief_channels needs 3 entries and token_channels 2".into());
        }
        let all = [
            self.transition_dim,
            self.dim,
            self.time_dim,
            self.belief_dim,
            self.token_grid,
            self.attn_heads,
            self.attn_dim_head,
            self.cross_heads,
            self.cross_dim_head,
            self.groups,
            self.n_timesteps,
        ];
        if all.contains(&0) || self.dim_mults.contains(&0) || self.belief_channels.contains(&0) {
            return bad("every size must be positive".into());
        }
        if self.n_timesteps > MAX_TIMESTEPS {
            return bad(format!("n_timesteps {} is past the {MAX_TIMESTEPS} a sampler walks", self.n_timesteps));
        }
        if let Err(m) = Self::check_beta_end(self.beta_end) {
            return bad(format!("beta_end {m}"));
        }
        if self.pose_grid == 1 || self.pose_grid > 4096 {
            return bad(format!("pose_grid {} must be 0 (none) or 2 to 4096", self.pose_grid));
        }
        if self.time_dim % 2 != 0 || self.time_dim < 4 {
            return bad(format!("time_dim {} must be even and at least 4", self.time_dim));
        }
        for d in &self.dims()[1..] {
            if d % self.groups != 0 {
                return bad(format!("level width {d} is not a multiple of groups {}", self.groups));
            }
        }
        Ok(())
    }

    /// Every tensor of the checkpoint, in module order, as the network's module tree reads
    /// them ([`super::candle::CandleUnet::skeleton`]).
    pub fn tensors(&self) -> Result<Vec<TensorSpec>> {
        Ok(super::candle::CandleUnet::skeleton(self)?.1)
    }

    /// Reads the hyper-parameters from safetensors metadata (each key a JSON value; absent
    /// keys keep the authors' defaults).
    pub fn from_metadata(meta: &HashMap<String, String>, file: &str) -> Result<Self> {
        let mut obj = serde_json::to_value(UnetConfig::default()).expect("config serialises");
        let map = obj.as_object_mut().expect("config is an object");
        for (k, v) in meta {
            if let Some(slot) = map.get_mut(k) {
                *slot = serde_json::from_str(v)
                    .map_err(|e| Error::format(file, format!("metadata {k:?} = {v:?} is not JSON: {e}")))?;
            }
        }
        let cfg: UnetConfig = serde_json::from_value(obj)
            .map_err(|e| Error::format(file, format!("metadata does not describe a network: {e}")))?;
        cfg.validate().map_err(|e| Error::format(file, e.to_string()))?;
        Ok(cfg)
    }

    /// The metadata that `from_metadata` reads back.
    pub fn to_metadata(&self) -> HashMap<String, String> {
        let v = serde_json::to_value(self).expect("config serialises");
        v.as_object().unwrap().iter().map(|(k, v)| (k.clone(), v.to_string())).collect()
    }
}

/// Most diffusion steps a network may declare (the paper trains 150; DDPM walks every one).
pub const MAX_TIMESTEPS: usize = 10_000;
