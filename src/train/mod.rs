//! Training the diffusion planner's network: the candle network of [`crate::model::unet`]
//! on Vars and the paper's loss L = L_diff + L_cov + L_sm, each term divided by a frozen EMA
//! normaliser: the noise MSE; the coverage loss 1 - J of the predicted x0 through the paper's
//! visibility model (its analytic gradient, [`crate::reference::visibility::objective_grad`],
//! enters the graph as a linear surrogate with the same gradient); and the smoothness of the
//! predicted x0's positions (velocity, acceleration, jerk). AdamW with its moments kept in
//! checkpoints, global gradient clipping, an EMA of the weights (what is shipped). Runs
//! wherever candle does (the CPU here; candle's CUDA and Metal devices elsewhere).

pub mod checkpoint;
pub mod clip;
pub mod clip_data;
pub mod data;
pub mod optim;

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::model::unet::candle::CandleUnet;
use crate::model::unet::pose::PoseMaps;
use crate::model::unet::{UnetConfig, Weights};
use crate::planner::diffusion::sampler::x0_limit;
use crate::planner::diffusion::Schedule;
use crate::reference::visibility::{objective_grad, LocalScratch};
use crate::sensor::Sensor;
use crate::trajectory::Pose;

pub use data::{Dataset, Dihedral, HostBatch};
use optim::{OptimSettings, Optimizer};

fn ce(e: candle_core::Error) -> Error {
    Error::invalid("training", e.to_string())
}

/// Network sizes `train --config` offers.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum NetConfig {
    /// The shipped planner's size (UnetConfig::small).
    Small,
    /// The authors' size.
    Paper,
    /// A few channels, for tests.
    Tiny,
}

impl NetConfig {
    pub fn config(self, horizon: usize) -> crate::model::unet::UnetConfig {
        use crate::model::unet::UnetConfig;
        let c = match self {
            NetConfig::Small => UnetConfig::small(),
            NetConfig::Paper => UnetConfig::default(),
            NetConfig::Tiny => UnetConfig::tiny(),
        };
        UnetConfig { horizon, ..c }
    }
}

/// A batch as tensors: expert trajectories in the network's encoding (B, T, 4), the beliefs
/// the encoders see (B, planes, h, w), and the full maps the coverage loss scores against.
pub struct Batch {
    pub x0: Tensor,
    pub belief: Tensor,
    pub maps: Vec<Vec<f32>>,
    pub map_size: (usize, usize),
    /// Each map's pose-feature planes (empty when the network has none).
    pub pose: Vec<PoseMaps>,
}

fn pose_maps(cfg: &UnetConfig, maps: &[Vec<f32>], h: usize, w: usize) -> Vec<PoseMaps> {
    maps.par_iter().filter_map(|m| cfg.pose_maps(m, h, w)).collect()
}

impl Batch {
    /// A batch from host data: `x0` (B T 4 values), `belief` (B H W values, NaN as 0), shown
    /// to the network as `cfg` asks (box-filtered to its `belief_size`).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &UnetConfig,
        x0: &[f32],
        belief: &[f32],
        b: usize,
        t: usize,
        h: usize,
        w: usize,
        dev: &Device,
    ) -> Result<Self> {
        if x0.len() != b * t * 4 || belief.len() != b * h * w {
            return Err(Error::invalid("batch", "sizes do not match B, T, H, W"));
        }
        let maps: Vec<Vec<f32>> =
            belief.chunks(h * w).map(|m| m.iter().map(|v| if v.is_finite() { *v } else { 0.0 }).collect()).collect();
        let (nh, nw) = cfg.network_dims(h, w);
        let net: Vec<f32> = maps.iter().flat_map(|m| cfg.network_belief(m, h, w).0).collect();
        Ok(Batch {
            x0: Tensor::from_vec(x0.to_vec(), (b, t, 4), dev).map_err(ce)?,
            belief: Tensor::from_vec(net, (b, cfg.belief_planes(), nh, nw), dev).map_err(ce)?,
            pose: pose_maps(cfg, &maps, h, w),
            maps,
            map_size: (h, w),
        })
    }

    pub fn from_host(cfg: &UnetConfig, h: HostBatch, dev: &Device) -> Result<Self> {
        Ok(Batch {
            x0: Tensor::from_vec(h.x0, (h.b, h.t, 4), dev).map_err(ce)?,
            belief: Tensor::from_vec(h.net_belief, (h.b, h.planes, h.net_height, h.net_width), dev).map_err(ce)?,
            pose: pose_maps(cfg, &h.belief, h.height, h.width),
            maps: h.belief,
            map_size: (h.height, h.width),
        })
    }
}

/// The weights of the loss terms (the paper's lambdas and w_v, w_a, w_j).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    pub diffusion: f64,
    pub coverage: f64,
    pub smooth: f64,
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
    /// Min-SNR-gamma weighting of the noise loss (0: off, the plain MSE): each sample's
    /// squared error times min(1, gamma / SNR), SNR = abar / (1 - abar) at its step. It takes
    /// weight off the nearly clean steps, whose noise the sample itself shows, and so leaves
    /// relatively more to the noisy steps, where only the belief tells where the path goes.
    #[serde(default)]
    pub snr_gamma: f64,
    /// Weight each sample's noise error by 1 / abar of its step: the loss of v-prediction
    /// (|v_hat - v|^2 = |eps_hat - eps|^2 / abar), which counts an error of the predicted x0
    /// at every noise level about alike, where the plain MSE weights it by abar / (1 - abar),
    /// next to nothing at the noisy steps where only the belief tells where the path goes.
    #[serde(default)]
    pub v_loss: bool,
}

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights {
            diffusion: 1.0,
            coverage: 0.1,
            smooth: 0.05,
            velocity: 0.1,
            acceleration: 1.0,
            jerk: 1.0,
            snr_gamma: 0.0,
            v_loss: false,
        }
    }
}

impl LossWeights {
    /// The noise loss's weight of a sample at a step of cumulative alpha `abar` (Min-SNR
    /// and the v-loss, as asked; 1 for the plain MSE).
    pub fn noise_weight(&self, abar: f64) -> f64 {
        let min_snr =
            if self.snr_gamma > 0.0 { (self.snr_gamma * (1.0 - abar) / abar.max(1e-12)).min(1.0) } else { 1.0 };
        if self.v_loss {
            min_snr / abar.max(1e-12)
        } else {
            min_snr
        }
    }
}

/// Optimiser and loss settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOpts {
    pub lr: f64,
    pub weight_decay: f64,
    /// Learning-rate warm-up, steps (linear from 0).
    pub warmup: u64,
    /// Global gradient-norm clip.
    pub clip: f64,
    /// Decay of the weights' EMA per step.
    pub ema_decay: f64,
    pub loss: LossWeights,
    /// The normalisers follow each term's EMA for this many steps, then stay frozen.
    pub norm_steps: u64,
    pub sensor: Sensor,
    pub seed: u64,
}

impl Default for TrainOpts {
    fn default() -> Self {
        TrainOpts {
            lr: 2e-4,
            weight_decay: 1e-4,
            warmup: 100,
            clip: 1.0,
            ema_decay: 0.995,
            loss: LossWeights::default(),
            norm_steps: 200,
            sensor: Sensor::default(),
            seed: 0,
        }
    }
}

impl TrainOpts {
    pub fn validate(&self) -> Result<()> {
        let pos = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(what, format!("{v} is not a positive number")))
            }
        };
        pos("lr", self.lr)?;
        pos("clip", self.clip)?;
        if !(0.0..1.0).contains(&self.ema_decay) {
            return Err(Error::invalid("ema_decay", format!("{} is not in [0, 1)", self.ema_decay)));
        }
        let l = &self.loss;
        for (what, v) in [
            ("diffusion weight", l.diffusion),
            ("coverage weight", l.coverage),
            ("smooth weight", l.smooth),
            ("snr_gamma", l.snr_gamma),
            ("weight_decay", self.weight_decay),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::invalid(what, format!("{v} is not a non-negative number")));
            }
        }
        self.sensor.validate()
    }
}

/// The EMA normalisers of the three terms: each term is divided by its running mean, which
/// stops changing after `norm_steps` steps (the paper's frozen EMA normalisation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Normalisers {
    pub diffusion: f64,
    pub coverage: f64,
    pub smooth: f64,
    pub seen: u64,
}

impl Normalisers {
    fn update(&mut self, d: f64, c: f64, s: f64, freeze_after: u64) {
        if self.seen >= freeze_after {
            return;
        }
        let a = if self.seen == 0 { 1.0 } else { 0.05 };
        self.diffusion += a * (d - self.diffusion);
        self.coverage += a * (c - self.coverage);
        self.smooth += a * (s - self.smooth);
        self.seen += 1;
    }
}

/// The losses of one step (raw terms before normalisation, and the normalised total).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Losses {
    pub step: u64,
    /// Noise MSE.
    pub diffusion: f64,
    /// Mean 1 - J of the predicted x0s.
    pub coverage: f64,
    /// Weighted mean squared velocity, acceleration and jerk of the predicted x0's positions.
    pub smooth: f64,
    pub total: f64,
    pub grad_norm: f64,
}

/// Weighted mean of the squared first, second and third differences over time of positions
/// (B, T, 2).
fn smoothness(p: &Tensor, w: &LossWeights) -> candle_core::Result<Tensor> {
    let mut d = p.clone();
    let mut sum = Tensor::zeros((), p.dtype(), p.device())?;
    for wt in [w.velocity, w.acceleration, w.jerk] {
        let t = d.dim(1)?;
        d = (d.narrow(1, 1, t - 1)? - d.narrow(1, 0, t - 1)?)?;
        sum = (sum + (d.sqr()?.mean_all()? * wt)?)?;
    }
    Ok(sum)
}

/// Mean 1 - J over the batch of encoded trajectories `x0` (B T 4 values) on `maps`, and its
/// gradient with respect to `x0` (same layout): J and dJ/d(x, y, theta) from the analytic
/// visibility gradient, taken to the encoding (x/W - 0.5, y/H - 0.5, sin, cos).
pub fn coverage_loss(
    x0: &[f32],
    b: usize,
    t: usize,
    maps: &[Vec<f32>],
    h: usize,
    w: usize,
    s: &Sensor,
) -> (f64, Vec<f32>) {
    let per: Vec<(f64, Vec<f32>)> = (0..b)
        .into_par_iter()
        .map(|i| {
            let x = &x0[i * t * 4..(i + 1) * t * 4];
            let poses: Vec<Pose> = x
                .chunks(4)
                .map(|c| {
                    let (cx, cy, sn, cs) = (c[0] as f64, c[1] as f64, c[2] as f64, c[3] as f64);
                    Pose::new((cx + 0.5) * w as f64, (cy + 0.5) * h as f64, sn.atan2(cs))
                })
                .collect();
            let map: Vec<f64> = maps[i].iter().map(|&v| v as f64).collect();
            let (j, g) = objective_grad(&map, h, w, &poses, s, &mut LocalScratch::default());
            let mut grad = vec![0f32; t * 4];
            for ((o, c), gp) in grad.chunks_mut(4).zip(x.chunks(4)).zip(&g) {
                let (sn, cs) = (c[2] as f64, c[3] as f64);
                let r2 = (sn * sn + cs * cs).max(1e-12);
                // d(1 - J)/d channel, averaged over the batch
                let k = -1.0 / b as f64;
                o[0] = (k * gp[0] * w as f64) as f32;
                o[1] = (k * gp[1] * h as f64) as f32;
                o[2] = (k * gp[2] * cs / r2) as f32;
                o[3] = (k * gp[2] * -sn / r2) as f32;
            }
            (1.0 - j, grad)
        })
        .collect();
    let loss = per.iter().map(|p| p.0).sum::<f64>() / b as f64;
    (loss, per.into_iter().flat_map(|p| p.1).collect())
}

pub struct Trainer {
    pub net: CandleUnet,
    pub config: UnetConfig,
    pub opts: TrainOpts,
    /// The parameters by name (the checkpoint's names), their AdamW moments and EMA.
    pub opt: Optimizer,
    pub norm: Normalisers,
    /// Optimiser steps done.
    pub step: u64,
    schedule: Schedule,
    _vars: VarMap,
}

impl Trainer {
    /// A trainer of the network initialised from `weights`.
    pub fn new(weights: &Weights, opts: TrainOpts, dev: &Device) -> Result<Self> {
        opts.validate()?;
        let (net, vars) = CandleUnet::trainable(weights, DType::F32, dev)?;
        let params: BTreeMap<String, Var> = vars
            .data()
            .lock()
            .map_err(|_| Error::invalid("training", "var map lock"))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let schedule = Schedule::of(&weights.config);
        Ok(Trainer {
            net,
            config: weights.config.clone(),
            opts,
            opt: Optimizer::new(params)?,
            norm: Normalisers { diffusion: 1.0, coverage: 1.0, smooth: 1.0, seen: 0 },
            step: 0,
            schedule,
            _vars: vars,
        })
    }

    /// One optimiser step on `batch`: a random diffusion step and noise per sample, drawn
    /// from the run's seed and the step number (a resumed run draws what the uninterrupted
    /// one would have).
    pub fn step(&mut self, batch: &Batch) -> Result<Losses> {
        let (b, t, c) = batch.x0.dims3().map_err(ce)?;
        let n = self.schedule.alphas_cumprod.len();
        let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::map_seed(self.opts.seed, self.step as usize));
        let ks: Vec<usize> = (0..b).map(|_| rng.random_range(0..n)).collect();
        let noise: Vec<f32> = (0..b * t * c).map(|_| gauss(&mut rng)).collect();
        let eps = Tensor::from_vec(noise, (b, t, c), batch.x0.device()).map_err(ce)?;
        self.step_at(batch, &ks, &eps)
    }

    /// The loss of `batch` at diffusion steps `ks` (one per sample) and noise `eps` (B, T, 4):
    /// the raw terms, the normalisers updated with them, and the normalised total as a graph.
    fn loss(&self, batch: &Batch, ks: &[usize], eps: &Tensor) -> Result<(Losses, Normalisers, Tensor)> {
        let (b, t, c) = batch.x0.dims3().map_err(ce)?;
        if t < 4 {
            return Err(Error::invalid("horizon", "training needs at least 4 poses"));
        }
        let n = self.schedule.alphas_cumprod.len();
        if ks.len() != b || ks.iter().any(|&k| k >= n) {
            return Err(Error::invalid("steps", format!("one diffusion step below {n} per sample")));
        }
        let dev = batch.x0.device();
        let col = |f: &dyn Fn(f64) -> f64| -> Result<Tensor> {
            let v: Vec<f32> = ks.iter().map(|&k| f(self.schedule.alphas_cumprod[k]) as f32).collect();
            Tensor::from_vec(v, (b, 1, 1), dev).map_err(ce)
        };
        let lw = self.opts.loss;
        let (sab, s1m) = (col(&|a| a.sqrt())?, col(&|a| (1.0 - a).sqrt())?);
        let noise_w = col(&|a| lw.noise_weight(a))?;
        let (h, w) = batch.map_size;
        let run = || -> candle_core::Result<(Tensor, Tensor, Tensor)> {
            let xk = (batch.x0.broadcast_mul(&sab)? + eps.broadcast_mul(&s1m)?)?;
            let emb = self.net.belief_encoder.forward(&batch.belief)?;
            let tokens = self.net.belief_token_encoder.forward(&batch.belief)?;
            let kf: Vec<f32> = ks.iter().map(|&k| k as f32).collect();
            // the pose features are read at the noisy sample's poses, as the sampler reads them
            let feats = if self.config.pose_grid > 0 {
                let host: Vec<f32> = xk.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?;
                let maps: Vec<&PoseMaps> = batch.pose.iter().collect();
                self.net.pose_features(&host, b, t, &maps)?
            } else {
                None
            };
            let eps_hat = self.net.forward_steps(&xk, &kf, &emb, &tokens, feats.as_ref())?;
            let diffusion = (&eps_hat - eps)?.sqr()?.broadcast_mul(&noise_w)?.mean_all()?;
            // clipped as the sampler clips it, so the noisiest steps do not dominate
            let lim: Vec<f32> = (0..c).map(|ch| x0_limit(ch) as f32).collect();
            let hi = Tensor::from_vec(lim, (1, 1, c), dev)?.to_dtype(xk.dtype())?;
            let x0_hat = (xk - eps_hat.broadcast_mul(&s1m)?)?
                .broadcast_div(&sab)?
                .broadcast_minimum(&hi)?
                .broadcast_maximum(&hi.neg()?)?;
            let smooth = smoothness(&x0_hat.narrow(D::Minus1, 0, 2)?, &lw)?;
            Ok((diffusion, smooth, x0_hat))
        };
        let (diffusion, smooth, x0_hat) = run().map_err(ce)?;
        let scalar = |x: &Tensor| x.to_dtype(DType::F64).and_then(|x| x.to_scalar::<f64>()).map_err(ce);
        let (d, s) = (scalar(&diffusion)?, scalar(&smooth)?);
        // the predicted trajectories come to the host only for the coverage term
        let cov = if lw.coverage > 0.0 {
            let host: Vec<f32> = x0_hat.flatten_all().and_then(|x| x.to_vec1()).map_err(ce)?;
            Some(coverage_loss(&host, b, t, &batch.maps, h, w, &self.opts.sensor))
        } else {
            None
        };
        let c = cov.as_ref().map_or(0.0, |x| x.0);
        let mut nm = self.norm;
        nm.update(d, c, s, self.opts.norm_steps);
        let nm = &nm;
        let mut total = ((&diffusion * (lw.diffusion / nm.diffusion.max(1e-12))).map_err(ce)?
            + (&smooth * (lw.smooth / nm.smooth.max(1e-12))).map_err(ce)?)
        .map_err(ce)?;
        if let Some((_, g)) = cov {
            // sum(G * x0_hat) has the gradient of the coverage loss and G held fixed
            let gt = Tensor::from_vec(g, (b, t, 4), dev).map_err(ce)?;
            let surrogate = (x0_hat * gt).and_then(|x| x.sum_all()).map_err(ce)?;
            total = (total + (surrogate * (lw.coverage / nm.coverage.max(1e-12))).map_err(ce)?).map_err(ce)?;
        }
        let value = lw.diffusion * d / nm.diffusion.max(1e-12)
            + lw.coverage * c / nm.coverage.max(1e-12)
            + lw.smooth * s / nm.smooth.max(1e-12);
        let losses = Losses { step: self.step + 1, diffusion: d, coverage: c, smooth: s, total: value, grad_norm: 0.0 };
        Ok((losses, *nm, total))
    }

    /// [`Self::step`] at given diffusion steps `ks` (one per sample) and noise `eps` (B, T, 4).
    pub fn step_at(&mut self, batch: &Batch, ks: &[usize], eps: &Tensor) -> Result<Losses> {
        let (mut losses, norm, total) = self.loss(batch, ks, eps)?;
        let grads = total.backward().map_err(ce)?;
        let o = &self.opts;
        let settings = OptimSettings {
            lr: o.lr,
            warmup: o.warmup,
            weight_decay: o.weight_decay,
            clip: o.clip,
            ema_decay: o.ema_decay,
        };
        let host = crate::model::unet::fused::fused_on(self.net.device());
        let grad_norm = self.opt.apply(&grads, self.step + 1, &settings, host)?;
        self.step += 1;
        self.norm = norm;
        losses.grad_norm = grad_norm;
        Ok(losses)
    }

    /// Whether the optimiser's state (moments and EMA) is free of backprop graphs, so that no
    /// step keeps the tensors of earlier steps alive.
    pub fn state_is_detached(&self) -> bool {
        self.opt.state_is_detached()
    }

    /// The weights: the EMA (`ema`) or the current parameters.
    pub fn weights(&self, ema: bool) -> Result<Weights> {
        let mut tensors = BTreeMap::new();
        for (n, v) in &self.opt.params {
            let t = if ema { self.opt.ema[n].clone() } else { v.as_tensor().clone() };
            let shape = t.dims().to_vec();
            let data: Vec<f32> =
                t.flatten_all().and_then(|x| x.to_dtype(DType::F32)).and_then(|x| x.to_vec1()).map_err(ce)?;
            tensors.insert(n.clone(), crate::model::tensors::Tensor { shape, data });
        }
        Ok(Weights { config: self.config.clone(), tensors })
    }
}

/// Makes glibc keep freed memory for reuse instead of returning every large block to the
/// kernel: candle allocates each intermediate tensor afresh, and with glibc's defaults the
/// page faults of those allocations took a quarter of a training step. Process-wide; called
/// by the training commands.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator tunables; called before the training threads
    // allocate, and valid for any values.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}

/// A standard normal draw (Box-Muller).
fn gauss(rng: &mut ChaCha8Rng) -> f32 {
    let (u1, u2): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random());
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

#[cfg(test)]
mod tests {
    use super::optim::{AdamW, Moments};
    use super::*;

    #[test]
    fn adamw_on_the_host_matches_the_tensor_ops() {
        let dev = Device::Cpu;
        let mut r = ChaCha8Rng::seed_from_u64(5);
        let mut rnd = |n: usize, lo: f32, hi: f32| -> Tensor {
            Tensor::from_vec((0..n).map(|_| r.random_range(lo..hi)).collect::<Vec<f32>>(), (n / 10, 10), &dev).unwrap()
        };
        let n = 40_000; // several rayon chunks
        let (w, g, m, v, e) =
            (rnd(n, -1.0, 1.0), rnd(n, -3.0, 3.0), rnd(n, -0.1, 0.1), rnd(n, 0.0, 0.2), rnd(n, -1.0, 1.0));
        let h =
            AdamW { lr: 3e-3, b1: 0.9, b2: 0.999, eps: 1e-8, c1: 0.19, c2: 0.002, clip: 0.7, decay: 0.01, ema: 0.995 };
        let run = |host: bool| {
            let var = Var::from_tensor(&w).unwrap();
            let mut mo = Moments { m: m.copy().unwrap(), v: v.copy().unwrap() };
            let mut ema = e.copy().unwrap();
            if host {
                h.update_host(&var, &g, &mut mo, &mut ema).unwrap();
            } else {
                h.update_tensors(&var, &g, &mut mo, &mut ema).unwrap();
            }
            [var.as_tensor().clone(), mo.m, mo.v, ema].map(|t| t.flatten_all().unwrap().to_vec1::<f32>().unwrap())
        };
        let (a, b) = (run(true), run(false));
        for (k, (a, b)) in a.iter().zip(&b).enumerate() {
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                assert!((x - y).abs() <= 1e-6 + 1e-5 * y.abs(), "tensor {k} element {i}: {x} against {y}");
            }
        }
        // and it moved the weights
        assert!(a[0].iter().zip(w.flatten_all().unwrap().to_vec1::<f32>().unwrap()).any(|(x, y)| (x - y).abs() > 1e-4));
    }
}
