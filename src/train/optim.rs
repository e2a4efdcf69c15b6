//! The optimiser both trainers share: AdamW with decoupled weight decay, global gradient-norm
//! clipping, a linear learning-rate warm-up and an EMA of the weights (what is shipped), over
//! named candle `Var`s; its state saves to and loads from a checkpoint's tensors.

use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use rayon::prelude::*;

use crate::error::{Error, Result};

fn ce(e: candle_core::Error) -> Error {
    Error::invalid("training", e.to_string())
}

/// What one step needs besides the gradients.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OptimSettings {
    pub lr: f64,
    pub warmup: u64,
    pub weight_decay: f64,
    /// Global gradient-norm clip.
    pub clip: f64,
    pub ema_decay: f64,
}

/// Parameters by name (the checkpoint's names) with their AdamW moments and EMA.
pub struct Optimizer {
    pub params: BTreeMap<String, Var>,
    pub moments: BTreeMap<String, Moments>,
    pub ema: BTreeMap<String, Tensor>,
}

impl Optimizer {
    pub fn new(params: BTreeMap<String, Var>) -> Result<Self> {
        let mut moments = BTreeMap::new();
        let mut ema = BTreeMap::new();
        for (n, v) in &params {
            let z = v.as_tensor().zeros_like().map_err(ce)?;
            moments.insert(n.clone(), Moments { m: z.clone(), v: z });
            // a deep copy outside the graph: `copy()` of a variable records a Copy op, and every
            // EMA step after it would then chain onto all the earlier ones (a fresh run grew by
            // about 90 MB a step and was killed; a resumed one, whose EMA came from the file,
            // did not)
            ema.insert(n.clone(), v.as_tensor().detach().copy().map_err(ce)?);
        }
        Ok(Optimizer { params, moments, ema })
    }

    /// Step number `step` (1-based: the count after this one) on `grads`; returns the gradient
    /// norm before clipping. `host` runs the update in one pass over host memory (the CPU).
    pub fn apply(&mut self, grads: &GradStore, step: u64, s: &OptimSettings, host: bool) -> Result<f64> {
        let mut sq = 0.0f64;
        let mut gs = Vec::with_capacity(self.params.len());
        for (name, var) in &self.params {
            let g = grads
                .get(var.as_tensor())
                .ok_or_else(|| Error::invalid("training", format!("parameter {name} gets no gradient")))?;
            sq += g.sqr().and_then(|x| x.sum_all()).and_then(|x| x.to_scalar::<f32>()).map_err(ce)? as f64;
            gs.push(g.clone());
        }
        let grad_norm = sq.sqrt();
        if !grad_norm.is_finite() {
            return Err(Error::invalid("training", format!("the gradient is not finite at step {step}")));
        }
        let clip = if grad_norm > s.clip { s.clip / grad_norm } else { 1.0 };
        let lr = s.lr * (step as f64 / s.warmup.max(1) as f64).min(1.0);
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        let (c1, c2) = (1.0 - b1.powi(step as i32), 1.0 - b2.powi(step as i32));
        let hyper = AdamW { lr, b1, b2, eps, c1, c2, clip, decay: s.weight_decay, ema: s.ema_decay };
        for ((name, var), g) in self.params.iter().zip(&gs) {
            let mo = self.moments.get_mut(name).expect("one moment pair per parameter");
            let ema = self.ema.get_mut(name).expect("one average per parameter");
            if host {
                hyper.update_host(var, g, mo, ema).map_err(ce)?;
            } else {
                hyper.update_tensors(var, g, mo, ema).map_err(ce)?;
            }
        }
        Ok(grad_norm)
    }

    /// Whether the state (moments and EMA) is free of backprop graphs, so that no step keeps
    /// the tensors of earlier steps alive.
    pub fn state_is_detached(&self) -> bool {
        self.moments.values().all(|m| !m.m.track_op() && !m.v.track_op()) && self.ema.values().all(|e| !e.track_op())
    }

    /// Every tensor of the state by its checkpoint name: `param.`, `ema.`, `adam_m.`, `adam_v.`
    /// + the parameter's name.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(4 * self.params.len());
        for (n, v) in &self.params {
            out.push((format!("param.{n}"), v.as_tensor().clone()));
            out.push((format!("ema.{n}"), self.ema[n].clone()));
            out.push((format!("adam_m.{n}"), self.moments[n].m.clone()));
            out.push((format!("adam_v.{n}"), self.moments[n].v.clone()));
        }
        out
    }

    /// Restores the state from `get(name, like)`, which returns the checkpoint's tensor of that
    /// name shaped and typed as `like` (or an error naming the file).
    pub fn restore(&mut self, get: impl Fn(String, &Tensor) -> Result<Tensor>) -> Result<()> {
        for (n, v) in &self.params {
            let p = get(format!("param.{n}"), v.as_tensor())?;
            v.set(&p).map_err(ce)?;
        }
        let names: Vec<String> = self.params.keys().cloned().collect();
        for n in names {
            let like = self.params[&n].as_tensor().clone();
            let e = get(format!("ema.{n}"), &like)?;
            let m = get(format!("adam_m.{n}"), &like)?;
            let v = get(format!("adam_v.{n}"), &like)?;
            self.ema.insert(n.clone(), e);
            let mo = self.moments.get_mut(&n).expect("one moment pair per parameter");
            mo.m = m;
            mo.v = v;
        }
        Ok(())
    }
}

/// One AdamW step's constants: learning rate, moment decays, epsilon, bias corrections
/// 1 - beta^t, the gradient's clipping factor, weight decay and the EMA's decay.
#[derive(Clone, Copy)]
pub(crate) struct AdamW {
    pub lr: f64,
    pub b1: f64,
    pub b2: f64,
    pub eps: f64,
    pub c1: f64,
    pub c2: f64,
    pub clip: f64,
    pub decay: f64,
    pub ema: f64,
}

impl AdamW {
    /// The update of one parameter, its moments and its EMA as candle tensor ops (any device).
    /// Every value here is detached: none of them may keep a graph (and with it every earlier
    /// step's tensors) alive.
    pub(crate) fn update_tensors(
        &self,
        var: &Var,
        g: &Tensor,
        mo: &mut Moments,
        ema: &mut Tensor,
    ) -> candle_core::Result<()> {
        let h = self;
        let g = (g.detach() * h.clip)?;
        let w = var.as_tensor().detach();
        mo.m = ((&mo.m * h.b1)? + (&g * (1.0 - h.b1))?)?;
        mo.v = ((&mo.v * h.b2)? + (g.sqr()? * (1.0 - h.b2))?)?;
        let step = ((&mo.m / h.c1)? / ((&mo.v / h.c2)?.sqrt()? + h.eps)?)?;
        let theta = ((w * (1.0 - h.lr * h.decay))? - (step * h.lr)?)?;
        var.set(&theta)?;
        *ema = ((&*ema * h.ema)? + (theta * (1.0 - h.ema))?)?.detach();
        Ok(())
    }

    /// The update of one parameter, its moments and its EMA in one pass over host memory
    /// (the same arithmetic as the tensor-op closure of [`Trainer::step_at`], which made a
    /// dozen parameter-sized temporaries).
    pub(crate) fn update_host(
        &self,
        var: &Var,
        g: &Tensor,
        mo: &mut Moments,
        ema: &mut Tensor,
    ) -> candle_core::Result<()> {
        let host = |t: &Tensor| t.detach().flatten_all()?.to_vec1::<f32>();
        let (mut w, g, mut m, mut v, mut e) =
            (host(var.as_tensor())?, host(g)?, host(&mo.m)?, host(&mo.v)?, host(ema)?);
        let h = *self;
        const CHUNK: usize = 1 << 14;
        w.par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK).zip(v.par_chunks_mut(CHUNK)).zip(e.par_chunks_mut(CHUNK)))
            .for_each(|((w, g), ((m, v), e))| {
                for i in 0..w.len() {
                    let gi = g[i] as f64 * h.clip;
                    let mi = m[i] as f64 * h.b1 + gi * (1.0 - h.b1);
                    let vi = v[i] as f64 * h.b2 + gi * gi * (1.0 - h.b2);
                    let step = (mi / h.c1) / ((vi / h.c2).sqrt() + h.eps);
                    let theta = w[i] as f64 * (1.0 - h.lr * h.decay) - step * h.lr;
                    (m[i], v[i], w[i]) = (mi as f32, vi as f32, theta as f32);
                    e[i] = (e[i] as f64 * h.ema + theta * (1.0 - h.ema)) as f32;
                }
            });
        let (shape, dev) = (var.as_tensor().shape().clone(), var.as_tensor().device().clone());
        let back = |x: Vec<f32>| Tensor::from_vec(x, shape.clone(), &dev);
        var.set(&back(w)?)?;
        (mo.m, mo.v, *ema) = (back(m)?, back(v)?, back(e)?);
        Ok(())
    }
}

/// AdamW's moments of one parameter.
pub struct Moments {
    pub m: Tensor,
    pub v: Tensor,
}
