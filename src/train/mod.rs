//! Training the diffusion planner's network: the candle network of [`crate::model::unet`]
//! on Vars, the paper's noise-prediction loss and a smoothness loss on the predicted x0, and
//! AdamW. Runs wherever candle does (the CPU here; candle's CUDA and Metal devices elsewhere).
//! The coverage loss, the EMA normalisers, data loading, checkpoints and the `train`
//! command are still to come (issue 24).

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::model::unet::candle::CandleUnet;
use crate::model::unet::Weights;
use crate::planner::diffusion::Schedule;

fn ce(e: candle_core::Error) -> Error {
    Error::invalid("training", e.to_string())
}

/// Expert trajectories in the network's encoding (B, T, 4) and their beliefs (B, 1, H, W).
pub struct Batch {
    pub x0: Tensor,
    pub belief: Tensor,
}

impl Batch {
    /// A batch from host data: `x0` (B T 4 values), `belief` (B H W values, NaN as 0).
    pub fn new(x0: &[f32], belief: &[f32], b: usize, t: usize, h: usize, w: usize, dev: &Device) -> Result<Self> {
        let clean: Vec<f32> = belief.iter().map(|v| if v.is_finite() { *v } else { 0.0 }).collect();
        Ok(Batch {
            x0: Tensor::from_vec(x0.to_vec(), (b, t, 4), dev).map_err(ce)?,
            belief: Tensor::from_vec(clean, (b, 1, h, w), dev).map_err(ce)?,
        })
    }
}

/// The losses of one step.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Losses {
    /// Noise MSE.
    pub diffusion: f64,
    /// Mean squared velocity, acceleration and jerk of the predicted x0's positions.
    pub smooth: f64,
    pub total: f64,
}

pub struct Trainer {
    pub net: CandleUnet,
    pub vars: VarMap,
    opt: AdamW,
    schedule: Schedule,
    rng: ChaCha8Rng,
    /// Weight of the smoothness loss.
    pub smooth_weight: f64,
}

/// Mean of the squared first, second and third differences over time of positions (B, T, 2).
fn smoothness(p: &Tensor) -> candle_core::Result<Tensor> {
    let mut d = p.clone();
    let mut sum = Tensor::zeros((), p.dtype(), p.device())?;
    for _ in 0..3 {
        let t = d.dim(1)?;
        d = (d.narrow(1, 1, t - 1)? - d.narrow(1, 0, t - 1)?)?;
        sum = (sum + d.sqr()?.mean_all()?)?;
    }
    Ok(sum)
}

impl Trainer {
    /// AdamW at learning rate `lr` on the network initialised from `weights`.
    pub fn new(weights: &Weights, lr: f64, seed: u64, dev: &Device) -> Result<Self> {
        let (net, vars) = CandleUnet::trainable(weights, DType::F32, dev)?;
        let params = ParamsAdamW { lr, weight_decay: 1e-4, ..Default::default() };
        let opt = AdamW::new(vars.all_vars(), params).map_err(ce)?;
        let schedule = Schedule::scaled_linear(weights.config.n_timesteps);
        Ok(Trainer { net, vars, opt, schedule, rng: ChaCha8Rng::seed_from_u64(seed), smooth_weight: 0.1 })
    }

    /// One optimiser step on `batch`: a random diffusion step and noise per sample, the loss
    /// of the predicted noise and the smoothness of the predicted x0.
    pub fn step(&mut self, batch: &Batch) -> Result<Losses> {
        let (b, t, c) = batch.x0.dims3().map_err(ce)?;
        let n = self.schedule.alphas_cumprod.len();
        let ks: Vec<usize> = (0..b).map(|_| self.rng.random_range(0..n)).collect();
        let noise: Vec<f32> = (0..b * t * c).map(|_| gauss(&mut self.rng)).collect();
        let eps = Tensor::from_vec(noise, (b, t, c), batch.x0.device()).map_err(ce)?;
        self.step_at(batch, &ks, &eps)
    }

    /// [`Self::step`] at given diffusion steps `ks` (one per sample) and noise `eps` (B, T, 4).
    pub fn step_at(&mut self, batch: &Batch, ks: &[usize], eps: &Tensor) -> Result<Losses> {
        let (b, t, _) = batch.x0.dims3().map_err(ce)?;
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
        let (sab, s1m) = (col(&|a| a.sqrt())?, col(&|a| (1.0 - a).sqrt())?);
        let run = || -> candle_core::Result<(Tensor, Tensor, Tensor)> {
            let xk = (batch.x0.broadcast_mul(&sab)? + eps.broadcast_mul(&s1m)?)?;
            let emb = self.net.belief_encoder.forward(&batch.belief)?;
            let tokens = self.net.belief_token_encoder.forward(&batch.belief)?;
            let kf: Vec<f32> = ks.iter().map(|&k| k as f32).collect();
            let eps_hat = self.net.forward_steps(&xk, &kf, &emb, &tokens)?;
            let diffusion = (&eps_hat - eps)?.sqr()?.mean_all()?;
            // clipped as the sampler clips it, so the noisiest steps do not dominate
            let x0_hat = (xk - eps_hat.broadcast_mul(&s1m)?)?.broadcast_div(&sab)?.clamp(-1f32, 1f32)?;
            let smooth = smoothness(&x0_hat.narrow(D::Minus1, 0, 2)?)?;
            let total = (&diffusion + (&smooth * self.smooth_weight)?)?;
            Ok((diffusion, smooth, total))
        };
        let (diffusion, smooth, total) = run().map_err(ce)?;
        self.opt.backward_step(&total).map_err(ce)?;
        let f = |x: &Tensor| x.to_dtype(DType::F64).and_then(|x| x.to_scalar::<f64>()).map_err(ce);
        Ok(Losses { diffusion: f(&diffusion)?, smooth: f(&smooth)?, total: f(&total)? })
    }
}

/// A standard normal draw (Box-Muller).
fn gauss(rng: &mut ChaCha8Rng) -> f32 {
    let (u1, u2): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random());
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}
