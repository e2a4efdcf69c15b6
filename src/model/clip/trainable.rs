//! CLIP in candle with gradients everywhere: the Hugging Face layout and tensor names, the
//! computation of candle-transformers' CLIP (tested equal to it), but differentiable. candle-nn
//! 0.9.2's LayerNorm runs contiguous inputs through a fused op without a backward, so a
//! candle-transformers CLIP passes no gradient through any layer norm: its towers' weights
//! below the last norm never learn. Here the norms are the fused GroupNorm op of the planner's
//! network (one group over the feature dimension is a LayerNorm, with its backward), the patch
//! embedding the fused convolution, everything else stock candle ops. quick_gelu only.

use candle_core::{DType, Tensor, D};
use candle_nn::VarBuilder;

use super::{Act, ClipConfig};
use crate::model::unet::fused;
use crate::model::unet::im2col::{conv, Window};

type R<T> = std::result::Result<T, candle_core::Error>;

/// y = x W^T (+ b) over the last dimension.
struct Linear {
    w: Tensor,
    b: Option<Tensor>,
}

impl Linear {
    fn new(vb: VarBuilder, inputs: usize, outputs: usize, bias: bool) -> R<Self> {
        Ok(Linear {
            w: vb.get((outputs, inputs), "weight")?,
            b: if bias { Some(vb.get(outputs, "bias")?) } else { None },
        })
    }

    fn forward(&self, x: &Tensor) -> R<Tensor> {
        let y = x.broadcast_matmul(&self.w.t()?)?;
        match &self.b {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        }
    }
}

/// LayerNorm over the last dimension (eps 1e-5): GroupNorm of one group on (N, D, 1).
struct LayerNorm {
    w: Tensor,
    b: Tensor,
}

impl LayerNorm {
    fn new(vb: VarBuilder, d: usize) -> R<Self> {
        Ok(LayerNorm { w: vb.get(d, "weight")?, b: vb.get(d, "bias")? })
    }

    fn forward(&self, x: &Tensor) -> R<Tensor> {
        let shape = x.shape().clone();
        let d = x.dim(D::Minus1)?;
        let n = x.elem_count() / d;
        fused::group_norm(&x.reshape((n, d, 1))?, &self.w, &self.b, 1, false)?.reshape(shape)
    }
}

fn quick_gelu(x: &Tensor) -> R<Tensor> {
    x * candle_nn::ops::sigmoid(&(x * 1.702)?)?
}

struct Layer {
    ln1: LayerNorm,
    q: Linear,
    k: Linear,
    v: Linear,
    out: Linear,
    ln2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    heads: usize,
}

impl Layer {
    fn new(vb: VarBuilder, d: usize, mlp: usize, heads: usize) -> R<Self> {
        let a = vb.pp("self_attn");
        Ok(Layer {
            ln1: LayerNorm::new(vb.pp("layer_norm1"), d)?,
            q: Linear::new(a.pp("q_proj"), d, d, true)?,
            k: Linear::new(a.pp("k_proj"), d, d, true)?,
            v: Linear::new(a.pp("v_proj"), d, d, true)?,
            out: Linear::new(a.pp("out_proj"), d, d, true)?,
            ln2: LayerNorm::new(vb.pp("layer_norm2"), d)?,
            fc1: Linear::new(vb.pp("mlp").pp("fc1"), d, mlp, true)?,
            fc2: Linear::new(vb.pp("mlp").pp("fc2"), mlp, d, true)?,
            heads,
        })
    }

    /// x (B, L, D); `mask` (L, L) added to the attention logits (the text tower's causal one).
    fn forward(&self, x: &Tensor, mask: Option<&Tensor>) -> R<Tensor> {
        let (b, l, d) = x.dims3()?;
        let (h, dh) = (self.heads, d / self.heads);
        let y = self.ln1.forward(x)?;
        let split = |t: Tensor| t.reshape((b, l, h, dh))?.transpose(1, 2)?.contiguous();
        let q = split((self.q.forward(&y)? * (dh as f64).powf(-0.5))?)?;
        let (k, v) = (split(self.k.forward(&y)?)?, split(self.v.forward(&y)?)?);
        let mut att = q.matmul(&k.t()?.contiguous()?)?;
        if let Some(m) = mask {
            att = att.broadcast_add(m)?;
        }
        let att = candle_nn::ops::softmax(&att, D::Minus1)?;
        let o = att.matmul(&v)?.transpose(1, 2)?.contiguous()?.reshape((b, l, d))?;
        let x = (x + self.out.forward(&o)?)?;
        let y = self.fc2.forward(&quick_gelu(&self.fc1.forward(&self.ln2.forward(&x)?)?)?)?;
        x + y
    }
}

/// The two towers and their projections.
pub struct TrainableClip {
    token_embedding: Tensor,
    text_position: Tensor,
    text_layers: Vec<Layer>,
    final_ln: LayerNorm,
    text_projection: Linear,
    patch: Tensor,
    class_embedding: Tensor,
    vision_position: Tensor,
    pre_ln: LayerNorm,
    vision_layers: Vec<Layer>,
    post_ln: LayerNorm,
    visual_projection: Linear,
    patch_size: usize,
}

impl TrainableClip {
    pub fn new(vb: VarBuilder, c: &ClipConfig) -> R<Self> {
        let (t, v) = (&c.text_config, &c.vision_config);
        if t.hidden_act != Act::QuickGelu || v.hidden_act != Act::QuickGelu {
            candle_core::bail!("the trainable CLIP has quick_gelu towers only");
        }
        let tv = vb.pp("text_model");
        let te = tv.pp("embeddings");
        let vv = vb.pp("vision_model");
        let ve = vv.pp("embeddings");
        let layers = |vb: VarBuilder, n: usize, d: usize, mlp: usize, h: usize| -> R<Vec<Layer>> {
            (0..n).map(|i| Layer::new(vb.pp("encoder").pp("layers").pp(i), d, mlp, h)).collect()
        };
        let n_pos = (v.image_size / v.patch_size).pow(2) + 1;
        Ok(TrainableClip {
            token_embedding: te.pp("token_embedding").get((t.vocab_size, t.hidden_size), "weight")?,
            text_position: te.pp("position_embedding").get((t.max_position_embeddings, t.hidden_size), "weight")?,
            text_layers: layers(
                tv.clone(),
                t.num_hidden_layers,
                t.hidden_size,
                t.intermediate_size,
                t.num_attention_heads,
            )?,
            final_ln: LayerNorm::new(tv.pp("final_layer_norm"), t.hidden_size)?,
            text_projection: Linear::new(vb.pp("text_projection"), t.hidden_size, c.projection_dim, false)?,
            patch: ve
                .pp("patch_embedding")
                .get((v.hidden_size, v.num_channels, v.patch_size, v.patch_size), "weight")?,
            class_embedding: ve.get(v.hidden_size, "class_embedding")?,
            vision_position: ve.pp("position_embedding").get((n_pos, v.hidden_size), "weight")?,
            pre_ln: LayerNorm::new(vv.pp("pre_layrnorm"), v.hidden_size)?,
            vision_layers: layers(
                vv.clone(),
                v.num_hidden_layers,
                v.hidden_size,
                v.intermediate_size,
                v.num_attention_heads,
            )?,
            post_ln: LayerNorm::new(vv.pp("post_layernorm"), v.hidden_size)?,
            visual_projection: Linear::new(vb.pp("visual_projection"), v.hidden_size, c.projection_dim, false)?,
            patch_size: v.patch_size,
        })
    }

    /// The model of `w`'s tensors, on the CPU, outside any graph.
    pub fn from_weights(w: &super::ClipWeights) -> R<Self> {
        let dev = candle_core::Device::Cpu;
        Self::new(VarBuilder::from_tensors(super::candle::candle_tensors(w, &dev)?, DType::F32, &dev), &w.config)
    }

    /// Projected text features (B, projection_dim) of token ids (B, L), pooled at each row's
    /// largest id (the end token).
    pub fn text_features(&self, ids: &Tensor) -> R<Tensor> {
        let (b, l) = ids.dims2()?;
        let d = self.token_embedding.dim(1)?;
        let tok = self.token_embedding.index_select(&ids.flatten_all()?, 0)?.reshape((b, l, d))?;
        let mut x = tok.broadcast_add(&self.text_position.narrow(0, 0, l)?.unsqueeze(0)?)?;
        let mask: Vec<f32> = (0..l * l).map(|i| if i % l > i / l { f32::NEG_INFINITY } else { 0.0 }).collect();
        let mask = Tensor::from_vec(mask, (l, l), ids.device())?.to_dtype(x.dtype())?;
        for layer in &self.text_layers {
            x = layer.forward(&x, Some(&mask))?;
        }
        let x = self.final_ln.forward(&x)?;
        let pos: Vec<u32> = ids.argmax(D::Minus1)?.to_dtype(DType::U32)?.to_vec1()?;
        let rows: Vec<u32> = pos.iter().enumerate().map(|(i, &p)| i as u32 * l as u32 + p).collect();
        let pooled = x.reshape((b * l, d))?.index_select(&Tensor::new(rows, ids.device())?, 0)?;
        self.text_projection.forward(&pooled)
    }

    /// The vision tower's input tokens (B, 1 + patches, D): the class embedding, then the
    /// patch embeddings, plus the position embeddings.
    fn vision_tokens(&self, pixels: &Tensor) -> R<Tensor> {
        let p = self.patch_size;
        let e = conv(pixels, &self.patch, None, Window::square(p, p, 0))?; // (B, D, S/p, S/p)
        let (b, d, gh, gw) = e.dims4()?;
        let patches = e.reshape((b, d, gh * gw))?.transpose(1, 2)?;
        let cls = self.class_embedding.reshape((1, 1, d))?.broadcast_as((b, 1, d))?;
        Tensor::cat(&[&cls, &patches], 1)?.broadcast_add(&self.vision_position.unsqueeze(0)?)
    }

    /// Projected image features (B, projection_dim) of normalised pixels (B, C, S, S).
    pub fn image_features(&self, pixels: &Tensor) -> R<Tensor> {
        let x = self.vision_tokens(pixels)?;
        let mut x = self.pre_ln.forward(&x.contiguous()?)?;
        for layer in &self.vision_layers {
            x = layer.forward(&x, None)?;
        }
        let pooled = self.post_ln.forward(&x.narrow(1, 0, 1)?.squeeze(1)?.contiguous()?)?;
        self.visual_projection.forward(&pooled)
    }

    /// Dense features (B, L, projection_dim) of every token, the class token first: the last
    /// layer's value path alone, out_proj(v_proj(layer_norm1(x))) (MaskCLIP: no attention,
    /// residual or MLP there), then the final norm and projection. The twin of the GPU
    /// tower's dense head.
    pub fn value_features(&self, pixels: &Tensor) -> R<Tensor> {
        let x = self.vision_tokens(pixels)?;
        let n = self.vision_layers.len();
        let mut x = self.pre_ln.forward(&x.contiguous()?)?;
        for layer in &self.vision_layers[..n - 1] {
            x = layer.forward(&x, None)?;
        }
        let last = &self.vision_layers[n - 1];
        let v = last.out.forward(&last.v.forward(&last.ln1.forward(&x)?)?)?;
        let (b, l, d) = v.dims3()?;
        let t = self.post_ln.forward(&v.reshape((b * l, d))?)?;
        self.visual_projection.forward(&t)?.reshape((b, l, ()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::clip::candle::CandleClip;
    use crate::model::clip::ClipWeights;
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    fn config() -> ClipConfig {
        serde_json::from_value(serde_json::json!({
            "projection_dim": 24,
            "text_config": {"vocab_size": 50, "hidden_size": 32, "intermediate_size": 48, "num_hidden_layers": 2,
                            "num_attention_heads": 4, "max_position_embeddings": 12},
            "vision_config": {"hidden_size": 32, "intermediate_size": 40, "num_hidden_layers": 2,
                              "num_attention_heads": 2, "image_size": 16, "patch_size": 4}
        }))
        .unwrap()
    }

    #[test]
    fn it_computes_what_candle_transformers_clip_does_and_passes_gradients_to_every_tensor() {
        let w = ClipWeights::random(config(), 5).unwrap();
        let reference = CandleClip::new(&w).unwrap();
        let dev = Device::Cpu;
        let varmap = candle_nn::VarMap::new();
        {
            let mut vars = varmap.data().lock().unwrap();
            for (n, t) in &w.tensors {
                let v = Tensor::from_vec(t.data.clone(), t.shape.as_slice(), &dev).unwrap();
                vars.insert(n.clone(), Var::from_tensor(&v).unwrap());
            }
        }
        let net = TrainableClip::new(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &w.config).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(rand::random());
        let (b, l, s) = (3, 7, 16);
        let pixels: Vec<f32> = (0..b * 3 * s * s).map(|_| rng.random_range(-2.0f32..2.0)).collect();
        // rows end at their largest id, as tokenised texts do (end token = largest id)
        let ids: Vec<u32> = (0..b)
            .flat_map(|i| (0..l).map(move |j| if j == 3 + i { 49 } else { (7 * i + 3 * j) as u32 % 40 }))
            .collect();
        let px = Tensor::from_vec(pixels.clone(), (b, 3, s, s), &dev).unwrap();
        let it = Tensor::from_vec(ids.clone(), (b, l), &dev).unwrap();
        let ours_i: Vec<f32> = net.image_features(&px).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let ours_t: Vec<f32> = net.text_features(&it).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let want_i = reference.image_features(&pixels, b, 3, s).unwrap();
        let want_t = reference.text_features(&ids, b, l).unwrap();
        for (what, a, e) in [("image", &ours_i, &want_i), ("text", &ours_t, &want_t)] {
            assert_eq!(a.len(), e.len());
            for (k, (a, e)) in a.iter().zip(e.iter()).enumerate() {
                assert!((a - e).abs() <= 1e-4 + 1e-4 * e.abs(), "{what} feature {k}: {a} against {e}");
            }
        }
        let loss = (net.image_features(&px).unwrap().sum_all().unwrap()
            + net.text_features(&it).unwrap().sum_all().unwrap())
        .unwrap();
        let grads = loss.backward().unwrap();
        let vars = varmap.data().lock().unwrap();
        let missing: Vec<&String> = vars
            .iter()
            .filter(|(n, v)| n.as_str() != "logit_scale" && grads.get(v.as_tensor()).is_none())
            .map(|(n, _)| n)
            .collect();
        assert!(missing.is_empty(), "no gradient for {missing:?}");
    }
}
