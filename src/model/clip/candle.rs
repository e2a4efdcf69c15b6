//! candle-transformers' CLIP on the CPU, from the same [`ClipWeights`]: the reference the WGSL
//! towers are tested against (quick_gelu models; candle has no exact-GELU CLIP).

use candle_core::{DType, Device, Tensor};
use candle_transformers::models::clip::{text_model, vision_model, ClipConfig, ClipModel};

use crate::error::{Error, Result};
use crate::model::clip::{Act, ClipWeights};

fn ce(e: candle_core::Error) -> Error {
    Error::invalid("candle CLIP reference", e.to_string())
}

/// One of the weights' tensors as a candle tensor on `dev`.
pub fn candle_tensor(t: &crate::model::tensors::Tensor, dev: &Device) -> candle_core::Result<Tensor> {
    Tensor::from_vec(t.data.clone(), t.shape.as_slice(), dev)
}

/// `w`'s tensors as candle tensors on `dev`, by name (what a `VarBuilder::from_tensors` takes).
pub fn candle_tensors(w: &ClipWeights, dev: &Device) -> candle_core::Result<std::collections::HashMap<String, Tensor>> {
    w.tensors.iter().map(|(n, t)| Ok((n.clone(), candle_tensor(t, dev)?))).collect()
}

pub struct CandleClip {
    model: ClipModel,
    dev: Device,
}

/// candle-transformers' configuration of `c` (quick_gelu towers only).
pub fn candle_config(c: &crate::model::clip::ClipConfig) -> Result<ClipConfig> {
    let (t, v) = (&c.text_config, &c.vision_config);
    if t.hidden_act != Act::QuickGelu || v.hidden_act != Act::QuickGelu {
        return Err(Error::invalid("candle CLIP reference", "candle-transformers' CLIP has quick_gelu only"));
    }
    Ok(ClipConfig {
        text_config: text_model::ClipTextConfig {
            vocab_size: t.vocab_size,
            embed_dim: t.hidden_size,
            activation: text_model::Activation::QuickGelu,
            intermediate_size: t.intermediate_size,
            max_position_embeddings: t.max_position_embeddings,
            pad_with: None,
            num_hidden_layers: t.num_hidden_layers,
            num_attention_heads: t.num_attention_heads,
            projection_dim: c.projection_dim,
        },
        vision_config: vision_model::ClipVisionConfig {
            embed_dim: v.hidden_size,
            activation: text_model::Activation::QuickGelu,
            intermediate_size: v.intermediate_size,
            num_hidden_layers: v.num_hidden_layers,
            num_attention_heads: v.num_attention_heads,
            projection_dim: c.projection_dim,
            num_channels: v.num_channels,
            image_size: v.image_size,
            patch_size: v.patch_size,
        },
        logit_scale_init_value: c.logit_scale_init_value as f32,
        image_size: v.image_size,
    })
}

impl CandleClip {
    pub fn new(w: &ClipWeights) -> Result<Self> {
        let cfg = candle_config(&w.config)?;
        let dev = Device::Cpu;
        let vb = candle_nn::VarBuilder::from_tensors(candle_tensors(w, &dev).map_err(ce)?, DType::F32, &dev);
        let model = ClipModel::new(vb, &cfg).map_err(ce)?;
        Ok(CandleClip { model, dev })
    }

    /// Image features (B, projection_dim) of normalised pixels (B, C, S, S).
    pub fn image_features(&self, pixels: &[f32], b: usize, c: usize, s: usize) -> Result<Vec<f32>> {
        let x = Tensor::from_vec(pixels.to_vec(), (b, c, s, s), &self.dev).map_err(ce)?;
        let f = self.model.get_image_features(&x).map_err(ce)?;
        f.flatten_all().and_then(|t| t.to_vec1()).map_err(ce)
    }

    /// Text features (B, projection_dim) of token ids (B, L).
    pub fn text_features(&self, ids: &[u32], b: usize, l: usize) -> Result<Vec<f32>> {
        let x = Tensor::from_vec(ids.to_vec(), (b, l), &self.dev).map_err(ce)?;
        let f = self.model.get_text_features(&x).map_err(ce)?;
        f.flatten_all().and_then(|t| t.to_vec1()).map_err(ce)
    }
}
