//! Training the project's own CLIP (issue 25) on `clip-dataset` windows: candle-transformers'
//! CLIP (the model the WGSL towers are checked against, so one definition serves reference,
//! inference and training) with every tensor a `Var`, SigLIP's sigmoid loss over every
//! image-caption pair of a batch with the positives taken from the ground truth (a caption is
//! positive for every window that has all its concepts, so the many windows that share
//! "trees" are not pushed apart), and the planner trainer's optimiser ([`super::optim`]).
//!
//! Aerial views have no up: every window is shown in one of the square's eight symmetries,
//! drawn from the seed and the step like everything else of a batch.

use std::path::Path;

use candle_core::{DType, Device, Tensor, Var, D};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::clip_data::{load_town, positive, ClipDataParams, ClipDataSpec};
use super::optim::{OptimSettings, Optimizer};
use crate::belief::openvocab::{CLIP_MEAN, CLIP_STD};
use crate::error::{Error, Result};
use crate::model::clip::trainable::TrainableClip;
use crate::model::clip::{ClipConfig, ClipTokenizer, ClipWeights};

fn ce(e: candle_core::Error) -> Error {
    Error::invalid("CLIP training", e.to_string())
}

/// SigLIP's bias starts here (its paper: -10, so that the many negatives of a batch start
/// with a small loss) and the log temperature at log 10.
const BIAS_INIT: f32 = -10.0;
const LOG_SCALE_INIT: f32 = std::f32::consts::LN_10;

/// One window of the training set: its pixels (3, res, res), concepts and captions.
pub struct ClipSample {
    pub pixels: Vec<u8>,
    pub concepts: u32,
    pub captions: Vec<(String, u32)>,
}

/// Every window of a `clip-dataset` directory (all its towns must be there).
pub struct ClipData {
    pub params: ClipDataParams,
    pub samples: Vec<ClipSample>,
    /// Indices of the windows with a fire (batches may draw them more often).
    pub fire: Vec<usize>,
}

impl ClipData {
    pub fn load(dir: &Path) -> Result<Self> {
        let params = ClipDataParams::read(dir)?;
        let spec = ClipDataSpec { params: params.clone(), out: dir.to_path_buf(), shard: None };
        let mut samples = Vec::new();
        for i in spec.indices() {
            let town = load_town(dir, i, &params)
                .map_err(|e| Error::invalid("dataset", format!("town {i} of {}: {e}", dir.display())))?;
            for (w, px) in town.windows.into_iter().zip(town.pixels) {
                let captions = w.captions.into_iter().map(|c| (c.text, c.concepts)).collect();
                samples.push(ClipSample { pixels: px, concepts: w.concepts, captions });
            }
        }
        if samples.is_empty() {
            return Err(Error::invalid("dataset", format!("{} has no windows", dir.display())));
        }
        let bit = 1u32 << super::clip_data::concept("fire").expect("the fire concept exists");
        let fire = (0..samples.len()).filter(|&i| samples[i].concepts & bit != 0).collect();
        Ok(ClipData { params, samples, fire })
    }
}

/// Pixels (3, s, s) in symmetry `d` of the square (0-3 rotations by quarter turns, 4-7 the
/// same after a mirror).
pub fn dihedral(px: &[u8], s: usize, d: u8) -> Vec<u8> {
    let mut out = vec![0u8; px.len()];
    for c in 0..3 {
        for y in 0..s {
            for x in 0..s {
                let (mut sx, sy) = match d % 4 {
                    0 => (x, y),
                    1 => (y, s - 1 - x),
                    2 => (s - 1 - x, s - 1 - y),
                    _ => (s - 1 - y, x),
                };
                if d >= 4 {
                    sx = s - 1 - sx;
                }
                out[(c * s + y) * s + x] = px[(c * s + sy) * s + sx];
            }
        }
    }
    out
}

/// A batch: pixels normalised as CLIP's preprocessing (B, 3, S, S), token ids (B, L) and the
/// labels (B, B): +1 where caption j is true of window i, -1 elsewhere.
pub struct ClipBatch {
    pub pixels: Tensor,
    pub ids: Tensor,
    pub labels: Tensor,
    /// The share of positive pairs off the diagonal (the batch's "false negatives" a plain
    /// contrastive loss would have pushed apart).
    pub off_diagonal_positives: f64,
}

impl ClipBatch {
    /// `b` windows drawn from `data` by `seed` and `step` (a window with a fire with
    /// probability `fire_share` where the data have any, else uniformly), one caption each,
    /// each window in a random symmetry.
    pub fn draw(data: &ClipData, tok: &ClipTokenizer, b: usize, seed: u64, step: u64, fire_share: f64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::map_seed(seed, step as usize));
        let s = data.params.res;
        let (mut px, mut ids, mut win, mut cap) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..b {
            let w = if !data.fire.is_empty() && rng.random_bool(fire_share.clamp(0.0, 1.0)) {
                &data.samples[data.fire[rng.random_range(0..data.fire.len())]]
            } else {
                &data.samples[rng.random_range(0..data.samples.len())]
            };
            let (text, concepts) = &w.captions[rng.random_range(0..w.captions.len())];
            let t = dihedral(&w.pixels, s, rng.random_range(0..8u8));
            px.extend(t.iter().enumerate().map(|(i, &v)| {
                let ch = i / (s * s);
                ((v as f64 / 255.0 - CLIP_MEAN[ch]) / CLIP_STD[ch]) as f32
            }));
            ids.extend(tok.encode(text)?);
            win.push(w.concepts);
            cap.push(*concepts);
        }
        let mut labels = Vec::with_capacity(b * b);
        let mut off = 0usize;
        for (i, &wi) in win.iter().enumerate() {
            for (j, &cj) in cap.iter().enumerate() {
                let p = positive(cj, wi);
                off += (p && i != j) as usize;
                labels.push(if p { 1f32 } else { -1.0 });
            }
        }
        let dev = Device::Cpu;
        Ok(ClipBatch {
            pixels: Tensor::from_vec(px, (b, 3, s, s), &dev).map_err(ce)?,
            ids: Tensor::from_vec(ids, (b, tok.context), &dev).map_err(ce)?,
            labels: Tensor::from_vec(labels, (b, b), &dev).map_err(ce)?,
            off_diagonal_positives: off as f64 / (b * b.saturating_sub(1)).max(1) as f64,
        })
    }
}

impl ClipBatch {
    /// Random pixels and token ids (benchmarks): labels on the diagonal only.
    pub fn random(b: usize, res: usize, context: usize, vocab: usize, seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dev = Device::Cpu;
        let px: Vec<f32> = (0..b * 3 * res * res).map(|_| rng.random_range(-2f32..2.0)).collect();
        let ids: Vec<u32> = (0..b * context).map(|_| rng.random_range(0..vocab as u32)).collect();
        let labels: Vec<f32> = (0..b * b).map(|i| if i / b == i % b { 1.0 } else { -1.0 }).collect();
        Ok(ClipBatch {
            pixels: Tensor::from_vec(px, (b, 3, res, res), &dev).map_err(ce)?,
            ids: Tensor::from_vec(ids, (b, context), &dev).map_err(ce)?,
            labels: Tensor::from_vec(labels, (b, b), &dev).map_err(ce)?,
            off_diagonal_positives: 0.0,
        })
    }
}

/// log(1 + e^x) without overflow.
fn softplus(x: &Tensor) -> candle_core::Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

/// SigLIP's loss of image and text features (B, D) under labels (B, B) of +-1: the mean over
/// images of the summed -log sigmoid(label (e^scale cos + bias)) over every caption.
pub fn siglip_loss(
    img: &Tensor,
    txt: &Tensor,
    log_scale: &Tensor,
    bias: &Tensor,
    labels: &Tensor,
) -> candle_core::Result<Tensor> {
    let unit =
        |x: &Tensor| -> candle_core::Result<Tensor> { x.broadcast_div(&x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?) };
    let cos = unit(img)?.matmul(&unit(txt)?.t()?)?;
    let logits = cos.broadcast_mul(&log_scale.exp()?)?.broadcast_add(bias)?;
    softplus(&(labels * logits)?.neg()?)?.sum(D::Minus1)?.mean_all()
}

/// The sizes of a project CLIP: a ViT image tower and a text tower of the same width, both
/// pre-norm transformers as in Hugging Face's CLIPModel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClipSize {
    /// Width of both towers.
    pub hidden: usize,
    /// Transformer layers of the image tower.
    pub layers: usize,
    /// Transformer layers of the text tower.
    pub text_layers: usize,
    pub heads: usize,
    /// Input side of the image tower (windows are resampled to it), pixels.
    pub res: usize,
    pub patch: usize,
    /// Token context of the text tower.
    pub context: usize,
    /// Width of the shared embedding.
    pub projection: usize,
}

impl ClipSize {
    /// The Hugging Face config.json of this size with a tokenizer of `vocab` tokens.
    pub fn config_json(&self, vocab: usize) -> serde_json::Value {
        serde_json::json!({
            "architectures": ["CLIPModel"],
            "model_type": "clip",
            "projection_dim": self.projection,
            "logit_scale_init_value": LOG_SCALE_INIT,
            "text_config": {
                "model_type": "clip_text_model",
                "vocab_size": vocab, "hidden_size": self.hidden, "intermediate_size": 4 * self.hidden,
                "num_hidden_layers": self.text_layers, "num_attention_heads": self.heads,
                "max_position_embeddings": self.context, "hidden_act": "quick_gelu", "layer_norm_eps": 1e-5,
                "bos_token_id": vocab - 2, "eos_token_id": vocab - 1, "pad_token_id": vocab - 1
            },
            "vision_config": {
                "model_type": "clip_vision_model",
                "hidden_size": self.hidden, "intermediate_size": 4 * self.hidden,
                "num_hidden_layers": self.layers, "num_attention_heads": self.heads, "num_channels": 3,
                "image_size": self.res, "patch_size": self.patch, "hidden_act": "quick_gelu", "layer_norm_eps": 1e-5
            }
        })
    }

    pub fn config(&self, vocab: usize) -> Result<ClipConfig> {
        let c: ClipConfig =
            serde_json::from_value(self.config_json(vocab)).map_err(|e| Error::invalid("CLIP size", e.to_string()))?;
        c.validate("CLIP size")?;
        Ok(c)
    }
}

/// The CLIP being trained, its SigLIP temperature and bias, and the optimiser.
pub struct ClipTrainer {
    pub clip: TrainableClip,
    pub config: ClipConfig,
    pub opt: Optimizer,
    pub settings: OptimSettings,
    pub step: u64,
    _vars: candle_nn::VarMap,
}

impl ClipTrainer {
    /// A trainer starting from `w` (e.g. [`ClipWeights::random`]); a `logit_bias` is added
    /// and `logit_scale` set to SigLIP's start where `w` is fresh (`fresh`).
    pub fn new(w: &ClipWeights, settings: OptimSettings, fresh: bool) -> Result<Self> {
        let mut w = ClipWeights { config: w.config.clone(), tensors: w.tensors.clone(), dir: w.dir.clone() };
        if fresh || !w.tensors.contains_key("logit_bias") {
            w.tensors
                .insert("logit_bias".into(), crate::model::tensors::Tensor { shape: vec![1], data: vec![BIAS_INIT] });
        }
        if fresh {
            let t =
                w.tensors.get_mut("logit_scale").ok_or_else(|| Error::invalid("CLIP training", "no logit_scale"))?;
            t.data = vec![LOG_SCALE_INIT];
        }
        let dev = Device::Cpu;
        let vars = candle_nn::VarMap::new();
        {
            let mut map = vars.data().lock().map_err(|_| Error::invalid("CLIP training", "var map lock"))?;
            for (n, t) in &w.tensors {
                let v = Tensor::from_vec(t.data.clone(), t.shape.as_slice(), &dev).map_err(ce)?;
                map.insert(n.clone(), Var::from_tensor(&v).map_err(ce)?);
            }
        }
        let clip =
            TrainableClip::new(candle_nn::VarBuilder::from_varmap(&vars, DType::F32, &dev), &w.config).map_err(ce)?;
        let params = vars
            .data()
            .lock()
            .map_err(|_| Error::invalid("CLIP training", "var map lock"))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        Ok(ClipTrainer { clip, config: w.config.clone(), opt: Optimizer::new(params)?, settings, step: 0, _vars: vars })
    }

    fn var(&self, name: &str) -> Result<&Var> {
        self.opt.params.get(name).ok_or_else(|| Error::invalid("CLIP training", format!("no parameter {name}")))
    }

    /// The loss of `batch` as a graph.
    pub fn loss(&self, batch: &ClipBatch) -> Result<Tensor> {
        let img = self.clip.image_features(&batch.pixels).map_err(ce)?;
        let txt = self.clip.text_features(&batch.ids).map_err(ce)?;
        let (scale, bias) = (self.var("logit_scale")?.as_tensor(), self.var("logit_bias")?.as_tensor());
        siglip_loss(&img, &txt, &scale.reshape(1).map_err(ce)?, bias, &batch.labels).map_err(ce)
    }

    /// The model with the EMA of the weights (what is shipped), outside any graph.
    pub fn ema_model(&self) -> Result<TrainableClip> {
        let map: std::collections::HashMap<String, Tensor> =
            self.opt.ema.iter().map(|(n, t)| (n.clone(), t.clone())).collect();
        TrainableClip::new(candle_nn::VarBuilder::from_tensors(map, DType::F32, &Device::Cpu), &self.config).map_err(ce)
    }

    /// Image features of `pixels` from the current parameters, outside the graph.
    pub fn image_features_detached(&self, pixels: &Tensor) -> Result<Tensor> {
        self.clip.image_features(pixels).map(|t| t.detach()).map_err(ce)
    }

    /// One optimiser step; returns the loss before it and the gradient norm.
    pub fn step(&mut self, batch: &ClipBatch) -> Result<(f64, f64)> {
        let loss = self.loss(batch)?;
        let value = loss.to_dtype(DType::F64).and_then(|x| x.to_scalar::<f64>()).map_err(ce)?;
        let grads = loss.backward().map_err(ce)?;
        let norm = self.opt.apply(&grads, self.step + 1, &self.settings, true)?;
        self.step += 1;
        Ok((value, norm))
    }

    /// The weights in the Hugging Face CLIP layout (with `logit_bias`): the EMA or the current
    /// parameters.
    pub fn weights(&self, ema: bool) -> Result<ClipWeights> {
        let mut tensors = std::collections::BTreeMap::new();
        for (n, v) in &self.opt.params {
            let t = if ema { self.opt.ema[n].clone() } else { v.as_tensor().clone() };
            let data: Vec<f32> = t.flatten_all().and_then(|x| x.to_vec1()).map_err(ce)?;
            tensors.insert(n.clone(), crate::model::tensors::Tensor { shape: t.dims().to_vec(), data });
        }
        Ok(ClipWeights { config: self.config.clone(), tensors, dir: Default::default() })
    }
}

/// Held-out scores of a CLIP on windows: concept retrieval and fire ranking.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct WindowEval {
    pub step: u64,
    pub windows: usize,
    /// Share of windows whose best-matching concept prompt names one of their concepts.
    pub top1: f64,
    /// Mean over concepts (with positives and negatives) of the AUC of its prompt's score
    /// ranking the windows that have it above those that do not.
    pub mean_concept_auc: f64,
    /// AUC of "a burning building" ranking the windows with a fire above the rest.
    pub fire_auc: f64,
    /// The same for "a house on fire", a phrasing no caption uses.
    pub house_on_fire_auc: f64,
}

/// The prompt a concept is scored with in evaluation.
pub fn concept_prompt(i: usize) -> String {
    format!("an aerial photo of {}", super::clip_data::CONCEPTS[i].phrasings[0])
}

/// Unit rows of (N, D) features.
fn unit_rows(x: &Tensor) -> candle_core::Result<Vec<Vec<f32>>> {
    x.broadcast_div(&x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?)?.to_vec2()
}

/// [`WindowEval`] of `clip` on the first `max_windows` windows of `data` (as they are: no
/// symmetry).
pub fn evaluate(clip: &TrainableClip, tok: &ClipTokenizer, data: &ClipData, max_windows: usize) -> Result<WindowEval> {
    use super::clip_data::CONCEPTS;
    let n = data.samples.len().min(max_windows.max(1));
    let s = data.params.res;
    let dev = Device::Cpu;
    let mut img = Vec::with_capacity(n);
    for chunk in data.samples[..n].chunks(64) {
        let px: Vec<f32> = chunk
            .iter()
            .flat_map(|w| {
                w.pixels.iter().enumerate().map(|(i, &v)| {
                    let ch = i / (s * s);
                    ((v as f64 / 255.0 - CLIP_MEAN[ch]) / CLIP_STD[ch]) as f32
                })
            })
            .collect();
        let t = Tensor::from_vec(px, (chunk.len(), 3, s, s), &dev).map_err(ce)?;
        img.extend(unit_rows(&clip.image_features(&t).map_err(ce)?.detach()).map_err(ce)?);
    }
    let mut prompts: Vec<String> = (0..CONCEPTS.len()).map(concept_prompt).collect();
    prompts.push("an aerial photo of a burning building".into());
    prompts.push("an aerial photo of a house on fire".into());
    let ids: Vec<u32> = prompts.iter().map(|p| tok.encode(p)).collect::<Result<Vec<_>>>()?.concat();
    let ids = Tensor::from_vec(ids, (prompts.len(), tok.context), &dev).map_err(ce)?;
    let txt = unit_rows(&clip.text_features(&ids).map_err(ce)?.detach()).map_err(ce)?;
    let score = |i: usize, p: usize| -> f64 { img[i].iter().zip(&txt[p]).map(|(a, b)| (a * b) as f64).sum() };
    let has = |i: usize, c: usize| data.samples[i].concepts & (1 << c) != 0;
    let auc_of = |p: usize, c: usize| {
        let (pos, neg): (Vec<usize>, Vec<usize>) = (0..n).partition(|&i| has(i, c));
        crate::eval::auc(
            &pos.iter().map(|&i| score(i, p)).collect::<Vec<_>>(),
            &neg.iter().map(|&i| score(i, p)).collect::<Vec<_>>(),
        )
    };
    let top1 = (0..n)
        .filter(|&i| {
            let best = (0..CONCEPTS.len()).max_by(|&a, &b| score(i, a).total_cmp(&score(i, b))).unwrap_or(0);
            has(i, best)
        })
        .count() as f64
        / n as f64;
    let aucs: Vec<f64> = (0..CONCEPTS.len()).map(|c| auc_of(c, c)).filter(|a| a.is_finite()).collect();
    let fire = super::clip_data::concept("fire").expect("the fire concept exists");
    Ok(WindowEval {
        step: 0,
        windows: n,
        top1,
        mean_concept_auc: aucs.iter().sum::<f64>() / aucs.len().max(1) as f64,
        fire_auc: auc_of(CONCEPTS.len(), fire),
        house_on_fire_auc: auc_of(CONCEPTS.len() + 1, fire),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_eight_symmetries_are_distinct_and_a_quarter_turn_four_times_is_none() {
        let s = 3;
        let px: Vec<u8> = (0..27).collect();
        let all: std::collections::HashSet<Vec<u8>> = (0..8).map(|d| dihedral(&px, s, d)).collect();
        assert_eq!(all.len(), 8);
        let mut q = px.clone();
        for _ in 0..4 {
            q = dihedral(&q, s, 1);
        }
        assert_eq!(q, px);
        assert_eq!(dihedral(&dihedral(&px, s, 4), s, 4), px, "a mirror twice is the identity");
    }

    #[test]
    fn the_siglip_loss_is_the_sum_of_its_pairs_softplus() {
        let dev = Device::Cpu;
        let img = Tensor::new(&[[1f32, 0.0], [0.6, 0.8]], &dev).unwrap();
        let txt = Tensor::new(&[[0f32, 2.0], [3.0, 0.0]], &dev).unwrap();
        let labels = Tensor::new(&[[1f32, -1.0], [-1.0, 1.0]], &dev).unwrap();
        let (ls, b) = (Tensor::new(&[0.5f32], &dev).unwrap(), Tensor::new(&[-1f32], &dev).unwrap());
        let got: f32 = siglip_loss(&img, &txt, &ls, &b, &labels).unwrap().to_scalar().unwrap();
        let cos = [[0.0f64, 1.0], [0.8, 0.6]];
        let z = [[1.0, -1.0], [-1.0, 1.0]];
        let t = 0.5f64.exp();
        let mut want = 0.0;
        for i in 0..2 {
            for j in 0..2 {
                want += (1.0 + (-z[i][j] * (t * cos[i][j] - 1.0)).exp()).ln();
            }
        }
        want /= 2.0;
        assert!((got as f64 - want).abs() < 1e-5, "{got} against {want}");
    }
}
